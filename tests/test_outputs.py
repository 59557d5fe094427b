"""Navigation outputs (redins.outputs) against independent truths.

Truths used: packets built with ``struct`` from the byte table of docs/wire-formats.md
("Navigation output packet") and ``zlib.crc32``; the example hex dump of that document;
pymavlink's MAVLink 2 parser (CRC with CRC_EXTRA) plus an X.25 CRC computed here;
pynmeagps's NMEA parser plus an XOR checksum computed here; WGS84 radii, quaternions
(scipy) and unit conversions (1 kn = 1852/3600 m/s, degE7, mm, cm/s, cdeg) written out
in the tests.
"""

from __future__ import annotations

import io
import math
import re
import struct
import zlib
from functools import reduce
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from conftest import needs, optional
from scipy.spatial.transform import Rotation

from redins.outputs import (
    HEALTH_KEYS,
    NavEpoch,
    NavStatus,
    RateScheduler,
    epoch_from_row,
    epochs_from_columns,
    health_from_bus_stats,
    nav_arrays_from_columns,
)
from redins.outputs import navpacket as npk

FAST = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow])
DOCS = Path(__file__).resolve().parents[1] / "docs"
D2R = math.pi / 180.0
A_WGS, F_WGS = 6378137.0, 1 / 298.257223563
E2 = F_WGS * (2 - F_WGS)

ALIGNED_GNSS = NavStatus.ALIGNED | NavStatus.GNSS_AIDED


def epoch(**kw) -> NavEpoch:
    base = dict(
        t=12.5, time_unix=1_700_000_000.25, lat=48.0 * D2R, lon=47.9 * D2R, alt=1000.0,
        vel_ned=[10.0, -5.0, 1.0], euler=[0.1, -0.05, 30 * D2R],
        omega_b=[0.01, -0.02, 0.03], f_b=[0.1, 0.2, -9.8],
        sigma_pos=[2.0, 3.0, 4.0], sigma_vel=[0.1, 0.2, 0.3], sigma_att=[0.001, 0.002, 0.005],
        fdi=0, status=int(ALIGNED_GNSS), health={"packets_ok": 1000, "gaps": 3, "bad_crc": 1},
        alt_baro=990.0, baro_p=89874.6, baro_t=12.3,
    )
    base.update(kw)
    return NavEpoch(**base)


# =======================================================================================
# Navigation packet
# =======================================================================================
# The layout as tabulated in docs/wire-formats.md: (offset, struct code, field).
DOC_LAYOUT = [
    (0, "2s", "sync"), (2, "B", "version"), (3, "B", "type"), (4, "H", "length"), (6, "I", "seq"),
    (10, "Q", "t_us"), (18, "d", "time_unix"), (26, "d", "lat"), (34, "d", "lon"), (42, "d", "alt"),
    (50, "H", "status"), (52, "I", "fdi"), (56, "f", "alt_baro"),
    (60, "3f", "vel_ned"), (72, "4f", "q"), (88, "3f", "euler"), (100, "3f", "omega_b"),
    (112, "3f", "f_b"), (124, "3f", "sigma_pos"), (136, "3f", "sigma_vel"), (148, "3f", "sigma_att"),
    (160, "f", "baro_p"), (164, "f", "baro_t"), (168, "8I", "health"),
]


def doc_packet(values: dict) -> bytes:
    """A packet built field by field at the documented offsets, CRC by zlib."""
    buf = bytearray(204)
    for off, code, name in DOC_LAYOUT:
        v = values[name]
        struct.pack_into("<" + code, buf, off, *(v if isinstance(v, (list, tuple)) else [v]))
    struct.pack_into("<I", buf, 200, zlib.crc32(bytes(buf[:200])))
    return bytes(buf)


def doc_values(ep: NavEpoch, seq: int) -> dict:
    return dict(
        sync=b"\xeb\x91", version=1, type=1, length=182, seq=seq, t_us=round(ep.t * 1e6),
        time_unix=ep.time_unix, lat=ep.lat, lon=ep.lon, alt=ep.alt, status=ep.status, fdi=ep.fdi,
        alt_baro=ep.alt_baro, vel_ned=list(ep.vel_ned), q=list(ep.q), euler=list(ep.euler),
        omega_b=list(ep.omega_b), f_b=list(ep.f_b), sigma_pos=list(ep.sigma_pos),
        sigma_vel=list(ep.sigma_vel), sigma_att=list(ep.sigma_att), baro_p=ep.baro_p, baro_t=ep.baro_t,
        health=[ep.health.get(k, 0) for k in HEALTH_KEYS],
    )


# The example of docs/wire-formats.md, "Navigation output packet".
DOC_EXAMPLE = dict(
    t=12.5, time_unix=1_700_000_000.25, lat=0.75, lon=0.5, alt=100.25,
    vel_ned=[1.5, -2.25, 0.125], q=[1.0, 0.0, 0.0, 0.0], euler=[0.0, 0.0, 0.0],
    omega_b=[0.0, 0.0, 0.0], f_b=[0.0, 0.0, -9.75], sigma_pos=[2.0, 2.0, 4.0],
    sigma_vel=[0.125, 0.125, 0.25], sigma_att=[0.001, 0.001, 0.004], fdi=0x00000004,
    status=0x0023, health={"packets_ok": 100000, "gaps": 2, "bad_crc": 1}, alt_baro=99.5,
    baro_p=100000.0, baro_t=15.5,
)


def test_packet_matches_documented_layout():
    ep = epoch(fdi=(1 << 2) | (1 << 17), status=0x0023)
    assert npk.encode_nav(ep, 42) == doc_packet(doc_values(ep, 42))
    assert npk.FRAME_SIZE == 204 and npk.PAYLOAD_SIZE == 182
    # NaN fields (not available) stay NaN on the wire
    ep2 = NavEpoch(t=0.0, lat=None, lon=None, alt=None)
    assert npk.encode_nav(ep2, 0) == doc_packet(doc_values(ep2, 0))


def test_packet_doc_example_hex():
    text = (DOCS / "wire-formats.md").read_text()
    sec = text[text.index("## Navigation output packet"):]
    block = sec[sec.index("Example"):]
    block = block[block.index("```") + 3:]
    block = block[: block.index("```")]
    doc_bytes = bytes.fromhex(" ".join(re.findall(r"\b[0-9a-f]{2}\b", block)))
    ep = NavEpoch(**DOC_EXAMPLE)
    expected = doc_packet(doc_values(ep, 42))
    assert doc_bytes == expected
    assert npk.encode_nav(ep, 42) == expected


def test_float32_overflow_gives_inf_in_both_encoders():
    ep = epoch(vel_ned=[1e39, -1e39, 0.0], baro_p=1e300)
    d = npk.decode_nav(npk.encode_nav(ep, 3))
    assert d["vel_ned"][0] == math.inf and d["vel_ned"][1] == -math.inf and d["baro_p"] == math.inf
    arrays = {k: np.asarray([v]) for k, v in ep.as_dict().items() if k != "health"}
    assert npk.encode_nav_block(arrays, 3, health=ep.health) == npk.encode_nav(ep, 3)


