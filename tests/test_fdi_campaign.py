"""The fault-injection campaign's measurement (`redins.evaluation.fdi_campaign`), at sizes where the
design promises an outcome: steps at the MDB are detected in their first epoch with
probability 1 − pmd; N = 4 isolates by solution separation against GNSS; N = 6 by the
parity GLT. Binomial bounds: a count below the 0.1 % point of the promised probability
fails. Cheap statistics: the `short` flight on the simulator's fast path (statistically
equivalent epochs), a fault on a straight leg at 300 s, 30 s observed."""

from __future__ import annotations

import pytest
from scipy.stats import binom

from redins.evaluation.fdi_campaign import Case, run_case
from redins.sim.scenario import load_scenario
from redins.sim.trajectory import TrajectoryGenerator

N = 30  # runs per check (half gyro, half accelerometer faults)


@pytest.fixture(scope="module")
def truth():
    return TrajectoryGenerator(load_scenario("short"), workers=1)


def _runs(truth, config, fault, seed0):
    rows = []
    for s in range(N):
        kind = "gyro" if s % 2 == 0 else "accel"
        case = Case(config, "fast", "cruise", kind, fault, 1 + (s // 2) % 3, seed0 + s)
        rows.append(run_case(case, truth, scenario="short", t0=300.0, observe=30.0))
    return rows


def _at_least(p):
    return int(binom.ppf(1e-3, N, p))


@pytest.mark.slow
def test_steps_at_the_mdb_are_detected_in_their_first_epoch(truth):
    rows = _runs(truth, "pyramid", "step 1", 500)
    first = sum(r["detected"] and r["delay_s"] <= 0.01 + 1e-9 for r in rows)
    print(f"pyramid, 1×MDB steps: {first}/{N} alarmed in their first epoch (need ≥ {_at_least(0.99)})")
    assert first >= _at_least(0.99)


def _isolates(truth, config, fault, seed0, p):
    rows = _runs(truth, config, fault, seed0)
    right = sum(r["correct"] for r in rows)
    wrong = sum(r["wrong_exclusions"] for r in rows)
    print(f"{config}, {fault}×MDB: {right}/{N} correctly excluded, {wrong} healthy sensors excluded "
          f"(need ≥ {_at_least(p)})")
    assert right >= _at_least(p) and wrong == 0


@pytest.mark.slow
def test_n4_isolates_5_mdb_steps_with_gnss(truth):
    _isolates(truth, "pyramid", "step 5", 600, 0.95)


@pytest.mark.slow
def test_n6_isolates_3_mdb_steps(truth):
    _isolates(truth, "cone:6", "step 3", 700, 0.99)


@pytest.mark.slow
def test_fault_free_runs_exclude_nothing(truth):
    for config in ("pyramid", "cone:5", "cone:6", "orthogonal"):
        for seed in (1, 2):
            r = run_case(Case(config, "fast", "", "", "", 0, 900 + seed), truth, scenario="short", t0=300.0,
                         observe=30.0)
            assert r["wrong_exclusions"] == 0 and not r["excluded"], (config, seed, r)
