"""Binary navigation output packet: navigation computer → on-board computers.

The byte-by-byte format is specified in ``docs/wire-formats.md`` ("Navigation output
packet"); this module is its reference implementation. Summary:

* one packet = 18-byte header + 182-byte payload + CRC-32 = 204 bytes, packed,
  little-endian; the header has the sensor bus's layout (``redins.io.bus``) with its own
  sync word ``EB 91``: sync, version 1, type 1 (navigation solution), payload length
  (uint16), sequence number (uint32, +1 per packet, wraps), ``t_us`` (uint64 µs since the
  start of the run = the epoch's time of validity);
* payload: UTC time (float64 s), latitude/longitude (float64 rad), ellipsoidal height
  (float64 m), status bits, FDI bits, barometric altitude, NED velocity, quaternion
  q_b→n, Euler angles, body rates, specific force, 1σ of position/velocity/attitude,
  barometer pressure and temperature (float32, SI), eight health counters (uint32);
* CRC-32/ISO-HDLC over header + payload (the sensor bus's CRC, :func:`redins.io.bus.crc32`).

:func:`decode_nav` checks one packet and never raises on any input; :class:`NavDecoder`
finds packets in a byte stream. Both count every rejection in :class:`NavStats`.
"""

from __future__ import annotations

import math
import struct
import zlib
from collections.abc import Mapping
from dataclasses import asdict, dataclass

import numpy as np

from redins.io.bus import crc32
from redins.outputs import HEALTH_KEYS, NavEpoch, RateScheduler
from redins.outputs.encoders import OutputEncoder

__all__ = [
    "NavPacketEncoder",
    "SYNC",
    "VERSION",
    "PT_NAV",
    "HEADER_SIZE",
    "PAYLOAD_SIZE",
    "CRC_SIZE",
    "FRAME_SIZE",
    "NavStats",
    "encode_nav",
    "encode_nav_block",
    "nav_frame",
    "health_bytes",
    "decode_nav",
    "nav_reject_reason",
    "NavDecoder",
]

SYNC = b"\xeb\x91"
"""Sync word of navigation output packets (the sensor bus uses ``EB 90``)."""
VERSION = 1
PT_NAV = 1
"""Packet type 1: navigation solution."""
HEADER_SIZE = 18
CRC_SIZE = 4

_HEADER = struct.Struct("<2sBBHIQ")
_PAYLOAD = struct.Struct("<dddd HI f 3f 4f 3f 3f 3f 3f 3f 3f f f 8I")
_P_HEAD = struct.Struct("<ddddHI")  # encoder: float64s and bit fields, then 28 float32, then health
_P_HEALTH = struct.Struct("<8I")
_CRC = struct.Struct("<I")
_N_F32 = 28
assert _P_HEAD.size + 4 * _N_F32 + _P_HEALTH.size == _PAYLOAD.size
PAYLOAD_SIZE = _PAYLOAD.size
FRAME_SIZE = HEADER_SIZE + PAYLOAD_SIZE + CRC_SIZE
assert _HEADER.size == HEADER_SIZE and PAYLOAD_SIZE == 182 and FRAME_SIZE == 204

_M32 = 0xFFFFFFFF

# The same layout as a numpy structured dtype (block encoder).
_NAV_DT = np.dtype(
    [
        ("sync", "u1", (2,)),
        ("version", "u1"),
        ("ptype", "u1"),
        ("length", "<u2"),
        ("seq", "<u4"),
        ("t_us", "<u8"),
        ("time_unix", "<f8"),
        ("lat", "<f8"),
        ("lon", "<f8"),
        ("alt", "<f8"),
        ("status", "<u2"),
        ("fdi", "<u4"),
        ("alt_baro", "<f4"),
        ("vel_ned", "<f4", (3,)),
        ("q", "<f4", (4,)),
        ("euler", "<f4", (3,)),
        ("omega_b", "<f4", (3,)),
        ("f_b", "<f4", (3,)),
        ("sigma_pos", "<f4", (3,)),
        ("sigma_vel", "<f4", (3,)),
        ("sigma_att", "<f4", (3,)),
        ("baro_p", "<f4"),
        ("baro_t", "<f4"),
        ("health", "<u4", (len(HEALTH_KEYS),)),
        ("crc", "<u4"),
    ]
)
assert _NAV_DT.itemsize == FRAME_SIZE

