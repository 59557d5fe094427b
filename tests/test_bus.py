"""Sensor-bus packets (redins.io.bus) against independent truths.

Truths used: the CRC catalogue check value, ``zlib.crc32``, packets built with ``struct``
from the byte tables of docs/wire-formats.md, the example hex dumps of that document, and
the documented sequence rules applied to streams whose defects the tests inject
themselves.
"""

from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from redins.io import bus
from redins.io.bus import BusDecoder, DecodedBlock

SYNC = b"\xeb\x90"
FAST = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])

# Payload layouts exactly as tabulated in docs/wire-formats.md.
BARO_FMT, MAG_FMT, GNSS_FMT, AIR_FMT = "<IhB", "<iiiB", "<iiiiiiIIIBB", "<ihB"


def imu_fmt(ng: int, na: int) -> str:
    return f"<BBIHH{ng}h{na}h{ng}h{na}h"


def frame(ptype: int, seq: int, t_us: int, payload: bytes, version: int = 1) -> bytes:
    """A packet built from the documented header layout, CRC by zlib."""
    body = SYNC + struct.pack("<BBHIQ", version, ptype, len(payload), seq, t_us) + payload
    return body + struct.pack("<I", zlib.crc32(body))


def stream_times(rng, m):
    """Unit-clock stamps of a plausible stream (session rules): from a random start that
    uses the high word, forward by random steps up to 10 s (a lost frame between two still leaves a step
    within bus.DT_MAX_S = 30 s)."""
    return int(rng.integers(0, 2**40)) + np.cumsum(rng.integers(0, 10_000_001, m))


def decode_all(data: bytes, chunks=None, **kw):
    """Feed ``data`` as a stream (split at ``chunks`` offsets), flush; one joined block."""
    dec = BusDecoder(**kw)
    cuts = [0] + sorted(c for c in (chunks or []) if 0 < c < len(data)) + [len(data)]
    blocks = [dec.feed(data[a:b]) for a, b in zip(cuts[:-1], cuts[1:])]
    blocks.append(dec.flush())
    return DecodedBlock.concatenate(blocks), dec


# ---------------------------------------------------------------------------------------
# CRC
# ---------------------------------------------------------------------------------------
def test_crc_catalogue_check_value():
    assert bus.crc32(b"123456789") == 0xCBF43926  # CRC-32/ISO-HDLC "check" in the catalogue
    assert bus.crc32(b"") == 0


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_crc_equals_zlib(data):
    assert bus.crc32(data) == zlib.crc32(data)


# ---------------------------------------------------------------------------------------
# Hand-built packets ↔ encoder and decoder
# ---------------------------------------------------------------------------------------
def test_documented_sizes():
    assert [struct.calcsize(f) for f in (BARO_FMT, MAG_FMT, GNSS_FMT, AIR_FMT)] == [7, 13, 38, 7]
    assert bus.frame_size(bus.PT_IMU, 4, 4) == 64
    assert bus.frame_size(bus.PT_IMU, 16, 16) == 160
    assert [bus.frame_size(t) for t in (2, 3, 4, 5)] == [29, 35, 60, 29]


def test_docs_example_imu_packet():
    doc = bytes.fromhex(
        "eb 90 01 01 2a 00 07 00 00 00 40 e2 01 00 00 00 00 00 04 04 07 00 00 00 04 00 00 00"
        "64 00 38 ff ff 07 00 f8 ff ff 00 00 01 00 e8 03 d0 09 d1 09 13 fc 00 80 b8 0b b9 0b"
        "ba 0b bb 0b af 0d 7a e2"
    )
    enc = bus.encode_imu_block(
        7, [123456], [[100, -200, 2047, -2048]], [[-1, 0, 1, 1000]],
        [[25.12, 25.13, -10.05, np.nan]], [[30.0, 30.01, 30.02, 30.03]], status_gyro=4,
    )
    assert enc.tobytes() == doc
    out, dec = decode_all(doc)
    imu = out.imu
    assert imu.seq.tolist() == [7] and imu.t_us.tolist() == [123456] and imu.counter.tolist() == [7]
    assert imu.gyro.tolist() == [[100, -200, 2047, -2048]] and imu.accel.tolist() == [[-1, 0, 1, 1000]]
    np.testing.assert_array_equal(imu.temp_gyro, [[25.12, 25.13, -10.05, np.nan]])
    assert imu.status_gyro.tolist() == [4] and imu.status_accel.tolist() == [0]
    assert dec.stats.packets_ok == 1 and dec.stats.bad_sync_bytes == 0


def test_docs_example_baro_packet():
    doc = bytes.fromhex("eb 90 01 02 07 00 03 00 00 00 40 42 0f 00 00 00 00 00 14 9c 9a 00 f3 05 00 83 93 6a fe")
    assert bus.encode_baro_block(3, [1_000_000], [101325.0], [15.23]).tobytes() == doc
    out, _ = decode_all(doc)
    assert out.baro.pressure.tolist() == [101325.0] and out.baro.temperature.tolist() == [15.23]


