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

from redins.core import earth
from redins.io.logio import write_sidecar

LAT, LON, ALT = 48.0, 17.0, 300.0
REDINS = str(Path(sys.executable).with_name("redins"))


def run_main(argv, capsys, monkeypatch):
    """Run ``redins ARGV`` in this process through the console entry point; returns
    (exit code, stdout, stderr)."""
    from redins.cli import app as cli
    from redins.io import logio

    getattr(logio, "INTERRUPTED_OUTPUTS", []).clear()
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
    from redins.nav import chain as chain_mod

    orig = chain_mod.NavChain.process
    calls = {"n": 0}

    def process(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return orig(self, *a, **k)

    monkeypatch.setattr(chain_mod.NavChain, "process", process)
    from redins.cli import nav as cli_nav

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


def _nav_interrupted(tmp_path, n: int):
    """`redins nav` on an n-row log, SIGINT once its temporary table exists: (rc, stderr,
    output path, whether the signal was sent while it still ran, seconds from the signal
    to the exit)."""
    d = tmp_path / f"n{n}"
    d.mkdir()
    log = static_log(d, n=n, name="long.parquet")
    out = d / "nav.parquet"
    out.write_bytes(b"old table")
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1] / "src")}
    proc = subprocess.Popen([REDINS, "nav", str(log), "--out", str(out), "--overwrite"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    while not list(d.glob(".nav.part*")) and time.monotonic() - t0 < 600 and proc.poll() is None:
        time.sleep(0.02)
    sent = proc.poll() is None
    assert not sent or list(d.glob(".nav.part*")), "nav ran 600 s without starting its table"
    ts = time.monotonic()
    if sent:
        proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    return proc.returncode, err, out, sent, time.monotonic() - ts


def test_sigint_in_a_real_process_keeps_the_previous_table(tmp_path):
    """The real signal, delivered while `redins nav` writes a long Parquet table. On a busy
    machine the run can finish between the test's look at the temporary file and the
    signal: such a run must have written the whole new table, and the test tries again
    on a log four times longer."""
    import pyarrow.parquet as pq

    for n in (400_000, 1_600_000, 3_200_000):
        rc, err, out, sent, after = _nav_interrupted(tmp_path, n)
        if rc != 0:
            break
        # a run that finished although signalled must have been at its very end: a nav that
        # runs on for seconds after SIGINT ignored it
        assert not sent or after < 10.0, f"nav ran on {after:.1f} s after SIGINT and exited 0"
        assert pq.read_metadata(out).num_rows == n, "a run that finished must leave the whole table"
        assert not list(out.parent.glob(".nav.part*"))
    else:
        pytest.skip("nav finished before the signal landed, at every log length tried")
    assert sent
    assert rc == 130, err
    assert "error: interrupted" in err and "Traceback" not in err, err
    assert out.read_bytes() == b"old table"
    assert not list(out.parent.glob(".nav.part*"))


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
    from redins.realtime.server import NavServer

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


# ---- no tracebacks: every command, bad values and bad paths -------------------------------
# {LOG}: a valid small static log; {OUT}: a fresh output path; {FILE}: an existing plain file
# (where a directory is needed); {MISSING}: a path that does not exist; {GARBAGE}: a file of
# random bytes named .toml; {DIR}: an empty directory.
BAD_CASES = {
    "nav": [
        "{MISSING}.csv -o {OUT}.csv", "{DIR} -o {OUT}.csv", "{LOG} -o {OUT}.txt", "{GARBAGE} -o {OUT}.csv",
        "{LOG} -o {OUT}.csv --geometry bogus", "{LOG} -o {OUT}.csv --gyro-geometry cone:x",
        "{LOG} -o {OUT}.csv --accel-geometry pyramid:alpha=abc", "{LOG} -o {OUT}.csv --geometry pyramid --alpha 200",
        "{LOG} -o {OUT}.csv --alpha nan --geometry pyramid", "{LOG} -o {OUT}.csv --beta abc",
        "{LOG} -o {OUT}.csv --mounting sideways", "{LOG} -o {OUT}.csv --lat 100", "{LOG} -o {OUT}.csv --lon 1000",
        "{LOG} -o {OUT}.csv --lat nan", "{LOG} -o {OUT}.csv --alt abc", "{LOG} -o {OUT}.csv --pitch 100",
        "{LOG} -o {OUT}.csv --aid bogus", "{LOG} -o {OUT}.csv --fusion bogus", "{LOG} -o {OUT}.csv --preset nosuch",
        "{LOG} -o {OUT}.csv --filter bogus", "{LOG} -o {OUT}.csv --sidecar {MISSING}.toml",
        "{LOG} -o {OUT}.csv --sidecar {GARBAGE}", "{LOG} -o {FILE}/x.csv",
    ],
    "simulate": [
        "nosuch -o {OUT}", "{GARBAGE} -o {OUT}", "short -o {FILE}", "short -o {OUT} --seed -1",
        "short -o {OUT} --seed abc", "short -o {OUT} --config bogus", "short -o {OUT} --preset nosuch",
        "short -o {OUT} --duration -5", "short -o {OUT} --duration 0", "short -o {OUT} --duration nan",
    ],
    "compare": [
        "nosuch -o {OUT}", "{GARBAGE} -o {OUT}", "short-outage -o {OUT} --runs 0", "short-outage -o {OUT} --runs -3",
        "short-outage -o {OUT} --configs bogus", "short-outage -o {OUT} --preset nosuch",
        "short-outage -o {OUT} --aiding nosuch", "short-outage -o {OUT} --jobs 0", "short-outage -o {OUT} --jobs -2",
        "short-outage -o {OUT} --first-seed -1", "short-outage -o {OUT} --duration -1",
        "short-outage -o {OUT} --series-dt 0", "short-outage -o {FILE}", "short-outage -o {OUT} --resume --overwrite",
    ],
    "report": ["{MISSING}", "{DIR}", "{FILE}"],
    "sweep": [
        "short-outage -o {OUT} --alphas x,y", "short-outage -o {OUT} --ns 0", "short-outage -o {OUT} --ns abc",
        "short-outage -o {OUT} --presets nosuch", "short-outage -o {OUT} --runs 0", "nosuch -o {OUT}",
    ],
    "compare-ref": [
        "{MISSING}.ulg", "{LOG} -o {OUT}", "{GARBAGE}", "{DIR}",
    ],
    "allan": [
        "{MISSING}.csv -o {OUT}", "{LOG} -o {OUT} --t-start 1e9", "{LOG} -o {OUT} --t-end -1",
        "{LOG} -o {OUT} --tau-min -1", "{LOG} -o {OUT} --tau-max 0", "{LOG} -o {OUT} --base nosuch --preset-out {OUT}.toml",
        "{LOG} -o {FILE}", "{GARBAGE} -o {OUT}",
    ],
    "calibrate": [
        "{MISSING}.csv -o {OUT}.toml", "{LOG} -o {OUT}.toml", "{LOG} -o {OUT}.toml --gauge bogus",
        "{LOG} -o {OUT}.toml --rotation-deg abc", "{LOG} -o {OUT}.toml --min-static -1",
        "{LOG} -o {OUT}.toml --still-rate 0", "{GARBAGE} -o {OUT}.toml",
    ],
    "serve": [
        "--lat 1 --lon 2 --listen bogus", "--lat 1 --lon 2 --listen 127.0.0.1:99999", "--lat 1 --lon 2 --nav bogus",
        "--lat 1 --lon 2 --mavlink udp:127.0.0.1:9 --mavlink-rate ATTITUD=5",
        "--lat 1 --lon 2 --mavlink udp:127.0.0.1:9 --mavlink-rate ATTITUDE",
        "--lat 1 --lon 2 --nmea udp:127.0.0.1:9 --nmea-rate GGA=x", "--lat 1 --lon 2 --nav udp:127.0.0.1:9 --nav-rate -1",
        "--lat 1 --lon 2 --mavlink udp:127.0.0.1:9 --system-id 999",
        "--lat 1 --lon 2 --mavlink udp:127.0.0.1:9 --component-id -1", "--lat 1 --lon 2 --geometry bogus",
        "--lat 100 --lon 2", "--lat 1 --lon 2 --preset nosuch", "--lat 1 --lon 2 --aid bogus",
        "--lat 1 --lon 2 --nice 50", "--lat 1 --lon 2 --realtime 0", "--lat 1 --lon 2 --cpu-latency-us -1",
        "--config {MISSING}.toml", "--config {GARBAGE}", "--lat 1 --lon 2 --stats-json {FILE}/s.json",
        "--lat 1 --lon 2 --exit-after -1", "--lat 1 --lon 2 --idle-exit -1",
    ],
    "emulate": [
        "nosuch", "short --to bogus --duration 1", "short --speed -1", "short --seed -1", "short --duration -1",
        "short --preset nosuch", "short --geometry bogus", "short --fault bad", "short --loss 2",
        "short --corrupt -1", "short --batch 0", "short --max-datagram 10", "short --restart-at -5",
        "short --write-config {FILE}/x.toml",
    ],
    "geometry show": [
        "bogus", "pyramid --alpha 200", "cone --n 0", "pyramid --sigma -1", "pyramid --pfa 2", "pyramid --pmd 0",
        "--sidecar {MISSING}.toml", "--sidecar {GARBAGE}",
    ],
    "geometry compare": ["bogus pyramid", "pyramid --pfa -1", "pyramid orthogonal --sigma 0"],
    "geometry optimize": [
        "--n 0", "--n 2", "--criterion bogus", "--family bogus", "--weights a,b", "--starts 0", "--pfa 5",
    ],
    "plot track": ["{MISSING}", "{DIR}", "{FILE}"],
}
CASES = [(cmd, args) for cmd, lst in BAD_CASES.items() for args in lst]


@pytest.fixture(scope="module")
def bad_inputs(tmp_path_factory):
    root = tmp_path_factory.mktemp("bad")
    log = static_log(root, n=400)
    (root / "file").write_text("a plain file\n")
    (root / "garbage.toml").write_bytes(np.random.default_rng(1).integers(0, 256, 300, dtype=np.uint8).tobytes())
    (root / "empty").mkdir()
    return {"LOG": str(log), "FILE": str(root / "file"), "MISSING": str(root / "missing"),
            "GARBAGE": str(root / "garbage.toml"), "DIR": str(root / "empty"), "root": root}


@pytest.mark.parametrize("cmd,args", CASES, ids=[f"{c}: {a}" for c, a in CASES])
def test_every_command_refuses_bad_input_in_one_line(cmd, args, bad_inputs, capsys, monkeypatch, tmp_path):
    subs = {**bad_inputs, "OUT": str(tmp_path / "out")}
    # a value wrongly accepted must not make the test serve or send for minutes: these
    # bounds come first, so a case's own value of the same option overrides them
    guard = {"serve": ["--exit-after", "3", "--quiet"], "emulate": ["--duration", "1", "--speed", "0",
                                                                    "--to", "127.0.0.1:9"]}.get(cmd, [])
    argv = cmd.split() + guard + [a.format(**subs) for a in args.split()]
    code, out, err = run_main(argv, capsys, monkeypatch)
    assert_one_line_error(code, err)


# ---- no silent nonsense -----------------------------------------------------------------
def test_a_time_gap_is_not_integrated_across(tmp_path, capsys, monkeypatch):
    """A 1 h hole in `t` of a resting block: the old chain integrated 3600 s in one step
    (lat −62°, pitch 60°); the chain restarts after it, says so, and stays at rest."""
    log = static_log(tmp_path, n=2000)
    df = pd.read_csv(log)
    df.loc[1000:, "t"] += 3600.0
    df.to_csv(log, index=False, float_format="%.17g")
    out = tmp_path / "nav.csv"
    code, _, err = run_main(["nav", log, "--out", out], capsys, monkeypatch)
    assert code == 0, err
    assert "time gap of 3600.01 s" in err and "not integrated across" in err
    nav = pd.read_csv(out)
    assert len(nav) == 1999  # the row after the gap is the new initial epoch
    assert np.abs(nav["lat"] - LAT).max() * 111_000 < 0.05 and np.abs(nav["pitch"]).max() < 1e-3
    assert nav["t"].iat[-1] == pytest.approx(df["t"].iat[-1])


def test_longitude_is_wrapped(tmp_path, capsys, monkeypatch):
    """Eastwards across the antimeridian: longitudes stay in [−180, 180)."""
    log = static_log(tmp_path, n=1000)
    write_sidecar(log, {"geometry": {"gyro": "orthogonal", "accel": "orthogonal", "mounting": "identity"},
                        "initial": {"lat": 0.0, "lon": 179.999, "alt": 0.0, "ve": 100.0}})
    out = tmp_path / "nav.csv"
    code, _, err = run_main(["nav", log, "--out", out, "--aid", "none"], capsys, monkeypatch)
    assert code == 0, err
    lon = pd.read_csv(out)["lon"].to_numpy()
    assert ((lon >= -180.0) & (lon < 180.0)).all()
    moved = 100.0 * 10.0 / 6378137.0 * 180.0 / math.pi  # 10 s at 100 m/s on the equator, deg
    assert lon[-1] == pytest.approx(179.999 + moved - 360.0, abs=2e-4)


def test_an_unknown_sidecar_table_is_refused(tmp_path, capsys, monkeypatch):
    log = static_log(tmp_path)
    sc = log.with_suffix(".toml")
    sc.write_text(sc.read_text().replace("[geometry]", "[geometri]"))
    code, _, err = run_main(["nav", log, "--out", tmp_path / "n.csv"], capsys, monkeypatch)
    assert_one_line_error(code, err, "[geometri]", "did you mean [geometry]")


def test_an_assumed_position_is_said(tmp_path, capsys, monkeypatch):
    """A PX4 log without GNSS: navigated at (0°, 0°) — and `redins nav` says so."""
    src = Path(__file__).resolve().parents[2] / "shared" / "data" / "px4-sample.ulg"
    if not src.exists():
        src = Path("/work/shared/data/px4-sample.ulg")
    if not src.exists():
        pytest.skip("the sample log shared/data/px4-sample.ulg is absent")
    from redins.nav.reallog import read_any

    real = read_any(src)
    if not str(real.meta.get("initial_position", "")).startswith("unknown"):
        pytest.skip("this sample log holds a position")
    out = tmp_path / "nav.csv"
    code, _, err = run_main(["nav", src, "--out", out], capsys, monkeypatch)
    assert code == 0, err
    assert "holds no position" in err and "assumed lat 0°, lon 0°" in err
    code, _, err = run_main(["nav", src, "--out", out, "--overwrite", "--lat", "48", "--lon", "17"], capsys,
                            monkeypatch)
    assert code == 0 and "assumed" not in err, err


def test_allan_never_writes_unsupported_figures(tmp_path, capsys, monkeypatch):
    """A 6.5 s static record: the old export wrote a bias instability of 0 °/h (±inf %) into
    the preset. Figures the record cannot support are n/a, null, and not in the preset."""
    import json
    import tomllib

    rng = np.random.default_rng(3)
    n, rate = 650, 100.0
    cols = {"t": np.arange(n + 1) / rate}
    for k in range(3):
        cols[f"gyro_{k + 1}"] = 1e-3 * rng.standard_normal(n + 1)
        cols[f"accel_{k + 1}"] = -9.8 * (k == 2) + 1e-2 * rng.standard_normal(n + 1)
    log = tmp_path / "short.csv"
    pd.DataFrame(cols).to_csv(log, index=False)
    pre = tmp_path / "p.toml"
    code, out, err = run_main(["allan", log, "-o", tmp_path / "a", "--preset-out", pre], capsys, monkeypatch)
    assert code == 0, err
    rows = json.loads((tmp_path / "a" / "short.allan.json").read_text())
    for r in rows:
        assert "bias_instability" in r["unsupported"], r
        key = "bias_instability_dph" if r["kind"] == "gyro" else "bias_instability_ug"
        assert r[key] is None
    assert "n/a" in out
    d = tomllib.loads(pre.read_text())
    base = tomllib.loads((Path(__import__("redins").__file__).parent / "presets" / "sensors" / "consumer.toml")
                         .read_text()) if (Path(__import__("redins").__file__).parent / "presets" / "sensors"
                                           / "consumer.toml").exists() else None
    for kind, key in (("gyro", "bias_instability_dph"), ("accel", "bias_instability_ug")):
        v = d[kind].get(key)
        assert v is None or (v > 0 and math.isfinite(v) and (base is None or v == base[kind].get(key)))
        assert "does not support" in d[kind]["source"]
    # the white noise of 10 s is supported: measured, ARW = σ·√dt (rad/s·√s → °/√h)
    arw = np.median([r["arw_dpsh"] for r in rows if r["kind"] == "gyro"])
    assert arw == pytest.approx(1e-3 / math.sqrt(rate) * 180 / math.pi * 60, rel=0.3)


def test_an_incomplete_campaign_is_flagged_in_the_report(tmp_path, capsys, monkeypatch):
    """A campaign directory with 2 of the 5 runs its manifest asks for: `redins report`
    renders the 2 and says, in the terminal, table1.md and index.html, that 3 are missing."""
    import json

    out = tmp_path / "c"
    code, _, err = run_main(["compare", "free-inertial", "--runs", "2", "--duration", "20", "--jobs", "1", "--out",
                             out, "--no-report"], capsys, monkeypatch)
    assert code == 0, err
    man = json.loads((out / "campaign.json").read_text())
    man["runs"] = 5
    (out / "campaign.json").write_text(json.dumps(man))
    code, stdout, err = run_main(["report", out], capsys, monkeypatch)
    assert code == 0, err
    for text in (stdout, (out / "table1.md").read_text(), (out / "index.html").read_text()):
        assert "INCOMPLETE CAMPAIGN: 2 of 5 runs present, 3 missing" in " ".join(text.split())


# ---- property: mutated logs through `redins nav` -------------------------------------------
_BASE = {}


def _base_log(root: Path) -> tuple[bytes, bytes]:
    """A small valid log (CSV bytes) and its sidecar (TOML bytes), made once."""
    if not _BASE:
        p = static_log(root, n=30, name="base.csv")
        _BASE["csv"], _BASE["toml"] = p.read_bytes(), p.with_suffix(".toml").read_bytes()
    return _BASE["csv"], _BASE["toml"]


try:
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as hst
except ImportError:  # pragma: no cover - hypothesis is a test dependency
    hst = None

if hst is not None:
    MUTATIONS = hst.sampled_from(["flip", "cut", "insert", "dup_line", "drop_line", "cell", "header", "column",
                                  "sidecar"])

    @hst.composite
    def mutated_log(draw):
        """The base log with one to three random mutations of its bytes, lines, cells,
        header, columns or sidecar."""
        kinds = draw(hst.lists(MUTATIONS, min_size=1, max_size=3))
        return kinds, draw(hst.integers(0, 2**32 - 1))

    def _mutate(csv: bytes, toml: bytes, kinds, seed):
        rng = np.random.default_rng(seed)
        lines = csv.split(b"\n")
        for k in kinds:
            body = b"\n".join(lines)
            if k == "flip" and body:
                b = bytearray(body)
                for _ in range(int(rng.integers(1, 6))):
                    j = int(rng.integers(0, len(b)))
                    b[j] = int(rng.integers(0, 256))
                lines = bytes(b).split(b"\n")
            elif k == "cut":
                lines = body[: int(rng.integers(0, len(body) + 1))].split(b"\n")
            elif k == "insert":
                j = int(rng.integers(0, len(body) + 1))
                lines = (body[:j] + rng.integers(0, 256, int(rng.integers(1, 40)), dtype=np.uint8).tobytes()
                         + body[j:]).split(b"\n")
            elif k in ("dup_line", "drop_line") and len(lines) > 2:
                j = int(rng.integers(1, len(lines)))
                lines = lines[:j] + ([lines[j]] * 2 if k == "dup_line" else []) + lines[j + 1:]
            elif k == "cell" and len(lines) > 2:
                j = int(rng.integers(1, len(lines) - 1))
                cells = lines[j].split(b",")
                c = int(rng.integers(0, len(cells)))
                cells[c] = [b"nan", b"inf", b"-inf", b"1e308", b"-1e308", b"", b"abc", b"0", b"1e9", b"-5"][
                    int(rng.integers(0, 10))]
                lines[j] = b",".join(cells)
            elif k == "header" and lines:
                cells = lines[0].split(b",")
                c = int(rng.integers(0, len(cells)))
                cells[c] = [b"t", b"gyro_9", b"accel_0", b"gnss_lat", b"baro_p", b"mag_x", b"x", b""][
                    int(rng.integers(0, 8))]
                lines[0] = b",".join(cells)
            elif k == "column" and lines:
                c = int(rng.integers(0, max(1, lines[0].count(b",") + 1)))
                lines = [b",".join(x for i, x in enumerate(ln.split(b",")) if i != c) for ln in lines]
            elif k == "sidecar":
                t = bytearray(toml)
                choice = int(rng.integers(0, 4))
                if choice == 0 and t:
                    t[int(rng.integers(0, len(t)))] = int(rng.integers(32, 127))
                elif choice == 1:
                    t = bytearray(toml.replace(b"orthogonal", b"pyramid", 1))
                elif choice == 2:
                    t = bytearray(toml.replace(b"lat = 48.0", b"lat = 1e9"))
                else:
                    t = bytearray(toml.replace(b"[initial]", b"[initial]\nroll = 1e300"))
                toml = bytes(t)
        return b"\n".join(lines), toml

    @settings(max_examples=1000, deadline=10_000, derandomize=True, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
    @given(case=mutated_log())
    def test_mutated_logs_through_nav_never_traceback(case, tmp_path, capsys, monkeypatch):
        """≥ 1000 mutated logs through the `redins nav` entry point: each ends in a navigation
        table (exit 0) or one line `error: ...` (exit 2) — never a traceback, never a hang
        (10 s deadline per log)."""
        kinds, seed = case
        csv, toml = _base_log(tmp_path)
        data, sc = _mutate(csv, toml, kinds, seed)
        d = tmp_path / f"m{seed}"
        d.mkdir(exist_ok=True)
        log = d / "log.csv"
        log.write_bytes(data)
        log.with_suffix(".toml").write_bytes(sc)
        code, _, err = run_main(["nav", log, "--out", d / "nav.csv", "--overwrite"], capsys, monkeypatch)
        if code == 0:
            assert (d / "nav.csv").exists() and "Traceback" not in err
        else:
            assert_one_line_error(code, err)


def test_damaged_dataflash_log_is_one_note_and_one_error(tmp_path, capfd, monkeypatch):
    """A .bin with every 97th byte damaged: pymavlink's per-record complaints (tens of
    thousands of lines before) become one note, then the one-line error."""
    src = Path("/work/shared/data/arduplane-test.bin")
    alt = Path(__file__).resolve().parents[2] / "shared" / "data" / "arduplane-test.bin"
    src = alt if alt.exists() else src
    if not src.exists():
        pytest.skip("the sample log shared/data/arduplane-test.bin is absent")
    b = bytearray(src.read_bytes())
    rng = np.random.default_rng(1)
    b[::97] = rng.integers(0, 256, len(b[::97]), dtype=np.uint8).tobytes()
    bad = tmp_path / "damaged.bin"
    bad.write_bytes(bytes(b))
    from redins.cli import app as cli

    monkeypatch.setattr(sys, "argv", ["redins", "nav", str(bad), "--out", str(tmp_path / "n.csv")])
    with pytest.raises(SystemExit) as ex:
        cli.main()
    out, err = capfd.readouterr()
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert ex.value.code == 2 and out == ""
    assert len(lines) <= 2 and lines[-1].startswith("error: ") and all(
        ln.startswith(("note:", "error:")) for ln in lines), err


def test_temporaries_of_a_killed_writer_are_removed(tmp_path, capsys, monkeypatch):
    """SIGKILL leaves the hidden temporary (never a truncated final file); the next run of
    the command removes it (its writer's pid is gone) and writes the output."""
    log = static_log(tmp_path, n=300)
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()  # a pid that no longer runs
    stale = tmp_path / f".nav.part{p.pid}.csv"
    stale.write_text("t,lat\n0,")
    code, _, err = run_main(["nav", log, "--out", tmp_path / "nav.csv"], capsys, monkeypatch)
    assert code == 0, err
    assert not stale.exists() and len(pd.read_csv(tmp_path / "nav.csv")) == 300
