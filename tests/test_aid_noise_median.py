"""The median-matched noise estimate (nav/ekf/core._adapt_median) and the second pass's
choice between it and the mean (nav/chain.second_pass_noise), against known truths:
innovations drawn with a known R and HPHᵀ, alone and with runs of a persistent offset
(a state error lasting many fixes, as after a GNSS outage on a car)."""

from __future__ import annotations

import numpy as np

from redins.nav.chain import second_pass_noise
from redins.nav.ekf.core import _adapt
from redins.nav.ekf.layout import A_SC, A_SCM, A_SCN, K_ADA, K_ADFL, K_ADMED, N_ACC, N_PAR, S_GP

RNOM = 0.25  # m²: the configured R of the slot (0.5 m)


def _series(nu, hph, r_start, median=False, weight=0.02):
    """Feed innovations nu (m) with prediction variance hph (m²) through _adapt, from a
    converged start (as redins nav's second pass); returns the R (m²) of the mean and of
    the median-matched estimate after each sample."""
    acc, par = np.zeros(N_ACC), np.zeros(N_PAR)
    par[K_ADA], par[K_ADFL] = weight, 1e-4
    par[K_ADMED + S_GP] = 1.0 if median else 0.0
    acc[A_SC + S_GP] = acc[A_SCM + S_GP] = r_start / RNOM
    acc[A_SCN + S_GP] = 1.0 / weight
    out = np.empty((len(nu), 2))
    for k, v in enumerate(nu):
        _adapt(acc, par, S_GP, v * v, hph, RNOM)
        out[k] = acc[A_SC + S_GP] * RNOM, acc[A_SCM + S_GP] * RNOM
    return out[:, 0], out[:, 1]


def test_median_matched_estimate_of_white_noise_is_the_truth():
    """Gaussian innovations of variance HPHᵀ + R, R = 0.04 m²: averaged over the last
    10000 of 20000 samples both estimates are within 5 % of R, applied or kept alongside
    (weight 0.02: ≈ 50 samples of memory each)."""
    rng = np.random.default_rng(1)
    r_true, hph = 0.04, 0.01
    nu = rng.normal(0.0, np.sqrt(hph + r_true), 20000)
    mean, med_kept = _series(nu, hph, 4.0 * r_true)
    _m, med = _series(nu, hph, 4.0 * r_true, median=True)
    for est in (mean, med_kept, med):
        assert abs(np.mean(est[10000:]) / r_true - 1.0) < 0.05, np.mean(est[10000:])


def _scalar_filter(r_true, median, n=20000, every=180, offset=2.0, p_out=0.01, q=1e-4, seed=2):
    """A scalar position filter on fixes z = v, v ~ N(0, r_true) (the truth is 0), its R
    estimated through _adapt (mean or median-matched applied). Every ``every`` fixes an
    outage leaves a state error of ±``offset`` m that its covariance covers only in part
    (P = ``p_out``): the filter removes it at the rate its R allows, as a car's after an
    outage. Returns (time-averaged R estimate m², RMS state error m)."""
    rng = np.random.default_rng(seed)
    acc, par = np.zeros(N_ACC), np.zeros(N_PAR)
    par[K_ADA], par[K_ADFL] = 0.02, 1e-4
    par[K_ADMED + S_GP] = 1.0 if median else 0.0
    acc[A_SC + S_GP] = acc[A_SCM + S_GP] = 0.04 / RNOM
    acc[A_SCN + S_GP] = 50.0
    x, P = 0.0, q
    r_sum = e2 = 0.0
    for k in range(n):
        if k % every == 0:
            x += offset * rng.choice([-1.0, 1.0])
            P = p_out
        P += q
        nu = x - rng.normal(0.0, np.sqrt(r_true))
        _adapt(acc, par, S_GP, nu * nu, P, RNOM)
        r = acc[A_SC + S_GP] * RNOM
        K = P / (P + r)
        x -= K * nu
        P *= 1.0 - K
        r_sum += r
        e2 += x * x
    return r_sum / n, np.sqrt(e2 / n)


def test_a_persistent_state_error_inflates_the_mean_not_the_median():
    """R = 0.01 m² white, and state errors of 2 m after each "outage" (every 45 s at 4 Hz)
    that the covariance covers only to 0.1 m: applied, the mean estimate reads them as
    noise (time-averaged R ≥ 3× the truth) and the larger R keeps them longer; the
    median-matched one stays within 2× of the truth and the state error's RMS is
    smaller. second_pass_noise chooses the median for that slot only (a GNSS slot)."""
    r_true = 0.01
    r_mean, e_mean = _scalar_filter(r_true, median=False)
    r_med, e_med = _scalar_filter(r_true, median=True)
    print(f"time-averaged R: mean {r_mean:.4f}, median {r_med:.4f} m² (truth {r_true}); RMS error "
          f"{e_mean:.3f} / {e_med:.3f} m")
    assert r_mean > 3.0 * r_true
    assert r_med < 2.0 * r_true
    assert e_med < e_mean
    means, meds = np.ones(9), np.ones(9)
    means[S_GP], meds[S_GP] = r_mean / RNOM, r_med / RNOM
    start, use = second_pass_noise(means, meds, 2.0)
    assert use[S_GP] and not any(u for i, u in enumerate(use) if i != S_GP)
    assert start[S_GP] == meds[S_GP]