@pytest.mark.parametrize("ng,na", [(3, 3), (4, 4), (6, 5), (3, 16), (16, 16)])
def test_hand_built_imu(ng, na):
    rng = np.random.default_rng(ng * 100 + na)
    g = rng.integers(-2048, 2048, ng).tolist()
    a = rng.integers(-2048, 2048, na).tolist()
    tg = rng.integers(-4000, 8000, ng).tolist()
    ta = rng.integers(-4000, 8000, na).tolist()
    seq, t_us, counter, sg, sa = 4_000_000_000, 2**40 + 17, 123_456_789, 0x8001, 0x0002
    pkt = frame(1, seq, t_us, struct.pack(imu_fmt(ng, na), ng, na, counter, sg, sa, *g, *a, *tg, *ta))
    assert len(pkt) == 32 + 4 * (ng + na)
    enc = bus.encode_imu_block(seq, [t_us], [g], [a], np.array([tg]) / 100, np.array([ta]) / 100, sg, sa, [counter])
    assert enc.tobytes() == pkt
    out, dec = decode_all(b"\x00\xeb" + pkt + b"\x90", n_gyro=ng, n_accel=na)
    imu = out.imu
    assert len(imu) == 1
    assert (imu.seq[0], imu.t_us[0], imu.counter[0]) == (seq, t_us, counter)
    assert imu.gyro[0].tolist() == g and imu.accel[0].tolist() == a
    assert np.rint(imu.temp_gyro[0] * 100).tolist() == tg and np.rint(imu.temp_accel[0] * 100).tolist() == ta
    assert (imu.status_gyro[0], imu.status_accel[0]) == (sg, sa)
    assert dec.stats.bad_sync_bytes == 3 and dec.stats.packets_ok == 1


def test_hand_built_slow_types():
    baro = frame(2, 11, 5_000, struct.pack(BARO_FMT, 9_876_543, -1234, 1))
    mag = frame(3, 12, 6_000, struct.pack(MAG_FMT, 21_000, -3_500, 45_000, 0))
    gnss = frame(4, 13, 7_000, struct.pack(GNSS_FMT, 479_500_000, -1_234_567_890, 1_000_123, 50_001, -2_000, 300, 1500, 2500, 120, 6, 14))
    air = frame(5, 14, 8_000, struct.pack(AIR_FMT, 42_125, -32768, 0))
    assert bus.encode_baro_block(11, [5_000], [98765.43], [-12.34], [1]).tobytes() == baro
    assert bus.encode_mag_block(12, [6_000], [[21_000, -3_500, 45_000]]).tobytes() == mag
    assert bus.encode_gnss_block(13, [7_000], [47.95], [-123.456789], [1000.123], [[50.001, -2.0, 0.3]],
                                 [1.5], [2.5], [0.12], [6], [14]).tobytes() == gnss
    assert bus.encode_airspeed_block(14, [8_000], [42.125]).tobytes() == air
    out, dec = decode_all(gnss + air + baro + mag)
    assert dec.stats.packets_ok == 4
    b, m, g, s = out.baro, out.mag, out.gnss, out.airspeed
    assert (b.seq[0], b.t_us[0], b.pressure[0], b.temperature[0], b.status[0]) == (11, 5000, 98765.43, -12.34, 1)
    assert m.field.tolist() == [[21000.0, -3500.0, 45000.0]] and m.status.tolist() == [0]
    assert (g.lat[0], g.lon[0], g.alt[0]) == (47.95, -123.456789, 1000.123)
    assert g.vel.tolist() == [[50.001, -2.0, 0.3]]
    assert (g.hacc[0], g.vacc[0], g.sacc[0], g.fix_type[0], g.nsats[0]) == (1.5, 2.5, 0.12, 6, 14)
    assert s.tas.tolist() == [42.125] and np.isnan(s.temperature[0])
    assert g.arrival.tolist() == [0] and s.arrival.tolist() == [1] and b.arrival.tolist() == [2]


