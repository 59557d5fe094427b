"""The real-time navigation computer (`redins serve`) and the sensor-unit emulator
(`redins emulate`) against independent truths.

Truths used: `redins nav` (``redins.cli.nav.run_nav``) on the same simulated flight written as a
generic log, with the aiding columns at the sensor bus's resolution; the binary packet
read by its documented byte layout (``struct``); pymavlink's receiver (``mavutil``);
pynmeagps; gpsd (a real NMEA consumer); the simulator's truth; the counts of what the
emulator injected, mapped by the sequence rules of docs/wire-formats.md; frames built from
the documented header with ``zlib.crc32``.

Network: loopback only (127.0.0.1), ephemeral ports, every loop bounded.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
import tomllib
import zlib
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import require

from redins.io import bus
from redins.realtime.emulator import Impairments, SensorUnitEmulator
from redins.realtime.server import NavServer, load_serve_config

REDINS = str(Path(sys.executable).parent / "redins")
R_EARTH = 6378137.0
FUZZ = dict(deadline=None, derandomize=True, database=None,
            suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much,
                                   HealthCheck.data_too_large])


# ---------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------
def quick_scenario(tmp: Path, hold: float = 5.0, name: str = "quick") -> Path:
    """The shipped `short` flight with only ``hold`` seconds at rest before take-off."""
    src = resources.files("redins") / "presets" / "scenarios" / "short.toml"
    data = tomllib.loads(src.read_text())
    data["name"] = name
    data["start"]["hold"] = hold
    import tomli_w

    p = tmp / f"{name}.toml"
    p.write_bytes(tomli_w.dumps(data).encode())
    return p


def udp_socket(rcvbuf: int = 1 << 22) -> tuple[socket.socket, int]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    s.bind(("127.0.0.1", 0))
    return s, s.getsockname()[1]


class Collector(threading.Thread):
    """Receives datagrams on a loopback socket until stopped (bounded by stop())."""

    def __init__(self, sock: socket.socket):
        super().__init__(daemon=True)
        self.sock, self.data, self._halt = sock, [], threading.Event()
        sock.settimeout(0.1)

    def run(self):
        while not self._halt.is_set():
            try:
                self.data.append((time.monotonic(), self.sock.recv(65536)))
            except socket.timeout:
                continue
            except OSError:
                break

    def stop(self):
        self._halt.set()
        self.join(5.0)
        self.sock.close()


class Server:
    """`redins serve` in a subprocess on 127.0.0.1:<ephemeral>; the port is read from its
    'listening on' log line."""

    # timeout: the server starts by loading its kernels, which on a cold cache (a fresh
    # clone, a changed source) means compiling them: minutes on a loaded 2-core host
    def __init__(self, tmp: Path, config: dict, *args: str, timeout: float = 600.0):
        import tomli_w

        self.toml = tmp / "serve.toml"
        self.toml.write_bytes(tomli_w.dumps(config).encode())
        self.stats_path = tmp / "stats.json"
        self.proc = subprocess.Popen([REDINS, "serve", "-c", str(self.toml), "--listen", "127.0.0.1:0",
                                      "--stats-json", str(self.stats_path), "--idle-exit", "30", *args],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        self.port = None
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        t_end = time.monotonic() + timeout
        while self.port is None and time.monotonic() < t_end and self.proc.poll() is None:
            time.sleep(0.05)
        if self.port is None:
            self.proc.kill()
            raise AssertionError("server did not start: " + "\n".join(self.lines[-20:]))

    def _read(self):
        for line in self.proc.stderr:
            self.lines.append(line.rstrip())
            if self.port is None and "listening on udp:127.0.0.1:" in line:
                self.port = int(line.split("listening on udp:127.0.0.1:")[1].split(",")[0])

    def stop(self) -> tuple[int, dict]:
        """SIGTERM, wait for a clean exit; returns (exit code, final counters)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            rc = self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            rc = self.proc.wait(timeout=10)
        self._reader.join(5.0)
        stats = json.loads(self.stats_path.read_text()) if self.stats_path.exists() else {}
        return rc, stats


def nav_records(datagrams) -> list[dict]:
    """Binary navigation packets read by the byte layout of docs/wire-formats.md."""
    out = []
    fmt = "<2sBBHIQ dddd HI f 3f 4f 3f 3f 3f 3f 3f 3f f f 8I I"
    for _, b in datagrams:
        assert len(b) == 204 and b[:2] == b"\xeb\x91"
        assert zlib.crc32(b[:200]) == struct.unpack_from("<I", b, 200)[0]
        v = struct.unpack(fmt, b)
        out.append(dict(seq=v[4], t=v[5] * 1e-6, lat=v[7], lon=v[8], alt=v[9], status=v[10], fdi=v[11],
                        vel=np.array(v[13:16]), q=np.array(v[16:20]), euler=np.array(v[20:23]),
                        omega=np.array(v[23:26]), f=np.array(v[26:29]), sigma_pos=np.array(v[29:32]),
                        health=dict(zip(("packets_ok", "gaps", "bad_crc", "bad_length", "bad_other", "duplicates",
                                         "reordered", "restarts"), v[40:48]))))
    return out


def bus_resolution(df, mount):
    """Aiding columns of a generic log rounded to the resolution of the sensor-bus
    fields (docs/wire-formats.md): what the navigation computer receives."""
    mb = df[["mag_x", "mag_y", "mag_z"]].to_numpy()
    inst_nt = np.rint((mb @ mount) * 1e3)  # nT along the instrument axes (v_inst = Cᵀ v_body)
    df[["mag_x", "mag_y", "mag_z"]] = (inst_nt @ mount.T) * 1e-3
    for c, scale in (("gnss_lat", 1e7), ("gnss_lon", 1e7), ("gnss_alt", 1e3), ("gnss_vn", 1e3), ("gnss_ve", 1e3),
                     ("gnss_vd", 1e3), ("airspeed", 1e3), ("baro_p", 100.0), ("baro_t", 100.0)):
        df[c] = np.rint(df[c] * scale) / scale
    return df


def reference_nav(tmp: Path, scenario: Path, seed: int, until: float):
    """`redins nav` (one pass) on the same flight written as a generic log (+ truth)."""
    import pandas as pd

    from redins.cli.nav import run_nav
    from redins.sim.run import Simulator, write_simulation

    sim = Simulator(scenario, seed=seed)
    paths = write_simulation(sim, tmp / "log", fmt="parquet", write_adc=False, until=until)
    df = bus_resolution(pd.read_parquet(paths["sensors"]), sim.mount)
    df.to_parquet(paths["sensors"])
    # one pass, as the server runs (redins nav's second pass over a log whose aid noise is
    # estimated has no real-time counterpart: ChainConfig.noise_passes)
    run_nav(paths["sensors"], tmp / "nav.parquet", nav_options={"noise_passes": 1})
    return pd.read_parquet(tmp / "nav.parquet"), pd.read_parquet(paths["truth"])