def test_crc_is_the_bus_crc():
    from redins.io import bus

    b = npk.encode_nav(epoch(), 1)
    assert struct.unpack("<I", b[-4:])[0] == bus.crc32(b[:-4]) == zlib.crc32(b[:-4])


def f32_close(got, want):
    """Equal to the float32 rounding of want (relative 2**-24), NaN for NaN."""
    got, want = np.asarray(got, float), np.asarray(want, float)
    assert np.array_equal(np.isnan(got), np.isnan(want))
    m = ~np.isnan(want)
    assert np.all(np.abs(got[m] - want[m]) <= np.abs(want[m]) * 2.0**-24 + 1e-45)


finite = st.floats(-1e6, 1e6, allow_nan=False, width=64)
maybe = st.one_of(finite, st.just(math.nan))
vec3 = st.lists(maybe, min_size=3, max_size=3)


@settings(max_examples=300, **FAST)
@given(
    t=st.floats(0, 1e7), lat=st.floats(-math.pi / 2, math.pi / 2), lon=st.floats(-math.pi, math.pi),
    alt=st.floats(-1e4, 1e5), vel=vec3, q=st.lists(st.floats(-1, 1), min_size=4, max_size=4),
    w=vec3, f=vec3, sp=vec3, fdi=st.integers(0, 2**32 - 1), status=st.integers(0, 0xFFFF),
    seq=st.integers(0, 2**32 - 1), hv=st.lists(st.integers(0, 2**32 - 1), min_size=8, max_size=8),
    tu=maybe,
)
def test_packet_roundtrip(t, lat, lon, alt, vel, q, w, f, sp, fdi, status, seq, hv, tu):
    ep = NavEpoch(t=t, lat=lat, lon=lon, alt=alt, vel_ned=vel, q=q, euler=[0.1, -0.2, 0.3], omega_b=w, f_b=f,
                  sigma_pos=sp, sigma_vel=vel, sigma_att=w, fdi=fdi, status=status, time_unix=tu,
                  health=dict(zip(HEALTH_KEYS, hv)), baro_p=tu, baro_t=alt, alt_baro=alt)
    d = npk.decode_nav(npk.encode_nav(ep, seq))
    assert d is not None
    assert d["seq"] == seq and d["t_us"] == round(t * 1e6) and abs(d["t"] - t) <= 5e-7 + 1e-15 * t
    for k in ("lat", "lon", "alt"):  # float64: exact
        assert d[k] == getattr(ep, k)
    assert d["time_unix"] == tu or (math.isnan(tu) and math.isnan(d["time_unix"]))
    assert d["fdi"] == fdi and d["status"] == status
    assert [d["health"][k] for k in HEALTH_KEYS] == hv
    for k in ("vel_ned", "q", "euler", "omega_b", "f_b", "sigma_pos", "sigma_vel", "sigma_att",
              "alt_baro", "baro_p", "baro_t"):
        f32_close(d[k], getattr(ep, k))
    back = NavEpoch.from_dict(d)
    assert back.fdi == fdi and back.status == status


@pytest.fixture(scope="module")
def good_packet() -> bytes:
    return npk.encode_nav(epoch(fdi=5), 77)


def expected_reason(bit: int) -> str:
    byte = bit // 8
    return {0: "bad_sync", 1: "bad_sync", 2: "bad_version", 3: "unknown_type", 4: "bad_length",
            5: "bad_length"}.get(byte, "bad_crc")


