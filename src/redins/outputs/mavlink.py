"""MAVLink 2 output of the navigation computer (pymavlink, dialect ``common``).

The navigation computer appears on a MAVLink network as a non-autopilot component:
* component id ``MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY`` (197) by default — the component
  class of an external navigation source that feeds an autopilot's estimator through
  ODOMETRY; ``MAV_COMP_ID_ONBOARD_COMPUTER`` (191) or any other id can be configured;
  system id 1 by default (the vehicle's system id: a component of the same vehicle);
* HEARTBEAT with ``MAV_TYPE_ONBOARD_CONTROLLER`` / ``MAV_AUTOPILOT_INVALID``.

Messages (field mapping, units and frames in ``docs/outputs.md``): HEARTBEAT, ATTITUDE,
ATTITUDE_QUATERNION, GLOBAL_POSITION_INT, HIGHRES_IMU, SCALED_PRESSURE, ODOMETRY,
SYS_STATUS (sensor health bits, bus error counts, FDI bits), NAMED_VALUE_INT (FDI bits,
status bits, health counters) and STATUSTEXT (on changes of alignment, aiding, FDI).

:class:`MavlinkOutput` turns epochs into MAVLink 2 frames (bytes) at configured rates; it
never opens a socket — the caller sends the bytes.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from redins.core.rotations import quat_conj, quat_mul, quat_to_dcm
from redins.outputs import HEALTH_KEYS, NavEpoch, RateScheduler, StatusBits as _B, fdi_excluded, geoid_height
from redins.outputs.encoders import OutputEncoder
import inspect

from redins.core import lazy

pymap3d = lazy.module("pymap3d")

__all__ = [
    "mavlink2",
    "DEFAULT_RATES",
    "DEFAULT_COMPONENT_ID",
    "NAMED_VALUE_NAMES",
    "MavlinkOutput",
    "MavlinkEncoder",
    "covariance_upper_triangle",
]

DEFAULT_COMPONENT_ID = mavlink2.MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY

DEFAULT_RATES: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "NAMED_VALUE_INT": 1.0,
    "ATTITUDE": 50.0,
    "ATTITUDE_QUATERNION": 50.0,
    "HIGHRES_IMU": 50.0,
    "ODOMETRY": 50.0,
    "GLOBAL_POSITION_INT": 10.0,
    "SCALED_PRESSURE": 10.0,
}
"""Default rates in Hz of the scheduled messages. STATUSTEXT and the NAMED_VALUE_INT
``RDN_FDI``/``RDN_STAT`` are also sent at once when the status or the FDI bits change."""

NAMED_VALUE_NAMES: dict[str, str] = {
    "fdi": "RDN_FDI",
    "status": "RDN_STAT",
    "packets_ok": "RDN_OK",
    "gaps": "RDN_GAP",
    "bad_crc": "RDN_CRC",
    "bad_length": "RDN_LEN",
    "bad_other": "RDN_OTH",
    "duplicates": "RDN_DUP",
    "reordered": "RDN_ORD",
    "restarts": "RDN_RST",
}
"""NAMED_VALUE_INT names (≤ 10 characters) of the FDI bits, status bits, health counters."""
assert all(len(v) <= 10 for v in NAMED_VALUE_NAMES.values())
assert set(HEALTH_KEYS) <= set(NAMED_VALUE_NAMES)

_FRAMES = {"LOCAL_NED": mavlink2.MAV_FRAME_LOCAL_NED, "LOCAL_FRD": mavlink2.MAV_FRAME_LOCAL_FRD}
_UINT16_MAX = 0xFFFF
_S = mavlink2  # short alias for the enums

_SENSOR_GYRO = _S.MAV_SYS_STATUS_SENSOR_3D_GYRO
_SENSOR_ACCEL = _S.MAV_SYS_STATUS_SENSOR_3D_ACCEL
_SENSOR_MAG = _S.MAV_SYS_STATUS_SENSOR_3D_MAG
_SENSOR_BARO = _S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
_SENSOR_GPS = _S.MAV_SYS_STATUS_SENSOR_GPS
_SENSOR_AHRS = _S.MAV_SYS_STATUS_AHRS


class _Spec:
    """A MAVLink message as (pymavlink class, constructor arguments): what the builders
    return; :meth:`MavlinkOutput._send` packs it into the bytes pymavlink would send,
    without building the message object."""

    __slots__ = ("cls", "args")

    def __init__(self, cls, args: tuple):
        self.cls, self.args = cls, args

    def get_type(self) -> str:
        return self.cls.msgname

    def message(self):
        """The pymavlink message object."""
        return self.cls(*self.args)


class _SpecFactory:
    """``mav.NAME_encode(...)`` lookalike returning a :class:`_Spec`."""

    def __getattr__(self, name: str):
        if not name.endswith("_encode"):
            raise AttributeError(name)

        cls = getattr(mavlink2, f"MAVLink_{name[:-len('_encode')]}_message")
        # the arguments pymavlink's MAVLink.NAME_encode passes to the class (its defaults too)
        params = list(inspect.signature(getattr(mavlink2.MAVLink, name)).parameters.values())[1:]
        assert [p.name for p in params] == list(cls.fieldnames), cls
        defaults = tuple(p.default for p in params)
        n = len(params)

        def encode(*args, _cls=cls):
            if len(args) < n:
                args = args + defaults[len(args):]
            return _Spec(_cls, args)

        setattr(self, name, encode)
        return encode


_HDR2 = struct.Struct("<BBBBBBBHB")
_CRC16 = struct.Struct("<H")
_PACKERS: dict = {}


def _packer(cls):
    """(arguments in constructor order → payload values in wire order) for a message class,
    from pymavlink's own description of it (field order, array lengths, defaults)."""
    fn = _PACKERS.get(cls)
    if fn is not None:
        return fn
    names = list(cls.fieldnames)
    plan = []
    for name, alen in zip(cls.ordered_fieldnames, cls.array_lengths):
        j = names.index(name)
        plan.append((j, alen if alen and cls.fieldtypes[j] != "char" else 0))
    def fn(args):
        out = []
        for j, alen in plan:
            if alen:
                v = args[j]
                if len(v) != alen:
                    raise ValueError(f"{cls.msgname}.{names[j]}: {alen} values expected")
                out.extend(v)
            else:
                out.append(args[j])
        return out

    _PACKERS[cls] = fn
    return fn


