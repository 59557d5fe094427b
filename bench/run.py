"""`make bench`: speed and memory benchmarks; results are written to BENCHMARKS.md.

Each benchmark reports the best of a few repeats (after a warm-up that compiles the
numba kernels) and the goal it is measured against. Run a subset with
``python bench/run.py NAME [NAME ...]``.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS: list[dict] = []
BENCHES = {}


def bench(fn):
    BENCHES[fn.__name__.removeprefix("bench_")] = fn
    return fn


def best_of(fn, repeats=3):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def record(name, value, unit, goal, ok, note=""):
    RESULTS.append(dict(name=name, value=value, unit=unit, goal=goal, ok=ok, note=note))
    print(f"{name}: {value:.4g} {unit}  (goal {goal}: {'met' if ok else 'NOT met'}) {note}", flush=True)


def _hour_log(tmp: Path, rate=100.0, hours=1.0):
    """A 4+4 pyramid log of a resting block with noise, written as Parquet (``sim.restlog``)."""
    from redins.sim.restlog import rest_log

    return rest_log(tmp / "hour.parquet", 3600.0 * hours, rate), int(round(rate * 3600 * hours))


def _warm(exe: str, log: Path) -> None:
    """``redins warm LOG``: the kernels `redins nav` calls on logs of this kind compiled
    ahead of time (what "from a warm cache" means for the start-up figures)."""
    subprocess.run([exe, "warm", str(log)], check=True, capture_output=True)


@bench
def bench_strapdown():
    """Strapdown kernel alone: 1 h at 100 Hz (360 000 epochs), one core."""
    from redins.nav.strapdown import Strapdown

    m = 360_000
    rng = np.random.default_rng(0)
    dth = rng.normal(0, 1e-3, (m, 3))
    dv = rng.normal(0, 1e-3, (m, 3))
    dv[:, 2] -= 0.098
    dt = np.full(m, 0.01)
    Strapdown(0.8, 0.8, 100, np.zeros(3), [1, 0, 0, 0]).run(dt[:10], dth[:10], dv[:10])

    def go():
        Strapdown(0.8, 0.8, 100, np.zeros(3), [1, 0, 0, 0]).run(dt, dth, dv)

    s = best_of(go, 5)
    rate = m / s / 1e6
    record("strapdown kernel, 1 h @ 100 Hz", rate, "M epochs/s", "≥ 5 M epochs/s", rate >= 5.0,
           f"({s * 1e3:.1f} ms per hour of data)")


@bench
def bench_nav_end_to_end():
    """`redins nav` in process: read Parquet, fuse 4+4, integrate, write Parquet."""
    from redins.cli.nav import run_nav

    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        path, m = _hour_log(tmp)
        out = tmp / "nav.parquet"
        plain = {"fdi": False}
        run_nav(path, out, nav_options=plain)  # warm-up: numba cache load
        run_nav(path, out)
        s = best_of(lambda: run_nav(path, out, nav_options=plain), 5)  # 0.2 s: disk jitter of ±20 %
        rate = m / s / 1e6
        record("redins nav end to end, 1 h @ 100 Hz (in process)", rate, "M epochs/s", "≥ 2 M epochs/s",
               rate >= 2.0, f"({s:.3f} s: read Parquet + LS fusion + strapdown + write Parquet; "
               "`--no-fdi`: the chain without fault management)")
        s = best_of(lambda: run_nav(path, out), 3)
        record("redins nav end to end with fault management (FDI on), 1 h @ 100 Hz", m / s / 1e6, "M epochs/s",
               "(context)", True, f"({s:.3f} s)")
        t0 = time.perf_counter()
        subprocess.run([str(Path(sys.executable).parent / "redins"), "nav", str(path), "--out", str(out), "--overwrite"],
                       check=True, capture_output=True)
        wall = time.perf_counter() - t0
        record("redins nav CLI wall time incl. interpreter start, 1 h @ 100 Hz", wall, "s", "(context)", True,
               "process start, imports and numba cache load included")


def _child_times(cmd: list[str]) -> tuple[float, float]:
    """(wall s, CPU s = user + system) of one run of ``cmd`` as a child process (its output
    discarded; a failure raises)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, ru = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    err = proc.stderr.read().decode(errors="replace")
    proc.stderr.close()
    if proc.returncode:
        raise RuntimeError(f"{' '.join(cmd)}: exit {proc.returncode}: {err[-500:]}")
    return wall, ru.ru_utime + ru.ru_stime


def paired_medians(a: list[str], b: list[str], runs: int = 5, warmup: int = 1) -> dict[str, float]:
    """Whole-process figures of two commands run in turn (A B A B ..., after ``warmup``
    uncounted pairs): the median wall and CPU seconds of each and the median of the
    pairwise wall ratios A/B (pairing keeps the ratio meaningful when the machine's speed
    drifts during the runs)."""
    for _ in range(warmup):
        _child_times(a), _child_times(b)
    ra, rb = [], []
    for _ in range(runs):
        ra.append(_child_times(a))
        rb.append(_child_times(b))
    med = lambda v: float(np.median(v))  # noqa: E731
    return {"a_wall": med([r[0] for r in ra]), "a_cpu": med([r[1] for r in ra]),
            "b_wall": med([r[0] for r in rb]), "b_cpu": med([r[1] for r in rb]),
            "ratio_wall": med([x[0] / y[0] for x, y in zip(ra, rb)]),
            "ratio_cpu": med([x[1] / y[1] for x, y in zip(ra, rb)])}


@contextlib.contextmanager
def _bytecode_as_installed():
    """Let the child processes write and read .pyc files, as an installed package and the
    site-packages of pyins do: PYTHONDONTWRITEBYTECODE (set in some environments, e.g. this
    bench's own) is unset for them and restored afterwards. A fairness fix of the
    measurement — with it set, every redins module is compiled from source on each start
    while pyins's come from .pyc — not a speed-up of redins."""
    saved = os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
    try:
        yield
    finally:
        if saved is not None:
            os.environ["PYTHONDONTWRITEBYTECODE"] = saved