# ---------------------------------------------------------------------------------------
# Round trips (block encoders → decoder), exact at the wire resolution
# ---------------------------------------------------------------------------------------
def random_blocks(rng, ng, na, n_imu, n_slow, seq0=None):
    """Wire integers of every type and their encoded frames. Returns (frames by type, truth)."""
    s0 = (lambda: int(rng.integers(0, 2**32))) if seq0 is None else (lambda: seq0)
    truth, frames = {}, {}

    def split(x, size):
        return [bytes(x[k : k + size]) for k in range(0, len(x), size)]

    m = n_imu
    t = {
        "seq0": s0(), "t_us": stream_times(rng, m),
        "gyro": rng.integers(-2048, 2048, (m, ng)), "accel": rng.integers(-2048, 2048, (m, na)),
        "tg": rng.integers(-32767, 32768, (m, ng)), "ta": rng.integers(-32767, 32768, (m, na)),
        "sg": rng.integers(0, 2**16, m), "sa": rng.integers(0, 2**16, m), "counter": rng.integers(0, 2**32, m),
    }
    tg = t["tg"] / 100.0
    tg[rng.random(tg.shape) < 0.1] = np.nan  # "no reading"
    t["tg_f"] = tg
    enc = bus.encode_imu_block(t["seq0"], t["t_us"], t["gyro"], t["accel"], tg, t["ta"] / 100.0, t["sg"], t["sa"], t["counter"])
    truth[1], frames[1] = t, split(enc, bus.frame_size(1, ng, na))
    m = n_slow
    for ptype in (2, 3, 4, 5):
        t = {"seq0": s0(), "t_us": stream_times(rng, m)}
        if ptype == 2:
            t.update(p=rng.integers(0, 2**32, m), temp=rng.integers(-32767, 32768, m), status=rng.integers(0, 256, m))
            enc = bus.encode_baro_block(t["seq0"], t["t_us"], t["p"] / 100, t["temp"] / 100, t["status"])
        elif ptype == 3:
            t.update(b=rng.integers(-(2**31), 2**31, (m, 3)), status=rng.integers(0, 256, m))
            enc = bus.encode_mag_block(t["seq0"], t["t_us"], t["b"], t["status"])
        elif ptype == 4:
            t.update(lat=rng.integers(-900_000_000, 900_000_001, m), lon=rng.integers(-1_800_000_000, 1_800_000_001, m),
                     alt=rng.integers(-(2**31), 2**31, m), vel=rng.integers(-(2**31), 2**31, (m, 3)),
                     acc=rng.integers(0, 2**32, (m, 3)), fix=rng.integers(0, 256, m), ns=rng.integers(0, 256, m))
            enc = bus.encode_gnss_block(t["seq0"], t["t_us"], t["lat"] / 1e7, t["lon"] / 1e7, t["alt"] / 1e3, t["vel"] / 1e3,
                                        t["acc"][:, 0] / 1e3, t["acc"][:, 1] / 1e3, t["acc"][:, 2] / 1e3, t["fix"], t["ns"])
        else:
            t.update(tas=rng.integers(-(2**31), 2**31, m), temp=rng.integers(-32767, 32768, m), status=rng.integers(0, 256, m))
            enc = bus.encode_airspeed_block(t["seq0"], t["t_us"], t["tas"] / 1e3, t["temp"] / 100, t["status"])
        truth[ptype], frames[ptype] = t, split(enc, bus.frame_size(ptype))
    return frames, truth


def seqs(t, idx):
    return [(t["seq0"] + int(k)) % 2**32 for k in idx]


def check_fields(out: DecodedBlock, truth, keep=None):
    """Decoded packets equal the truth rows ``keep[type]`` (default: all), in that order."""
    for ptype, name in ((1, "imu"), (2, "baro"), (3, "mag"), (4, "gnss"), (5, "airspeed")):
        t, p = truth[ptype], getattr(out, name)
        idx = np.arange(len(t["t_us"])) if keep is None else np.asarray(keep[ptype], dtype=int)
        assert p.seq.tolist() == seqs(t, idx), name
        assert p.t_us.tolist() == t["t_us"][idx].tolist(), name
        if ptype == 1:
            assert np.array_equal(p.gyro, t["gyro"][idx]) and np.array_equal(p.accel, t["accel"][idx])
            np.testing.assert_array_equal(p.temp_gyro, t["tg_f"][idx])
            assert np.array_equal(np.rint(p.temp_accel * 100), t["ta"][idx])
            assert np.array_equal(p.status_gyro, t["sg"][idx]) and np.array_equal(p.status_accel, t["sa"][idx])
            assert np.array_equal(p.counter, t["counter"][idx])
        elif ptype == 2:
            assert np.array_equal(np.rint(p.pressure * 100), t["p"][idx])
            assert np.array_equal(np.rint(p.temperature * 100), t["temp"][idx])
            assert np.array_equal(p.status, t["status"][idx])
        elif ptype == 3:
            assert np.array_equal(p.field, t["b"][idx]) and np.array_equal(p.status, t["status"][idx])
        elif ptype == 4:
            assert np.array_equal(np.rint(p.lat * 1e7), t["lat"][idx]) and np.array_equal(np.rint(p.lon * 1e7), t["lon"][idx])
            assert np.array_equal(np.rint(p.alt * 1e3), t["alt"][idx]) and np.array_equal(np.rint(p.vel * 1e3), t["vel"][idx])
            acc = np.stack([p.hacc, p.vacc, p.sacc], axis=1)
            assert np.array_equal(np.rint(acc * 1e3), t["acc"][idx])
            assert np.array_equal(p.fix_type, t["fix"][idx]) and np.array_equal(p.nsats, t["ns"][idx])
        else:
            assert np.array_equal(np.rint(p.tas * 1e3), t["tas"][idx])
            assert np.array_equal(np.rint(p.temperature * 100), t["temp"][idx])
            assert np.array_equal(p.status, t["status"][idx])


@pytest.mark.parametrize("ng,na", [(3, 3), (4, 4), (5, 7), (16, 16)])
def test_round_trip_all_types(ng, na):
    rng = np.random.default_rng(ng + 17 * na)
    frames, truth = random_blocks(rng, ng, na, n_imu=500, n_slow=40, seq0=2**32 - 5)  # crosses the wrap
    data = b"".join(b"".join(frames[t]) for t in (4, 1, 3, 2, 5))
    out, dec = decode_all(data, chunks=rng.integers(0, len(data), 30).tolist(), n_gyro=ng, n_accel=na)
    check_fields(out, truth)
    s = dec.stats
    assert s.packets_ok == 500 + 4 * 40 and s.rejected == 0 and s.gaps == 0 and s.restarts == 0
    assert s.bytes_in == len(data) and s.bad_sync_bytes == 0