class _Sink:
    """File-like byte sink for pymavlink's ``MAVLink.send``."""

    def __init__(self):
        self.frames: list[bytes] = []

    def write(self, data: bytes) -> None:
        self.frames.append(bytes(data))


_TRIU6 = np.triu_indices(6)  # row-major: (0,0), (0,1) … (0,5), (1,1) … (5,5)


_DIAG6 = (0, 6, 11, 15, 18, 20)  # positions of the diagonal in the 21-value upper triangle
_VEL_TRIU = ((0, 0, 0), (0, 1, 1), (0, 2, 2), (1, 1, 6), (1, 2, 7), (2, 2, 11))  # (i, j, position)


def covariance_upper_triangle(p: np.ndarray) -> list[float]:
    """Row-major upper-right triangle (21 values) of a 6×6 matrix, MAVLink's layout.

    Parameters
    ----------
    p : array_like, shape (≥ 6, ≥ 6)
        The matrix (its upper-left 6×6 block is used), e.g. a covariance in SI units.

    Returns
    -------
    list of float
        p[0,0], p[0,1] … p[0,5], p[1,1] … p[5,5].
    """
    return np.asarray(p, dtype=np.float64)[:6, :6][_TRIU6].tolist()


def _int32(v: int) -> int:
    v = int(v) & 0xFFFFFFFF
    return v - (1 << 32) if v >= 1 << 31 else v


def _clip(v: float, lo: int, hi: int) -> int:
    return int(min(hi, max(lo, round(v))))


def _sat16(v: int) -> int:
    return min(_UINT16_MAX, max(0, int(v)))


def _wrap_pi(a: float) -> float:
    return math.pi - (math.pi - a) % (2.0 * math.pi)


def _finite(*xs) -> bool:
    return all(np.all(np.isfinite(x)) for x in xs)