@bench
def bench_nav_cli_vs_pyins():
    """`redins nav` as a user runs it (a fresh process: interpreter, imports, the kernels
    compiled ahead of time by `redins warm` on a log of this kind, read, fuse 4+4,
    integrate, FDI, write) against
    pyins's script for the same job (bench/pyins_nav.py) on the same 1 h @ 100 Hz log,
    run in turn; and the start-up alone: `redins nav` on a 1 s log of the same kind. Both
    children get the same treatment of bytecode (:func:`_bytecode_as_installed`)."""
    try:
        import pyins  # noqa: F401
    except ImportError:
        print("nav_cli_vs_pyins: pyins not installed (pip install python-ins): skipped", flush=True)
        return
    exe = str(Path(sys.executable).parent / "redins")
    with tempfile.TemporaryDirectory() as d, _bytecode_as_installed():
        tmp = Path(d)
        (tmp / "h").mkdir()
        (tmp / "s").mkdir()
        path, m = _hour_log(tmp / "h")
        short, _ = _hour_log(tmp / "s", hours=1.0 / 3600.0)
        _warm(exe, short)
        nav = [exe, "nav", str(path), "--out", str(tmp / "nav.parquet"), "--overwrite"]
        ref = [sys.executable, str(Path(__file__).parent / "pyins_nav.py"), str(path), str(tmp / "pyins.parquet")]
        res = paired_medians(nav, ref, runs=5)
        start = paired_medians([exe, "nav", str(short), "--out", str(tmp / "s.parquet"), "--overwrite"],
                               [sys.executable, "-c", "pass"], runs=5)
    speedup = 1.0 / res["ratio_wall"]
    record("redins nav CLI vs pyins's script, 1 h @ 100 Hz (whole process, medians of 5 pairs)", speedup, "×",
           "≥ 3×", speedup >= 3.0,
           f"(redins {res['a_wall']:.2f} s wall / {res['a_cpu']:.2f} s CPU, pyins {res['b_wall']:.2f} s wall / "
           f"{res['b_cpu']:.2f} s CPU; CPU ratio {1.0 / res['ratio_cpu']:.2f}×; both read and write .pyc, as "
           "installed packages do)")
    record("redins nav start-up: the CLI on a 1 s log (whole process, median of 5)", start["a_wall"], "s",
           "≤ 0.5 s", start["a_wall"] <= 0.5,
           f"({start['a_cpu']:.2f} s CPU; a bare interpreter {start['b_wall']:.3f} s)")


_KERNEL_FLOOR = "from redins.core.rotations import euler_to_quat; euler_to_quat(0.0, 0.0, 0.0)"
"""A process that imports numba and loads one compiled kernel from the warm cache: what any
command that runs a kernel pays before its own work (numba's import, and on the first cache
load numba's own registries, including scipy.linalg for its BLAS check)."""


@contextlib.contextmanager
def _env(**values):
    """Environment variables set for the child processes started inside the block."""
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@bench
def bench_nav_startup(runs: int = 7):
    """Start-up of `redins nav` from a warm cache: the whole CLI process on a 1 s log
    (100 epochs: reading, fusing and writing cost nothing) after `redins warm` on a log of
    that kind, against ``python -c "import numpy"`` run in turn, and a bare interpreter; then
    the same with the compiled module off (``REDINS_AOT=0``: numba's JIT from its cache)
    against the kernel floor (:data:`_KERNEL_FLOOR`). The children write and read .pyc files
    as an installed package does (PYTHONDONTWRITEBYTECODE unset for them)."""
    exe = str(Path(sys.executable).parent / "redins")
    with tempfile.TemporaryDirectory() as d, _bytecode_as_installed():
        short, _ = _hour_log(Path(d), hours=1.0 / 3600.0)
        _warm(exe, short)
        nav = [exe, "nav", str(short), "--out", str(Path(d) / "s.parquet"), "--overwrite"]
        load0 = os.getloadavg()[0]
        res = paired_medians(nav, [sys.executable, "-c", "import numpy"], runs=runs, warmup=2)
        with _env(REDINS_AOT="0"):
            jit = paired_medians(nav, [sys.executable, "-c", _KERNEL_FLOOR], runs=runs, warmup=1)
        bare = [_child_times([sys.executable, "-c", "pass"]) for _ in range(runs)]
        load1 = os.getloadavg()[0]
    bare_wall = float(np.median([b[0] for b in bare]))
    record(f"redins nav start-up from a warm cache: the CLI on a 1 s log (whole process, median of {runs})",
           res["a_wall"], "s", "≤ 0.5 s", res["a_wall"] <= 0.5,
           f"({res['a_cpu']:.2f} s CPU, after `redins warm`; a process importing numpy only "
           f"{res['b_wall']:.2f} s wall, nav / numpy {res['ratio_wall']:.2f}× (medians of {runs} pairs); with "
           f"numba's JIT instead (REDINS_AOT=0) {jit['a_wall']:.2f} s wall / {jit['a_cpu']:.2f} s CPU against the "
           f"kernel floor — numba imported, one cached kernel loaded — {jit['b_wall']:.2f} s; a bare interpreter "
           f"{bare_wall:.3f} s; load average {load0:.1f} → {load1:.1f})")


def _peak_rss_mb_of(code: str) -> tuple[float, float, float]:
    """Run ``code`` in a fresh interpreter; return (wall time it reports, peak RSS MB,
    process CPU time it reports (0 if none): on this shared machine the CPU time is the
    steadier figure)."""
    import json

    wrapper = (
        "import json, resource, time\n"
        f"{code}\n"
        # peak RSS: VmHWM of this process image (ru_maxrss also counts the pages of the
        # benchmark process this child was forked from, before its exec)
        "import re\n"
        "try:\n"
        "    _hwm = float(re.search(r'VmHWM:\\s*(\\d+)', open('/proc/self/status').read()).group(1)) / 1024\n"
        "except (OSError, AttributeError):\n"
        "    _hwm = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024\n"
        "print(json.dumps({'s': ELAPSED, 'cpu': globals().get('CPU', 0.0), 'rss': _hwm}))\n"
    )
    out = subprocess.run([sys.executable, "-c", wrapper], check=True, capture_output=True, text=True)
    res = json.loads(out.stdout.strip().splitlines()[-1])
    return res["s"], res["rss"], res["cpu"]


def _best_fresh(code: str, repeats: int = 3) -> tuple[float, float, float]:
    """:func:`_peak_rss_mb_of` in ``repeats`` fresh interpreters: the best wall time (with
    that run's CPU time) and the highest peak RSS of them."""
    runs = [_peak_rss_mb_of(code) for _ in range(repeats)]
    s, _, cpu = min(runs)
    return s, max(r[1] for r in runs), cpu


_SIM_CODE = """
from redins.core.magfield import TrackField
from redins.sim.run import Simulator
for b in Simulator('paper', seed=0, fast={fast}).blocks(60.0, until=5.0):
    pass  # warm-up: load the numba cache (the paper flight's planner and turbulence included)
TrackField._CACHE.clear()  # (and no WMM knots of the flight ahead)
_r0 = resource.getrusage(resource.RUSAGE_SELF)
t0 = time.perf_counter()
sim = Simulator('paper', seed=1, fast={fast})
n = 0
for b in sim.blocks({chunk}):
    n += len(b.log['t'])
ELAPSED = time.perf_counter() - t0
_r1 = resource.getrusage(resource.RUSAGE_SELF)
CPU = (_r1.ru_utime - _r0.ru_utime) + (_r1.ru_stime - _r0.ru_stime)
assert n == 5 * 3600 * 100 or n > 1_700_000, n
"""


@bench
def bench_simulate_paper_adc():
    """5 h `paper` flight, 4 + 4 modules at the 1 kHz ADC rate, plus magnetometer,
    barometer, GNSS, airspeed, averaged to 100 Hz epochs — streamed in memory."""
    s, rss, cpu = _best_fresh(_SIM_CODE.format(fast=False, chunk=60.0))
    record("simulate paper 5 h, ADC path (1 kHz, 4+4 modules + aiding), in memory", s, "s", "≤ 10 s",
           s <= 10.0, f"peak RSS {rss:.0f} MB (goal ≤ 1 GB): {'met' if rss <= 1024 else 'NOT met'}; "
           f"process CPU {cpu:.2f} s")


