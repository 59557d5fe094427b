"""The aid registry (core/aids.py) against the modules whose numbers it repeats (bus packet
types, NavStatus bits, the MAVLink common dialect) and the layers that read it."""

from __future__ import annotations

import pytest

from redins.core import aids


def test_registry_numbers_match_the_bus_status_word_and_mavlink():
    from redins.io import bus
    from redins.outputs import NavStatus

    pt = {"gnss": bus.PT_GNSS, "baro": bus.PT_BARO, "mag": bus.PT_MAG, "airspeed": bus.PT_AIRSPEED}
    bits = {"gnss": NavStatus.GNSS_AIDED, "baro": NavStatus.BARO_AIDED, "mag": NavStatus.MAG_AIDED,
            "airspeed": NavStatus.AIRSPEED_AIDED}
    for a in aids.AIDS:
        assert a.packet_type == pt.get(a.chain), a.name
        assert a.status_bit == (int(bits[a.chain]) if a.chain in bits else None), a.name
    mav = pytest.importorskip("pymavlink.dialects.v20.common", reason="pymavlink (extra 'mavlink') not installed")
    sensor = {"gnss": mav.MAV_SYS_STATUS_SENSOR_GPS, "baro": mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE,
              "mag": mav.MAV_SYS_STATUS_SENSOR_3D_MAG, "airspeed": mav.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE}
    for a in aids.AIDS:
        assert a.mavlink_sensor == sensor.get(a.chain), a.name


def test_measurement_functions_exist():
    import importlib

    for a in aids.AIDS:
        mod, fn = a.measurement.split(":")
        assert callable(getattr(importlib.import_module(f"redins.nav.ekf.{mod}"), fn)), a.measurement


def test_every_layer_reads_the_registry():
    from redins.io.logio import AUX_COLUMNS as LOG_COLUMNS
    from redins.nav import chain, ekf

    assert ekf.AIDS == aids.FILTER_AIDS
    assert chain.CHAIN_AIDS == aids.CHAIN_AIDS
    assert chain.AID_COLUMNS == {"baro": "baro_p", "mag": "mag_x", "gnss": "gnss_lat", "airspeed": "airspeed"}
    assert aids.chain_filter_aids("gnss") == ("gnss_pos", "gnss_vel")
    assert set(aids.log_columns()) == set(LOG_COLUMNS)
    # the server's per-aid columns (ported by the lead to aids.chain_aid_columns())
    server = pytest.importorskip("redins.realtime.server")
    assert dict(server.AUX_COLUMNS) == aids.chain_aid_columns()


@pytest.mark.parametrize("check, bad", [(aids.check_chain_aids, ("gnss", "lidar")),
                                        (aids.check_filter_aids, ("gnss",))])
def test_unknown_aids_refused_listing_the_known_ones(check, bad):
    with pytest.raises(ValueError, match=r"unknown .*aid\(s\) .*known: "):
        check(bad)
    with pytest.raises(ValueError, match="known"):
        aids.aid("lidar")


def test_chain_config_refuses_unknown_aid():
    from pydantic import ValidationError

    from redins.nav.chain import ChainConfig

    with pytest.raises(ValidationError, match="known: .*zupt"):
        ChainConfig(aids=("gnss", "odometer"))
    assert ChainConfig(aids=("gnss", "zupt", "zaru")).aids == ("gnss", "zupt", "zaru")


def test_an_aid_module_owns_its_arrays_and_options():
    """The rest detector (zupt, zaru) as the seam's example (docs/architecture.md, "Adding an
    aid"): its options are EKFConfig fields from its own Options model, packed into its own
    parameter array; its state array starts at zero; its names appear in no source file
    but the registry, the module, the kernel that calls it and the filter that returns its
    output column."""
    import re
    from pathlib import Path

    import numpy as np
    from pydantic import ValidationError

    from redins.nav.ekf import EKFConfig, kernel, layout, rest
    from redins.nav.ekf.filter import NavFilter
    from redins.nav.types import InitialState

    assert rest in kernel.MODULES and issubclass(EKFConfig, rest.Options)
    cfg = EKFConfig(rest_window=2.5, rest_k=4.0, zupt_sigma=0.05, rest_max_speed=0.5)
    rp = layout.pack(rest.PAR_LAYOUT, cfg)
    assert rp.tolist() == [2.5, 4.0, 0.05, 0.5]
    assert rp[rest.P_WIN] == 2.5 and rp[rest.P_ZSIG] == 0.05
    with pytest.raises(ValidationError, match="rest_window"):
        EKFConfig(rest_window=-1.0)
    # the filter builds the module's (state, par) pair from the config it was given
    init = InitialState(t=0.0, lat=0.8, lon=0.2, alt=100.0, vel=np.zeros(3), q=np.array([1.0, 0.0, 0.0, 0.0]))
    nf = NavFilter(init, cfg)
    (rs, rpf), = [nf.aux[kernel.MODULES.index(rest)]]
    assert rs.shape == (layout.offsets(rest.STATE_LAYOUT)[1],) and not rs.any()
    np.testing.assert_array_equal(rpf, rp)
    # the rest detector's names live in these files only
    src = Path(rest.__file__).resolve().parents[2]
    names = re.compile(r"(?i:zupt|zaru)|\brest_window\b|\brest_k\b|\brest_max_speed\b|\bR_REST\b")
    holders = sorted(str(p.relative_to(src)) for p in src.rglob("*.py") if names.search(p.read_text()))
    assert holders == ["core/aids.py", "nav/ekf/filter.py", "nav/ekf/kernel.py", "nav/ekf/rest.py"], holders