class MavlinkOutput:
    """MAVLink 2 frames from navigation epochs.

    Parameters
    ----------
    system_id : int, default 1
        MAVLink source system id, 1 … 255.
    component_id : int, default :data:`DEFAULT_COMPONENT_ID`
        MAVLink source component id, 0 … 255 (default
        ``MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY``).
    rates : mapping of str to float, optional
        Message name → Hz, merged over :data:`DEFAULT_RATES` (0 disables one).
    origin : (float, float, float), optional
        (lat rad, lon rad, alt m ellipsoidal) of the local frame of ODOMETRY and of
        GLOBAL_POSITION_INT ``relative_alt`` ("home"); None = the first epoch with a
        valid position.
    odometry_frame : str, default "LOCAL_NED"
        ``"LOCAL_NED"`` (x north, y east, z down from the origin) or ``"LOCAL_FRD"``
        (z down, x along azimuth ``frame_yaw``).
    frame_yaw : float, optional
        Azimuth (rad, from true north) of the LOCAL_FRD x axis; None = the heading of
        the epoch that set the origin.
    geoid_separation : float or callable, default 0
        Geoid undulation N (m, constant or callable (lat, lon) → m) for the MSL altitude
        of GLOBAL_POSITION_INT (alt_MSL = h − N). 0: no geoid model, MSL altitude =
        ellipsoidal height.
    rate_sigma : float, default 0.01
        1σ (rad/s) put in the angular-rate block of the ODOMETRY velocity covariance
        (the filter gives no rate covariance).
    quality_sigma_ref : float, default 5
        Horizontal 1σ (m) at which ODOMETRY quality is 50 %.
    gnss_present : bool, default False
        Declare a GNSS receiver in SYS_STATUS even while not aided.
    status_text : bool, default True
        Send STATUSTEXT/NAMED_VALUE_INT on status and FDI changes.

    Raises
    ------
    ValueError
        An id out of range, an unknown ``odometry_frame`` or an unknown message name in
        ``rates``.
    """

    def __init__(
        self,
        system_id: int = 1,
        component_id: int = DEFAULT_COMPONENT_ID,
        rates: Mapping[str, float] | None = None,
        *,
        origin: tuple[float, float, float] | None = None,
        odometry_frame: str = "LOCAL_NED",
        frame_yaw: float | None = None,
        geoid_separation=0.0,
        rate_sigma: float = 0.01,
        quality_sigma_ref: float = 5.0,
        gnss_present: bool = False,
        status_text: bool = True,
    ):
        if not (1 <= system_id <= 255 and 0 <= component_id <= 255):
            raise ValueError(f"system_id {system_id} must be 1..255, component_id {component_id} 0..255")
        if odometry_frame not in _FRAMES:
            raise ValueError(f"odometry_frame {odometry_frame!r}: expected one of {sorted(_FRAMES)}")
        r = dict(DEFAULT_RATES)
        for name, hz in (rates or {}).items():
            if name not in DEFAULT_RATES:
                raise ValueError(f"unknown MAVLink output message {name!r}; known: {sorted(DEFAULT_RATES)}")
            r[name] = hz
        self.rates = r
        self.scheduler = RateScheduler(r)
        self._sink = _Sink()
        self.mav = mavlink2.MAVLink(self._sink, srcSystem=system_id, srcComponent=component_id)
        self._enc = _SpecFactory()
        self._builders: dict = {}
        self.system_id, self.component_id = system_id, component_id
        self.odometry_frame = odometry_frame
        self.frame_yaw = frame_yaw
        self.geoid_separation = geoid_separation
        self.rate_sigma = float(rate_sigma)
        self.quality_sigma_ref = float(quality_sigma_ref)
        self.gnss_present = gnss_present
        self.status_text = status_text
        self._origin = None if origin is None else tuple(float(v) for v in origin)
        self._prev: tuple[int, int] | None = None
        self.reset_counter = 0
        self._baro_seen = False

    # ---- origin --------------------------------------------------------------------
    @property
    def origin(self) -> tuple[float, float, float] | None:
        return self._origin

    def set_origin(self, lat: float, lon: float, alt: float, yaw: float | None = None) -> None:
        """Set the local-frame origin / home (rad, rad, m) and optionally the FRD azimuth.

        Parameters
        ----------
        lat, lon : float
            WGS84 geodetic latitude and longitude of the origin, rad.
        alt : float
            Height of the origin above the WGS84 ellipsoid, m.
        yaw : float, optional
            Azimuth of the LOCAL_FRD x axis, rad from true north; None: unchanged.
        """
        self._origin = (float(lat), float(lon), float(alt))
        if yaw is not None:
            self.frame_yaw = float(yaw)

    def _take_origin(self, ep: NavEpoch) -> None:
        if self._origin is None and ep.position_valid:
            self._origin = (ep.lat, ep.lon, ep.alt)
        if self.frame_yaw is None and self._origin is not None and math.isfinite(ep.euler[2]):
            self.frame_yaw = float(ep.euler[2])

    def local_position(self, ep: NavEpoch) -> np.ndarray:
        """Position (m) of ``ep`` in the ODOMETRY frame (NaN without origin/position).

        Parameters
        ----------
        ep : NavEpoch
            Its position (lat, lon rad; alt m, ellipsoidal) and validity.

        Returns
        -------
        ndarray, shape (3,)
            North, east, down from the origin (LOCAL_NED), or the same rotated into
            LOCAL_FRD, m; NaN without an origin or a valid position.
        """
        if self._origin is None or not ep.position_valid:
            return np.full(3, np.nan)

        n, e, d = pymap3d.geodetic2ned(ep.lat, ep.lon, ep.alt, *self._origin, deg=False)
        p = np.array([n, e, d], dtype=np.float64)
        if self.odometry_frame == "LOCAL_FRD":
            p = self._r_frd().T @ p
        return p

    def _r_frd(self) -> np.ndarray:
        """Rotation C_f→n of the LOCAL_FRD frame (about down by frame_yaw)."""
        y = self.frame_yaw or 0.0
        c, s = math.cos(y), math.sin(y)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    # ---- per-epoch entry points -----------------------------------------------------
    def update(self, ep: NavEpoch) -> bytes:
        """All frames due at this epoch (scheduled + change events), concatenated.
        May be ``b""``. Each call advances the MAVLink sequence number per frame.

        Parameters
        ----------
        ep : NavEpoch
            The epoch the frames describe; its ``t`` (s) drives the schedule, its
            status and FDI bits the change events.

        Returns
        -------
        bytes
            The frames of :meth:`frames`, concatenated.
        """
        return b"".join(f for _, f in self.frames(ep))

    def frames(self, ep: NavEpoch) -> list[tuple[str, bytes]]:
        """(message name, MAVLink 2 frame) pairs due at this epoch, in sending order:
        scheduled messages in configuration order, then change events.

        Advances the rate schedule and the sequence number; the first epoch with a
        valid position sets the origin if none was given.

        Parameters
        ----------
        ep : NavEpoch
            The epoch the frames describe (SI units, NED, q_b→n).

        Returns
        -------
        list of (str, bytes)
            Message name and its frame; a change-event NAMED_VALUE_INT is left out when
            the scheduled NAMED_VALUE_INT group is due at the same epoch.
        """
        events = self._observe(ep)
        due = self.scheduler.due(ep.t)
        if "NAMED_VALUE_INT" in due:  # the scheduled group already carries RDN_FDI/RDN_STAT
            events = [m for m in events if m.get_type() != "NAMED_VALUE_INT"]
        out = []
        for name in due:
            out += [(name, self._send(m)) for m in self._specs(name, ep)]
        out += [(m.get_type(), self._send(m)) for m in events]
        return out

    def encode(self, name: str, ep: NavEpoch) -> bytes:
        """Frames of message ``name`` for ``ep`` now, regardless of the schedule.

        Parameters
        ----------
        name : str
            A message of :data:`DEFAULT_RATES`.
        ep : NavEpoch
            The epoch the message describes (SI units, NED, q_b→n).

        Returns
        -------
        bytes
            Its frames concatenated (``b""`` when there is nothing to send, e.g.
            GLOBAL_POSITION_INT without a valid position).

        Raises
        ------
        ValueError
            An unknown message name.
        """
        self._take_origin(ep)
        return b"".join(self._send(m) for m in self._specs(name, ep))

    def _send(self, msg) -> bytes:
        """One MAVLink 2 frame of ``msg`` (a :class:`_Spec` or a pymavlink message), with
        the next sequence number: the bytes of pymavlink's ``MAVLink.send`` (payload packed
        by the message's own struct, trailing zeros cut, X.25 CRC with CRC_EXTRA)."""
        mav = self.mav
        if not isinstance(msg, _Spec) or mav.signing.sign_outgoing:
            mav.send(msg if not isinstance(msg, _Spec) else msg.message())
            return self._sink.frames.pop()
        cls = msg.cls
        payload = cls.unpacker.pack(*_packer(cls)(msg.args))
        body = payload.rstrip(b"\0") or payload[:1]  # MAVLink 2: at least one byte
        mid = cls.id
        head = _HDR2.pack(253, len(body), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent, mid & 0xFFFF, mid >> 16)
        crc = mavlink2.x25crc(head[1:] + body + bytes((cls.crc_extra,))).crc
        frame = head + body + _CRC16.pack(crc)
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(frame)
        return frame

    # ---- change events --------------------------------------------------------------
    def _observe(self, ep: NavEpoch) -> list:
        """Track state changes; return the change-event messages (STATUSTEXT, NAMED_VALUE_INT)."""
        self._take_origin(ep)
        if math.isfinite(ep.baro_p):
            self._baro_seen = True
        prev = self._prev
        cur = (ep.status, ep.fdi)
        self._prev = cur
        if ep.status & _B.RESET or (prev is not None and ep.aligned and not prev[0] & _B.ALIGNED):
            self.reset_counter = (self.reset_counter + 1) & 0xFF
        if not self.status_text or prev == cur:
            return []
        ms = self._ms(ep)
        out = []
        pst, pfdi = prev if prev is not None else (0, 0)
        texts = self._change_texts(pst, ep.status, pfdi, ep.fdi, first=prev is None)
        out += [self._enc.statustext_encode(sev, txt.encode("ascii")[:50]) for sev, txt in texts]
        if prev is None or pfdi != ep.fdi:
            out.append(self._enc.named_value_int_encode(ms, NAMED_VALUE_NAMES["fdi"].encode(), _int32(ep.fdi)))
        if prev is None or pst != ep.status:
            out.append(self._enc.named_value_int_encode(ms, NAMED_VALUE_NAMES["status"].encode(), ep.status))
        return out

    @staticmethod
    def _change_texts(pst: int, st: int, pfdi: int, fdi: int, first: bool) -> list[tuple[int, str]]:
        out = []
        rise = st & ~pst
        fall = pst & ~st
        if first:
            out.append((_S.MAV_SEVERITY_INFO, f"redins nav: status 0x{st:04x} fdi 0x{fdi:08x}"))
        else:
            if rise & _B.ALIGNED:
                out.append((_S.MAV_SEVERITY_INFO, "redins nav: aligned"))
            if fall & _B.ALIGNED:
                out.append((_S.MAV_SEVERITY_CRITICAL, "redins nav: alignment lost"))
            if rise & _B.GNSS_AIDED:
                out.append((_S.MAV_SEVERITY_INFO, "redins nav: GNSS aiding on"))
            if fall & _B.GNSS_AIDED:
                out.append((_S.MAV_SEVERITY_WARNING, "redins nav: GNSS aiding lost, dead reckoning"))
            if rise & _B.FDI_ALARM:
                out.append((_S.MAV_SEVERITY_WARNING, "redins FDI: alarm, fault not isolated"))
            if rise & _B.UNISOLATED:
                out.append((_S.MAV_SEVERITY_CRITICAL, "redins FDI: fault cannot be isolated, nav invalid"))
            if fall & _B.UNISOLATED:
                out.append((_S.MAV_SEVERITY_NOTICE, "redins FDI: unisolated fault cleared"))
            if rise & _B.RESET:
                out.append((_S.MAV_SEVERITY_NOTICE, "redins nav: solution reset"))
        for bits, sev, word in ((fdi & ~pfdi, _S.MAV_SEVERITY_WARNING, "excluded"),
                                (pfdi & ~fdi, _S.MAV_SEVERITY_NOTICE, "restored")):
            if not bits:
                continue
            g, a = fdi_excluded(bits)
            parts = ([f"gyro {','.join(map(str, g))}"] if g else []) + ([f"accel {','.join(map(str, a))}"] if a else [])
            txt = f"redins FDI: {' '.join(parts)} {word}"
            if len(txt) > 50:
                txt = f"redins FDI: {len(g)} gyro {len(a)} accel {word}"
            out.append((sev, txt))
        return out

    # ---- message builders -----------------------------------------------------------
    @staticmethod
    def _ms(ep: NavEpoch) -> int:
        return round(ep.t * 1e3) & 0xFFFFFFFF

    @staticmethod
    def _us(ep: NavEpoch) -> int:
        return max(0, round(ep.t * 1e6))

    def messages(self, name: str, ep: NavEpoch) -> list:
        """pymavlink message objects of ``name`` for ``ep`` (empty if nothing to send,
        e.g. GLOBAL_POSITION_INT without a valid position, SCALED_PRESSURE without baro).

        Parameters
        ----------
        name, ep
            As :meth:`encode`.

        Returns
        -------
        list of pymavlink.dialects.v20.common.MAVLink_message
            The messages (NAMED_VALUE_INT gives one per value).

        Raises
        ------
        ValueError
            An unknown message name.
        """
        return [s.message() for s in self._specs(name, ep)]

    def _specs(self, name: str, ep: NavEpoch) -> list:
        """The messages of ``name`` for ``ep`` as :class:`_Spec` (what :meth:`_send` packs)."""
        build = self._builders.get(name)
        if build is None:
            build = getattr(self, "_msg_" + name.lower(), None)
            if build is None:
                raise ValueError(f"unknown MAVLink output message {name!r}")
            self._builders[name] = build
        return build(ep)

    def _msg_heartbeat(self, ep: NavEpoch) -> list:
        if not ep.aligned:
            state = _S.MAV_STATE_CALIBRATING
        elif ep.degraded or ep.status & _B.FDI_ALARM:
            state = _S.MAV_STATE_CRITICAL
        else:
            state = _S.MAV_STATE_ACTIVE
        return [self._enc.heartbeat_encode(_S.MAV_TYPE_ONBOARD_CONTROLLER, _S.MAV_AUTOPILOT_INVALID, 0,
                                          ep.status & 0xFFFF, state)]

    def _msg_attitude(self, ep: NavEpoch) -> list:
        r, p, h = (float(v) for v in ep.euler)
        w = ep.omega_b
        return [self._enc.attitude_encode(self._ms(ep), r, p, _wrap_pi(h) if math.isfinite(h) else h,
                                         float(w[0]), float(w[1]), float(w[2]))]

    def _msg_attitude_quaternion(self, ep: NavEpoch) -> list:
        q, w = ep.q, ep.omega_b
        return [self._enc.attitude_quaternion_encode(self._ms(ep), float(q[0]), float(q[1]), float(q[2]), float(q[3]),
                                                    float(w[0]), float(w[1]), float(w[2]), [1.0, 0.0, 0.0, 0.0])]

    def _msg_global_position_int(self, ep: NavEpoch) -> list:
        if not ep.position_valid:
            return []
        n_geoid = geoid_height(self.geoid_separation, ep.lat, ep.lon)
        home = self._origin[2] if self._origin is not None else ep.alt
        v = np.where(np.isfinite(ep.vel_ned), ep.vel_ned, 0.0) * 100.0
        h = ep.euler[2]
        hdg = round(math.degrees(h) * 100.0) % 36000 if math.isfinite(h) else _UINT16_MAX
        return [self._enc.global_position_int_encode(
            self._ms(ep),
            _clip(math.degrees(ep.lat) * 1e7, -900000000, 900000000),
            _clip(math.degrees(_wrap_pi(ep.lon)) * 1e7, -1800000000, 1800000000),
            _clip((ep.alt - n_geoid) * 1e3, -(2**31), 2**31 - 1),
            _clip((ep.alt - home) * 1e3, -(2**31), 2**31 - 1),
            _clip(v[0], -32768, 32767), _clip(v[1], -32768, 32767), _clip(v[2], -32768, 32767),
            hdg,
        )]

    def _msg_highres_imu(self, ep: NavEpoch) -> list:
        f, w = ep.f_b, ep.omega_b
        bits = 0
        if _finite(f):
            bits |= _S.HIGHRES_IMU_UPDATED_XACC | _S.HIGHRES_IMU_UPDATED_YACC | _S.HIGHRES_IMU_UPDATED_ZACC
        if _finite(w):
            bits |= _S.HIGHRES_IMU_UPDATED_XGYRO | _S.HIGHRES_IMU_UPDATED_YGYRO | _S.HIGHRES_IMU_UPDATED_ZGYRO
        if math.isfinite(ep.baro_p):
            bits |= _S.HIGHRES_IMU_UPDATED_ABS_PRESSURE
        if math.isfinite(ep.alt_baro):
            bits |= _S.HIGHRES_IMU_UPDATED_PRESSURE_ALT
        if math.isfinite(ep.baro_t):
            bits |= _S.HIGHRES_IMU_UPDATED_TEMPERATURE
        nan = math.nan
        return [self._enc.highres_imu_encode(
            self._us(ep), float(f[0]), float(f[1]), float(f[2]), float(w[0]), float(w[1]), float(w[2]),
            nan, nan, nan, ep.baro_p / 100.0, nan, ep.alt_baro, ep.baro_t, bits, 0)]

    def _msg_scaled_pressure(self, ep: NavEpoch) -> list:
        if not math.isfinite(ep.baro_p):
            return []
        temp = _clip(ep.baro_t * 100.0, -32767, 32767) if math.isfinite(ep.baro_t) else 0
        return [self._enc.scaled_pressure_encode(self._ms(ep), ep.baro_p / 100.0, 0.0, temp, 0)]

    def odometry_quality(self, ep: NavEpoch) -> int:
        """ODOMETRY quality: −1 not aligned; 0 unknown σ; else 100·σ_ref/(σ_ref+σ_h) in
        1..100, at most 50 while DEGRADED or FDI_ALARM.

        Parameters
        ----------
        ep : NavEpoch
            Its alignment, ``sigma_pos`` (m) and status bits.

        Returns
        -------
        int
            The quality, percent (−1 … 100); σ_h = hypot(σN, σE), m.
        """
        if not ep.aligned:
            return -1
        sh = math.hypot(ep.sigma_pos[0], ep.sigma_pos[1])
        if not math.isfinite(sh):
            return 0
        q = _clip(100.0 * self.quality_sigma_ref / (self.quality_sigma_ref + sh), 1, 100)
        if ep.status & (_B.DEGRADED | _B.FDI_ALARM):
            q = min(q, 50)
        return q

    def odometry_covariances(self, ep: NavEpoch) -> tuple[np.ndarray, np.ndarray]:
        """(pose 6×6, velocity 6×6) covariance in the ODOMETRY frames: pose in frame_id
        (x, y, z, roll, pitch, yaw), velocity in child frame BODY_FRD (vx, vy, vz, rates).

        Parameters
        ----------
        ep : NavEpoch
            Its ``sigma_pos`` (m), ``sigma_att`` (rad), ``sigma_vel`` (m/s) and
            attitude ``q``.

        Returns
        -------
        pose : ndarray, shape (6, 6)
            diag(σ_pos²) (m², rotated into LOCAL_FRD for that frame) and diag(σ_att²)
            (rad²); zero cross terms.
        vel : ndarray, shape (6, 6)
            Cᵀ diag(σ_vel²) C (m²/s², C = C_b→n; NaN without a finite attitude) and
            ``rate_sigma``² · I (rad²/s²).
        """
        pose = np.zeros((6, 6))
        pn = np.diag(ep.sigma_pos**2)
        if self.odometry_frame == "LOCAL_FRD":
            r = self._r_frd()
            pn = r.T @ pn @ r
        pose[:3, :3] = pn
        pose[3:, 3:] = np.diag(ep.sigma_att**2)
        vel = np.zeros((6, 6))
        if _finite(ep.q):
            c = quat_to_dcm(np.ascontiguousarray(ep.q / np.linalg.norm(ep.q)))  # C_b→n
            vel[:3, :3] = c.T @ np.diag(ep.sigma_vel**2) @ c
        else:
            vel[:3, :3] = np.nan
        vel[3:, 3:] = np.eye(3) * self.rate_sigma**2
        return pose, vel

    def _odometry_cov_ned(self, ep: NavEpoch, c) -> tuple[list[float], list[float]]:
        """The two 21-value upper triangles of :meth:`odometry_covariances` for the
        LOCAL_NED frame, formed element by element (the ODOMETRY of every 50 Hz epoch:
        no 6×6 arrays); ``c`` C_b→n, or None without a valid attitude."""
        pc = [0.0] * 21
        for d, v in zip(_DIAG6[:3], ep.sigma_pos):
            pc[d] = float(v) * float(v)
        for d, v in zip(_DIAG6[3:], ep.sigma_att):
            pc[d] = float(v) * float(v)
        vc = [0.0] * 21
        if c is None:
            vc[0] = math.nan
        else:
            s2 = [float(v) * float(v) for v in ep.sigma_vel]
            cl = c.tolist()
            for i, j, d in _VEL_TRIU:  # (Cᵀ diag(σ²) C)_ij
                vc[d] = sum(cl[k][i] * s2[k] * cl[k][j] for k in range(3))
        r2 = self.rate_sigma**2
        for d in _DIAG6[3:]:
            vc[d] = r2
        return pc, vc

    def _msg_odometry(self, ep: NavEpoch) -> list:
        p = self.local_position(ep)
        q = ep.q
        c = None
        if _finite(q):
            qn = q / math.sqrt(float(q[0]) ** 2 + float(q[1]) ** 2 + float(q[2]) ** 2 + float(q[3]) ** 2)
            c = quat_to_dcm(np.ascontiguousarray(qn))
            v_b = c.T @ ep.vel_ned
            if self.odometry_frame == "LOCAL_FRD":
                y = self.frame_yaw or 0.0
                q_fn = np.array([math.cos(y / 2), 0.0, 0.0, math.sin(y / 2)])  # q_f→n
                qn = quat_mul(quat_conj(q_fn), qn)  # q_b→f
        else:
            qn, v_b = np.full(4, np.nan), np.full(3, np.nan)
        if self.odometry_frame == "LOCAL_NED":
            pc, vc = self._odometry_cov_ned(ep, c)
        else:
            pose, vel = self.odometry_covariances(ep)
            pc, vc = covariance_upper_triangle(pose), covariance_upper_triangle(vel)
        if not all(map(math.isfinite, pc)):
            pc = [math.nan] + [0.0] * 20
        if not all(map(math.isfinite, vc)):
            vc = [math.nan] + [0.0] * 20
        w = ep.omega_b
        return [self._enc.odometry_encode(
            self._us(ep), _FRAMES[self.odometry_frame], _S.MAV_FRAME_BODY_FRD,
            float(p[0]), float(p[1]), float(p[2]), [float(x) for x in qn],
            float(v_b[0]), float(v_b[1]), float(v_b[2]), float(w[0]), float(w[1]), float(w[2]),
            pc, vc, self.reset_counter, _S.MAV_ESTIMATOR_TYPE_GPS_INS, self.odometry_quality(ep))]

    def _sensor_bits(self, ep: NavEpoch) -> tuple[int, int, int]:
        present = _SENSOR_GYRO | _SENSOR_ACCEL | _SENSOR_AHRS
        if self._baro_seen or math.isfinite(ep.baro_p) or ep.status & _B.BARO_AIDED:
            present |= _SENSOR_BARO
        if self.gnss_present or ep.status & _B.GNSS_AIDED:
            present |= _SENSOR_GPS
        if ep.status & _B.MAG_AIDED:
            present |= _SENSOR_MAG
        health = 0
        fdi = int(ep.fdi)
        uni = ep.unisolated
        if fdi & 0xFFFF == 0 and not fdi >> 32 & 1 and not (uni and not fdi >> 33 & 1):
            health |= _SENSOR_GYRO
        if (fdi >> 16) & 0xFFFF == 0 and not fdi >> 33 & 1:
            health |= _SENSOR_ACCEL
        if ep.aligned and not ep.status & _B.FDI_ALARM and not uni:
            health |= _SENSOR_AHRS
        if math.isfinite(ep.baro_p):
            health |= _SENSOR_BARO
        if ep.status & _B.GNSS_AIDED:
            health |= _SENSOR_GPS
        if ep.status & _B.MAG_AIDED:
            health |= _SENSOR_MAG
        return present, present, health & present

    def _msg_sys_status(self, ep: NavEpoch) -> list:
        present, enabled, health = self._sensor_bits(ep)
        hv = ep.health_value
        ok, lost = hv("packets_ok"), hv("gaps")
        bad = hv("bad_crc") + hv("bad_length") + hv("bad_other")
        drop = _clip(10000.0 * (lost + bad) / (ok + lost + bad), 0, 10000) if ok + lost + bad else 0
        return [self._enc.sys_status_encode(
            present, enabled, health, 0, _UINT16_MAX, -1, -1, drop, _sat16(bad),
            _sat16(lost), _sat16(hv("restarts")), ep.fdi & 0xFFFF, ep.fdi >> 16)]

    def _msg_named_value_int(self, ep: NavEpoch) -> list:
        ms = self._ms(ep)
        vals = [("fdi", ep.fdi), ("status", ep.status)] + [(k, ep.health_value(k)) for k in HEALTH_KEYS]
        return [self._enc.named_value_int_encode(ms, NAMED_VALUE_NAMES[k].encode(), _int32(v)) for k, v in vals]