@bench
def bench_simulate_paper_fast():
    """Same flight, averaged fast path (100 Hz epochs directly)."""
    s, rss, cpu = _best_fresh(_SIM_CODE.format(fast=True, chunk=300.0))
    record("simulate paper 5 h, averaged fast path (100 Hz), in memory", s, "s", "≤ 1 s", s <= 1.0,
           f"peak RSS {rss:.0f} MB; process CPU {cpu:.2f} s (best of 3 fresh processes; the 2 cores: the "
           "truth, the two banks and the aiding sensors on threads of their own, pipelined)")


@bench
def bench_simulate_paper_fast_cached_truth():
    """Fast path with the flight's truth computed once (how a campaign runs: one flight,
    many seeds and configurations): the sensor models alone for 5 h."""
    from redins.sim.run import Simulator, TruthCache
    from redins.sim.trajectory import TrajectoryGenerator

    cache = TruthCache(TrajectoryGenerator("paper"))
    for _ in Simulator("paper", seed=0, fast=True, truth_generator=cache).blocks(300.0):
        pass  # fills the cache and loads the numba cache

    cpus = []

    def go():
        c0 = time.process_time()
        for _ in Simulator("paper", seed=1, fast=True, truth_generator=cache).blocks(300.0):
            pass
        cpus.append(time.process_time() - c0)

    s = best_of(go, 3)
    record("simulate paper 5 h, averaged fast path, truth cached (sensor models + aiding only)", s, "s",
           "≤ 1 s", s <= 1.0, f"the campaign figure: the truth of the flight is shared by all runs; "
           f"process CPU {min(cpus):.2f} s")


@bench
def bench_simulate_paper_files():
    """`redins simulate paper` writing truth, the sensor log and the raw ADC samples."""
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        subprocess.run([str(Path(sys.executable).parent / "redins"), "simulate", "paper", "--out", d],
                       check=True, capture_output=True)
        wall = time.perf_counter() - t0
        size = sum(p.stat().st_size for p in Path(d).iterdir()) / 1e6
    record("redins simulate paper (5 h) to Parquet incl. 18 M raw ADC rows, CLI wall time", wall, "s",
           "(context)", True, f"{size:.0f} MB written")


def _chain_inputs(sim, block_s):
    """The simulator's epochs as chain EpochBlocks (computed before timing)."""
    from redins.nav.chain import EpochBlock

    out, t_prev = [], 0.0
    ng, na = sim.h_gyro.shape[0], sim.h_accel.shape[0]
    for b in sim.blocks(block_s, with_adc=False):
        t = b.log["t"]
        dt = np.diff(np.concatenate([[t_prev], t]))
        t_prev = float(t[-1])
        g = np.column_stack([b.log[f"gyro_{k + 1}"] for k in range(ng)])
        a = np.column_stack([b.log[f"accel_{k + 1}"] for k in range(na)])
        aux = {k: v for k, v in b.log.items() if not k.startswith(("gyro_", "accel_"))}
        out.append(EpochBlock(t, dt, g, a, aux))
    return out


def _new_chain(sim):
    from redins.nav.chain import ChainConfig, NavChain, initial_from_degrees

    ini = sim.initial()
    init = initial_from_degrees(0.0, ini["lat"], ini["lon"], ini["alt"], [ini["vn"], ini["ve"], ini["vd"]],
                                ini["roll"], ini["pitch"], ini["heading"])
    return NavChain(sim.h_gyro, sim.h_accel, sim.mount, init, ChainConfig())


@bench
def bench_chain_paper_epochs():
    """The whole chain (4 + 4, 100 Hz, GNSS + baro + magnetometer, FDI on) over the 5 h
    `paper` flight from averaged module outputs, one core."""
    from redins.sim.run import Simulator

    sim = Simulator("paper", seed=3, fast=True)
    blocks = _chain_inputs(sim, 60.0)
    m = sum(len(b) for b in blocks)
    _new_chain(sim).process(blocks[0])  # warm-up: load the numba cache

    def go():
        ch = _new_chain(sim)
        for b in blocks:
            ch.process(b)

    s = best_of(go, 2)
    record("chain, 5 h paper from averaged module outputs (4+4, 100 Hz, GNSS+baro+mag, FDI)", s, "s",
           "≤ 3 s", s <= 3.0, f"{m} epochs, {s / m * 1e6:.2f} µs per epoch")


@bench
def bench_chain_paper_packets():
    """The same from 1 kHz sensor-bus packets: decode + decimate/average + chain. The
    simulation and the encoding are done chunk by chunk outside the timed part."""
    from redins.io import bus
    from redins.sim.run import Simulator

    sim = Simulator("paper", seed=4)
    # warm-up on a throw-away decoder and chain: the decode and packet-preprocessing kernels
    # are loaded (or, after a change of the sources, compiled) outside the timed part
    wsim = Simulator("paper", seed=5)
    wb = next(iter(wsim.blocks(1.0, with_adc=True)))
    wdata, _ = bus.encode_adc_chunk(wb.adc, 0)
    _new_chain(wsim).process_packets(bus.BusDecoder().feed(wdata).imu,
                                     {k: v for k, v in wb.log.items()
                                      if not k.startswith(("gyro_", "accel_", "temp_")) and k != "t"})
    ch = _new_chain(sim)
    dec = bus.BusDecoder()
    timed, n_pk, seq = 0.0, 0, 0
    for b in sim.blocks(60.0, with_adc=True):
        m = b.adc["t"].size
        data, seq = bus.encode_adc_chunk(b.adc, seq)
        aux = {k: v for k, v in b.log.items() if not k.startswith(("gyro_", "accel_", "temp_")) and k != "t"}
        t0 = time.perf_counter()
        out = dec.feed(data)
        ch.process_packets(out.imu, aux)
        timed += time.perf_counter() - t0
        n_pk += m
    record("chain, 5 h paper from 1 kHz sensor-bus packets (decode + preprocess + chain)", timed, "s",
           "≤ 10 s", timed <= 10.0, f"{n_pk} packets, {timed / n_pk * 1e9:.0f} ns per packet; "
           f"bus counters: {dec.stats.rejected} rejected, {dec.stats.gaps} gaps")


_CAMPAIGN_CODE = """
import os, shutil, tempfile
from redins.evaluation.campaign import load_campaign, run_campaign, shared_truth
from redins.evaluation.report import aggregate
spec = load_campaign('paper-outage', runs={runs}, configs=['orthogonal', 'pyramid'])
# warm-up: load every numba kernel of the simulator and the chain (1 s of flight)
w = tempfile.mkdtemp()
run_campaign(load_campaign(spec, duration=30.0), w, runs=1, jobs=1)
shutil.rmtree(w)
out = tempfile.mkdtemp()
t0 = time.perf_counter()
r0 = resource.getrusage(resource.RUSAGE_SELF)
res = run_campaign(spec, out, runs={runs}, jobs=os.cpu_count())
ELAPSED = time.perf_counter() - t0
r1, rc = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
agg = aggregate(out)
T = {{k: sum(t.get(k, 0.0) for t in agg.timing) for k in ('sim', 'chain', 'eval', 'total', 'cpu_sim', 'cpu_chain',
                                                         'cpu_eval', 'cpu_total')}}
T['cpu_workers'] = rc.ru_utime + rc.ru_stime
T['cpu_parent'] = (r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime)
T['truth'] = max([t.get('truth', 0.0) for t in agg.timing] + [agg.manifest.get('truth_s', 0.0)])
print('STAGES', json.dumps(T))
shutil.rmtree(out)
"""


