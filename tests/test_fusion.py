"""Block-1 fusion (nav/fusion.py): LS, WLS with online noise estimates, Kalman
complexing — against analytic truths (exact algebra on noise-free data, the BLUE
covariance, the steady-state Riccati solution, χ² bounds on estimation errors)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are
from scipy.stats import chi2

from redins.geometry import axes as geo
from redins.nav.fusion import (
    KalmanConfig,
    KalmanFusion,
    OnlineNoise,
    ls_fuse,
    parity_embedded,
    wls_fuse,
    wls_fuse_static,
)
from redins.core.errors import LogFormatError

DT = 0.01


def _random_H(rng, n):
    H = rng.normal(size=(n, 3))
    return H / np.linalg.norm(H, axis=1)[:, None]


def _batch_se(d, nb=50):
    """Standard error of the mean of a (possibly autocorrelated) series by batch means."""
    b = d[: (d.size // nb) * nb].reshape(nb, -1).mean(axis=1)
    return b.std(ddof=1) / math.sqrt(nb)


# ------------------------------------------------------------------ noise-free → truth

@pytest.mark.parametrize("n", [3, 4, 5, 6, 7, 8])
def test_noise_free_readings_give_the_true_vector(n):
    """LS, WLS (fixed, per-epoch and online variances) and the Kalman filter return the true
    vector from noise-free readings, for random axes; also with one reading missing."""
    rng = np.random.default_rng(100 + n)
    H = _random_H(rng, n)
    m = 200
    x = rng.normal(size=(m, 3))
    z = x @ H.T
    xl, used = ls_fuse(z, H)
    assert np.allclose(xl, x, atol=1e-12) and np.all(used == n)
    var = rng.uniform(0.5, 2.0, n) * 1e-6
    assert np.allclose(wls_fuse(z, H, var)[0], x, atol=1e-12)
    assert np.allclose(wls_fuse(z, H, rng.uniform(0.5, 2.0, (m, n)))[0], x, atol=1e-12)
    on = OnlineNoise(H, var, DT, tau=1.0)
    assert np.allclose(wls_fuse(z, H, noise=on)[0], x, atol=1e-12)
    if n >= 4:
        zm = z.copy()
        zm[::3, 1] = np.nan
        assert np.allclose(wls_fuse(zm, H, var)[0], x, atol=1e-12)
    # Kalman: a constant vector is returned at once (flat rate prior, zero-mean biases)
    kf = KalmanFusion(H, var, KalmanConfig(rate_psd=1.0, rate_sigma0=100.0, bias_sigma0=1e-3))
    xk, sk = kf.step_block(np.tile(z[0], (50, 1)), DT)
    assert np.abs(xk - x[0]).max() <= 1e-7 * np.linalg.norm(x[0])
    # a moving vector is tracked exactly when the readings are (almost) noise-free
    kf = KalmanFusion(H, np.full(n, 1e-18), KalmanConfig(rate_psd=1.0, rate_sigma0=100.0, bias_sigma0=1e-3))
    xk, _ = kf.step_block(z, DT)
    assert np.abs(xk - x).max() <= 1e-6


def test_wls_is_blue_and_matches_its_covariance():
    """Unequal noise: the WLS error has E|e|² = trace((HᵀWH)⁻¹) (within 5 standard errors
    of the χ²-type sum) and is below LS's trace(A diag(σ²) Aᵀ)."""
    rng = np.random.default_rng(1)
    H = geo.axes("cone:5")
    sig = np.array([1.0, 3.0, 1.0, 0.5, 2.0]) * 1e-3
    m = 200_000
    x = rng.normal(size=(m, 3))
    z = x @ H.T + rng.normal(size=(m, 5)) * sig
    P = geo.wls_covariance(H, sig ** 2)
    A = geo.ls_pinv(H)
    P_ls = (A * sig ** 2) @ A.T
    e_w = wls_fuse(z, H, sig ** 2)[0] - x
    e_l = ls_fuse(z, H)[0] - x
    se = math.sqrt(2 * np.trace(P @ P) / m)
    print(f"WLS E|e|² {np.mean(np.sum(e_w**2, 1)):.4g} (analytic {np.trace(P):.4g}), "
          f"LS {np.mean(np.sum(e_l**2, 1)):.4g} (analytic {np.trace(P_ls):.4g})")
    assert abs(np.mean(np.sum(e_w ** 2, 1)) - np.trace(P)) < 5 * se
    assert np.trace(P) < 0.8 * np.trace(P_ls)
    assert abs(np.mean(np.sum(e_l ** 2, 1)) - np.trace(P_ls)) < 5 * math.sqrt(2 * np.trace(P_ls @ P_ls) / m)


