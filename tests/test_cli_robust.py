"""Issue 22: outputs are atomic and never clobbered by surprise, and every user mistake
is one line ``error: ...`` with exit code 2 (never a traceback)."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from redins import earth
from redins.logio import write_sidecar

LAT, LON, ALT = 48.0, 17.0, 300.0
REDINS = str(Path(sys.executable).with_name("redins"))


def run_main(argv, capsys, monkeypatch):
    """Run ``redins ARGV`` in this process through the console entry point; returns
    (exit code, stdout, stderr)."""
    from redins import cli
    from redins.logio import INTERRUPTED_OUTPUTS

    INTERRUPTED_OUTPUTS.clear()
    monkeypatch.setattr(sys, "argv", ["redins", *map(str, argv)])
    code = 0
    try:
        cli.main()
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    out, err = capsys.readouterr()
    return code, out, err


def assert_one_line_error(code, err, *words):
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("note:")]
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err
    for w in words:
        assert w in lines[0], (w, lines[0])


def static_log(tmp_path: Path, n: int = 3000, rate: float = 100.0, name: str = "log.csv") -> Path:
    """A resting orthogonal IMU at (LAT, LON): exact Earth rate and gravity, with sidecar."""
    lat = math.radians(LAT)
    w = earth.earth_rate_ned(lat)  # level, heading 0: body = NED → FRD
    f = np.array([0.0, 0.0, -earth.gravity(lat, ALT)])
    t = np.arange(n + 1) / rate
    cols = {"t": t}
    for k in range(3):
        cols[f"gyro_{k + 1}"] = np.full(n + 1, w[k])
    for k in range(3):
        cols[f"accel_{k + 1}"] = np.full(n + 1, f[k])
    p = tmp_path / name
    df = pd.DataFrame(cols)
    if p.suffix == ".csv":
        df.to_csv(p, index=False, float_format="%.17g")
    else:
        df.to_parquet(p)
    write_sidecar(p, {"geometry": {"gyro": "orthogonal", "accel": "orthogonal", "mounting": "identity"},
                      "initial": {"lat": LAT, "lon": LON, "alt": ALT}})
    return p


# ---- outputs: never clobbered by surprise ----------------------------------------------
def test_nav_refuses_to_write_over_its_input(tmp_path, capsys, monkeypatch):
    log = static_log(tmp_path)
    before = log.read_bytes()
    code, _, err = run_main(["nav", log, "--out", log], capsys, monkeypatch)
    assert_one_line_error(code, err, "input")
    assert log.read_bytes() == before
    # the sidecar is an input too
    sc = log.with_suffix(".toml")
    before = sc.read_bytes()
    code, _, err = run_main(["nav", log, "--out", sc.with_suffix(".csv").with_name("x.csv"), "--overwrite"],
                            capsys, monkeypatch)
    assert code == 0, err
    code, _, err = run_main(["nav", log, "--out", tmp_path / "." / "log.csv", "--overwrite"], capsys, monkeypatch)
    assert_one_line_error(code, err, "input")
    assert sc.read_bytes() == before


def test_nav_and_simulate_need_overwrite_for_an_existing_output(tmp_path, capsys, monkeypatch):
    log = static_log(tmp_path)
    out = tmp_path / "nav.csv"
    out.write_text("precious\n")
    code, _, err = run_main(["nav", log, "--out", out], capsys, monkeypatch)
    assert_one_line_error(code, err, "exists", "--overwrite")
    assert out.read_text() == "precious\n"
    code, _, err = run_main(["nav", log, "--out", out, "--overwrite"], capsys, monkeypatch)
    assert code == 0, err
    nav = pd.read_csv(out)
    assert len(nav) == 3000 and np.abs(nav["lat"] - LAT).max() < 1e-6
    assert not list(tmp_path.glob(".*part*"))  # no temporary file left behind
    sim = tmp_path / "sim"
    sim.mkdir()
    (sim / "sensors.parquet").write_text("precious")
    code, _, err = run_main(["simulate", "short", "--out", sim, "--fast", "--duration", "2"], capsys, monkeypatch)
    assert_one_line_error(code, err, "sensors.parquet", "--overwrite")
    assert (sim / "sensors.parquet").read_text() == "precious"


def _interrupt_after_first_block(monkeypatch):
    """Ctrl-C arriving while the second navigation block is computed."""
    from redins.chain import chain as chain_mod

    orig = chain_mod.NavChain.process
    calls = {"n": 0}

    def process(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return orig(self, *a, **k)

    monkeypatch.setattr(chain_mod.NavChain, "process", process)
    from redins import cli_nav

    orig_run = cli_nav.run_nav
    monkeypatch.setattr(cli_nav, "run_nav", lambda *a, **k: orig_run(*a, **{**k, "block": 500}))


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_interrupted_nav_leaves_the_previous_output_intact_and_says_so(tmp_path, capsys, monkeypatch, fmt):
    log = static_log(tmp_path)
    out = tmp_path / f"nav.{fmt}"
    code, _, err = run_main(["nav", log, "--out", out], capsys, monkeypatch)
    assert code == 0, err
    before = out.read_bytes()
    _interrupt_after_first_block(monkeypatch)
    code, _, err = run_main(["nav", log, "--out", out, "--overwrite"], capsys, monkeypatch)
    assert code == 130
    assert err.strip().startswith("error: interrupted") and str(out) in err and "unchanged" in err, err
    assert out.read_bytes() == before
    assert not list(tmp_path.glob(".*part*"))


def test_interrupted_simulate_leaves_no_partial_files(tmp_path, capsys, monkeypatch):
    from redins.sim import run as sim_run

    out = tmp_path / "sim"
    code, _, err = run_main(["simulate", "short", "--out", out, "--fast", "--duration", "3", "--csv"], capsys,
                            monkeypatch)
    assert code == 0, err
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert {"truth.csv", "sensors.csv", "sensors.toml"} <= set(before)
    orig = sim_run.Simulator.blocks

    def blocks(self, *a, **k):
        for i, b in enumerate(orig(self, *a, **k)):
            if i == 1:
                raise KeyboardInterrupt
            yield b

    monkeypatch.setattr(sim_run.Simulator, "blocks", blocks)
    code, _, err = run_main(["simulate", "short", "--out", out, "--fast", "--duration", "130", "--csv",
                             "--overwrite", "--seed", "3"], capsys, monkeypatch)
    assert code == 130 and "interrupted" in err and "sensors.csv" in err, err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_sigint_in_a_real_process_keeps_the_previous_table(tmp_path):
    """The real signal, delivered while `redins nav` writes a long Parquet table."""
    log = static_log(tmp_path, n=400_000, name="long.parquet")
    out = tmp_path / "nav.parquet"
    out.write_bytes(b"old table")
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1] / "src")}
    proc = subprocess.Popen([REDINS, "nav", str(log), "--out", str(out), "--overwrite"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    while not list(tmp_path.glob(".nav.part*")) and time.monotonic() - t0 < 120 and proc.poll() is None:
        time.sleep(0.02)
    if proc.poll() is not None:
        pytest.skip("nav finished before it could be interrupted")
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "error: interrupted" in err and "Traceback" not in err, err
    assert out.read_bytes() == b"old table"
    assert not list(tmp_path.glob(".nav.part*"))


def test_serve_stats_json_is_checked_before_serving(tmp_path, capsys, monkeypatch):
    f = tmp_path / "a-file"
    f.write_text("x")
    code, _, err = run_main(["serve", "--lat", "1", "--lon", "2", "--exit-after", "0.1", "--stats-json",
                             f / "stats.json"], capsys, monkeypatch)
    assert_one_line_error(code, err, "not a directory")
    code, _, err = run_main(["serve", "--lat", "1", "--lon", "2", "--exit-after", "0.1", "--stats-json", f],
                            capsys, monkeypatch)
    assert_one_line_error(code, err, "exists")


def test_server_counters_survive_an_unwritable_stats_path(tmp_path, caplog):
    from redins.server import NavServer

    f = tmp_path / "a-file"
    f.write_text("x")
    snap = {"server": {"datagrams": 7}}
    with caplog.at_level("ERROR", logger="redins.serve"):
        NavServer._write_stats(f / "sub" / "stats.json", snap)  # must not raise
    assert '"datagrams": 7' in caplog.text


def test_emulate_write_config_into_a_missing_directory(tmp_path, capsys, monkeypatch):
    cfg = tmp_path / "new" / "dir" / "block.toml"
    code, _, err = run_main(["emulate", "short", "--write-config", cfg, "--duration", "1"], capsys, monkeypatch)
    assert code == 0, err
    import tomllib

    d = tomllib.loads(cfg.read_text())
    assert {"geometry", "initial"} <= set(d)
    code, _, err = run_main(["emulate", "short", "--write-config", cfg, "--duration", "1"], capsys, monkeypatch)
    assert_one_line_error(code, err, "exists")


def test_compare_workers_die_with_their_parent(tmp_path):
    """SIGKILL of `redins compare` (no chance to clean up): its workers must not linger."""
    out = tmp_path / "c"
    proc = subprocess.Popen([REDINS, "compare", "free-inertial", "--runs", "4", "--duration", "600", "--out",
                             str(out), "--jobs", "2", "--no-report"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)

    def children():
        r = subprocess.run(["ps", "-o", "pid=", "--ppid", str(proc.pid)], capture_output=True, text=True)
        return [int(x) for x in r.stdout.split()]

    t0 = time.monotonic()
    kids = []
    while time.monotonic() - t0 < 120 and proc.poll() is None:
        kids = children()
        if len(kids) >= 2:
            break
        time.sleep(0.2)
    if len(kids) < 2:
        proc.kill()
        pytest.skip("compare did not start two workers")
    time.sleep(1.0)  # the workers have run their initializer
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    t0 = time.monotonic()
    alive = kids
    while alive and time.monotonic() - t0 < 10:
        alive = [k for k in alive if Path(f"/proc/{k}").exists() and "Z" not in
                 Path(f"/proc/{k}/stat").read_text().split(")")[-1].split()[0]]
        time.sleep(0.1)
    for k in alive:
        os.kill(k, signal.SIGKILL)
    assert not alive, f"workers {alive} outlived their parent"