@bench
def bench_campaign_paper():
    """The paper-size campaign: 2 configurations (orthogonal, pyramid) × 100 runs × 5 h,
    the `paper-outage` aiding scenario (the default of `redins compare`), statistically
    equivalent sensors (Simulator fast path), 100 Hz navigation with the aided filter,
    runs on every local core; the truth is generated once and shared. Wall time of the
    campaign (without the report), with the split of the CPU time by stage."""
    import json

    runs = 100
    wrapper = ("import json, resource, time\n" + _CAMPAIGN_CODE.format(runs=runs) +
               "print(json.dumps({'s': ELAPSED, 'rss': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,"
               " 'rss_children': resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024}))\n")
    out = subprocess.run([sys.executable, "-c", wrapper], check=True, capture_output=True, text=True)
    lines = out.stdout.strip().splitlines()
    res = json.loads(lines[-1])
    st = json.loads(next(ln for ln in lines if ln.startswith("STAGES")).split(" ", 1)[1])
    cpu = st["cpu_sim"] + st["cpu_chain"] + st["cpu_eval"]
    busy = (st["cpu_workers"] + st["cpu_parent"]) / res["s"]
    note = (f"{runs} runs × 2 configurations × 5 h on {os.cpu_count()} cores; process CPU by stage summed over "
            f"the runs: simulation {st['cpu_sim']:.0f} s ({100 * st['cpu_sim'] / cpu:.0f} %), chain "
            f"{st['cpu_chain']:.0f} s ({100 * st['cpu_chain'] / cpu:.0f} %), evaluation {st['cpu_eval']:.0f} s "
            f"({100 * st['cpu_eval'] / cpu:.0f} %), truth {st['truth']:.1f} s once; {st['cpu_total'] / runs:.2f} s "
            f"CPU per run (both configurations; wall per run in a worker {st['total'] / runs:.2f} s); workers "
            f"{st['cpu_workers']:.0f} s + parent {st['cpu_parent']:.0f} s CPU = {busy:.2f} cores busy on average "
            f"(the rest: other load on the shared machine); peak RSS parent {res['rss']:.0f} MB, worker "
            f"{res['rss_children']:.0f} MB")
    record("campaign paper-size: 2 configs × 100 runs × 5 h, fast sensors, 100 Hz aided filter", res["s"], "s",
           "≤ 60 s", res["s"] <= 60.0, note)


def _loadavg() -> float:
    try:
        return float(Path("/proc/loadavg").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return math.nan


@bench
def bench_campaign_runs_per_minute():
    """Runs per minute of the default campaign `paper-outage` (both configurations, 5 h
    each) on every local core, kernels warm, as `redins compare` runs it — what
    `--target-ci` spends its time on. The 1-minute load average before and after says how
    busy the shared machine was."""
    import json

    runs = int(os.environ.get("REDINS_BENCH_RPM_RUNS", "12"))
    code = ("import json, os, tempfile, time\n"
            "from redins.evaluation.campaign import load_campaign, run_campaign, run_seed\n"
            "spec = load_campaign('paper-outage')\n"
            "run_seed(load_campaign(spec, duration=30.0).model_dump_json(), 0, spec.configs)\n"
            "d = tempfile.mkdtemp()\n"
            "c0 = os.times()\n"
            f"res = run_campaign(spec, d, runs={runs})\n"
            "c1 = os.times()\n"
            "cpu = (c1.user + c1.system + c1.children_user + c1.children_system) - "
            "(c0.user + c0.system + c0.children_user + c0.children_system)\n"
            "print('RPM', json.dumps({'s': res.wall_s, 'cpu': cpu}))\n")
    l0 = _loadavg()
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True,
                         env=dict(os.environ, PYTHONPATH=str(ROOT / "src")))
    l1 = _loadavg()
    res = json.loads(next(ln for ln in out.stdout.splitlines() if ln.startswith("RPM")).split(" ", 1)[1])
    rpm = 60.0 * runs / res["s"]
    record("campaign paper-outage: runs per minute", rpm, "runs/min", "(context)", True,
           f"{runs} runs × 2 configurations × 5 h in {res['s']:.1f} s on {os.cpu_count()} cores, "
           f"{res['cpu'] / runs:.2f} CPU-s per run; load average {l0:.1f} before, {l1:.1f} after (the machine "
           f"is shared: other engineers' jobs take cores)")


@bench
def bench_campaign_blas_threads():
    """One `paper-outage` run (both configurations, 5 h) in one process, kernels warm,
    alternately with OpenBLAS's default thread count (``campaign._run_seed``, what every
    run did before 24 Dec) and with BLAS held to one thread (``campaign.run_seed``): the
    process CPU time of each, 3 pairs, medians."""
    import json

    code = ("import json, time\n"
            "from redins.evaluation import campaign as c\n"
            "spec = c.load_campaign('paper-outage')\n"
            "c.run_seed(c.load_campaign(spec, duration=30.0).model_dump_json(), 0, spec.configs)\n"
            "js = spec.model_dump_json()\n"
            "res = {'default': [], 'one': []}\n"
            "for r in range(3):\n"
            "    for key, fn in (('default', c._run_seed), ('one', c.run_seed)):\n"
            "        t = time.process_time(); fn(js, r, spec.configs); res[key].append(time.process_time() - t)\n"
            "print('BLAS', json.dumps(res))\n")
    l0 = _loadavg()
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True,
                         env=dict(os.environ, PYTHONPATH=str(ROOT / "src")))
    l1 = _loadavg()
    res = json.loads(next(ln for ln in out.stdout.splitlines() if ln.startswith("BLAS")).split(" ", 1)[1])
    d, one = float(np.median(res["default"])), float(np.median(res["one"]))
    record("campaign run: CPU with one BLAS thread / with OpenBLAS's default threads", one / d, "×",
           "< 1", one < d,
           f"paper-outage, one run of both configurations, median of 3 pairs: {one:.2f} CPU-s with one "
           f"thread, {d:.2f} CPU-s with the default ({os.cpu_count()} cores); load average {l0:.1f} before, "
           f"{l1:.1f} after")