@settings(max_examples=2500, **FAST)
@given(bit=st.integers(0, 204 * 8 - 1))
def test_every_bit_flip_rejected_and_counted(good_packet, bit):
    b = bytearray(good_packet)
    b[bit // 8] ^= 1 << (bit % 8)
    stats = npk.NavStats()
    assert npk.decode_nav(bytes(b), stats) is None
    reason = expected_reason(bit)
    assert getattr(stats, reason) == 1 and stats.rejected == 1 and stats.packets_ok == 0


@settings(max_examples=1500, **FAST)
@given(flips=st.sets(st.integers(0, 204 * 8 - 1), min_size=2, max_size=12))
def test_multi_bit_corruption_rejected(good_packet, flips):
    b = bytearray(good_packet)
    for bit in flips:
        b[bit // 8] ^= 1 << (bit % 8)
    stats = npk.NavStats()
    assert npk.decode_nav(bytes(b), stats) is None
    assert stats.rejected == 1


def test_truncation_and_trailing(good_packet):
    stats = npk.NavStats()
    for n in range(204):
        assert npk.decode_nav(good_packet[:n], stats) is None
    assert stats.truncated == 204 and stats.rejected == 204
    assert npk.decode_nav(good_packet + b"\x00", stats) is None and stats.trailing == 1
    assert npk.decode_nav(good_packet, stats) is not None and stats.packets_ok == 1
    assert npk.decode_nav(bytearray(good_packet)) is not None
    assert npk.decode_nav(memoryview(good_packet)) is not None


@settings(max_examples=1500, **FAST)
@given(data=st.binary(max_size=260))
def test_decode_never_raises(data):
    stats = npk.NavStats()
    assert npk.decode_nav(data, stats) is None
    assert stats.rejected == 1
    dec = npk.NavDecoder()
    assert dec.feed(data) == [] and dec.flush() == []
    assert dec.stats.packets_ok == 0


@settings(max_examples=150, **FAST)
@given(
    garbage=st.lists(st.binary(max_size=40), min_size=11, max_size=11),
    drop=st.sets(st.integers(0, 9), max_size=3),
    cuts=st.lists(st.integers(0, 3000), max_size=12),
)
def test_stream_decoder(garbage, drop, cuts):
    pk = [npk.encode_nav(epoch(t=0.1 * i), 2**32 - 3 + i) for i in range(10)]  # seq wraps
    sent = [i for i in range(10) if i not in drop]
    stream = garbage[0] + b"".join(pk[i] + garbage[k + 1] for k, i in enumerate(sent))
    dec = npk.NavDecoder()
    pos = [0] + sorted(c for c in cuts if 0 < c < len(stream)) + [len(stream)]
    out = []
    for a, b in zip(pos[:-1], pos[1:]):
        out += dec.feed(stream[a:b])
    out += dec.flush()
    assert [d["seq"] for d in out] == [(2**32 - 3 + i) & 0xFFFFFFFF for i in sent]
    assert dec.stats.packets_ok == len(sent)
    # gaps = packets dropped between the first and the last delivered one
    assert dec.stats.gaps == (sent[-1] - sent[0] + 1 - len(sent) if sent else 0)
    junk = sum(len(g) for g in garbage[: len(sent) + 1])
    assert dec.stats.bad_sync_bytes == junk and dec.pending == 0
    assert dec.stats.out_of_order == 0


def test_block_encoder_and_chain_columns():
    m = 7
    cols = {
        "t": np.arange(m) * 0.01, "lat": np.full(m, 48.0), "lon": np.linspace(47.9, 48.0, m),
        "alt": np.full(m, 1000.0), "vn": np.ones(m), "ve": np.zeros(m), "vd": -np.ones(m),
        "roll": np.full(m, 1.0), "pitch": np.full(m, -2.0), "heading": np.linspace(350, 370, m),
        "sigma_n": np.full(m, 2.0), "sigma_e": np.full(m, 3.0), "sigma_d": np.full(m, 4.0),
        "sigma_roll": np.full(m, 0.1), "sigma_pitch": np.full(m, 0.1), "sigma_heading": np.full(m, 0.5),
        "fdi": np.array([0, 0, 4, 4, 0, 0, 1 << 16]),
    }
    r = Rotation.from_euler("ZYX", np.column_stack([cols["heading"], cols["pitch"], cols["roll"]]), degrees=True)
    xyzw = r.as_quat()
    cols.update(qw=xyzw[:, 3], qx=xyzw[:, 0], qy=xyzw[:, 1], qz=xyzw[:, 2])
    eps = list(epochs_from_columns(cols, health={"gaps": 9}))
    single = b"".join(npk.encode_nav(e, 100 + i) for i, e in enumerate(eps))
    arrays = nav_arrays_from_columns(cols)
    arrays["status"] = np.array([e.status for e in eps])
    assert npk.encode_nav_block(arrays, 100, health={"gaps": 9}) == single
    # default status: ALIGNED, DEGRADED when fdi != 0
    assert [e.status for e in eps] == [1 if f == 0 else 1 | 32 for f in cols["fdi"]]
    # deg → rad and σ deg → rad at this edge, heading to [0, 2π)
    e2 = eps[2]
    assert e2.lat == pytest.approx(48.0 * math.pi / 180, abs=1e-15)
    assert e2.sigma_att[2] == pytest.approx(0.5 * math.pi / 180)
    assert 0 <= eps[-1].euler[2] < 2 * math.pi and eps[-1].euler[2] == pytest.approx(10 * math.pi / 180)


def test_epoch_from_row_completes_q_and_euler():
    row = {"t": 1.0, "lat": 10.0, "lon": -20.0, "alt": 5.0, "vn": 1.0, "ve": 2.0, "vd": 3.0,
           "roll": 10.0, "pitch": 20.0, "heading": 300.0, "fdi": 0}
    ep = epoch_from_row(row, status=int(ALIGNED_GNSS), health={"gaps": 1}, omega_b=[0, 0, 1])
    xyzw = Rotation.from_euler("ZYX", [300.0, 20.0, 10.0], degrees=True).as_quat()
    want = np.array([xyzw[3], *xyzw[:3]])
    want *= np.sign(want[0])
    assert np.allclose(ep.q, want, atol=1e-12)
    assert ep.vel_ned.tolist() == [1.0, 2.0, 3.0] and ep.omega_b.tolist() == [0, 0, 1]
    assert ep.gnss_aided and ep.health == {"gaps": 1}
    assert np.isnan(ep.sigma_pos).all() and np.isnan(ep.time_unix)
    row2 = {"t": 1.0, "lat": 10.0, "lon": -20.0, "alt": 5.0, "qw": want[0], "qx": want[1],
            "qy": want[2], "qz": want[3]}
    e2 = epoch_from_row(row2)
    assert np.allclose(np.degrees(e2.euler), [10.0, 20.0, 300.0], atol=1e-9)
    import pandas as pd

    e3 = epoch_from_row(pd.Series(row))
    assert np.allclose(e3.q, want, atol=1e-12)


def test_health_from_bus_stats():
    from redins.io.bus import BusStats

    s = BusStats(packets_ok=10, bad_crc=2, bad_length=3, bad_version=1, unknown_type=1, oversize=1,
                 bad_layout=1, gaps=5, duplicates=6, reordered=7, restarts=8)
    h = health_from_bus_stats(s)
    assert h == dict(packets_ok=10, gaps=5, bad_crc=2, bad_length=3, bad_other=4, duplicates=6,
                     reordered=7, restarts=8)


# =======================================================================================
# Rate scheduler
# =======================================================================================
def test_scheduler_look_ahead_agrees_with_due():
    """any_due_by(t) answers, without changing anything, whether due(t) will return a
    message: on irregular epochs, with a restart (time going back) in the middle."""
    rng = np.random.default_rng(2)
    for rates in ({"a": 1, "b": 50, "c": 30}, {"x": 7.0}, {"e": math.inf}, {"z": 0}):
        sch = RateScheduler(rates)
        t = 0.0
        for i in range(600):
            t = t + float(rng.choice([0.01, 0.02, 0.005])) if i != 300 else 0.5
            peek = sch.any_due_by(t)
            assert sch.any_due_by(t) == peek  # the look-ahead changed nothing
            assert peek == bool(sch.due(t)), (rates, i, t)


def test_scheduler_rates():
    sch = RateScheduler({"a": 1, "b": 50, "c": 30, "d": 0, "e": math.inf, "f": 100})
    counts = {k: 0 for k in "abcdef"}
    last_c, max_gap_c = None, 0.0
    n = 1000
    for i in range(n):  # 100 Hz epochs for 10 s; t accumulates float round-off
        t = i * 0.01
        for name in sch.due(t):
            counts[name] += 1
            if name == "c":
                if last_c is not None:
                    max_gap_c = max(max_gap_c, t - last_c)
                last_c = t
    assert counts["a"] == 10 and counts["b"] == 500 and counts["f"] == 1000
    assert counts["d"] == 0 and counts["e"] == n
    assert abs(counts["c"] - 300) <= 1 and max_gap_c <= 0.04 + 1e-9
    # b every 2nd epoch exactly
    sch2 = RateScheduler({"b": 50})
    assert [i for i in range(10) if sch2.due(i * 0.01)] == [0, 2, 4, 6, 8]
    # slower epochs than the rate: one per epoch, no burst
    sch3 = RateScheduler({"x": 100})
    assert all(sch3.due(i * 0.1) == ["x"] for i in range(20))
    # time going backwards re-anchors
    sch4 = RateScheduler({"h": 1})
    assert sch4.due(5.0) == ["h"] and sch4.due(5.5) == [] and sch4.due(0.0) == ["h"]
    with pytest.raises(ValueError):
        RateScheduler({"bad": -1})


# =======================================================================================
# MAVLink 2
# =======================================================================================
# pymavlink is the optional extra redins[protocols] (tests/conftest.py guards extras)
mav2 = optional("pymavlink.dialects.v20.common")
mavlink = optional("redins.outputs.mavlink") if mav2 is not None else None
needs_pymavlink = needs("pymavlink")


def x25(data: bytes) -> int:
    crc = 0xFFFF
    for b in data:
        tmp = b ^ (crc & 0xFF)
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


def split_frames(data: bytes) -> list[bytes]:
    """MAVLink 2 frames by their header (0xFD, len, …), no signing (incompat_flags 0)."""
    out, i = [], 0
    while i < len(data):
        assert data[i] == 0xFD, "MAVLink 2 magic"
        assert data[i + 2] == 0, "no incompat flags (unsigned)"
        n = 12 + data[i + 1]
        out.append(data[i:i + n])
        i += n
    return out


def parse(data: bytes, sysid=1, compid=197) -> list:
    """Parse with pymavlink (strict) and verify every frame's CRC independently."""
    frames = split_frames(data)
    parser = mav2.MAVLink(None)
    parser.robust_parsing = False
    msgs = parser.parse_buffer(data) or []
    assert len(msgs) == len(frames)
    for fr, m in zip(frames, msgs):
        assert m.get_type() != "BAD_DATA"
        msgid = fr[7] | fr[8] << 8 | fr[9] << 16
        assert msgid == m.get_msgId()
        crc_extra = mav2.mavlink_map[msgid].crc_extra
        assert x25(fr[1:-2] + bytes([crc_extra])) == struct.unpack("<H", fr[-2:])[0]
        assert (m.get_srcSystem(), m.get_srcComponent()) == (sysid, compid)
    seqs = [fr[4] for fr in frames]
    assert all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:]))
    return msgs