def test_wls_fuse_interface():
    H = geo.axes("pyramid")
    z = np.ones((4, 4))
    with pytest.raises(ValueError):
        wls_fuse(z, H)  # neither var nor noise
    with pytest.raises(ValueError):
        wls_fuse(z, H, np.ones(3))
    with pytest.raises(LogFormatError):
        wls_fuse(np.ones((4, 5)), H, np.ones(5))
    x, used = wls_fuse(z, H, np.array([1.0, 0.0, 1.0, 1.0]))  # zero variance: not usable
    assert np.all(used == 3)
    x, used = wls_fuse(np.full((2, 4), np.nan), H, np.ones(4))
    assert np.all(np.isnan(x)) and np.all(used == 0)


# ------------------------------------------------------------------ online noise

def test_online_noise_converges_to_the_true_variances():
    """Dodecahedron (identifiable): unequal true σ, prior all equal, constant turn-on biases
    of 5σ: the time-averaged estimates are within 5 % of the true variances (the EW
    estimator is centred, so biases do not count as noise)."""
    rng = np.random.default_rng(2)
    H = geo.axes("dodecahedron")
    true = np.array([1.0, 1.5, 0.8, 1.0, 2.0, 1.2]) ** 2 * 1e-6
    m = 200_000
    z = rng.normal(size=(m, 3)) @ H.T + rng.normal(size=(m, 6)) * np.sqrt(true) + 5e-3 * rng.normal(size=6)
    on = OnlineNoise(H, np.full(6, 1e-6), DT, tau=10.0)
    assert on.identifiable
    v = on.update(z)
    est = v[20_000:].mean(axis=0)
    print(f"online noise / truth: {(est / true).round(3)}")
    assert np.all(np.abs(est / true - 1) < 0.05)


def test_online_noise_unidentifiable_keeps_the_observable_combination():
    """Pyramid (N = 4): only Σ|v_k|²d_k is observable; the estimate reproduces it (within
    3 %) and leaves the unseen directions at the prior (all four ratios equal for equal
    |v_k| and an equal prior)."""
    rng = np.random.default_rng(3)
    H = geo.axes("pyramid")
    true = np.array([1.0, 4.0, 1.0, 1.0]) * 1e-6
    m = 100_000
    z = rng.normal(size=(m, 3)) @ H.T + rng.normal(size=(m, 4)) * np.sqrt(true)
    on = OnlineNoise(H, np.full(4, 1e-6), DT, tau=10.0)
    assert not on.identifiable
    est = on.update(z)[20_000:].mean(axis=0)
    vn2 = geo.parity_norms(H) ** 2
    print(f"pyramid: Σ|v|²d estimated {np.sum(vn2 * est):.4g}, true {np.sum(vn2 * true):.4g}")
    assert np.sum(vn2 * est) == pytest.approx(np.sum(vn2 * true), rel=0.03)
    assert np.ptp(est) < 1e-3 * est.mean()


