"""The first GNSS velocity fix of a run whose velocity noise is estimated (issue 18, NaveGo's
heading in the first minute): its R is the adapted scale times the same nominal as the
regular fixes' (the white equivalent σ_w² + σ_gm²·2τ/Δt, Δt from the filter's start), not
the nominal of an isolated sample (σ_w² + σ_gm²), 54× smaller at 5 Hz, that the scale was
never learnt on. Checked by the scalar Kalman formula: the posterior variance of the first
fix against the prior variance of the same filter without the fix."""

from __future__ import annotations

import math

import numpy as np
import pytest

from redins.core import earth
from redins.nav.ekf import EKFConfig, NavFilter
from redins.nav.types import InitialState

LAT, LON, ALT = math.radians(47.0), math.radians(8.0), 500.0
DT, N = 0.01, 20  # the fix at the 20th epoch: 0.2 s after the start (a 5 Hz receiver)
S0 = 0.02  # the adapted velocity scale the run starts from (a first pass's estimate)


def _sigma_vn_at_fix(cfg: EKFConfig, with_fix: bool) -> float:
    """σ_vn (m/s) at the last epoch of a filter at rest, with or without a velocity fix
    there equal to the true (zero) velocity."""
    init = InitialState(0.0, LAT, LON, ALT, np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))
    g = earth.gravity(LAT, ALT)
    dv = np.tile([0.0, 0.0, -g * DT], (N, 1))
    gvel = np.full((N, 3), np.nan)
    if with_fix:
        gvel[-1] = 0.0
    out = NavFilter(init, cfg).process(np.full(N, DT), np.zeros((N, 3)), dv, {"gnss_vel": gvel})
    return float(out.sigma[-1, 3])


def _cfg(adapted: bool) -> EKFConfig:
    extra = dict(adapt_noise=("gnss_vel",), adapt_start=(1.0, 1.0, 1.0, S0, S0, S0, 1.0, 1.0, 1.0)) if adapted else {}
    return EKFConfig(aids=("gnss_vel",), gnss_pos_gm_sigma=0.0, velocity_reset=False, **extra)


@pytest.mark.parametrize("adapted", [True, False])
def test_first_velocity_fix_meets_the_regular_nominal(adapted):
    cfg = _cfg(adapted)
    p_prior = _sigma_vn_at_fix(cfg, False) ** 2
    p_post = _sigma_vn_at_fix(cfg, True) ** 2
    w, gm, tau = cfg.gnss_vel_white[0], cfg.gnss_vel_gm_sigma[0], cfg.gnss_vel_gm_tau
    dt_fix = N * DT
    if adapted:
        # the scale after this fix's own sample (ν = 0: it counts 0) weighted as one of
        # 1/adapt_weight + 1 samples, times the regular nominal
        r = (1.0 - cfg.adapt_weight) * S0 * (w**2 + gm**2 * 2.0 * tau / dt_fix)
        r_isolated = (1.0 - cfg.adapt_weight) * S0 * (w**2 + gm**2)
        assert r / r_isolated > 50.0  # the two readings differ: the check can tell them apart
    else:
        # configured noise (nothing adapted): the first fix stays an isolated sample
        r = w**2 + gm**2
    assert p_post == pytest.approx(p_prior * r / (p_prior + r), rel=1e-4)


def test_navego_first_minute_heading_estimated_noise_as_given(tmp_path):
    """NaveGo's ADIS16488 set (issue 18 item 2), first 120 s, scored against NaveGo's
    reference (the independent truth) over 5-60 s, before the car's first turn makes
    heading observable: told nothing about the GNSS noise, the heading RMS is within 1.05×
    of the run given the noise (measured 1.225° against 1.249°; with the first velocity
    fix at the isolated sample's nominal, 1.447°: 1.16×). The ADIS16405 is not asserted:
    1.15× now, 0.63× before — there the over-confident fix happened to help; docs/ekf.md)."""
    import importlib.util
    from pathlib import Path

    bench = Path(__file__).resolve().parents[1] / "bench"
    spec = importlib.util.spec_from_file_location("bench_foreign_ff", bench / "foreign.py")
    fo = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fo)
    if not fo.DATA.exists():
        pytest.skip(f"{fo.DATA} absent")
    data = dict(np.load(fo.DATA))
    t_end = 120.0
    cut = fo.first_seconds(data, t_end)
    tr = cut["ref_t"]
    sel = (tr >= 5.0) & (tr < 60.0)
    rms = {}
    for given in (True, False):
        nav = fo.run_redins(cut, "imu2", tmp_path, given=given, gap=False)[0]
        idx = nav.index.to_numpy()
        j = np.clip(np.searchsorted(idx, tr - 1e-6), 0, idx.size - 1)
        e = (nav["heading"].to_numpy()[j] - np.degrees(cut["ref_yaw"]) + 180.0) % 360.0 - 180.0
        rms[given] = float(np.sqrt(np.mean(e[sel] ** 2)))
    print(f"\nheading RMS 5-60 s: noise given {rms[True]:.3f}°, estimated {rms[False]:.3f}°")
    assert rms[False] <= 1.05 * rms[True]
