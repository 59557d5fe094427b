"""Issue 22: a sensor-bus session that valid-looking frames cannot hijack.

The navigation computer is fed in process (``NavServer.handle_datagram``) with the
emulated block's datagrams at their scheduled arrival times; the attacked runs are
compared with the clean run of the same block: junk with a valid CRC and replays of
captured traffic must leave the solution, the status and the counters of the clean run,
a genuine restart is confirmed and the aids come back (the time it takes is measured).
"""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from redins.io import bus
from redins.realtime.emulator import Impairments, SensorUnitEmulator
from redins.outputs import NavStatus
from redins.realtime.server import NavServer, load_serve_config

R_EARTH = 6378137.0
BASE_NS = 1_700_000_000 * 10**9  # wall clock of flight time 0 (arrival = schedule)
T = 20.0


def quick_scenario(tmp: Path, hold: float = 5.0) -> Path:
    import tomli_w

    data = tomllib.loads((resources.files("redins") / "presets" / "scenarios" / "short.toml").read_text())
    data["name"], data["start"]["hold"] = "quick", hold
    p = tmp / "quick.toml"
    p.write_bytes(tomli_w.dumps(data).encode())
    return p


@pytest.fixture(scope="module")
def block(tmp_path_factory):
    """The emulated block's datagrams (flight time due, bytes) and its serve config."""
    scen = quick_scenario(tmp_path_factory.mktemp("session"))
    emu = SensorUnitEmulator(scen, seed=21, until=T, speed=0)
    return list(emu.datagrams()), emu.server_config(), scen


def nav_records(raw: list[bytes]) -> list[dict]:
    import struct

    fmt = "<2sBBHIQ dddd HI"
    out = []
    for b in raw:
        v = struct.unpack_from(fmt, b)
        out.append(dict(t=v[5] * 1e-6, lat=v[7], lon=v[8], alt=v[9], status=v[10]))
    return out


def serve(dgs, cfg, inject=None):
    """Feed the datagrams at their schedule; ``inject(t_due)`` returns extra datagrams
    (arrival offset ns, bytes) sent right after the one due at t_due."""
    out: list[bytes] = []
    srv = NavServer(load_serve_config(None, cfg), sinks=[("nav", out.append)])
    for t_due, dg in dgs:
        at = BASE_NS + int(round(t_due * 1e9))
        srv.handle_datagram(dg, arrival_ns=at)
        for off, extra in (inject(t_due) if inject else ()):
            srv.handle_datagram(extra, arrival_ns=at + off)
    srv.step()
    return srv, nav_records(out)


@pytest.fixture(scope="module")
def clean(block):
    dgs, cfg, _ = block
    return serve(dgs, cfg)


def assert_same_solution(recs, ref):
    assert len(recs) == len(ref)
    lat = np.array([r["lat"] for r in recs])
    lon = np.array([r["lon"] for r in recs])
    lat0 = np.array([r["lat"] for r in ref])
    lon0 = np.array([r["lon"] for r in ref])
    dn = (lat - lat0) * R_EARTH
    de = (lon - lon0) * R_EARTH * np.cos(lat0)
    assert np.hypot(dn, de).max() < 1e-3
    assert max(abs(a["alt"] - b["alt"]) for a, b in zip(recs, ref)) < 1e-3
    assert [r["status"] for r in recs] == [r["status"] for r in ref]


def junk_frames(rng, n: int, t_now_us: int) -> list[bytes]:
    """Frames with a valid CRC and random contents: any type, any sequence number, a clock
    random or within ±5 s of the unit's, random payload (IMU frames of the block's layout)."""
    out = []
    for _ in range(n):
        ptype = int(rng.integers(1, 6))
        seq = int(rng.integers(0, 2**32))
        t_us = int(rng.integers(0, 2**63)) if rng.random() < 0.5 else max(0, t_now_us + int(rng.integers(-5e6, 5e6)))
        if ptype == bus.PT_IMU:
            payload = bytes([4, 4]) + rng.integers(0, 256, bus.imu_payload_size(4, 4) - 2, dtype=np.uint8).tobytes()
        else:
            payload = rng.integers(0, 256, bus.PAYLOAD_SIZE[ptype], dtype=np.uint8).tobytes()
        out.append(bus.encode_packet(ptype, seq, t_us, payload))
    return out