REJECT_REASONS = ("truncated", "bad_sync", "bad_version", "unknown_type", "bad_length", "bad_crc", "trailing")


@dataclass
class NavStats:
    """Counters of navigation-packet decoding.

    :func:`decode_nav` increments ``packets_ok`` or exactly one of the rejection
    counters per call. :class:`NavDecoder` (a stream) also counts ``bad_sync_bytes``
    (bytes outside valid packets) and sequence defects.

    Attributes
    ----------
    packets_ok : int
        Valid packets decoded.
    truncated, bad_sync, bad_version, unknown_type, bad_length, bad_crc, trailing : int
        Rejections by reason (:func:`nav_reject_reason`); ``trailing`` by
        :func:`decode_nav` only.
    bad_sync_bytes : int
        Bytes outside valid packets (stream only).
    gaps : int
        Sequence numbers skipped (forward jumps), stream only.
    out_of_order : int
        Packets whose seq is not ahead of the previous one, stream only.
    """

    packets_ok: int = 0
    truncated: int = 0
    """fewer bytes than the header / the frame needs"""
    bad_sync: int = 0
    bad_version: int = 0
    unknown_type: int = 0
    bad_length: int = 0
    """length field ≠ 182"""
    bad_crc: int = 0
    trailing: int = 0
    """decode_nav only: bytes after the frame (a datagram must hold exactly one packet)"""
    bad_sync_bytes: int = 0
    gaps: int = 0
    """sequence numbers skipped (forward jumps), stream only"""
    out_of_order: int = 0
    """packets whose seq is not ahead of the previous one (duplicate, late, restart), stream only"""

    @property
    def rejected(self) -> int:
        return sum(getattr(self, r) for r in REJECT_REASONS)

    def as_dict(self) -> dict[str, int]:
        """The counters by name.

        Returns
        -------
        dict of str to int
            Every field of the dataclass, in declaration order.
        """
        return asdict(self)


# ---------------------------------------------------------------------------------------
# Encoding
# ---------------------------------------------------------------------------------------
def _t_us(t: float) -> int:
    if not (math.isfinite(t) and t >= 0.0):
        raise ValueError(f"epoch time t={t} s: must be finite and >= 0")
    v = round(t * 1e6)
    if v > 0xFFFFFFFFFFFFFFFF:
        raise ValueError(f"epoch time t={t} s does not fit uint64 µs")
    return v


def _health_list(health: Mapping) -> list[int]:
    return [int(health.get(k, 0)) & _M32 for k in HEALTH_KEYS]


def encode_nav(epoch: NavEpoch, seq: int) -> bytes:
    """One navigation packet (204 bytes) for ``epoch`` with sequence number ``seq``
    (reduced modulo 2**32). Floats are stored as given (NaN = not available); float32
    fields are rounded to nearest (beyond the float32 range: ±inf).

    Parameters
    ----------
    epoch : NavEpoch
        The navigation epoch (SI units, NED, q_b→n).
    seq : int
        Sequence number (reduced modulo 2**32).

    Returns
    -------
    bytes
        The packet, :data:`FRAME_SIZE` bytes (``docs/wire-formats.md``).

    Raises
    ------
    ValueError
        Only for a negative or non-finite ``epoch.t``, or one beyond uint64 µs.
    """
    e = epoch
    with np.errstate(over="ignore"):  # |x| > float32 max → ±inf, as numpy casts
        f32 = np.array([e.alt_baro, *e.vel_ned, *e.q, *e.euler, *e.omega_b, *e.f_b,
                        *e.sigma_pos, *e.sigma_vel, *e.sigma_att, e.baro_p, e.baro_t], dtype="<f4")
    return nav_frame(seq, _t_us(e.t), e.time_unix, e.lat, e.lon, e.alt, e.status, e.fdi, f32.tobytes(),
                     health_bytes(e.health))


