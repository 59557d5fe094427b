"""Sensor-bus packets: sensor block → navigation computer.

The byte-by-byte format is specified in ``docs/wire-formats.md`` ("Sensor-bus packets");
this module is its reference implementation. Summary:

* every packet (frame) = 18-byte header + payload + CRC-32, packed, little-endian;
* header: sync ``EB 90``, version 1, type, payload length (uint16), sequence number
  (uint32, one counter per packet type), ``t_us`` (uint64, µs since the unit's start);
* CRC-32/ISO-HDLC over header + payload, appended little-endian;
* types: IMU sample (1), baro (2), magnetometer (3), GNSS (4), airspeed (5).

Encoders take block arrays: the high-rate IMU packet is written by a numba kernel, the
slow types through packed numpy structured dtypes and a numba CRC kernel. Decoding is a numba byte scanner (:class:`BusDecoder`) that never raises on bad
input, delivers every valid packet at most once and in arrival order, and accounts for
every rejected byte and every sequence defect in :class:`BusStats`.

Units: IMU counts are raw ADC codes (scale, offset and the ADC width come from the sensor
preset / calibration, not from the packet); temperatures °C; pressure Pa; magnetic field
nT; latitude/longitude deg; altitude m (WGS84 ellipsoidal); velocity m/s NED; time µs.
"""

from __future__ import annotations

import hashlib
import hmac
import struct
import zlib
from dataclasses import dataclass, fields

from redins._jit import njit
import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "SYNC",
    "VERSION",
    "HEADER_SIZE",
    "CRC_SIZE",
    "MAX_PAYLOAD",
    "SEQ_WINDOW",
    "N_MIN",
    "N_MAX",
    "TEMP_NA",
    "PT_IMU",
    "PT_BARO",
    "PT_MAG",
    "PT_GNSS",
    "PT_AIRSPEED",
    "PAYLOAD_SIZE",
    "crc32",
    "imu_payload_size",
    "frame_size",
    "encode_packet",
    "encode_imu_block",
    "encode_baro_block",
    "encode_mag_block",
    "encode_gnss_block",
    "encode_airspeed_block",
    "BusStats",
    "ImuPackets",
    "BaroPackets",
    "MagPackets",
    "GnssPackets",
    "AirspeedPackets",
    "DecodedBlock",
    "BusDecoder",
    "FrameAuth",
    "AUTH_VERSION",
    "TAG_SIZE",
    "CONFIRM_PACKETS",
    "CONFIRM_PACKETS_SLOW",
    "CONFIRM_S",
    "GAP_MAX",
]

# --------------------------------------------------------------------------------------
# Format constants (docs/wire-formats.md)
# --------------------------------------------------------------------------------------
SYNC = b"\xeb\x90"
"""Sync word, bytes on the wire in this order. 0x90EB (as int16: -28437) lies outside
any 12-bit count, so the pair cannot appear inside the count fields of an IMU payload."""
_SYNC0 = 0xEB
_SYNC1 = 0x90
VERSION = 1
HEADER_SIZE = 18
CRC_SIZE = 4
MAX_PAYLOAD = 512
"""Payload lengths above this are 'oversize': rejected at once, never waited for."""
SEQ_WINDOW = 256
"""Sequence history per type (packets) used to tell duplicates, late packets, restarts."""
N_MIN = 3
N_MAX = 16
TEMP_NA = -32768
"""int16 temperature code meaning 'no reading' (decoded as NaN)."""

PT_IMU = 1
PT_BARO = 2
PT_MAG = 3
PT_GNSS = 4
PT_AIRSPEED = 5
_N_TYPES = 6  # state arrays are indexed by the type byte directly (index 0 unused)

PAYLOAD_SIZE = {PT_BARO: 7, PT_MAG: 13, PT_GNSS: 38, PT_AIRSPEED: 7}
"""Fixed payload sizes in bytes; the IMU payload size is :func:`imu_payload_size`."""
_IMU_FIXED = 10  # n_g, n_a, counter, status_g, status_a
_MIN_FRAME = HEADER_SIZE + min(PAYLOAD_SIZE.values()) + CRC_SIZE

# Statistics vector layout (kernel side); BusStats names the same slots.
_ST_OK = 0
_ST_BAD_CRC = 1
_ST_BAD_LENGTH = 2
_ST_BAD_VERSION = 3
_ST_UNKNOWN_TYPE = 4
_ST_OVERSIZE = 5
_ST_BAD_LAYOUT = 6
_ST_SKIPPED = 7
_ST_GAPS = 8
_ST_DUP = 9
_ST_REORDER = 10
_ST_RESTART = 11
_ST_BAD_TIME = 12
_ST_RANGE = 13
_ST_REPLAY = 14
_ST_IMPLAUSIBLE = 15
_ST_CONFIRM = 16
_N_ST = 17

# Session plausibility (docs/wire-formats.md, "Session rules"). Defaults of BusDecoder.
CONFIRM_PACKETS = 16
"""IMU frames of a new stream (restart, or a jump beyond the limits) needed to confirm it"""
CONFIRM_PACKETS_SLOW = 3
"""frames of a new slow-sensor stream needed to confirm it"""
CONFIRM_S = 0.05
"""unit-clock span a new stream must cover before it is confirmed, s"""
GAP_MAX = 65536
"""largest forward sequence jump accepted from one frame (more: a new stream to confirm)"""
DT_MAX_S = 30.0
"""largest forward unit-clock step accepted from one frame, s"""
SYNC_S = 2.0
"""a new slow-sensor stream is confirmed only within this of the IMU stream's clock, s"""
MAX_UNIT_TIME_S = 3.2e8
"""frames whose unit clock exceeds this (about 10 years) are implausible, s"""

# session state per type: newest delivered t_us, candidate (active, next seq, newest t_us,
# frames, kind, first t_us), arrival (ns) of the newest frame that continued the stream
_SS_T = 0
_SS_CAND = 1
_SS_CNEXT = 2
_SS_CT = 3
_SS_CN = 4
_SS_KIND = 5
_SS_CT0 = 6
_SS_LIVE_NS = 7
_N_SS = 8
# decoder configuration vector
_CF_CONFIRM = 0
_CF_CONFIRM_SLOW = 1
_CF_CONFIRM_US = 2
_CF_GAP_MAX = 3
_CF_MAX_T_US = 4
_CF_COUNT_LO = 5
_CF_COUNT_HI = 6
_CF_SYNC_US = 7
_CF_DT_MAX_US = 8
_CF_SILENCE_NS = 9
_N_CF = 10

_M32 = 0xFFFFFFFF
_HALF32 = 0x80000000


def imu_payload_size(n_g: int, n_a: int) -> int:
    """IMU payload size in bytes for n_g gyro and n_a accelerometer modules."""
    return _IMU_FIXED + 4 * (n_g + n_a)


def frame_size(ptype: int, n_g: int = 0, n_a: int = 0) -> int:
    """Whole packet size in bytes (header + payload + CRC) of one packet of ``ptype``."""
    plen = imu_payload_size(n_g, n_a) if ptype == PT_IMU else PAYLOAD_SIZE[ptype]
    return HEADER_SIZE + plen + CRC_SIZE


# --------------------------------------------------------------------------------------
# CRC-32/ISO-HDLC: poly 0x04C11DB7 reflected (0xEDB88320), init and xorout 0xFFFFFFFF,
# check value of "123456789" = 0xCBF43926.
# --------------------------------------------------------------------------------------
def _make_crc_table() -> np.ndarray:
    """Slicing-by-8 tables, shape (8, 256); row 0 is the classic byte-wise table."""
    table = np.empty((8, 256), dtype=np.int64)
    for b in range(256):
        c = b
        for _ in range(8):
            c = (c >> 1) ^ 0xEDB88320 if c & 1 else c >> 1
        table[0, b] = c
    for k in range(1, 8):
        for b in range(256):
            prev = int(table[k - 1, b])
            table[k, b] = (prev >> 8) ^ int(table[0, prev & 0xFF])
    return table


_CRC_TABLE = _make_crc_table()


