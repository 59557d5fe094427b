"""Block 1 fault detection, isolation and reconfiguration (FDIR) for N single-axis sensors
of any geometry.

One :class:`FaultManager` per sensor kind (gyros, accelerometers) watches blocks of epoch
readings ``z`` (m, N) — rad/s or m/s², instrument frame, epoch rate — and decides per
epoch which sensors are excluded. Model: ``z = H x + b + ε``, ε ~ N(0, diag(σ²)),
``H`` (N, 3) unit axes. Everything is computed in the residual domain, which is the parity
domain written without a parity basis: for the sensors in use S, with weights W = D⁻¹,

    x̂ = (HᵀWH)⁻¹HᵀW z,   r = z − H x̂,   s = rᵀ W r = pᵀ (V D Vᵀ)⁻¹ p,   p = V z

(the identity W − WH(HᵀWH)⁻¹HᵀW = Vᵀ(VDVᵀ)⁻¹V holds for any V spanning the left null
space of H_S), so any subset, any weights and any N ≥ 4 are handled without an SVD in the
per-epoch kernel. The layers (``docs/fusion-fdi.md`` has the formulas and guarantees):

* signal checks (hard faults): NaN, module status bit, saturation → the sensor is masked in
  that epoch at once and latched out when it persists; stuck (output unchanged within a
  tiny tolerance over K epochs while noise should be visible or the others move); dead
  (exactly zero / dead-code flag over K epochs);
* snapshot χ² test on the baseline-corrected residual, covariance inflated by the
  scale-factor / misalignment leakage of the current |x|;
* two-sided CUSUM per sensor on the standardised residual w_k = (W r)_k / sqrt(M_kk)
  (slow drifts), designed for a minimum drift rate and a false-alarm ARL;
* isolation: generalised likelihood test for N ≥ 5 (single-epoch and on the accumulated
  residual of a pending alarm); for N = 4 the alarm stays pending until the chain decides
  by solution separation (``chain.NavChain``: the aided filter re-run without each
  candidate);
* reconfiguration: latch the exclusion, recompute the estimator for N − 1 sensors, report
  the implied change of the fused output (``FdiEvent.fused_shift``) so that the navigation
  filter's bias states stay consistent; out-of-family noise (online estimate) excludes
  a sensor where it is identifiable.

Output ``fdi`` bit field per CONVENTIONS: gyro k (1-based) → bit k−1, accelerometer k →
bit 15+k (:meth:`FdiBlock.fdi_bits`).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from redins._jit import njit
from pydantic import BaseModel, ConfigDict, Field

from redins.geometry import axes as geo
from redins.nav.fusion import OnlineNoise, normal_solve, wls_fuse, wls_fuse_static, KalmanFusion
from redins.core.chi2 import chi2
from redins.core.memo import disk_memo
from redins.core import lazy

optimize = lazy.module("scipy.optimize")

__all__ = [
    "FdiConfig",
    "FaultManager",
    "FdiBlock",
    "FdiEvent",
    "cusum_design",
    "estimate_resolution",
    "signal_run_epochs",
    "siegmund_arl",
    "fdi_word",
    "ALARM_CHI2",
    "ALARM_CUSUM",
    "ALARM_PENDING",
    "ALARM_HARD",
    "ALARM_NOISE",
    "ALARM_NOTEST",
    "ALARM_SOFT",
    "ALARM_NOFIX",
    "ALARM_FLOOR",
    "FDI_UNISOLATED_GYRO",
    "FDI_UNISOLATED_ACCEL",
    "REASONS",
    "Block1",
    "Block1Output",
]

# alarm bits (FdiBlock.alarm)
ALARM_CHI2 = 1  #: snapshot χ² test above threshold
ALARM_CUSUM = 2  #: a CUSUM above its threshold
ALARM_PENDING = 4  #: an alarm is pending (detected, not isolated yet)
ALARM_HARD = 8  #: a signal check latched an exclusion in this epoch
ALARM_NOISE = 16  #: a sensor's online noise estimate is persistently out of family
ALARM_NOTEST = 32  #: fewer than 4 sensors usable: no parity test this epoch
ALARM_SOFT = 64  #: some sensor masked in this epoch only (NaN, status, saturation)
ALARM_NOFIX = 128  #: fewer than 3 usable sensors: no 3-axis solution
ALARM_FLOOR = 256  #: an exclusion was refused: the rest could not determine the 3-axis vector

# bits of the chain's ``fdi`` column above the CONVENTIONS exclusion bits (0..31): a fault
# is present that the chain cannot exclude (the fail-safe floor refused it, or a parity
# alarm with 4 sensors left stayed unisolated); the solution is flagged and its
# covariance widened (docs/fusion-fdi.md §4.7)
FDI_UNISOLATED_GYRO = 1 << 32
FDI_UNISOLATED_ACCEL = 1 << 33

# exclusion reasons
R_MISSING, R_STATUS, R_SATURATED, R_DEAD, R_STUCK = 1, 2, 3, 4, 5
R_CHI2, R_CUSUM, R_NOISE, R_REFERENCE, R_MANUAL = 6, 7, 8, 9, 10
REASONS = {R_MISSING: "missing", R_STATUS: "status", R_SATURATED: "saturated", R_DEAD: "dead",
           R_STUCK: "stuck", R_CHI2: "chi2", R_CUSUM: "cusum", R_NOISE: "noise",
           R_REFERENCE: "reference", R_MANUAL: "manual"}

# input flag bits (per epoch, per sensor)
F_STATUS, F_SAT, F_DEAD = 1, 2, 4

# integer state slots
_I_PEND, _I_ONSET, _I_COUNT, _I_QUIET, _I_CONFK, _I_CONFN, _I_EPOCH, _I_CAUSE, _I_NBASE = range(9)
# float state slots
_F_BASEV = 0  # variance factor of the baseline (relative to one epoch's residual)

_SIEGMUND = 1.166  # overshoot correction of the CUSUM threshold (Siegmund 1985)
#: factor on the lattice probabilities of the reading-only checks: covers a true epoch σ
#: below the configured one (anti-alias filter, averaging) and the epochs' small
#: correlation (≈ 0.08 for the paper modules), both of which make repeats more likely
LATTICE_SAFETY = 1.2
#: run length that disables a reading-only check (no healthy-safe run exists)
K_NEVER = np.iinfo(np.int64).max // 4


def estimate_resolution(z, max_rows: int = 20000) -> np.ndarray:
    """Lattice step of each column of epoch readings, from the data (u; 0 = no lattice).

    A quantised sensor averaged over n samples reports multiples of LSB/n: the smallest
    positive difference between distinct values is that step when (nearly) every value
    lies on the lattice it spans. Values that are not on one (a float log of a filtered
    or calibrated signal) give 0, which keeps the reading-only checks at their configured
    runs. Only the first ``max_rows`` rows are used.

    Args:
        z: (m, N) readings, u (NaN ignored).
    Returns:
        (N,) step, u; NaN where a column has fewer than 3 distinct values (unknown).
    """
    z = np.asarray(z, dtype=float)[:max_rows]
    out = np.zeros(z.shape[1])
    for k in range(z.shape[1]):
        v = np.sort(z[np.isfinite(z[:, k]), k])
        v = v[np.concatenate((v[:1] == v[:1], v[1:] != v[:-1]))]  # np.unique's values (it imports numpy.ma)
        if v.size < 3:
            out[k] = np.nan  # a constant (noise-free) reading: nothing to tell
            continue
        d = np.diff(v)
        scale = max(float(np.max(np.abs(v))), 1e-300)
        d = d[d > 1e-9 * scale]  # float rounding of equal values
        if d.size == 0:
            continue
        q = float(d.min())
        u = (v - v[0]) / q
        on = np.abs(u - np.round(u)) < 1e-3
        if np.mean(on) >= 0.99:
            out[k] = q
    return out


def _run_delay(k, dt: float) -> np.ndarray:
    """Run lengths (epochs) as delays in s; a disabled check (``K_NEVER``) is inf."""
    k = np.asarray(k)
    return np.where(k >= K_NEVER, np.inf, k * dt)


def signal_run_epochs(k_min: int, p, fa_per_hour: float, dt: float, max_s: float) -> np.ndarray:
    """Run length (epochs, per sensor) of a reading-only check (dead, stuck).

    A healthy sensor shows a run of K events (exact zero, exact repeat) of per-epoch
    probability ``p`` with probability ≤ p^K; the run starts at any epoch, so the false
    alarms per hour are ≤ p^K·3600/dt. K is the smallest run ≥ ``k_min`` keeping that
    below ``fa_per_hour``; where it would exceed ``max_s`` the check is disabled
    (``K_NEVER``): the sensor's noise is too far below its lattice for the readings alone
    to tell, and the parity test catches the fault once its error exceeds the MDB.

    Args:
        k_min: the configured minimum run, epochs.
        p: (N,) per-epoch probability of the event for a healthy sensor.
        fa_per_hour: allowed false alarms per sensor-hour.
        dt: epoch length, s.
        max_s: longest allowed run, s.
    """
    p = np.atleast_1d(np.asarray(p, dtype=float))
    budget = fa_per_hour * dt / 3600.0  # per epoch
    out = np.full(p.shape, k_min, np.int64)
    for k, pk in enumerate(p):
        if pk <= 0.0 or pk ** k_min <= budget:
            continue
        if pk >= 1.0:
            out[k] = K_NEVER
            continue
        need = int(math.ceil(math.log(budget) / math.log(pk) - 1e-9))
        out[k] = need if need * dt <= max_s else K_NEVER
    return out


# --------------------------------------------------------------------------------------
# configuration
# --------------------------------------------------------------------------------------

class FdiConfig(BaseModel):
    """Fault-management options (SI; times in s; u = unit of the readings).

    The sidecar/scenario ``[fdi]`` table maps onto these keys; unknown keys are refused.
    """

    model_config = ConfigDict(extra="forbid")

    # --- detection
    pfa: float = Field(1e-7, gt=0.0, lt=1.0, description="false-alarm probability of the χ² test per epoch")
    pmd: float = Field(1e-3, gt=0.0, lt=1.0, description="missed-detection probability of the MDB figures")
    isolate: bool = Field(True, description="False: detection only (alarms, no parity-based exclusion)")
    baseline: bool = Field(True, description="subtract the healthy-period mean residual (turn-on biases)")
    baseline_tau_s: float = Field(30.0, gt=0.0, description="time constant of the residual baseline, s")
    # --- leakage of scale-factor / misalignment errors under motion
    sf_sigma: float = Field(0.0, ge=0.0, description="1σ residual scale-factor error (dimensionless)")
    misalignment_sigma: float = Field(0.0, ge=0.0, description="1σ residual axis tilt per component, rad")
    leak_sigmas: float = Field(3.0, gt=0.0, description="κ: the inflation uses κ·σ (the errors are constant)")
    quiet_leak: float = Field(0.1, ge=0.0, description="leak variance / noise variance above which CUSUM "
                                                       "and baseline are frozen")
    # --- isolation
    iso_pfa: float = Field(1e-3, gt=0.0, lt=1.0, description="consistency test of the remaining residual")
    iso_margin: float = Field(0.0, ge=0.0, description="min GLT statistic difference best − second")
    confirm_epochs: int = Field(1, ge=1, description="consecutive isolations of the same sensor to exclude")
    accum_min_epochs: int = Field(10, ge=1, description="epochs of a pending alarm before the accumulated GLT")
    pending_clear_s: float = Field(1.0, gt=0.0, description="alarm-free time that clears a pending alarm")
    # --- slow faults (CUSUM)
    cusum: bool = True
    drift_rate_min: float | None = Field(None, gt=0.0, description="u/s; None: MDB/drift_time_s per sensor")
    drift_time_s: float = Field(60.0, gt=0.0)
    cusum_fa_per_hour: float = Field(0.01, gt=0.0, description="CUSUM false alarms per hour, whole block")
    slow_sigma: float = Field(0.1, ge=0.0, description="slow (non-white) content of the standardised "
                                                       "residual: bias instability, filter correlation, "
                                                       "leakage at low rates; 0 = white")
    cusum_nu_min: float | None = Field(None, ge=0.0, description="lower bound of ν; None: 5·slow_sigma")
    # --- signal checks
    stuck_s: float = Field(0.08, gt=0.0)
    stuck_tol: float = Field(0.01, ge=0.0, description="|Δz| ≤ stuck_tol·σ counts as unchanged")
    dead_s: float = Field(0.05, gt=0.0)
    status_latch_s: float = Field(0.05, gt=0.0)
    missing_latch_s: float = Field(0.5, gt=0.0)
    saturation_latch_s: float = Field(2.0, gt=0.0)
    full_scale_fraction: float = Field(0.999, gt=0.0, le=1.0)
    signal_fa_per_hour: float = Field(1e-3, gt=0.0, description="false alarms per sensor-hour allowed to "
                                      "each reading-only check (dead, stuck) on a healthy quantised "
                                      "sensor: sets their run lengths from the epoch lattice (§4.5)")
    signal_max_s: float = Field(10.0, gt=0.0, description="longest run a reading-only check may need; a "
                                "sensor whose noise is too far below its lattice for that is left to "
                                "the parity test (N ≥ 4)")
    # --- online noise (sensor selection)
    noise_tau_s: float = Field(10.0, gt=0.0)
    noise_ratio_max: float = Field(4.0, gt=1.0, description="variance ratio out of family")
    noise_persist_s: float = Field(5.0, gt=0.0)
    noise_exclude: bool = True


# --------------------------------------------------------------------------------------
# CUSUM design
# --------------------------------------------------------------------------------------

def siegmund_arl(nu: float, h: float, mu: float = 0.0) -> float:
    """Siegmund's approximation of the average run length (epochs) of the one-sided CUSUM
    S ← max(0, S + y − ν), alarm at S > h, for y ~ N(μ, 1):
    ARL = (exp(−2Δb) + 2Δb − 1)/(2Δ²), Δ = μ − ν, b = h + 1.166 (Δ = 0: b²)."""
    d = mu - nu
    b = h + _SIEGMUND
    if abs(d) < 1e-12:
        return b * b
    return (math.exp(-2.0 * d * b) + 2.0 * d * b - 1.0) / (2.0 * d * d)


def _h_for_arl(nu: float, arl: float) -> float:
    """Threshold h with siegmund_arl(ν, h, 0) = arl: e^u − u − 1 = 2ν²·arl, u = 2νb."""

    target = 2.0 * nu * nu * arl
    hi = max(1.0, math.log(target + 1.0) + 2.0)
    while math.expm1(hi) - hi < target:
        hi *= 2.0
    u = optimize.brentq(lambda u: math.expm1(u) - u - target, 1e-12, hi, xtol=1e-12)
    return max(u / (2.0 * nu) - _SIEGMUND, 1e-6)


@disk_memo("scipy")
def _cusum_design_cached(a: float, arl: float, nu_min: float) -> tuple[float, float, float]:
    return cusum_design(a, arl, nu_min, _cache=False)


def cusum_design(a: float, arl: float, nu_min: float = 0.0, _cache: bool = True) -> tuple[float, float, float]:
    """CUSUM for a ramp: the standardised residual's mean grows by ``a`` per epoch after
    the onset; in-control one-sided ARL ``arl`` (epochs). Returns (ν, h, delay): the
    reference value ν minimising the designed delay (not below ``nu_min``), the threshold h
    from Siegmund's ARL, and the delay (epochs) ν/a + sqrt(2(h + 1.166)/a): the mean
    crosses ν after ν/a epochs, then the expected statistic a·n²/2 reaches h + 1.166
    (threshold plus mean overshoot)."""
    if not (a > 0 and arl > 1):
        raise ValueError("need a > 0 and arl > 1")
    if _cache:
        # kept on disk beside the kernels: a start-up that finds it never imports scipy.optimize
        return _cusum_design_cached(float(f"{a:.12g}"), float(f"{arl:.12g}"), float(f"{nu_min:.12g}"))

    def delay(lnu: float) -> float:
        nu = math.exp(lnu)
        return nu / a + math.sqrt(2.0 * (_h_for_arl(nu, arl) + _SIEGMUND) / a)

    lo = math.log(max(1e-4, nu_min))
    res = optimize.minimize_scalar(delay, bounds=(lo, max(lo + 1e-9, math.log(20.0))), method="bounded",
                          options={"xatol": 1e-6})
    lnu = res.x
    if nu_min > 0.0 and delay(lo) <= delay(lnu):
        lnu = lo
    nu = math.exp(lnu)
    return nu, _h_for_arl(nu, arl), float(delay(lnu))


# --------------------------------------------------------------------------------------
# the per-epoch kernel
# --------------------------------------------------------------------------------------

# The per-epoch kernel is a loop over small compiled steps, in the order of the layers:
# signal checks (``_signal_runs``, ``_signal_latch``), parity statistic (``_use_set``,
# ``_static_solve``, ``_inflated_residual``, ``_fit_residual``, ``_parity_stat``), CUSUM
# (``_cusum_step``), baseline (``_baseline_watch``, ``_baseline_update``), pending alarm
# (``_pending_step``) and isolation (``_glt_snapshot``, ``_glt_accumulated``,
# ``_confirm_step``); ``_fdi_kernel`` runs them over the epochs of a block.
#
# Its inputs are a few plain arrays grouped by role, with named rows and slots (the
# constants below), so that a call passes a dozen contiguous arrays: the numba dispatcher
# types each argument on every call (a 1-epoch block per call on the real-time path), and
# a tuple of arrays costs a reference-count pair per member wherever it is unpacked.
# Units: u = the unit of the readings (rad/s gyros, m/s² accelerometers), instrument
# frame, epoch rate; N sensors, m epochs.
#
#   z (m, N) f8 u (NaN = no reading); flags (m, N) u1 F_* bits; h (N, 3) unit axes;
#   M0 (N, N) 1/u² static residual weight of the active set; thr (2, N+1) by dof:
#   row _T_CHI2 χ² thresholds, row _T_ISO consistency thresholds of the isolation
#   cs (_NCS, N) f8 per-sensor configuration, rows _CS_*: sig2 u² noise variance of an
#       epoch value, w0 = 1/sig2, tol u stuck tolerance, full u saturation level,
#       nu / hc CUSUM reference value and threshold (standardised units)
#   ks (_NKS, N) i8 per-sensor configuration, rows _KS_*: dead / stuck run lengths
#       (epochs), noise visible on the lattice (0/1)
#   cf (_NCF,) f8 scalar configuration, slots _CF_*; ci (_NCI,) i8 slots _CI_*
#   sb (_NSB, N) bool state, rows _SB_*: latched, have a previous reading
#   sk (_NSK, N) i8 state, rows _SK_*: the signal-check runs (epochs) and the R_* reason
#       of a sensor latched in the last epoch processed (0 = none)
#   sf (_NSF, N) f8 state, rows _SF_*: previous reading u, CUSUM sums S⁺ S⁻, pending
#       residual sum u, baseline r̄ u, residual of the last full epoch u
#   ist (9,) i8 slots _I_*; fst (1,) f8 slot _F_BASEV
#   out (_NOUT, m) i8 per-epoch outputs, rows _O_*: excluded bits, ALARM_* bits, dof,
#       isolated candidate; stat (m,) f8 χ² statistic (NaN: no test)

_CS_SIG2, _CS_W0, _CS_TOL, _CS_FULL, _CS_NU, _CS_HC = range(6)
_NCS = 6
_KS_DEAD, _KS_STUCK, _KS_VISIBLE = range(3)
_NKS = 3
#: leakage variance factors (κσ_sf)², (κσ_mis)² rad²; the "quiet" leak ratio; the GLT
#: margin; the baseline gain per epoch; the baseline variance below which the CUSUM runs;
#: the slow residual variance (standardised)
_CF_KSF2, _CF_KMIS2, _CF_QUIET, _CF_MARGIN, _CF_LAM, _CF_GATE, _CF_SLOW2 = range(7)
_NCF = 7
#: switches (0/1): leakage inflation, detection, isolation, CUSUM, baseline; epochs:
#: isolation confirmations, status / missing / saturation latch runs, alarm-free epochs
#: that clear a pending alarm, accumulated epochs before the accumulated GLT
(_CI_LEAK, _CI_DETECT, _CI_ISO, _CI_CUSUM, _CI_BASE, _CI_CONFIRM, _CI_STATUS, _CI_MISSING,
 _CI_SAT, _CI_CLEAR, _CI_ACCUM) = range(11)
_NCI = 11
_T_CHI2, _T_ISO = 0, 1
_SB_LATCHED, _SB_PREV = 0, 1
_NSB = 2
_SK_SAME, _SK_ZERO, _SK_STATUS, _SK_MISSING, _SK_SAT, _SK_EVENT = range(6)
_NSK = 6
_SF_ZPREV, _SF_SP, _SF_SM, _SF_SUMR, _SF_RBASE, _SF_RLAST = range(6)
_NSF = 6
_O_EXCL, _O_ALARM, _O_DOF, _O_CAND = range(4)
_NOUT = 4

#: smallest M_kk / w_k for which a sensor's residual is testable (not in the null space)
_MKK_MIN = 1e-14
#: the CUSUM counts as "moving" (the baseline freezes) above this fraction of its threshold
_CUSUM_WARN = 0.25
#: two isolation candidates must not be (nearly) fully correlated
_RHO_MAX = 1.0 - 1e-6
#: sensors needed for a 3-axis solution, for a parity test (1 dof), for isolation (2 dof)
_N_FIX, _N_PARITY, _N_ISOLATE = 3, 4, 5

#: The decorator of the kernel's steps: compiled, cached, and inlined into their caller in
#: numba's IR. Inlined, each array argument of a step becomes a new name of the caller's
#: array: numba increfs it where the step starts and decrefs it after its last use, and
#: its reference-count pruning removes that pair only when the decref follows on every
#: path with no other decref and no raising call in between. Two rules keep every pair
#: pruned, so that the epoch loop holds no reference counting at all, as one long
#: function would: (1) a step touches each of its arrays on every path (an early return
#: or an array used in one branch only breaks it): a branch inside a step chooses values,
#: and a branch that decides whether a piece runs at all sits in the kernel around the
#: call; (2) no allocation and no call of a compiled function that can raise inside a
#: step (``normal_solve`` is called by the kernel). A step that breaks one costs an atomic
#: incref/decref per array per epoch: the first split of this kernel left 36 increfs in
#: its epoch loop and ran ≈ 1.8× slower per epoch.
#: ``tests/test_fdi.py::test_fdi_kernel_epoch_loop_has_no_reference_counting`` checks it.
_step = njit(cache=True, inline="always", error_model="numpy")


@njit(cache=True)
def _bits(mask):
    """Bit field of a (N,) bool mask: bit k set where mask[k]."""
    b = 0
    for k in range(mask.shape[0]):
        if mask[k]:
            b |= 1 << k
    return b


@njit(cache=True)
def _masked_copy(z, excl, out):
    """out = z with the readings whose bit is set in excl[i] replaced by NaN."""
    m, n = z.shape
    for i in range(m):
        e = excl[i]
        for k in range(n):
            out[i, k] = np.nan if ((e >> k) & 1) != 0 else z[i, k]


@njit(cache=True, nogil=True)
def _noise_runs(var, sig2, ratio_max, latched, run, k_noise, alarm):
    """Run lengths of out-of-family noise (var/σ² > ratio_max, sensor not latched), carried
    across blocks in ``run`` (N,); sets ALARM_NOISE in alarm[i] where a run reaches k_noise."""
    m, n = var.shape
    for i in range(m):
        hit = False
        for k in range(n):
            if var[i, k] / sig2[k] > ratio_max and not latched[k]:
                run[k] += 1
            else:
                run[k] = 0
            if run[k] >= k_noise:
                hit = True
        if hit:
            alarm[i] |= ALARM_NOISE


@_step
def _rank3_without(h, latched, k):
    """The active sensors other than k still determine the 3-axis vector (HᵀH of the rest
    well conditioned: det ≥ 1e-6·(trace/3)³, i.e. no axis lost to rounding). HᵀH is summed
    in six scalars, not a (3, 3) array: a step that allocates can raise (MemoryError), and
    that path keeps its caller's reference counts (see ``_step``)."""
    a00 = a01 = a02 = a11 = a12 = a22 = 0.0
    for j in range(h.shape[0]):
        if latched[j] or j == k:
            continue
        h0, h1, h2 = h[j, 0], h[j, 1], h[j, 2]
        a00 += h0 * h0
        a01 += h0 * h1
        a02 += h0 * h2
        a11 += h1 * h1
        a12 += h1 * h2
        a22 += h2 * h2
    tr = a00 + a11 + a22
    det = a00 * (a11 * a22 - a12 * a12) - a01 * (a01 * a22 - a12 * a02) + a02 * (a01 * a12 - a11 * a02)
    return tr > 0.0 and det >= 1e-6 * (tr / 3.0) ** 3