# ---------------------------------------------------------------------------------------
# end to end on loopback: emulator → server → binary decoder, pymavlink, pynmeagps
# ---------------------------------------------------------------------------------------
def _wait_for_output(rx: "Collector", t_flight: float, timeout: float = 60.0) -> None:
    """Block until ``rx`` received a binary navigation packet of flight time ≥ ``t_flight``
    (s), at most ``timeout`` seconds (the checks after the run then say what is missing)."""
    if t_flight <= 0.0:
        return
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        data = rx.data
        if data and struct.unpack_from("<Q", data[-1][1], 10)[0] * 1e-6 >= t_flight:
            return
        time.sleep(0.002)


def test_end_to_end_loopback_equals_redins_nav(tmp_path):
    mavutil = require("pymavlink.mavutil")
    NMEAReader = require("pynmeagps").NMEAReader

    T, seed, speed = 30.0, 11, 2.0
    scen = quick_scenario(tmp_path)
    emu = SensorUnitEmulator(scen, seed=seed, until=T, speed=speed)
    nav_s, nav_port = udp_socket()
    nmea_s, nmea_port = udp_socket()
    mav = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255)
    mav_port = mav.port.getsockname()[1]
    nav_rx, nmea_rx = Collector(nav_s), Collector(nmea_s)
    msgs: list = []
    stop = threading.Event()

    def mav_loop():
        while not stop.is_set():
            m = mav.recv_match(blocking=True, timeout=0.1)
            if m is not None and m.get_type() != "BAD_DATA":
                msgs.append(m)

    mav_th = threading.Thread(target=mav_loop, daemon=True)
    srv = Server(tmp_path, emu.server_config(), "--nav", f"udp:127.0.0.1:{nav_port}",
                 "--mavlink", f"udp:127.0.0.1:{mav_port}", "--nmea", f"udp:127.0.0.1:{nmea_port}")
    for th in (nav_rx, nmea_rx, mav_th):
        th.start()
    try:
        # paced by acknowledgement: a datagram is not sent more than 0.5 s of flight ahead of
        # the last navigation packet received, so a host too busy to keep up slows the test
        # down instead of overflowing a socket buffer (the checks below stay exact)
        est = emu.run(("127.0.0.1", srv.port), on_send=lambda t_due, _dg: _wait_for_output(nav_rx, t_due - 0.5))
        time.sleep(1.5)
    finally:
        rc, stats = srv.stop()
        stop.set()
        mav_th.join(5.0)
        nav_rx.stop()
        nmea_rx.stop()
        mav.close()
    assert rc == 0, srv.lines[-10:]
    print(f"emulator: {est.datagrams} datagrams in {est.wall_s:.1f} s, late sends {est.late_sends}; server: "
          f"{stats['server']['epochs']} epochs, latency {stats['latency_us']}")
    # clean shutdown wrote the counters; the per-second log line was there
    assert stats["server"]["chain_errors"] == 0 and stats["server"]["handler_errors"] == 0
    assert any("loss 0.00%" in ln and "health ok" in ln and "latency" in ln for ln in srv.lines)
    # the simulated modules' white noise is the preset's: measured over the first 500
    # epochs (one-epoch steps), it stays within the noise ratio, and the log says so once
    said = [ln for ln in srv.lines if "IMU noise floor of the data (first 500 epochs)" in ln]
    assert len(said) == 1 and "the preset's kept" in said[0], said
    assert stats["bus"]["gaps"] == 0 and stats["bus"]["bad_crc"] == 0
    assert stats["bus"]["packets_ok"] == est.frames

    recs = nav_records(nav_rx.data)
    ref, truth = reference_nav(tmp_path, scen, seed, T)
    t = np.array([r["t"] for r in recs])
    assert np.array_equal([r["seq"] for r in recs], np.arange(len(recs)))  # no packet lost on loopback
    i = np.searchsorted(ref["t"].to_numpy(), t - 1e-7)
    assert len(recs) == len(ref) and np.abs(ref["t"].to_numpy()[i] - t).max() < 1e-9
    lat, lon, alt = (np.array([r[k] for r in recs]) for k in ("lat", "lon", "alt"))
    dn = (np.radians(ref["lat"].to_numpy()[i]) - lat) * R_EARTH
    de = (np.radians(ref["lon"].to_numpy()[i]) - lon) * R_EARTH * np.cos(lat)
    dv = np.abs(ref[["vn", "ve", "vd"]].to_numpy()[i] - np.array([r["vel"] for r in recs])).max()
    dq = np.abs(ref[["qw", "qx", "qy", "qz"]].to_numpy()[i] - np.array([r["q"] for r in recs])).max()
    print(f"served vs redins nav over {len(recs)} epochs: |Δn| {np.abs(dn).max():.2e} m, |Δe| "
          f"{np.abs(de).max():.2e} m, |Δh| {np.abs(ref['alt'].to_numpy()[i] - alt).max():.2e} m, |Δv| {dv:.2e} m/s, "
          f"|Δq| {dq:.2e}")
    assert np.abs(dn).max() < 1e-5 and np.abs(de).max() < 1e-5
    assert np.abs(ref["alt"].to_numpy()[i] - alt).max() < 1e-5
    assert dv < 1e-4 and dq < 1e-6  # float32 fields of the packet
    assert np.array_equal(ref["fdi"].to_numpy()[i], [r["fdi"] for r in recs])
    sn = np.array([r["sigma_pos"][0] for r in recs])
    assert np.allclose(sn, ref["sigma_n"].to_numpy()[i], rtol=1e-5)
    # and the solution is the flight: within GNSS accuracy of the truth at the end
    tt = truth["t"].to_numpy()
    j = int(np.argmin(np.abs(tt - t[-1])))
    err = math.hypot((math.radians(truth["lat"].iloc[j]) - lat[-1]) * R_EARTH,
                     (math.radians(truth["lon"].iloc[j]) - lon[-1]) * R_EARTH * math.cos(lat[-1]))
    assert err < 10.0
    assert recs[-1]["status"] & 0x3 == 0x3  # ALIGNED | GNSS_AIDED
    assert recs[-1]["health"]["packets_ok"] > 0.9 * est.frames

    # ---- MAVLink 2, read by pymavlink: ids, units (degE7, mm, cm/s, rad), frames (NED)
    by_ms = {int(round(r["t"] * 1000)): r for r in recs}
    kinds = {}
    for m in msgs:
        kinds.setdefault(m.get_type(), []).append(m)
    hb = kinds["HEARTBEAT"]
    assert all(m.type == 18 and m.autopilot == 8 for m in hb)  # onboard controller, not an autopilot
    assert all(m.get_srcSystem() == 1 and m.get_srcComponent() == 197 for m in msgs)
    assert abs(len(hb) - T) <= 3  # 1 Hz
    n_gpi = 0
    for m in kinds["GLOBAL_POSITION_INT"]:
        r = by_ms[m.time_boot_ms]
        assert abs(m.lat - math.degrees(r["lat"]) * 1e7) <= 1 and abs(m.lon - math.degrees(r["lon"]) * 1e7) <= 1
        assert abs(m.alt - r["alt"] * 1000) <= 1  # mm (no geoid model: MSL = ellipsoidal)
        assert abs(m.relative_alt - (r["alt"] - recs[0]["alt"]) * 1000) <= 2
        for f, v in zip((m.vx, m.vy, m.vz), r["vel"]):
            assert abs(f - v * 100) <= 1  # cm/s, NED
        assert abs(((m.hdg - math.degrees(r["euler"][2]) * 100) + 18000) % 36000 - 18000) <= 1
        n_gpi += 1
    assert abs(n_gpi - 10 * T) <= 3
    moving = [m for m in kinds["GLOBAL_POSITION_INT"] if math.hypot(m.vx, m.vy) > 500]
    assert moving, "the flight must move"
    for m in moving:  # runway heading 20°: north and east positive, down ~ 0 or climbing (<0)
        assert m.vx > 0 and m.vy > 0 and abs(math.degrees(math.atan2(m.vy, m.vx)) - 20.0) < 10.0
    for m in kinds["ATTITUDE"]:
        r = by_ms[m.time_boot_ms]
        yaw = math.remainder(r["euler"][2], 2 * math.pi)
        assert np.allclose([m.roll, m.pitch, m.yaw], [r["euler"][0], r["euler"][1], yaw], atol=1e-5)
        assert np.allclose([m.rollspeed, m.pitchspeed, m.yawspeed], r["omega"], atol=1e-5)  # rad/s
    for m in kinds["ATTITUDE_QUATERNION"]:
        assert np.allclose([m.q1, m.q2, m.q3, m.q4], by_ms[m.time_boot_ms]["q"], atol=1e-6)
    for m in kinds["HIGHRES_IMU"]:
        r = by_ms[int(round(m.time_usec / 1000))]
        assert np.allclose([m.xacc, m.yacc, m.zacc], r["f"], atol=1e-4)  # m/s², FRD
        if r["t"] < 4.0:  # at rest, pitched 1.5° up: specific force ≈ (g sin θ, 0, −g cos θ)
            assert abs(m.zacc + 9.81) < 0.15 and abs(m.xacc - 9.81 * math.sin(math.radians(1.5))) < 0.15
            assert max(abs(m.xgyro), abs(m.ygyro), abs(m.zgyro)) < 0.01
        assert 950.0 < m.abs_pressure < 1050.0  # hPa (a reading at most 0.2 s old on every epoch)
    for m in kinds["SCALED_PRESSURE"]:
        assert 950.0 < m.press_abs < 1050.0
    for m in kinds["ODOMETRY"]:
        r = by_ms[int(round(m.time_usec / 1000))]
        assert m.frame_id == 1 and m.child_frame_id == 12  # LOCAL_NED, BODY_FRD
        north = (r["lat"] - recs[0]["lat"]) * (R_EARTH + r["alt"])
        east = (r["lon"] - recs[0]["lon"]) * (R_EARTH + r["alt"]) * math.cos(r["lat"])
        d = math.hypot(north, east)
        assert abs(m.x - north) < 0.5 + 0.01 * d and abs(m.y - east) < 0.5 + 0.01 * d
        assert abs(m.z + (r["alt"] - recs[0]["alt"])) < 0.05
        from redins.core.rotations import quat_to_dcm

        v_body = quat_to_dcm(np.asarray(r["q"], float)).T @ r["vel"]
        assert np.allclose([m.vx, m.vy, m.vz], v_body, atol=1e-3)
    sys_st = kinds["SYS_STATUS"]
    assert sys_st and all(m.errors_comm == 0 and m.drop_rate_comm == 0 for m in sys_st)

    # ---- NMEA 0183, read by pynmeagps
    gga = []
    for _, dg in nmea_rx.data:
        for line in dg.decode("ascii").split("\r\n"):
            if line:
                msg = NMEAReader.parse(line, validate=1)  # checksum checked
                if msg.msgID == "GGA":
                    gga.append(msg)
    assert abs(len(gga) - 10 * T) <= 3
    assert gga[-1].quality == 1
    assert abs(gga[-1].lat - math.degrees(lat[-1])) < 1e-4 and abs(gga[-1].lon - math.degrees(lon[-1])) < 1e-4


