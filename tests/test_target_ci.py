"""`redins compare --target-ci`: runs are added in batches until every headline ratio's
interval half-width is at most the target (or a run limit), resumably. On synthetic
campaigns (tests/synth_campaign.py) with a known ratio."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from redins.evaluation import stats
from redins.evaluation.campaign import CampaignDir
from redins.evaluation.target import next_checkpoint, run_to_target
from redins.evaluation.report import INERTIAL_ROWS, PARAMETERS, aggregate

import synth_campaign as sc

WINDOWS = [(100, 160), (200, 260), (300, 360), (400, 460), (480, 600)]
SIGMA_SRC = "lambda j, m, t: (100.0 if t < 470 else 1000.0) / (1.0 if j == 0 else 1.25)"
TARGET = 0.10
SHARED = 0.9  # fraction of the error variance both configurations share (the pairing)
REDINS = str(Path(sys.executable).parent / "redins")


_sigma = eval(SIGMA_SRC)


def test_next_checkpoint_projects_the_run_count():
    # h ∝ 1/√R: twice the target needs four times the runs (+10 %), capped at ×3 per step
    assert next_checkpoint(10, 0.10, 0.05, 400, 2) == 30
    assert next_checkpoint(20, 0.06, 0.05, 400, 2) == 32
    assert next_checkpoint(20, 0.0501, 0.05, 400, 4) == 24      # at least min_step more
    assert next_checkpoint(20, float("nan"), 0.05, 400, 2) == 40  # no interval yet: double
    assert next_checkpoint(300, 0.2, 0.05, 400, 2) == 400       # the run limit


def test_target_ci_stops_at_the_half_width(tmp_path):
    spec = sc.outage_spec(WINDOWS)
    out = tmp_path / "t"
    synth = sc.Synth(_sigma, shared=SHARED)
    res = run_to_target(spec, out, TARGET, first_runs=6, max_runs=400, jobs=2, runner=synth.write_runs)
    assert res.met and res.runs < 400
    ns = [n for n, _ in res.checkpoints]
    assert ns == sorted(ns) and len(ns) >= 2
    # stopped at the first checkpoint where every headline ratio reached TARGET
    assert all(h <= TARGET for h in res.checkpoints[-1][1].values())
    assert any(h > TARGET for h in res.checkpoints[-2][1].values())
    assert set(res.checkpoints[-1][1]) == set(INERTIAL_ROWS)
    # independently: the files on disk hold exactly that many runs, and the paired t
    # interval recomputed from their eval rows has half-width ≤ TARGET on every headline row
    assert CampaignDir(out).completed_runs() == list(range(res.runs))
    agg = aggregate(out)
    k0, k1 = (c["key"] for c in agg.configs)
    for p in PARAMETERS:
        if p.key in INERTIAL_ROWS:
            r = stats.paired_log_ratio(agg.stack(k0, p, agg.headline), agg.stack(k1, p, agg.headline),
                                       coverage=False)
            assert r.n_runs == res.runs and r.half_width <= TARGET, (p.key, r)
            assert r.contains(1.25) or abs(np.log(r.value / 1.25)) < 4 * r.sd_log / np.sqrt(r.n_runs)


def test_target_ci_resumes_after_a_kill_to_the_same_runs(tmp_path):
    spec_args = f"sc.outage_spec({WINDOWS!r})"
    ref = tmp_path / "ref"
    full = run_to_target(sc.outage_spec(WINDOWS), ref, TARGET, first_runs=6, jobs=2,
                         runner=sc.Synth(_sigma, shared=SHARED).write_runs)
    out = tmp_path / "killed"
    code = (f"import synth_campaign as sc\nfrom redins.evaluation.target import run_to_target\n"
            f"run_to_target({spec_args}, {str(out)!r}, {TARGET}, first_runs=6, jobs=2, "
            f"runner=sc.Synth({SIGMA_SRC}, shared={SHARED}, delay=0.15).write_runs)\n")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(__file__).parent)] + sys.path))
    proc = subprocess.Popen([sys.executable, "-c", code], env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    t0 = time.time()
    try:
        while time.time() - t0 < 240:
            if (out / "campaign.json").exists() and len(CampaignDir(out).completed_runs()) >= 10:
                break
            if proc.poll() is not None:
                break
            time.sleep(0.02)
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    kept = len(CampaignDir(out).completed_runs())
    assert 10 <= kept < full.runs
    again = run_to_target(sc.outage_spec(WINDOWS), out, TARGET, first_runs=6, jobs=2, resume=True,
                          runner=sc.Synth(_sigma, shared=SHARED).write_runs)
    assert again.runs == full.runs and again.met
    assert [n for n, _ in again.checkpoints] == [n for n, _ in full.checkpoints]
    assert again.ran == full.runs - kept  # nothing recomputed
    a, b = CampaignDir(ref), CampaignDir(out)
    for r in range(full.runs):
        for k in ("orthogonal", "pyramid_alpha28.7_beta45"):
            assert np.array_equal(a.read_eval(r, k)[0]["horizontal"], b.read_eval(r, k)[0]["horizontal"])


def test_cli_refuses_bad_target_options(tmp_path):
    for args, msg in ((["--max-runs", "10"], "--max-runs goes with --target-ci"),
                      (["--target-ci", "0.1", "--target-rows", "speed"], "--target-rows"),
                      (["--target-ci", "-1"], "--target-ci")):
        p = subprocess.run([REDINS, "compare", "free-inertial", "--out", str(tmp_path / "x"), *args],
                           capture_output=True, text=True, timeout=120)
        assert p.returncode == 2 and p.stderr.startswith("error:") and msg in p.stderr, (args, p.stderr)
        assert "Traceback" not in p.stderr