# ---------------------------------------------------------------- step: signal checks

@_step
def _signal_runs(z, flags, i, act, cs, sb, sk, sf, soft):
    """Advance the signal-check runs of every active sensor over epoch i and mark the
    readings that cannot be used in it (NaN, status bit, saturated).

    Parameters
    ----------
    z, flags : (m, N) float64, (m, N) uint8
        The block's readings (u, NaN = none) and input flags (``F_*``).
    i : int
        The epoch.
    act : (N,) bool
        Sensors not latched out.
    cs : (_NCS, N) float64
        Per-sensor configuration (``tol``, ``full`` used).
    sb, sk, sf : state arrays
        ``have_prev``, the runs and the previous readings, updated in place.
    soft : (N,) bool
        Out: True where an active sensor's reading is masked in this epoch.

    Returns
    -------
    int
        The number of masked readings.
    """
    n = z.shape[1]
    # an epoch in which no active sensor has a reading is an input gap (lost packets,
    # a stalled bus), not a fault of each sensor: it neither extends nor resets the
    # missing runs
    n_read = 0
    for k in range(n):
        if act[k] and not np.isnan(z[i, k]):
            n_read += 1
    nsoft = 0
    for k in range(n):
        soft[k] = False
        if not act[k]:
            continue
        zk = z[i, k]
        f = flags[i, k]
        isn = np.isnan(zk)
        st = (f & F_STATUS) != 0
        sat = (f & F_SAT) != 0 or ((not isn) and abs(zk) >= cs[_CS_FULL, k])
        s_k = isn or st or sat
        soft[k] = s_k
        if s_k:
            nsoft += 1
        if not isn:
            sk[_SK_MISSING, k] = 0
        elif n_read > 0:
            sk[_SK_MISSING, k] += 1
        sk[_SK_STATUS, k] = sk[_SK_STATUS, k] + 1 if st else 0
        sk[_SK_SAT, k] = sk[_SK_SAT, k] + 1 if sat else 0
        dflag = (f & F_DEAD) != 0 or ((not isn) and zk == 0.0)
        sk[_SK_ZERO, k] = sk[_SK_ZERO, k] + 1 if dflag else 0
        if not isn:
            # a clipped output is constant because of the saturation, not stuck
            if sb[_SB_PREV, k] and abs(zk - sf[_SF_ZPREV, k]) <= cs[_CS_TOL, k] and not sat:
                sk[_SK_SAME, k] += 1
            else:
                sk[_SK_SAME, k] = 0
            sf[_SF_ZPREV, k] = zk
            sb[_SB_PREV, k] = True
    return nsoft


