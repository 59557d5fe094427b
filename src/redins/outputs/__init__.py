"""Navigation outputs: one navigation epoch → bytes on the wire.

Every encoder takes a :class:`NavEpoch` (SI units, frames of ``shared/CONVENTIONS.md``):

* :mod:`redins.outputs.navpacket` — the project's binary navigation packet
  (``docs/wire-formats.md``, "Navigation output packet");
* :mod:`redins.outputs.mavlink` — MAVLink 2 messages (pymavlink, dialect ``common``);
* :mod:`redins.outputs.nmea` — NMEA 0183 sentences.

Mappings, units and rates of the standard formats: ``docs/outputs.md``.

The MAVLink module needs pymavlink (extra ``redins[protocols]``) and is not imported
here, so ``import redins.outputs`` works without it.

A server calls, per navigation epoch::

    ep = NavEpoch(...)                      # or epoch_from_row(row, ...)
    packet = encode_nav(ep, seq); seq += 1  # binary packet, every epoch
    mav_bytes = mavlink_out.update(ep)      # due MAVLink messages (may be b"")
    nmea_bytes = nmea_out.update(ep)        # due NMEA sentences (may be b"")
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, fields

import numpy as np

from redins.core.rotations import euler_to_quat, quat_normalize, quat_to_euler

__all__ = [
    "NavStatus",
    "HEALTH_KEYS",
    "NavEpoch",
    "RateScheduler",
    "StatusBits",
    "epoch_from_row",
    "epochs_from_columns",
    "nav_arrays_from_columns",
    "health_from_bus_stats",
    "FDI_GYRO_MASK",
    "FDI_ACCEL_SHIFT",
    "FDI_UNISOLATED",
    "fdi_excluded",
    "geoid_height",
    "euler_from_q",
]


class NavStatus(enum.IntFlag):
    """Status bits of a navigation epoch (uint16 on the wire, same bits everywhere)."""

    ALIGNED = 1 << 0
    """attitude aligned and the navigation solution valid (position, velocity, attitude)"""
    GNSS_AIDED = 1 << 1
    """GNSS aiding in use (a fix accepted by the filter within its timeout); clear = dead reckoning"""
    BARO_AIDED = 1 << 2
    """barometric altitude aiding in use"""
    MAG_AIDED = 1 << 3
    """magnetometer heading aiding in use"""
    AIRSPEED_AIDED = 1 << 4
    """airspeed aiding in use"""
    DEGRADED = 1 << 5
    """solution degraded: at least one sensor excluded by FDI (``fdi`` ≠ 0) or redundancy lost"""
    FDI_ALARM = 1 << 6
    """an inconsistency is detected but not (yet) isolated to one sensor"""
    INPUT_GAP = 1 << 7
    """sensor-bus samples were missing in this epoch (bridged by the chain)"""
    RESET = 1 << 8
    """the solution was re-initialised at this epoch (estimate jump, time-base restart)"""
    SIMULATED = 1 << 9
    """the input is simulated or replayed data, not live sensors"""
    UNISOLATED = 1 << 10
    """a fault is present that the redundancy cannot isolate or exclude without losing the
    3-axis solution (fail-safe floor, or a parity alarm with 4 sensors left undecided): the
    solution still holds a suspect sensor, its covariance is widened, and position and
    attitude are reported not valid (``fdi`` bits 32/33 in the chain's output)"""


assert (NavStatus.ALIGNED, NavStatus.GNSS_AIDED, NavStatus.DEGRADED) == (1, 2, 32)  # NavEpoch's properties


class StatusBits:
    """:class:`NavStatus` bits as plain ints, for the per-epoch encoders (an IntFlag
    operation builds a flag object each time). Derived from NavStatus, one attribute per
    member."""


for _m in NavStatus:
    setattr(StatusBits, _m.name, int(_m))
del _m


HEALTH_KEYS = (
    "packets_ok",
    "gaps",
    "bad_crc",
    "bad_length",
    "bad_other",
    "duplicates",
    "reordered",
    "restarts",
)
"""Health counters carried by the outputs (sensor-bus decoder statistics since start).
``bad_other`` = bad_version + unknown_type + oversize + bad_layout. Other keys of a
``health`` dict are ignored by the encoders; a missing key counts as 0."""

FDI_GYRO_MASK = 0xFFFF
"""``fdi`` bits 0..15: gyro k excluded ↔ bit k−1."""
FDI_ACCEL_SHIFT = 16
"""``fdi`` bits 16..31: accelerometer k excluded ↔ bit 15+k."""
FDI_UNISOLATED = (1 << 32) | (1 << 33)
"""``fdi`` bits 32 (gyros) and 33 (accelerometers) of the chain's output: an unisolated
fault (:attr:`NavStatus.UNISOLATED`); not carried by the 32-bit wire field."""


def fdi_excluded(fdi: int) -> tuple[list[int], list[int]]:
    """(gyro numbers, accelerometer numbers) excluded by an ``fdi`` bit field (1-based)."""
    fdi = int(fdi) & 0xFFFFFFFF
    gyros = [k + 1 for k in range(16) if fdi >> k & 1]
    accels = [k + 1 for k in range(16) if fdi >> (FDI_ACCEL_SHIFT + k) & 1]
    return gyros, accels


def health_from_bus_stats(stats) -> dict[str, int]:
    """Health counters (:data:`HEALTH_KEYS`) from a :class:`redins.io.bus.BusStats`."""
    return {
        "packets_ok": int(stats.packets_ok),
        "gaps": int(stats.gaps),
        "bad_crc": int(stats.bad_crc),
        "bad_length": int(stats.bad_length),
        "bad_other": int(stats.bad_version + stats.unknown_type + stats.oversize + stats.bad_layout),
        "duplicates": int(stats.duplicates),
        "reordered": int(stats.reordered),
        "restarts": int(stats.restarts),
    }


def _nan_float(x) -> float:
    return math.nan if x is None else float(x)


def _vec(x, n: int, name: str) -> np.ndarray:
    if x is None:
        return np.full(n, np.nan)
    a = np.asarray(x, dtype=np.float64).reshape(-1)
    if a.shape != (n,):
        raise ValueError(f"NavEpoch.{name}: expected {n} values, got shape {np.shape(x)}")
    return a.copy()


def _euler_from_q(q: np.ndarray) -> np.ndarray:
    if not np.all(np.isfinite(q)):
        return np.full(3, np.nan)
    r, p, h = quat_to_euler(np.ascontiguousarray(q, dtype=np.float64))
    return np.array([r, p, h % (2.0 * math.pi)])


_TWO_PI = 2.0 * math.pi


def euler_from_q(q) -> tuple[float, float, float]:
    """(roll, pitch, heading) rad of a q_b→n as :class:`NavEpoch` holds them (heading in
    [0, 2π); NaN for a non-finite q) — the values an epoch built with only ``q`` gets."""
    q0, q1, q2, q3 = float(q[0]), float(q[1]), float(q[2]), float(q[3])
    if not (math.isfinite(q0) and math.isfinite(q1) and math.isfinite(q2) and math.isfinite(q3)):
        return math.nan, math.nan, math.nan
    r, p, h = quat_to_euler(np.ascontiguousarray(q, dtype=np.float64))
    h = h % _TWO_PI  # as _euler_from_q, then __post_init__ once more
    return r, p, h % _TWO_PI


def _q_from_euler(e: np.ndarray) -> np.ndarray:
    if not np.all(np.isfinite(e)):
        return np.full(4, np.nan)
    return np.asarray(quat_normalize(euler_to_quat(float(e[0]), float(e[1]), float(e[2]))))


@dataclass
class NavEpoch:
    """One navigation epoch, SI units. NaN (or None, converted to NaN) = not available.

    Frames: position WGS84 geodetic, velocity NED, attitude q_b→n (scalar first) and ZYX
    Euler angles (roll, pitch, heading; heading true, clockwise), body rates and specific
    force in body FRD. If only one of ``q``/``euler`` is given the other is computed.
    """

    t: float
    """s since the start of the run (time of validity)"""
    lat: float
    """rad, WGS84 geodetic latitude"""
    lon: float
    """rad"""
    alt: float
    """m, height above the WGS84 ellipsoid"""
    vel_ned: np.ndarray = None
    """(3,) m/s north, east, down"""
    q: np.ndarray = None
    """(4,) q_b→n [w, x, y, z]"""
    euler: np.ndarray = None
    """(3,) rad roll, pitch, heading (heading normalised to [0, 2π))"""
    omega_b: np.ndarray = None
    """(3,) rad/s body rate, FRD"""
    f_b: np.ndarray = None
    """(3,) m/s² specific force, FRD (≈ −9.8 on z at rest, level)"""
    sigma_pos: np.ndarray = None
    """(3,) m 1σ north, east, down"""
    sigma_vel: np.ndarray = None
    """(3,) m/s 1σ north, east, down"""
    sigma_att: np.ndarray = None
    """(3,) rad 1σ roll, pitch, heading"""
    fdi: int = 0
    """sensor exclusion bit field (CONVENTIONS): gyro k → bit k−1, accelerometer k → bit 15+k"""
    status: int = 0
    """:class:`NavStatus` bits"""
    health: dict = field(default_factory=dict)
    """health counters, keys :data:`HEALTH_KEYS` (sensor-bus statistics since start)"""
    time_unix: float = math.nan
    """s, UTC as POSIX time (for NMEA/UTC outputs); NaN = unknown"""
    alt_baro: float = math.nan
    """m, barometric altitude"""
    baro_p: float = math.nan
    """Pa, static pressure"""
    baro_t: float = math.nan
    """°C, barometer temperature"""

    def __post_init__(self):
        self.t = float(self.t)
        self.lat, self.lon, self.alt = _nan_float(self.lat), _nan_float(self.lon), _nan_float(self.alt)
        self.vel_ned = _vec(self.vel_ned, 3, "vel_ned")
        q_given, e_given = self.q is not None, self.euler is not None
        self.q = _vec(self.q, 4, "q")
        self.euler = _vec(self.euler, 3, "euler")
        if q_given and not e_given:
            self.euler = _euler_from_q(self.q)
        elif e_given and not q_given:
            self.q = _q_from_euler(self.euler)
        if np.isfinite(self.euler[2]):
            self.euler[2] = self.euler[2] % (2.0 * math.pi)
        for name in ("omega_b", "f_b", "sigma_pos", "sigma_vel", "sigma_att"):
            setattr(self, name, _vec(getattr(self, name), 3, name))
        self.fdi = int(self.fdi) & 0xFFFFFFFF
        self.status = int(self.status) & 0xFFFF
        self.health = dict(self.health or {})
        for name in ("time_unix", "alt_baro", "baro_p", "baro_t"):
            setattr(self, name, _nan_float(getattr(self, name)))

    @classmethod
    def trusted(cls, t: float, lat: float, lon: float, alt: float, vel_ned, q, euler, omega_b, f_b, sigma_pos,
                sigma_vel, sigma_att, fdi: int, status: int, health: dict, alt_baro: float = math.nan,
                baro_p: float = math.nan, baro_t: float = math.nan, time_unix: float = math.nan) -> "NavEpoch":
        """An epoch from values already in the normalised form ``__post_init__`` gives
        (Python floats; float64 arrays of shape (3,), q (4,), owned by the epoch; euler as
        :func:`euler_from_q` of q; fdi, status within their bit widths; a health dict of
        its own), without the checks and copies: for a server that builds them per epoch."""
        ep = cls.__new__(cls)
        ep.__dict__.update(t=t, lat=lat, lon=lon, alt=alt, vel_ned=vel_ned, q=q, euler=euler, omega_b=omega_b,
                           f_b=f_b, sigma_pos=sigma_pos, sigma_vel=sigma_vel, sigma_att=sigma_att, fdi=fdi,
                           status=status, health=health, time_unix=time_unix, alt_baro=alt_baro, baro_p=baro_p,
                           baro_t=baro_t)
        return ep

    # ---- status shortcuts ---------------------------------------------------------
    @property
    def aligned(self) -> bool:
        return bool(self.status & 1)  # NavStatus.ALIGNED

    @property
    def gnss_aided(self) -> bool:
        return bool(self.status & 2)  # NavStatus.GNSS_AIDED

    @property
    def degraded(self) -> bool:
        return bool(self.status & 32)  # NavStatus.DEGRADED

    @property
    def unisolated(self) -> bool:
        """An unisolated fault is present (status bit or the chain's fdi bits 32/33)."""
        return bool(self.status & 1024) or bool(int(self.fdi) & FDI_UNISOLATED)  # NavStatus.UNISOLATED

    @property
    def position_valid(self) -> bool:
        return (self.aligned and not self.unisolated and math.isfinite(self.lat) and math.isfinite(self.lon)
                and math.isfinite(self.alt))

    def health_value(self, key: str) -> int:
        """Health counter ``key`` (0 if absent)."""
        return int(self.health.get(key, 0))

    def as_dict(self) -> dict:
        """Fields as a plain dict (arrays copied)."""
        return {f.name: (v.copy() if isinstance(v := getattr(self, f.name), np.ndarray) else
                         dict(v) if isinstance(v, dict) else v) for f in fields(self)}

    @classmethod
    def from_dict(cls, d: Mapping) -> "NavEpoch":
        """From a dict with (a subset of) the field names, e.g. :func:`decode_nav`'s result."""
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


# ---------------------------------------------------------------------------------------
# Chain output columns (CONVENTIONS "Navigation output") → SI
# ---------------------------------------------------------------------------------------
_SIGMA_COLS = {
    "sigma_pos": (("sigma_n", "sigma_e", "sigma_d"), 1.0),
    "sigma_vel": (("sigma_vn", "sigma_ve", "sigma_vd"), 1.0),
    "sigma_att": (("sigma_roll", "sigma_pitch", "sigma_heading"), math.pi / 180.0),
}


def nav_arrays_from_columns(cols: Mapping) -> dict[str, np.ndarray]:
    """SI arrays (NavEpoch field names, leading dimension m) from navigation output columns.

    ``cols`` maps column names of the chain's output (``t``, ``lat``/``lon`` deg, ``alt``,
    ``vn``/``ve``/``vd``, ``roll``/``pitch``/``heading`` deg, ``qw``…``qz``, ``sigma_*``,
    ``fdi``, optionally ``alt_baro``, ``status``, ``time_unix``, ``baro_p``, ``baro_t``) to
    arrays (m,) or scalars (a single row). Missing columns give NaN (``fdi``/``status`` 0);
    quaternion and Euler angles are completed from each other when only one set is there.
    """
    t = np.atleast_1d(np.asarray(cols["t"], dtype=np.float64))
    m = t.shape[0]

    def get(name, default=np.nan):
        if name not in cols:
            return np.full(m, default)
        return np.broadcast_to(np.atleast_1d(np.asarray(cols[name], dtype=np.float64)), (m,)).astype(np.float64)

    out: dict[str, np.ndarray] = {"t": t}
    d2r = math.pi / 180.0
    out["lat"], out["lon"], out["alt"] = get("lat") * d2r, get("lon") * d2r, get("alt")
    out["vel_ned"] = np.column_stack([get("vn"), get("ve"), get("vd")])
    has_q = all(k in cols for k in ("qw", "qx", "qy", "qz"))
    has_e = all(k in cols for k in ("roll", "pitch", "heading"))
    q = np.column_stack([get("qw"), get("qx"), get("qy"), get("qz")])
    e = np.column_stack([get("roll"), get("pitch"), get("heading")]) * d2r
    if has_q and not has_e:
        e = np.array([_euler_from_q(row) for row in q]).reshape(m, 3)
    elif has_e and not has_q:
        q = np.array([_q_from_euler(row) for row in e]).reshape(m, 4)
    e[:, 2] = np.mod(e[:, 2], 2.0 * math.pi)
    out["q"], out["euler"] = q, e
    for key, (names, scale) in _SIGMA_COLS.items():
        out[key] = np.column_stack([get(n) for n in names]) * scale
    for key in ("omega_b", "f_b"):
        out[key] = np.full((m, 3), np.nan)
    out["fdi"] = get("fdi", 0).astype(np.int64)
    out["status"] = get("status", -1).astype(np.int64)  # -1: not given
    for key in ("time_unix", "alt_baro", "baro_p", "baro_t"):
        out[key] = get(key)
    return out


def _default_status(fdi: int) -> int:
    s = NavStatus.ALIGNED
    if fdi:
        s |= NavStatus.DEGRADED
    return int(s)


def epoch_from_row(row: Mapping, *, status: int | None = None, health: Mapping | None = None,
                   time_unix: float | None = None, omega_b=None, f_b=None,
                   baro_p: float | None = None, baro_t: float | None = None) -> NavEpoch:
    """A :class:`NavEpoch` from one row of the chain's output columns (deg → rad).

    ``row``: a mapping (dict, pandas Series) with the CONVENTIONS "Navigation output"
    columns. The keyword arguments supply what the columns do not carry (and override
    the row's ``status``/``time_unix``/``baro_*`` columns if given). Status, if neither
    given nor in the row: ALIGNED, plus DEGRADED when ``fdi`` ≠ 0.
    """
    a = nav_arrays_from_columns({k: row[k] for k in row.keys()})
    ep = {k: v[0] for k, v in a.items()}
    fdi = int(ep["fdi"])
    st = int(ep["status"]) if status is None else int(status)
    if st < 0:
        st = _default_status(fdi)
    return NavEpoch(
        t=float(ep["t"]), lat=float(ep["lat"]), lon=float(ep["lon"]), alt=float(ep["alt"]),
        vel_ned=ep["vel_ned"], q=ep["q"], euler=ep["euler"],
        omega_b=omega_b, f_b=f_b,
        sigma_pos=ep["sigma_pos"], sigma_vel=ep["sigma_vel"], sigma_att=ep["sigma_att"],
        fdi=fdi, status=st, health=dict(health or {}),
        time_unix=float(ep["time_unix"]) if time_unix is None else time_unix,
        alt_baro=float(ep["alt_baro"]),
        baro_p=float(ep["baro_p"]) if baro_p is None else baro_p,
        baro_t=float(ep["baro_t"]) if baro_t is None else baro_t,
    )


def epochs_from_columns(cols: Mapping, *, status: int | None = None,
                        health: Mapping | None = None) -> Iterator[NavEpoch]:
    """Iterate :class:`NavEpoch` over the rows of navigation output columns."""
    a = nav_arrays_from_columns(cols)
    for i in range(a["t"].shape[0]):
        fdi = int(a["fdi"][i])
        st = int(a["status"][i]) if status is None else int(status)
        if st < 0:
            st = _default_status(fdi)
        yield NavEpoch(
            t=a["t"][i], lat=a["lat"][i], lon=a["lon"][i], alt=a["alt"][i],
            vel_ned=a["vel_ned"][i], q=a["q"][i], euler=a["euler"][i],
            sigma_pos=a["sigma_pos"][i], sigma_vel=a["sigma_vel"][i], sigma_att=a["sigma_att"][i],
            fdi=fdi, status=st, health=dict(health or {}), time_unix=a["time_unix"][i],
            alt_baro=a["alt_baro"][i], baro_p=a["baro_p"][i], baro_t=a["baro_t"][i],
        )


# ---------------------------------------------------------------------------------------
# Output rate scheduler
# ---------------------------------------------------------------------------------------
class RateScheduler:
    """Which messages are due at time t, for per-message rates in Hz.

    Each message has a slot grid anchored at the first call (t₀ + k/rate, computed in
    integer microseconds so float round-off of t never shifts a slot). At time t a
    message is due if t has reached its next slot; the next slot is then the first one
    after t, so a late or slow epoch stream skips slots instead of bursting. Rate 0 (or
    None) = never; ``math.inf`` = every call. Over a span T with epochs at least as
    frequent as a rate r, a message is emitted ⌊r·T⌋ or ⌊r·T⌋+1 times; if the epoch rate
    is an integer multiple of r, exactly every (epoch rate / r)-th epoch. A time that
    goes backwards (restart) re-anchors every grid.
    """

    def __init__(self, rates: Mapping[str, float | None]):
        self._period: dict[str, int | None] = {}
        for name, r in rates.items():
            if r is None or r == 0:
                continue
            r = float(r)
            if not r > 0:
                raise ValueError(f"rate of {name!r} must be > 0 Hz, got {r}")
            self._period[name] = 0 if math.isinf(r) else max(1, round(1e6 / r))
        self._anchor: int | None = None
        self._next: dict[str, int] = {}
        self._last: int | None = None

    @property
    def names(self) -> list[str]:
        return list(self._period)

    def reset(self) -> None:
        self._anchor, self._last, self._next = None, None, {}

    def any_due_by(self, t: float) -> bool:
        """Would a message be due at some time ≤ t (s)? A look ahead that changes nothing
        (:meth:`due` decides): True before the first call, after a time going backwards,
        and for a message due at every call."""
        if not self._period:
            return False
        tu = round(float(t) * 1e6)
        if self._anchor is None or (self._last is not None and tu < self._last):
            return True
        nxt = self._next
        for name, per in self._period.items():
            if per == 0 or tu >= nxt[name]:
                return True
        return False

    def due(self, t: float) -> list[str]:
        """Names of the messages due at time t (s), in configuration order."""
        tu = round(float(t) * 1e6)
        if self._last is not None and tu < self._last:
            self.reset()
        if self._anchor is None:
            self._anchor = tu
            self._next = {n: tu for n in self._period}
        self._last = tu
        out = []
        for name, per in self._period.items():
            if per == 0:
                out.append(name)
                continue
            if tu >= self._next[name]:
                out.append(name)
                k = (tu - self._anchor) // per + 1
                self._next[name] = self._anchor + k * per
        return out


def geoid_height(model, lat: float, lon: float) -> float:
    """Geoid undulation N (m, geoid above the WGS84 ellipsoid) from an output's setting:
    a constant in m, or a callable (lat rad, lon rad) → m. MSL altitude = h − N."""
    return float(model(lat, lon)) if callable(model) else float(model)
