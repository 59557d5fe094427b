"""The linear covariance analysis (redins.evaluation.covariance) against independent truths: the
closed-form static error growth, the superposition of the budget, the geometry's noise
factors, and (slow) a Monte Carlo of the short-outage campaign."""

from __future__ import annotations

import math

import numpy as np
import pytest

from redins.geometry import axes as geometry
from redins.evaluation.campaign import CampaignSpec, load_campaign
from redins.evaluation.covariance import analyse, build_trajectory
from redins.sensors.presets import load_sensor_preset


def _static_spec(**kw):
    # at rest for the whole hour: no aid, the filter's gains never act (free inertial)
    return CampaignSpec(name="static-cov", scenario="static", aids=[], filter="ekf", init="align", align_s=60.0,
                        duration=kw.pop("duration", 180.0), evaluate={"at": [120.0]}, **kw)


def _at(res, t, g=0):
    i = int(np.argmin(np.abs(res.t - t)))
    return res.P[g, i], res.t[i]


def test_static_bias_and_white_noise_closed_form():
    """Orthogonal triad at rest, only turn-on bias and white noise of both kinds, static
    alignment, no aid: φ_E² = σ_ba²/g² + σ_bg²τ² + N_g²τ + N_a²/(g²T_al) and
    δv_N² = g²σ_bg²τ⁴/4 + N_a²τ + N_a²τ²/T_al + g²N_g²τ³/3 (the accelerometer bias is
    cancelled by the levelling), τ = time since the alignment; the neglected Earth-rate,
    Coriolis and Schuler terms are below 1 % over a minute."""
    spec = _static_spec()
    groups = ["gyro turn-on bias", "gyro white noise", "accel turn-on bias", "accel white noise"]
    res = analyse(spec, "orthogonal", groups=groups, out_dt=1.0)
    pre = load_sensor_preset("paper")
    pg, pa = pre.params("gyro"), pre.params("accel")
    ng2 = pg.white_density ** 2 + pg.lsb ** 2 / (12 * pg.adc_rate_hz)
    na2 = pa.white_density ** 2 + pa.lsb ** 2 / (12 * pa.adc_rate_hz)
    sbg2, sba2 = pg.bias_turn_on ** 2, pa.bias_turn_on ** 2
    traj, _ = build_trajectory(spec, "orthogonal")
    g = float(np.linalg.norm(traj.sig0[4:7]))
    T_al = 60.0
    P = res.total()[0]
    for t in (20.0, 60.0):
        i = int(np.argmin(np.abs(res.t - (T_al + t))))
        tau = res.t[i] - T_al
        phi2 = sba2 / g ** 2 + sbg2 * tau ** 2 + ng2 * tau + na2 / (g ** 2 * T_al)
        dv2 = g ** 2 * sbg2 * tau ** 4 / 4 + na2 * tau + na2 * tau ** 2 / T_al + g ** 2 * ng2 * tau ** 3 / 3
        for ax_phi, ax_v in ((7, 3), (6, 4)):  # φ_E ↔ δv_N, φ_N ↔ δv_E
            assert P[i, ax_phi, ax_phi] == pytest.approx(phi2, rel=0.01)
            assert P[i, ax_v, ax_v] == pytest.approx(dv2, rel=0.01)


def test_white_noise_ratio_is_the_geometry_noise_factor():
    """Per-module white gyro noise only, free inertial at rest: the attitude σ of the
    pyramid over the orthogonal triad per NED axis is the noise factor of the geometry
    (√diag((HᵀH)⁻¹), geometry.noise_factors) rotated by the resting attitude."""
    spec = _static_spec(duration=130.0)
    r_o = analyse(spec, "orthogonal", groups=["gyro white noise"], out_dt=10.0)
    r_p = analyse(spec, "pyramid", groups=["gyro white noise"], out_dt=10.0)
    Po, _ = _at(r_o, 120.0)
    Pp, _ = _at(r_p, 120.0)
    traj, sim = build_trajectory(spec, "pyramid")
    f = geometry.noise_factors(geometry.axes("pyramid"))  # instrument = body (upright)
    C = traj.c0  # the body hardly moves at rest: φ covariance ∝ C diag(f²) Cᵀ
    pred = np.sqrt(np.diag(C @ np.diag(f ** 2) @ C.T))
    got = np.sqrt(np.diag(Pp[6:9, 6:9]) / np.diag(Po[6:9, 6:9]))
    np.testing.assert_allclose(got, pred, rtol=0.005)
    # the heading axis of the 28.7° pyramid is worse than the triad's, the level axes better
    assert got[2] > 1.0 > got[0]