@bench
def bench_make_run():
    """`make run` from a fresh clone of the committed HEAD: creating .venv, installing,
    compiling the kernels, and `redins compare --target-ci 0.10` to the end; the wall time,
    the runs it needed and the half-widths it reached."""
    import re
    import shutil

    tmp = Path(tempfile.mkdtemp(prefix="redins-makerun-"))
    try:
        subprocess.run(["git", "clone", "-q", str(ROOT), str(tmp / "c")], check=True)
        l0 = _loadavg()
        t0 = time.perf_counter()
        # a wide console keeps each checkpoint on one line; the parser also joins wrapped ones (re.S)
        p = subprocess.run(["make", "run"], cwd=tmp / "c", capture_output=True, text=True,
                           env={**os.environ, "COLUMNS": "400"})
        wall = time.perf_counter() - t0
        l1 = _loadavg()
        if p.returncode != 0:
            raise RuntimeError(p.stderr[-2000:])
        cps = [(n, " ".join(h.split())) for n, h in
               re.findall(r"^(\d+) runs: half-widths (.*?) →", p.stdout, re.M | re.S)]
        last = cps[-1] if cps else ("?", "?")
        record("make run from a fresh clone (install + compile + compare --target-ci 0.10)", wall, "s",
               "≈ 300 s", wall <= 330.0,
               f"{last[0]} runs; headline half-widths {last[1]}; checkpoints "
               f"{', '.join(c[0] for c in cps)}; load average {l0:.1f} before, {l1:.1f} after")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


_RUN_KERNELS_CODE = """
import cProfile, json, os, pstats, sys, time
from numba.core.registry import CPUDispatcher
from redins.evaluation.campaign import load_campaign, run_seed, shared_truth
configs = ['orthogonal', 'pyramid']
spec = load_campaign('paper-outage', runs=1, configs=configs)
run_seed(load_campaign(spec, duration=30.0).model_dump_json(), 0, configs)  # load the kernels
shared_truth(spec)  # once, as in a campaign (the warm-up's shorter flight replaced it)
sj = spec.model_dump_json()
cpu = []
for i in range(2):
    c0 = time.process_time()
    run_seed(sj, i, configs)
    cpu.append(time.process_time() - c0)
pr = cProfile.Profile()
pr.enable()
run_seed(sj, 2, configs)
pr.disable()
by_file = {os.path.realpath(getattr(m, '__file__', '') or ''): m for m in list(sys.modules.values())
           if getattr(m, '__name__', '').startswith('redins')}
kern = {}
for (fn, _line, name), (_cc, _nc, tt, _ct, _callers) in pstats.Stats(pr).stats.items():
    mod = by_file.get(os.path.realpath(fn))
    if mod is None or not isinstance(getattr(mod, name, None), CPUDispatcher):
        continue
    key = mod.__name__ + '.' + name
    kern[key] = kern.get(key, 0.0) + tt
print('KERNELS', json.dumps({'cpu': min(cpu), 'kernels': kern}))
"""


@bench
def bench_campaign_run_kernels():
    """Where one run of the paper-size campaign (5 h, both configurations) spends its CPU:
    the process CPU of a run (best of 2), and the part of it inside numba-compiled
    kernels (cProfile's own time of every compiled function of redins, one more run).
    The 60 s goal leaves 60 s × 2 cores / 100 runs = 1.2 CPU-s per run, so the kernels
    alone, with no interpreter between them, are measured against that budget."""
    import json

    out = subprocess.run([sys.executable, "-c", _RUN_KERNELS_CODE], check=True, capture_output=True,
                         text=True)
    res = json.loads(next(ln for ln in out.stdout.splitlines() if ln.startswith("KERNELS")).split(" ", 1)[1])
    kern = res["kernels"]
    total = sum(kern.values())
    budget = 60.0 * (os.cpu_count() or 1) / 100
    top = sorted(kern.items(), key=lambda kv: -kv[1])[:8]
    parts = ", ".join(f"{k.removeprefix('redins.')} {v:.2f}" for k, v in top)
    note = (f"CPU of one 5 h run (orthogonal + pyramid, `paper-outage`, best of 2 unprofiled runs): "
            f"{res['cpu']:.2f} s; in a third run, under cProfile, {total:.2f} s were spent inside {len(kern)} "
            f"compiled kernels (≈ {100 * total / res['cpu']:.0f} % of an unprofiled run; the rest is the "
            f"interpreter between them); budget per run for the 60 s campaign on {os.cpu_count()} cores: "
            f"{budget:.2f} s. Largest kernels, s: {parts}")
    record("campaign run: CPU in compiled kernels per 5 h run (both configurations)", total, "s",
           f"≤ {budget:.2f} s (the 60 s campaign's CPU per run)", total <= budget, note)


def _kernel_stamp_ns(anc) -> int:
    """The SO_TIMESTAMPNS receive time stamp (CLOCK_REALTIME ns) in a recvmsg's ancillary
    data, read as the server reads its own; 0 when there is none."""
    import socket

    from redins.realtime.server import _TIMESPEC

    kts = 0
    for lvl, _typ, data in anc:
        if lvl == socket.SOL_SOCKET and len(data) >= 16:
            sec, nsec = _TIMESPEC.unpack_from(data)
            kts = sec * 1_000_000_000 + nsec
    return kts