def test_one_byte_at_a_time():
    rng = np.random.default_rng(5)
    frames, truth = random_blocks(rng, 4, 4, n_imu=20, n_slow=3)
    data = b"".join(b"".join(frames[t]) for t in (1, 2, 3, 4, 5))
    out, dec = decode_all(data, chunks=list(range(len(data))))
    check_fields(out, truth)
    assert dec.stats.packets_ok == 32 and dec.stats.bad_sync_bytes == 0


def test_encoder_rejects_bad_input():
    g = np.zeros((2, 4), int)
    with pytest.raises(ValueError):
        bus.encode_imu_block(0, [0, 1], np.zeros((2, 2), int), g)  # N_g < 3
    with pytest.raises(ValueError):
        bus.encode_imu_block(0, [0, 1], g + 40000, g)  # beyond int16
    with pytest.raises(ValueError):
        bus.encode_imu_block(0, [0, 1, 2], g, g)  # t_us of the wrong length
    with pytest.raises(ValueError):
        bus.encode_imu_block(0, [0, 1], g, g, temp_gyro=400.0)  # beyond the 0.01 °C int16
    with pytest.raises(ValueError):
        bus.encode_baro_block(0, [0], [-1.0])  # negative pressure
    with pytest.raises(ValueError):
        bus.encode_gnss_block(0, [0], [91.0], [0.0], [0.0], [[0, 0, 0]], [1], [1], [1])


# ---------------------------------------------------------------------------------------
# Rejections, each counted in its documented counter
# ---------------------------------------------------------------------------------------
def imu_frame(seq, ng=4, na=4, t_us=None, fill=0):
    pl = struct.pack(imu_fmt(ng, na), ng, na, seq, 0, 0, *([fill] * (2 * (ng + na))))
    return frame(1, seq, seq * 1000 if t_us is None else t_us, pl)


BARO_PL = struct.pack(BARO_FMT, 10_000_000, 2000, 0)


@pytest.mark.parametrize(
    "bad,counter",
    [
        (frame(2, 0, 0, BARO_PL, version=2), "bad_version"),
        (frame(9, 0, 0, BARO_PL), "unknown_type"),
        (frame(0, 0, 0, BARO_PL), "unknown_type"),
        (frame(2, 0, 0, BARO_PL + b"\x00"), "bad_length"),  # valid CRC, wrong length for the type
        (frame(1, 0, 0, struct.pack(imu_fmt(2, 4), 2, 4, 0, 0, 0, *[0] * 12)), "bad_length"),  # N_g = 2
        (frame(1, 0, 0, struct.pack(imu_fmt(4, 4), 4, 3, 0, 0, 0, *[0] * 16)), "bad_length"),  # N_a ≠ length
        (SYNC + struct.pack("<BBHIQ", 1, 2, 600, 0, 0) + bytes(20), "oversize"),
        (imu_frame(0)[:-1] + bytes([imu_frame(0)[-1] ^ 0xFF]), "bad_crc"),
    ],
    ids=["version", "type9", "type0", "baro_len", "imu_ng2", "imu_na_vs_len", "oversize", "crc"],
)
def test_rejected_frames(bad, counter):
    good = [imu_frame(s) for s in range(3)]
    data = good[0] + bad + good[1] + good[2]
    for mode in ("stream", "datagram"):
        if mode == "stream":
            out, dec = decode_all(data, chunks=[len(good[0]) + 3])
        else:
            dec = BusDecoder()
            out = dec.feed_datagram(data)
        s = dec.stats
        assert out.imu.seq.tolist() == [0, 1, 2], mode
        assert getattr(s, counter) == 1 and s.rejected == 1, (mode, s)
        assert s.bad_sync_bytes == len(bad) and s.packets_ok == 3


def test_truncated_datagram_and_stream_end():
    pk = [imu_frame(s) for s in range(3)]
    dec = BusDecoder(4, 4)
    out = dec.feed_datagram(pk[0] + pk[1] + pk[2][:40])
    assert out.imu.seq.tolist() == [0, 1] and dec.stats.bad_length == 1 and dec.stats.bad_sync_bytes == 40
    dec = BusDecoder(4, 4)
    assert len(dec.feed(pk[0] + pk[1][:5]).imu) == 1 and dec.pending == 5
    assert len(dec.flush()) == 0 and dec.stats.bad_length == 1 and dec.pending == 0
    assert dec.stats.bytes_in == 64 + 5 and dec.stats.bad_sync_bytes == 5