def test_budget_superposition_adds_up():
    """The shares of every source group, each propagated alone, add up to the full
    augmented truth model (one pass with every source together) within 1 %."""
    spec = load_campaign("short-outage")
    res = analyse(spec, "pyramid", total=True, out_dt=30.0)
    P_sum, vb_sum = res.total()
    P_all, vb_all = res.P[res.groups.index("total")], res.vb[res.groups.index("total")]
    d_sum = np.diagonal(P_sum, axis1=1, axis2=2)
    d_all = np.diagonal(P_all, axis1=1, axis2=2)
    np.testing.assert_allclose(d_sum, d_all, rtol=0.01)
    np.testing.assert_allclose(vb_sum, vb_all, rtol=0.01)
    # and the groups are not trivially one: several carry a visible share at the outage end
    i = res.eval_idx[-1]
    shares = np.array([res.P[g, i, 0, 0] for g in range(len(res.groups) - 1)]) / P_all[i, 0, 0]
    assert np.sum(shares > 0.05) >= 3


@pytest.mark.slow
def test_short_outage_inside_monte_carlo(tmp_path):
    """A Monte Carlo of short-outage (the chain's own runs) against the covariance: for the
    orthogonal triad every Table 1 parameter's analytic 2σ inside the Monte Carlo's 95 %
    interval of its P95 (docs/evaluation.md reports the 200-run check and the pyramid)."""
    from redins.evaluation import covariance_report as cr
    from redins.evaluation.campaign import run_campaign

    spec = load_campaign("short-outage")
    # 100 runs: the fewest for which the distribution-free 95 % interval of a P95 has an
    # upper end (stats.quantile_ci)
    run_campaign(spec, tmp_path / "mc", configs=["orthogonal"], runs=100, jobs=1)
    res = {"orthogonal": analyse(spec, "orthogonal")}
    classes = cr.eval_classes(spec, res["orthogonal"])
    rows = cr.mc_compare(tmp_path / "mc", spec, res, classes)
    assert len(rows) == 7
    assert all(np.isfinite([r["lo"], r["hi"]]).all() for r in rows)
    bad = [(r["param"], r["cov"], r["lo"], r["hi"]) for r in rows if not r["inside"]]
    assert not bad, bad


def test_cli_refuses_what_it_does_not_model(tmp_path):
    """A strapdown campaign, an unmodelled aid or a --mc directory that is not a campaign:
    one line `error: ...`, exit 2, no traceback."""
    import subprocess
    import sys

    def run(*args):
        code = "from redins.cli.app import main; import sys; sys.argv = ['redins'] + sys.argv[1:]; main()"
        return subprocess.run([sys.executable, "-c", code, "covariance", *args], capture_output=True, text=True)

    r = run("free-inertial", "--out", str(tmp_path / "a"), "--no-plots")
    assert r.returncode == 2 and r.stderr.startswith("error: ") and "aided filter" in r.stderr
    assert "Traceback" not in r.stderr
    r = run("paper-ahrs", "--out", str(tmp_path / "b"), "--no-plots")
    assert r.returncode == 2 and r.stderr.startswith("error: ") and "airspeed" in r.stderr
    r = run("short-outage", "--out", str(tmp_path / "c"), "--mc", str(tmp_path), "--no-plots")
    assert r.returncode == 2 and "campaign.json" in r.stderr


