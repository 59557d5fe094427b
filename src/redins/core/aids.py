"""The aid registry: one record per aiding measurement, read by every layer.

An *aid* is one measurement model of the navigation filter (``gnss_pos``, ``baro``, ...).
Each :class:`AidSpec` says, in one place:

- ``name``: the filter's name of the aid (``EKFConfig.aids``; its index in :data:`FILTER_AIDS`
  is its column of the filter's NIS output and its bit of the ``aid_status`` word);
- ``chain``: the chain's name (``ChainConfig.aids``, ``redins nav --aid``, a campaign's
  ``aids``); one chain aid may feed several filter aids (``gnss`` → position and velocity);
- ``measurement``: the filter's update function (``module:function`` under
  ``redins.nav.ekf``) that builds z, H, R for it;
- ``columns``: the generic-log columns it reads (units of ``shared/CONVENTIONS.md``), the
  first one being the column whose presence makes the aid available; ``extra_columns``:
  further columns of the same sensor (per-fix accuracies, the baro temperature);
- ``packet_type``: the sensor-bus packet that carries it (``redins.io.bus.PT_*``), or None;
- ``status_bit``: the ``NavStatus`` bit set while it aids (``redins.outputs.NavStatus``), or None;
- ``mavlink_sensor``: the MAVLink ``MAV_SYS_STATUS_SENSOR_*`` bit of that sensor, or None.

Data only (no imports beyond the standard library): the numbers are those of the bus
packet types, the status word and the MAVLink common dialect; ``tests/test_aids.py`` checks
them against those modules. Adding an aid: one record here, one update function in
``redins.nav.ekf`` (and its configuration fields).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "AIDS",
    "AidSpec",
    "CHAIN_AIDS",
    "FILTER_AIDS",
    "aid",
    "chain_aid_columns",
    "chain_filter_aids",
    "check_chain_aids",
    "check_filter_aids",
    "log_columns",
    "presence_columns",
]


@dataclass(frozen=True)
class AidSpec:
    """One aiding measurement (see the module docstring for the fields)."""

    name: str
    chain: str
    measurement: str
    columns: tuple[str, ...] = ()
    extra_columns: tuple[str, ...] = ()
    packet_type: int | None = None
    status_bit: int | None = None
    mavlink_sensor: int | None = None
    needs_sensor: bool = True
    """False: derived from the IMU alone (levelling, zero-velocity/-rate at rest)."""
    default: bool = True
    """True: used whenever its sensor is present; False: only when asked for by name."""


# bus packet types (redins.io.bus.PT_*), status bits (redins.outputs.NavStatus), MAVLink
# MAV_SYS_STATUS_SENSOR_* (common dialect): repeated here as numbers so that the registry
# imports nothing; tests/test_aids.py checks them
_PT_BARO, _PT_MAG, _PT_GNSS, _PT_AIRSPEED = 2, 3, 4, 5
_GNSS_AIDED, _BARO_AIDED, _MAG_AIDED, _AIRSPEED_AIDED = 1 << 1, 1 << 2, 1 << 3, 1 << 4
_MAV_MAG, _MAV_BARO, _MAV_DIFF_PRESSURE, _MAV_GPS = 4, 8, 16, 32

AIDS: tuple[AidSpec, ...] = (
    AidSpec("gnss_pos", "gnss", "gnss:update_position", ("gnss_lat", "gnss_lon", "gnss_alt"),
            ("gnss_hacc", "gnss_vacc"), _PT_GNSS, _GNSS_AIDED, _MAV_GPS),
    AidSpec("gnss_vel", "gnss", "gnss:update_velocity", ("gnss_vn", "gnss_ve", "gnss_vd"),
            ("gnss_sacc",), _PT_GNSS, _GNSS_AIDED, _MAV_GPS),
    AidSpec("baro", "baro", "baro:update", ("baro_p",), ("baro_t",), _PT_BARO, _BARO_AIDED, _MAV_BARO),
    AidSpec("mag", "mag", "mag:update", ("mag_x", "mag_y", "mag_z"), (), _PT_MAG, _MAG_AIDED, _MAV_MAG),
    AidSpec("airspeed", "airspeed", "airspeed:update", ("airspeed",), (), _PT_AIRSPEED, _AIRSPEED_AIDED,
            _MAV_DIFF_PRESSURE),
    AidSpec("level", "level", "level:update", needs_sensor=False, default=False),
    AidSpec("zupt", "zupt", "rest:update", needs_sensor=False, default=False),
    AidSpec("zaru", "zaru", "rest:update", needs_sensor=False, default=False),
)
"""Every aid, in the filter's order (the order is the NIS column and the status bit: append
new aids at the end)."""

FILTER_AIDS: tuple[str, ...] = tuple(a.name for a in AIDS)
"""Filter aid names (``EKFConfig.aids``), in the filter's order."""