@njit(cache=True)
def _crc32_range(table, buf, start, stop):
    """CRC-32/ISO-HDLC of buf[start:stop]; 8 bytes per step (slicing-by-8), then bytewise.
    int64 arithmetic throughout: numba promotes uint64/int64 mixes to float."""
    c = np.int64(0xFFFFFFFF)
    k = start
    while k + 8 <= stop:
        lo = c ^ (np.int64(buf[k]) | (np.int64(buf[k + 1]) << 8) | (np.int64(buf[k + 2]) << 16) | (np.int64(buf[k + 3]) << 24))
        c = (
            table[7, lo & 0xFF]
            ^ table[6, (lo >> 8) & 0xFF]
            ^ table[5, (lo >> 16) & 0xFF]
            ^ table[4, (lo >> 24) & 0xFF]
            ^ table[3, buf[k + 4]]
            ^ table[2, buf[k + 5]]
            ^ table[1, buf[k + 6]]
            ^ table[0, buf[k + 7]]
        )
        k += 8
    while k < stop:
        c = table[0, (c ^ buf[k]) & 0xFF] ^ (c >> 8)
        k += 1
    return c ^ 0xFFFFFFFF


@njit(cache=True)
def _crc_rows(table, rows):
    """Compute the CRC of each row's first L-4 bytes and store it in its last 4 bytes."""
    m, L = rows.shape
    for j in range(m):
        c = _crc32_range(table, rows[j], 0, L - CRC_SIZE)
        rows[j, L - 4] = c & 0xFF
        rows[j, L - 3] = (c >> 8) & 0xFF
        rows[j, L - 2] = (c >> 16) & 0xFF
        rows[j, L - 1] = (c >> 24) & 0xFF


def crc32(data: bytes | bytearray | memoryview | np.ndarray) -> int:
    """CRC-32/ISO-HDLC of a byte string: the same CRC as ``zlib.crc32`` (same polynomial,
    reflection, init and xorout), so zlib computes it; the kernels use the tables above."""
    try:
        return zlib.crc32(data)
    except (TypeError, BufferError, ValueError):  # e.g. a non-contiguous array
        return zlib.crc32(bytes(data))


# --------------------------------------------------------------------------------------
# Slow-rate layouts as packed little-endian structured dtypes (no padding); the IMU
# packet, the only high-rate one, is written and read by dedicated numba kernels.
# --------------------------------------------------------------------------------------
_HEADER = [
    ("sync", "u1", (2,)),
    ("version", "u1"),
    ("ptype", "u1"),
    ("length", "<u2"),
    ("seq", "<u4"),
    ("t_us", "<u8"),
]


_BARO_DT = np.dtype(_HEADER + [("p", "<u4"), ("temp", "<i2"), ("status", "u1"), ("crc", "<u4")])
_MAG_DT = np.dtype(_HEADER + [("b", "<i4", (3,)), ("status", "u1"), ("crc", "<u4")])
_GNSS_DT = np.dtype(
    _HEADER
    + [
        ("lat", "<i4"),
        ("lon", "<i4"),
        ("alt", "<i4"),
        ("vel", "<i4", (3,)),
        ("hacc", "<u4"),
        ("vacc", "<u4"),
        ("sacc", "<u4"),
        ("fix", "u1"),
        ("nsats", "u1"),
        ("crc", "<u4"),
    ]
)
_AIR_DT = np.dtype(_HEADER + [("tas", "<i4"), ("temp", "<i2"), ("status", "u1"), ("crc", "<u4")])
_FIXED_DT = {PT_BARO: _BARO_DT, PT_MAG: _MAG_DT, PT_GNSS: _GNSS_DT, PT_AIRSPEED: _AIR_DT}
for _pt, _dt in _FIXED_DT.items():
    assert _dt.itemsize == HEADER_SIZE + PAYLOAD_SIZE[_pt] + CRC_SIZE


# --------------------------------------------------------------------------------------
# Encoding
# --------------------------------------------------------------------------------------
def encode_packet(ptype: int, seq: int, t_us: int, payload: bytes, *, version: int = VERSION) -> bytes:
    """Frame one packet: header + ``payload`` + CRC.

    The payload is taken as is, not checked against the type, so this also builds the
    malformed packets that tests and bus emulators need. ``seq`` is reduced modulo 2**32;
    ``t_us`` is µs since the unit's start (uint64).
    """
    payload = bytes(payload)
    if not 0 <= len(payload) <= 0xFFFF:
        raise ValueError(f"payload of {len(payload)} bytes does not fit the uint16 length field")
    head = SYNC + struct.pack("<BBHIQ", version, ptype, len(payload), seq & _M32, t_us)
    body = head + payload
    return body + struct.pack("<I", crc32(body))


def _block_len(*arrays) -> int:
    for a in arrays:
        a = np.asarray(a)
        if a.ndim >= 1:
            return a.shape[0]
    return 1


def _ints(x, shape, name: str, lo: int, hi: int, dtype) -> np.ndarray:
    """Broadcast to ``shape`` and check integer range; floats must be whole numbers."""
    a = np.asarray(x)
    if a.dtype.kind == "f":
        if not np.all(np.isfinite(a)) or not np.array_equal(a, np.rint(a)):
            raise ValueError(f"{name}: values must be whole numbers")
    elif a.dtype.kind not in "iub":
        raise ValueError(f"{name}: integer values expected, got dtype {a.dtype}")
    try:
        a = np.broadcast_to(a, shape)
    except ValueError:
        raise ValueError(f"{name}: shape {np.shape(x)} does not broadcast to {shape}") from None
    if a.size and (a.min() < lo or a.max() > hi):
        raise ValueError(f"{name}: values outside [{lo}, {hi}]")
    return a.astype(dtype, copy=False)


def _quantise(x, shape, name: str, scale: float, lo: int, hi: int, dtype, nan_code=None) -> np.ndarray:
    """Physical value → integer code round(x·scale); NaN → ``nan_code`` where allowed."""
    a = np.broadcast_to(np.asarray(x, dtype=np.float64), shape)
    nan = np.isnan(a)
    if nan.any() and nan_code is None:
        raise ValueError(f"{name}: NaN not allowed")
    q = np.rint(np.where(nan, 0.0, a) * scale)
    if q.size and (not np.all(np.isfinite(q)) or q.min() < lo or q.max() > hi):
        raise ValueError(f"{name}: values outside the field's range [{lo / scale}, {hi / scale}]")
    q = q.astype(dtype)
    if nan_code is not None:
        q[nan] = nan_code
    return q


def _new_block(dt: np.dtype, ptype: int, m: int, seq0: int, t_us) -> np.ndarray:
    arr = np.zeros(m, dtype=dt)
    arr["sync"] = np.frombuffer(SYNC, dtype=np.uint8)
    arr["version"] = VERSION
    arr["ptype"] = ptype
    arr["length"] = dt.itemsize - HEADER_SIZE - CRC_SIZE
    arr["seq"] = (np.arange(m, dtype=np.uint64) + np.uint64(seq0 & _M32)) & np.uint64(_M32)
    arr["t_us"] = _ints(t_us, (m,), "t_us", 0, np.iinfo(np.int64).max, np.uint64)
    return arr


def _finish(arr: np.ndarray) -> np.ndarray:
    rows = arr.view(np.uint8).reshape(arr.shape[0], arr.dtype.itemsize)
    _crc_rows(_CRC_TABLE, rows)
    return rows.reshape(-1)


@njit(cache=True)
def _put(out, o, value, nbytes):
    for b in range(nbytes):
        out[o + b] = (value >> (8 * b)) & 0xFF


@njit(cache=True)
def _temp_code(x):
    """°C → (int16 code in 0.01 °C, error flag); NaN → TEMP_NA; out of range → flag 1."""
    if np.isnan(x):
        return TEMP_NA, 0
    q = np.rint(x * 100.0)
    if not (-32767.0 <= q <= 32767.0):
        return 0, 1
    return np.int64(q), 0


@njit(cache=True)
def _at(x, j, c):
    """x[j, c] of a compact 2-D parameter with 1 or m rows and 1 or N columns."""
    return x[j if x.shape[0] > 1 else 0, c if x.shape[1] > 1 else 0]