def by_type(msgs) -> dict:
    d = {}
    for m in msgs:
        d.setdefault(m.get_type(), []).append(m)
    return d


@needs_pymavlink
def test_mavlink_parser_rejects_corruption():
    out = mavlink.MavlinkOutput()
    b = bytearray(out.encode("ATTITUDE", epoch()))
    b[12] ^= 0x01
    parser = mav2.MAVLink(None)
    parser.robust_parsing = False
    with pytest.raises(Exception):
        parser.parse_buffer(bytes(b))


@needs_pymavlink
def test_mavlink_all_messages_parse_and_units():
    origin = (48.0 * D2R, 47.9 * D2R, 900.0)
    out = mavlink.MavlinkOutput(origin=origin)
    ep = epoch(fdi=(1 << 2) | (1 << 16), status=int(ALIGNED_GNSS | NavStatus.DEGRADED))
    msgs = by_type(parse(out.update(ep)))
    assert set(mavlink.DEFAULT_RATES) <= set(msgs)  # all due at the first epoch

    hb = msgs["HEARTBEAT"][0]
    assert (hb.type, hb.autopilot) == (mav2.MAV_TYPE_ONBOARD_CONTROLLER, mav2.MAV_AUTOPILOT_INVALID)
    assert hb.system_status == mav2.MAV_STATE_CRITICAL and hb.custom_mode == ep.status
    assert hb.mavlink_version == 3

    g = msgs["GLOBAL_POSITION_INT"][0]
    assert g.lat == round(48.0 * 1e7) and g.lon == round(47.9 * 1e7)
    assert g.alt == 1_000_000 and g.relative_alt == 100_000  # mm, above home 900 m
    assert (g.vx, g.vy, g.vz) == (1000, -500, 100)  # cm/s NED
    assert g.hdg == 3000 and g.time_boot_ms == 12500

    a = msgs["ATTITUDE"][0]
    assert (a.roll, a.pitch) == pytest.approx((0.1, -0.05), abs=1e-7)
    assert a.yaw == pytest.approx(30 * D2R, abs=1e-7)
    assert (a.rollspeed, a.pitchspeed, a.yawspeed) == pytest.approx((0.01, -0.02, 0.03), abs=1e-8)

    aq = msgs["ATTITUDE_QUATERNION"][0]
    xyzw = Rotation.from_euler("ZYX", [30 * D2R, -0.05, 0.1]).as_quat()
    assert [aq.q1, aq.q2, aq.q3, aq.q4] == pytest.approx([xyzw[3], *xyzw[:3]], abs=1e-7)

    hi = msgs["HIGHRES_IMU"][0]
    assert (hi.xacc, hi.yacc, hi.zacc) == pytest.approx((0.1, 0.2, -9.8), abs=1e-6)
    assert (hi.xgyro, hi.ygyro, hi.zgyro) == pytest.approx((0.01, -0.02, 0.03), abs=1e-8)
    assert hi.abs_pressure == pytest.approx(898.746, abs=1e-3)  # hPa
    assert hi.pressure_alt == pytest.approx(990.0) and hi.temperature == pytest.approx(12.3, abs=1e-5)
    assert hi.fields_updated == 0b1_1010_0011_1111 and hi.time_usec == 12_500_000
    assert all(math.isnan(v) for v in (hi.xmag, hi.ymag, hi.zmag))

    sp = msgs["SCALED_PRESSURE"][0]
    assert sp.press_abs == pytest.approx(898.746, abs=1e-3) and sp.temperature == 1230

    ss = msgs["SYS_STATUS"][0]
    gyro, acc, ahrs = (mav2.MAV_SYS_STATUS_SENSOR_3D_GYRO, mav2.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
                       mav2.MAV_SYS_STATUS_AHRS)
    gps, baro = mav2.MAV_SYS_STATUS_SENSOR_GPS, mav2.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    assert ss.onboard_control_sensors_present == gyro | acc | ahrs | gps | baro
    assert ss.onboard_control_sensors_health == ahrs | gps | baro  # a gyro and an accel excluded
    assert ss.errors_count1 == 3 and ss.errors_comm == 1
    assert ss.errors_count3 == 0x0004 and ss.errors_count4 == 0x0001
    assert ss.drop_rate_comm == round(10000 * 4 / 1004)

    nv = {m.name: m.value for m in msgs["NAMED_VALUE_INT"]}
    assert nv["RDN_FDI"] == (1 << 2) | (1 << 16) and nv["RDN_STAT"] == ep.status
    assert nv["RDN_OK"] == 1000 and nv["RDN_GAP"] == 3 and nv["RDN_CRC"] == 1
    assert len(msgs["NAMED_VALUE_INT"]) == 10  # no duplicate FDI/STAT from the change event

    texts = [m.text for m in msgs["STATUSTEXT"]]
    assert "redins FDI: gyro 3 accel 1 excluded" in texts


def meridian_radius(lat):
    return A_WGS * (1 - E2) / (1 - E2 * math.sin(lat) ** 2) ** 1.5


def normal_radius(lat):
    return A_WGS / math.sqrt(1 - E2 * math.sin(lat) ** 2)


def utri(i, j):
    """Index of element (i, j), i <= j, in the row-major upper triangle of a 6×6."""
    return sum(6 - k for k in range(i)) + (j - i)