def health_bytes(health: Mapping) -> bytes:
    """The packet's eight health counters (:data:`HEALTH_KEYS` order) as bytes.

    Parameters
    ----------
    health : mapping of str to int
        Counters by :data:`HEALTH_KEYS` name; a missing key is 0, each value is taken
        modulo 2**32.

    Returns
    -------
    bytes
        32 bytes, eight little-endian uint32.
    """
    return _P_HEALTH.pack(*_health_list(health))


def nav_frame(seq: int, t_us: int, time_unix: float, lat: float, lon: float, alt: float, status: int, fdi: int,
              f32: bytes, health: bytes) -> bytes:
    """One packet from its fields: ``f32`` the 28 float32 values (112 bytes: alt_baro,
    vel_ned, q, euler, omega_b, f_b, sigma_pos, sigma_vel, sigma_att, baro_p, baro_t),
    ``health`` :func:`health_bytes`. What :func:`encode_nav` writes; for encoders that
    hold an epoch's values as arrays rather than a :class:`NavEpoch`.

    Parameters
    ----------
    seq : int
        Sequence number (reduced modulo 2**32).
    t_us : int
        Time of validity, µs since the start of the run (uint64).
    time_unix : float
        UTC, POSIX s (NaN: unknown).
    lat, lon : float
        WGS84 geodetic latitude and longitude, rad.
    alt : float
        Height above the WGS84 ellipsoid, m.
    status : int
        Status bits (the low 16 are written).
    fdi : int
        FDI exclusion bits (the low 32 are written).
    f32 : bytes
        The 28 little-endian float32 values (112 bytes).
    health : bytes
        :func:`health_bytes` (32 bytes).

    Returns
    -------
    bytes
        The packet with its CRC-32, :data:`FRAME_SIZE` bytes when the inputs have the
        sizes above.
    """
    body = b"".join((_HEADER.pack(SYNC, VERSION, PT_NAV, PAYLOAD_SIZE, int(seq) & _M32, t_us),
                     _P_HEAD.pack(time_unix, lat, lon, alt, status & 0xFFFF, fdi & _M32), f32, health))
    return body + _CRC.pack(zlib.crc32(body))


class NavPacketEncoder(OutputEncoder):
    """The binary navigation packet as an output protocol (kind ``nav``): one packet per
    epoch due, at ``rate_hz`` (None = every epoch), sequence numbers 0, 1, … (mod 2**32).

    :meth:`encode_values` is the server's path (the packet's fields from its value row,
    sent before the epoch's :class:`NavEpoch` exists); :meth:`encode` takes a NavEpoch.
    Both write the same bytes for the same values (:func:`nav_frame`).

    Parameters
    ----------
    rate_hz : float, optional
        Packet rate, Hz; None: every epoch.
    """

    name = "nav"
    from_values = True

    def __init__(self, rate_hz: float | None = None):
        self.scheduler = RateScheduler({"NAV": math.inf if rate_hz is None else rate_hz})
        self.due_by = self.scheduler.any_due_by  # (the protocol's look ahead, one call less)
        self.seq = 0

    @classmethod
    def from_config(cls, cfg) -> "NavPacketEncoder":
        """The encoder of one ``kind = "nav"`` destination.

        Parameters
        ----------
        cfg : redins.realtime.config.DestinationConfig
            Its ``[[outputs]]`` table (``rate_hz``).

        Returns
        -------
        NavPacketEncoder
            The configured encoder, sequence numbers from 0.
        """
        return cls(cfg.rate_hz)

    def encode(self, epoch: NavEpoch) -> list[bytes]:
        """The packet due at ``epoch``, if one is (the sequence number then advances).

        Parameters
        ----------
        epoch : NavEpoch
            The epoch to pack (SI units, NED, q_b→n; ``t`` ≥ 0 s).

        Returns
        -------
        list of bytes
            One :func:`encode_nav` packet, or none when none is due.

        Raises
        ------
        ValueError
            A negative or non-finite ``epoch.t``.
        """
        if not self.scheduler.due(epoch.t):
            return []
        pk = encode_nav(epoch, self.seq)
        self.seq = (self.seq + 1) & _M32
        return [pk]

    def encode_values(self, t: float, lat: float, lon: float, alt: float, status: int, fdi: int, f32: bytes,
                      health: bytes) -> bytes | None:
        """The packet due at epoch time ``t`` (s) from its fields (see :func:`nav_frame`;
        no ``time_unix``: NaN), or None when none is due. The sequence number advances
        only for a packet written.

        Parameters
        ----------
        t : float
            Epoch time of validity, s since the start of the run (finite, ≥ 0).
        lat, lon, alt, status, fdi, f32, health
            As :func:`nav_frame` (rad, rad, m ellipsoidal, bits, bits, 112 bytes of
            float32, 32 bytes of counters).

        Returns
        -------
        bytes or None
            The packet, or None when none is due.

        Raises
        ------
        ValueError
            A negative or non-finite ``t`` (when a packet is due).
        """
        if not self.scheduler.due(t):
            return None
        pk = nav_frame(self.seq, _t_us(t), math.nan, lat, lon, alt, status, fdi, f32, health)
        self.seq = (self.seq + 1) & _M32
        return pk


