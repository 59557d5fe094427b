"""The receiver's own accuracy checked against the innovations, and the first fixes after
an outage (issue 18, items 1-2 of the foreign-data benchmark's gaps).

Truths used here, none produced by the filter:

* the trajectory generator's analytic flight with the simulator's GNSS receiver set to
  white noise of KNOWN 1σ (5/5/10 m, 0.05 m/s; ``tests/test_aid_noise.py``'s inputs), and
  per-fix accuracy columns that state either that truth or a third of it — the factor the
  filter applies to the stated σ is compared with the known ratio (3 or 1);
* an error put into the filter's position during an outage (2 km, far beyond what its
  covariance covers — what a heading error the filter does not know does to a car over a
  long outage): the true position is the generator's, so where the solution is after the
  first fixes back is checked against it.
"""

from __future__ import annotations

import math

import numpy as np

from redins.core import earth
from redins.nav.chain import ChainConfig, EpochBlock, NavChain

from test_aid_noise import DT, TRUE_POS, TRUE_VEL, _inputs, _ned_error, truth  # noqa: F401 (fixture)

CONVERGED_S = 120.0


def _per_fix_columns(aux, factor):
    """gnss_hacc/vacc/sacc on the fix rows: the receiver's true 1σ divided by ``factor``."""
    fix = np.isfinite(aux["gnss_lat"])
    out = {}
    for col, v in (("gnss_hacc", TRUE_POS[0]), ("gnss_vacc", TRUE_POS[2]), ("gnss_sacc", TRUE_VEL)):
        c = np.full(fix.size, np.nan)
        c[fix] = v / factor
        out[col] = c
    return out


def _run(s0, tr, seed, cfg, factor, block=6000):
    gyro, accel, aux, init = _inputs(s0, tr, seed)
    aux.update(_per_fix_columns(aux, factor))
    chain = NavChain(np.eye(3), np.eye(3), np.eye(3), init, cfg)
    navs, c0 = [], None
    for a in range(0, len(tr), block):
        sl = slice(a, min(len(tr), a + block))
        if c0 is None and tr.t[sl.start] >= CONVERGED_S:
            c0 = chain.ekf.counts["gnss_pos"]
        navs.append(chain.process(EpochBlock(tr.t[sl], np.full(sl.stop - sl.start, DT), gyro[sl], accel[sl],
                                             {k: v[sl] for k, v in aux.items()})).nav)
    err = _ned_error(np.concatenate(navs), tr.lat, tr.lon, tr.alt)
    u, r = chain.ekf.counts["gnss_pos"]
    return chain, err, (r - c0[1]) / (u + r - sum(c0))


def test_an_optimistic_receiver_is_found_out_and_an_honest_one_is_believed(truth):  # noqa: F811
    """Per-fix σ stated at a third of the receiver's true 5/5/10 m and 0.05 m/s, nothing
    else said: the filter's factor on the stated σ ends within 25 % of the true 3, ≤ 1 % of
    the fixes after convergence are rejected, and the position RMS is within 1.2× of the
    chain whose per-fix σ are the truth; that chain's factors stay within 1.2 of 1 (the
    receiver is believed). Control: the same optimistic σ with the noise given in the
    sidecar (the per-fix σ then used as they are, unchecked) rejects over 20 %."""
    s0, tr = truth
    after = tr.t > CONVERGED_S
    opt, err_opt, frac_opt = _run(s0, tr, 1, ChainConfig(fdi=False), 3.0)
    hon, err_hon, frac_hon = _run(s0, tr, 1, ChainConfig(fdi=False), 1.0)
    ctl, _e, frac_ctl = _run(s0, tr, 1, ChainConfig(fdi=False, gnss_sigma_h_m=5.0, gnss_sigma_v_m=10.0,
                                                    gnss_sigma_vel_mps=TRUE_VEL), 3.0)
    f_opt, f_hon = opt.ekf.fix_scales(), hon.ekf.fix_scales()
    rms_opt = np.sqrt(np.mean(err_opt[after] ** 2, axis=0))
    rms_hon = np.sqrt(np.mean(err_hon[after] ** 2, axis=0))
    print(f"\noptimistic ×3: factors pos {np.round(f_opt['gnss_pos'], 2)} vel {np.round(f_opt['gnss_vel'], 2)}, "
          f"{100 * frac_opt:.2f} % rejected, RMS {np.round(rms_opt, 2)} m; honest: factors pos "
          f"{np.round(f_hon['gnss_pos'], 2)} vel {np.round(f_hon['gnss_vel'], 2)}, {100 * frac_hon:.2f} % rejected, "
          f"RMS {np.round(rms_hon, 2)} m; unchecked ×3: {100 * frac_ctl:.1f} % rejected")
    for k in ("gnss_pos", "gnss_vel"):
        np.testing.assert_allclose(f_opt[k], 3.0, rtol=0.25)
        assert np.all(f_hon[k] <= 1.2)
    np.testing.assert_array_equal(ctl.ekf.fix_scales()["gnss_pos"], 1.0)
    assert frac_opt <= 0.01
    assert np.all(rms_opt <= 1.2 * rms_hon)
    assert frac_ctl > 0.2
    row = {r["aid"]: r for r in opt.aid_report()}["gnss_pos"]
    assert "checked against the innovations" in row["sigma"], row["sigma"]