# ---------------------------------------------------------------------------------------
# gpsd: a real NMEA consumer reports a 3D fix where the navigation is
# ---------------------------------------------------------------------------------------
def _gpsd() -> str | None:
    path = shutil.which("gpsd") or (os.path.exists("/usr/sbin/gpsd") and "/usr/sbin/gpsd") or None
    return path  # system packages are installed by .ci/run only, never by a test


def _free_port(kind) -> int:
    s = socket.socket(socket.AF_INET, kind)
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def test_gpsd_reports_3d_fix_at_the_navigated_position(tmp_path):
    gpsd = _gpsd()
    if gpsd is None:
        pytest.skip("gpsd is not installed: .ci/run installs it (apt-get, as root); the tests never "
                    "install system packages")
    T, seed = 14.0, 12
    scen = quick_scenario(tmp_path)
    emu = SensorUnitEmulator(scen, seed=seed, until=T, speed=2.0)
    nmea_port, ctl_port = _free_port(socket.SOCK_DGRAM), _free_port(socket.SOCK_STREAM)
    g = subprocess.Popen([gpsd, "-N", "-n", "-S", str(ctl_port), f"udp://127.0.0.1:{nmea_port}"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    nav_s, nav_port = udp_socket()
    nav_rx = Collector(nav_s)
    lines: list[dict] = []
    stop = threading.Event()
    try:
        conn = None
        for _ in range(100):  # gpsd starting (bounded: 5 s)
            try:
                conn = socket.create_connection(("127.0.0.1", ctl_port), timeout=1.0)
                break
            except OSError:
                time.sleep(0.05)
        assert conn is not None, "gpsd did not open its control port"
        conn.sendall(b'?WATCH={"enable":true,"json":true}\n')
        conn.settimeout(0.2)

        def read():
            buf = b""
            while not stop.is_set():
                try:
                    chunk = conn.recv(65536)
                except socket.timeout:
                    continue
                except OSError:
                    break
                if not chunk:
                    break
                buf += chunk
                *done, buf = buf.split(b"\n")
                lines.extend(json.loads(x) for x in done if x.strip())

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        utc0 = float(int(time.time()))  # NMEA UTC = utc0 + t: the fixes can be matched to epochs
        srv = Server(tmp_path, {**emu.server_config(), "server": {"utc": utc0}},
                     "--nmea", f"udp:127.0.0.1:{nmea_port}", "--nav", f"udp:127.0.0.1:{nav_port}", "--quiet",
                     # gpsd 3.22 stops reporting TPV once $PASHR is in the stream (docs/server.md)
                     "--nmea-rate", "PASHR=0")
        nav_rx.start()
        try:
            emu.run(("127.0.0.1", srv.port), on_send=lambda t_due, _dg: _wait_for_output(nav_rx, t_due - 0.5))
            time.sleep(1.5)
        finally:
            rc, _ = srv.stop()
            stop.set()
            reader.join(5.0)
            nav_rx.stop()
            conn.close()
    finally:
        g.terminate()
        try:
            g.wait(timeout=10)
        except subprocess.TimeoutExpired:
            g.kill()
            g.wait(timeout=5)
    assert rc == 0
    tpv = [x for x in lines if x.get("class") == "TPV" and x.get("mode") == 3 and "lat" in x]
    assert len(tpv) >= 5, f"gpsd reported no 3D fix: {[x.get('class') for x in lines][:20]}"
    import datetime as dt

    recs = nav_records(nav_rx.data)
    by_cs = {int(round(r["t"] * 100)): r for r in recs}
    for x in tpv:
        # the fix is the served epoch of its time stamp: position to the NMEA resolution
        # (1e-5 arc minute ≈ 2 cm), altitude 0.01 m, speed 0.001 kn
        ts = dt.datetime.fromisoformat(x["time"].replace("Z", "+00:00")).timestamp()
        r = by_cs[int(round((ts - utc0) * 100))]
        dn = (x["lat"] - math.degrees(r["lat"])) * 111_320.0
        de = (x["lon"] - math.degrees(r["lon"])) * 111_320.0 * math.cos(r["lat"])
        assert math.hypot(dn, de) < 0.03, (x, r)
        assert abs(x.get("altHAE", x.get("alt")) - r["alt"]) < 0.01
        assert abs(x["speed"] - float(np.hypot(*r["vel"][:2]))) < 0.002
    print(f"gpsd: {len(tpv)} 3D fixes, last {tpv[-1]['lat']:.7f} {tpv[-1]['lon']:.7f} {tpv[-1].get('altHAE')} m")


# ---------------------------------------------------------------------------------------
# robustness: injected defects are counted by the rules and navigation continues
# ---------------------------------------------------------------------------------------
def _expect_counts(bs: dict, st) -> None:
    exp = st.expected_bus_counts()
    got = {k: bs[k] for k in exp}
    # the frames a restart spends confirming its new streams are delivered ones withheld
    got["packets_ok"] += bs["confirming"]
    assert bs["confirming"] <= st.restarts * max(bus.CONFIRM_PACKETS, 1000 * bus.CONFIRM_S + 1)
    print(f"injected: lost {st.lost} corrupted {st.corrupted} duplicated {st.duplicated} reordered "
          f"{st.reordered} restarts {st.restarts} → expected {exp}, counted {got}")
    assert got == exp
    assert bs["bad_sync_bytes"] == st.corrupted_bytes


def test_impairments_counted_exactly_in_process(tmp_path):
    """The datagram handler alone (no sockets): 5 % loss, corruption, duplication and
    reordering each, and a sensor-unit restart."""
    T, t_r = 24.0, 12.0
    scen = quick_scenario(tmp_path)
    imp = Impairments(loss=0.05, corrupt=0.05, duplicate=0.05, reorder=0.05, restart_at=t_r, seed=3)
    emu = SensorUnitEmulator(scen, seed=13, until=T, speed=0, impair=imp)
    out = []
    srv = NavServer(load_serve_config(None, emu.server_config()), sinks=[("nav", out.append)])
    for _, dg in emu.datagrams():
        srv.handle_datagram(dg)
    srv.step()
    st = emu.stats
    assert st.lost > 500 and st.corrupted > 500 and st.duplicated > 500 and st.reordered > 500
    assert st.restarts == 5  # IMU, baro, magnetometer, GNSS, airspeed streams
    _expect_counts(vars(srv.bus_stats), st)
    s = srv.stats
    assert s.chain_errors == 0 and s.handler_errors == 0
    assert s.restarts_seen == 1
    recs = nav_records([(0, b) for b in out])
    t = np.array([r["t"] for r in recs])
    # the unit clock restarted: time goes back once, navigation continued on both sides
    back = np.flatnonzero(np.diff(t) < 0)
    assert back.size == 1 and t[back[0]] > t_r - 0.1 and t[-1] > T - t_r - 0.2
    assert any(r["status"] & 0x100 for r in recs)  # RESET at the restart
    assert sum(bool(r["status"] & 0x80) for r in recs) > 100  # INPUT_GAP: partial epochs bridged
    assert s.input_gap_epochs == sum(bool(r["status"] & 0x80) for r in recs)
    # lost IMU samples shorten the averages, they do not remove epochs: one epoch per 10 ms,
    # but for the CONFIRM_S of samples the restart spent confirming the new IMU stream
    assert abs(len(recs) - (T - bus.CONFIRM_S) * 100) <= 3
    from redins.sim.run import Simulator, truth_columns

    tr = None
    for b in Simulator(scen, seed=13).blocks(T, with_adc=False, until=T):
        tr = truth_columns(b.truth)
    e = recs[-1]
    err = math.hypot((math.radians(tr["lat"][-1]) - e["lat"]) * R_EARTH,
                     (math.radians(tr["lon"][-1]) - e["lon"]) * R_EARTH * math.cos(e["lat"]))
    print(f"after 20 % impaired packets and a restart: horizontal error {err:.2f} m, status 0x{e['status']:04x}")
    assert err < 10.0 and e["status"] & 0x3 == 0x3
    assert e["health"]["restarts"] == 5 and e["health"]["bad_crc"] == st.corrupted


def test_impairments_over_loopback_server_keeps_running(tmp_path):
    """`redins serve` over UDP with 5 % loss, corruption and reordering each (plus
    duplicates), junk and oversize datagrams: every defect counted, the service runs
    on, the navigation continues."""
    T = 16.0
    scen = quick_scenario(tmp_path)
    imp = Impairments(loss=0.05, corrupt=0.05, duplicate=0.02, reorder=0.05, seed=4)
    emu = SensorUnitEmulator(scen, seed=14, until=T, speed=2.0, impair=imp)
    nav_s, nav_port = udp_socket()
    nav_rx = Collector(nav_s)
    srv = Server(tmp_path, emu.server_config(), "--nav", f"udp:127.0.0.1:{nav_port}")
    nav_rx.start()
    junk = bytes(b for b in range(256) if b != 0xEB) * 3  # no sync byte: every byte rejected
    try:
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        n_sent = {"junk": 0, "big": 0}

        def on_send(t, _dg):
            _wait_for_output(nav_rx, t - 0.5)  # paced by acknowledgement (a busy host slows it down)
            if round(t * 1000) % 1000 == 500:  # once a second of flight: junk, then an oversize one
                tx.sendto(junk[: 100 + int(t) * 7], ("127.0.0.1", srv.port))
                tx.sendto(b"\xeb\x90" * 1000, ("127.0.0.1", srv.port))
                n_sent["junk"] += 100 + int(t) * 7
                n_sent["big"] += 1

        emu.run(("127.0.0.1", srv.port), on_send=on_send)
        tx.close()
        time.sleep(1.5)
    finally:
        rc, stats = srv.stop()
        nav_rx.stop()
    assert rc == 0
    st = emu.stats
    bs, ss = stats["bus"], stats["server"]
    assert ss["oversize_datagrams"] == n_sent["big"] > 0
    exp = st.expected_bus_counts()
    got = {k: bs[k] for k in exp}
    # the frames a restart spends confirming its new streams are delivered ones withheld
    got["packets_ok"] += bs["confirming"]
    assert bs["confirming"] <= st.restarts * max(bus.CONFIRM_PACKETS, 1000 * bus.CONFIRM_S + 1)
    print(f"loopback: injected lost {st.lost} corrupted {st.corrupted} duplicated {st.duplicated} reordered "
          f"{st.reordered}; expected {exp}, counted {got}; junk bytes {n_sent['junk']}")
    assert got == exp
    assert bs["bad_sync_bytes"] == st.corrupted_bytes + n_sent["junk"]
    assert ss["chain_errors"] == 0 and ss["handler_errors"] == 0
    recs = nav_records(nav_rx.data)
    assert abs(len(recs) - T * 100) <= 3 and recs[-1]["t"] > T - 0.1
    assert recs[-1]["health"]["bad_crc"] == st.corrupted and recs[-1]["health"]["bad_other"] == n_sent["big"]
    assert recs[-1]["status"] & 0x3 == 0x3


# ---------------------------------------------------------------------------------------
# fuzz: the datagram handler never raises and accounts for every byte it rejects
# ---------------------------------------------------------------------------------------
def frame(ptype: int, seq: int, t_us: int, payload: bytes, version: int = 1) -> bytes:
    body = b"\xeb\x90" + struct.pack("<BBHIQ", version, ptype, len(payload), seq & 0xFFFFFFFF, t_us) + payload
    return body + struct.pack("<I", zlib.crc32(body))


_FIXED = {2: 7, 3: 13, 4: 38, 5: 7}


@pytest.fixture(scope="module")
def fuzz_server(tmp_path_factory):
    require("pymavlink")
    emu_cfg = SensorUnitEmulator(quick_scenario(tmp_path_factory.mktemp("fz")), seed=1, until=2.0).server_config()
    from redins.outputs.mavlink import DEFAULT_RATES as MAV_RATES
    from redins.outputs.nmea import DEFAULT_RATES as NMEA_RATES
    from redins.realtime.server import DestinationConfig

    sink = []
    # every encoder runs on whatever the fuzzed input makes of the solution (low rates:
    # the fuzzing is about the input, the rates are tested elsewhere)
    mav = DestinationConfig(kind="mavlink", to="udp:127.0.0.1:0", rates={k: 5.0 for k in MAV_RATES})
    nmea = DestinationConfig(kind="nmea", to="udp:127.0.0.1:0", rates={k: 2.0 for k in NMEA_RATES})
    srv = NavServer(load_serve_config(None, emu_cfg), sinks=[("nav", sink.append), (mav, sink.append),
                                                              (nmea, sink.append)])
    srv._sink = sink
    return srv


def _check_accounting(srv, data: bytes, before: dict, intact: list[bytes]) -> None:
    """Every byte of a datagram is either in a valid frame or counted as rejected; every
    intact frame is delivered or counted as duplicate / late / other layout."""
    bs = vars(srv.bus_stats)
    d = {k: bs[k] - before[k] for k in bs}
    s = srv.stats
    assert s.handler_errors == 0 and s.chain_errors == 0
    if len(data) > srv.sv.max_datagram:
        assert d["bytes_in"] == 0
        return
    assert d["bytes_in"] == len(data)
    # a valid frame is delivered, or counted once: a copy, late, another layout, or failing
    # the plausibility and session rules (implausible clock or counts, replayed, junk,
    # spent confirming a new stream)
    valid = (d["packets_ok"] + d["duplicates"] + d["reordered"] + d["bad_layout"] + d["bad_time"]
             + d["out_of_range"] + d["replayed"] + d["implausible"] + d["confirming"])
    assert valid == len(intact)
    assert d["bad_sync_bytes"] == len(data) - sum(len(f) for f in intact)


@settings(max_examples=5000, **FUZZ)
@given(data=st.binary(max_size=1600))
def test_fuzz_random_datagrams(fuzz_server, data):
    srv = fuzz_server
    before, n0, o0 = vars(srv.bus_stats), srv.stats.datagrams, srv.stats.oversize_datagrams
    srv.handle_datagram(data)
    assert srv.stats.datagrams == n0 + 1
    assert srv.stats.oversize_datagrams == o0 + (len(data) > srv.sv.max_datagram)
    # a random datagram holds a valid frame only by a 2⁻³² accident
    _check_accounting(srv, data, before, [])


@st.composite
def frames_and_junk(draw):
    """Valid frames of every type with arbitrary field contents (any seq, time, counts,
    temperatures, layout), mixed with junk, some damaged."""
    parts, intact = [], []
    for _ in range(draw(st.integers(1, 8))):
        kind = draw(st.sampled_from(["imu", "imu", "imu", "slow", "junk", "bad"]))
        seq = draw(st.one_of(st.integers(0, 40), st.integers(0, 2**32 - 1)))
        t_us = draw(st.one_of(st.integers(0, 10**8), st.integers(0, 2**64 - 1)))
        if kind == "junk":
            parts.append(draw(st.binary(max_size=80)).replace(b"\xeb", b"\x00"))
            continue
        if kind in ("imu", "bad"):
            ng, na = draw(st.sampled_from([(4, 4), (4, 4), (3, 5), (16, 16)]))
            # ADC counter: the sequence number, or far from it (small counter jumps would only
            # make the preprocessor bridge up to 10 s of empty epochs: tested below)
            counter = draw(st.integers(10**6, 2**32 - 1)) if draw(st.booleans()) else seq
            head = struct.pack("<BBIHH", ng, na, counter, draw(st.integers(0, 65535)), draw(st.integers(0, 65535)))
            body = draw(st.binary(min_size=4 * (ng + na), max_size=4 * (ng + na)))
            fr = frame(1, seq, t_us, head + body)
        else:
            ptype = draw(st.sampled_from([2, 3, 4, 5]))
            fr = frame(ptype, seq, t_us, draw(st.binary(min_size=_FIXED[ptype], max_size=_FIXED[ptype])))
        if kind == "bad":  # one bit flipped after the sync word, or cut short
            b = bytearray(fr)
            if draw(st.booleans()):
                pos = draw(st.integers(16, 8 * len(b) - 1))
                b[pos // 8] ^= 1 << (pos % 8)
            else:
                b = b[: draw(st.integers(0, len(b) - 1))]
            # the damaged bytes must not hold a sync word the decoder could re-align on
            if b"\xeb\x90" in bytes(b[1:]):
                continue
            parts.append(bytes(b))
            continue
        parts.append(fr)
        intact.append(fr)
    return parts, intact


@settings(max_examples=3000, **FUZZ)
@given(frames_and_junk())
def test_fuzz_frames_with_arbitrary_contents(fuzz_server, case):
    parts, intact = case
    data = b"".join(parts)
    srv = fuzz_server
    before = vars(srv.bus_stats)
    srv.handle_datagram(data)
    if len(data) <= srv.sv.max_datagram and any(p[:2] == b"\xeb\x90" and p not in intact for p in parts):
        # damaged frames: counted as rejected (sum of the five rejection counters grows)
        after = srv.bus_stats
        assert after.rejected > before["bad_crc"] + before["bad_length"] + before["bad_version"] + \
            before["unknown_type"] + before["oversize"]
    _check_accounting(srv, data, before, intact)


@st.composite
def imu_streams(draw):
    """Runs of plausible IMU packets with the defects a real bus produces: gaps, repeats,
    late packets, counter jumps, restarts; several per datagram or one. Steps relative to
    where the previous example stopped (the server keeps its state across examples)."""
    n = draw(st.integers(1, 16))
    # normal steps, a lost packet, a repeat, a late one, short and long gaps (beyond the
    # preprocessor's bridging: re-anchored), a restart
    steps = draw(st.lists(st.sampled_from([1, 1, 1, 1, 2, 0, -1, 5, 25, 30000, -3000]), min_size=n, max_size=n))
    counts = draw(st.lists(st.integers(-2048, 2047), min_size=8, max_size=8))
    per = draw(st.integers(1, 8))
    return steps, counts, per


def _stream_datagrams(srv, case) -> list[bytes]:
    steps, counts, per = case
    seq = getattr(srv, "_fz_seq", 0)
    out = []
    for k, s in enumerate(steps):
        seq = (seq + s) & 0xFFFFFFFF
        c = [(v + 37 * k) % 4096 - 2048 for v in counts]
        payload = struct.pack("<BBIHH8h8h", 4, 4, seq, 0, 0, *c, *([2500] * 8))
        out.append(frame(1, seq, seq * 1000, payload))
    srv._fz_seq = seq
    return [b"".join(out[i:i + per]) for i in range(0, len(out), per)]


@settings(max_examples=2000, **FUZZ)
@given(imu_streams())
def test_fuzz_imu_streams_step_the_chain(fuzz_server, case):
    srv = fuzz_server
    for dg in _stream_datagrams(srv, case):
        before = vars(srv.bus_stats)
        srv.handle_datagram(dg)
        bs = vars(srv.bus_stats)
        assert bs["bytes_in"] - before["bytes_in"] == len(dg)
        assert bs["bad_sync_bytes"] == before["bad_sync_bytes"]  # all frames valid
    srv.step()
    s = srv.stats
    assert s.handler_errors == 0 and s.chain_errors == 0


# ---------------------------------------------------------------------------------------
# configuration and CLI
# ---------------------------------------------------------------------------------------
def test_config_errors_name_the_key(tmp_path):
    from redins.core.errors import ConfigError
    from redins.realtime.server import parse_endpoint

    assert parse_endpoint("udp:127.0.0.1:9000") == ("127.0.0.1", 9000)
    assert parse_endpoint(":9000") == ("127.0.0.1", 9000) and parse_endpoint("9000") == ("127.0.0.1", 9000)
    assert parse_endpoint("udp:[::1]:9000") == ("::1", 9000)
    for bad in ("tcp:1.2.3.4:5", "udp:host:99999", "udp:host:x"):
        with pytest.raises(ConfigError):
            parse_endpoint(bad)
    p = tmp_path / "s.toml"
    p.write_text('[server]\nmax_datagram = 10\n[initial]\nlat = 48.0\nlon = 47.9\n')
    with pytest.raises(ConfigError, match=r"s\.toml: key 'server\.max_datagram'"):
        load_serve_config(p)
    with pytest.raises(ConfigError, match="key 'initial'"):
        NavServer(load_serve_config(None))
    cfg = load_serve_config(None, {"initial": {"lat": 48.0, "lon": 47.9}})
    assert cfg.server.listen.startswith("127.0.0.1:")  # loopback unless the user names another address
    out = subprocess.run([REDINS, "serve", "--lat", "48", "--lon", "47.9", "--nav", "tcp:127.0.0.1:1"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "only udp" in out.stderr


def test_realtime_priority_is_applied_or_refused_with_a_warning(caplog):
    """[server] realtime_priority: outside 1-99 refused naming the key; 1 runs the service
    under SCHED_FIFO where the host allows it, else logs why and the service runs on under
    the normal policy (the test process is put back to the normal policy)."""
    import logging

    from redins.core.errors import ConfigError

    for bad in (0, 100):
        with pytest.raises(ConfigError, match="realtime_priority"):
            load_serve_config(None, {"initial": {"lat": 48.0, "lon": 47.9}, "server": {"realtime_priority": bad}})
    if not hasattr(os, "sched_setscheduler"):
        pytest.skip("no sched_setscheduler on this platform")
    cfg = load_serve_config(None, {"initial": {"lat": 48.0, "lon": 47.9}, "server": {"realtime_priority": 1}})
    srv = NavServer(cfg)
    assert srv.realtime is False
    before = os.sched_getscheduler(0)
    try:
        with caplog.at_level(logging.INFO, logger="redins"):
            srv._set_priority()
        now = os.sched_getscheduler(0)
        if srv.realtime:
            assert now == os.SCHED_FIFO and os.sched_getparam(0).sched_priority == 1
            assert any("SCHED_FIFO, priority 1" in r.getMessage() for r in caplog.records)
        else:
            assert now == before
            assert any("cannot run under SCHED_FIFO" in r.getMessage() for r in caplog.records)
    finally:
        os.sched_setscheduler(0, before, os.sched_param(0))
    assert os.sched_getscheduler(0) == before


def test_cpu_latency_request_is_held_while_serving_and_released(caplog):
    """[server] cpu_latency_us: a negative value is refused naming the key; 0 opens the
    PM QoS device and holds the request (the kernel's aggregate target, read back from the
    device, is then 0) until close() releases it (the target is back to what it was); where
    the device cannot be written, a warning names it and the service runs on."""
    import logging
    import struct

    from redins.core.errors import ConfigError
    from redins.realtime.server import _PM_QOS_DEVICE

    with pytest.raises(ConfigError, match="cpu_latency_us"):
        load_serve_config(None, {"initial": {"lat": 48.0, "lon": 47.9}, "server": {"cpu_latency_us": -1}})

    def target():
        with open(_PM_QOS_DEVICE, "rb") as f:
            return struct.unpack("=i", f.read(4))[0]

    cfg = load_serve_config(None, {"initial": {"lat": 48.0, "lon": 47.9}, "server": {"cpu_latency_us": 0}})
    srv = NavServer(cfg)
    try:
        before = target()
    except OSError:
        before = None
    with caplog.at_level(logging.INFO, logger="redins"):
        srv._set_priority()
    try:
        if srv.cpu_latency_held_us is None:
            assert any("cannot request a CPU wake-up latency of 0" in r.getMessage()
                       and _PM_QOS_DEVICE in r.getMessage() for r in caplog.records)
            return
        assert srv.cpu_latency_held_us == 0
        assert any("latency request 0 µs held" in r.getMessage() for r in caplog.records)
        if before is not None:
            assert target() == 0
    finally:
        srv.close()
    assert srv._qos_fd is None
    assert srv.snapshot()["cpu_latency_request_us"] == 0  # what was held, after the release
    if before is not None:
        assert target() == before


def test_coalescing_expects_the_schedule_not_a_late_datagram(tmp_path):
    """The coalescing wait aims at the sender's schedule: one epoch-closing datagram 3 ms
    late must not make the server expect the next one 3 ms late (it would sleep through
    that one's arrival and add the oversleep to its latency); an early one moves the
    expectation at once (waking early costs a wake-up, never latency)."""
    emu = SensorUnitEmulator(quick_scenario(tmp_path), seed=2, until=1.0, speed=0, batch=10)
    srv = NavServer(load_serve_config(None, emu.server_config()), sinks=[("nav", lambda b: None)])
    t0, per = 10**15, 10_000_000  # ns; one datagram closes each 10 ms epoch
    shift = {(0.50, 0.51): 3_000_000, (0.80, 0.81): -1_000_000}
    err = {}  # due time of the trigger → expected next arrival − the next on-time arrival
    for t, dg in emu.datagrams():
        on_time = t0 + round(t * 1e9)
        d = sum(v for (a, b), v in shift.items() if a < t <= b + 1e-9)
        calls = srv.stats.chain_calls
        srv.handle_datagram(dg, arrival_ns=on_time + d)
        if srv.stats.chain_calls > calls and srv._next_trig_ns is not None:
            err[round(t, 3)] = (srv._next_trig_ns - (on_time + per)) * 1e-6
    assert srv.stats.chain_errors == 0 and srv.stats.handler_errors == 0
    steady = [v for k, v in err.items() if 0.2 < k < 0.5]
    assert steady and max(abs(v) for v in steady) < 0.05, steady
    after_late = [v for k, v in err.items() if 0.50 < k <= 0.53]
    print("expected − on-time arrival after a 3 ms late trigger, ms:", [round(v, 2) for v in after_late])
    # the old rule (last arrival + period) expected the next one ≥ 3 ms late
    assert after_late and max(after_late) < 1.5
    after_early = [v for k, v in err.items() if 0.80 < k <= 0.81]
    assert after_early and max(after_early) <= -0.5  # followed at once: woken earlier, not later


def test_stepping_with_outputs_same_solution_one_call_per_output_epoch(tmp_path):
    """step_with_outputs: an epoch for which no destination sends anything waits for the
    next step. The binary packets (50 Hz) and NMEA (10 Hz) are byte-identical to stepping
    at every epoch, and the chain is called once per output epoch instead of once per
    epoch. With a destination due at every epoch nothing waits."""
    from redins.realtime.server import DestinationConfig

    scen = quick_scenario(tmp_path, hold=2.0)
    emu = SensorUnitEmulator(scen, seed=4, until=8.0, speed=0)
    dgs = [d for _, d in emu.datagrams()]
    runs = {}
    for swo, nav_rate in ((False, 50.0), (True, 50.0), (True, None)):
        cfg = emu.server_config()
        cfg["server"] = {"step_with_outputs": swo, "utc": 1.7e9}
        nav, nmea = [], []
        # a frozen clock: no IMU packet outlives hold_ms however slowly the host runs the
        # test (a step forced by the hold is a legitimate extra chain call)
        srv = NavServer(load_serve_config(None, cfg), sinks=[
            (DestinationConfig(kind="nav", to="udp:127.0.0.1:0", rate_hz=nav_rate), nav.append),
            (DestinationConfig(kind="nmea", to="udp:127.0.0.1:0"), nmea.append)], clock_ns=lambda: 0)
        for dg in dgs:
            srv.handle_datagram(dg)
        srv.step()
        runs[(swo, nav_rate)] = (srv.stats, nav, nmea)
    every, _, _ = runs[(False, 50.0)]
    out, nav_o, nmea_o = runs[(True, 50.0)]
    assert every.epochs == out.epochs == round(8.0 * 100)
    assert every.chain_calls == every.epochs
    assert nav_o == runs[(False, 50.0)][1] and nmea_o == runs[(False, 50.0)][2]
    assert len(nav_o) == every.epochs // 2
    # one call per binary packet, plus the final flush of an epoch that was waiting
    assert len(nav_o) <= out.chain_calls <= len(nav_o) + 1
    per_epoch, nav_e, _ = runs[(True, None)]
    assert per_epoch.chain_calls == per_epoch.epochs == len(nav_e)


def test_one_epoch_values_are_the_array_path_bits(tmp_path, monkeypatch):
    """A one-epoch step builds its output values as Python floats (``_values_one``): the
    binary packet's float32 fields, every value the other encoders get and the float32
    range check are bit for bit those of the array path (``_values``), with and without
    the barometer hold, for healthy epochs, epochs with a sensor excluded (bits set) and
    a non-finite reading (the LS fallback of ``_fused_body``)."""
    from redins.realtime.server import DestinationConfig

    require("pymavlink")
    emu = SensorUnitEmulator(quick_scenario(tmp_path, hold=2.0), seed=3, until=4.0, speed=0)
    cfg = emu.server_config()
    cfg["server"] = {"step_with_outputs": False, "utc": 1.7e9}
    srv = NavServer(load_serve_config(None, cfg), sinks=[
        (DestinationConfig(kind="nav", to="udp:127.0.0.1:0"), lambda b: None),
        (DestinationConfig(kind="mavlink", to="udp:127.0.0.1:0"), lambda b: None)])
    one = NavServer._values_one
    seen = {"n": 0, "baro": 0}

    def both(self, t, nav, ep, ex, fdi0):
        hold = (self._baro_hold, self._alt_baro_hold)
        v, f32, ok = self._values(t, nav, ep, ex, np.array([fdi0], np.int64))
        after = (self._baro_hold, self._alt_baro_hold)
        self._baro_hold, self._alt_baro_hold = hold
        row, f32_one, ok_one = one(self, t, nav, ep, ex, fdi0)
        assert len(row) == 31 and np.array(row).tobytes() == v[0].tobytes()
        assert f32_one == f32[0].tobytes() and ok_one == ok
        assert [float(x) for x in after[0]] == [float(x) for x in self._baro_hold]
        seen["n"] += 1
        seen["baro"] += math.isfinite(row[29])
        # a sensor excluded and a missing reading: the other branches of the fused body rate
        for bits, k_nan in ((0, None), (1, None), (4, 2), (0, 3)):
            z = ep.gyro.copy()
            if k_nan is not None:
                z[0, k_nan] = np.nan
            a = self._fused_body(z, np.array([bits], np.int64), self.chain.h_gyro, "g")
            b = self._fused_body_one(z, bits, self.chain.h_gyro, "g")
            assert np.array(b).tobytes() == a[0].tobytes()
        return row, f32_one, ok_one

    monkeypatch.setattr(NavServer, "_values_one", both)
    for _, dg in emu.datagrams():
        srv.handle_datagram(dg)
    assert srv.stats.chain_errors == 0 and srv.stats.handler_errors == 0
    assert seen["n"] == srv.stats.epochs > 300 and seen["baro"] > 0


# ---------------------------------------------------------------------------------------
# the output-encoder protocol: a new output without touching the server
# ---------------------------------------------------------------------------------------
def test_registered_toy_encoder_gets_datagrams_and_unknown_kinds_are_refused(tmp_path, monkeypatch):
    """A toy protocol registered in the test (kind ``toy``: the epoch's t, lat, lon, alt as
    four doubles at ``rate_hz``) gets datagrams from the server, configured in the serve
    TOML like a built-in kind: one per epoch its schedule makes due — 10 Hz over 100 Hz
    epochs: exactly every 10th — carrying the position the binary packet of the same
    epoch carries (read by its documented layout). An unknown kind is refused naming the
    registered ones: in the TOML, as a sink and on the command line (exit 2)."""
    from redins.core.errors import ConfigError
    from redins.outputs import RateScheduler
    from redins.outputs import encoders as enc

    class Toy(enc.OutputEncoder):
        name = "toy"

        def __init__(self, rate_hz):
            self.scheduler = RateScheduler({"TOY": rate_hz})

        @classmethod
        def from_config(cls, cfg):
            return cls(cfg.rate_hz)

        def encode(self, epoch):
            if not self.scheduler.due(epoch.t):
                return []
            return [struct.pack("<4d", epoch.t, epoch.lat, epoch.lon, epoch.alt)]

    monkeypatch.setitem(enc.ENCODERS, "toy", Toy)
    scen = quick_scenario(tmp_path, hold=2.0)
    emu = SensorUnitEmulator(scen, seed=3, until=4.0, speed=0)
    cfg = emu.server_config()
    toy_rx, nav_rx = [], []
    # the toy destination as a [[outputs]] table of the serve TOML, its bytes to a sink
    toy = load_serve_config(None, {**cfg, "outputs": [{"kind": "toy", "to": "udp:127.0.0.1:9",
                                                       "rate_hz": 10.0}]}).outputs[0]
    srv = NavServer(load_serve_config(None, cfg), sinks=[("nav", nav_rx.append), (toy, toy_rx.append)],
                    clock_ns=lambda: 0)
    for dg in (d for _, d in emu.datagrams()):
        srv.handle_datagram(dg)
    srv.step()
    nav = {struct.unpack_from("<Q", p, 10)[0]: struct.unpack_from("<3d", p, 26) for p in nav_rx}
    assert len(nav) == srv.stats.epochs == round(4.0 * 100)
    t0 = min(nav) * 1e-6
    assert len(toy_rx) == 40
    for k, dg in enumerate(toy_rx):
        t, lat, lon, alt = struct.unpack("<4d", dg)
        assert round((t - t0) * 100) == 10 * k  # every 10th epoch from the first
        assert (lat, lon, alt) == nav[round(t * 1e6)]
    assert srv.snapshot()["destinations"][-1] == {"kind": "toy", "to": "udp:127.0.0.1:9", "sent": 40,
                                                  "bytes": 40 * 32}

    monkeypatch.delitem(enc.ENCODERS, "toy")
    with pytest.raises(ConfigError, match=r"outputs\.0\.kind.*unknown output kind 'toy'; known: mavlink, nav, nmea"):
        load_serve_config(None, {**cfg, "outputs": [{"kind": "toy", "to": "udp:127.0.0.1:9"}]})
    with pytest.raises(ConfigError, match=r"sinks: key 'kind'.*unknown output kind 'nmea0183'; "
                                          r"known: mavlink, nav, nmea"):
        NavServer(load_serve_config(None, cfg), sinks=[("nmea0183", toy_rx.append)])
    r = subprocess.run([REDINS, "serve", "--output", "toy=udp:127.0.0.1:9", "--lat", "48", "--lon", "2"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert "error: --output 'toy=udp:127.0.0.1:9': unknown output kind 'toy'; known: mavlink, nav, nmea" in r.stderr
    assert "Traceback" not in r.stderr