def encode_nav_block(arrays: Mapping, seq0: int = 0, health: Mapping | None = None) -> bytes:
    """Packets for m epochs at once, sequence numbers seq0, seq0+1, … (mod 2**32).

    ``arrays`` holds NavEpoch field names with leading dimension m (e.g. the result of
    :func:`redins.outputs.nav_arrays_from_columns`): ``t`` (m,) s and any of ``lat``,
    ``lon``, ``alt``, ``time_unix``, ``alt_baro``, ``baro_p``, ``baro_t`` (m,),
    ``vel_ned``/``euler``/``omega_b``/``f_b``/``sigma_*`` (m, 3), ``q`` (m, 4), ``fdi``,
    ``status`` (m,) ints; missing float fields are NaN, missing ints 0 (a negative
    ``status`` counts as 0). ``health`` (one dict) is written into every packet. The bytes
    are identical to ``b"".join(encode_nav(epoch_i, seq0 + i))``.

    Parameters
    ----------
    arrays : mapping of str to array_like
        The fields above, SI units (lat/lon rad, angles rad, NED, q_b→n); ``t`` required.
    seq0 : int, default 0
        Sequence number of the first packet.
    health : mapping of str to int, optional
        Health counters written into every packet (:func:`health_bytes`); None: zeros.

    Returns
    -------
    bytes
        m packets of :data:`FRAME_SIZE` bytes, concatenated.

    Raises
    ------
    ValueError
        A time that is not finite or is negative.
    """
    t = np.atleast_1d(np.asarray(arrays["t"], dtype=np.float64))
    m = t.shape[0]
    if m and not (np.all(np.isfinite(t)) and t.min() >= 0.0):
        raise ValueError("epoch times t must be finite and >= 0")
    rec = np.zeros(m, dtype=_NAV_DT)
    rec["sync"] = np.frombuffer(SYNC, dtype=np.uint8)
    rec["version"] = VERSION
    rec["ptype"] = PT_NAV
    rec["length"] = PAYLOAD_SIZE
    rec["seq"] = (np.arange(m, dtype=np.int64) + (int(seq0) & _M32)) & _M32
    rec["t_us"] = np.rint(t * 1e6).astype(np.uint64)
    with np.errstate(over="ignore", invalid="ignore"):  # float32 overflow → ±inf, as encode_nav
        for name in ("time_unix", "lat", "lon", "alt", "alt_baro", "baro_p", "baro_t"):
            rec[name] = np.asarray(arrays[name], dtype=np.float64) if name in arrays else np.nan
        for name, n in (("vel_ned", 3), ("q", 4), ("euler", 3), ("omega_b", 3), ("f_b", 3),
                        ("sigma_pos", 3), ("sigma_vel", 3), ("sigma_att", 3)):
            rec[name] = np.asarray(arrays[name], dtype=np.float64).reshape(m, n) if name in arrays else np.nan
        if "euler" in arrays:  # heading in [0, 2π) as NavEpoch normalises it
            h = np.asarray(arrays["euler"], dtype=np.float64).reshape(m, 3)[:, 2]
            rec["euler"][:, 2] = np.mod(h, 2.0 * np.pi)
    if "status" in arrays:
        s = np.asarray(arrays["status"], dtype=np.int64)
        rec["status"] = np.where(s < 0, 0, s & 0xFFFF)
    if "fdi" in arrays:
        rec["fdi"] = np.asarray(arrays["fdi"], dtype=np.int64) & _M32
    rec["health"] = np.array(_health_list(health or {}), dtype=np.uint32)
    raw = rec.view(np.uint8).reshape(m, FRAME_SIZE)
    for j in range(m):
        rec["crc"][j] = crc32(raw[j, : FRAME_SIZE - CRC_SIZE])
    return rec.tobytes()