def test_non_gnss_slots_keep_the_mean():
    """A magnetometer slot (its innovations are not Gaussian on a flight: turns, hard
    iron) whose two estimates differ by 20× is left to the mean."""
    means, meds = np.ones(9), np.ones(9)
    means[7], meds[7] = 20.0, 1.0
    start, use = second_pass_noise(means, meds, 2.0)
    assert not any(use) and start[7] == 20.0


def _car(tmp_path, given, **nav_options):
    """rtklibexplorer's car through redins nav (bench/foreign_drive.py's inputs): (RMS
    horizontal error with GNSS against the RTK reference m, the gnss_pos report row)."""
    import importlib.util
    from pathlib import Path

    import pytest

    import redins.cli.nav as cli_nav

    bench = Path(__file__).resolve().parents[1] / "bench"
    if not (bench / "data" / "rtklib_drive.npz").exists():
        pytest.skip("bench/data/rtklib_drive.npz absent")
    spec = importlib.util.spec_from_file_location("bench_foreign_drive_m", bench / "foreign_drive.py")
    fd = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fd)
    d = fd.load()
    gaps = fd.outages(d)
    tmp_path.mkdir(parents=True, exist_ok=True)
    orig = cli_nav.run_nav
    cli_nav.run_nav = lambda log, out, report=None, **k: orig(log, out, report=report,
                                                               nav_options=nav_options or None)
    try:
        nav, _wall, rep = fd.run_redins(d, tmp_path, gaps, given=given)
    finally:
        cli_nav.run_nav = orig
    s = fd.score(nav, d, gaps, vel_cols=("vn", "ve", "vd"))
    return s["h_rms_aided"], {r["aid"]: r for r in rep["aids"]}["gnss_pos"]


def test_the_car_nothing_given_navigates_as_with_its_per_fix_sigma(tmp_path):
    """rtklibexplorer's car (RTK fixes of 1 cm, 9 outages of 15 s), scored against the RTK
    solution: told nothing about the GNSS noise, the RMS horizontal error with GNSS is
    within 1.25× of the run given the fixes' own σ used as they are (measured 0.127 against
    0.115 m; ``check_fix_accuracy`` off: with the σ checked against the innovations that
    run is at 0.05 m, tests/test_gnss_fix_check.py), north and east median-matched, down
    not; with the mean estimate alone (the ratio set out of reach) it is over 3× (0.463 m:
    the lasting state errors read as noise). The velocity is taken at its time tag, as it was
    before the latency model: the late velocity is what made those lasting errors."""
    # the velocity at its time tag (gnss_vel_latency_s 0; redins nav's default measures its
    # 0.13 s and removes the lasting state errors this test is about: tests/test_gnss_vel_latency.py)
    on_tag = {"gnss_vel_latency_s": 0.0}
    rms_given, _row = _car(tmp_path / "given", True, check_fix_accuracy=False, **on_tag)
    rms, row = _car(tmp_path / "none", False, **on_tag)
    rms_mean, row_mean = _car(tmp_path / "mean", False, adapt_median_ratio=1e9, **on_tag)
    print(f"RMS with GNSS: per-fix σ {rms_given:.3f}, nothing given {rms:.3f}, mean only {rms_mean:.3f} m; "
          f"{row['sigma']} ({row['source']})")
    assert "median-matched on axes 1/2:" in row["source"], row["source"]
    assert "median" not in row_mean["source"]
    assert rms <= 1.25 * rms_given
    assert rms_mean > 3.0 * rms_given


def test_a_gauss_markov_receiver_is_not_median_matched(tmp_path):
    """The simulator's receiver (0.5/0.5/1 m white + 2/2/4 m Gauss-Markov, τ 120 s, 5 Hz;
    the paper flight, 600 s): its correlated error is in every fix, the mean and median
    estimates agree (within 1.32× on seeds 1-4 of the 30 min flights), so redins nav keeps
    the mean estimate — two passes, the source says so."""
    from redins.cli.nav import run_nav
    from redins.sim.run import Simulator, write_simulation

    write_simulation(Simulator("paper", seed=3, threads=False), tmp_path, write_adc=False, until=600.0)
    rep: dict = {}
    run_nav(tmp_path / "sensors.parquet", tmp_path / "nav.parquet", report=rep)
    src = {r["aid"]: r["source"] for r in rep["aids"]}
    assert "second pass, started at the first's estimate" in src["gnss_pos"], src["gnss_pos"]
    assert "median" not in src["gnss_pos"] and "median" not in src.get("gnss_vel", "")