def test_layout_is_checked_or_learned():
    data = imu_frame(0, 3, 5) + imu_frame(0, 4, 4) + imu_frame(1, 3, 5)
    out, dec = decode_all(data, n_gyro=4, n_accel=4)
    assert out.imu.gyro.shape == (1, 4) and dec.stats.bad_layout == 2 and dec.stats.bad_sync_bytes == 0
    out, dec = decode_all(data)  # unconfigured: the first IMU packet fixes (3, 5)
    assert out.imu.gyro.shape == (2, 3) and out.imu.seq.tolist() == [0, 1]
    assert (dec.n_gyro, dec.n_accel) == (3, 5) and dec.stats.bad_layout == 1


# ---------------------------------------------------------------------------------------
# Sequence rules
# ---------------------------------------------------------------------------------------
def run_seq(seq_list, **frame_kw):
    """IMU frames of these sequence numbers, the unit clock 1 ms per number counted from the
    first (modulo 2**32: a wrap is no step back in time), so a copy has the same bytes."""
    s0 = seq_list[0]
    data = b"".join(imu_frame(s, t_us=1000 * (((s - s0) % 2**32) + 1), **frame_kw) for s in seq_list)
    out, dec = decode_all(data)
    return out.imu, dec.stats


def test_sequence_gap_duplicate_reorder():
    imu, s = run_seq([10, 11, 13, 14, 14, 16, 15, 17])
    assert imu.seq.tolist() == [10, 11, 13, 14, 16, 17]
    assert imu.gap_before.tolist() == [0, 0, 1, 0, 1, 0]
    assert (s.gaps, s.duplicates, s.reordered, s.restarts) == (2, 1, 1, 0)
    imu, s = run_seq([0, 2, 1, 1])  # a second copy of a late packet is a duplicate
    assert imu.seq.tolist() == [0, 2] and (s.reordered, s.duplicates) == (1, 1)


def test_sequence_wraps_without_restart():
    imu, s = run_seq([2**32 - 2, 2**32 - 1, 0, 1])
    assert imu.seq.tolist() == [2**32 - 2, 2**32 - 1, 0, 1] and s.gaps == 0 and s.restarts == 0
    imu, s = run_seq([2**32 - 1, 2])
    assert s.gaps == 2 and imu.gap_before.tolist() == [0, 2]


def test_sequence_forward_jump_within_the_limit_is_a_gap():
    data = imu_frame(0, t_us=1000) + imu_frame(1, t_us=2000)
    data += imu_frame(bus.GAP_MAX + 1, t_us=2000 + int(bus.DT_MAX_S * 1e6) - 1)  # both within the limits
    out, dec = decode_all(data)
    s = dec.stats
    assert len(out.imu) == 3 and s.gaps == bus.GAP_MAX - 1 and s.restarts == 0 and s.implausible == 0


def confirm_index(t_us, need=bus.CONFIRM_PACKETS):
    """Index of the frame that confirms a new stream with unit-clock stamps ``t_us`` (the
    documented rule: the need-th frame in sequence, CONFIRM_S of its clock after its first)."""
    t = np.asarray(t_us)
    ok = (np.arange(t.size) + 1 >= need) & (t - t[0] >= bus.CONFIRM_S * 1e6)
    return int(np.flatnonzero(ok)[0])


def test_one_frame_beyond_the_limits_changes_nothing():
    """Valid CRC, a sequence jump beyond GAP_MAX (or a clock jump beyond DT_MAX_S): one such
    frame is counted implausible and the stream goes on as if it had not come."""
    ok = [imu_frame(k, t_us=1000 * k) for k in range(20)]
    far = imu_frame(10 + bus.GAP_MAX + 5, t_us=10_000)
    late_clock = imu_frame(10, t_us=10_000 + int(bus.DT_MAX_S * 1e6) + 1)
    out, dec = decode_all(b"".join(ok[:10]) + far + late_clock + b"".join(ok[10:]))
    s = dec.stats
    assert out.imu.seq.tolist() == list(range(20))
    assert (s.implausible, s.gaps, s.restarts, s.replayed) == (2, 0, 0, 0)


def test_a_stream_resumed_beyond_the_limits_is_confirmed_as_new():
    t_new = [10_000_000 + 1000 * k for k in range(100)]  # 70 000 numbers further on
    data = b"".join(imu_frame(k, t_us=1000 * k) for k in range(10))
    data += b"".join(imu_frame(70_010 + k, t_us=t) for k, t in enumerate(t_new))
    out, dec = decode_all(data)
    c = confirm_index(t_new)
    assert out.imu.seq.tolist() == list(range(10)) + [70_010 + k for k in range(c, 100)]
    assert np.flatnonzero(out.imu.restart).tolist() == [10]
    s = dec.stats
    assert (s.restarts, s.confirming, s.implausible, s.gaps) == (1, c, 0, 0)


def test_restart_far_behind_is_confirmed_by_a_consistent_new_stream():
    # the unit restarted: numbers and clock start again from 0
    data = b"".join(imu_frame(k, t_us=1000 * k) for k in range(300, 600))
    data += b"".join(imu_frame(k, t_us=1000 * k) for k in range(100))
    out, dec = decode_all(data)
    c = confirm_index([1000 * k for k in range(100)])
    assert c == 50  # CONFIRM_S = 50 ms of a 1 kHz stream outweighs CONFIRM_PACKETS = 16
    assert len(out.imu) == 300 + 100 - c and dec.stats.restarts == 1 and dec.stats.gaps == 0
    assert np.flatnonzero(out.imu.restart).tolist() == [300] and out.imu.seq[300] == c
    assert (dec.stats.confirming, dec.stats.replayed) == (c, 0)