@_step
def _stuck_confirmed(z, i, k, act, ks, sk):
    """An unchanged output of sensor k counts as stuck: at once where its noise is visible
    on its lattice (``ks[_KS_VISIBLE]``), otherwise only while at least half of the other
    active sensors with a reading in epoch i (at least one) move."""
    visible = ks[_KS_VISIBLE, k] != 0
    n_oth = 0
    n_mov = 0
    for j in range(z.shape[1]):
        if j == k or not act[j] or np.isnan(z[i, j]):
            continue
        n_oth += 1
        if sk[_SK_SAME, j] < ks[_KS_STUCK, j]:
            n_mov += 1
    need = (n_oth + 1) // 2
    if need < 1:
        need = 1
    return visible or (n_oth > 0 and n_mov >= need)


@_step
def _signal_latch(z, i, h, act, ks, ci, latched, sk):
    """Latch out every active sensor whose signal-check run reached its length in epoch
    i — ``R_DEAD``, ``R_STUCK``, ``R_STATUS``, ``R_MISSING``, ``R_SATURATED``, checked in
    that order — unless the rest could no longer determine the 3-axis vector (the
    fail-safe floor: the sensor stays in, masked where it has no reading).

    ``z`` (m, N) u the readings; ``h`` (N, 3) axes; ``act`` (N,) bool the sensors active
    at the start of the epoch; ``ks``, ``ci`` the run lengths; ``latched`` (N,) bool and
    ``sk[_SK_EVENT]`` (the reason) are written for each sensor latched. Returns
    (sensors latched, an exclusion refused by the floor)."""
    nev = 0
    floor = False
    for k in range(z.shape[1]):
        if not act[k]:
            continue
        reason = 0
        if sk[_SK_ZERO, k] >= ks[_KS_DEAD, k]:
            reason = R_DEAD
        elif sk[_SK_SAME, k] >= ks[_KS_STUCK, k] and _stuck_confirmed(z, i, k, act, ks, sk):
            reason = R_STUCK
        elif sk[_SK_STATUS, k] >= ci[_CI_STATUS]:
            reason = R_STATUS
        elif sk[_SK_MISSING, k] >= ci[_CI_MISSING]:
            reason = R_MISSING
        elif sk[_SK_SAT, k] >= ci[_CI_SAT]:
            reason = R_SATURATED
        if reason != 0:
            if not _rank3_without(h, latched, k):
                floor = True
                continue
            sk[_SK_EVENT, k] = reason
            latched[k] = True  # so that a second one in this epoch sees the rest
            nev += 1
    return nev, floor


# ---------------------------------------------------------------- step: parity statistic

@_step
def _use_set(z, i, act, soft, sf, use_base, use, zc):
    """The sensors the parity test uses in epoch i (active, not masked) and their
    baseline-corrected readings ``zc = z − r̄`` (u; 0 outside the set; r̄ =
    ``sf[_SF_RBASE]`` when ``use_base``). Writes use (N,) bool and zc (N,). Returns
    (n_use, use_bits)."""
    n_use = 0
    use_bits = np.int64(0)
    for k in range(z.shape[1]):
        use[k] = act[k] and not soft[k]
        if use[k]:
            n_use += 1
            use_bits |= np.int64(1) << k
            zc[k] = z[i, k] - (sf[_SF_RBASE, k] if use_base else 0.0)
        else:
            zc[k] = 0.0
    return n_use, use_bits


@_step
def _static_solve(zc, use, w0h, ninv0, x0):
    """Static-weight solve x0 = (HᵀW0H)⁻¹HᵀW0·zc (u, instrument frame) over the used
    sensors ``use`` (N,) bool of a set solved before: its ninv0 = (HᵀW0H)⁻¹ (3, 3) is
    kept while the set repeats (the kernel calls :func:`~redins.nav.fusion.normal_solve`
    for a new set). The right-hand side uses the same products w0·h (``w0h`` (N, 3)) as
    ``normal_solve``, so x0 (3,) is bit-identical to a fresh solve."""
    b0 = b1 = b2 = 0.0
    for k in range(zc.shape[0]):
        if use[k]:
            zk = zc[k]
            b0 += w0h[k, 0] * zk
            b1 += w0h[k, 1] * zk
            b2 += w0h[k, 2] * zk
    x0[0] = ninv0[0, 0] * b0 + ninv0[0, 1] * b1 + ninv0[0, 2] * b2
    x0[1] = ninv0[1, 0] * b0 + ninv0[1, 1] * b1 + ninv0[1, 2] * b2
    x0[2] = ninv0[2, 0] * b0 + ninv0[2, 1] * b1 + ninv0[2, 2] * b2


@_step
def _inflated_residual(zc, use, h, sig2, x0, leak, ksf2, kmis2, r0, d, wd):
    """Residual of the static solve and, under motion, the variances inflated by the
    leakage of the scale-factor and misalignment errors of the current |x|.

    Parameters
    ----------
    zc : (N,) float64
        Baseline-corrected readings, u.
    use : (N,) bool
        The sensors used.
    h, sig2 : (N, 3), (N,)
        Axes (instrument frame) and noise variances, u².
    x0 : (3,) float64
        The static solve, u.
    leak : bool
        Inflate the variances by the leakage.
    ksf2, kmis2 : float
        Leakage variance factors (κσ_sf)² and (κσ_mis)² (rad²).
    r0, d, wd : (N,) float64, out
        Static residual u (zero outside ``use``); inflated variance u²; wd = 1/d.

    Returns
    -------
    float
        The largest leak variance relative to the noise variance (0: no leak).
    """
    n = zc.shape[0]
    for k in range(n):
        if use[k]:
            r0[k] = zc[k] - (h[k, 0] * x0[0] + h[k, 1] * x0[1] + h[k, 2] * x0[2])
        else:
            r0[k] = 0.0
    x2 = x0[0] * x0[0] + x0[1] * x0[1] + x0[2] * x0[2]
    lmax = 0.0
    for k in range(n):
        d[k] = sig2[k]
        if use[k] and leak:
            hx = h[k, 0] * x0[0] + h[k, 1] * x0[1] + h[k, 2] * x0[2]
            perp = x2 - hx * hx
            if perp < 0.0:
                perp = 0.0
            lk = ksf2 * hx * hx + kmis2 * perp
            d[k] += lk
            if lk > lmax * sig2[k]:
                lmax = lk / sig2[k]
        wd[k] = 1.0 / d[k]
    return lmax