_CHAIN_ORDER = ("baro", "mag", "gnss", "airspeed", "level", "zupt", "zaru")
CHAIN_AIDS: tuple[str, ...] = tuple(c for c in _CHAIN_ORDER if any(a.chain == c for a in AIDS))
"""Chain aid names (``ChainConfig.aids``, ``redins nav --aid``, a campaign's ``aids``)."""
assert set(CHAIN_AIDS) == {a.chain for a in AIDS}, "a chain aid is missing from _CHAIN_ORDER"

_BY_NAME = {a.name: a for a in AIDS}


def _refuse(kind: str, bad, known) -> ValueError:
    return ValueError(f"unknown {kind} aid(s) {list(bad)}; known: {list(known)}")


def aid(name: str) -> AidSpec:
    """The spec of filter aid ``name``; an unknown name raises ``ValueError`` listing the
    known ones."""
    try:
        return _BY_NAME[name]
    except KeyError:
        raise _refuse("filter", [name], FILTER_AIDS) from None


def check_filter_aids(names) -> tuple[str, ...]:
    """``names`` as a tuple if every one is a filter aid, else ``ValueError`` listing the known ones."""
    names = tuple(names)
    bad = [n for n in names if n not in _BY_NAME]
    if bad:
        raise _refuse("filter", bad, FILTER_AIDS)
    return names


def check_chain_aids(names) -> tuple[str, ...]:
    """``names`` as a tuple if every one is a chain aid, else ``ValueError`` listing the known ones."""
    names = tuple(names)
    bad = [n for n in names if n not in CHAIN_AIDS]
    if bad:
        raise _refuse("chain", bad, CHAIN_AIDS)
    return names


def chain_filter_aids(chain: str) -> tuple[str, ...]:
    """Filter aids fed by chain aid ``chain`` (``gnss`` → ``gnss_pos``, ``gnss_vel``)."""
    check_chain_aids((chain,))
    return tuple(a.name for a in AIDS if a.chain == chain)


def presence_columns() -> dict[str, str]:
    """Chain aid → the log column whose presence makes it available (aids with a sensor only)."""
    out: dict[str, str] = {}
    for c in CHAIN_AIDS:
        for a in AIDS:
            if a.chain == c and a.columns:
                out.setdefault(c, a.columns[0])
    return out


def chain_aid_columns() -> dict[str, tuple[str, ...]]:
    """Chain aid → the measurement columns of its sensor (the ``extra_columns`` left out)."""
    out: dict[str, tuple[str, ...]] = {}
    for c in CHAIN_AIDS:
        cols = tuple(col for a in AIDS if a.chain == c for col in a.columns)
        if cols:
            out[c] = cols
    return out


def log_columns() -> tuple[str, ...]:
    """Every generic-log column an aid reads, measurement columns first, then the extra ones."""
    cols = [c for a in AIDS for c in a.columns] + [c for a in AIDS for c in a.extra_columns]
    return tuple(dict.fromkeys(cols))