def test_replay_between_live_frames_never_takes_over():
    """Captured traffic played again while the unit is live: old numbers and clock, a
    consistent stream of its own, but the live stream keeps coming: every replayed frame
    is rejected and counted, none delivered, no restart."""
    live = [imu_frame(k, t_us=1000 * k) for k in range(1000, 1400)]
    old = [imu_frame(k, t_us=1000 * k) for k in range(0, 400)]
    for burst in (1, 5):  # replayed frames between two live ones
        data = []
        j = 0
        for f in live:
            data.append(f)
            data.extend(old[j:j + burst])
            j += burst
        out, dec = decode_all(b"".join(data))
        s = dec.stats
        assert out.imu.seq.tolist() == list(range(1000, 1400))
        assert (s.restarts, s.confirming, s.gaps) == (0, 0, 0) and s.replayed == min(400, 400 * burst)


def test_restart_soon_after_start_reuses_numbers_with_other_content():
    first = b"".join(imu_frame(k, t_us=1000 * k) for k in range(10))
    again = b"".join(imu_frame(k, t_us=1000 * k + 7) for k in range(60))  # rebooted sender
    out, dec = decode_all(first + again)
    # its first ten frames reuse numbers already seen with other content: held as a new
    # stream to confirm; its eleventh (number 10, clock 10.007 ms) continues the stream
    # seen so far, so the candidate is dropped and the stream goes on without a restart
    assert out.imu.seq.tolist() == list(range(10)) + list(range(10, 60))
    assert out.imu.t_us[10] == 10_007 and out.imu.gap_before.sum() == 0
    assert dec.stats.restarts == 0 and dec.stats.replayed == 10
    assert dec.stats.duplicates == 0 and dec.stats.reordered == 0
    out, dec = decode_all(first + again[:64 * 5])  # five frames of it: not confirmed, counted
    assert out.imu.seq.tolist() == list(range(10)) and dec.stats.restarts == 0 and dec.stats.replayed == 5
    out, dec = decode_all(first + first[:64 * 5])  # same bytes again: duplicates, not a restart
    assert len(out.imu) == 10 and dec.stats.duplicates == 5 and dec.stats.restarts == 0


def test_sequences_are_per_type():
    baro = bus.encode_baro_block(100, [1, 2, 3], [1e5, 1e5, 1e5]).tobytes()
    data = imu_frame(0) + baro[:29] + imu_frame(1) + baro[29:] + imu_frame(2)
    out, dec = decode_all(data)
    assert out.imu.seq.tolist() == [0, 1, 2] and out.baro.seq.tolist() == [100, 101, 102]
    assert dec.stats.gaps == 0 and out.imu.arrival.tolist() == [0, 2, 5]


# ---------------------------------------------------------------------------------------
# Property-based fuzzing
# ---------------------------------------------------------------------------------------
def check_byte_accounting(dec: BusDecoder, valid_frame_bytes: int):
    s = dec.stats
    assert s.bytes_in == valid_frame_bytes + s.bad_sync_bytes + dec.pending


@settings(max_examples=3000, **FAST)
@given(data=st.binary(max_size=300), seed=st.integers(0, 2**32 - 1), syncs=st.integers(0, 6))
def test_fuzz_random_bytes_never_raise(data, seed, syncs):
    rng = np.random.default_rng(seed)
    buf = bytearray(data)
    for _ in range(syncs):  # plant sync words (and plausible headers) so deeper checks run
        if len(buf) >= 6:
            k = int(rng.integers(0, len(buf) - 1))
            buf[k : k + 2] = SYNC
            if rng.random() < 0.5 and k + 6 <= len(buf):
                buf[k + 2 : k + 6] = bytes([1, int(rng.integers(1, 6))]) + struct.pack("<H", int(rng.choice([7, 13, 38, 42])))
    buf = bytes(buf)
    dec = BusDecoder()
    cuts = sorted(rng.integers(0, len(buf) + 1, int(rng.integers(0, 5))).tolist())
    for a, b in zip([0] + cuts, cuts + [len(buf)]):
        dec.feed(buf[a:b])
    check_byte_accounting(dec, 0)
    dec.flush()
    check_byte_accounting(dec, 0)
    assert dec.pending == 0 and dec.stats.packets_ok == 0
    dg = BusDecoder()
    dg.feed_datagram(buf)
    assert dg.stats.bad_sync_bytes == len(buf) and dg.stats.packets_ok == 0