# ---------------------------------------------------------------------------------------
# Decoding
# ---------------------------------------------------------------------------------------
def nav_reject_reason(data) -> str | None:
    """Why ``data`` is not exactly one valid navigation packet (None if it is).

    Checks, in this order: at least 6 bytes (``truncated``), sync (``bad_sync``), version
    (``bad_version``), type (``unknown_type``), length field = 182 (``bad_length``), whole
    frame present (``truncated``), CRC (``bad_crc``), no bytes after the frame
    (``trailing``). Never raises on bytes-like input.

    Parameters
    ----------
    data : bytes-like
        The candidate packet; an object without the buffer protocol counts as
        ``truncated``.

    Returns
    -------
    str or None
        One of the :class:`NavStats` rejection names, or None for a valid packet.
    """
    try:
        b = memoryview(data).cast("B")
    except TypeError:
        return "truncated"
    n = len(b)
    if n < 6:
        return "truncated"
    if bytes(b[0:2]) != SYNC:
        return "bad_sync"
    if b[2] != VERSION:
        return "bad_version"
    if b[3] != PT_NAV:
        return "unknown_type"
    if b[4] | (b[5] << 8) != PAYLOAD_SIZE:
        return "bad_length"
    if n < FRAME_SIZE:
        return "truncated"
    crc = int.from_bytes(b[FRAME_SIZE - CRC_SIZE:FRAME_SIZE], "little")
    if crc32(b[: FRAME_SIZE - CRC_SIZE]) != crc:
        return "bad_crc"
    if n > FRAME_SIZE:
        return "trailing"
    return None


def _unpack(b) -> dict:
    _, _, _, _, seq, t_us = _HEADER.unpack_from(b, 0)
    v = _PAYLOAD.unpack_from(b, HEADER_SIZE)
    f = lambda i, n: np.array(v[i:i + n], dtype=np.float64)  # noqa: E731
    return {
        "seq": seq,
        "t_us": t_us,
        "t": t_us * 1e-6,
        "time_unix": v[0],
        "lat": v[1],
        "lon": v[2],
        "alt": v[3],
        "status": v[4],
        "fdi": v[5],
        "alt_baro": v[6],
        "vel_ned": f(7, 3),
        "q": f(10, 4),
        "euler": f(14, 3),
        "omega_b": f(17, 3),
        "f_b": f(20, 3),
        "sigma_pos": f(23, 3),
        "sigma_vel": f(26, 3),
        "sigma_att": f(29, 3),
        "baro_p": v[32],
        "baro_t": v[33],
        "health": dict(zip(HEALTH_KEYS, v[34:42])),
    }


def decode_nav(data, stats: NavStats | None = None) -> dict | None:
    """Decode exactly one navigation packet; None if it is not a valid one.

    The result has the NavEpoch field names (SI; float32 fields widened to float64) plus
    ``seq`` and ``t_us``; ``NavEpoch.from_dict(result)`` rebuilds an epoch. If ``stats``
    is given, ``packets_ok`` or the one counter named by :func:`nav_reject_reason` is
    incremented. Never raises on any bytes-like input.

    Parameters
    ----------
    data : bytes-like
        Exactly one packet.
    stats : NavStats, optional
        Counters to increment.

    Returns
    -------
    dict or None
        The packet's fields (``t`` s from ``t_us``; ``health`` a dict by
        :data:`HEALTH_KEYS`), or None for an invalid packet.
    """
    reason = nav_reject_reason(data)
    if reason is not None:
        if stats is not None:
            setattr(stats, reason, getattr(stats, reason) + 1)
        return None
    if stats is not None:
        stats.packets_ok += 1
    return _unpack(bytes(memoryview(data).cast("B")))