@njit(cache=True)
def _encode_imu(table, seq0, t_us, counter, status_g, status_a, gyro, accel, temp_g, temp_a, out):
    """Write m IMU packets into ``out``; returns the index of the first packet with a
    temperature out of range, or -1. Per-packet parameters are compact 2-D arrays."""
    m, n_g = gyro.shape
    n_a = accel.shape[1]
    plen = _IMU_FIXED + 4 * (n_g + n_a)
    L = HEADER_SIZE + plen + CRC_SIZE
    bad = -1
    for j in range(m):
        o = j * L
        out[o] = _SYNC0
        out[o + 1] = _SYNC1
        out[o + 2] = VERSION
        out[o + 3] = PT_IMU
        _put(out, o + 4, plen, 2)
        _put(out, o + 6, (seq0 + j) & _M32, 4)
        _put(out, o + 10, _at(t_us, j, 0), 8)
        p = o + HEADER_SIZE
        out[p] = n_g
        out[p + 1] = n_a
        _put(out, p + 2, (seq0 + j) & _M32 if counter.shape[1] == 0 else _at(counter, j, 0), 4)
        _put(out, p + 6, _at(status_g, j, 0), 2)
        _put(out, p + 8, _at(status_a, j, 0), 2)
        p += _IMU_FIXED
        for c in range(n_g):
            _put(out, p, np.int64(gyro[j, c]), 2)
            p += 2
        for c in range(n_a):
            _put(out, p, np.int64(accel[j, c]), 2)
            p += 2
        for c in range(n_g):
            q, e = _temp_code(_at(temp_g, j, c))
            if e and bad < 0:
                bad = j
            _put(out, p, q, 2)
            p += 2
        for c in range(n_a):
            q, e = _temp_code(_at(temp_a, j, c))
            if e and bad < 0:
                bad = j
            _put(out, p, q, 2)
            p += 2
        _put(out, p, _crc32_range(table, out, o, p), 4)
    return bad


def _compact(x, m: int, n: int, name: str, dtype, lo=None, hi=None) -> np.ndarray:
    """A parameter broadcastable to (m, n) as a writable C-contiguous 2-D ``dtype`` array
    with 1 or m rows and 1 or n columns (the kernel broadcasts; one numba specialisation)."""
    a = np.asarray(x)
    if a.ndim > (1 if n == 1 else 2):
        raise ValueError(f"{name}: shape {a.shape} does not broadcast to {(m, n) if n > 1 else (m,)}")
    if n == 1:  # a per-packet value: () or (m,)
        a2 = a.reshape(-1, 1) if a.ndim else a.reshape(1, 1)
    else:  # (), (N,), (1, N), (m, 1), (m, N), as numpy broadcasting reads them
        a2 = a.reshape((1,) * (2 - a.ndim) + a.shape)
    if a2.shape[0] not in (1, m) or a2.shape[1] not in (1, n):
        raise ValueError(f"{name}: shape {a.shape} does not broadcast to {(m, n) if n > 1 else (m,)}")
    if lo is not None:
        a2 = _ints(a2, a2.shape, name, lo, hi, dtype)
    out = np.ascontiguousarray(a2, dtype=dtype)
    return out if out.flags.writeable else out.copy()


def encode_imu_block(
    seq0: int,
    t_us: ArrayLike,
    gyro_counts: ArrayLike,
    accel_counts: ArrayLike,
    temp_gyro: ArrayLike = np.nan,
    temp_accel: ArrayLike = np.nan,
    status_gyro: ArrayLike = 0,
    status_accel: ArrayLike = 0,
    counter: ArrayLike | None = None,
) -> np.ndarray:
    """Encode m IMU-sample packets (one ADC sample of every module each).

    Args:
        seq0: sequence number of the first packet; packet k gets (seq0 + k) mod 2**32.
        t_us: (m,) sample instants, µs since the unit's start.
        gyro_counts: (m, N_g) raw ADC codes, int16 range (12-bit ADC: -2048..2047).
        accel_counts: (m, N_a) raw ADC codes.
        temp_gyro, temp_accel: module temperatures in °C, (m, N) or broadcastable;
            quantised to 0.01 °C; NaN = no reading.
        status_gyro, status_accel: (m,) uint16 bit fields, bit k-1 = module k fault/saturation.
        counter: (m,) ADC sample counter (uint32, wraps); default: the sequence numbers
            (every ADC sample sent, counted from the unit's start).

    Returns:
        uint8 array of m concatenated packets, ``frame_size(PT_IMU, N_g, N_a)`` bytes each.
    """
    g = np.asarray(gyro_counts)
    a = np.asarray(accel_counts)
    if g.ndim != 2 or a.ndim != 2 or g.shape[0] != a.shape[0]:
        raise ValueError(f"gyro_counts (m, N_g) and accel_counts (m, N_a) expected, got {g.shape}, {a.shape}")
    m, n_g = g.shape
    n_a = a.shape[1]
    if not (N_MIN <= n_g <= N_MAX and N_MIN <= n_a <= N_MAX):
        raise ValueError(f"N_g={n_g}, N_a={n_a}: each must be in {N_MIN}..{N_MAX}")
    seq0 = int(seq0) & _M32
    i64 = np.iinfo(np.int64).max
    t = _compact(t_us, m, 1, "t_us", np.int64, 0, i64)
    cnt = np.zeros((1, 0), np.int64) if counter is None else _compact(counter, m, 1, "counter", np.int64, 0, _M32)
    sg = _compact(status_gyro, m, 1, "status_gyro", np.int64, 0, 0xFFFF)
    sa = _compact(status_accel, m, 1, "status_accel", np.int64, 0, 0xFFFF)
    g = _compact(g, m, n_g, "gyro_counts", np.int16, -32768, 32767)
    a = _compact(a, m, n_a, "accel_counts", np.int16, -32768, 32767)
    tg = _compact(temp_gyro, m, n_g, "temp_gyro", np.float64)
    ta = _compact(temp_accel, m, n_a, "temp_accel", np.float64)
    out = np.empty(m * frame_size(PT_IMU, n_g, n_a), dtype=np.uint8)
    bad = _encode_imu(_CRC_TABLE, seq0, t, cnt, sg, sa, g, a, tg, ta, out)
    if bad >= 0:
        raise ValueError(f"temperature of packet {bad} outside the field's range [-327.67, 327.67] °C")
    return out


def encode_baro_block(
    seq0: int, t_us: ArrayLike, pressure_pa: ArrayLike, temp_c: ArrayLike = np.nan, status: ArrayLike = 0
) -> np.ndarray:
    """Encode m barometer packets: static pressure in Pa (0.01 Pa steps, 0..42.9 MPa),
    temperature in °C (0.01 °C; NaN = no reading), status bit 0 = fault."""
    m = _block_len(t_us, pressure_pa)
    arr = _new_block(_BARO_DT, PT_BARO, m, seq0, t_us)
    arr["p"] = _quantise(pressure_pa, (m,), "pressure_pa", 100.0, 0, _M32, np.uint32)
    arr["temp"] = _quantise(temp_c, (m,), "temp_c", 100.0, -32767, 32767, np.int16, TEMP_NA)
    arr["status"] = _ints(status, (m,), "status", 0, 255, np.uint8)
    return _finish(arr)


def encode_mag_block(seq0: int, t_us: ArrayLike, field_nt: ArrayLike, status: ArrayLike = 0) -> np.ndarray:
    """Encode m magnetometer packets: (m, 3) field in nT (1 nT steps, int32) along the
    instrument-frame axes X, Y, Z; status bit 0 = fault."""
    b = np.asarray(field_nt, dtype=np.float64)
    if b.ndim != 2 or b.shape[1] != 3:
        raise ValueError(f"field_nt: shape (m, 3) expected, got {b.shape}")
    m = b.shape[0]
    arr = _new_block(_MAG_DT, PT_MAG, m, seq0, t_us)
    arr["b"] = _quantise(b, (m, 3), "field_nt", 1.0, -(2**31), 2**31 - 1, np.int32)
    arr["status"] = _ints(status, (m,), "status", 0, 255, np.uint8)
    return _finish(arr)