def flip(b: bytes, bits) -> bytes:
    x = bytearray(b)
    for bit in bits:
        x[bit // 8] ^= 1 << (bit % 8)
    return bytes(x)


@settings(max_examples=5000, **FAST)
@given(
    seed=st.integers(0, 2**32 - 1),
    layout=st.sampled_from([(3, 3), (4, 4), (6, 4), (16, 16)]),
    n_imu=st.integers(0, 8),
    n_slow=st.integers(0, 2),
    junk=st.lists(st.integers(0, 7), max_size=8),
    datagram=st.booleans(),
)
def test_fuzz_mixed_stream_recovers_every_valid_packet_once(seed, layout, n_imu, n_slow, junk, datagram):
    """Valid packets mixed with garbage, truncated and bit-flipped copies, and frames that
    fail each check, cut anywhere (stream) or grouped into datagrams: every valid packet
    comes out exactly once, unchanged and in order, and every byte is accounted for."""
    ng, na = layout
    rng = np.random.default_rng(seed)
    frames, truth = random_blocks(rng, ng, na, n_imu, n_slow)
    order = [t for t in (1, 2, 3, 4, 5) for _ in frames[t]]
    rng.shuffle(order)
    nxt = {t: iter(frames[t]) for t in frames}
    items = [next(nxt[t]) for t in order]  # each type keeps its own order
    pool = list(items) or [imu_frame(0, ng, na)]
    n_layout, n_checks = 0, {"bad_version": 0, "unknown_type": 0, "bad_length": 0, "oversize": 0}
    for kind in junk:
        src = pool[int(rng.integers(0, len(pool)))]
        if kind == 0:  # noise, sometimes opening with a sync word
            bad = (SYNC if rng.random() < 0.5 else b"") + rng.bytes(int(rng.integers(0, 40)))
        elif kind == 1:  # truncated copy of a valid packet; ≥ 5 bytes short, so the next
            # item's bytes cannot complete it into a valid frame (they would need to match the CRC)
            bad = src[: int(rng.integers(1, len(src) - 4))]
        elif kind == 2:  # 1-4 bit errors: always caught (CRC-32 Hamming distance ≥ 5 here)
            bad = flip(src, rng.choice(8 * len(src), int(rng.integers(1, 5)), replace=False))
        elif kind == 3:
            bad = frame(2, 0, 0, BARO_PL, version=int(rng.integers(2, 256)))
            n_checks["bad_version"] += 1
        elif kind == 4:
            bad = frame(int(rng.choice([0, 6, 7, 200, 255])), 0, 0, BARO_PL)
            n_checks["unknown_type"] += 1
        elif kind == 5:
            bad = frame(2, 0, 0, BARO_PL + rng.bytes(int(rng.integers(1, 30))))
            n_checks["bad_length"] += 1
        elif kind == 6:
            bad = SYNC + struct.pack("<BBHIQ", 1, 1, int(rng.integers(513, 65536)), 0, 0) + rng.bytes(10)
            n_checks["oversize"] += 1
        else:  # a valid IMU frame of another block
            bad = imu_frame(int(rng.integers(0, 2**32)), 5, 3) if layout != (5, 3) else imu_frame(0, 3, 3)
            n_layout += 1
        items.insert(int(rng.integers(0, len(items) + 1)), bad)
    data = b"".join(items)
    dec = BusDecoder(ng, na)
    if datagram:  # datagrams of consecutive whole items
        cuts = sorted(set(rng.integers(0, len(items) + 1, int(rng.integers(0, 4))).tolist()))
        groups = [items[a:b] for a, b in zip([0] + cuts, cuts + [len(items)])]
        blocks = [dec.feed_datagram(b"".join(g)) for g in groups]
    else:
        cuts = sorted(rng.integers(0, len(data) + 1, int(rng.integers(0, 8))).tolist())
        blocks = [dec.feed(data[a:b]) for a, b in zip([0] + cuts, cuts + [len(data)])]
        blocks.append(dec.flush())
    out = DecodedBlock.concatenate(blocks)
    check_fields(out, truth)
    s = dec.stats
    n_valid = sum(len(f) for f in frames.values())
    assert s.packets_ok == n_valid and len(out) == n_valid
    assert (s.gaps, s.duplicates, s.reordered, s.restarts) == (0, 0, 0, 0)
    assert s.bad_layout == n_layout
    for name, n in n_checks.items():
        assert getattr(s, name) >= n, name  # noise may add false-sync candidates, never fewer
    layout_bytes = n_layout * bus.frame_size(1, *((5, 3) if layout != (5, 3) else (3, 3)))
    check_byte_accounting(dec, sum(len(f) for fl in frames.values() for f in fl) + layout_bytes)
    assert dec.pending == 0


def find_all(data: bytes, pat: bytes) -> list[int]:
    out, i = [], data.find(pat)
    while i >= 0:
        out.append(i)
        i = data.find(pat, i + 1)
    return out


def same_type_neighbours(order, k):
    """Has packet k a packet of its type before it / after it in ``order``?"""
    return order[k] in order[:k], order[k] in order[k + 1 :]


@settings(max_examples=3000, **FAST)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_imu=st.integers(1, 12),
    n_slow=st.integers(0, 2),
    defect=st.sampled_from(["flip", "remove", "duplicate", "swap"]),
    where=st.integers(0, 10**6),
    bit=st.integers(0, 10**6),
    nchunks=st.integers(0, 6),
)
def test_fuzz_counters_account_for_each_injected_defect(seed, n_imu, n_slow, defect, where, bit, nchunks):
    """One defect in an otherwise clean stream is counted exactly as the documented rules
    say, and every other packet still comes out exactly once."""
    rng = np.random.default_rng(seed)
    frames, truth = random_blocks(rng, 4, 4, n_imu, n_slow)
    order = [t for t in (1, 2, 3, 4, 5) for _ in frames[t]]
    rng.shuffle(order)
    rank, pos = {t: 0 for t in frames}, []  # pos[k] = index of packet k within its type
    for t in order:
        pos.append(rank[t])
        rank[t] += 1
    pkts = [frames[t][i] for t, i in zip(order, pos)]
    n = len(pkts)
    k = where % n
    keep = {t: list(range(len(frames[t]))) for t in frames}
    before, after = same_type_neighbours(order, k)
    lost_gap = int(before and after)  # a lost packet is a gap once the next one arrives
    expect = dict(gaps=0, duplicates=0, reordered=0, restarts=0, rejected=0)
    stream = list(pkts)
    if defect == "flip":
        b = bit % (8 * len(pkts[k]))
        stream[k] = flip(pkts[k], [b])
        keep[order[k]].remove(pos[k])
        expect["gaps"] = lost_gap
        byte = b // 8
        expect["rejected"] = 0 if byte < 2 else 1  # a damaged sync word is just skipped
    elif defect == "remove":
        del stream[k]
        keep[order[k]].remove(pos[k])
        expect["gaps"] = lost_gap
    elif defect == "duplicate":
        stream.insert(k + 1 + where % (n - k), pkts[k])  # anywhere after the original
        expect["duplicates"] = 1
    else:
        t = order[k]
        later = [j for j in range(k + 1, n) if order[j] == t]
        assume(later)
        j = later[0]
        stream[k], stream[j] = stream[j], stream[k]  # packet k now arrives after its successor
        keep[t].remove(pos[k])
        expect["reordered"] = 1
        expect["gaps"] = int(before)
    data = b"".join(stream)
    starts = np.cumsum([0] + [len(p) for p in stream[:-1]]).tolist()
    assume(set(find_all(data, SYNC)) <= set(starts))  # keeps the accounting exact: no candidates inside packets
    cuts = rng.integers(0, len(data) + 1, nchunks).tolist()
    out, dec = decode_all(data, chunks=cuts, n_gyro=4, n_accel=4)
    check_fields(out, truth, keep)
    s = dec.stats
    got = dict(gaps=s.gaps, duplicates=s.duplicates, reordered=s.reordered, restarts=s.restarts, rejected=s.rejected)
    assert got == expect, (defect, got, expect)
    gap_sum = sum(int(getattr(out, f).gap_before.sum()) for f in ("imu", "baro", "mag", "gnss", "airspeed"))
    assert gap_sum == s.gaps
    if defect == "flip" and b // 8 >= 6:
        assert s.bad_crc == 1  # seq, time, payload or CRC damaged: the CRC catches it
    if defect == "flip" and b // 8 == 2:
        assert s.bad_version == 1
    delivered_bytes = sum(len(frames[t][i]) for t in keep for i in keep[t])
    dropped_bytes = len(pkts[k]) if defect in ("duplicate", "swap") else 0
    check_byte_accounting(dec, delivered_bytes + dropped_bytes)
    assert s.bad_sync_bytes == (len(pkts[k]) if defect == "flip" else 0)