@_step
def _fit_residual(r0, use, h, refit, xe, ninv0, r, ninv):
    """The residual r (N,) u that the statistic tests and the (HᵀWH)⁻¹ ninv (3, 3) that
    goes with it: with ``refit`` (leakage inflated the weights, and the kernel solved
    again: correction xe (3,) u) r = r0 − H·xe over the used sensors; otherwise the static
    solve stands, r = r0 and ninv = ninv0. r0 (N,) u is zero outside ``use``, so r is."""
    for a in range(3):
        for b in range(3):
            if not refit:
                ninv[a, b] = ninv0[a, b]
    for k in range(r0.shape[0]):
        if refit and use[k]:
            r[k] = r0[k] - (h[k, 0] * xe[0] + h[k, 1] * xe[1] + h[k, 2] * xe[2])
        else:
            r[k] = r0[k]


@_step
def _parity_stat(r, wd, use, h, ninv, infl, mkk):
    """Parity (snapshot χ²) statistic s = rᵀ W r / (1 + v) of the residual and the
    diagonal of the residual weight M = W − W H (HᵀWH)⁻¹ Hᵀ W.

    r (N,) u residual; wd (N,) 1/u² weights; use (N,) bool; h (N, 3) axes; ninv (3, 3)
    (HᵀWH)⁻¹ of the used set; infl = 1 + v, the baseline's variance factor. Writes mkk
    (N,) = M_kk (1/u², 0 outside ``use``). Returns s (dimensionless, χ² with n_use − 3
    dof for a healthy set)."""
    s = 0.0
    for k in range(r.shape[0]):
        if use[k]:
            s += r[k] * r[k] * wd[k]
            hk_n_hk = 0.0
            for a in range(3):
                for b in range(3):
                    hk_n_hk += h[k, a] * ninv[a, b] * h[k, b]
            mkk[k] = wd[k] - hk_n_hk * wd[k] * wd[k]
        else:
            mkk[k] = 0.0
    return s / infl


# ---------------------------------------------------------------- step: CUSUM

@_step
def _cusum_step(r, wd, mkk, use, infl, cs, sf):
    """One epoch of the two-sided CUSUM per sensor on the standardised residual
    y_k = (W r)_k / sqrt(M_kk (1 + v)):  S⁺ ← max(0, S⁺ + y − ν),  S⁻ ← max(0, S⁻ − y − ν).

    r (N,) u residual; wd (N,) 1/u² weights; mkk (N,) 1/u² diagonal of M; use (N,) bool;
    infl = 1 + v; ``cs[_CS_NU]``, ``cs[_CS_HC]`` reference value and threshold
    (standardised units); the sums ``sf[_SF_SP]``, ``sf[_SF_SM]`` are updated in place
    (sensors not used, or untestable, are left as they are). Returns True when a sum is
    above its threshold."""
    cus = False
    for k in range(r.shape[0]):
        if not use[k] or mkk[k] <= _MKK_MIN * wd[k]:
            continue
        y = r[k] * wd[k] / math.sqrt(mkk[k] * infl)
        nu = cs[_CS_NU, k]
        sf[_SF_SP, k] = max(0.0, sf[_SF_SP, k] + y - nu)
        sf[_SF_SM, k] = max(0.0, sf[_SF_SM, k] - y - nu)
        if sf[_SF_SP, k] > cs[_CS_HC, k] or sf[_SF_SM, k] > cs[_CS_HC, k]:
            cus = True
    return cus


# ---------------------------------------------------------------- step: baseline

@_step
def _baseline_watch(r0, use, use_base, cs, sf):
    """Before the baseline of a full epoch moves: keep the residual of the epoch, and tell
    whether a CUSUM is moving.

    r0 (N,) u the static residual of this epoch (of the baseline-corrected readings);
    use (N,) bool the sensors used; ``use_base`` the baseline is used. Writes
    ``sf[_SF_RLAST]`` = r0 + r̄ (u, zero outside ``use``). Returns True when a CUSUM sum
    of a used sensor is above ``_CUSUM_WARN``·h (``cs[_CS_HC]``): that freezes the
    baseline too."""
    moving = False
    for k in range(r0.shape[0]):
        sf[_SF_RLAST, k] = (r0[k] + (sf[_SF_RBASE, k] if use_base else 0.0)) if use[k] else 0.0
        if use[k] and (sf[_SF_SP, k] > _CUSUM_WARN * cs[_CS_HC, k] or sf[_SF_SM, k] > _CUSUM_WARN * cs[_CS_HC, k]):
            moving = True
    return moving


@_step
def _baseline_update(r0, use, lam_base, sf, ist, fst):
    """One healthy epoch into the slow baseline r̄ = ``sf[_SF_RBASE]`` (u), the mean of
    the static residual (the turn-on biases as the parity sees them): gain 1/n over the
    first epochs, then ``lam_base`` per epoch (r̄ += λ·r0 over the used sensors, r0 (N,)
    u of the baseline-corrected readings, use (N,) bool). Updates the count
    ``ist[_I_NBASE]`` and the baseline's error variance ``fst[_F_BASEV]`` relative to
    one epoch's residual, v ← (1 − λ)²v + λ². The kernel calls it for full, quiet,
    alarm-free epochs only (:func:`_baseline_watch`)."""
    nb = ist[_I_NBASE] + 1
    lam = 1.0 / nb
    if lam < lam_base:
        lam = lam_base
    ist[_I_NBASE] = nb
    for k in range(r0.shape[0]):
        if use[k]:
            sf[_SF_RBASE, k] += lam * r0[k]
    fst[_F_BASEV] = (1.0 - lam) * (1.0 - lam) * fst[_F_BASEV] + lam * lam


# ---------------------------------------------------------------- step: isolation

@_step
def _pending_step(chi, cus, full, use, r0, detect, k_clear, sf, ist):
    """Bookkeeping of the pending alarm (detected, not isolated yet).

    A χ² or CUSUM alarm (``chi``, ``cus``) raises it when ``detect`` (cause ``R_CHI2`` /
    ``R_CUSUM``, onset = this epoch); while it is pending, each full epoch (``full``: all
    active sensors used) adds its static residual r0 (N,) u of the used sensors
    (``use`` (N,) bool) to ``sf[_SF_SUMR]``; ``k_clear`` alarm-free epochs clear it (and
    the CUSUM sums). ``ist`` slots updated in place. Returns True while it is pending."""
    alarm = chi or cus
    start = detect and alarm and ist[_I_PEND] == 0
    if start:
        ist[_I_PEND] = 1
        ist[_I_ONSET] = ist[_I_EPOCH] - 1
        ist[_I_COUNT] = 0
        ist[_I_QUIET] = 0
        ist[_I_CAUSE] = R_CHI2 if chi else R_CUSUM
    pend = ist[_I_PEND] != 0
    clear = False
    if pend:
        if full:
            ist[_I_COUNT] += 1
        if alarm:
            ist[_I_QUIET] = 0
        else:
            ist[_I_QUIET] += 1
            if ist[_I_QUIET] >= k_clear:
                clear = True
                ist[_I_PEND] = 0
                ist[_I_CONFN] = 0
    for k in range(r0.shape[0]):
        if start:
            sf[_SF_SUMR, k] = 0.0
        if pend and full and use[k]:
            sf[_SF_SUMR, k] += r0[k]
        if clear:
            sf[_SF_SP, k] = 0.0
            sf[_SF_SM, k] = 0.0
    return ist[_I_PEND] != 0


@_step
def _glt_snapshot(s, dof, r, wd, mkk, use, h, ninv, infl, thr, margin):
    """Single-epoch generalised likelihood test: the sensor k maximising
    t_k = (W r)_k² / (M_kk (1 + v)), accepted when the rest is consistent
    (s − t_k ≤ thr[_T_ISO, dof − 1]), t_k leads the second best by ``margin`` and the two
    are not fully correlated. s the χ² statistic, dof its degrees of freedom; r (N,) u,
    wd (N,) 1/u², mkk (N,) 1/u², use (N,) bool, h (N, 3), ninv (3, 3) as in
    :func:`_parity_stat`; infl = 1 + v. Returns the candidate (0-based) or −1."""
    k1 = -1
    k2 = -1
    t1 = -1.0
    t2 = -1.0
    for k in range(r.shape[0]):
        if not use[k] or mkk[k] <= _MKK_MIN * wd[k]:
            continue
        g = r[k] * wd[k]
        t = g * g / mkk[k] / infl
        if t > t1:
            k2, t2 = k1, t1
            k1, t1 = k, t
        elif t > t2:
            k2, t2 = k, t
    ok = k1 >= 0 and k2 >= 0
    j1 = k1 if ok else 0  # (without two candidates the figures below are not used)
    j2 = k2 if ok else 0
    hnh = 0.0
    for a in range(3):
        for b in range(3):
            hnh += h[j1, a] * ninv[a, b] * h[j2, b]
    mjk = -hnh * wd[j1] * wd[j2]
    den = mkk[j1] * mkk[j2]
    thr_iso = thr[_T_ISO, dof - 1]
    rho = abs(mjk) / math.sqrt(den) if den > 0.0 else 1.0
    if ok and s - t1 <= thr_iso and t1 - t2 >= margin and rho < _RHO_MAX:
        return k1
    return -1


@_step
def _glt_accumulated(dof, use, w0, M0, sf, cnt, slow2, thr, margin):
    """Generalised likelihood test on the mean residual r̄ = sum_r/cnt (u, ``sf[_SF_SUMR]``)
    of the ``cnt`` full epochs of a pending alarm, with the static weights w0 (N,) 1/u² and
    residual weight M0 (N, N). Slow residual content does not average out: the effective
    count is n/(1 + n·slow2). Accepted when the mean itself is significant
    (thr[_T_CHI2, dof]) and, as in :func:`_glt_snapshot`, the rest is consistent, the best
    leads by ``margin`` and the two best are not fully correlated. Returns the candidate
    (0-based) or −1."""
    # slow residual content does not average out: Var(mean) ∝ 1/n + slow²
    neff = cnt / (1.0 + cnt * slow2)
    sbar = 0.0
    k1 = -1
    k2 = -1
    t1 = -1.0
    t2 = -1.0
    for k in range(use.shape[0]):
        if not use[k]:
            continue
        rb = sf[_SF_SUMR, k] / cnt
        sbar += rb * rb * w0[k]
        if M0[k, k] <= _MKK_MIN * w0[k]:
            continue
        g = rb * w0[k]
        t = neff * g * g / M0[k, k]
        if t > t1:
            k2, t2 = k1, t1
            k1, t1 = k, t
        elif t > t2:
            k2, t2 = k, t
    sbar *= neff
    ok = k1 >= 0 and k2 >= 0
    j1 = k1 if ok else 0  # (without two candidates the figures below are not used)
    j2 = k2 if ok else 0
    den = M0[j1, j1] * M0[j2, j2]
    rho = abs(M0[j1, j2]) / math.sqrt(den) if den > 0.0 else 1.0
    thr_chi, thr_iso = thr[_T_CHI2, dof], thr[_T_ISO, dof - 1]
    if ok and sbar > thr_chi and sbar - t1 <= thr_iso and t1 - t2 >= margin and rho < _RHO_MAX:
        return k1
    return -1


@_step
def _confirm_step(cand, h, latched, confirm, ist):
    """Confirmation of an isolated candidate (``cand`` ≥ 0, 0-based): isolated ``confirm``
    epochs in a row, it is to be latched, unless the rest could not determine the 3-axis
    vector (the floor; ``h`` (N, 3) axes, ``latched`` (N,) bool). ``ist[_I_CONFK]``,
    ``ist[_I_CONFN]`` (the run) are updated. Returns (latch now, refused by the floor)."""
    rest_ok = _rank3_without(h, latched, cand)
    if ist[_I_CONFK] == cand:
        ist[_I_CONFN] += 1
    else:
        ist[_I_CONFK] = cand
        ist[_I_CONFN] = 1
    done = ist[_I_CONFN] >= confirm
    # the floor: refused, the alarm stays pending, reported
    return done and rest_ok, done and not rest_ok


