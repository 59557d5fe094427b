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