@needs_pymavlink
def test_mavlink_odometry_local_ned():
    lat0, lon0, h0 = 48.0 * D2R, 47.9 * D2R, 1000.0
    out = mavlink.MavlinkOutput(origin=(lat0, lon0, h0))
    dn, de = 30.0, -20.0  # small offsets: the curvature error is < 1e-4 m
    ep = epoch(lat=lat0 + dn / (meridian_radius(lat0) + h0),
               lon=lon0 + de / ((normal_radius(lat0) + h0) * math.cos(lat0)),
               alt=h0 - 5.0, euler=[0.0, 0.0, 90 * D2R], vel_ned=[0.0, 10.0, 0.5],
               sigma_pos=[2.0, 3.0, 4.0], sigma_vel=[0.1, 0.2, 0.3], sigma_att=[0.01, 0.02, 0.03])
    (o,) = parse(out.encode("ODOMETRY", ep))
    assert o.frame_id == mav2.MAV_FRAME_LOCAL_NED and o.child_frame_id == mav2.MAV_FRAME_BODY_FRD
    assert (o.x, o.y, o.z) == pytest.approx((dn, de, 5.0), abs=2e-3)
    assert o.q == pytest.approx([math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)], abs=1e-7)
    # heading east: body x = east, body y = south, body z = down
    assert (o.vx, o.vy, o.vz) == pytest.approx((10.0, 0.0, 0.5), abs=1e-5)
    pc, vc = o.pose_covariance, o.velocity_covariance
    assert len(pc) == len(vc) == 21
    for i, s in enumerate([2.0, 3.0, 4.0, 0.01, 0.02, 0.03]):
        assert pc[utri(i, i)] == pytest.approx(s**2, rel=1e-6)
    assert all(pc[utri(i, j)] == 0 for i in range(6) for j in range(i + 1, 6))
    assert vc[utri(0, 0)] == pytest.approx(0.2**2, rel=1e-5)  # body x ← east
    assert vc[utri(1, 1)] == pytest.approx(0.1**2, rel=1e-5)  # body y ← north
    assert vc[utri(2, 2)] == pytest.approx(0.3**2, rel=1e-5)
    assert vc[utri(3, 3)] == pytest.approx(out.rate_sigma**2, rel=1e-5)
    assert o.estimator_type == mav2.MAV_ESTIMATOR_TYPE_GPS_INS
    assert o.quality == round(100 * 5 / (5 + math.hypot(2, 3)))
    assert o.time_usec == 12_500_000
    # not aligned: quality −1
    (o2,) = parse(out.encode("ODOMETRY", epoch(status=0)))
    assert o2.quality == -1


@needs_pymavlink
def test_odometry_covariances_element_by_element_equal_the_matrices():
    """The LOCAL_NED ODOMETRY covariances formed element by element equal the upper
    triangles of odometry_covariances' 6×6 matrices (Cᵀ diag(σ²) C), random attitudes."""
    from redins.core.rotations import quat_to_dcm

    rng = np.random.default_rng(7)
    out = mavlink.MavlinkOutput()
    for _ in range(50):
        ep = epoch(euler=list(rng.uniform(-1.5, 1.5, 3)), sigma_pos=list(rng.uniform(0.1, 9, 3)),
                   sigma_vel=list(rng.uniform(0.01, 1, 3)), sigma_att=list(rng.uniform(1e-3, 0.1, 3)))
        pose, vel = out.odometry_covariances(ep)
        c = quat_to_dcm(np.ascontiguousarray(ep.q / np.linalg.norm(ep.q)))
        pc, vc = out._odometry_cov_ned(ep, c)
        assert np.allclose(pc, mavlink.covariance_upper_triangle(pose), rtol=1e-12, atol=1e-15)
        assert np.allclose(vc, mavlink.covariance_upper_triangle(vel), rtol=1e-12, atol=1e-15)
        assert np.abs(vc).max() > 0 and np.count_nonzero(pc) == 6


@needs_pymavlink
def test_mavlink_odometry_local_frd_and_reset_counter():
    lat0, lon0, h0 = 10.0 * D2R, 20.0 * D2R, 0.0
    out = mavlink.MavlinkOutput(origin=(lat0, lon0, h0), odometry_frame="LOCAL_FRD", frame_yaw=90 * D2R)
    ep = epoch(lat=lat0, lon=lon0 + 50.0 / (normal_radius(lat0) * math.cos(lat0)), alt=h0,
               euler=[0.0, 0.0, 90 * D2R], sigma_pos=[1.0, 3.0, 2.0])
    (o,) = parse(out.encode("ODOMETRY", ep))
    assert o.frame_id == mav2.MAV_FRAME_LOCAL_FRD
    assert (o.x, o.y, o.z) == pytest.approx((50.0, 0.0, 0.0), abs=2e-3)  # 50 m east = forward
    assert o.q == pytest.approx([1, 0, 0, 0], abs=1e-7)  # body aligned with the FRD frame
    pc = o.pose_covariance
    assert (pc[utri(0, 0)], pc[utri(1, 1)]) == pytest.approx((9.0, 1.0), rel=1e-6)  # σ_e → x, σ_n → y
    # reset counter: RESET bit and re-alignment increment it
    out2 = mavlink.MavlinkOutput(origin=(lat0, lon0, h0))
    counters = []
    for st_bits in [1, 1, 1 | NavStatus.RESET, 1, 0, 1]:
        counters += [m.reset_counter for m in parse(out2.update(epoch(status=int(st_bits)))) if
                     m.get_type() == "ODOMETRY"]
    assert counters[:1] == [0] and out2.reset_counter == 2


@needs_pymavlink
def test_mavlink_hdg_range_and_unknown():
    out = mavlink.MavlinkOutput()
    for h_deg, want in [(0.0, 0), (359.994, 35999), (359.996, 0), (-0.004, 0), (180.0, 18000), (725.5, 550)]:
        (g,) = parse(out.encode("GLOBAL_POSITION_INT", epoch(euler=[0, 0, h_deg * D2R])))
        assert g.hdg == want
        assert 0 <= g.hdg <= 35999
    (g,) = parse(out.encode("GLOBAL_POSITION_INT", epoch(euler=[0, 0, math.nan])))
    assert g.hdg == 65535
    # no valid position → no GLOBAL_POSITION_INT; velocities saturate at the int16 range
    assert out.encode("GLOBAL_POSITION_INT", epoch(status=0)) == b""
    (g,) = parse(out.encode("GLOBAL_POSITION_INT", epoch(vel_ned=[400.0, -400.0, 0.0])))
    assert (g.vx, g.vy) == (32767, -32768)
    # ATTITUDE yaw in (−π, π]
    (a,) = parse(out.encode("ATTITUDE", epoch(euler=[0, 0, 270 * D2R])))
    assert a.yaw == pytest.approx(-90 * D2R, abs=1e-6)