def test_constant_groups_as_sensitivity_equal_the_augmented_pass():
    """A group of constant sources carried as its sensitivity S (Π = [[S P0 Sᵀ + Z, S P0],
    [P0 Sᵀ, P0]], the default) gives the same covariance as its full augmented Π
    (factor=False): an identity of the linear recursion, so equal to rounding (here up to
    2e-8 of the total, where the alignment's correlations cancel in a levelled axis)."""
    spec = load_campaign("short-outage")
    groups = ["gyro turn-on bias", "gyro scale factor", "gyro temperature", "accel misalignment", "magnetometer"]
    r_s = analyse(spec, "pyramid", groups=groups, out_dt=30.0)
    r_f = analyse(spec, "pyramid", groups=groups, out_dt=30.0, factor=False)
    assert r_s.groups == r_f.groups == groups
    d_tot = np.diagonal(r_f.total()[0], axis1=1, axis2=2)
    for g in range(len(groups)):
        d_s = np.diagonal(r_s.P[g], axis1=1, axis2=2)
        d_f = np.diagonal(r_f.P[g], axis1=1, axis2=2)
        assert np.max(np.abs(d_s - d_f) / d_tot) < 1e-6
        assert np.max(d_f / d_tot) > 1e-4  # the group is not negligible somewhere
    np.testing.assert_allclose(r_s.vb, r_f.vb, rtol=1e-6, atol=0.0)


@pytest.mark.slow
def test_fused_error_at_rest_is_the_truth_models():
    """The truth model's covariance of the fused IMU error (L = M(HᵀH)⁻¹Hᵀ of the module
    errors, body axes) against the simulator's own draws: the mean fused error over the
    60-s alignment at rest of 60 seeds, pyramid. Predicted: every group's states through
    their directions and the resting signals, the white noise as W/T. The sample variance
    over the seeds per axis, divided by the prediction and averaged over the three axes, is
    1 within its sampling spread (χ² with 3·59 degrees of freedom: σ ≈ 0.11; bound 3.5σ).
    Its resolution: a gross error of the mapping (a lost factor, a wrong scale) fails it;
    the geometry's own 1.24 on two axes is below it (docs/evaluation.md: 150 seeds per axis)."""
    from redins.evaluation.campaign import _make_sims
    from redins.evaluation.covariance import build_truth_model
    from redins.evaluation.covariance_kernels import K_ACCEL, K_GYRO

    spec = load_campaign("short-outage")
    T_al = float(spec.align_s)
    traj, sim = build_trajectory(spec, "pyramid")
    tm = build_truth_model(traj, sim, "pyramid")
    L = {K_GYRO: tm.L_gyro, K_ACCEL: tm.L_accel}
    Mh = {K_GYRO: sim.h_gyro @ sim.mount.T, K_ACCEL: sim.h_accel @ sim.mount.T}
    pred = {}
    for kind in (K_GYRO, K_ACCEL):
        C = np.zeros((3, 3))
        for g in tm.groups:
            sel = np.flatnonzero(g.kind == kind)
            if sel.size:
                D = g.dirv[sel].T * traj.sig0[g.sidx[sel]]
                C += D @ g.P0[np.ix_(sel, sel)] @ D.T
            C += (g.Wg if kind == K_GYRO else g.Wa) / T_al
        pred[kind] = np.diag(C)
    n = 60
    means = {K_GYRO: [], K_ACCEL: []}
    for seed in range(1, n + 1):
        s = _make_sims(spec, seed, ["pyramid"])[0]
        blk = next(s.blocks(spec.chunk_s, with_adc=False, until=T_al + 1.0))
        k = (blk.truth.t <= T_al + 1e-9) & (blk.truth.t > blk.truth.t[0])
        for kind, x, u in ((K_GYRO, blk.imu[0], blk.truth.dtheta), (K_ACCEL, blk.imu[1], blk.truth.dv)):
            e = (x - (u * s.nav_rate) @ Mh[kind].T)[k] @ L[kind].T
            means[kind].append(e.mean(axis=0))
    assert spec.chunk_s >= T_al  # the alignment window inside the first block
    for kind in (K_GYRO, K_ACCEL):
        r = np.mean(np.var(np.array(means[kind]), axis=0, ddof=1) / pred[kind])
        assert abs(r - 1.0) < 3.5 * math.sqrt(2.0 / (3 * (n - 1))), (kind, r)