def _serve_session(batch: int, cpu_s: float, speeds: list[float], stage_s: float = 4.0, warm_s: float = 3.0,
                   server: dict | None = None, auth_key: bytes | None = None):
    """One `redins serve` subprocess on loopback fed by an in-process sender of pre-built
    datagrams (the `short` flight through the emulator, ``batch`` IMU packets per
    datagram); ``server``: extra [server] keys. Returns (CPU % of one core and latencies
    at real time, the highest speed-up stage without loss, notes, the server's final
    counters with ``idle_poll_pct`` added: the share of all CPUs' time spent polling in
    the idle loop during the real-time part)."""
    import json
    import signal
    import socket
    import struct
    import threading

    import tomli_w

    from redins.realtime.emulator import SensorUnitEmulator

    need = warm_s + cpu_s + stage_s * sum(speeds) + 10.0
    emu = SensorUnitEmulator("short", seed=5, until=min(600.0, need), speed=0, batch=batch, auth_key=auth_key)
    dgs = list(emu.datagrams())
    due = np.array([t for t, _ in dgs])
    nfr = np.array([_frames_in(d) for _, d in dgs])
    hz = os.sysconf("SC_CLK_TCK")

    def sock_at():
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        return s, s.getsockname()[1]

    nav_s, nav_port = sock_at()
    nav_s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    sinks = [sock_at() for _ in range(2)]
    probe, listen_port = sock_at()
    probe.close()
    rx: list[tuple[int, int, int, int, int]] = []  # (recv ns, t_us, packets_ok, gaps, rejected)
    stop = threading.Event()

    # the arrival of each binary packet: the kernel's receive time stamp of the socket
    # (CLOCK_REALTIME, SO_TIMESTAMPNS) — when the server's output reached the receiver —
    # and, for context, when this thread got it (adds the thread's own wake-up)
    from redins.realtime.server import _SO_TIMESTAMPNS  # (the server's own time stamps)

    if _SO_TIMESTAMPNS is not None:
        try:
            nav_s.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
        except OSError:
            pass  # no stamps: the receiving thread's time is used (below)
    rx_kernel: list[int] = []  # realtime ns per rx entry (0: no time stamp)

    def receive():
        nav_s.settimeout(0.2)
        while not stop.is_set():
            try:
                b, anc, _fl, _ad = nav_s.recvmsg(2048, socket.CMSG_SPACE(16))
            except socket.timeout:
                continue
            now = time.monotonic_ns()
            kts = _kernel_stamp_ns(anc)
            if len(b) == 204:
                h = struct.unpack_from("<8I", b, 168)
                rx_kernel.append(kts)
                rx.append((now, struct.unpack_from("<Q", b, 10)[0], h[0], h[1], h[2] + h[3] + h[4]))

    with tempfile.TemporaryDirectory() as d:
        cfg = emu.server_config()
        cfg["server"] = {**cfg.get("server", {}), "listen": f"127.0.0.1:{listen_port}", **(server or {})}
        cfg["outputs"] = [{"kind": "nav", "to": f"udp:127.0.0.1:{nav_port}", "rate_hz": 50.0},
                          {"kind": "mavlink", "to": f"udp:127.0.0.1:{sinks[0][1]}"},
                          {"kind": "nmea", "to": f"udp:127.0.0.1:{sinks[1][1]}"}]
        path = Path(d) / "serve.toml"
        path.write_bytes(tomli_w.dumps(cfg).encode())
        stats_path = Path(d) / "stats.json"
        err_path = Path(d) / "serve.err"
        proc = subprocess.Popen([str(Path(sys.executable).parent / "redins"), "serve", "-c", str(path), "--quiet",
                                 "--idle-exit", "3", "--stats-json", str(stats_path)],
                                stdout=subprocess.DEVNULL, stderr=open(err_path, "wb"))
        th = threading.Thread(target=receive, daemon=True)
        th.start()
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        tx.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 22)
        dest = ("127.0.0.1", listen_port)
        sent_ns = np.zeros(len(dgs), dtype=np.int64)
        sent_wall = np.zeros(len(dgs), dtype=np.int64)  # realtime ns, after the sendto

        def cpu_ticks():
            f = Path(f"/proc/{proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
            return int(f[11]) + int(f[12])  # utime + stime of the server process

        def send(i0, i1, speed):
            t0 = time.perf_counter()
            base = due[i0]
            for i in range(i0, i1):
                dl = t0 + (due[i] - base) / speed - time.perf_counter()
                if dl > 0:
                    time.sleep(dl)
                tx.sendto(dgs[i][1], dest)
                sent_ns[i] = time.monotonic_ns()
                sent_wall[i] = time.time_ns()
            return time.perf_counter() - t0

        best, notes = 0.0, []
        try:
            # interpreter start, imports, the warm-up that loads (or compiles: after an edit of a
            # kernel, minutes) the numba kernels: wait for the server's "listening" line
            t_wait = time.monotonic() + 600.0
            while b"serve: listening on" not in err_path.read_bytes():
                if proc.poll() is not None or time.monotonic() > t_wait:
                    raise RuntimeError("the server did not start: " + err_path.read_text(errors="replace")[-2000:])
                time.sleep(0.1)
            time.sleep(0.5)
            i_w = int(np.searchsorted(due, due[0] + warm_s))
            send(0, i_w, 1.0)
            i_c = int(np.searchsorted(due, due[0] + warm_s + cpu_s))
            c0, w0, p0 = cpu_ticks(), time.perf_counter(), _idle_poll_us()
            send(i_w, i_c, 1.0)
            w1 = time.perf_counter()
            cpu = 100.0 * (cpu_ticks() - c0) / hz / (w1 - w0)
            p1 = _idle_poll_us()
            # share of all CPUs' time spent polling in the idle loop (cpu_latency_us = 0)
            poll = math.nan if p0 is None or p1 is None else 100.0 * (p1 - p0) * 1e-6 / ((w1 - w0) * os.cpu_count())
            time.sleep(0.5)
            # latency: the datagram completing an epoch sent → its binary packet received
            sent_by_t = {int(round(due[i] * 1e6)): sent_ns[i] for i in range(i_w, i_c)}
            lat_thread = np.array([(r[0] - sent_by_t[r[1]]) * 1e-6 for r in list(rx) if r[1] in sent_by_t])
            wall_by_t = {int(round(due[i] * 1e6)): sent_wall[i] for i in range(i_w, i_c)}
            lat_kernel = np.array([(k - wall_by_t[r[1]]) * 1e-6 for r, k in zip(list(rx), list(rx_kernel))
                                   if r[1] in wall_by_t and k > 0])
            if lat_kernel.size < lat_thread.size:  # no time stamps on this platform
                lat_kernel = lat_thread
            lat = (lat_kernel, lat_thread)
            n_pk = int(nfr[i_w:i_c].sum())
            i0 = i_c
            for sp in speeds:
                i1 = int(np.searchsorted(due, due[i0] + stage_s * sp))
                if i1 >= len(dgs):
                    break
                h0 = rx[-1]
                wall = send(i0, i1, float(sp))
                time.sleep(1.0)
                h1 = rx[-1]
                frames = int(nfr[i0:i1].sum())
                rate = frames / wall
                lost = (h1[3] - h0[3]) + (h1[4] - h0[4])
                kept_up = (h1[1] * 1e-6) >= due[i1 - 1] - 0.05 and (h1[2] - h0[2]) >= frames - 1
                ok = lost == 0 and kept_up
                notes.append(f"{sp:g}×: {rate:.0f} pk/s {'ok' if ok else f'lost {lost}' if lost else 'lagging'}")
                if not ok:
                    break
                best = max(best, rate)
                i0 = i1
        finally:
            stop.set()
            th.join(2.0)
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            tx.close()
            nav_s.close()
            for s_, _ in sinks:
                s_.close()
        st = json.loads(stats_path.read_text()) if stats_path.exists() else {}
    st["idle_poll_pct"] = poll
    return cpu, lat, n_pk, best, notes, st


def _idle_poll_us() -> int | None:
    """Time all CPUs have spent in the cpuidle POLL state (µs, Linux sysfs), or None."""
    tot, seen = 0, False
    for f in Path("/sys/devices/system/cpu").glob("cpu[0-9]*/cpuidle/state0"):
        try:
            if (f / "name").read_text().strip() == "POLL":
                tot += int((f / "time").read_text())
                seen = True
        except (OSError, ValueError):
            pass
    return tot if seen else None


def _host_touch_kernel():
    from numba import njit

    @njit(cache=False)
    def touch(a):
        # one load per 64-byte cache line
        s = 0.0
        for i in range(0, a.shape[0], 8):
            s += a[i]
        return s

    return touch


def _host_wake(seconds: float = 3.0) -> dict:
    """What this host does to a process that sleeps ~1 ms at a time, as the server does at
    1 kHz input: (1) the wake-up latency of a reader blocked in ``select`` on a UDP socket,
    from the kernel's receive time stamp of the datagram (SO_TIMESTAMPNS) to the reader
    running again, with a sender process writing one datagram per millisecond; (2) the time
    of one pass over 512 kB (a compiled load per cache line) right after ``time.sleep(0.9
    ms)`` and right after a 0.9 ms busy-wait (the vCPU kept running): on a shared VM host an
    idle vCPU's core is given to others, and it comes back with cold caches. Returns ms
    figures."""
    import select
    import socket

    from redins.realtime.server import _SO_TIMESTAMPNS

    out = {}
    if _SO_TIMESTAMPNS is not None:
        rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        rx.bind(("127.0.0.1", 0))
        rx.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
        port = rx.getsockname()[1]
        code = (f"import socket, time\ns = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)\n"
                f"t = time.perf_counter(); end = t + {seconds}\n"
                f"while t < end:\n    s.sendto(b'x' * 64, ('127.0.0.1', {port}))\n"
                f"    t += 0.001\n    d = t - time.perf_counter()\n    d > 0 and time.sleep(d)\n"
                f"s.sendto(b'end', ('127.0.0.1', {port}))\n")
        child = subprocess.Popen([sys.executable, "-c", code])
        lat = []
        try:
            while True:
                r, _, _ = select.select([rx], [], [], 5.0)
                if not r:
                    break
                data, anc, _, _ = rx.recvmsg(128, 64)
                now = time.time_ns()
                if data == b"end":
                    break
                kts = _kernel_stamp_ns(anc)
                if kts:
                    lat.append((now - kts) / 1e6)
        finally:
            child.wait(timeout=30)
            rx.close()
        if lat:
            out["wake_p50"], out["wake_p99"] = np.percentile(lat[len(lat) // 10:], [50, 99])
            out["wake_n"] = len(lat)
    touch = _host_touch_kernel()
    a = np.linspace(0.0, 1.0, 65536)  # 512 kB: 8192 cache lines, well inside the 2 MB L2
    touch(a)
    times = {"sleep": [], "spin": []}
    for rnd in range(int(seconds * 1000 / 200)):
        for mode in ("sleep", "spin"):
            for _ in range(100):
                if mode == "sleep":
                    time.sleep(0.0009)
                else:
                    te = time.perf_counter() + 0.0009
                    while time.perf_counter() < te:
                        pass
                t0 = time.perf_counter_ns()
                touch(a)
                times[mode].append((time.perf_counter_ns() - t0) / 1e6)
    for mode, v in times.items():
        out[f"{mode}_p50"], out[f"{mode}_p99"] = np.percentile(v, [50, 99])
    return out


def _record_host(h: dict, when: str) -> None:
    """The host figures of :func:`_host_wake` as context records (no goal of their own)."""
    if "wake_p99" in h:
        record(f"host: wake-up of a UDP reader blocked in select, 1 datagram/ms ({when}) (p99)", h["wake_p99"],
               "ms", "context for the server's p99 (no goal)", True,
               f"p50 {h['wake_p50']:.3f} ms over {h['wake_n']} datagrams: from the kernel's receive time stamp "
               f"(SO_TIMESTAMPNS) to the reader running again. Outside the server's control: a shared VM host "
               f"decides when an idle vCPU runs again.")
    record(f"host: one pass over 512 kB after a 0.9 ms sleep vs after a 0.9 ms busy-wait ({when}) (p50 ratio)",
           h["sleep_p50"] / h["spin_p50"], "×", "context for the server's p99 (no goal)", True,
           f"after sleep p50 {h['sleep_p50'] * 1e3:.1f} / p99 {h['sleep_p99'] * 1e3:.1f} µs; after busy-wait p50 "
           f"{h['spin_p50'] * 1e3:.1f} / p99 {h['spin_p99'] * 1e3:.1f} µs (8192 cache lines, one compiled load each). "
           f"A ratio above 1 is the cost of caches emptied while the vCPU idled: the server sleeps between "
           f"1 kHz datagrams, so its path from a closing datagram to the output (interpreter included) pays it "
           f"for every line it touches.")


@bench
def bench_host():
    """The host's wake-up latency and cold-cache penalty (:func:`_host_wake`)."""
    _record_host(_host_wake(), "alone")


@bench
def bench_server():
    """`redins serve` on loopback (a subprocess), fed by an in-process sender of pre-built
    sensor-bus datagrams (the `short` flight through the emulator). Measured at real time
    (1 kHz ADC; outputs: binary 50 Hz, MAVLink defaults — ATTITUDE, ATTITUDE_QUATERNION,
    HIGHRES_IMU 50 Hz —, NMEA 10 Hz): CPU of the server process (/proc) and the latency
    from sending the datagram that completes an epoch to the arrival of its binary packet
    (the kernel's receive time stamp at the receiving socket; the receiving thread's own
    time is reported beside it);
    then the highest speed-up at which every packet still arrives (health counters of the
    received packets: no gap, no rejection) and the server keeps up. Two sensor units:
    one IMU packet per datagram (1000 datagrams/s) and 10 per datagram (one per epoch).
    Each at real time twice: with the default configuration, and with the low-latency
    setting ``cpu_latency_us = 0`` (idle CPUs poll instead of halting; needs root)."""
    res, low = {}, {}
    host = _host_wake()  # the host's state at the time of the run: it sets the default's tail
    for batch, speeds in ((1, [2, 4, 6, 8, 10, 12, 16]), (10, [4, 8, 12, 16, 24, 32])):
        res[batch] = _serve_session(batch, 20.0, speeds)
        low[batch] = _serve_session(batch, 20.0, [], server={"cpu_latency_us": 0})
    _record_host(host, "just before the server bench")
    for batch in (1, 10):
        if len(res[batch][1][0]) == 0 or len(low[batch][1][0]) == 0:
            raise RuntimeError("the server produced no navigation packets; see its log: "
                               + " / ".join(str(x) for x in (res[batch][4] + low[batch][4])))
    for batch in (1, 10):
        best, notes = res[batch][3], res[batch][4]
        record(f"serve: highest sustained sensor-packet rate with zero loss (loopback, {batch} IMU packet"
               f"{'s' if batch > 1 else ''} per datagram)", best, "packets/s", "≥ 4000 packets/s", best >= 4000.0,
               "; ".join(notes))
    for batch in (1, 10):
        for mode, (cpu, (lat, lt), n, _b, _n, st) in (("default", res[batch]), ("low-latency", low[batch])):
            p = np.percentile(lat, [50, 99])
            pt = np.percentile(lt, [50, 99])
            il = st.get("latency_us", {})
            how = _mode_note(mode, st)
            record(f"serve: latency datagram sent → binary navigation packet received, 1 kHz input, {batch} packet(s) "
                   f"per datagram, {mode} (p99)", p[1], "ms", "p99 < 2 ms", p[1] < 2.0,
                   f"{how} p50 {p[0]:.2f} ms over {lat.size} epochs: from the return of the sender's sendto "
                   f"(loopback: the datagram is in the server's socket) to the kernel receive time stamp of the "
                   f"binary packet at the receiver's socket (SO_TIMESTAMPNS); to the receiving Python thread "
                   f"instead (its own wake-up included) p50 {pt[0]:.2f} ms, p99 {pt[1]:.2f} ms; server's own "
                   f"(kernel receive timestamp → first output) p50 {il.get('p50', math.nan) / 1e3:.2f} ms, p99 "
                   f"{il.get('p99', math.nan) / 1e3:.2f} ms over the run"
                   f"{' including the rate stages' if mode == 'default' else ''}")
    for batch in (1, 10):
        for mode, (cpu, _lat, n, _b, _n, st) in (("default", res[batch]), ("low-latency", low[batch])):
            record(f"serve: CPU of the server at 1 kHz ADC input, 50 Hz outputs, {batch} packet(s) per datagram, "
                   f"{mode}", cpu, "% of one core", "< 25 %", cpu < 25.0,
                   f"{_mode_note(mode, st)} Over 20 s of real-time input ({n} packets); binary 50 Hz, MAVLink "
                   f"default rates (ATTITUDE, ATTITUDE_QUATERNION, HIGHRES_IMU 50 Hz), NMEA 10 Hz")


def _mode_note(mode: str, st: dict) -> str:
    poll = st.get("idle_poll_pct", math.nan)
    polled = f"; the idle CPUs polled {poll:.0f} % of all CPU time" if math.isfinite(poll) else ""
    if mode == "default":
        return f"Default configuration: idle CPUs halt{polled}."
    held = st.get("cpu_latency_request_us")
    if held is None:
        return ("Low-latency setting asked for (cpu_latency_us = 0) but REFUSED by the host (no write access "
                f"to /dev/cpu_dma_latency): the figures are the default configuration's{polled}.")
    return (f"Low-latency setting: cpu_latency_us = {held} held (Linux PM QoS), idle CPUs poll instead of "
            f"halting{polled}: the server's own CPU is as counted, but the polled time is not free for other "
            f"virtual machines on the host (on bare metal: power).")


def _frames_in(dg: bytes) -> int:
    k, i = 0, 0
    while i + 6 <= len(dg):
        i += 22 + (dg[i + 4] | dg[i + 5] << 8) + (16 if dg[i + 2] == 2 else 0)  # version 2: + tag
        k += 1
    return k


def _cov_paper(merged=False):
    """The covariance analysis of paper-outage, both configurations, 5 h, with the full
    budget (every source group): (wall s, process CPU s)."""
    from redins.evaluation.campaign import load_campaign
    from redins.evaluation.covariance import analyse

    spec = load_campaign("paper-outage")
    t0, c0 = time.perf_counter(), time.process_time()
    for c in ("orthogonal", "pyramid"):
        analyse(spec, c, merged=merged)
    return time.perf_counter() - t0, time.process_time() - c0


@bench
def bench_covariance_paper():
    """`redins covariance paper-outage` without the report: both configurations, 5 h,
    every source group (the budget), one core. Warm-up on a 10 min campaign compiles the
    kernels. The figure is the process CPU (the machine is shared); wall beside it."""
    from redins.evaluation.campaign import load_campaign
    from redins.evaluation.covariance import analyse

    analyse(load_campaign("short-outage"), "pyramid")  # compile
    wall, cpu = _cov_paper()
    record("covariance analysis: paper-outage, both configurations, 5 h, full budget (one core)", cpu, "CPU-s",
           "≤ 10 s", cpu <= 10.0, f"wall {wall:.1f} s (shared machine); 18 source groups × 89 700 filter "
           f"epochs per configuration, each group its own augmented covariance beside the filter's")


@bench
def bench_covariance_sweep():
    """`redins sweep --method covariance`: short-outage, α 20-50° (16 values) × cone N 3-8 ×
    3 grades (+ the orthogonal reference per grade), one augmented pass per configuration."""
    import tempfile as _tf

    from redins.evaluation.covariance_report import sweep_covariance

    alphas = list(np.linspace(20.0, 50.0, 16))
    with _tf.TemporaryDirectory() as d:
        sweep_covariance("short-outage", ["paper"], [28.7], [4], Path(d) / "warm")
        res = sweep_covariance("short-outage", ["paper", "tactical", "consumer"], alphas, [3, 4, 5, 6, 7, 8],
                               Path(d) / "sweep")
    n = 3 * (1 + len(alphas) + 6)
    record("covariance sweep: α (16) × N (3-8) × 3 grades, short-outage", res["cpu_s"], "CPU-s", "≤ 60 s",
           res["cpu_s"] <= 60.0, f"{n} configurations; wall {res['wall_s']:.1f} s (shared machine)")
@bench
def bench_server_session():
    """The sensor-bus session rules (plausibility, replay and restart confirmation: always
    on) and, separately, authenticated frames (keyed BLAKE2b, ``[server] auth_key``): the
    same `redins serve` session as bench_server (one IMU packet per datagram, 1 kHz, 20 s at
    real time, then speed-up stages), run back to back with and without authentication."""
    runs = {"session rules (default)": _serve_session(1, 20.0, [2, 4, 6, 8]),
            "session rules + authenticated frames": _serve_session(1, 20.0, [2, 4, 6, 8], auth_key=bytes(range(32)))}
    for mode, (cpu, (lat, _lt), n, best, notes, st) in runs.items():
        if len(lat) == 0:
            raise RuntimeError(f"the server produced no navigation packets ({mode}): {notes}")
        p = np.percentile(lat, [50, 99])
        bs = st.get("bus", {})
        counted = (f"bus counters: ok {bs.get('packets_ok')}, auth_failed {bs.get('auth_failed')}, replayed "
                   f"{bs.get('replayed')}, implausible {bs.get('implausible')}")
        record(f"serve, {mode}: CPU at 1 kHz ADC input, 1 packet per datagram", cpu, "% of one core", "< 25 %",
               cpu < 25.0, f"20 s of real-time input ({n} packets); outputs as bench_server; {counted}")
        record(f"serve, {mode}: latency datagram sent → binary navigation packet received (p99)", p[1], "ms",
               "p99 < 2 ms", p[1] < 2.0, f"p50 {p[0]:.2f} ms over {lat.size} epochs (kernel receive time stamp "
               f"at the receiver, as bench_server)")
        record(f"serve, {mode}: highest sustained sensor-packet rate with zero loss (1 packet per datagram)", best,
               "packets/s", "≥ 4000 packets/s", best >= 4000.0, "; ".join(notes))


def machine():
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import numba

    return (f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, numpy {np.__version__}, "
            f"numba {numba.__version__}, {platform.system()} {platform.release()}")


def write_md(selected):
    path = ROOT / "BENCHMARKS.md"
    old = path.read_text() if path.exists() else ""
    # keep sections of benchmarks that were not re-run
    sections = {}
    # a full run rewrites the file (sections of renamed figures go); a partial one keeps the rest
    full = set(selected) >= set(BENCHES)
    for block in ([] if full else old.split("\n## ")[1:]):
        title = block.split("\n", 1)[0].strip()
        sections[title] = "## " + block.rstrip() + "\n"
    for r in RESULTS:
        sections[r["name"]] = (
            f"## {r['name']}\n\n| value | goal | met |\n|---|---|---|\n"
            f"| {r['value']:.4g} {r['unit']} | {r['goal']} | {'yes' if r['ok'] else 'no'} |\n\n"
            f"{r['note']}\n\nMeasured {_dt.date.today().isoformat()} on: {machine()}.\n"
            f"Command: `make bench` (or `python bench/run.py {' '.join(selected)}`).\n")
    head = ("# Benchmarks\n\nWritten by `make bench` (`bench/run.py`). Each figure is the best of several "
            "repeats after a warm-up run that loads the compiled numba kernels; the machine is shared, "
            "so figures vary by some tens of percent between runs.\n\n")
    path.write_text(head + "\n".join(sections[k] for k in sections))
    print(f"wrote {path}")


if __name__ == "__main__":
    names = sys.argv[1:] or list(BENCHES)
    for n in names:
        BENCHES[n]()
    write_md(names)