@needs_pymavlink
def test_mavlink_change_events_and_ids():
    out = mavlink.MavlinkOutput(system_id=7, component_id=mav2.MAV_COMP_ID_ONBOARD_COMPUTER,
                                rates={k: 0 for k in mavlink.DEFAULT_RATES})
    seq_eps = [epoch(t=0.0, fdi=0), epoch(t=0.01, fdi=0), epoch(t=0.02, fdi=1 << 2),
               epoch(t=0.03, fdi=0), epoch(t=0.04, status=int(NavStatus.ALIGNED))]
    got = [by_type(parse(out.update(e), sysid=7, compid=191)) for e in seq_eps]
    assert "HEARTBEAT" not in got[0]  # all scheduled messages disabled
    assert "STATUSTEXT" in got[0] and got[1] == {}  # no change, nothing sent
    assert [m.text for m in got[2]["STATUSTEXT"]] == ["redins FDI: gyro 3 excluded"]
    assert got[2]["STATUSTEXT"][0].severity == mav2.MAV_SEVERITY_WARNING
    assert {m.name: m.value for m in got[2]["NAMED_VALUE_INT"]} == {"RDN_FDI": 4}
    assert [m.text for m in got[3]["STATUSTEXT"]] == ["redins FDI: gyro 3 restored"]
    assert [m.text for m in got[4]["STATUSTEXT"]] == ["redins nav: GNSS aiding lost, dead reckoning"]
    assert {m.name: m.value for m in got[4]["NAMED_VALUE_INT"]} == {"RDN_STAT": 1}
    # accelerometer 16 → bit 31: NAMED_VALUE_INT int32 carries the same 32 bits
    (nv,) = [m for m in parse(out.update(epoch(t=0.05, fdi=1 << 31, status=int(NavStatus.ALIGNED))), 7, 191)
             if m.get_type() == "NAMED_VALUE_INT"]
    assert nv.value & 0xFFFFFFFF == 1 << 31


@needs_pymavlink
def test_mavlink_rates_over_time():
    out = mavlink.MavlinkOutput(rates={"ODOMETRY": 25, "SCALED_PRESSURE": 0})
    counts = {}
    for i in range(300):  # 100 Hz for 3 s
        for m in parse(out.update(epoch(t=i * 0.01))):
            counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    assert counts["HEARTBEAT"] == 3 and counts["SYS_STATUS"] == 3
    assert counts["ATTITUDE"] == 150 and counts["GLOBAL_POSITION_INT"] == 30 and counts["ODOMETRY"] == 75
    assert "SCALED_PRESSURE" not in counts and counts["NAMED_VALUE_INT"] == 3 * 10
    with pytest.raises(ValueError):
        mavlink.MavlinkOutput(rates={"NOPE": 1})


# =======================================================================================
# NMEA 0183
# =======================================================================================
from redins.outputs import nmea  # noqa: E402

# pynmeagps is the optional extra redins[protocols]
nmc = optional("pynmeagps.nmeatypes_core")
NMEAReader = None if nmc is None else optional("pynmeagps").NMEAReader
needs_pynmeagps = needs("pynmeagps")

KNOT = 1852.0 / 3600.0
# the PRDNS sentences as a user-defined pynmeagps message: msgId, then 8 fields as text
PRDNS_DEF = None if nmc is None else {"RDNS": {"msgId": nmc.ST, **{f"f{i}": nmc.ST for i in range(1, 9)}}}


def xor_checksum(sentence: str) -> None:
    """Verify framing and checksum of one sentence independently."""
    assert sentence.startswith("$") and sentence.endswith("\r\n") and len(sentence) <= 82
    body, cs = sentence[1:-2].split("*")
    assert re.fullmatch(r"[0-9A-F]{2}", cs)
    assert reduce(lambda a, c: a ^ ord(c), body, 0) == int(cs, 16)


def nparse(sentence: str):
    xor_checksum(sentence)
    msg = NMEAReader.parse(sentence.encode(), validate=nmc.VALCKSUM | nmc.VALMSGID, userdefined=PRDNS_DEF)
    assert msg is not None
    return msg


def read_all(data: bytes) -> list:
    r = NMEAReader(io.BytesIO(data), validate=nmc.VALCKSUM | nmc.VALMSGID, quitonerror=2, userdefined=PRDNS_DEF)
    return [m for _, m in r]


@needs_pynmeagps
def test_nmea_all_sentences_parse():
    out = nmea.NmeaOutput()
    ep = epoch(fdi=4, status=int(ALIGNED_GNSS | NavStatus.DEGRADED))
    ss = out.sentences(ep)
    for s in ss:
        nparse(s)
    msgs = read_all("".join(ss).encode())
    ids = [m.talker + m.msgID for m in msgs]
    assert ids == ["GNGGA", "GNRMC", "GNVTG", "INHDT", "INTHS", "PASHR", "PRDNS", "PRDNS", "GNGST"]
    gga, rmc, vtg, hdt, ths, pashr, att, sta, gst = msgs
    # time 1700000000.25 = 2023-11-14 22:13:20.25 UTC
    assert gga.time.strftime("%H%M%S.%f") == "221320.250000" and str(rmc.date) == "2023-11-14"
    assert gga.quality == 1 and rmc.status == "A" and rmc.posMode == "A" and vtg.posMode == "A"
    assert hdt.headingT == pytest.approx(30.0) and ths.headt == pytest.approx(30.0) and ths.mi == "A"
    assert pashr.roll == pytest.approx(math.degrees(0.1), abs=0.005)
    assert pashr.pitch == pytest.approx(math.degrees(-0.05), abs=0.005)
    assert pashr.hdgAcc == pytest.approx(math.degrees(0.005), abs=5e-4)
    assert pashr.gnssQual == 1 and pashr.imuAlign == 2  # degraded
    assert (att.msgId, sta.msgId) == ("ATT", "STA")
    assert float(att.f2) == pytest.approx(math.degrees(0.1), abs=5e-4) and att.f8 == "A"
    assert float(att.f4) == pytest.approx(30.0, abs=5e-4) and float(att.f7) == pytest.approx(math.degrees(0.005), abs=5e-4)
    assert int(sta.f2, 16) == ep.status and int(sta.f3, 16) == 4 and float(sta.f6) == pytest.approx(0.3)
    assert (gst.stdLat, gst.stdLong, gst.stdAlt) == (2.0, 3.0, 4.0)
    assert (gst.stdMajor, gst.stdMinor, gst.orient) == (3.0, 2.0, 90.0)


lat_s = st.floats(-89.99, 89.99)
lon_s = st.floats(-179.999, 179.999)


@needs_pynmeagps
@settings(max_examples=300, **FAST)
@given(lat=lat_s, lon=lon_s, alt=st.floats(-400, 30000), vn=st.floats(-300, 300), ve=st.floats(-300, 300),
       hdg=st.floats(0, 360, exclude_max=True), sep=st.floats(-100, 100))