def test_batched_groups_equal_the_augmented_pass():
    """Every group of the default form (the groups with driven sources or white parts
    batched: their y-blocks side by side, updated on the upper triangle; the constant ones
    as sensitivities) against the straightforward form (factor=False: each group its own
    full augmented Π, propagated and updated whole): the same recursion reordered, so equal
    to rounding. Bound 1e-9 of each parameter's total variance (seen: ≈ 1e-13 here, 1.6e-12
    on paper-outage with bench/covariance_agree.py); the barometric variance likewise."""
    spec = load_campaign("short-outage")
    r_b = analyse(spec, "pyramid", out_dt=30.0)
    r_f = analyse(spec, "pyramid", out_dt=30.0, factor=False)
    assert r_b.groups == r_f.groups and len(r_b.groups) == 18
    P_tot, vb_tot = r_f.total()
    d = np.sqrt(np.diagonal(P_tot, axis1=1, axis2=2))
    scale = d[:, :, None] * d[:, None, :]
    for g, name in enumerate(r_b.groups):
        assert np.max(np.abs(r_b.P[g] - r_f.P[g]) / scale) < 1e-9, name
        assert np.max(np.abs(r_b.vb[g] - r_f.vb[g]) / vb_tot) < 1e-9, name
    # the stochastic groups are not negligible (the comparison has something to compare)
    for name in ("gyro bias instability", "accel white noise", "GNSS", "barometer"):
        g = r_b.groups.index(name)
        assert np.max(np.diagonal(r_f.P[g], axis1=1, axis2=2) / d ** 2) > 1e-3, name
    np.testing.assert_array_equal(r_b.Pf, r_f.Pf)


def test_wind_states_stay_zero_in_the_augmented_pass(monkeypatch):
    """The batched form leaves the filter's two wind states out of every y-block
    (``covariance_kernels.NYB``): without an airspeed aid the filter's gains on them are
    zero, so a group's wind rows and columns of Π never leave zero. Checked on the
    straightforward form (factor=False: every group's full augmented Π, wind included,
    propagated and updated whole): at the end of short-outage every group's wind rows and
    columns are exactly zero, while its other rows are not."""
    from redins.evaluation import covariance as cv
    from redins.nav.ekf import IW

    seen = []
    pack = cv._pack

    def keep(groups):
        out = pack(groups)
        seen.append(out[0])  # the groups' Π, updated in place by the kernel
        return out

    monkeypatch.setattr(cv, "_pack", keep)
    analyse(load_campaign("short-outage"), "pyramid", out_dt=60.0, factor=False)
    (Pis,) = seen
    assert Pis.shape[0] == 18
    assert np.all(Pis[:, IW:IW + 2, :] == 0.0) and np.all(Pis[:, :, IW:IW + 2] == 0.0)
    assert np.all(np.abs(Pis[:, :9, :9]).max(axis=(1, 2)) > 0.0)