# ---------------------------------------------------------------- the epoch loop

@_step
def _write_epoch(i, latched, soft, sbit, al, s, dof, cand, out, stat):
    """Outputs of epoch i: excluded = latched | masked-in-this-epoch bits, ALARM_* bits
    ``al``, χ² statistic ``s``, ``dof``, candidate ``cand`` (into ``out`` (_NOUT, m) and
    ``stat`` (m,); ``sbit`` (N,) bool scratch)."""
    for k in range(latched.shape[0]):
        sbit[k] = (not latched[k]) and soft[k]
    out[_O_EXCL, i] = _bits(latched) | _bits(sbit)
    out[_O_ALARM, i] = al
    out[_O_DOF, i] = dof
    out[_O_CAND, i] = cand
    stat[i] = s


@njit(cache=True, error_model="numpy", nogil=True)  # nogil: Block1 runs gyro and accel in two threads
def _fdi_kernel(i0, z, flags, h, M0, thr, cs, ks, cf, ci, sb, sk, sf, ist, fst, out, stat):
    """The epochs i0.. of a block (:meth:`FaultManager.process`), each through the signal
    checks and then the statistical layers (parity statistic, CUSUM, baseline, pending
    alarm, isolation), until the end of the block or until an exclusion is latched (the
    caller then reconfigures and calls again from the next epoch).

    Why 17 parameters (over the ≈ 15 of the style rule): the block, the model and each of
    configuration, state and outputs as a few contiguous arrays with named rows (layouts
    above), not tuples of arrays; numba types every argument of every call (a 1-epoch
    block per call on the real-time path), so fewer, flatter arguments keep that cost
    low, and a tuple would cost a reference-count pair per member where it is unpacked.
    Packing further (state of other dtypes into one array) would only hide the groups.

    The steps are inlined (``_step``): the epoch loop itself holds no reference
    counting, so the split costs no time against one long function.

    Returns
    -------
    (int, int)
        The index of the next epoch to process, and 1 if an exclusion was latched in the
        epoch before it (``sk[_SK_EVENT]`` holds the reasons), else 0.
    """
    m, n = z.shape
    latched = sb[_SB_LATCHED]
    sig2, w0 = cs[_CS_SIG2], cs[_CS_W0]
    leak, detect, iso = ci[_CI_LEAK] != 0, ci[_CI_DETECT] != 0, ci[_CI_ISO] != 0
    cusum_on, use_base = ci[_CI_CUSUM] != 0, ci[_CI_BASE] != 0
    # the scalar configuration as locals, read once per call
    ksf2, kmis2, quiet_leak, margin = cf[_CF_KSF2], cf[_CF_KMIS2], cf[_CF_QUIET], cf[_CF_MARGIN]
    lam_base, gate, slow2 = cf[_CF_LAM], cf[_CF_GATE], cf[_CF_SLOW2]
    k_clear, k_accum, confirm = ci[_CI_CLEAR], ci[_CI_ACCUM], ci[_CI_CONFIRM]
    act, soft, use, sbit = (np.empty(n, np.bool_), np.empty(n, np.bool_), np.empty(n, np.bool_),
                            np.empty(n, np.bool_))
    zc, r0, r, d, wd, mkk = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    x0, xe, ninv0, ninv = np.empty(3), np.empty(3), np.empty((3, 3)), np.empty((3, 3))
    w0h = np.empty((n, 3))
    for k in range(n):
        for a in range(3):
            w0h[k, a] = w0[k] * h[k, a]
    last_use = np.int64(-1)  # the set of the last normal_solve (none yet), and whether it spanned 3-D
    last_ok = False
    for i in range(i0, m):
        ist[_I_EPOCH] += 1
        n_act = 0
        for k in range(n):
            act[k] = not latched[k]
            if act[k]:
                n_act += 1
            sk[_SK_EVENT, k] = 0
        # ---- signal checks
        nsoft = _signal_runs(z, flags, i, act, cs, sb, sk, sf, soft)
        nev, floor = _signal_latch(z, i, h, act, ks, ci, latched, sk)
        pend = ALARM_PENDING if ist[_I_PEND] != 0 else 0
        if nev > 0:
            for k in range(n):
                if sk[_SK_EVENT, k] != 0:
                    soft[k] = False
            _write_epoch(i, latched, soft, sbit, ALARM_HARD | pend | (ALARM_FLOOR if floor else 0), np.nan, 0, -1,
                         out, stat)
            return i + 1, 1
        al = (ALARM_SOFT if nsoft > 0 else 0) | (ALARM_FLOOR if floor else 0)
        # ---- parity statistic
        n_use, use_bits = _use_set(z, i, act, soft, sf, use_base, use, zc)
        full = n_use == n_act
        s = np.nan
        dof = 0
        cand = -1
        if n_use >= _N_PARITY:
            if use_bits != last_use:  # a new set: (HᵀW0H)⁻¹ afresh, kept while the set repeats
                last_ok = normal_solve(zc, h, w0, use, x0, ninv0)
                last_use = use_bits
            elif last_ok:
                _static_solve(zc, use, w0h, ninv0, x0)
        if n_use < _N_PARITY:
            al |= ALARM_NOTEST | (ALARM_NOFIX if n_use < _N_FIX else 0)
        elif not last_ok:
            al |= ALARM_NOTEST | ALARM_NOFIX
        else:
            lmax = _inflated_residual(zc, use, h, sig2, x0, leak, ksf2, kmis2, r0, d, wd)
            refit = leak and lmax > 0.0  # the weights moved: solve again
            if refit:
                normal_solve(r0, h, wd, use, xe, ninv)
            _fit_residual(r0, use, h, refit, xe, ninv0, r, ninv)
            quiet = lmax <= quiet_leak
            # baseline variance correction: Var(r − r̄) = (1 + v)·Var(r)
            infl = 1.0 + (fst[_F_BASEV] if use_base else 0.0)
            s = _parity_stat(r, wd, use, h, ninv, infl, mkk)
            dof = n_use - 3
            chi = s > thr[_T_CHI2, dof]
            # ---- CUSUM, once the baseline's own error is small
            cus = False
            if (full and cusum_on and n_act >= _N_PARITY and quiet
                    and ((not use_base) or fst[_F_BASEV] <= gate)):
                cus = _cusum_step(r, wd, mkk, use, infl, cs, sf)
            al |= (ALARM_CHI2 if chi else 0) | (ALARM_CUSUM if cus else 0)
            # ---- baseline, pending alarm
            if full:
                suspicious = chi or cus or ist[_I_PEND] != 0 or not quiet
                moving = _baseline_watch(r0, use, use_base, cs, sf)
                if use_base and not (suspicious or (cusum_on and moving)):
                    _baseline_update(r0, use, lam_base, sf, ist, fst)
            pending = ist[_I_PEND] != 0
            if pending or (detect and (chi or cus)):
                pending = _pending_step(chi, cus, full, use, r0, detect, k_clear, sf, ist)
            # ---- isolation
            if iso and full and n_act >= _N_ISOLATE and pending:
                if chi:
                    cand = _glt_snapshot(s, dof, r, wd, mkk, use, h, ninv, infl, thr, margin)
                if cand < 0 and ist[_I_COUNT] >= k_accum:
                    cand = _glt_accumulated(dof, use, w0, M0, sf, ist[_I_COUNT], slow2, thr, margin)
                if cand >= 0:
                    latch, refused = _confirm_step(cand, h, latched, confirm, ist)
                    if refused:
                        al |= ALARM_FLOOR
                    if latch:
                        latched[cand] = True
                        sk[_SK_EVENT, cand] = ist[_I_CAUSE]
                        _write_epoch(i, latched, soft, sbit, al | ALARM_PENDING, s, dof, cand, out, stat)
                        return i + 1, 1
        _write_epoch(i, latched, soft, sbit, al | (ALARM_PENDING if ist[_I_PEND] != 0 else 0), s, dof, cand,
                     out, stat)
    return m, 0


# --------------------------------------------------------------------------------------
# results
# --------------------------------------------------------------------------------------

@dataclass
class FdiEvent:
    """One latched exclusion.

    ``fused_shift`` (3,) = x̂_new − x̂_old, the change of the fused output (LS/WLS with the
    configured σ) caused by this reconfiguration, evaluated on the mean residual of the
    alarm period (or of the exclusion epoch): add it to the navigation filter's fused-bias
    state if that state had absorbed the fault (a long-pending alarm).
    ``fused_shift_healthy`` (3,): the same on the healthy baseline residual (the turn-on
    biases only): add this one when the fault was excluded before the filter could react.
    Their difference is the removed fault contribution −H⁺_old[:, k]·b̂_k. ``shift_cov``
    (3,3) is the covariance of ``fused_shift`` from the residual noise.
    Simultaneous exclusions are reported as consecutive events whose shifts add up.
    """

    epoch: int  # index in the block
    t: float  # s (NaN when the block had no times)
    sensor: int  # 0-based
    reason: str
    b_hat: float  # estimated bias of the sensor (residual GLT), u
    fused_shift: np.ndarray
    fused_shift_healthy: np.ndarray
    shift_cov: np.ndarray
    n_active: int  # sensors left after the exclusion
    mask: int  # latched-exclusion bits after the event (bit k = sensor k, 0-based)
    fault_s: float = 0.0  # how long the fault was in the solution before the exclusion, s

    @property
    def sensor_number(self) -> int:
        """1-based module number."""
        return self.sensor + 1


@dataclass
class FdiBlock:
    """Per-epoch output of :meth:`FaultManager.process` for m epochs.

    ``excluded`` (m,) int64: bit k set = sensor k (0-based) not used in that epoch
    (latched or masked for the epoch); ``latched`` (m,) the latched part; ``alarm`` (m,)
    ALARM_* bits; ``stat`` (m,) χ² statistic (NaN without test); ``dof`` (m,);
    ``threshold`` (m,); ``candidate`` (m,) sensor isolated in that epoch (−1 none);
    ``var`` (m, N) online noise variance estimates before each epoch (for WLS);
    ``events``: latched exclusions in the block.
    """

    kind: str
    excluded: np.ndarray
    latched: np.ndarray
    alarm: np.ndarray
    stat: np.ndarray
    dof: np.ndarray
    threshold: np.ndarray
    candidate: np.ndarray
    var: np.ndarray
    events: list[FdiEvent] = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.excluded.shape[0])

    def fdi_bits(self) -> np.ndarray:
        """CONVENTIONS ``fdi`` field: gyro k → bit k−1, accelerometer k → bit 15+k."""
        return fdi_word(self.excluded, self.kind)

    def mask(self, n: int) -> np.ndarray:
        """(m, n) bool: True where sensor k is excluded in epoch i."""
        return ((self.excluded[:, None] >> np.arange(n)[None, :]) & 1).astype(bool)

    def masked(self, z) -> np.ndarray:
        """Copy of z (m, N) with the excluded readings set to NaN (input of ls_fuse/wls_fuse)."""
        z = np.asarray(z, dtype=float)
        if z.ndim != 2 or z.shape[0] != self.excluded.shape[0]:
            raise ValueError(f"z must be ({self.excluded.shape[0]}, N), got {z.shape}")
        out = np.empty(z.shape)
        _masked_copy(z, np.ascontiguousarray(self.excluded, dtype=np.int64), out)
        return out