class MavlinkEncoder(OutputEncoder):
    """MAVLink 2 as an output protocol (kind ``mavlink``): the frames due at an epoch in
    one datagram, or one datagram per frame (``per_frame``). Packs float32 fields: the
    server sets values beyond the float32 range to NaN first.

    Parameters
    ----------
    out : MavlinkOutput
        The frame builder; its scheduler is the encoder's.
    per_frame : bool, default False
        One datagram per MAVLink frame instead of one per epoch.
    """

    name = "mavlink"
    float32 = True

    def __init__(self, out: MavlinkOutput, per_frame: bool = False):
        self.out, self.per_frame = out, per_frame
        self.scheduler = out.scheduler
        self.due_by = self.scheduler.any_due_by  # (the protocol's look ahead, one call less)

    @classmethod
    def from_config(cls, cfg) -> "MavlinkEncoder":
        """The encoder of one ``kind = "mavlink"`` destination (GNSS declared present in
        SYS_STATUS).

        Parameters
        ----------
        cfg : redins.realtime.config.DestinationConfig
            Its ``[[outputs]]`` table: ``system_id``, ``component_id`` (None:
            :data:`DEFAULT_COMPONENT_ID`), ``rates``, ``odometry_frame``, ``per_frame``.

        Returns
        -------
        MavlinkEncoder
            The configured encoder.

        Raises
        ------
        ValueError
            An id out of range, an unknown frame or message name.
        """
        comp = DEFAULT_COMPONENT_ID if cfg.component_id is None else cfg.component_id
        return cls(MavlinkOutput(cfg.system_id, comp, rates=cfg.rates, odometry_frame=cfg.odometry_frame,
                                 gnss_present=True), cfg.per_frame)

    def encode(self, epoch: NavEpoch) -> list[bytes]:
        """The datagrams due at ``epoch``.

        Parameters
        ----------
        epoch : NavEpoch
            The epoch the frames describe (float32 range: see the class).

        Returns
        -------
        list of bytes
            One datagram per frame (``per_frame``), else one with every frame due, or
            none when nothing is due.
        """
        if self.per_frame:
            return [f for _, f in self.out.frames(epoch)]
        b = self.out.update(epoch)
        return [b] if b else []
