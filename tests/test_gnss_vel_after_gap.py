"""The first GNSS velocity fix after an outage, velocity noise estimated (issue 18, NaveGo's
gap drift): its R is the fixes' own variance, measured from the innovations with the fixes
taken as white, not the adapted scale (learnt on the regular fixes' nominal σ_w² +
σ_gm²·2τ/Δt) times the nominal of an isolated sample σ_w² + σ_gm², 54× smaller at 5 Hz.
Checked by the scalar Kalman formula: the R implied by the posterior variance of the fix
against the prior variance of the same filter without it, against the variance of the
simulated fixes (white, σ 0.05 m/s: the independent truth); with the noise configured the
isolated sample's nominal, as before."""

from __future__ import annotations

import math

import numpy as np
import pytest

from redins.core import earth
from redins.nav.ekf import EKFConfig, NavFilter
from redins.nav.types import InitialState

LAT, LON, ALT = math.radians(47.0), math.radians(8.0), 500.0
DT, EVERY = 0.01, 20  # 100 Hz epochs, a 5 Hz receiver
T_FIXES, T_GAP = 120.0, 60.0  # regular fixes, then an outage longer than 2τ (40 s)
SIGMA = 0.05  # m/s, the simulated fixes' white error


def _sigma_vn_at_end(cfg: EKFConfig, with_last: bool) -> float:
    """σ_vn (m/s) at the last epoch of a filter at rest: 5 Hz velocity fixes with white
    errors for T_FIXES, none for T_GAP, then (``with_last``) one fix at the last epoch."""
    n_fix = int(round(T_FIXES / DT))
    n = n_fix + int(round(T_GAP / DT)) + 1
    init = InitialState(0.0, LAT, LON, ALT, np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))
    g = earth.gravity(LAT, ALT)
    dv = np.tile([0.0, 0.0, -g * DT], (n, 1))
    gvel = np.full((n, 3), np.nan)
    rows = np.arange(EVERY - 1, n_fix, EVERY)
    gvel[rows] = np.random.default_rng(3).normal(0.0, SIGMA, (rows.size, 3))
    if with_last:
        gvel[-1] = np.random.default_rng(4).normal(0.0, SIGMA, 3)
    out = NavFilter(init, cfg).process(np.full(n, DT), np.zeros((n, 3)), dv, {"gnss_vel": gvel})
    return float(out.sigma[-1, 3])


def _implied_r(cfg: EKFConfig) -> float:
    """The R of the last fix from p_post = p_prior·R/(p_prior + R)."""
    p_prior = _sigma_vn_at_end(cfg, False) ** 2
    p_post = _sigma_vn_at_end(cfg, True) ** 2
    return p_prior * p_post / (p_prior - p_post)


def test_first_velocity_fix_after_an_outage_has_the_fixes_variance():
    cfg = EKFConfig(aids=("gnss_vel",), gnss_pos_gm_sigma=0.0, velocity_reset=False, adapt_noise=("gnss_vel",))
    r = _implied_r(cfg)
    w, gm = cfg.gnss_vel_white[0], cfg.gnss_vel_gm_sigma[0]
    # the old reading, the scale that fits the regular fixes times the isolated nominal
    old = SIGMA**2 * (w**2 + gm**2) / (w**2 + gm**2 * 2.0 * cfg.gnss_vel_gm_tau / (EVERY * DT))
    assert old < SIGMA**2 / 50.0  # the two readings differ: the check can tell them apart
    # an average of weight 0.02 (≈ 100 samples' spread: ±14 % in variance, 1σ) over the
    # innovations of a filter at rest, whose own variance it subtracts
    assert 0.6 * SIGMA**2 < r < 1.5 * SIGMA**2, (math.sqrt(r), SIGMA)


def test_configured_velocity_noise_after_an_outage_is_unchanged():
    cfg = EKFConfig(aids=("gnss_vel",), gnss_pos_gm_sigma=0.0, velocity_reset=False)
    w, gm = cfg.gnss_vel_white[0], cfg.gnss_vel_gm_sigma[0]
    assert _implied_r(cfg) == pytest.approx(w**2 + gm**2, rel=1e-4)