def test_magnetometer_row_is_the_mean_over_the_update():
    """The chain's heading update uses the mean of its per-sample rows over the 1-s interval
    (``ekf.mag``), so the analysis's row (``Trajectory.hmag``) is that mean along the truth.
    A level turn at a constant yaw rate ω: C = R_z(ψ), ψ = ωt, so dψ/d hard iron
    h = (B_N sin ψ − B_E cos ψ, B_N cos ψ + B_E sin ψ, 0)/B_H², whose mean over
    (t − 1, t] is closed-form; the soft-iron entries against B_D (constant in body z) are
    h_a·B_D. Not the row at the interval's end: in this turn that differs by > 10 %."""
    from redins.core.rotations import euler_to_quat
    from redins.evaluation.covariance import _mag_rows

    w, rate = 0.3, 10.0  # rad/s (17 °/s), truth samples per s
    t = np.arange(0.0, 20.0 + 1e-9, 1.0 / rate)
    q = np.array([euler_to_quat(0.0, 0.0, w * tk) for tk in t])
    bn = np.array([19000.0, -2500.0, 45000.0])
    bH2 = bn[0] ** 2 + bn[1] ** 2
    ends = np.arange(10, t.size, 10)
    got = _mag_rows(q, ends, 10, bn)
    te = t[ends]
    s_mean = (np.cos(w * (te - 1.0)) - np.cos(w * te)) / w  # mean of sin ψ over the second
    c_mean = (np.sin(w * te) - np.sin(w * (te - 1.0))) / w
    h0 = (bn[0] * s_mean - bn[1] * c_mean) / bH2
    h1 = (bn[0] * c_mean + bn[1] * s_mean) / bH2
    scale = math.hypot(bn[0], bn[1]) / bH2
    # trapezoid over 10 samples: relative error ≈ (ω/rate)²/12 ≈ 8e-5
    np.testing.assert_allclose(got[:, 0], h0, atol=3e-4 * scale)
    np.testing.assert_allclose(got[:, 1], h1, atol=3e-4 * scale)
    np.testing.assert_allclose(got[:, 2], 0.0, atol=1e-12 * scale)
    np.testing.assert_allclose(got[:, 3 + 2], h0 * bn[2], atol=3e-4 * scale * bn[2])  # (a=0, b=z)
    np.testing.assert_allclose(got[:, 3 + 5], h1 * bn[2], atol=3e-4 * scale * bn[2])  # (a=1, b=z)
    h_end = (bn[0] * np.sin(w * te) - bn[1] * np.cos(w * te)) / bH2
    assert np.max(np.abs(h_end - h0)) > 0.1 * scale


@pytest.mark.slow
def test_recursion_reproduces_the_chain_on_a_sample_path():
    """With no IMU error the chain's error is, to first order, linear in the aids' error
    sample paths: the analysis's recursion (the filter's transition and gains along the
    truth, its rows, R and schedule) driven by a seed's recorded aid errors must give the
    chain's own error, independently computed by the chain's strapdown and filter. Through
    the aided phase of short-outage it does (docs/evaluation.md, "The cause"); at the end of
    the outage it does only with the filter's covariance propagated with the chain's own
    ∫fⁿ dt — the chain's gains follow its specific-force error (the non-linearity the
    analysis cannot hold)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "bench" / "covariance_path.py"
    spec_m = importlib.util.spec_from_file_location("bench_covariance_path", path)
    cp_mod = importlib.util.module_from_spec(spec_m)
    spec_m.loader.exec_module(cp_mod)
    from redins.evaluation import campaign as cpg
    from redins.evaluation.covariance import chain_filter

    import tempfile

    spec = load_campaign("short-outage")
    traj, tuned = build_trajectory(spec, "pyramid")
    par, model, _, _ = chain_filter(spec, tuned, traj)
    with tempfile.TemporaryDirectory() as d:
        pre = cp_mod.no_imu_error_preset(str(tuned.preset_name), Path(d) / "zero.toml")
        rec = cp_mod.record(load_campaign("short-outage", preset=str(pre)), tuned, cpg.canonical_config("pyramid"), 0)
    yc = cp_mod.chain_error(rec)
    eps = cp_mod.aid_errors(rec, traj.bn)
    outages = [(480.0, 600.0)]
    y_t = cp_mod.recursion(rec, traj, par, model, yc[0], eps, "truth", outages)
    y_e = cp_mod.recursion(rec, traj, par, model, yc[0], eps, "estimate-outage", outages)
    j = int(np.argmin(np.abs(rec["t"] - 479.8)))  # the outage's start
    assert np.max(np.abs(y_t[j, :3] - yc[j, :3])) < 0.2  # m (errors of ~1 m)
    assert np.max(np.abs(y_t[j, 6:8] - yc[j, 6:8])) < 0.3e-3  # tilt, rad
    assert abs(y_t[j, 8] - yc[j, 8]) < 1.5e-3  # heading (4.7e-3 with the row at the interval's end)
    # the outage's end: the chain's own gains reproduce it, the gains along the truth do not
    assert abs(y_e[-1, 0] - yc[-1, 0]) < 5.0
    assert abs(y_t[-1, 0] - yc[-1, 0]) > 30.0