def test_valid_crc_junk_changes_nothing(block, clean):
    """2000 valid-CRC frames of random contents during 5 s of flight: the solution, the
    status bits and the sequence counters are those of the clean run; no restart; the
    loss stays 0 (junk is counted apart)."""
    dgs, cfg, _ = block
    srv0, ref = clean
    rng = np.random.default_rng(5)
    window = [t for t, _ in dgs if 8.0 <= t < 13.0]
    per = 2000 / len(window)
    acc = {"n": 0.0, "sent": 0}

    def inject(t_due):
        if not 8.0 <= t_due < 13.0:
            return []
        acc["n"] += per
        k = int(acc["n"]) - acc["sent"]
        acc["sent"] += k
        return [(1000 * (j + 1), f) for j, f in enumerate(junk_frames(rng, k, int(t_due * 1e6)))]

    srv, recs = serve(dgs, cfg, inject)
    assert acc["sent"] == 2000
    b, b0 = srv.bus_stats, srv0.bus_stats
    assert (b.packets_ok, b.gaps, b.restarts, b.duplicates, b.reordered) == \
        (b0.packets_ok, b0.gaps, b0.restarts, b0.duplicates, b0.reordered) == (b0.packets_ok, 0, 0, 0, 0)
    junk = b.bad_time + b.out_of_range + b.implausible + b.replayed + b.bad_layout + b.confirming
    assert junk == 2000, vars(b)
    assert srv.stats.restarts_seen == 0 and srv.stats.chain_errors == 0 and srv.stats.handler_errors == 0
    assert b.gaps / (b.packets_ok + b.gaps) == 0.0  # the loss of the health line
    assert_same_solution(recs, ref)
    assert recs[-1]["status"] & NavStatus.GNSS_AIDED


def test_replayed_traffic_is_rejected_and_counted(block, clean):
    """5 s of captured traffic played again twice while the unit is live: once one replayed
    datagram after each live one, once as a burst between two live datagrams. Rejected as
    replays (or, within the duplicate window, as copies), no restart, the clean solution."""
    dgs, cfg, _ = block
    srv0, ref = clean
    captured = [dg for t, dg in dgs if 3.0 <= t < 8.0]
    n_frames = sum(1 for dg in captured for _ in _frames(dg))
    state = {"i": 0, "burst": False}

    def inject(t_due):
        if 12.0 <= t_due < 17.0 and state["i"] < len(captured):  # interleaved, at the live pace
            state["i"] += 1
            return [(1000, captured[state["i"] - 1])]
        if t_due >= 17.5 and not state["burst"]:  # all at once, 1 µs apart
            state["burst"] = True
            return [(1000 + j, dg) for j, dg in enumerate(captured)]
        return []

    srv, recs = serve(dgs, cfg, inject)
    assert state["i"] == len(captured) and state["burst"]
    b, b0 = srv.bus_stats, srv0.bus_stats
    assert (b.packets_ok, b.gaps, b.restarts) == (b0.packets_ok, b0.gaps, 0)
    assert b.replayed + b.duplicates + b.reordered == 2 * n_frames and b.replayed > n_frames
    assert b.confirming == 0 and srv.stats.restarts_seen == 0
    assert srv.stats.epochs == srv0.stats.epochs  # no extra epochs from old data
    assert_same_solution(recs, ref)


def _frames(dg: bytes):
    i = 0
    while i < len(dg):
        plen = dg[i + 4] | dg[i + 5] << 8
        yield dg[i:i + bus.HEADER_SIZE + plen + bus.CRC_SIZE]
        i += bus.HEADER_SIZE + plen + bus.CRC_SIZE


def test_one_frame_never_restarts_the_session(block, clean):
    """A single valid frame of every type claiming a restart (sequence 0, clock 0): held as
    a candidate, never confirmed while the unit is live."""
    dgs, cfg, _ = block
    srv0, ref = clean
    fake = b"".join(bus.encode_packet(pt, 0, 0, bytes([4, 4]) + bytes(bus.imu_payload_size(4, 4) - 2))
                    if pt == bus.PT_IMU else bus.encode_packet(pt, 0, 0, bytes(bus.PAYLOAD_SIZE[pt]))
                    for pt in (1, 2, 3, 4, 5))
    srv, recs = serve(dgs, cfg, lambda t: [(500, fake)] if abs(t - 10.0) < 5e-4 else [])
    assert srv.bus_stats.restarts == 0 and srv.bus_stats.replayed == 5
    assert_same_solution(recs, ref)


def test_restart_is_confirmed_and_the_aids_come_back(tmp_path, block):
    """A genuine sensor-unit restart: confirmed after CONFIRM_S of the new IMU stream, every
    stream restarted once, GNSS aiding back; the time to it is measured and bounded."""
    _, _, scen = block
    t_r = 10.0
    emu = SensorUnitEmulator(scen, seed=21, until=T, speed=0, impair=Impairments(restart_at=t_r))
    srv, recs = serve(list(emu.datagrams()), emu.server_config())
    assert srv.bus_stats.restarts == 5 and srv.stats.restarts_seen == 1
    t = np.array([r["t"] for r in recs])
    k = int(np.flatnonzero(np.diff(t) < 0)[0]) + 1  # first epoch of the new time base
    assert recs[k]["status"] & NavStatus.RESET
    assert t[k] <= bus.CONFIRM_S + 0.011  # the first epoch after CONFIRM_S of new samples
    back = next(j for j in range(k, len(recs)) if recs[j]["status"] & NavStatus.GNSS_AIDED and
                recs[j]["status"] & NavStatus.BARO_AIDED)
    delay = t[back] - t[k] + t[k]  # unit time since the restart
    print(f"restart: confirmed after {t[k] * 1e3:.0f} ms of the new stream, GNSS and baro aiding back "
          f"{delay:.2f} s after the restart")
    assert delay < 3.0
    assert all(r["status"] & NavStatus.GNSS_AIDED for r in recs[back:])