def test_the_first_fix_after_an_outage_is_used_when_the_drift_exceeds_the_covariance(truth):  # noqa: F811
    """GNSS dark 150-200 s; at 175 s the filter's position is put 2 km north of where it
    was (an error its covariance does not cover). The first fix back fails the gate; the
    filter coasted 250 fix intervals without the aid — more than a run of max_rejects = 10
    rejects — so the state is re-examined at that first fix (one widening) and the
    solution is back within 3σ of the fix noise (15 m per axis) at the epoch of the first
    fix, and its horizontal RMS error over the next 10 s is within 2× the fixes' per-axis
    σ (10 m). Before, 11 fixes (2.2 s) were rejected first with the solution 2 km off
    (RMS over those 10 s ≈ 900 m)."""
    s0, tr = truth
    gyro, accel, aux, init = _inputs(s0, tr, 2)
    out = (tr.t >= 150.0) & (tr.t < 200.0)
    for c in aux:
        aux[c][out] = np.nan
    cfg = ChainConfig(fdi=False, gnss_sigma_h_m=TRUE_POS[0], gnss_sigma_v_m=TRUE_POS[2],
                      gnss_sigma_vel_mps=TRUE_VEL)
    chain = NavChain(np.eye(3), np.eye(3), np.eye(3), init, cfg)
    k_jolt = int(np.searchsorted(tr.t, 175.0))
    m = int(np.searchsorted(tr.t, 220.0))
    navs = []
    for sl in (slice(0, k_jolt), slice(k_jolt, m)):
        if sl.start == k_jolt:
            rm, _rn = earth.radii(float(chain.ekf.x[0]))
            chain.ekf.x[0] += 2000.0 / (rm + float(chain.ekf.x[2]))
        navs.append(chain.process(EpochBlock(tr.t[sl], np.full(sl.stop - sl.start, DT), gyro[sl], accel[sl],
                                             {k: v[sl] for k, v in aux.items()})).nav)
    err = _ned_error(np.concatenate(navs), tr.lat[:m], tr.lon[:m], tr.alt[:m])
    k_fix = int(np.flatnonzero(np.isfinite(aux["gnss_lat"][:m]) & (tr.t[:m] >= 200.0))[0])
    after = (tr.t[:m] > tr.t[k_fix]) & (tr.t[:m] <= tr.t[k_fix] + 10.0)
    h = np.hypot(err[:, 0], err[:, 1])
    rms_after = math.sqrt(float(np.mean(h[after] ** 2)))
    print(f"\nhorizontal error before the first fix back {h[k_fix - 1]:.1f} m, at it {h[k_fix]:.1f} m, "
          f"RMS over the next 10 s {rms_after:.2f} m; widenings {chain.ekf.resets['gnss_pos']}")
    assert h[k_fix - 1] > 1500.0  # the drift was there
    assert chain.ekf.resets["gnss_pos"] >= 1
    assert np.all(np.abs(err[k_fix, :2]) < 3.0 * TRUE_POS[0])
    assert rms_after < 2.0 * TRUE_POS[0]


def test_the_cars_rtk_sigma_checked_against_the_innovations(tmp_path):
    """rtklibexplorer's car (bench/foreign_drive.py's inputs; the RTK solution is the
    reference): RTKLIB's velocity is the backward difference of its positions, 0.125 s late
    (against the positions' central difference: 1.9 cm/s RMS at that lag, 9.9 cm/s at its
    time tag; docs/ekf.md), so in turns it is off by the acceleration × 0.125 s against its
    σ of 4 cm/s. Used as they are, the σ let those velocities pull the filter off the 1 cm
    positions, whose runs of rejects (11 fixes, up to 0.8 m) make the RMS horizontal error
    with GNSS (measured 0.119 m, 8.2 % of the position fixes rejected); checked against the
    innovations (the default) it is ≤ 0.6× that (measured 0.062 m) with ≤ 3 % rejected
    (measured 1.6 %). Both with the velocity taken at its time tag (``gnss_vel_latency_s``
    0: what the check is for); with the latency measured from the fixes (redins nav's
    default, tests/test_gnss_vel_latency.py) the σ as given is ≤ 0.6× too (measured 0.070
    m): the velocity no longer disagrees with the positions."""
    from test_aid_noise_median import _car

    rms_chk, row_chk = _car(tmp_path / "chk", True, gnss_vel_latency_s=0.0)
    rms_raw, row_raw = _car(tmp_path / "raw", True, check_fix_accuracy=False, gnss_vel_latency_s=0.0)
    rms_lat, _row = _car(tmp_path / "lat", True, check_fix_accuracy=False)
    assert rms_lat <= 0.6 * rms_raw
    frac = {k: r["rejects"] / (r["updates"] + r["rejects"]) for k, r in (("chk", row_chk), ("raw", row_raw))}
    print(f"\nRMS with GNSS: checked {rms_chk:.3f} m ({100 * frac['chk']:.1f} % rejected; {row_chk['sigma']}), "
          f"as given {rms_raw:.3f} m ({100 * frac['raw']:.1f} % rejected)")
    assert "checked against the innovations" in row_chk["sigma"]
    assert "checked" not in row_raw["sigma"]
    assert rms_chk <= 0.6 * rms_raw
    assert frac["chk"] <= 0.03