def encode_gnss_block(
    seq0: int,
    t_us: ArrayLike,
    lat_deg: ArrayLike,
    lon_deg: ArrayLike,
    alt_m: ArrayLike,
    vel_ned: ArrayLike,
    hacc_m: ArrayLike,
    vacc_m: ArrayLike,
    sacc_mps: ArrayLike,
    fix_type: ArrayLike = 3,
    nsats: ArrayLike = 0,
) -> np.ndarray:
    """Encode m GNSS fixes.

    lat/lon in deg (1e-7 deg steps), alt in m WGS84 ellipsoidal (mm steps), vel_ned (m, 3)
    in m/s (mm/s steps), hacc/vacc 1σ in m (mm steps), sacc 1σ speed in m/s (mm/s steps),
    fix_type as MAVLink GPS_FIX_TYPE (0 no GPS, 1 no fix, 2 2D, 3 3D, 4 DGPS, 5 RTK float,
    6 RTK fixed), nsats satellites used. ``t_us``: time of validity on the unit's clock.
    """
    v = np.asarray(vel_ned, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vel_ned: shape (m, 3) expected, got {v.shape}")
    m = v.shape[0]
    i32 = (-(2**31), 2**31 - 1)
    arr = _new_block(_GNSS_DT, PT_GNSS, m, seq0, t_us)
    arr["lat"] = _quantise(lat_deg, (m,), "lat_deg", 1e7, -900_000_000, 900_000_000, np.int32)
    arr["lon"] = _quantise(lon_deg, (m,), "lon_deg", 1e7, -1_800_000_000, 1_800_000_000, np.int32)
    arr["alt"] = _quantise(alt_m, (m,), "alt_m", 1e3, *i32, np.int32)
    arr["vel"] = _quantise(v, (m, 3), "vel_ned", 1e3, *i32, np.int32)
    arr["hacc"] = _quantise(hacc_m, (m,), "hacc_m", 1e3, 0, _M32, np.uint32)
    arr["vacc"] = _quantise(vacc_m, (m,), "vacc_m", 1e3, 0, _M32, np.uint32)
    arr["sacc"] = _quantise(sacc_mps, (m,), "sacc_mps", 1e3, 0, _M32, np.uint32)
    arr["fix"] = _ints(fix_type, (m,), "fix_type", 0, 255, np.uint8)
    arr["nsats"] = _ints(nsats, (m,), "nsats", 0, 255, np.uint8)
    return _finish(arr)


def encode_airspeed_block(
    seq0: int, t_us: ArrayLike, tas_mps: ArrayLike, temp_c: ArrayLike = np.nan, status: ArrayLike = 0
) -> np.ndarray:
    """Encode m airspeed packets: true airspeed in m/s (mm/s steps, signed), outside air
    temperature in °C (0.01 °C; NaN = no reading), status bit 0 = fault."""
    m = _block_len(t_us, tas_mps)
    arr = _new_block(_AIR_DT, PT_AIRSPEED, m, seq0, t_us)
    arr["tas"] = _quantise(tas_mps, (m,), "tas_mps", 1e3, -(2**31), 2**31 - 1, np.int32)
    arr["temp"] = _quantise(temp_c, (m,), "temp_c", 100.0, -32767, 32767, np.int16, TEMP_NA)
    arr["status"] = _ints(status, (m,), "status", 0, 255, np.uint8)
    return _finish(arr)


# --------------------------------------------------------------------------------------
# Decoding kernel
# --------------------------------------------------------------------------------------
@njit(cache=True)
def _rd16(buf, i):
    return np.int64(buf[i]) | (np.int64(buf[i + 1]) << 8)


@njit(cache=True)
def _rd32(buf, i):
    return _rd16(buf, i) | (_rd16(buf, i + 2) << 16)


@njit(cache=True)
def _plen_ok(ptype, plen):
    """Is ``plen`` a payload length the type can have (IMU: some N_g + N_a in range)?"""
    if ptype == PT_IMU:
        k = plen - _IMU_FIXED
        return k >= 0 and k % 4 == 0 and 2 * N_MIN <= k // 4 <= 2 * N_MAX
    if ptype == PT_BARO or ptype == PT_AIRSPEED:
        return plen == 7
    if ptype == PT_MAG:
        return plen == 13
    if ptype == PT_GNSS:
        return plen == 38
    return False


@njit(cache=True)
def _counts_ok(buf, i, n_g, n_a, lo, hi):
    """Are the IMU frame's raw counts at ``i`` inside the ADC's code range [lo, hi]?"""
    p = i + HEADER_SIZE + _IMU_FIXED
    for c in range(n_g + n_a):
        v = _rd16(buf, p + 2 * c)
        if v >= 32768:
            v -= 65536
        if v < lo or v > hi:
            return False
    return True


@njit(cache=True)
def _scan(buf, final, table, state, stats, out, cfg, now):
    """Scan ``buf`` for packets; validate, sequence and record the delivered ones.

    Returns (number of delivered packets, index of the first byte not consumed). With
    ``final`` false an incomplete candidate at the end stops the scan (the caller keeps
    the rest for the next chunk); with ``final`` true it is rejected as truncated.
    Every rejected candidate increments exactly one counter (the first failing check)
    and gives up only its first byte, so a packet hidden behind a false sync is found.

    ``state`` = (seq_state, ring_seq, ring_crc, layout, sess), the decoder's session
    arrays (updated in place, :meth:`BusDecoder._scan_state`); ``out`` = (offset, type,
    gap, restart) arrays receiving one entry per delivered packet; ``stats`` the int64
    counters (``_ST_*``); ``cfg`` the int64 limits (``_CF_*``); ``now`` the wall clock in
    ns (−1: unknown).

    Why one long loop body: the same checks split into small ``@njit`` steps (header,
    CRC, layout, plausibility, sequencing, confirmation, delivery; even with
    ``inline="always"``) scanned a 1 h capture 1.3-1.4× slower than this body
    (interleaved runs, 2026-12-24), over the 5 % the hot path allows. The steps are
    marked by the comments below.
    """
    seq_state, ring_seq, ring_crc, layout, sess = state
    out_off, out_type, out_gap, out_restart = out
    n = buf.shape[0]
    i = 0
    k = 0
    while i < n:
        if buf[i] != _SYNC0:
            stats[_ST_SKIPPED] += 1
            i += 1
            continue
        # Progressive checks: each needs only the bytes it reads.
        reason = -1  # -1: accepted frame, -2: need more bytes, else a stats slot
        total = 0
        ptype = 0
        plen = 0
        if i + 1 >= n:
            if not final:
                break  # may be the first half of a sync word
            stats[_ST_SKIPPED] += 1
            i += 1
            continue
        elif buf[i + 1] != _SYNC1:
            stats[_ST_SKIPPED] += 1
            i += 1
            continue
        elif i + 2 >= n:
            reason = -2
        elif buf[i + 2] != VERSION:
            reason = _ST_BAD_VERSION
        elif i + 3 >= n:
            reason = -2
        elif buf[i + 3] < 1 or buf[i + 3] > 5:
            reason = _ST_UNKNOWN_TYPE
        elif i + 5 >= n:
            reason = -2
        else:
            ptype = buf[i + 3]
            plen = _rd16(buf, i + 4)
            total = HEADER_SIZE + plen + CRC_SIZE
            if plen > MAX_PAYLOAD:
                reason = _ST_OVERSIZE
            elif not _plen_ok(ptype, plen):
                reason = _ST_BAD_LENGTH
            elif i + total > n:
                reason = -2
            elif _crc32_range(table, buf, i, i + total - CRC_SIZE) != _rd32(buf, i + total - CRC_SIZE):
                reason = _ST_BAD_CRC
            elif ptype == PT_IMU:
                n_g = np.int64(buf[i + HEADER_SIZE])
                n_a = np.int64(buf[i + HEADER_SIZE + 1])
                if n_g < N_MIN or n_g > N_MAX or n_a < N_MIN or n_a > N_MAX or plen != _IMU_FIXED + 4 * (n_g + n_a):
                    reason = _ST_BAD_LENGTH
                elif layout[0] == 0:
                    layout[0] = n_g  # first IMU packet fixes the layout of an unconfigured decoder
                    layout[1] = n_a
                elif layout[0] != n_g or layout[1] != n_a:
                    # a valid frame of another block: consume it whole, deliver nothing
                    stats[_ST_BAD_LAYOUT] += 1
                    i += total
                    continue
        if reason == -2:
            if not final:
                break
            reason = _ST_BAD_LENGTH  # truncated: the datagram / stream ended inside it
        if reason >= 0:
            stats[reason] += 1
            stats[_ST_SKIPPED] += 1
            i += 1
            continue

        # A valid frame. Plausibility first: a frame that fails it never touches the session.
        t_hi = _rd32(buf, i + 14)
        t_us = _rd32(buf, i + 10) | (t_hi << 32) if t_hi < _HALF32 else np.int64(-1)
        if t_us < 0 or t_us > cfg[_CF_MAX_T_US]:
            stats[_ST_BAD_TIME] += 1
            i += total
            continue
        if ptype == PT_IMU and not _counts_ok(buf, i, layout[0], layout[1], cfg[_CF_COUNT_LO], cfg[_CF_COUNT_HI]):
            stats[_ST_RANGE] += 1  # a code the block's ADC cannot produce
            i += total
            continue
        # Sequence it (per type, modulo 2**32) within the session rules.
        seq = _rd32(buf, i + 6)
        crc = _rd32(buf, i + total - CRC_SIZE)
        deliver = True
        restart = False
        gap = 0
        if seq_state[ptype, 0] == 0:
            seq_state[ptype, 0] = 1  # the first frame of the type opens its stream
        else:
            expected = seq_state[ptype, 1]
            t_last = sess[ptype, _SS_T]
            d = (seq - expected) & _M32
            candidate = False
            if d < _HALF32:
                # forward: d sequence numbers are missing; plausible only within the limits
                # and with the unit clock going forward by a plausible step
                if d <= cfg[_CF_GAP_MAX] and t_us >= t_last and t_us - t_last <= cfg[_CF_DT_MAX_US]:
                    gap = d
                else:
                    candidate = True
            else:
                behind = (expected - 1 - seq) & _M32  # distance behind the newest delivered
                slot = seq & (SEQ_WINDOW - 1)
                if behind >= SEQ_WINDOW:
                    candidate = True  # a restart, or a replay of older traffic
                elif ring_seq[ptype, slot] == seq:
                    if ring_crc[ptype, slot] == crc:
                        stats[_ST_DUP] += 1
                        deliver = False
                    else:
                        candidate = True  # same number, other content: the sender started over?
                elif t_us <= t_last:
                    stats[_ST_REORDER] += 1  # late: the chain has moved past it
                    ring_seq[ptype, slot] = seq  # so a second copy counts as a duplicate
                    ring_crc[ptype, slot] = crc
                    deliver = False
                else:
                    candidate = True  # an older number with a newer time: not this stream
            if candidate:
                # one frame never changes the stream: it may start (or continue) a new
                # stream, delivered only once confirmed (CONFIRM_* frames in sequence over
                # CONFIRM_S of its clock, none of the current stream in between)
                deliver = False
                if sess[ptype, _SS_CAND] == 1 and seq == sess[ptype, _SS_CNEXT] and t_us >= sess[ptype, _SS_CT] \
                        and t_us - sess[ptype, _SS_CT] <= cfg[_CF_DT_MAX_US]:
                    sess[ptype, _SS_CN] += 1
                else:
                    sess[ptype, _SS_CAND] = 1
                    sess[ptype, _SS_CN] = 1
                    sess[ptype, _SS_CT0] = t_us
                    # backwards (older numbers or an older clock): a restart or a replay
                    sess[ptype, _SS_KIND] = _ST_REPLAY if (d >= _HALF32 or t_us < t_last) else _ST_IMPLAUSIBLE
                sess[ptype, _SS_CNEXT] = (seq + 1) & _M32
                sess[ptype, _SS_CT] = t_us
                kind = sess[ptype, _SS_KIND]
                stats[kind] += 1
                cn = sess[ptype, _SS_CN]
                need = cfg[_CF_CONFIRM] if ptype == PT_IMU else cfg[_CF_CONFIRM_SLOW]
                ok = cn >= need and t_us - sess[ptype, _SS_CT0] >= cfg[_CF_CONFIRM_US]
                if ok and now >= 0 and now - sess[ptype, _SS_LIVE_NS] < cfg[_CF_SILENCE_NS]:
                    ok = False  # the current stream was heard from too recently (wall clock)
                if ok and ptype != PT_IMU and seq_state[PT_IMU, 0] == 1:
                    ok = abs(t_us - sess[PT_IMU, _SS_T]) <= cfg[_CF_SYNC_US]  # on the unit's clock
                if ok:
                    # confirmed: its frames were not replays or junk but a new stream
                    stats[kind] -= cn
                    stats[_ST_CONFIRM] += cn - 1
                    sess[ptype, _SS_CAND] = 0
                    deliver = True
                    restart = True
            elif deliver:
                sess[ptype, _SS_CAND] = 0  # the stream goes on: a pending candidate is dropped
        if deliver:
            sess[ptype, _SS_T] = t_us
            if now >= 0:
                sess[ptype, _SS_LIVE_NS] = now
            if restart:
                stats[_ST_RESTART] += 1
                for s in range(SEQ_WINDOW):
                    ring_seq[ptype, s] = -1
            stats[_ST_GAPS] += gap
            stats[_ST_OK] += 1
            seq_state[ptype, 1] = (seq + 1) & _M32
            slot = seq & (SEQ_WINDOW - 1)
            ring_seq[ptype, slot] = seq
            ring_crc[ptype, slot] = crc
            out_off[k] = i
            out_type[k] = ptype
            out_gap[k] = gap
            out_restart[k] = restart
            k += 1
        i += total
    return k, i


@njit(cache=True)
def _scan_datagrams(buf, starts, stops, table, state, stats, out, out_count, cfg, now):
    """:func:`_scan` over several datagrams held back to back in ``buf`` (datagram d is
    ``buf[starts[d]:stops[d]]``), each as a whole (``final``): the same counters and
    packets as one scan per datagram in that order. Offsets are into ``buf``;
    ``out_count[d]`` = packets datagram d delivered. Returns the number of packets."""
    out_off, out_type, out_gap, out_restart = out
    k = 0
    for d in range(starts.shape[0]):
        s, e = starts[d], stops[d]
        kd, _used = _scan(buf[s:e], True, table, state, stats,
                          (out_off[k:], out_type[k:], out_gap[k:], out_restart[k:]), cfg, now)
        for j in range(k, k + kd):
            out_off[j] += s
        out_count[d] = kd
        k += kd
    return k


@njit(cache=True)
def _gather(buf, offs, L):
    out = np.empty((offs.shape[0], L), dtype=np.uint8)
    for j in range(offs.shape[0]):
        o = offs[j]
        for b in range(L):
            out[j, b] = buf[o + b]
    return out


@njit(cache=True)
def _s16(buf, i):
    v = _rd16(buf, i)
    return v - 65536 if v >= 32768 else v


@njit(cache=True)
def _extract_imu(buf, offs, n_g, n_a, seq, t_us, counter, status_g, status_a, gyro, accel, temp_g, temp_a):
    """Fill the IMU columns from validated frames at ``offs`` (one pass over the bytes)."""
    for j in range(offs.shape[0]):
        o = offs[j]
        seq[j] = _rd32(buf, o + 6)
        t_us[j] = np.uint64(_rd32(buf, o + 10)) | (np.uint64(_rd32(buf, o + 14)) << np.uint64(32))
        p = o + HEADER_SIZE
        counter[j] = _rd32(buf, p + 2)
        status_g[j] = _rd16(buf, p + 6)
        status_a[j] = _rd16(buf, p + 8)
        p += _IMU_FIXED
        for c in range(n_g):
            gyro[j, c] = _s16(buf, p)
            p += 2
        for c in range(n_a):
            accel[j, c] = _s16(buf, p)
            p += 2
        for c in range(n_g):
            v = _s16(buf, p)
            temp_g[j, c] = np.nan if v == TEMP_NA else v / 100.0
            p += 2
        for c in range(n_a):
            v = _s16(buf, p)
            temp_a[j, c] = np.nan if v == TEMP_NA else v / 100.0
            p += 2


def _imu_columns(buf: np.ndarray, offs: np.ndarray, n_g: int, n_a: int) -> dict:
    k = offs.shape[0]
    cols = dict(
        seq=np.empty(k, np.uint32),
        t_us=np.empty(k, np.uint64),
        counter=np.empty(k, np.uint32),
        status_gyro=np.empty(k, np.uint16),
        status_accel=np.empty(k, np.uint16),
        gyro=np.empty((k, n_g), np.int16),
        accel=np.empty((k, n_a), np.int16),
        temp_gyro=np.empty((k, n_g), np.float64),
        temp_accel=np.empty((k, n_a), np.float64),
    )
    _extract_imu(buf, offs, n_g, n_a, cols["seq"], cols["t_us"], cols["counter"], cols["status_gyro"],
                 cols["status_accel"], cols["gyro"], cols["accel"], cols["temp_gyro"], cols["temp_accel"])
    return cols


# --------------------------------------------------------------------------------------
# Decoder results
# --------------------------------------------------------------------------------------
@dataclass
class BusStats:
    """Counters of a :class:`BusDecoder` since its creation.

    Byte accounting: ``bytes_in`` = bytes of all valid frames (delivered, duplicates,
    reordered, bad_layout) + ``bad_sync_bytes`` + bytes still pending in the carry-over.
    Each rejected candidate (a sync word that did not start a valid frame) increments
    exactly one of bad_version, unknown_type, oversize, bad_length, bad_crc.
    """

    packets_ok: int = 0
    """valid packets delivered"""
    bad_crc: int = 0
    bad_length: int = 0
    """length not valid for the type, N_g/N_a inconsistent with it, or truncated"""
    bad_version: int = 0
    unknown_type: int = 0
    oversize: int = 0
    """payload length field > MAX_PAYLOAD"""
    bad_layout: int = 0
    """valid IMU frames whose (N_g, N_a) differs from the decoder's; dropped"""
    bad_sync_bytes: int = 0
    """bytes discarded outside valid frames (noise, rejected candidates, truncated tails)"""
    gaps: int = 0
    """sequence numbers skipped over (missing from the delivered stream), all types"""
    duplicates: int = 0
    reordered: int = 0
    """late packets (seq behind the newest, not seen before), dropped"""
    restarts: int = 0
    """new streams confirmed (a sender restart, or a stream resumed beyond the limits)"""
    bad_time: int = 0
    """valid frames dropped for an implausible unit clock (beyond ``max_unit_time_s``)"""
    out_of_range: int = 0
    """valid IMU frames dropped for a count outside the block's ADC code range"""
    replayed: int = 0
    """valid frames dropped as older traffic (sequence or clock behind the stream) that did
    not confirm a restart: replays, or the stragglers of an old stream"""
    implausible: int = 0
    """valid frames dropped for a sequence or clock jump beyond the limits that did not
    confirm a new stream: junk with a valid CRC"""
    confirming: int = 0
    """frames of new streams spent confirming them (all but the one delivered as restart)"""
    auth_failed: int = 0
    """frames refused by the authentication (bad or missing tag; authenticated mode only)"""
    bytes_in: int = 0

    @property
    def rejected(self) -> int:
        """Number of rejected frame candidates (sum of the five rejection counters)."""
        return self.bad_crc + self.bad_length + self.bad_version + self.unknown_type + self.oversize


_STAT_SLOTS = {
    "packets_ok": _ST_OK,
    "bad_crc": _ST_BAD_CRC,
    "bad_length": _ST_BAD_LENGTH,
    "bad_version": _ST_BAD_VERSION,
    "unknown_type": _ST_UNKNOWN_TYPE,
    "oversize": _ST_OVERSIZE,
    "bad_layout": _ST_BAD_LAYOUT,
    "bad_sync_bytes": _ST_SKIPPED,
    "gaps": _ST_GAPS,
    "duplicates": _ST_DUP,
    "reordered": _ST_REORDER,
    "restarts": _ST_RESTART,
    "bad_time": _ST_BAD_TIME,
    "out_of_range": _ST_RANGE,
    "replayed": _ST_REPLAY,
    "implausible": _ST_IMPLAUSIBLE,
    "confirming": _ST_CONFIRM,
}


@dataclass
class _Packets:
    """Common per-packet columns, one entry per delivered packet in arrival order."""

    seq: np.ndarray
    """uint32 sequence number"""
    t_us: np.ndarray
    """uint64 µs since the unit's start"""
    gap_before: np.ndarray
    """int64 number of sequence numbers missing just before this packet (0 normally)"""
    restart: np.ndarray
    """bool: first packet after a detected sender restart"""
    arrival: np.ndarray
    """int64 index among all packets the decoder has delivered (orders the types)"""

    def __len__(self) -> int:
        return int(self.seq.shape[0])

    @property
    def t(self) -> np.ndarray:
        """Time in s since the unit's start (float64)."""
        return self.t_us * 1e-6


@dataclass
class ImuPackets(_Packets):
    counter: np.ndarray
    """uint32 ADC sample counter"""
    gyro: np.ndarray
    """(m, N_g) int16 raw counts"""
    accel: np.ndarray
    """(m, N_a) int16 raw counts"""
    temp_gyro: np.ndarray
    """(m, N_g) float64 °C, NaN = no reading"""
    temp_accel: np.ndarray
    """(m, N_a) float64 °C"""
    status_gyro: np.ndarray
    """uint16, bit k-1 = gyro k fault/saturation"""
    status_accel: np.ndarray
    """uint16, bit k-1 = accelerometer k fault/saturation"""


@dataclass
class BaroPackets(_Packets):
    pressure: np.ndarray
    """float64 Pa"""
    temperature: np.ndarray
    """float64 °C, NaN = no reading"""
    status: np.ndarray
    """uint8, bit 0 = fault"""


@dataclass
class MagPackets(_Packets):
    field: np.ndarray
    """(m, 3) float64 nT, instrument frame X, Y, Z"""
    status: np.ndarray


@dataclass
class GnssPackets(_Packets):
    lat: np.ndarray
    """float64 deg"""
    lon: np.ndarray
    """float64 deg"""
    alt: np.ndarray
    """float64 m, WGS84 ellipsoidal"""
    vel: np.ndarray
    """(m, 3) float64 m/s, N E D"""
    hacc: np.ndarray
    """float64 m, 1σ"""
    vacc: np.ndarray
    """float64 m, 1σ"""
    sacc: np.ndarray
    """float64 m/s, 1σ"""
    fix_type: np.ndarray
    """uint8 MAVLink GPS_FIX_TYPE"""
    nsats: np.ndarray
    """uint8"""


@dataclass
class AirspeedPackets(_Packets):
    tas: np.ndarray
    """float64 m/s true airspeed"""
    temperature: np.ndarray
    """float64 °C, NaN = no reading"""
    status: np.ndarray


_CLASSES = {PT_IMU: ImuPackets, PT_BARO: BaroPackets, PT_MAG: MagPackets, PT_GNSS: GnssPackets, PT_AIRSPEED: AirspeedPackets}


def _temp(code: np.ndarray) -> np.ndarray:
    out = code.astype(np.float64) / 100.0
    out[code == TEMP_NA] = np.nan
    return out


def _columns(ptype: int, rec: np.ndarray) -> dict:
    """Columns of a slow-rate type in physical units from its structured records."""
    if ptype == PT_BARO:
        return dict(pressure=rec["p"] / 100.0, temperature=_temp(rec["temp"]), status=rec["status"].copy())
    if ptype == PT_MAG:
        return dict(field=rec["b"].astype(np.float64), status=rec["status"].copy())
    if ptype == PT_GNSS:
        return dict(
            lat=rec["lat"] / 1e7,
            lon=rec["lon"] / 1e7,
            alt=rec["alt"] / 1e3,
            vel=rec["vel"] / 1e3,
            hacc=rec["hacc"] / 1e3,
            vacc=rec["vacc"] / 1e3,
            sacc=rec["sacc"] / 1e3,
            fix_type=rec["fix"].copy(),
            nsats=rec["nsats"].copy(),
        )
    return dict(tas=rec["tas"] / 1e3, temperature=_temp(rec["temp"]), status=rec["status"].copy())


_EMPTY_COLUMNS: dict[tuple[int, int, int], dict] = {}
_TYPE_NAMES = ((PT_IMU, "imu"), (PT_BARO, "baro"), (PT_MAG, "mag"), (PT_GNSS, "gnss"), (PT_AIRSPEED, "airspeed"))
_ARANGE: dict[int, np.ndarray] = {}


def _arange(k: int) -> np.ndarray:
    """0 … k−1 as int64 (cached for small k; read-only: the arrays are shared)."""
    a = _ARANGE.get(k)
    if a is None:
        a = np.arange(k, dtype=np.int64)
        if k <= 64:
            a.setflags(write=False)
            _ARANGE[k] = a
    return a


def _empty(ptype: int, n_g: int, n_a: int):
    """A container of zero packets; its zero-length arrays are shared (they cannot change)."""
    key = (ptype, n_g, n_a) if ptype == PT_IMU else (ptype, 0, 0)
    cols = _EMPTY_COLUMNS.get(key)
    if cols is None:
        e = np.zeros(0, dtype=np.int64)
        cols = dict(gap_before=e, restart=np.zeros(0, bool), arrival=e)
        if ptype == PT_IMU:
            cols.update(_imu_columns(np.zeros(0, np.uint8), e, n_g, n_a))
        else:
            rec = np.zeros(0, dtype=_FIXED_DT[ptype])
            cols.update(seq=np.zeros(0, np.uint32), t_us=np.zeros(0, np.uint64), **_columns(ptype, rec))
        _EMPTY_COLUMNS[key] = cols
    # the dataclass without its __init__ (it only assigns the fields): cheaper per datagram
    cls = _CLASSES[ptype]
    obj = cls.__new__(cls)
    obj.__dict__.update(cols)
    return obj


@dataclass
class DecodedBlock:
    """The packets one ``feed``/``feed_datagram``/``flush`` call delivered, by type."""

    imu: ImuPackets
    baro: BaroPackets
    mag: MagPackets
    gnss: GnssPackets
    airspeed: AirspeedPackets

    def __len__(self) -> int:
        return len(self.imu) + len(self.baro) + len(self.mag) + len(self.gnss) + len(self.airspeed)

    @staticmethod
    def concatenate(blocks: list["DecodedBlock"]) -> "DecodedBlock":
        """Join blocks of the same decoder in order (e.g. the results of many ``feed``)."""
        if not blocks:
            raise ValueError("no blocks to concatenate")
        out = {}
        for name in ("imu", "baro", "mag", "gnss", "airspeed"):
            parts = [getattr(b, name) for b in blocks]
            cls = type(parts[0])
            if name == "imu":  # an unconfigured decoder's first blocks may be (0, 0) wide
                wide = [p for p in parts if p.gyro.shape[1] or p.accel.shape[1]]
                parts = wide or parts[:1]
            out[name] = cls(**{f.name: np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(cls)})
        return DecodedBlock(**out)


# --------------------------------------------------------------------------------------
# Authenticated frames (optional; docs/wire-formats.md "Authenticated frames")
# --------------------------------------------------------------------------------------
AUTH_VERSION = 2
"""Version byte of an authenticated frame."""
TAG_SIZE = 16
"""Bytes of the keyed BLAKE2b tag of an authenticated frame."""
_AUTH_PERSON = b"redins-bus-v2"


class FrameAuth:
    """Keyed BLAKE2b (RFC 7693) tags on sensor-bus frames.

    An authenticated frame is the version-1 frame with version byte 2 and a 16-byte tag
    between payload and CRC: header(18) + payload + tag(16) + CRC-32 (over all before it).
    The tag is BLAKE2b-128 keyed with the shared key (personalisation ``redins-bus-v2``)
    over header + payload. A host without the key cannot make a frame the navigation
    computer accepts; replays of genuine frames are the session rules' business.

    Args:
        key: 16 to 64 bytes shared by the sensor block and the navigation computer.
    """

    def __init__(self, key: bytes):
        key = bytes(key)
        if not 16 <= len(key) <= 64:
            raise ValueError(f"authentication key of {len(key)} bytes: 16 to 64 expected")

        self._new = lambda data: hashlib.blake2b(data, digest_size=TAG_SIZE, key=key, person=_AUTH_PERSON)

    def sign(self, frames: bytes) -> bytes:
        """Version-1 frames (back to back, well formed) → the same frames authenticated."""
        out = []
        i, n = 0, len(frames)
        while i < n:
            plen = frames[i + 4] | (frames[i + 5] << 8)
            body = bytearray(frames[i:i + HEADER_SIZE + plen])
            body[2] = AUTH_VERSION
            body += self._new(body).digest()
            out.append(bytes(body) + struct.pack("<I", zlib.crc32(body)))
            i += HEADER_SIZE + plen + CRC_SIZE
        return b"".join(out)

    def verify(self, data: np.ndarray) -> tuple[np.ndarray, int]:
        """The authenticated frames of a datagram with a valid tag, as version-1 frames
        (for the decoder), and the number of frame candidates refused."""
        raw = data.tobytes() if isinstance(data, np.ndarray) else bytes(data)
        out = []
        bad = 0
        i, n = 0, len(raw)
        while True:
            j = raw.find(SYNC, i)
            if j < 0 or j + 6 > n:
                break
            if raw[j + 2] != AUTH_VERSION:
                bad += 1  # a frame without authentication (or junk with a sync word)
                i = j + 1
                continue
            plen = raw[j + 4] | (raw[j + 5] << 8)
            end = j + HEADER_SIZE + plen + TAG_SIZE
            if plen > MAX_PAYLOAD or end + CRC_SIZE > n:
                bad += 1
                i = j + 1
                continue
            body = raw[j:j + HEADER_SIZE + plen]
            if not hmac.compare_digest(self._new(body).digest(), raw[j + HEADER_SIZE + plen:end]):
                bad += 1
                i = j + 1
                continue
            v1 = b"\xeb\x90\x01" + body[3:]
            out.append(v1 + struct.pack("<I", zlib.crc32(v1)))
            i = end + CRC_SIZE
        return np.frombuffer(b"".join(out), dtype=np.uint8), bad


# --------------------------------------------------------------------------------------
# Decoder
# --------------------------------------------------------------------------------------
class BusDecoder:
    """Strict, stateful sensor-bus decoder.

    ``feed`` takes arbitrary chunks of a byte stream (packets may be split across chunks;
    an incomplete tail of at most one packet is carried over); ``feed_datagram`` takes one
    UDP datagram holding whole packets (an incomplete tail is rejected as truncated).
    Neither raises on any byte content. Sequence rules (per packet type, modulo 2**32):
    a forward jump of d delivers the packet and adds d to ``gaps``; a packet behind the
    newest by less than ``SEQ_WINDOW`` is dropped as a duplicate (same number and CRC as
    one already seen) or as reordered (not seen: it is late, the chain is causal); a
    packet behind by ``SEQ_WINDOW`` or more, or with a seen number but other content, is
    a restart of the sender: delivered, flagged, and the type's history is reset.

    Args:
        n_gyro, n_accel: the block's module counts; None = take them from the first
            valid IMU packet. IMU packets of any other layout are counted in
            ``bad_layout`` and dropped.
    """

    def __init__(self, n_gyro: int | None = None, n_accel: int | None = None, *,
                 confirm_packets: int = CONFIRM_PACKETS, confirm_packets_slow: int = CONFIRM_PACKETS_SLOW,
                 confirm_s: float = CONFIRM_S, gap_max: int = GAP_MAX, dt_max_s: float = DT_MAX_S,
                 sync_s: float = SYNC_S, max_unit_time_s: float = MAX_UNIT_TIME_S,
                 count_range: tuple[int, int] | None = None, silence_s: float = CONFIRM_S,
                 auth_key: bytes | None = None):
        if (n_gyro is None) != (n_accel is None):
            raise ValueError("give both n_gyro and n_accel, or neither")
        if n_gyro is not None and not (N_MIN <= n_gyro <= N_MAX and N_MIN <= n_accel <= N_MAX):
            raise ValueError(f"n_gyro={n_gyro}, n_accel={n_accel}: each must be in {N_MIN}..{N_MAX}")
        if confirm_packets < 1 or confirm_packets_slow < 1 or gap_max < 0:
            raise ValueError("confirm_packets, confirm_packets_slow ≥ 1 and gap_max ≥ 0 expected")
        lo, hi = count_range if count_range is not None else (-32768, 32767)
        self._cfg = np.zeros(_N_CF, dtype=np.int64)
        self._cfg[_CF_CONFIRM] = confirm_packets
        self._cfg[_CF_CONFIRM_SLOW] = confirm_packets_slow
        self._cfg[_CF_CONFIRM_US] = int(round(confirm_s * 1e6))
        self._cfg[_CF_GAP_MAX] = gap_max
        self._cfg[_CF_MAX_T_US] = min(int(max_unit_time_s * 1e6), np.iinfo(np.int64).max)
        self._cfg[_CF_COUNT_LO] = int(lo)
        self._cfg[_CF_COUNT_HI] = int(hi)
        self._cfg[_CF_SYNC_US] = int(round(sync_s * 1e6))
        self._cfg[_CF_DT_MAX_US] = int(round(dt_max_s * 1e6))
        self._cfg[_CF_SILENCE_NS] = int(round(silence_s * 1e9))
        self._sess = np.zeros((_N_TYPES, _N_SS), dtype=np.int64)
        self._auth = FrameAuth(auth_key) if auth_key is not None else None
        self._auth_failed = 0
        self._layout = np.array([n_gyro or 0, n_accel or 0], dtype=np.int64)
        self._seq_state = np.zeros((_N_TYPES, 2), dtype=np.int64)
        self._ring_seq = np.full((_N_TYPES, SEQ_WINDOW), -1, dtype=np.int64)
        self._ring_crc = np.zeros((_N_TYPES, SEQ_WINDOW), dtype=np.int64)
        self._stats = np.zeros(_N_ST, dtype=np.int64)
        self._bytes_in = 0
        self._delivered = 0
        self._pending = np.zeros(0, dtype=np.uint8)
        self._scan_out = None

    @property
    def n_gyro(self) -> int | None:
        return int(self._layout[0]) or None

    @property
    def n_accel(self) -> int | None:
        return int(self._layout[1]) or None

    @property
    def pending(self) -> int:
        """Bytes carried over to the next ``feed`` (an incomplete packet candidate)."""
        return int(self._pending.shape[0])

    @property
    def stats(self) -> BusStats:
        """A snapshot of the counters."""
        s = BusStats(**{name: int(self._stats[slot]) for name, slot in _STAT_SLOTS.items()})
        s.bytes_in = self._bytes_in
        s.auth_failed = self._auth_failed
        return s

    def health_counts(self) -> dict[str, int]:
        """The outputs' health counters (``redins.outputs.HEALTH_KEYS``, as
        ``outputs.health_from_bus_stats(self.stats)``) from the counters directly."""
        s = self._stats.tolist()
        return {"packets_ok": s[_ST_OK], "gaps": s[_ST_GAPS], "bad_crc": s[_ST_BAD_CRC],
                "bad_length": s[_ST_BAD_LENGTH],
                "bad_other": s[_ST_BAD_VERSION] + s[_ST_UNKNOWN_TYPE] + s[_ST_OVERSIZE] + s[_ST_BAD_LAYOUT]
                + s[_ST_BAD_TIME] + s[_ST_RANGE] + s[_ST_REPLAY] + s[_ST_IMPLAUSIBLE] + self._auth_failed,
                "duplicates": s[_ST_DUP], "reordered": s[_ST_REORDER], "restarts": s[_ST_RESTART]}

    @staticmethod
    def _as_bytes(data) -> np.ndarray:
        if isinstance(data, np.ndarray):
            return np.ascontiguousarray(data).reshape(-1).view(np.uint8)
        return np.frombuffer(memoryview(data).cast("B"), dtype=np.uint8)

    @property
    def authenticated(self) -> bool:
        """Does this decoder accept only authenticated frames (an ``auth_key`` was given)?"""
        return self._auth is not None

    def feed(self, data, now_ns: int | None = None) -> DecodedBlock:
        """Decode a chunk of a byte stream.

        Parameters
        ----------
        data : bytes-like or ndarray of uint8
            The next bytes of the stream; packets may be split anywhere.
        now_ns : int, optional
            Arrival time of the chunk (wall clock, ns) for the session rules; None judges
            by the frames alone.

        Returns
        -------
        DecodedBlock
            The packets completed by this chunk, by type; rejected bytes are counted in
            ``stats``, never raised.
        """
        if self._auth is not None:
            raise ValueError("an authenticating decoder takes datagrams (feed_datagram), not a byte stream")
        arr = self._as_bytes(data)
        self._bytes_in += arr.shape[0]
        buf = np.concatenate([self._pending, arr]) if self._pending.shape[0] else arr
        block, used = self._run(buf, False, now_ns)
        self._pending = buf[used:].copy()
        return block

    def feed_datagram(self, data, now_ns: int | None = None) -> DecodedBlock:
        """Decode one datagram of whole packets; does not touch the stream carry-over.
        ``now_ns``: its arrival (wall clock, ns), as in :meth:`feed`."""
        arr = self._as_bytes(data)
        self._bytes_in += arr.shape[0]
        if self._auth is not None:
            arr, bad = self._auth.verify(arr)
            self._auth_failed += bad
        return self._run(arr, True, now_ns)[0]

    def flush(self) -> DecodedBlock:
        """End of stream: decide on the carried-over bytes (they can only be rejected)."""
        buf, self._pending = self._pending, np.zeros(0, dtype=np.uint8)
        return self._run(buf, True)[0]

    def feed_datagrams(self, buf, starts, stops, now_ns: int | None = None) -> tuple[DecodedBlock, np.ndarray]:
        """Decode several datagrams at once: datagram d is ``buf[starts[d]:stops[d]]``.

        The same as ``feed_datagram`` on each in order (the same packets, counters and
        sequence decisions), in one kernel call and one :class:`DecodedBlock`; also
        returns the number of packets each datagram delivered. For a receiver that
        reads a burst of small datagrams (one IMU packet each at 1 kHz)."""
        if self._auth is not None:
            # each datagram's tags verified on its own; the verified frames back to back in
            # one buffer, decoded in one kernel call as below
            raw = self._as_bytes(buf)
            self._bytes_in += int((np.asarray(stops) - np.asarray(starts)).sum()) if len(starts) else 0
            parts, a_new, b_new, pos = [], [], [], 0
            for a, b in zip(np.asarray(starts).tolist(), np.asarray(stops).tolist()):
                ok, bad = self._auth.verify(raw[a:b])
                self._auth_failed += bad
                parts.append(ok)
                a_new.append(pos)
                pos += ok.shape[0]
                b_new.append(pos)
            arr = np.concatenate(parts) if parts else raw[:0]
            return self._scan_many(arr, np.asarray(a_new, dtype=np.int64), np.asarray(b_new, dtype=np.int64), now_ns)
        arr = self._as_bytes(buf)
        starts = np.asarray(starts, dtype=np.int64)
        stops = np.asarray(stops, dtype=np.int64)
        self._bytes_in += int((stops - starts).sum()) if starts.shape[0] else 0
        return self._scan_many(arr, starts, stops, now_ns)

    def _scan_many(self, arr, starts, stops, now_ns) -> tuple[DecodedBlock, np.ndarray]:
        """The kernel over datagrams ``arr[starts[d]:stops[d]]`` (bytes already counted)."""
        nd = starts.shape[0]
        cap = int(stops[-1]) // _MIN_FRAME + nd + 1 if nd else 1
        off, typ, gap, rst = self._scan_buffers(cap)
        count = np.zeros(nd, dtype=np.int64)
        k = _scan_datagrams(arr, starts, stops, _CRC_TABLE, self._scan_state(), self._stats, (off, typ, gap, rst),
                            count, self._cfg, -1 if now_ns is None else int(now_ns))
        return self._block(arr, k, off, typ, gap, rst), count

    def _scan_state(self):
        """The session arrays :func:`_scan` updates: (seq_state, ring_seq, ring_crc, layout, sess)."""
        return self._seq_state, self._ring_seq, self._ring_crc, self._layout, self._sess

    def _scan_buffers(self, cap: int):
        """Output arrays of the scanner (kept between calls: the block copies what it uses)."""
        b = self._scan_out
        if b is None or b[0].shape[0] < cap:
            cap = max(cap, 256)
            b = self._scan_out = (np.empty(cap, dtype=np.int64), np.empty(cap, dtype=np.uint8),
                                  np.empty(cap, dtype=np.int64), np.empty(cap, dtype=np.bool_))
        return b

    def _run(self, buf: np.ndarray, final: bool, now_ns: int | None = None) -> tuple[DecodedBlock, int]:
        cap = buf.shape[0] // _MIN_FRAME + 1
        off, typ, gap, rst = self._scan_buffers(cap)
        k, used = _scan(buf, final, _CRC_TABLE, self._scan_state(), self._stats, (off, typ, gap, rst), self._cfg,
                        -1 if now_ns is None else int(now_ns))
        return self._block(buf, k, off, typ, gap, rst), used

    def _block(self, buf, k, off, typ, gap, rst) -> DecodedBlock:
        """The DecodedBlock of the k packets a scan delivered (offsets ``off`` into ``buf``)."""
        n_g, n_a = int(self._layout[0]), int(self._layout[1])
        typ = typ[:k]
        # packets per type: the types a datagram does not hold (most, at 1 kHz) cost no search
        per_type = np.bincount(typ, minlength=_N_TYPES).tolist() if k else [0] * _N_TYPES
        parts = {}
        for ptype, name in _TYPE_NAMES:
            kt = per_type[ptype]
            if kt == 0:
                parts[name] = _empty(ptype, n_g, n_a)
                continue
            idx = _arange(k) if kt == k else np.flatnonzero(typ == ptype)
            common = dict(gap_before=gap[idx], restart=rst[idx], arrival=self._delivered + idx)
            if ptype == PT_IMU:
                parts[name] = ImuPackets(**common, **_imu_columns(buf, off[idx], n_g, n_a))
                continue
            dt = _FIXED_DT[ptype]
            rec = _gather(buf, off[idx], dt.itemsize).view(dt).reshape(-1)
            parts[name] = _CLASSES[ptype](
                seq=rec["seq"].astype(np.uint32), t_us=rec["t_us"].astype(np.uint64), **common, **_columns(ptype, rec)
            )
        self._delivered += k
        return DecodedBlock(**parts)


def encode_adc_chunk(adc: dict, seq: int) -> tuple[bytes, int]:
    """IMU packets of one chunk of the simulator's raw ADC samples (``SimBlock.adc``: t s,
    gyro/accel counts, temperatures, status words), one packet per sample, sequence and
    sample counters from ``seq``. Returns (the bytes, the next sequence number)."""
    m = adc["t"].size
    data = encode_imu_block(seq, np.round(adc["t"] * 1e6).astype(np.int64), adc["gyro_counts"],
                            adc["accel_counts"], adc["temp_gyro"], adc["temp_accel"],
                            adc["status_gyro"], adc["status_accel"],
                            counter=np.arange(seq, seq + m)).tobytes()
    return data, seq + m