def test_authenticated_session_refuses_forged_frames(block, clean):
    """Frames tagged with the shared key: the solution is the clean run's; a host without
    the key injects nothing — frames without a tag, with a forged tag, or a genuine frame
    with one byte changed and its tag and CRC recomputed by a guessed key are all refused
    (auth_failed) and change nothing."""
    dgs, cfg, scen = block
    srv0, ref = clean
    key = bytes(range(32))
    emu = SensorUnitEmulator(scen, seed=21, until=T, speed=0, auth_key=key)
    adgs = list(emu.datagrams())
    acfg = emu.server_config()
    assert acfg["server"]["auth_key"] == key.hex()
    rng = np.random.default_rng(9)
    wrong = bus.FrameAuth(bytes(32))
    plain = {t: dg for t, dg in dgs}  # the same block's frames without a tag

    def inject(t_due):
        if not 8.0 <= t_due < 9.0:
            return []
        nxt = plain.get(round(t_due + 0.001, 6)) or plain.get(t_due)
        forged = [nxt] if nxt else []  # a genuine next frame, untagged
        forged += junk_frames(rng, 2, int(t_due * 1e6))
        if nxt:
            forged.append(wrong.sign(nxt))  # tagged with the wrong key
        return [(100 + j, f) for j, f in enumerate(forged)]

    srv, recs = serve(adgs, acfg, inject)
    b = srv.bus_stats
    assert b.auth_failed > 2000 and b.restarts == 0 and b.gaps == 0 and b.packets_ok == srv0.bus_stats.packets_ok
    assert_same_solution(recs, ref)
    # and a server without the key refuses the tagged frames (version 2): nothing navigates
    srv_nokey, recs_nokey = serve(adgs[:200], cfg)
    assert srv_nokey.bus_stats.packets_ok == 0 and srv_nokey.bus_stats.bad_version > 0 and not recs_nokey


def test_authenticated_frames_over_loopback(tmp_path, block):
    """`redins serve` with ``[server] auth_key`` over UDP (the socket path, which batches
    consecutive IMU datagrams): every tagged frame delivered, an untagged copy of each
    datagram sent alongside refused, one epoch per 10 ms."""
    import json
    import socket
    import subprocess
    import sys
    import threading
    import time

    import tomli_w

    _, _, scen = block
    key = bytes(range(7, 39))
    Tl = 8.0
    emu = SensorUnitEmulator(scen, seed=3, until=Tl, speed=2.0, auth_key=key)
    plain = {t: dg for t, dg in SensorUnitEmulator(scen, seed=3, until=Tl, speed=0).datagrams()}
    cfg = emu.server_config()
    cfg["server"]["listen"] = "127.0.0.1:0"
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.1)
    cfg["outputs"] = [{"kind": "nav", "to": f"udp:127.0.0.1:{rx.getsockname()[1]}"}]
    (tmp_path / "serve.toml").write_bytes(tomli_w.dumps(cfg).encode())
    stats = tmp_path / "stats.json"
    proc = subprocess.Popen([str(Path(sys.executable).parent / "redins"), "serve", "-c", str(tmp_path / "serve.toml"),
                             "--quiet", "--idle-exit", "2", "--stats-json", str(stats)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    port = None
    for line in proc.stderr:
        if "listening on udp:" in line:
            port = int(line.split("listening on udp:")[1].split(",")[0].rsplit(":", 1)[1])
            break
    assert port, "server did not start"
    threading.Thread(target=lambda: [None for _ in proc.stderr], daemon=True).start()
    got: list[float] = []
    halt = threading.Event()

    def collect():
        while not halt.is_set():
            try:
                b = rx.recv(4096)
            except socket.timeout:
                continue
            got.append(int.from_bytes(b[10:18], "little") * 1e-6)

    th = threading.Thread(target=collect, daemon=True)
    th.start()
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def on_send(t_due, _dg):
        if t_due in plain:
            tx.sendto(plain[t_due], ("127.0.0.1", port))  # the same data without a tag
        t_end = time.monotonic() + 60.0  # paced by acknowledgement, as the loopback tests
        while (not got or got[-1] < t_due - 0.5) and t_due > 0.5 and time.monotonic() < t_end:
            time.sleep(0.002)

    try:
        est = emu.run(("127.0.0.1", port), on_send=on_send)
        proc.wait(timeout=60)
    finally:
        halt.set()
        th.join(2.0)
        if proc.poll() is None:
            proc.kill()
        rx.close()
        tx.close()
    st = json.loads(stats.read_text())
    b = st["bus"]
    assert b["packets_ok"] == est.frames and b["gaps"] == 0 and b["restarts"] == 0
    # every untagged copy refused (a sync word inside a refused frame may count once more)
    assert b["duplicates"] == 0 and b["auth_failed"] >= sum(1 for dg in plain.values() for _ in _frames(dg))
    assert abs(len(got) - Tl * 100) <= 2 and st["server"]["handler_errors"] == 0