def fdi_word(excluded, kind: str) -> np.ndarray:
    """Sensor bit mask (bit k = sensor k, 0-based) → CONVENTIONS ``fdi`` bits."""
    e = np.asarray(excluded, dtype=np.int64)
    if kind == "gyro":
        return e & 0xFFFF
    if kind == "accel":
        return (e & 0xFFFF) << 16
    raise ValueError(f"kind must be 'gyro' or 'accel', got {kind!r}")


# --------------------------------------------------------------------------------------
# the manager
# --------------------------------------------------------------------------------------

def _mask_of(latched) -> int:
    """Bit k set for each True latched[k] (a Python int)."""
    b = 0
    for k, v in enumerate(latched.tolist()):
        if v:
            b |= 1 << k
    return b


def _static_mats(h, sig2, active):
    """Static WLS (W0 = 1/σ²) on the active set: A0 (3, N) estimator, M0 (N, N)
    residual weight W0 − W0 H (HᵀW0H)⁻¹ Hᵀ W0, zero outside the active set."""
    n = h.shape[0]
    idx = np.flatnonzero(active)
    A = np.zeros((3, n))
    M = np.zeros((n, n))
    if idx.size >= 3 and geo.rank(h[idx]) == 3:
        Hs = h[idx]
        w = 1.0 / sig2[idx]
        A[:, idx] = geo.wls_pinv(Hs, sig2[idx])
        Ninv = np.linalg.inv(Hs.T @ (Hs * w[:, None]))
        Ms = np.diag(w) - (w[:, None] * Hs) @ Ninv @ (Hs.T * w[None, :])
        M[np.ix_(idx, idx)] = Ms
    return A, M


def _state_row(group: str, row: int, doc: str) -> property:
    """A FaultManager attribute that is row ``row`` of its kernel state array ``group``
    (a view: in-place writes reach the kernel; assignment copies the values in)."""

    def get(self):
        return getattr(self, group)[row]

    def put(self, value):
        getattr(self, group)[row] = value

    return property(get, put, doc=doc)


