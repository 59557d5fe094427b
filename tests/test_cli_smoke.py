"""Smoke tests of `redins sweep` and `redins emulate` as a user runs them (a subprocess,
tiny durations), with their outputs checked against independent truths:

- sweep: the gain the geometry predicts for a pyramid of elevation α over the orthogonal
  triad, in closed form. Four axes at azimuths 45° + k·90° and elevation α give
  HᵀH = diag(2cos²α, 2cos²α, 4sin²α), so the LS noise factors are 1/(√2·cos α)
  horizontally and 1/(2·sin α) vertically (the triad's are 1). At α = 35.26° (the
  isotropic block, = cone:4) every axis has √(3/4): the orthogonal-equivalent gain 2/√3.
- emulate: the packets one UDP socket receives, parsed by the frame layout of
  docs/wire-formats.md (sync, version, type, length, seq, t_us, payload, CRC-32), against
  the counts the shipped rates predict for the flight time sent.
"""

from __future__ import annotations

import collections
import json
import math
import socket
import struct
import subprocess
import sys
import threading
import tomllib
import zlib
from importlib import resources
from pathlib import Path

REDINS = str(Path(sys.executable).parent / "redins")
PRESETS = resources.files("redins") / "presets"

TINY_CAMPAIGN = """\
description = "smoke test: 20 s at rest, free inertial from the true state"
scenario = "short"
aids = ["baro"]
filter = "strapdown"
baro_tau = 30.0
init = "truth"
duration = 20.0
configs = ["orthogonal", "pyramid"]
runs = 2
series_dt = 1.0

[evaluate]
at = [10.0, 20.0]
"""


def _table(md: str) -> dict[str, list[str]]:
    """sweep.md's table: configuration label → its cells."""
    rows = {}
    for line in md.splitlines():
        if line.startswith("| ") and not line.startswith("| configuration"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            rows[cells[0]] = cells[1:]
    return rows


def test_sweep_geometry_column_is_the_closed_form_gain(tmp_path):
    camp = tmp_path / "tiny.toml"
    camp.write_text(TINY_CAMPAIGN)
    out = tmp_path / "sweep"
    p = subprocess.run([REDINS, "sweep", str(camp), "--runs", "2", "--out", str(out), "--alphas", "28.7,35.26",
                        "--ns", "4", "--presets", "paper", "--jobs", "1"], capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 0, p.stderr
    for f in ("sweep.md", "index.html", "sweep_alpha.png", "sweep_n.png", "sweep_grade.png"):
        assert (out / f).stat().st_size > 0, f
    rows = _table((out / "sweep.md").read_text())
    # columns per parameter: 2σ, gain, geometry; parameters: horizontal position, roll/pitch
    # (horizontal axes), heading, altitude (vertical axis)
    axis_of = ["h", "h", "v", "v"]

    def expected(alpha_deg: float, axis: str) -> str:
        a = math.radians(alpha_deg)
        return f"{math.sqrt(2.0) * math.cos(a) if axis == 'h' else 2.0 * math.sin(a):.2f}"

    assert set(rows) == {"orthogonal", "pyramid α=28.7°", "pyramid α=35.26°", "cone N=4 α=35.26°"}, rows
    for label, alpha in (("pyramid α=28.7°", 28.7), ("pyramid α=35.26°", 35.26), ("cone N=4 α=35.26°", 35.26)):
        geometry = rows[label][2::3]
        assert geometry == [expected(alpha, ax) for ax in axis_of], (label, geometry)
    # the isotropic block: the orthogonal-equivalent 2/√3 on every axis
    assert rows["pyramid α=35.26°"][2::3] == [f"{2 / math.sqrt(3):.2f}"] * 4
    # every measured gain is a finite positive number (two runs: no claim on its value)
    for label in rows:
        for g in rows[label][1::3]:
            assert math.isfinite(float(g.split()[0])) and float(g.split()[0]) > 0, (label, g)
    assert "geometry favours α = 28.7° (gain 1.24)" in p.stdout


def _frames(datagram: bytes):
    """(type, seq, t_us) of every frame in one datagram, CRC-checked (docs/wire-formats.md)."""
    i = 0
    while i < len(datagram):
        assert datagram[i:i + 2] == b"\xeb\x90"
        version, ptype, length, seq, t_us = struct.unpack_from("<BBHIQ", datagram, i + 2)
        end = i + 18 + length
        assert version == 1
        assert struct.unpack_from("<I", datagram, end)[0] == zlib.crc32(datagram[i:end])
        yield ptype, seq, t_us
        i = end + 4


def test_emulate_sends_rate_times_duration_packets(tmp_path):
    scen = tomllib.loads((PRESETS / "scenarios" / "short.toml").read_text())
    aid = tomllib.loads((PRESETS / "aiding" / "default.toml").read_text())
    f_imu = scen["rates"]["imu"]
    rates = {2: aid["barometer"]["rate_hz"], 3: aid["magnetometer"]["rate_hz"], 4: aid["gnss"]["rate_hz"],
             5: aid["airspeed"]["rate_hz"]}
    duration = 1.0
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.2)
    got: list[bytes] = []
    done = threading.Event()

    def receive():
        while not done.is_set():
            try:
                got.append(rx.recv(65536))
            except socket.timeout:
                pass

    th = threading.Thread(target=receive, daemon=True)
    th.start()
    stats = tmp_path / "emu.json"
    try:
        p = subprocess.run([REDINS, "emulate", "short", "--to", f"127.0.0.1:{rx.getsockname()[1]}", "--duration",
                            str(duration), "--speed", "4", "--seed", "3", "--stats-json", str(stats)],
                           capture_output=True, text=True, timeout=300)
        th.join(0.5)  # the last datagrams are in the socket buffer already (loopback)
    finally:
        done.set()
        th.join(2.0)
        rx.close()
    assert p.returncode == 0, p.stderr
    frames = [f for d in got for f in _frames(d)]
    count = collections.Counter(pt for pt, _, _ in frames)
    # IMU: one ADC sample at the end of each 1/f period, t = k/f, k = 1 … f·T, one datagram
    # each (--batch 1); the aids: samples at t = 0, 1/r, …, T, i.e. r·T + 1 of them
    assert count[1] == round(f_imu * duration)
    assert len(got) == count[1]
    for pt, r in rates.items():
        assert count[pt] == math.floor(r * duration + 1e-9) + 1, (pt, count[pt])
    imu_t = sorted(t for pt, _, t in frames if pt == 1)
    assert imu_t == [round(k * 1e6 / f_imu) for k in range(1, round(f_imu * duration) + 1)]
    for pt in (1, *rates):  # per-type sequence numbers 0, 1, 2, … without a gap
        assert sorted(s for t, s, _ in frames if t == pt) == list(range(count[pt]))
    assert all(0 <= t <= duration * 1e6 for _, _, t in frames)
    st = json.loads(stats.read_text())
    assert st["datagrams"] == len(got) and st["frames"] == len(frames)
    assert st["lost"] == st["corrupted"] == st["duplicated"] == st["reordered"] == 0
    assert f"sent {len(got)} datagrams" in " ".join(p.stderr.split())