def test_online_noise_survives_reconfiguration():
    """cone:8 → exclude sensor 0 → 7 sensors (still identifiable). The EW recursion is linear
    in p p̄ᵀ and the new parity is p' = T p, so the carried-over state must equal that of a
    fresh 7-sensor estimator fed the same data (its different initial state is forgotten
    after m ≫ τ/dt epochs: (1 − λ)^m ≈ e^−10). The carried estimate is also right at once:
    within 20 % (≈ 5σ of the instantaneous scatter at τ = 60 s) of the truth."""
    rng = np.random.default_rng(4)
    H = geo.axes("cone:8")
    true = np.linspace(0.5, 2.0, 8) ** 2 * 1e-6
    m = 60_000
    z = rng.normal(size=(m, 3)) @ H.T + rng.normal(size=(m, 8)) * np.sqrt(true)
    act = np.ones(8, bool)
    act[0] = False
    on = OnlineNoise(H, np.full(8, 1e-6), DT, tau=60.0)
    on.update(z)
    on.reconfigure(act)
    fresh = OnlineNoise(H, np.full(8, 1e-6), DT, tau=60.0, active=act)
    fresh.update(z)
    assert on.identifiable and fresh.identifiable
    assert np.allclose(on.S, fresh.S, rtol=1e-6, atol=0) and np.allclose(on.pm, fresh.pm, rtol=1e-6, atol=1e-12)
    assert np.allclose(on.variances, fresh.variances, rtol=1e-6)
    r = on.variances[1:] / true[1:]
    print(f"after reconfiguration: ratios {r.round(3)}")
    assert np.all(np.abs(r - 1) < 0.2)


def test_wls_with_online_weights_reaches_the_blue():
    """One sensor 3× noisier: WLS weighted by the online estimates has the BLUE variance
    (within 10 %), clearly below LS."""
    rng = np.random.default_rng(5)
    H = geo.axes("dodecahedron")
    sig = np.full(6, 1e-3)
    sig[2] = 3e-3
    m = 100_000
    x = rng.normal(size=(m, 3))
    z = x @ H.T + rng.normal(size=(m, 6)) * sig
    on = OnlineNoise(H, np.full(6, 1e-6), DT, tau=5.0)
    e = (wls_fuse(z, H, noise=on)[0] - x)[5000:]
    e_ls = (ls_fuse(z, H)[0] - x)[5000:]
    blue = np.trace(geo.wls_covariance(H, sig ** 2))
    print(f"E|e|²: online WLS {np.mean(np.sum(e**2, 1)):.4g}, BLUE {blue:.4g}, LS {np.mean(np.sum(e_ls**2, 1)):.4g}")
    assert np.mean(np.sum(e ** 2, 1)) < 1.1 * blue
    assert np.mean(np.sum(e ** 2, 1)) < 0.8 * np.mean(np.sum(e_ls ** 2, 1))


# ------------------------------------------------------------------ Kalman complexing

def _riccati_trace(H, sig2, q, dt):
    """Steady-state E|e|² of the filtered rate, biases left out: the x-subsystem
    x_{i+1} = x_i + w (Q = q·dt·I) observed through H with R = diag(σ²), from the DARE."""
    R = np.diag(sig2)
    Pm = solve_discrete_are(np.eye(3), H.T, q * dt * np.eye(3), R)
    P = Pm - Pm @ H.T @ np.linalg.solve(H @ Pm @ H.T + R, H @ Pm)
    return float(np.trace(P))


def _rw_truth(rng, m, q, dt, x0=None):
    steps = rng.normal(size=(m, 3)) * math.sqrt(q * dt)
    return (np.zeros(3) if x0 is None else x0) + np.cumsum(steps, axis=0)


@pytest.mark.parametrize("spec", ["orthogonal", "pyramid", "dodecahedron"])
def test_kalman_no_worse_than_ls_on_white_noise(spec):
    """N = 3, 4, 6, white noise, loose rate model (q·dt = 100σ²): the Kalman error is no
    larger than the LS error (paired difference of squared errors ≤ 3 standard errors), and
    equals the steady-state Riccati value within 4 standard errors."""
    rng = np.random.default_rng(6)
    H = geo.axes(spec)
    n = H.shape[0]
    s2 = 1e-6
    q = 100 * s2 / DT
    m = 60_000
    x = _rw_truth(rng, m, q, DT)
    z = x @ H.T + rng.normal(size=(m, n)) * math.sqrt(s2)
    kf = KalmanFusion(H, np.full(n, s2), KalmanConfig(rate_psd=q, rate_sigma0=1.0, bias_sigma0=1e-3 * math.sqrt(s2)))
    xk, _ = kf.step_block(z, DT)
    xl, _ = ls_fuse(z, H)
    ek = np.sum((xk - x) ** 2, 1)[1000:]
    el = np.sum((xl - x) ** 2, 1)[1000:]
    d = ek - el
    ric = _riccati_trace(H, np.full(n, s2), q, DT)
    print(f"{spec}: E|e|² Kalman {ek.mean():.4g} (Riccati {ric:.4g}), LS {el.mean():.4g}; "
          f"mean difference {d.mean():.3g} ± {_batch_se(d):.2g}")
    assert d.mean() <= 3 * _batch_se(d)
    assert abs(ek.mean() - ric) < 4 * _batch_se(ek)