class FaultManager:
    """Stateful fault detection, isolation and reconfiguration for one sensor kind.

    Args:
        h: (N, 3) sensor axes, instrument frame (the calibrated axes if available).
        kind: "gyro" or "accel" (only for the ``fdi`` bit layout and messages).
        sigma: (N,) or scalar white-noise 1σ of each sensor's epoch value (u, epoch rate).
        dt: epoch length, s (turns the time-based options into epochs, and pfa into a
            false-alarm rate per hour).
        config: :class:`FdiConfig`.
        resolution: optional (N,) or scalar lattice step of an epoch value (u; LSB/n for
            a 12-bit module averaged over n samples, 0 = no lattice): the dead and stuck
            checks take run lengths that a healthy sensor on that lattice does not reach
            (:func:`signal_run_epochs`). None (or NaN for a sensor): the configured runs, and an
            unchanged output counts as stuck only while most of the others move.
        full_scale: optional (N,) or scalar range (u): |z| ≥ full_scale_fraction·range
            counts as saturated.

    Per block the chain calls :meth:`process`, sets the excluded readings to NaN
    (``FdiBlock.masked``), fuses them (``ls_fuse`` / ``wls_fuse(var=out.var)``), applies
    the ``fused_shift`` of each event to its navigation filter's bias state, and, while
    :attr:`pending` is set and N_active = 4, isolates by solution separation (re-running
    its filter from before :attr:`pending_onset_t` without each candidate) and calls
    :meth:`exclude`; :meth:`pending_signatures` tells it how far each hypothesis has moved
    the fused output, to widen the filter while no decision is possible.
    """

    def __init__(self, h, kind: Literal["gyro", "accel"], sigma, dt: float,
                 config: FdiConfig | None = None, resolution=None, full_scale=None):
        if kind not in ("gyro", "accel"):
            raise ValueError(f"kind must be 'gyro' or 'accel', got {kind!r}")
        self.kind = kind
        self.h = np.array(h, dtype=float)  # own copy
        if self.h.ndim != 2 or self.h.shape[1] != 3:
            raise ValueError(f"h must be (N, 3), got {self.h.shape}")
        n = self.n = self.h.shape[0]
        if n > 16:
            raise ValueError("at most 16 sensors per kind (fdi bit field)")
        sig = np.broadcast_to(np.asarray(sigma, dtype=float), (n,)).copy()
        if not np.all(np.isfinite(sig)) or np.any(sig <= 0):
            raise ValueError("sigma must be positive and finite")
        if not dt > 0:
            raise ValueError("dt must be positive")
        self.sigma = sig
        self.sig2 = sig ** 2
        self.w0 = 1.0 / self.sig2
        self.dt = float(dt)
        self.cfg = config or FdiConfig()
        c = self.cfg
        ep = lambda s: max(1, int(math.ceil(s / self.dt - 1e-9)))  # noqa: E731
        self.k_status, self.k_missing, self.k_sat = ep(c.status_latch_s), ep(c.missing_latch_s), \
            ep(c.saturation_latch_s)
        self.k_clear = ep(c.pending_clear_s)
        self.k_noise = ep(c.noise_persist_s)
        self.tol = c.stuck_tol * self.sigma
        if resolution is None:
            self.noise_visible = np.zeros(n, bool)
            self.resolution = None
        else:
            self.resolution = np.broadcast_to(np.asarray(resolution, dtype=float), (n,)).copy()
            if np.any(np.isinf(self.resolution)) or np.any(self.resolution < 0):
                raise ValueError("resolution must be finite and ≥ 0 (NaN = unknown)")
            # the run lengths below are safe on the lattice, so an unchanged output is
            # stuck whether or not the others move; where the lattice is unknown (NaN),
            # only while most of the others move
            self.noise_visible = np.isfinite(self.resolution)
        # reading-only checks: run lengths from the lattice (per sensor, §4.5)
        self.k_dead = signal_run_epochs(ep(c.dead_s), self.p_exact_value(), c.signal_fa_per_hour,
                                        self.dt, c.signal_max_s)
        self.k_stuck = signal_run_epochs(ep(c.stuck_s), self.p_repeat(), c.signal_fa_per_hour,
                                         self.dt, c.signal_max_s)
        if full_scale is None:
            self.full_scale = np.full(n, np.inf)
        else:
            self.full_scale = c.full_scale_fraction * np.broadcast_to(np.asarray(full_scale, float), (n,))

        self.thr = np.full(n + 1, np.inf)
        self.thr_c = np.full(n + 1, np.inf)
        for dof in range(1, n + 1):
            self.thr[dof] = chi2.isf(c.pfa, dof)
            self.thr_c[dof] = chi2.isf(c.iso_pfa, dof)
        self.lam_base = min(1.0, self.dt / c.baseline_tau_s)
        self._thr = np.stack([self.thr, self.thr_c])  # the kernel's (2, N+1) rows _T_*
        # state: the kernel's arrays (layouts above _fdi_kernel), read and written through
        # the named row views below (latched, zprev, run_same, sp, rbase, ...)
        self._sb = np.zeros((_NSB, n), bool)
        self._sk = np.zeros((_NSK, n), np.int64)
        self._sf = np.zeros((_NSF, n))
        self.ist = np.zeros(9, np.int64)
        self.ist[_I_CONFK] = -1
        self.fst = np.zeros(1)
        self.noise = OnlineNoise(self.h, self.sig2, self.dt, tau=c.noise_tau_s)
        self.noise_run = np.zeros(n, np.int64)
        self.events: list[FdiEvent] = []
        self._t_last = math.nan
        self._onset_t = math.nan
        self._reconfigure()

    # ------------------------------------------------------------------ state (kernel rows)
    latched = _state_row("_sb", _SB_LATCHED, "(N,) bool: sensors latched out.")
    have_prev = _state_row("_sb", _SB_PREV, "(N,) bool: a previous reading is known (stuck check).")
    run_same = _state_row("_sk", _SK_SAME, "(N,) int64: epochs of unchanged output.")
    run_zero = _state_row("_sk", _SK_ZERO, "(N,) int64: epochs of exactly zero output / dead code.")
    run_status = _state_row("_sk", _SK_STATUS, "(N,) int64: epochs with the status bit set.")
    run_missing = _state_row("_sk", _SK_MISSING, "(N,) int64: epochs without a reading.")
    run_sat = _state_row("_sk", _SK_SAT, "(N,) int64: epochs saturated.")
    zprev = _state_row("_sf", _SF_ZPREV, "(N,) float: the previous reading, u.")
    sp = _state_row("_sf", _SF_SP, "(N,) float: upper CUSUM sums (standardised).")
    sm = _state_row("_sf", _SF_SM, "(N,) float: lower CUSUM sums (standardised).")
    sum_r = _state_row("_sf", _SF_SUMR, "(N,) float: residual sum of the pending alarm's full epochs, u.")
    rbase = _state_row("_sf", _SF_RBASE, "(N,) float: the residual baseline r̄, u.")
    r_last = _state_row("_sf", _SF_RLAST, "(N,) float: the residual of the last full epoch, u.")

    # ------------------------------------------------------------------ signal statistics
    def p_exact_value(self) -> np.ndarray:
        """(N,) upper bound of the probability that a healthy epoch value equals one given
        lattice value (e.g. the dead code 0): q/(√(2π)·σ)·LATTICE_SAFETY, q = resolution
        (0 without a lattice), capped at 1. It is the density peak of N(μ, σ²) times the
        lattice step, so it holds for any true value μ."""
        if self.resolution is None:
            return np.zeros(self.n)
        q = np.nan_to_num(self.resolution, nan=0.0)
        return np.minimum(1.0, LATTICE_SAFETY * q / (math.sqrt(2 * math.pi) * self.sigma))

    def p_repeat(self) -> np.ndarray:
        """(N,) upper bound of the probability that two consecutive healthy epoch values
        coincide on the lattice: q/(√(2π)·√2·σ)·LATTICE_SAFETY (their difference has σ√2)."""
        return self.p_exact_value() / math.sqrt(2.0)

    # ------------------------------------------------------------------ configuration
    @property
    def active(self) -> np.ndarray:
        """(N,) bool: sensors not latched out."""
        return ~self.latched

    @property
    def n_active(self) -> int:
        return int(np.count_nonzero(~self.latched))

    @property
    def mask_bits(self) -> int:
        """Latched exclusions, bit k = sensor k (0-based)."""
        return _mask_of(self.latched)

    @property
    def pinv(self) -> np.ndarray:
        """(3, N) fusion matrix of the active sensors (WLS with the configured σ; zeros in
        excluded columns): x̂ = pinv @ z."""
        return self.A0.copy()

    @property
    def pending(self) -> bool:
        """An alarm has been detected and not isolated (nor cleared) yet."""
        return bool(self.ist[_I_PEND])

    @property
    def pending_epochs(self) -> int:
        """Full epochs accumulated since the pending alarm started."""
        return int(self.ist[_I_COUNT]) if self.pending else 0

    @property
    def pending_onset_t(self) -> float:
        """Time (s) of the epoch that raised the pending alarm (NaN if none / no times)."""
        if not self.pending:
            return math.nan
        return self._onset_t

    @property
    def baseline_variance_factor(self) -> float:
        """v: the residual baseline's error variance relative to one epoch's residual; the
        test uses Var(r − r̄) = (1 + v)·Var(r), so the MDB of the moment is
        figures()['mdb']·sqrt(1 + v) (v → λ/(2 − λ), λ = dt/baseline_tau_s, in steady
        state; 1/n during the first n ≤ baseline_tau_s/dt healthy epochs)."""
        return float(self.fst[_F_BASEV]) if self.cfg.baseline else 0.0

    def _reconfigure(self) -> None:
        act = ~self.latched
        self.A0, self.M0 = _static_mats(self.h, self.sig2, act)
        c = self.cfg
        n = self.n
        self.nu = np.zeros(n)
        self.hc = np.full(n, np.inf)
        self.drift_rate = np.full(n, np.nan)
        self.drift_delay = np.full(n, np.nan)
        self.mdb = np.full(n, np.inf)
        idx = np.flatnonzero(act)
        self._figs = None
        if idx.size >= 4 and geo.rank(self.h[idx]) == 3:
            Hw = self.h[idx] / self.sigma[idx, None]
            self.mdb[idx] = geo.mdb(Hw, 1.0, c.pfa, c.pmd) * self.sigma[idx]
            arl1 = 3600.0 / (c.cusum_fa_per_hour * self.dt) * 2 * idx.size  # one-sided, per sensor
            for k in idx:
                mkk = self.M0[k, k]
                if not (mkk > 1e-14 * self.w0[k]) or not np.isfinite(self.mdb[k]):
                    continue
                rate = c.drift_rate_min if c.drift_rate_min is not None else self.mdb[k] / c.drift_time_s
                self.drift_rate[k] = rate
                if not c.cusum:
                    continue
                a = rate * self.dt * math.sqrt(mkk)
                nu_min = c.cusum_nu_min if c.cusum_nu_min is not None else 5.0 * c.slow_sigma
                nu, hh, dl = cusum_design(a, arl1, nu_min)
                self.nu[k], self.hc[k] = nu, hh
                self.drift_delay[k] = dl * self.dt
        # the CUSUM waits until the baseline's own error (1σ = sqrt(v) in standardised
        # units, a persistent bias for the CUSUM) is below ν/10
        fin = self.nu[self.nu > 0]
        self.base_gate = float((0.1 * fin.min()) ** 2) if fin.size else 0.0
        self.sp[:] = 0.0
        self.sm[:] = 0.0
        self.ist[_I_PEND] = 0
        self.ist[_I_COUNT] = 0
        self.ist[_I_CONFN] = 0
        self.ist[_I_CONFK] = -1
        self.sum_r[:] = 0.0
        if self.noise.active.tolist() != act.tolist():
            self.noise.reconfigure(act)
        self._pack_config()

    def _pack_config(self) -> None:
        """The kernel's configuration arrays (``_cs``, ``_ks``, ``_cf``, ``_ci``; layouts
        above _fdi_kernel) from the configuration in force (σ, checks, CUSUM design)."""
        c = self.cfg
        n = self.n
        cs = np.empty((_NCS, n))
        cs[_CS_SIG2], cs[_CS_W0], cs[_CS_TOL] = self.sig2, self.w0, self.tol
        cs[_CS_FULL], cs[_CS_NU], cs[_CS_HC] = self.full_scale, self.nu, self.hc
        ks = np.empty((_NKS, n), np.int64)
        ks[_KS_DEAD], ks[_KS_STUCK], ks[_KS_VISIBLE] = self.k_dead, self.k_stuck, self.noise_visible
        cf = np.empty(_NCF)
        cf[_CF_KSF2] = (c.leak_sigmas * c.sf_sigma) ** 2
        cf[_CF_KMIS2] = (c.leak_sigmas * c.misalignment_sigma) ** 2
        cf[_CF_QUIET], cf[_CF_MARGIN], cf[_CF_LAM] = c.quiet_leak, c.iso_margin, self.lam_base
        cf[_CF_GATE], cf[_CF_SLOW2] = self.base_gate, c.slow_sigma ** 2
        ci = np.empty(_NCI, np.int64)
        ci[_CI_LEAK] = c.sf_sigma > 0.0 or c.misalignment_sigma > 0.0
        ci[_CI_DETECT], ci[_CI_ISO], ci[_CI_CUSUM], ci[_CI_BASE] = True, c.isolate, c.cusum, c.baseline
        ci[_CI_CONFIRM], ci[_CI_STATUS], ci[_CI_MISSING] = c.confirm_epochs, self.k_status, self.k_missing
        ci[_CI_SAT], ci[_CI_CLEAR], ci[_CI_ACCUM] = self.k_sat, self.k_clear, c.accum_min_epochs
        self._cs, self._ks, self._cf, self._ci = cs, ks, cf, ci

    # ------------------------------------------------------------------ figures
    def figures(self) -> dict:
        """Design figures of the current configuration: χ² threshold and false alarms per
        hour, MDB per sensor (u, at pfa/pmd), detectability/isolability, CUSUM design
        (ν, h, minimum drift rate u/s, designed delay s) and its false alarms per hour,
        signal-check delays (s)."""
        c = self.cfg
        idx = np.flatnonzero(~self.latched)
        dof = max(idx.size - 3, 0)
        f = {"n_active": int(idx.size), "dof": dof, "pfa": c.pfa,
             "threshold": float(self.thr[dof]) if dof else math.inf,
             "fa_per_hour_chi2": c.pfa * 3600.0 / self.dt if dof else 0.0,
             "fa_per_hour_cusum": c.cusum_fa_per_hour if (c.cusum and dof) else 0.0,
             "mdb": self.mdb.copy(), "pmd": c.pmd,
             "cusum_nu": self.nu.copy(), "cusum_h": self.hc.copy(),
             "drift_rate_min": self.drift_rate.copy(), "drift_delay_s": self.drift_delay.copy(),
             "stuck_delay_s": _run_delay(self.k_stuck, self.dt),
             "dead_delay_s": _run_delay(self.k_dead, self.dt),
             "status_delay_s": self.k_status * self.dt}
        if idx.size >= 3:
            g = geo.figures(self.h[idx] / self.sigma[idx, None])
            f["detectable"], f["isolable"] = g["detectable"], g["isolable"]
        else:
            f["detectable"] = f["isolable"] = False
        if self.resolution is not None:
            # bounds of the healthy false alarms of the reading-only checks (lattice)
            on_s = self.k_stuck < K_NEVER
            on_d = self.k_dead < K_NEVER
            f["false_stuck_per_hour"] = float(np.sum(np.where(on_s, self.p_repeat() ** np.minimum(
                self.k_stuck, 10**6), 0.0)) * 3600.0 / self.dt)
            f["false_dead_per_hour"] = float(np.sum(np.where(on_d, self.p_exact_value() ** np.minimum(
                self.k_dead, 10**6), 0.0)) * 3600.0 / self.dt)
        return f

    # ------------------------------------------------------------------ processing
    def process(self, z, t=None, status=None, saturated=None, dead=None) -> FdiBlock:
        """Process a block of m epochs.

        Args:
            z: (m, N) epoch readings, u (NaN = no reading).
            t: optional (m,) epoch times, s (used in the events).
            status: optional (m, N) bool — the module reports a fault (masked at once,
                latched after ``status_latch_s``).
            saturated: optional (m, N) bool — a raw count at an end code (masked at once,
                latched after ``saturation_latch_s``).
            dead: optional (m, N) bool — the module's codes were all at the dead code
                (counts towards ``dead_s`` like an exactly zero reading).
        Returns:
            :class:`FdiBlock`.
        """
        z = np.ascontiguousarray(z, dtype=float)
        if z.ndim != 2 or z.shape[1] != self.n:
            raise ValueError(f"z must be (m, {self.n}), got {z.shape}")
        m, n = z.shape
        flags = np.zeros((m, n), np.uint8)
        for arr, bit in ((status, F_STATUS), (saturated, F_SAT), (dead, F_DEAD)):
            if arr is not None:
                a = np.asarray(arr)
                if a.shape != (m, n):
                    raise ValueError(f"flags must be (m, N) = {(m, n)}, got {a.shape}")
                if np.count_nonzero(a):  # (usually none set: nothing to add)
                    # flags |= bit where a != 0 (one ufunc call: the same bits)
                    np.bitwise_or(flags, np.uint8(bit), out=flags, where=a if a.dtype == np.bool_ else a != 0)
        tt = None if t is None else np.asarray(t, dtype=float)
        # every epoch's excluded/alarm/stat/dof/candidate is written by the kernel
        out = np.empty((_NOUT, m), np.int64)
        excl, alarm, dof, cand = out[_O_EXCL], out[_O_ALARM], out[_O_DOF], out[_O_CAND]
        stat = np.empty(m)
        events: list[FdiEvent] = []
        sb, sk = self._sb, self._sk
        latched, ev_reason = sb[_SB_LATCHED], sk[_SK_EVENT]
        i = 0
        e0 = int(self.ist[_I_EPOCH])  # absolute epoch number of z[0]
        var = latched_out = None
        while i < m:
            old_latched = latched.copy()
            old_mask = _mask_of(old_latched)
            i_next, ev = _fdi_kernel(i, z, flags, self.h, self.M0, self._thr, self._cs, self._ks, self._cf,
                                     self._ci, sb, sk, self._sf, self.ist, self.fst, out, stat)
            on = int(self.ist[_I_ONSET]) - e0
            if on >= 0 and self.ist[_I_PEND]:
                self._onset_t = float(tt[on]) if tt is not None else math.nan
            # noise estimates with the configuration in force over [i, i_next)
            if i == 0 and i_next == m:  # the whole block in one go (the usual case)
                var = self.noise.update(z, excl)
                latched_out = np.full(m, old_mask, np.int64)
            else:
                if var is None:
                    var = np.empty((m, n))
                    latched_out = np.zeros(m, np.int64)
                var[i:i_next] = self.noise.update(z[i:i_next], excl[i:i_next])
                latched_out[i:i_next] = old_mask
            if ev:
                j = i_next - 1
                latched_out[j] = self.mask_bits
                for k in np.flatnonzero(ev_reason):
                    events.append(self._exclusion_event(int(k), REASONS[int(ev_reason[k])], j,
                                                        tt[j] if tt is not None else math.nan,
                                                        old_latched))
                    old_latched = old_latched.copy()
                    old_latched[k] = True
                self._reconfigure()
            i = i_next
        if var is None:  # no epoch
            var = np.empty((m, n))
            latched_out = np.zeros(m, np.int64)
        if tt is not None and m:
            self._t_last = float(tt[-1])
        self._noise_check(var, alarm, events, tt, excl, latched_out)
        if m == 1:
            d0 = int(dof[0])
            thr = np.array([self.thr[min(d0, self.n)] if d0 > 0 else np.nan])
        else:
            thr = np.where(dof > 0, self.thr[np.minimum(dof, self.n)], np.nan)
        if events:
            self.events.extend(events)
        return FdiBlock(self.kind, excl, latched_out, alarm, stat, dof, thr, cand, var, events)

    def _noise_check(self, var, alarm, events, tt, excl, latched_out) -> None:
        """Out-of-family noise: ratio var/σ² > noise_ratio_max for noise_persist_s."""
        m = var.shape[0]
        if m == 0:
            return
        c = self.cfg
        # run lengths carried across blocks (in self.noise_run); ALARM_NOISE where one is long
        run = self.noise_run.copy()
        _noise_runs(var, self.sig2, float(c.noise_ratio_max), self.latched, run, int(self.k_noise), alarm)
        self.noise_run = run
        if c.noise_exclude and self.noise.identifiable and self.n_active >= 5:
            worst = np.flatnonzero(self.noise_run >= self.k_noise)
            worst = np.array([k for k in worst if self.can_exclude(int(k))], dtype=np.int64)
            if worst.size:
                k = int(worst[np.argmax(self.noise.ratio[worst])])
                old = self.latched.copy()
                self.latched[k] = True
                events.append(self._exclusion_event(k, "noise", m - 1,
                                                    tt[-1] if tt is not None else math.nan, old))
                self.noise_run[k] = 0
                self._reconfigure()

    def _exclusion_event(self, k, reason, epoch, t, old_latched) -> FdiEvent:
        """Build the event of excluding k from the set ~old_latched (shifts on the
        residual means, computed with the static estimators of both sets)."""
        old_act = ~old_latched
        new_act = old_act.copy()
        new_act[k] = False
        A_old, M_old = _static_mats(self.h, self.sig2, old_act)
        A_new, _ = _static_mats(self.h, self.sig2, new_act)
        B = A_new - A_old  # (A_new S − A_old): A_new has a zero column k
        cnt = int(self.ist[_I_COUNT])
        if self.ist[_I_PEND] and cnt > 0:
            rbar = self.sum_r / cnt + (self.rbase if self.cfg.baseline else 0.0)
        else:
            rbar = self.r_last.copy()
            cnt = 1
        rbar = np.where(old_act, rbar, 0.0)
        rh = np.where(old_act, self.rbase, 0.0) if self.cfg.baseline else np.zeros(self.n)
        mkk = M_old[k, k]
        # GLT bias estimate of the fault (baseline-corrected): b̂ = (W0 (r̄ − r̄_h))_k / M0_kk
        b_hat = float(self.w0[k] * (rbar[k] - rh[k]) / mkk) if mkk > 0 else math.nan
        shift = B @ rbar
        shift_h = B @ rh
        cov = (B * self.sig2[None, :]) @ B.T * (1.0 / cnt + self.cfg.slow_sigma ** 2)
        # how long the fault was in the solution: the run of a signal check, or the
        # pending (or single) alarm epochs
        runs = {"dead": self.run_zero, "stuck": self.run_same, "status": self.run_status,
                "missing": self.run_missing, "saturated": self.run_sat}
        n_in = int(runs[reason][k]) if reason in runs else cnt
        fault_s = max(1, n_in) * self.dt
        # the residual state carries over to the new set: r' = r − H·B r
        for arr in (self.rbase, self.r_last, self.sum_r):
            arr -= self.h @ (B @ arr)
            arr[~new_act] = 0.0
        return FdiEvent(int(epoch), float(t), int(k), reason, b_hat, shift, shift_h, cov,
                        int(np.count_nonzero(new_act)), int(sum(1 << int(j) for j in np.flatnonzero(~new_act))),
                        fault_s)

    # ------------------------------------------------------------------ operator actions
    def can_exclude(self, k: int) -> bool:
        """Excluding sensor k (0-based) leaves a set that determines the 3-axis vector
        (the fail-safe floor)."""
        return (not self.latched[k]) and bool(_rank3_without(self.h, self.latched, int(k)))

    def exclude(self, k: int, reason: str = "manual") -> FdiEvent:
        """Exclude sensor k (0-based) now (e.g. by the operator or the chain). Refused
        (ValueError) when the rest could not determine the 3-axis vector."""
        if self.latched[k]:
            raise ValueError(f"sensor {k} is already excluded")
        if not self.can_exclude(k):
            raise ValueError(f"sensor {k} cannot be excluded: the rest would not determine the "
                             "3-axis vector (fail-safe floor)")
        old = self.latched.copy()
        self.latched[k] = True
        ev = self._exclusion_event(int(k), reason, 0, self._t_last, old)
        self._reconfigure()
        self.events.append(ev)
        return ev

    def reinstate(self, k: int) -> None:
        """Bring sensor k (0-based) back. Its signal-check counters restart; the residual
        baseline and the noise estimate restart too (the returning sensor's share of the
        parity is not in the old state), so the CUSUM waits for the baseline again."""
        self.latched[k] = False
        for a in (self.run_same, self.run_zero, self.run_status, self.run_missing, self.run_sat):
            a[k] = 0
        self.have_prev[k] = False
        self.noise_run[k] = 0
        self.rbase[:] = 0.0
        self.r_last[:] = 0.0
        self.ist[_I_NBASE] = 0
        self.fst[_F_BASEV] = 0.0
        self.noise = OnlineNoise(self.h, self.sig2, self.dt, tau=self.cfg.noise_tau_s, active=~self.latched)
        self._reconfigure()

    # ------------------------------------------------------------------ reference isolation
    def pending_signatures(self) -> tuple[np.ndarray, np.ndarray]:
        """What each single-sensor hypothesis says the pending alarm has done to the fused
        output: (b̂ (N,), s (N, 3)), u and instrument frame.

        b̂_k = (M0 r̄)_k / M0_kk is the GLT estimate of a bias on sensor k from the mean
        residual r̄ of the pending epochs (for N = 4: v_kᵀp̄/|v_k|² in a parity basis), and
        s_k = A0[:, k]·b̂_k the error it puts into the fused output. NaN where sensor k is
        not a candidate, or without a pending alarm. The chain uses them to widen the
        filter's covariance while an alarm cannot be isolated (docs/fusion-fdi.md §4.7)."""
        n = self.n
        bh = np.full(n, np.nan)
        pred = np.full((n, 3), np.nan)
        cnt = int(self.ist[_I_COUNT])
        if not self.pending or cnt < 1:
            return bh, pred
        g = self.M0 @ (self.sum_r / cnt)
        for k in np.flatnonzero(~self.latched):
            mkk = self.M0[k, k]
            if mkk > 1e-14 * self.w0[k]:
                bh[k] = g[k] / mkk
                pred[k] = self.A0[:, k] * bh[k]
        return bh, pred