def test_feed_datagrams_equals_one_at_a_time():
    """BusDecoder.feed_datagrams over datagrams laid back to back in one buffer gives the
    packets, the per-datagram counts and every counter of feed_datagram called on each
    in order — through lost, duplicated, reordered and corrupted frames."""
    rng = np.random.default_rng(11)
    ng, na = 4, 4
    frames = [imu_frame(s) for s in range(400)]
    order = []
    for i, f in enumerate(frames):
        r = rng.random()
        if r < 0.05:
            continue  # lost
        if r < 0.10:
            f = bytearray(f)
            f[int(rng.integers(6, len(f)))] ^= 0xFF  # corrupted
            f = bytes(f)
        order.append(f)
        if r > 0.95:
            order.append(f)  # duplicated
    for i in range(0, len(order) - 1, 37):
        order[i], order[i + 1] = order[i + 1], order[i]  # reordered
    one = BusDecoder(ng, na)
    blocks = [one.feed_datagram(d) for d in order]
    many = BusDecoder(ng, na)
    buf = np.frombuffer(b"".join(order), dtype=np.uint8)
    stops = np.cumsum([len(d) for d in order])
    starts = np.concatenate([[0], stops[:-1]])
    blk, counts = many.feed_datagrams(buf, starts, stops)
    assert counts.tolist() == [len(b) for b in blocks]
    seq_one = np.concatenate([b.imu.seq for b in blocks])
    assert np.array_equal(blk.imu.seq, seq_one)
    assert np.array_equal(blk.imu.gyro, np.concatenate([b.imu.gyro for b in blocks]))
    assert vars(many.stats) == vars(one.stats)
    assert one.stats.bad_crc > 0 and one.stats.duplicates > 0 and one.stats.gaps > 0