def test_nmea_roundtrip(lat, lon, alt, vn, ve, hdg, sep):
    out = nmea.NmeaOutput(geoid_separation=sep)
    ep = epoch(lat=lat * D2R, lon=lon * D2R, alt=alt, vel_ned=[vn, ve, 0.0], euler=[0, 0, hdg * D2R])
    gga, rmc, vtg, hdt = (nparse(s) for s in out.sentences(ep, ["GGA", "RMC", "VTG", "HDT"]))
    res = 0.5e-5 / 60 + 1e-12  # half of 1e-5 minute, in degrees
    for m in (gga, rmc):
        assert abs(m.lat - lat) <= res and abs(m.lon - lon) <= res
        if abs(lat) > res:  # the hemisphere of a value that rounds to 0 is either
            assert m.NS == ("N" if lat > 0 else "S")
        if abs(lon) > res:
            assert m.EW == ("E" if lon > 0 else "W")
    assert abs(gga.alt - (alt - sep)) <= 0.005 + 1e-9 and abs(gga.sep - sep) <= 0.005 + 1e-9
    assert abs((gga.alt + gga.sep) - alt) <= 0.01 + 1e-9  # ellipsoidal height recovered
    sog = math.hypot(vn, ve)
    assert abs(rmc.spd * KNOT - sog) <= 0.0005 * KNOT + 1e-9
    assert abs(vtg.sogn - sog / KNOT) <= 0.0005 + 1e-9
    assert abs(vtg.sogk - sog * 3.6) <= 0.0005 + 1e-9
    if sog >= 0.05:
        cog = math.degrees(math.atan2(ve, vn)) % 360
        for c in (rmc.cog, vtg.cogt):
            assert 0 <= c < 360 and abs((c - cog + 180) % 360 - 180) <= 0.005 + 1e-9
    else:
        assert rmc.cog == "" and vtg.cogt == ""
    assert 0 <= hdt.headingT < 360 and abs((hdt.headingT - hdg + 180) % 360 - 180) <= 0.005 + 1e-9


@needs_pynmeagps
def test_nmea_modes_time_and_talkers():
    out = nmea.NmeaOutput(talker="GP", heading_talker="HE", nsats=12, hdop=0.9)
    dr = epoch(status=int(NavStatus.ALIGNED))  # aligned, no GNSS: dead reckoning
    gga, rmc, vtg, hdt, ths = (nparse(s) for s in out.sentences(dr, ["GGA", "RMC", "VTG", "HDT", "THS"]))
    assert gga.talker == "GP" and hdt.talker == "HE" and ths.talker == "HE"
    assert gga.quality == 6 and rmc.status == "A" and rmc.posMode == "E" and vtg.posMode == "E"
    assert gga.numSV == 12 and gga.HDOP == 0.9
    bad = epoch(status=0)
    gga, rmc, vtg, hdt, ths, pashr = (nparse(s) for s in out.sentences(bad, ["GGA", "RMC", "VTG", "HDT", "THS",
                                                                             "PASHR"]))
    assert gga.quality == 0 and gga.lat == "" and rmc.status == "V" and rmc.posMode == "N"
    assert hdt.headingT == "" and ths.mi == "V" and pashr.gnssQual == 0 and pashr.imuAlign == 1
    sim = epoch(status=int(ALIGNED_GNSS | NavStatus.SIMULATED))
    assert nparse(out.ths(sim)).mi == "S"
    # default epoch 2000-01-01 when time_unix is unknown; rounding carries into the date
    e0 = epoch(t=0.0, time_unix=None)
    m = nparse(nmea.NmeaOutput().rmc(e0))
    assert str(m.date) == "2000-01-01" and m.time.strftime("%H%M%S") == "000000"
    e1 = epoch(t=86399.996, time_unix=None)
    m = nparse(nmea.NmeaOutput().rmc(e1))
    assert str(m.date) == "2000-01-02" and m.time.strftime("%H%M%S.%f") == "000000.000000"
    m = nparse(nmea.NmeaOutput(epoch_unix=1_000_000_000.0).gga(epoch(t=1.5, time_unix=None)))
    assert m.time.strftime("%H%M%S.%f") == "014641.500000"  # 2001-09-09 01:46:40 UTC + 1.5 s
    with pytest.raises(ValueError):
        nmea.NmeaOutput(talker="gps")


@needs_pynmeagps
def test_nmea_extremes_stay_within_82_chars():
    out = nmea.NmeaOutput(nsats=99, hdop=99.9, geoid_separation=-105.0)
    ep = epoch(lat=-89.99999 * D2R, lon=-179.99999 * D2R, alt=99999.0, vel_ned=[-3000.0, -3000.0, 0],
               euler=[-179.9999 * D2R, -89.9 * D2R, 359.9999 * D2R], sigma_pos=[9999.0] * 3,
               sigma_vel=[9999.0] * 3, sigma_att=[17.0] * 3, fdi=0xFFFFFFFF, status=0xFFFF)
    for s in out.sentences(ep):
        nparse(s)  # includes the ≤ 82 character check
    # rounding never yields 360°, or 60 minutes
    assert nparse(out.hdt(epoch(euler=[0, 0, 359.9999 * D2R]))).headingT == 0.0
    lat = (10 + 59.999999 / 60) * D2R
    m = nparse(out.gga(epoch(lat=lat)))
    assert m.lat == pytest.approx(11.0, abs=1e-9)


@needs_pynmeagps
def test_nmea_update_rates():
    out = nmea.NmeaOutput(rates={"GGA": 1, "PRDNS": 5})
    counts = {}
    for i in range(200):  # 100 Hz for 2 s
        for m in read_all(out.update(epoch(t=i * 0.01))):
            key = m.talker + m.msgID
            counts[key] = counts.get(key, 0) + 1
    assert counts["GNGGA"] == 2 and counts["PRDNS"] == 2 * 5 * 2 and counts["GNRMC"] == 20
    assert counts["GNGST"] == 2


@needs_pymavlink
def test_mavlink_reports_an_unisolated_fault():
    """An unisolated gyro fault (the chain's fdi bit 32, status UNISOLATED): SYS_STATUS
    declares the gyros and the AHRS unhealthy (the accelerometers stay healthy) and a
    critical STATUSTEXT is sent when it starts, a notice when it clears."""
    out = mavlink.MavlinkOutput()
    gyro, acc, ahrs = (mav2.MAV_SYS_STATUS_SENSOR_3D_GYRO, mav2.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
                       mav2.MAV_SYS_STATUS_AHRS)
    parse(out.update(epoch()))
    bad = epoch(t=14.0, fdi=(1 << 32) | 1, status=int(ALIGNED_GNSS | NavStatus.DEGRADED | NavStatus.FDI_ALARM
                                                   | NavStatus.UNISOLATED))
    msgs = by_type(parse(out.update(bad)))
    health = msgs["SYS_STATUS"][0].onboard_control_sensors_health
    assert not health & gyro and not health & ahrs and health & acc
    texts = [(m.severity, m.text) for m in msgs["STATUSTEXT"]]
    assert (mav2.MAV_SEVERITY_CRITICAL, "redins FDI: fault cannot be isolated, nav invalid") in texts
    msgs = by_type(parse(out.update(epoch(t=15.0, fdi=1, status=int(ALIGNED_GNSS | NavStatus.DEGRADED)))))
    assert (mav2.MAV_SEVERITY_NOTICE, "redins FDI: unisolated fault cleared") in \
        [(m.severity, m.text) for m in msgs["STATUSTEXT"]]