def test_kalman_tight_dynamics_beats_ls():
    """Slow dynamics and a matching tight model (q·dt = 10⁻³σ²): the Kalman error equals the
    Riccati value (within 4 batch standard errors) and is far below LS."""
    rng = np.random.default_rng(7)
    H = geo.axes("dodecahedron")
    s2 = 1e-6
    q = 1e-3 * s2 / DT
    m = 100_000
    x = _rw_truth(rng, m, q, DT, x0=np.array([0.1, -0.2, 0.3]))
    z = x @ H.T + rng.normal(size=(m, 6)) * math.sqrt(s2)
    kf = KalmanFusion(H, np.full(6, s2), KalmanConfig(rate_psd=q, rate_sigma0=1.0, bias_sigma0=1e-6 * math.sqrt(s2)))
    xk, sk = kf.step_block(z, DT)
    ek = np.sum((xk - x) ** 2, 1)[5000:]
    el = np.sum((ls_fuse(z, H)[0] - x) ** 2, 1)[5000:]
    ric = _riccati_trace(H, np.full(6, s2), q, DT)
    print(f"tight model: E|e|² Kalman {ek.mean():.4g} (Riccati {ric:.4g}, filter σ² {np.sum(sk[-1]**2):.4g}), "
          f"LS {el.mean():.4g}")
    assert abs(ek.mean() - ric) < 4 * _batch_se(ek)
    assert ek.mean() < 0.1 * el.mean()