class NavDecoder:
    """Navigation packets from a byte stream (TCP, serial) or from datagrams.

    ``feed`` takes arbitrary chunks (packets may be split anywhere; an incomplete packet
    is carried over); ``feed_datagram`` takes one datagram of whole packets. At each sync
    word the checks of :func:`nav_reject_reason` are applied as bytes arrive; a failing
    candidate counts one rejection and gives up only its first byte, so a valid packet
    behind garbage is always found. Every valid packet is delivered (with ``gap_before``
    = sequence numbers skipped just before it); backwards or repeated sequence numbers
    count in ``out_of_order``. Never raises on any byte content.
    """

    def __init__(self):
        self.stats = NavStats()
        self._buf = bytearray()
        self._last_seq: int | None = None

    @property
    def pending(self) -> int:
        return len(self._buf)

    def feed(self, data) -> list[dict]:
        """Take the next chunk of a byte stream.

        Parameters
        ----------
        data : bytes-like
            Any number of bytes; a packet may be split across chunks.

        Returns
        -------
        list of dict
            The packets completed by this chunk (:func:`decode_nav` fields plus
            ``gap_before``); an incomplete one is carried over.
        """
        self._buf += bytes(memoryview(data).cast("B"))
        return self._run(final=False)

    def feed_datagram(self, data) -> list[dict]:
        """Take one datagram of whole packets (the bytes carried over from :meth:`feed`
        are left aside and kept).

        Parameters
        ----------
        data : bytes-like
            The datagram; an incomplete packet at its end is rejected, not carried over.

        Returns
        -------
        list of dict
            Its valid packets (:func:`decode_nav` fields plus ``gap_before``).
        """
        keep, self._buf = self._buf, bytearray(memoryview(data).cast("B"))
        try:
            return self._run(final=True)
        finally:
            self._buf = keep

    def flush(self) -> list[dict]:
        """End of stream: the carried-over bytes can only be rejected.

        Returns
        -------
        list of dict
            Packets found in the carried-over bytes: none after :meth:`feed`, which
            delivers every complete packet; the carried-over bytes are counted as
            rejected (``truncated``) and as ``bad_sync_bytes``.
        """
        return self._run(final=True)

    def _reject(self, reason: str) -> None:
        setattr(self.stats, reason, getattr(self.stats, reason) + 1)

    def _run(self, final: bool) -> list[dict]:
        buf, out, i, st = self._buf, [], 0, self.stats
        n = len(buf)
        while True:
            j = buf.find(SYNC, i)
            if j < 0:
                # keep a trailing first sync byte that the next chunk may complete
                stop = n - 1 if (not final and n > i and buf[n - 1] == SYNC[0]) else n
                st.bad_sync_bytes += stop - i
                i = stop
                break
            st.bad_sync_bytes += j - i
            i = j
            if n - i < 6:
                if final:
                    self._reject("truncated")
                    st.bad_sync_bytes += 1
                    i += 1
                    continue
                break
            reason = None
            if buf[i + 2] != VERSION:
                reason = "bad_version"
            elif buf[i + 3] != PT_NAV:
                reason = "unknown_type"
            elif buf[i + 4] | (buf[i + 5] << 8) != PAYLOAD_SIZE:
                reason = "bad_length"
            elif n - i < FRAME_SIZE:
                if not final:
                    break
                reason = "truncated"
            else:
                crc = int.from_bytes(buf[i + FRAME_SIZE - CRC_SIZE:i + FRAME_SIZE], "little")
                if crc32(buf[i:i + FRAME_SIZE - CRC_SIZE]) != crc:
                    reason = "bad_crc"
            if reason is not None:
                self._reject(reason)
                st.bad_sync_bytes += 1
                i += 1
                continue
            d = _unpack(bytes(buf[i:i + FRAME_SIZE]))
            gap = 0
            if self._last_seq is not None:
                delta = (d["seq"] - self._last_seq - 1) & _M32
                if delta < 0x80000000:
                    gap = delta
                    st.gaps += delta
                else:
                    st.out_of_order += 1
            self._last_seq = d["seq"]
            d["gap_before"] = gap
            st.packets_ok += 1
            out.append(d)
            i += FRAME_SIZE
        del buf[:i]
        return out