@needs_pynmeagps
def test_nmea_position_not_valid_while_a_fault_is_unisolated():
    """The NMEA validity flags follow the fail-safe floor: with an unisolated fault RMC says
    V, GGA quality 0, VTG/RMC mode N, whatever the aiding."""
    out = nmea.NmeaOutput()
    ep = epoch(fdi=(1 << 33), status=int(ALIGNED_GNSS | NavStatus.UNISOLATED))
    gga, rmc, vtg = (nparse(s) for s in out.sentences(ep, ["GGA", "RMC", "VTG"]))
    assert gga.quality == 0 and rmc.status == "V" and rmc.posMode == "N" and vtg.posMode == "N"
    ok = epoch(fdi=1, status=int(ALIGNED_GNSS | NavStatus.DEGRADED))  # an exclusion alone stays valid
    gga, rmc = (nparse(s) for s in out.sentences(ok, ["GGA", "RMC"]))
    assert gga.quality == 1 and rmc.status == "A"


# =======================================================================================
# The output-encoder protocol (redins.outputs.encoders)
# =======================================================================================
def test_registry_refuses_unknown_kinds_and_bad_encoders():
    """An unknown kind is refused naming every registered one (never read as another
    protocol); a class that is not an OutputEncoder, a nameless one and a second class
    under a taken name are refused."""
    from redins.core.errors import ConfigError
    from redins.outputs import encoders as enc

    assert enc.encoder_kinds() == ["mavlink", "nav", "nmea"]
    with pytest.raises(ConfigError, match=r"unknown output kind 'bogus'; known: mavlink, nav, nmea"):
        enc.encoder_class("bogus")
    with pytest.raises(TypeError):
        enc.register_encoder(dict)

    class Nameless(enc.OutputEncoder):
        @classmethod
        def from_config(cls, cfg):
            return cls()

        def encode(self, epoch):
            return []

    with pytest.raises(ValueError, match="name"):
        enc.register_encoder(Nameless)

    class Clash(Nameless):
        name = "nmea"

    with pytest.raises(ValueError, match="already registered"):
        enc.register_encoder(Clash)
    assert enc.encoder_kinds() == ["mavlink", "nav", "nmea"]


def test_nav_encoder_follows_its_schedule_and_both_paths_write_the_documented_packet():
    """NavPacketEncoder: at 20 Hz over epochs every 10 ms for 1 s it sends exactly every
    5th epoch (epoch rate an integer multiple of the rate: RateScheduler's contract), with
    sequence numbers 0, 1, …; each packet is the one built field by field at the documented
    offsets. ``encode_values`` (the server's path, fields given directly) writes the same
    bytes as ``encode`` for an epoch without time_unix."""
    from redins.outputs.encoders import encoder_class
    from redins.realtime.config import DestinationConfig

    cls = encoder_class("nav")
    a = cls.from_config(DestinationConfig(kind="nav", to="udp:127.0.0.1:9", rate_hz=20.0))
    b = cls.from_config(DestinationConfig(kind="nav", to="udp:127.0.0.1:9", rate_hz=20.0))
    sent = []
    for k in range(100):
        ep = epoch(t=1.0 + 0.01 * k, time_unix=None)
        pa = a.encode(ep)
        f32 = np.array([ep.alt_baro, *ep.vel_ned, *ep.q, *ep.euler, *ep.omega_b, *ep.f_b, *ep.sigma_pos,
                        *ep.sigma_vel, *ep.sigma_att, ep.baro_p, ep.baro_t], "<f4").tobytes()
        pb = b.encode_values(ep.t, ep.lat, ep.lon, ep.alt, ep.status, ep.fdi, f32, npk.health_bytes(ep.health))
        assert pa == ([] if pb is None else [pb])
        if pa:
            sent.append(k)
            assert pa[0] == doc_packet(doc_values(ep, len(sent) - 1))
    assert sent == list(range(0, 100, 5))


def test_nmea_encoder_is_nmea_output_in_one_datagram():
    """NmeaEncoder: the datagram of an epoch is NmeaOutput.update's sentences (same
    configuration), nothing when none is due; set_utc moves the UTC of the sentences."""
    from redins.outputs import nmea
    from redins.outputs.encoders import encoder_class
    from redins.realtime.config import DestinationConfig

    rates = {**{name: 0.0 for name in nmea.SENTENCES}, "GGA": 5.0}
    cfg = DestinationConfig(kind="nmea", to="udp:127.0.0.1:9", rates=rates)
    enc = encoder_class("nmea").from_config(cfg)
    ref = nmea.NmeaOutput(rates=rates)
    enc.set_utc(1.7e9)
    ref.epoch_unix = 1.7e9
    n = 0
    for k in range(50):
        ep = epoch(t=0.02 * k, time_unix=None)
        want = ref.update(ep)
        got = enc.encode(ep)
        assert got == ([want] if want else [])
        n += bool(got)
        assert all(g.startswith(b"$GNGGA,") and g.count(b"\r\n") == 1 for g in got)
    assert n == 5  # 5 Hz over 1 s of epochs at 50 Hz: every 10th epoch


@needs_pymavlink
def test_mavlink_encoder_is_mavlink_output_per_epoch_or_per_frame():
    """MavlinkEncoder: one datagram per epoch holding MavlinkOutput.update's frames, or
    (per_frame) one datagram per frame, the same frames; it declares float32 packing."""
    from redins.outputs.encoders import encoder_class
    from redins.realtime.config import DestinationConfig

    cls = encoder_class("mavlink")
    assert cls.float32
    one = cls.from_config(DestinationConfig(kind="mavlink", to="udp:127.0.0.1:9"))
    per = cls.from_config(DestinationConfig(kind="mavlink", to="udp:127.0.0.1:9", per_frame=True))
    ref = mavlink.MavlinkOutput(1, mavlink.DEFAULT_COMPONENT_ID, gnss_present=True)
    for k in range(20):
        ep = epoch(t=0.02 * k)
        want = ref.update(ep)
        a, b = one.encode(ep), per.encode(ep)
        assert a == ([want] if want else [])
        assert b"".join(b) == want and all(len(split_frames(f)) == 1 for f in b)
        if want:
            assert len(parse(want)) == len(b)
