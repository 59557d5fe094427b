"""Fault detection, isolation and reconfiguration (nav/fdi.py), checked against
independent truths: the χ² / noncentral-χ² distributions (MDB), binomial and Poisson
bounds on Monte Carlo counts, the CUSUM design, exact algebra on noise-free data, and the
simulated sensor modules of sim/modules.py with injected faults. Each test prints the
figures it measures."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import binom, chi2, ncx2

from redins.geometry import axes as geo
from redins.nav import fdi
from redins.nav.fdi import FaultManager, FdiConfig
from redins.nav.fusion import ls_fuse, normal_solve
from redins.core.errors import ConfigError

DT = 0.01  # 100 Hz epochs
SIG = 1e-3  # rad/s per epoch


def _random_H(rng, n):
    H = rng.normal(size=(n, 3))
    return H / np.linalg.norm(H, axis=1)[:, None]


def _H6(name):
    if name == "dodecahedron":
        return geo.axes("dodecahedron")
    return _random_H(np.random.default_rng(11), 6)


def _readings(rng, H, m, sig=SIG, x=None):
    x = rng.normal(size=(m, 3)) * 0.3 if x is None else x
    return x @ H.T + rng.normal(size=(m, H.shape[0])) * sig, x


def _lower(n, p, alpha=1e-4):
    """Smallest count k with P(Binom(n, p) < k) ≤ alpha (a count below it rejects p)."""
    return int(binom.ppf(alpha, n, p))


def _upper(n, p, alpha=1e-4):
    return int(binom.isf(alpha, n, p))


# ------------------------------------------------------------------ detection at the MDB

@pytest.mark.parametrize("name", ["dodecahedron", "random"])
def test_step_at_mdb_detected_with_designed_probability(name):
    """A step of exactly MDB_k (pfa 1e-5, pmd 1 %) is detected in the epoch it appears with
    probability 0.99: the count of detections over 4000 memoryless trials lies inside the
    two-sided binomial interval of p = 0.99, and at 0.5·MDB it matches the noncentral χ²
    prediction (which the MDB formula does not use)."""
    H = _H6(name)
    cfg = FdiConfig(pfa=1e-5, pmd=1e-2, isolate=False, cusum=False, baseline=False, noise_exclude=False)
    fm = FaultManager(H, "gyro", SIG, DT, cfg)
    mdb = fm.figures()["mdb"]
    assert np.allclose(mdb, geo.mdb(H, SIG, 1e-5, 1e-2), rtol=1e-9)
    rng = np.random.default_rng(1)
    n = 4000
    for frac, p_true in ((1.0, 0.99), (0.5, None)):
        z, _ = _readings(rng, H, n)
        k = rng.integers(0, 6, n)
        sgn = rng.choice([-1.0, 1.0], n)
        z[np.arange(n), k] += sgn * frac * mdb[k]
        out = fm.process(z)
        det = (out.alarm & fdi.ALARM_CHI2) != 0
        if p_true is None:  # analytic: λ = |V_k|² b²/σ² per sensor
            vn = geo.parity_norms(H)
            lam = (vn[k] * frac * mdb[k] / SIG) ** 2
            p_each = ncx2.sf(chi2.isf(1e-5, 3), 3, lam)
            mean, sd = p_each.sum(), math.sqrt(np.sum(p_each * (1 - p_each)))
            print(f"{name}: Pd at 0.5 MDB measured {det.mean():.4f}, predicted {mean / n:.4f}")
            assert abs(det.sum() - mean) < 4.5 * sd
        else:
            print(f"{name}: MDB = {mdb.round(5)} rad/s; Pd at the MDB = {det.mean():.4f} (design 0.99)")
            assert _lower(n, 0.99) <= det.sum() <= _upper(n, 0.99)


def test_step_at_mdb_detected_within_designed_delay():
    """Full manager (isolation, CUSUM, baseline on): a step at the MDB on a random sensor of
    the dodecahedron after 2000 healthy epochs raises the alarm in its first epoch (the
    designed delay of the snapshot test: 1 epoch, Pd 0.99) in ≥ 99 % of 400 trials within a
    binomial bound, and within 3 epochs (Pd ≥ 1 − 0.01³) in all of them."""
    H = geo.axes("dodecahedron")
    cfg = FdiConfig(pfa=1e-7, pmd=1e-2)
    rng = np.random.default_rng(2)
    fm = FaultManager(H, "gyro", SIG, DT, cfg)
    mdb = fm.figures()["mdb"]
    trials, first, within3 = 400, 0, 0
    z0, _ = _readings(rng, H, 4000)
    fm.process(z0)
    for tr in range(trials):
        k = int(rng.integers(0, 6))
        z, _ = _readings(rng, H, 40)
        # the baseline inflates the residual variance by (1 + v): the MDB of the moment
        mdb_eff = mdb * math.sqrt(1 + fm.baseline_variance_factor)
        z[20:, k] += rng.choice([-1, 1]) * mdb_eff[k]
        out = fm.process(z)
        al = np.flatnonzero(out.alarm & (fdi.ALARM_CHI2 | fdi.ALARM_PENDING))
        assert al.size == 0 or al[0] >= 20, "false alarm before the fault"
        first += al.size > 0 and al[0] == 20
        within3 += al.size > 0 and al[0] <= 22
        for e in out.events:
            fm.reinstate(e.sensor)
        # fault-free epochs between trials
        for e in fm.process(_readings(rng, H, 200)[0]).events:
            fm.reinstate(e.sensor)
    print(f"detected in the first epoch: {first}/{trials}; within 3 epochs: {within3}/{trials}")
    assert first >= _lower(trials, 0.99)
    assert within3 == trials


# ------------------------------------------------------------------ false-alarm rate

def test_false_alarm_rate_matches_configuration():
    """10⁶ fault-free epochs at pfa = 1e-3 per epoch: the alarm count is inside the 1e-6
    binomial interval of 1000 (hence within a factor 2 of the configured rate), and the
    rate per hour matches the reported figure."""
    H = geo.axes("dodecahedron")
    cfg = FdiConfig(pfa=1e-3, isolate=False, cusum=False, baseline=False, noise_exclude=False)
    fm = FaultManager(H, "gyro", SIG, DT, cfg)
    rng = np.random.default_rng(3)
    n, count = 1_000_000, 0
    for _ in range(4):
        z, _ = _readings(rng, H, n // 4)
        out = fm.process(z)
        count += int(np.count_nonzero(out.alarm & fdi.ALARM_CHI2))
    per_hour = count / (n * DT) * 3600.0
    fig = fm.figures()["fa_per_hour_chi2"]
    print(f"false alarms: {count} in {n} epochs ({per_hour:.0f}/h; configured {fig:.0f}/h)")
    assert binom.ppf(1e-6, n, 1e-3) <= count <= binom.isf(1e-6, n, 1e-3)
    assert 0.5 * fig <= per_hour <= 2.0 * fig


def test_baseline_removes_turn_on_bias_parity():
    """Constant sensor biases of 1σ (a turn-on bias left after calibration) make the
    parity noncentral: without the baseline the false-alarm count follows the noncentral
    χ² prediction, far above the configured pfa; with the baseline (healthy-period mean
    residual subtracted) it is within the binomial bound of the configured pfa."""
    H = geo.axes("dodecahedron")
    rng = np.random.default_rng(4)
    bias = rng.choice([-1, 1], 6) * 1.0 * SIG
    n = 300_000
    z, _ = _readings(rng, H, n)
    z += bias
    counts = {}
    for base in (False, True):
        cfg = FdiConfig(pfa=1e-3, isolate=False, cusum=False, baseline=base, noise_exclude=False)
        fm = FaultManager(H, "gyro", SIG, DT, cfg)
        out = fm.process(z)
        counts[base] = int(np.count_nonzero(out.alarm[5000:] & fdi.ALARM_CHI2))
    m = n - 5000
    lam = np.sum((geo.parity_matrix(H) @ bias / SIG) ** 2)
    p_nc = ncx2.sf(chi2.isf(1e-3, 3), 3, lam)
    print(f"alarms without baseline {counts[False]} (ncχ² λ = {lam:.2f} predicts {m * p_nc:.0f}), "
          f"with baseline {counts[True]} (configured {m * 1e-3:.0f})")
    assert binom.ppf(1e-6, m, 1e-3) <= counts[True] <= binom.isf(1e-6, m, 1e-3)
    assert binom.ppf(1e-6, m, p_nc) <= counts[False] <= binom.isf(1e-6, m, p_nc)
    assert counts[False] > 3 * binom.isf(1e-6, m, 1e-3)


# ------------------------------------------------------------------ isolation

@pytest.mark.parametrize("name", ["dodecahedron", "random"])
def test_isolation_of_3mdb_step_n6(name):
    """N = 6: a 3×MDB step is excluded, and the right sensor, in ≥ 99 % of 600 trials
    (binomial bound); no healthy sensor is excluded in the healthy epochs."""
    H = _H6(name)
    cfg = FdiConfig(pfa=1e-5, pmd=1e-2, cusum=False, baseline=False)
    fm = FaultManager(H, "gyro", SIG, DT, cfg)
    mdb = fm.figures()["mdb"]
    rng = np.random.default_rng(5)
    trials, correct, wrong, late = 600, 0, 0, 0
    for tr in range(trials):
        k = tr % 6
        z, _ = _readings(rng, H, 30)
        z[20:, k] += rng.choice([-1, 1]) * 3 * mdb[k]
        out = fm.process(z)
        assert all(e.epoch >= 20 for e in out.events)
        if out.events and out.events[0].sensor == k:
            correct += 1
            late += out.events[0].epoch > 20
        elif out.events:
            wrong += 1
        for e in out.events:
            fm.reinstate(e.sensor)
    print(f"{name}: correct isolations {correct}/{trials}, wrong {wrong}, after the first epoch {late}")
    assert correct >= _lower(trials, 0.99)


def test_exclusion_reconfigures_and_ls_returns_truth():
    """Noise-free readings with turn-on biases and a step on sensor 2: the step is isolated
    in its first epoch; the event's shifts equal the actual jumps of the LS output
    (exact algebra), b̂ equals the step, and LS on the remaining sensors returns the
    truth (no turn-on biases) exactly."""
    H = _random_H(np.random.default_rng(6), 7)
    rng = np.random.default_rng(7)
    m = 400
    x = rng.normal(size=(m, 3))
    for pre_bias in (False, True):
        b = rng.normal(size=7) * 1e-3 if pre_bias else np.zeros(7)
        z = x @ H.T + b
        z[300:, 2] += 0.05
        fm = FaultManager(H, "gyro", SIG, DT, FdiConfig(pfa=1e-7, cusum=False))
        out = fm.process(z)
        assert [e.sensor for e in out.events] == [2] and out.events[0].epoch == 300
        ev = out.events[0]
        assert ev.reason == "chi2" and ev.n_active == 6 and ev.mask == 1 << 2
        assert ev.b_hat == pytest.approx(0.05, rel=1e-9)
        zm = out.masked(z)
        assert np.all(np.isnan(zm[300:, 2])) and not np.any(np.isnan(zm[:300]))
        A_old = geo.ls_pinv(H)
        keep = np.arange(7) != 2
        A_new = geo.ls_pinv(H[keep])
        jump_fault = A_new @ z[300, keep] - A_old @ z[300]
        jump_healthy = A_new @ z[299, keep] - A_old @ z[299]
        assert np.allclose(ev.fused_shift, jump_fault, atol=1e-12)
        assert np.allclose(ev.fused_shift_healthy, jump_healthy, atol=1e-12)
        xf, used = ls_fuse(zm, H)
        assert np.all(used[300:] == 6)
        if not pre_bias:
            assert np.allclose(xf, x, atol=1e-12)
        assert fm.n_active == 6 and np.allclose(fm.pinv[:, keep], A_new, atol=1e-12)
    print(f"shift on exclusion (with turn-on biases): {ev.fused_shift}, healthy part {ev.fused_shift_healthy}")


def test_n4_detects_but_does_not_isolate_without_reference():
    """N = 4 (pyramid): all parity columns are parallel, so a step is detected and the
    alarm stays pending (no exclusion) — isolation needs a reference."""
    H = geo.axes("pyramid")
    fm = FaultManager(H, "gyro", SIG, DT, FdiConfig(pfa=1e-5, pmd=1e-2, cusum=False))
    assert not fm.figures()["isolable"] and fm.figures()["detectable"]
    rng = np.random.default_rng(8)
    z, _ = _readings(rng, H, 300)
    z[100:, 1] += 5 * fm.figures()["mdb"][1]
    out = fm.process(z)
    assert out.events == [] and fm.pending and fm.pending_epochs == 200
    assert np.all(out.alarm[100:] & fdi.ALARM_PENDING)


def test_n4_pending_signatures_name_the_step():
    """N = 4 pyramid, 5×MDB step on a random sensor, 1 s of pending epochs: the faulty
    sensor's hypothesis recovers the step (b̂_k within 5 %) and its fused-output signature
    is A[:, k]·step, the error that sensor's fault puts into the LS solution (what the
    chain widens the filter by while the alarm cannot be isolated)."""
    H = geo.axes("pyramid")
    cfg = FdiConfig(pfa=1e-5, pmd=1e-2, cusum=False)
    rng = np.random.default_rng(9)
    A = geo.ls_pinv(H)
    for tr in range(50):
        fm = FaultManager(H, "gyro", SIG, DT, cfg)
        k = int(rng.integers(0, 4))
        bstep = rng.choice([-1, 1]) * 5 * fm.figures()["mdb"][k]
        t = np.arange(1, 121) * DT
        z, _ = _readings(rng, H, 120)
        z[20:, k] += bstep
        fm.process(z, t=t)
        assert fm.pending and fm.pending_onset_t == pytest.approx(t[20])
        bh, sig = fm.pending_signatures()
        assert bh[k] == pytest.approx(bstep, rel=0.05)
        np.testing.assert_allclose(sig[k], A[:, k] * bh[k], rtol=1e-9, atol=1e-15)
    fm = FaultManager(H, "gyro", SIG, DT, cfg)
    assert np.isnan(fm.pending_signatures()[0]).all()  # nothing pending

def test_drift_ramp_detected_by_cusum_with_designed_delay():
    """A ramp at the designed minimum drift rate (reaching the snapshot MDB in 60 s) is
    detected by the CUSUM with a mean delay within ±20 % of the design formula
    ν/a + sqrt(2(h + 1.166)/a), long before the snapshot test would (60 s), and isolated
    to the right sensor; no alarm in the 60 s before the ramp."""
    H = geo.axes("dodecahedron")
    cfg = FdiConfig(pfa=1e-7)
    rng = np.random.default_rng(10)
    fm0 = FaultManager(H, "gyro", SIG, DT, cfg)
    f = fm0.figures()
    rate, design = f["drift_rate_min"][0], f["drift_delay_s"][0]
    delays, correct, trials = [], 0, 50
    for tr in range(trials):
        fm = FaultManager(H, "gyro", SIG, DT, cfg)
        k = tr % 6
        m0, m1 = 6000, 1500
        z, _ = _readings(rng, H, m0 + m1)
        z[m0:, k] += rng.choice([-1, 1]) * rate * DT * np.arange(1, m1 + 1)
        out = fm.process(z)
        al = np.flatnonzero(out.alarm & (fdi.ALARM_CUSUM | fdi.ALARM_CHI2))
        assert al.size and al[0] >= m0, "alarm before the ramp"
        assert out.alarm[al[0]] & fdi.ALARM_CUSUM
        delays.append((al[0] - m0 + 1) * DT)
        correct += bool(out.events) and out.events[0].sensor == k and out.events[0].reason == "cusum"
    d = np.array(delays)
    print(f"drift {rate * 180 / math.pi * 3600:.0f} °/h per s: delay {d.mean():.2f} ± {d.std():.2f} s "
          f"(design {design:.2f} s, ν = {f['cusum_nu'][0]:.3f}, h = {f['cusum_h'][0]:.1f}); "
          f"isolated {correct}/{trials}")
    assert abs(d.mean() - design) < 0.2 * design
    assert d.max() < 2 * design
    assert correct >= trials - 1


# ------------------------------------------------------------------ leakage

def test_leakage_inflation_under_manoeuvre():
    """A 3 rad/s manoeuvre with scale-factor errors of ±0.1 % (1σ of the configuration):
    the uninflated χ² test raises alarms far beyond the binomial bound of its pfa; the test
    with Σ_p inflated by κ²σ_sf²(h_k·x)² stays within it."""
    H = geo.axes("dodecahedron")
    rng = np.random.default_rng(12)
    n = 100_000
    t = np.arange(n) * DT
    w = 3.0 * np.column_stack([np.cos(0.7 * t) * np.sin(0.3 * t + 1), np.sin(0.7 * t) * np.sin(0.3 * t + 1),
                               np.cos(0.3 * t + 1)])
    ds = rng.choice([-1, 1], 6) * 1e-3
    z = (w @ H.T) * (1 + ds) + rng.normal(size=(n, 6)) * SIG
    counts = {}
    for sf in (0.0, 1e-3):
        cfg = FdiConfig(pfa=1e-3, isolate=False, cusum=False, sf_sigma=sf, noise_exclude=False)
        out = FaultManager(H, "gyro", SIG, DT, cfg).process(z)
        counts[sf] = int(np.count_nonzero(out.alarm & fdi.ALARM_CHI2))
    bound = binom.isf(1e-6, n, 1e-3)
    print(f"alarms under a 3 rad/s manoeuvre: uninflated {counts[0.0]}, inflated {counts[1e-3]} "
          f"(configured {n * 1e-3:.0f}, bound {bound:.0f})")
    assert counts[1e-3] <= bound
    assert counts[0.0] > 10 * bound


# ------------------------------------------------------------------ hard faults, simulated modules

def _bank_run(kind, faults, seconds=6.0, n=10, seed=21, spec="dodecahedron"):
    from redins.sim.modules import ModuleBank
    from redins.sensors.presets import load_sensor_preset

    P = load_sensor_preset("paper")
    H = geo.axes(spec)
    bank = ModuleBank(kind, P, H, seed=seed, faults=faults)
    m = int(round(seconds * 1000 / n))
    t = np.arange(1, m + 1) * n / 1000.0
    out = bank.step_averaged(_bank_truth(kind, t), t=t, n=n)
    return bank, H, t, out


def _bank_truth(kind, t):
    if kind == "gyro":
        return np.column_stack([0.05 + 0.02 * np.sin(t), 0.03 * np.cos(0.5 * t), -0.04 + 0 * t])
    return np.column_stack([0.3 * np.sin(t), 0.2 + 0 * t, 9.8 + 0.1 * np.cos(t)])


def _sigma_from_parity(H, z):
    from redins.nav.fusion import parity_embedded

    V = parity_embedded(H, np.ones(H.shape[0], bool))
    p = z @ V.T
    return float(np.sqrt(np.mean(np.var(p, axis=0)) / np.mean(np.sum(V ** 2, axis=1))))


@pytest.mark.parametrize("kind", ["gyro", "accel"])
def test_hard_faults_excluded_within_0p1s(kind):
    """Paper-preset modules (6 axes, 100 Hz epochs): stuck (module 2, t = 2 s), dead
    (module 3, t = 3 s) and saturated (module 4, a step beyond the range at t = 4 s) are
    each excluded within 0.1 s (masked at once when the module flags it, latched for stuck
    and dead, latched after 2 s for saturation) and stay excluded; nothing is excluded before the first fault; LS on the 3
    remaining modules stays at the healthy accuracy."""
    from redins.sim.faults import Fault
    from redins.sim.modules import STATUS_DEAD, STATUS_SATURATED

    big = 1e3  # rad/s or m/s², far beyond the range → saturation
    faults = [Fault(kind=kind, index=2, type="stuck", t_start=2.0),
              Fault(kind=kind, index=3, type="dead", t_start=3.0),
              Fault(kind=kind, index=4, type="bias_step", t_start=4.0, magnitude=big)]
    bank, H, t, o = _bank_run(kind, faults, seconds=6.5)
    _, _, _, healthy = _bank_run(kind, [], seconds=2.0, seed=22)
    sig = _sigma_from_parity(H, healthy.value)
    fm = FaultManager(bank.axes, kind, sig, 0.01, FdiConfig(pfa=1e-7), resolution=bank.lsb / 10,
                      full_scale=bank.lsb * bank.code_max)
    out = fm.process(o.value, t=t, status=(o.status & STATUS_DEAD) != 0,
                     saturated=(o.status & STATUS_SATURATED) != 0)
    mask = out.mask(6)
    assert not mask[t < 2.0].any()
    delays = {}
    for k, t0 in ((1, 2.0), (2, 3.0), (3, 4.0)):
        first = np.flatnonzero(mask[:, k] & (t > t0 - 1e-9))[0]
        delays[k + 1] = t[first] - t0
        assert t[first] - t0 <= 0.1 + 1e-9
        assert mask[first:, k].all(), "an excluded sensor must stay excluded"
    reasons = {e.sensor_number: e.reason for e in out.events}
    print(f"{kind}: σ = {sig:.3g}, exclusion delays (s) {delays}, reasons {reasons}, "
          f"figures: stuck {fm.figures()['stuck_delay_s']} s, false stuck "
          f"{fm.figures()['false_stuck_per_hour']:.2g}/h")
    assert reasons[2] in ("stuck", "dead") and reasons[3] in ("dead", "status")
    # saturation: masked at once, latched only after saturation_latch_s (2 s) — a healthy
    # sensor may saturate briefly in a manoeuvre; its clipped output is not "stuck"
    assert reasons[4] == "saturated"
    ev4 = next(e for e in out.events if e.sensor_number == 4)
    assert ev4.t - 4.0 == pytest.approx(2.0, abs=0.02)
    if kind == "accel":
        assert reasons[2] == "stuck"
    assert sorted(reasons) == [2, 3, 4] and fm.n_active == 3
    # fused output after the last exclusion: error at the level of the healthy modules
    # (noise, turn-on biases, scale factors); with the faulty modules it would be ≥ range
    xf, _ = ls_fuse(out.masked(o.value), bank.axes)
    xt = _bank_truth(kind, t)
    err = np.abs(xf - xt)[t > 4.2].max()
    xh, _ = ls_fuse(healthy.value, bank.axes)
    err_h = np.abs(xh - _bank_truth(kind, t[: len(xh)])).max()
    print(f"{kind}: max fused error after reconfiguration {err:.3g} (healthy 6 modules {err_h:.3g})")
    assert err < 4 * err_h


def test_no_false_stuck_on_healthy_modules():
    """60 s of healthy paper-preset gyros (noise ≈ 0.5 LSB per sample): no exclusion."""
    bank, H, t, o = _bank_run("gyro", [], seconds=60.0, seed=23)
    sig = _sigma_from_parity(H, o.value)
    fm = FaultManager(bank.axes, "gyro", sig, 0.01, FdiConfig(pfa=1e-7), resolution=bank.lsb / 10)
    out = fm.process(o.value, t=t)
    print(f"healthy 60 s: events {out.events}; false stuck rate design {fm.figures()['false_stuck_per_hour']:.2g}/h")
    assert out.events == [] and not np.any(out.excluded)


def test_nan_masked_immediately_and_latched_when_persistent():
    H = geo.axes("cone:5")
    rng = np.random.default_rng(13)
    z, x = _readings(rng, H, 200)
    z[50:53, 1] = np.nan  # transient: masked only in those epochs
    z[100:, 3] = np.nan  # persistent: latched after missing_latch_s
    cfg = FdiConfig(pfa=1e-7, missing_latch_s=0.2)
    fm = FaultManager(H, "gyro", SIG, DT, cfg)
    out = fm.process(z)
    m = out.mask(5)
    assert m[50:53, 1].all() and not m[53:, 1].any() and not m[:50].any()
    assert m[100:, 3].all()
    assert [(e.sensor, e.reason, e.epoch) for e in out.events] == [(3, "missing", 119)]
    assert np.all(out.alarm[50:53] & fdi.ALARM_SOFT)


# ------------------------------------------------------------------ online noise, selection

def test_noisy_sensor_dropped_when_identifiable():
    """Dodecahedron (N = 6, the noise variances identifiable from the parity): sensor 5's
    noise rises ×2.5 (variance ×6.25 > ratio 4) at t = 20 s; with parity-based isolation
    off, the online noise estimate excludes exactly that sensor after
    noise_tau·ln(5.25/2.25) + noise_persist ≈ 9.2 s (EW estimator crossing ratio 4, then the
    persistence). For the pyramid (N = 4, not identifiable: the estimate spreads the
    excess as |v_k|²-weighted ratios) a ×16 variance raises the noise alarm but excludes
    nothing."""
    rng = np.random.default_rng(14)
    for name, var_factor in (("dodecahedron", 6.25), ("pyramid", 16.0)):
        H = geo.axes(name)
        N = H.shape[0]
        m0, m1 = 2000, 3000
        z, _ = _readings(rng, H, m0 + m1)
        z[m0:, N - 2] += rng.normal(size=m1) * SIG * math.sqrt(var_factor - 1)
        cfg = FdiConfig(pfa=1e-7, isolate=False, cusum=False, noise_tau_s=5.0, noise_persist_s=5.0)
        fm = FaultManager(H, "gyro", SIG, DT, cfg)
        assert fm.noise.identifiable == (name == "dodecahedron")
        out = fm.process(z[:m0])
        assert out.events == []
        outs = [fm.process(z[m0 + i:m0 + i + 100]) for i in range(0, m1, 100)]
        evs = [(j, e) for j, o in enumerate(outs) for e in o.events]
        noise_flag = any(np.any(o.alarm & fdi.ALARM_NOISE) for o in outs)
        if name == "dodecahedron":
            assert len(evs) == 1 and evs[0][1].sensor == N - 2 and evs[0][1].reason == "noise"
            t_ex = (evs[0][0] * 100 + evs[0][1].epoch + 1) * DT
            expect = 5.0 * math.log(5.25 / 2.25) + 5.0
            print(f"noisy sensor excluded after {t_ex:.2f} s (expected ≈ {expect:.2f} s)")
            assert 0.7 * expect < t_ex < 1.3 * expect
        else:
            ratio = fm.noise.ratio
            print(f"pyramid: noise alarm {noise_flag}, exclusions {len(evs)}, ratios {ratio.round(2)}")
            assert evs == [] and noise_flag
            # the observable combination Σ|v_k|² d_k is right (truth: 1 + 15·|v_4|²)
            vn2 = geo.parity_norms(H) ** 2
            assert np.sum(vn2 * ratio) == pytest.approx(np.sum(vn2) + 15 * vn2[N - 2], rel=0.25)


# ------------------------------------------------------------------ interfaces

def test_fdi_bits_follow_conventions():
    ex = np.array([0b1, 0b1010, 0])
    assert list(fdi.fdi_word(ex, "gyro")) == [1, 0b1010, 0]  # gyro k → bit k−1
    assert list(fdi.fdi_word(ex, "accel")) == [1 << 16, (1 << 17) | (1 << 19), 0]  # accel k → bit 15+k


def test_config_refuses_unknown_keys():
    from redins.core.config import validate

    with pytest.raises(ConfigError, match=r"cfg.toml: key 'pfa_typo'"):
        validate(FdiConfig, {"pfa_typo": 1e-3}, "cfg.toml")
    with pytest.raises(ConfigError, match=r"key 'pfa'"):
        validate(FdiConfig, {"pfa": 2.0}, "cfg.toml")


def test_cusum_design_matches_siegmund_and_simulation():
    """The designed threshold gives the requested ARL in Siegmund's formula, and a direct
    simulation of the in-control one-sided CUSUM (Poisson bound) agrees with it."""
    nu, h, _ = fdi.cusum_design(0.01, 2000.0)
    assert fdi.siegmund_arl(nu, h) == pytest.approx(2000.0, rel=1e-8)
    rng = np.random.default_rng(15)
    y = rng.normal(size=2_000_000)
    # the manager's kernel is tested elsewhere; a compact numba loop checks the formula
    from numba import njit

    @njit
    def run(y, nu, h):
        s, a = 0.0, 0
        for v in y:
            s = max(0.0, s + v - nu)
            if s > h:
                a += 1
                s = 0.0
        return a

    alarms = run(y, nu, h)
    expect = y.size / 2000.0
    print(f"CUSUM ν = {nu:.3f}, h = {h:.2f}: {alarms} alarms, Siegmund predicts {expect:.0f}")
    assert abs(alarms - expect) < 0.15 * expect


def test_block1_fuses_both_kinds_and_reports_fdi_bits():
    """Block1 end to end on noise-free readings: a gyro step on module 3 and an
    accelerometer step on module 1 are excluded, the fused outputs equal the truth, and the
    fdi word has gyro 3 → bit 2 and accel 1 → bit 16 from the exclusion epochs on."""
    H = geo.axes("cone:6")
    rng = np.random.default_rng(16)
    m = 300
    w = rng.normal(size=(m, 3))
    f = rng.normal(size=(m, 3)) + [0, 0, -9.8]
    zg, za = w @ H.T, f @ H.T
    zg[100:, 2] += 0.1
    za[150:, 0] += 1.0
    for mode in ("ls", "wls", "kalman"):
        b1 = fdi.Block1(H, H, 1e-3, 1e-2, DT, FdiConfig(cusum=False), FdiConfig(cusum=False), fusion=mode)
        if mode == "kalman":  # noise-free readings: a filter that trusts them fully
            b1.kf_g.r[:] = 1e-18
            b1.kf_a.r[:] = 1e-18
            assert np.all(b1.fm_g.sig2 == 1e-6)  # the filter owns its copy
        out = b1.process(zg, za)
        assert [e.sensor for e in out.gyro.events] == [2] and [e.sensor for e in out.accel.events] == [0]
        assert np.all(out.fdi[:100] == 0) and np.all(out.fdi[100:150] == 1 << 2)
        assert np.all(out.fdi[150:] == (1 << 2) | (1 << 16))
        tol = 1e-9 if mode != "kalman" else 1e-6
        assert np.abs(out.w - w).max() < tol and np.abs(out.f - f).max() < tol * 10


def test_realistic_modules_no_false_alarms_and_slow_sigma_needed():
    """Paper-preset gyros with all their errors (flicker bias instability, rate random walk,
    1st-order filter, 1000 ppm scale factor, 1 mrad misalignment), 6 axes, slow motion,
    300 s: the default manager raises no alarm and excludes nothing. The standardised
    residual is not white (slow content ≈ 0.1σ): a CUSUM designed for white residuals
    (slow_sigma = 0, ν ≈ 0.17) false-alarms on the same data, which is why ν ≥ 5·slow_sigma."""
    bank, H, t, o = _bank_run("gyro", [], seconds=300.0, seed=31)
    sig = _sigma_from_parity(H, o.value[:3000])
    res = {}
    for slow in (0.1, 0.0):
        cfg = FdiConfig(sf_sigma=1e-3, misalignment_sigma=1e-3, slow_sigma=slow, isolate=slow > 0)
        fm = FaultManager(bank.axes, "gyro", sig, 0.01, cfg, resolution=bank.lsb / 10)
        out = fm.process(o.value, t=t)
        res[slow] = (int(np.count_nonzero(out.alarm & fdi.ALARM_CHI2)),
                     int(np.count_nonzero(out.alarm & fdi.ALARM_CUSUM)), len(out.events),
                     float(fm.figures()["cusum_nu"][0]))
    print(f"realistic gyros, 300 s: (χ² alarms, CUSUM alarm epochs, exclusions, ν) = {res}")
    assert res[0.1][:3] == (0, 0, 0)
    assert res[0.0][1] > 0


def test_block1_ls_output_is_the_wls_of_the_masked_readings():
    """Block1 (fusion "ls") in blocks with faults, NaN and status flags: per block, the
    fused outputs are bit for bit the WLS (configured σ) of FdiBlock.masked readings, the
    masked readings are NaN exactly where FdiBlock.mask says, and the noise estimates are
    those of an OnlineNoise fed the masked readings of each sensor set in force."""
    from redins.nav.fusion import wls_fuse

    H = geo.axes("cone:6")
    rng = np.random.default_rng(31)
    m = 4000
    w = np.cumsum(rng.normal(0, 1e-3, (m, 3)), axis=0)
    zg = w @ H.T + rng.normal(0, SIG, (m, 6))
    za = zg[:, ::-1] * 10.0
    zg[2500:, 4] += 0.02
    zg[100:130, 1] = np.nan
    st = np.zeros((m, 6), bool)
    st[3000:3050, 0] = True
    b1 = fdi.Block1(H, H, SIG, 10 * SIG, DT, FdiConfig(), FdiConfig())
    n_ev = 0
    for a in range(0, m, 1000):
        s = slice(a, a + 1000)
        out = b1.process(zg[s], za[s], np.arange(a, a + 1000) * DT, status_gyro=st[s])
        for z, o, f, fm in ((zg[s], out.gyro, out.w, b1.fm_g), (za[s], out.accel, out.f, b1.fm_a)):
            zm = o.masked(z)
            assert np.array_equal(np.isnan(zm), o.mask(6) | np.isnan(z))
            assert np.array_equal(zm[~np.isnan(zm)], z[~np.isnan(zm)])
            assert np.array_equal(f, wls_fuse(zm, H, fm.sig2)[0], equal_nan=True)
            n_ev += len(o.events)
    assert n_ev >= 1 and b1.fm_g.latched[4]


# ---------------------------------------------------------------- the kernel's steps, one by one

def _parity_of(z, H, sig2, use, leak=False, ksf2=0.0, kmis2=0.0):
    """z through the kernel's parity steps alone: static solve (a fresh normal_solve, then
    the kept-inverse step on the same set, which must give the same bits), residual with
    the leakage re-weighting, statistic."""
    n = H.shape[0]
    w0 = 1.0 / sig2
    x0, ninv0, mkk = np.empty(3), np.empty((3, 3)), np.empty(n)
    assert normal_solve(z, H, w0, use, x0, ninv0)
    x_fresh = x0.copy()
    x0[:] = np.nan
    fdi._static_solve(z, use, w0[:, None] * H, ninv0, x0)
    assert np.array_equal(x0, x_fresh)
    r0, r, d, wd, xe, ninv = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(3), np.empty((3, 3))
    lmax = fdi._inflated_residual(z, use, H, sig2, x0, leak, ksf2, kmis2, r0, d, wd)
    refit = leak and lmax > 0.0
    if refit:
        normal_solve(r0, H, wd, use, xe, ninv)
    fdi._fit_residual(r0, use, H, refit, xe, ninv0, r, ninv)
    s = fdi._parity_stat(r, wd, use, H, ninv, 1.0, mkk)
    return s, mkk, d, x0


def test_parity_step_equals_closed_form():
    """The parity χ² of a reading vector, from the kernel's step functions alone, equals
    the closed forms: z'(I − H(H'H)⁻¹H')z/σ² for equal σ, p'(V'DV)⁻¹p with p = V'z for a
    parity basis V (SVD null space of H') and unequal σ, on a subset of the sensors, and
    with the leakage inflation D = σ² + κ²σ_sf²(h·x̂)² + κ²σ_mis²(|x̂|² − (h·x̂)²); the
    diagonal M_kk of the residual weight matches too."""
    from scipy.linalg import null_space

    rng = np.random.default_rng(21)
    n = 6
    H = _random_H(rng, n)
    use = np.ones(n, bool)
    for _ in range(5):
        z = rng.normal(size=n)
        sig = 0.3  # equal σ: the projector form
        s, mkk, _, _ = _parity_of(z, H, np.full(n, sig ** 2), use)
        P = np.eye(n) - H @ np.linalg.inv(H.T @ H) @ H.T
        assert s == pytest.approx(z @ P @ z / sig ** 2, rel=1e-11)
        assert np.allclose(mkk, np.diag(P) / sig ** 2, rtol=1e-11)
        sig2 = rng.uniform(0.5, 2.0, n) ** 2  # unequal σ, and a subset (sensor 2 masked)
        for u in (use, np.array([True, True, False, True, True, True])):
            s, mkk, _, _ = _parity_of(z, H, sig2, u)
            V = null_space(H[u].T)  # (n_use, n_use − 3), orthonormal
            p = V.T @ z[u]
            assert s == pytest.approx(p @ np.linalg.solve(V.T @ np.diag(sig2[u]) @ V, p), rel=1e-10)
            W = np.diag(1 / sig2[u])
            M = W - W @ H[u] @ np.linalg.inv(H[u].T @ W @ H[u]) @ H[u].T @ W
            assert np.allclose(mkk[u], np.diag(M), rtol=1e-10) and np.all(mkk[~u] == 0.0)
        # leakage: D from the static estimate x̂ (large readings, so the leak dominates)
        zl = 50.0 * z + H @ np.array([30.0, -20.0, 10.0])
        ksf2, kmis2 = (3 * 2e-3) ** 2, (3 * 1e-3) ** 2
        s, _, d, x0 = _parity_of(zl, H, sig2, use, True, ksf2, kmis2)
        x_ref = np.linalg.solve(H.T @ (H / sig2[:, None]), H.T @ (zl / sig2))
        assert np.allclose(x0, x_ref, rtol=1e-12)
        hx = H @ x_ref
        D = sig2 + ksf2 * hx ** 2 + kmis2 * (x_ref @ x_ref - hx ** 2)
        assert np.allclose(d, D, rtol=1e-12)
        W = np.diag(1 / D)
        M = W - W @ H @ np.linalg.inv(H.T @ W @ H) @ H.T @ W
        assert s == pytest.approx(zl @ M @ zl, rel=1e-8)
    print(f"parity step: last s = {s:.6g} (closed form {zl @ M @ zl:.6g})")


def test_cusum_step_equals_hand_recursion():
    """The CUSUM step on a known sequence gives the values of the recursion
    S⁺ ← max(0, S⁺ + y − ν), S⁻ ← max(0, S⁻ − y − ν) worked out by hand (ν = 0.5, h = 2),
    with y = (W r)_k/sqrt(M_kk) = 4r/2; an unused sensor and one without a testable
    residual (M_kk ≈ 0) are left untouched."""
    y = [1.0, 1.0, 1.0, -2.0, 0.0, 2.0, 2.0]
    sp_hand = [0.5, 1.0, 1.5, 0.0, 0.0, 1.5, 3.0]
    sm_hand = [0.0, 0.0, 0.0, 1.5, 1.0, 0.0, 0.0]
    alarm_hand = [False] * 6 + [True]  # 3.0 > h = 2 at the last epoch only
    n = 3
    wd = np.full(n, 4.0)
    mkk = np.array([4.0, 4.0, 1e-15])  # sensor 2: no testable residual
    use = np.array([True, False, True])
    cs = np.zeros((fdi._NCS, n))
    cs[fdi._CS_NU], cs[fdi._CS_HC] = 0.5, 2.0
    sf = np.zeros((fdi._NSF, n))
    sp, sm = sf[fdi._SF_SP], sf[fdi._SF_SM]
    sp[1] = sm[1] = sp[2] = 7.0  # must stay as they are
    for yk, a, b, al in zip(y, sp_hand, sm_hand, alarm_hand):
        r = np.full(n, yk / 2.0)  # y = r·w/sqrt(M_kk) = 2r
        assert fdi._cusum_step(r, wd, mkk, use, 1.0, cs, sf) is al
        assert sp[0] == a and sm[0] == b
        assert sp[1] == sm[1] == sp[2] == 7.0 and sm[2] == 0.0
    # the baseline's variance factor standardises too: y = 2r/sqrt(1 + v)
    sp[:] = sm[:] = 0.0
    fdi._cusum_step(np.full(n, 1.5), wd, mkk, use, 4.0, cs, sf)  # y = 3/2
    assert sp[0] == 1.0 and sm[0] == 0.0


def test_baseline_step_is_the_running_mean_then_exponential():
    """The baseline step on its own: fed the residual of the baseline-corrected readings
    (r0 = r − r̄, as the kernel does), it is the running mean of the raw residuals r over
    the first epochs (gain 1/n, variance factor v = 1/n), then the fixed gain λ
    (r̄ += λ·r0, v → (1 − λ)²v + λ²); frozen by an alarm, a leak or a moving CUSUM."""
    n = 4
    lam = 0.2
    cs = np.zeros((fdi._NCS, n))
    cs[fdi._CS_HC] = 10.0
    sf = np.zeros((fdi._NSF, n))
    rbase, r_last, sp = sf[fdi._SF_RBASE], sf[fdi._SF_RLAST], sf[fdi._SF_SP]
    ist, fst = np.zeros(9, np.int64), np.zeros(1)
    use = np.array([True, True, True, False])
    vals = [np.array([1.0, -2.0, 4.0, 9.0]), np.array([3.0, 0.0, 1.0, 9.0]), np.array([2.0, 5.0, -4.0, 9.0])]

    def step(r0, suspicious=False):  # as the kernel calls the two steps (baseline used, CUSUM on)
        moving = fdi._baseline_watch(r0, use, True, cs, sf)
        if not (suspicious or moving):
            fdi._baseline_update(r0, use, lam, sf, ist, fst)

    for j, v in enumerate(vals, 1):
        step(np.where(use, v - rbase, 0.0))
        mean = np.mean(vals[:j], axis=0)
        assert np.allclose(rbase[:3], mean[:3], rtol=1e-15) and rbase[3] == 0.0
        assert fst[0] == pytest.approx(1.0 / j, rel=1e-15) and ist[fdi._I_NBASE] == j
    step(np.where(use, vals[0] - rbase, 0.0))  # 1/4 > 1/5: still the running mean
    assert np.allclose(rbase[:3], np.mean(vals + [vals[0]], axis=0)[:3], rtol=1e-15)
    b4, v4 = rbase.copy(), fst[0]
    assert v4 == pytest.approx(0.25, rel=1e-15)
    r0 = np.where(use, vals[1] - rbase, 0.0)  # fifth epoch: λ = max(1/5, 0.2)
    step(r0)
    assert np.allclose(rbase[:3], b4[:3] + lam * r0[:3], rtol=1e-15)
    assert np.allclose(rbase[:3], (1 - lam) * b4[:3] + lam * vals[1][:3], rtol=1e-14)
    assert fst[0] == pytest.approx((1 - lam) ** 2 * v4 + lam ** 2, rel=1e-15)
    # frozen: suspicious (an alarm, a leak), or a CUSUM above a quarter of its threshold
    frozen = rbase.copy()
    r0 = np.where(use, vals[2] - rbase, 0.0)
    step(r0, suspicious=True)
    sp[1] = 3.0  # > 0.25 · 10
    step(r0)
    assert np.array_equal(rbase, frozen)
    assert np.allclose(r_last[:3], vals[2][:3]) and r_last[3] == 0.0  # r_last still kept


def test_signal_check_steps_latch_a_dead_sensor_after_its_run():
    """The signal-check steps on their own: a sensor reading exactly zero is latched out
    (R_DEAD) at the k_dead-th epoch, not before; an epoch without any reading neither
    extends nor resets the missing runs; the latch is refused (floor) when the rest could
    not determine the 3-axis vector."""
    n = 5
    H = _random_H(np.random.default_rng(5), n)
    k_dead = 5
    cs = np.zeros((fdi._NCS, n))
    cs[fdi._CS_FULL] = np.inf
    ks = np.zeros((fdi._NKS, n), np.int64)
    ks[fdi._KS_DEAD], ks[fdi._KS_STUCK] = k_dead, fdi.K_NEVER
    ci = np.zeros(fdi._NCI, np.int64)
    ci[fdi._CI_STATUS], ci[fdi._CI_MISSING], ci[fdi._CI_SAT] = 10**6, 3, 10**6
    sb = np.zeros((fdi._NSB, n), bool)
    sk = np.zeros((fdi._NSK, n), np.int64)
    sf = np.zeros((fdi._NSF, n))
    latched, ev = sb[fdi._SB_LATCHED], sk[fdi._SK_EVENT]
    soft = np.zeros(n, bool)
    flags = np.zeros((1, n), np.uint8)

    def epoch(z):
        act = ~latched
        ev[:] = 0
        z = np.asarray(z, float)[None, :]
        nsoft = fdi._signal_runs(z, flags, 0, act, cs, sb, sk, sf, soft)
        nev, floor = fdi._signal_latch(z, 0, H, act, ks, ci, latched, sk)
        return nsoft, nev, floor

    rng = np.random.default_rng(3)
    for i in range(k_dead):
        z = rng.normal(size=n)
        z[2] = 0.0
        nsoft, nev, floor = epoch(z)
        assert nsoft == 0 and not floor and nev == (1 if i == k_dead - 1 else 0)
    assert latched.tolist() == [False, False, True, False, False] and ev[2] == fdi.R_DEAD
    # an input gap (no reading at all) twice: the missing runs stay at 0; then sensor 0 alone
    # missing for k_missing = 3 epochs: latched R_MISSING
    for z0 in ([np.nan] * 5, [np.nan] * 5):
        epoch(z0)
        assert sk[fdi._SK_MISSING, 0] == 0
    for z0 in ([np.nan, 1.0, 0.5, 2.0, 3.0], [np.nan, 1.1, 0.5, 2.1, 3.1], [np.nan, 1.2, 0.5, 2.2, 3.2]):
        nsoft, nev, floor = epoch(z0)
        assert nsoft == 1
    assert nev == 1 and ev[0] == fdi.R_MISSING and sk[fdi._SK_MISSING, 0] == 3
    # three sensors left of five: excluding another would lose the 3-axis vector
    for _ in range(k_dead):
        nsoft, nev, floor = epoch([0.3, 0.0, 0.1, 0.2, 0.4])
    assert nev == 0 and floor and not latched[1]


def test_state_rows_are_the_kernel_arrays_and_survive_a_deepcopy():
    """FaultManager's state attributes are rows of the kernel's arrays: a write through
    the attribute reaches the kernel's array, an assignment copies in, and a deep copy
    (the chain's solution separation copies managers) keeps the link in the copy."""
    import copy

    fm = FaultManager(_random_H(np.random.default_rng(2), 5), "gyro", 1e-3, 0.01)
    fm.latched[3] = True
    assert fm._sb[fdi._SB_LATCHED, 3]
    fm.rbase = np.arange(5.0)
    assert np.array_equal(fm._sf[fdi._SF_RBASE], np.arange(5.0))
    g = copy.deepcopy(fm)
    g.sp[1] = 2.5
    assert g._sf[fdi._SF_SP, 1] == 2.5 and fm.sp[1] == 0.0


def test_fdi_kernel_epoch_loop_has_no_reference_counting():
    """The kernel's steps are inlined into its epoch loop without reference counting: in
    the optimised LLVM IR of a fresh compile every NRT_incref of ``_fdi_kernel`` is in its
    entry block (the arguments and the scratch arrays, once per call), none inside the
    loop. A step that breaks the rules above ``fdi._step`` (an array touched on one path
    only, e.g. after an early return; a call that can raise) leaves an atomic
    incref/decref pair per array per epoch, which made the first split of the kernel
    ≈ 1.8× slower. (An early ``return False`` in ``_pending_step`` before its loop over
    the sensors leaves 4 increfs in the loop: this test fails on it.)"""
    import re

    from numba import njit

    kernel = njit(error_model="numpy")(fdi._fdi_kernel.py_func)  # not cached: IR available
    fm = FaultManager(_random_H(np.random.default_rng(1), 5), "gyro", 1e-3, 0.01, FdiConfig(sf_sigma=1e-4))
    z = np.random.default_rng(0).normal(0.0, 1e-3, (5, 5))
    args = (0, z, np.zeros(z.shape, np.uint8), fm.h, fm.M0, fm._thr, fm._cs, fm._ks, fm._cf, fm._ci,
            fm._sb.copy(), fm._sk.copy(), fm._sf.copy(), fm.ist.copy(), fm.fst.copy(),
            np.empty((fdi._NOUT, 5), np.int64), np.empty(5))
    assert kernel(*args) == (5, 0)
    ir = next(iter(kernel.inspect_llvm().values()))
    defs = [(re.match(r"[^@]*@([\w.$]+)\(", f).group(1), f) for f in ir.split("\ndefine ")[1:]]
    bodies = [f for name, f in defs if "_fdi_kernel" in name and "cpython" not in name and "cfunc" not in name]
    assert len(bodies) == 1
    blocks = re.split(r"\n(?=[\w.$-]+:)", bodies[0].split("\n}", 1)[0])[1:]  # [0]: the signature
    n_entry = blocks[0].count("@NRT_incref(")
    n_loop = sum(b.count("@NRT_incref(") for b in blocks[1:])
    print(f"NRT_incref: {n_entry} in the entry block, {n_loop} elsewhere")
    assert n_entry > 0 and n_loop == 0