def test_kalman_observes_only_the_parity_part_of_the_biases():
    """Constant sensor biases (5σ): the parity part V b̂ converges to V b (χ² bound with
    the LS parity covariance σ²/m per component); the range part is not observed, so the
    rate estimate keeps the offset H⁺b like LS (within 5 standard errors)."""
    rng = np.random.default_rng(8)
    H = geo.axes("dodecahedron")
    s2 = 1e-6
    b = rng.normal(size=6) * 5e-3
    m = 40_000
    q = 100 * s2 / DT
    x = _rw_truth(rng, m, q, DT)
    z = x @ H.T + b + rng.normal(size=(m, 6)) * math.sqrt(s2)
    kf = KalmanFusion(H, np.full(6, s2), KalmanConfig(rate_psd=q, rate_sigma0=1.0, bias_sigma0=0.02))
    xk, _ = kf.step_block(z, DT)
    V = parity_embedded(H, np.ones(6, bool))
    e = V @ (kf.bias - b)
    stat = float(e @ e) * m / s2
    off = (xk - x)[m // 2:].mean(axis=0)
    Hb = geo.ls_pinv(H) @ b
    se = np.array([_batch_se((xk - x)[m // 2:, a]) for a in range(3)])
    print(f"parity-bias χ² {stat:.2f} (bound {chi2.isf(1e-6, 3):.1f}); rate offset {off} vs H⁺b {Hb}")
    assert stat < chi2.isf(1e-6, 3)
    assert np.all(np.abs(off - Hb) < 5 * se + 1e-3 * np.abs(Hb))
    assert np.allclose(kf.observable_bias(), V.T @ V @ kf.bias)


def test_kalman_skips_missing_readings():
    H = geo.axes("cone:5")
    x = np.tile([0.1, 0.2, 0.3], (100, 1))
    z = x @ H.T
    z[:, 2] = np.nan
    kf = KalmanFusion(H, np.full(5, 1e-8), KalmanConfig(rate_psd=1.0, rate_sigma0=10.0, bias_sigma0=1e-4))
    xk, _ = kf.step_block(z, DT)
    assert np.abs(xk[-1] - x[-1]).max() < 1e-6
    assert np.all(np.isfinite(kf.bias))


def test_kalman_config_refuses_unknown_keys():
    from redins.core.config import validate
    from redins.core.errors import ConfigError

    with pytest.raises(ConfigError, match=r"f.toml: key 'rate_pds'"):
        validate(KalmanConfig, {"rate_pds": 1.0}, "f.toml")
    assert KalmanConfig.rate_psd_for(2.0, 0.01) == pytest.approx(0.04)


def test_static_wls_with_exclusion_bits_equals_wls_on_masked_copy():
    """wls_fuse_static (fixed variances, exclusions as per-epoch bit masks) returns bit for bit
    what wls_fuse gives on a copy of the readings with the excluded ones set to NaN — also
    with NaN readings, unusable variances and epochs left with too few / degenerate axes;
    and the exact truth on noise-free readings wherever ≥ 3 spanning sensors remain."""
    rng = np.random.default_rng(77)
    for n in (4, 5, 6):
        H = _random_H(rng, n)
        if n > 4:
            H[-1] = H[0]  # a duplicate axis: some 3-subsets do not span 3-D
        m = 3000
        x = rng.normal(size=(m, 3))
        z = x @ H.T
        z[rng.random((m, n)) < 0.05] = np.nan
        excl = rng.integers(0, 1 << n, m) * (rng.random(m) < 0.3)
        excl[:500] = 0  # long runs of the same sensor set
        excl[500:900] = 0b10
        zm = z.copy()
        zm[((excl[:, None] >> np.arange(n)[None, :]) & 1).astype(bool)] = np.nan
        for var in (rng.uniform(0.5, 2.0, n) * 1e-6, np.r_[1e-6, 0.0, np.full(n - 2, 2e-6)]):
            xs, us = wls_fuse_static(z, H, var, excl)
            xw, uw = wls_fuse(zm, H, var)
            assert np.array_equal(xs, xw, equal_nan=True) and np.array_equal(us, uw)
            ok = np.isfinite(xs[:, 0])
            assert ok.sum() > m // 2 and np.allclose(xs[ok], x[ok], atol=1e-9)
        assert np.array_equal(wls_fuse_static(zm, H, var)[0], wls_fuse(zm, H, var)[0], equal_nan=True)


def test_static_wls_weights_cache_follows_the_variances():
    """wls_fuse_static derives the weights of a variance vector once (keyed by its
    values): a variance changed in place, or a new vector, gets its own weights — the
    same result as wls_fuse every time."""
    rng = np.random.default_rng(79)
    H = _random_H(rng, 5)
    z = rng.normal(size=(50, 3)) @ H.T + rng.normal(size=(50, 5)) * 1e-3
    var = np.full(5, 1e-6)
    for step in range(4):
        if step == 1:
            var[2] = 4e-6  # in place: the cache must not return the old weights
        elif step == 2:
            var[3] = 0.0  # unusable: that sensor drops out
        elif step == 3:
            var = np.array([1e-6, 2e-6, np.inf, 1e-6, 3e-6])
        xs, us = wls_fuse_static(z, H, var)
        xw, uw = wls_fuse(z, H, var)
        assert np.array_equal(xs, xw, equal_nan=True) and np.array_equal(us, uw)


def test_online_noise_with_exclusion_bits_equals_masked_copy():
    """OnlineNoise.update(z, excluded) is the update on a copy with the excluded readings
    set to NaN (bit for bit), estimates and carried state alike."""
    rng = np.random.default_rng(78)
    for n in (4, 6):
        H = _random_H(rng, n)
        var0 = rng.uniform(0.5, 2.0, n) * 1e-6
        z = rng.normal(size=(4000, 3)) @ H.T + rng.normal(size=(4000, n)) * np.sqrt(var0)
        z[rng.random(z.shape) < 0.01] = np.nan
        excl = np.where(rng.random(4000) < 0.1, rng.integers(1, 1 << n, 4000), 0)
        zm = z.copy()
        zm[((excl[:, None] >> np.arange(n)[None, :]) & 1).astype(bool)] = np.nan
        a, b = OnlineNoise(H, var0, DT, tau=1.0), OnlineNoise(H, var0, DT, tau=1.0)
        for s in (slice(0, 1500), slice(1500, 4000)):
            assert np.array_equal(a.update(z[s], excl[s]), b.update(zm[s]))
        assert np.array_equal(a.variances, b.variances) and np.array_equal(a.S, b.S)