# --------------------------------------------------------------------------------------
# Block 1 for both kinds: FDI + fusion, one call per block
# --------------------------------------------------------------------------------------

PARALLEL_MIN_EPOCHS = 4096
"""Blocks of at least this many epochs run the gyro and accelerometer fault managers in two
threads (their kernels release the GIL); shorter ones (a real-time server's blocks) run in
turn, where starting a thread would cost more than it saves. Either way the numbers are
the same: the two kinds share no state."""


def _in_two_threads(fn, a: tuple, b: tuple):
    """(fn(*a), fn(*b)), the first in this thread and the second in a new one at the same
    time. An exception of either is raised here once both have finished (the first kind's
    first, as in turn). A thread per call, not a pool: a pool's idle thread would not
    survive a fork (multiprocessing workers) and a block costs far more than its start."""
    box: dict = {}

    def second():
        try:
            box["out"] = fn(*b)
        except BaseException as exc:  # noqa: BLE001 (re-raised in the calling thread)
            box["exc"] = exc

    th = threading.Thread(target=second, name="redins-block1", daemon=True)
    th.start()
    try:
        first = fn(*a)
    finally:
        th.join()
    if "exc" in box:
        raise box["exc"]
    return first, box["out"]


@dataclass
class Block1Output:
    """w (m, 3) rad/s and f (m, 3) m/s² fused (instrument frame; NaN where < 3 sensors);
    fdi (m,) int64 CONVENTIONS bit field; gyro / accel: the FdiBlock of each kind (events
    with their fused shifts, alarms, statistics)."""

    w: np.ndarray
    f: np.ndarray
    fdi: np.ndarray
    gyro: FdiBlock
    accel: FdiBlock


class Block1:
    """Fault management and fusion of both kinds per block (what ``NavChain`` calls).

    Args:
        h_gyro, h_accel: (N, 3) axes (calibrated). sigma_gyro, sigma_accel: per-epoch 1σ
        (scalar or (N,)). dt: epoch length, s. fdi_gyro, fdi_accel: FdiConfig each
        (accelerometer errors leak with the specific force, gyro errors with the rate).
        fusion: "ls" (WLS with the configured σ), "wls" (WLS with the online noise
        estimates) or "kalman" (KalmanFusion with ``kalman_gyro`` / ``kalman_accel``).
        resolution_* / full_scale_*: see FaultManager.
    """

    def __init__(self, h_gyro, h_accel, sigma_gyro, sigma_accel, dt: float,
                 fdi_gyro: FdiConfig | None = None, fdi_accel: FdiConfig | None = None,
                 fusion: Literal["ls", "wls", "kalman"] = "ls", kalman_gyro=None, kalman_accel=None,
                 resolution_gyro=None, resolution_accel=None, full_scale_gyro=None, full_scale_accel=None):

        self.fm_g = FaultManager(h_gyro, "gyro", sigma_gyro, dt, fdi_gyro, resolution_gyro, full_scale_gyro)
        self.fm_a = FaultManager(h_accel, "accel", sigma_accel, dt, fdi_accel, resolution_accel, full_scale_accel)
        if fusion not in ("ls", "wls", "kalman"):
            raise ValueError(f"fusion must be 'ls', 'wls' or 'kalman', got {fusion!r}")
        self.fusion = fusion
        self.dt = float(dt)
        if fusion == "kalman":
            self.kf_g = KalmanFusion(self.fm_g.h, self.fm_g.sig2, kalman_gyro)
            self.kf_a = KalmanFusion(self.fm_a.h, self.fm_a.sig2, kalman_accel)

    def _fuse(self, fm, out, z, kf):
        if self.fusion == "ls":
            # the same as wls_fuse(out.masked(z), fm.h, fm.sig2), without the masked copy
            return wls_fuse_static(z, fm.h, fm.sig2, out.excluded)[0]
        zm = out.masked(z)
        if self.fusion == "wls":
            return wls_fuse(zm, fm.h, out.var)[0]
        return kf.step_block(zm, self.dt)[0]

    def process(self, gyro, accel, t=None, status_gyro=None, status_accel=None, sat_gyro=None,
                sat_accel=None, dead_gyro=None, dead_accel=None) -> Block1Output:
        """One block of m epochs: readings (m, N) of each kind (u, epoch means) and the
        optional per-epoch flags of the pre-processing (``Epochs.status_*``, ``sat_*``,
        ``dead_*``)."""
        jobs = ((self.fm_g, gyro, t, status_gyro, sat_gyro, dead_gyro, getattr(self, "kf_g", None)),
                (self.fm_a, accel, t, status_accel, sat_accel, dead_accel, getattr(self, "kf_a", None)))
        if np.shape(gyro)[0] >= PARALLEL_MIN_EPOCHS:
            (og, w), (oa, f) = _in_two_threads(self._one_kind, *jobs)
        else:
            (og, w), (oa, f) = self._one_kind(*jobs[0]), self._one_kind(*jobs[1])
        return Block1Output(w, f, og.fdi_bits() | oa.fdi_bits(), og, oa)

    def _one_kind(self, fm, z, t, status, sat, dead, kf):
        """Fault management and fusion of one kind: (FdiBlock, fused (m, 3)). The two kinds
        share no state (one FaultManager, one fusion filter each), so they may run at once."""
        out = fm.process(z, t, status, sat, dead)
        return out, self._fuse(fm, out, z, kf)

    def process_epochs(self, ep) -> Block1Output:
        """The same from a pre-processing ``Epochs`` block."""
        return self.process(ep.gyro, ep.accel, ep.t, ep.status_gyro, ep.status_accel, ep.sat_gyro,
                            ep.sat_accel, ep.dead_gyro, ep.dead_accel)
