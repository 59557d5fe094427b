"""Options of the aided filter (:class:`EKFConfig`), all SI; ``docs/ekf.md`` lists where
each default comes from."""

from __future__ import annotations

import math
from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from redins.core.aids import AIDS as AID_SPECS
from redins.core.aids import FILTER_AIDS, check_filter_aids
from redins.nav.ekf.kernel import MODULES

__all__ = ["AIDS", "DEFAULT_AIDS", "EKFConfig"]

AIDS = FILTER_AIDS
"""Filter aid names in the filter's order (NIS columns, status bits): ``redins.core.aids``."""
DEFAULT_AIDS = tuple(a.name for a in AID_SPECS if a.default)
"""Aids used unless told otherwise; those registered with ``default=False`` are asked for by name."""

Vec3 = tuple[float, float, float]
NonNegF = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
PosF = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]

_D2R = math.pi / 180.0
_G0 = 9.80665
_FLICKER_ADEV = math.sqrt(2.0 * math.log(2.0) / math.pi)  # ADEV floor of flicker = 0.664·B


def _vec3(v):
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return (float(v), float(v), float(v))
    return v


class EKFConfig(*(m.Options for m in MODULES), BaseModel):
    """Options of the aided filter, all SI (rad, rad/s, m, m/s, m/s², s, tesla).

    IMU figures are those of the FUSED 3-axis output (body axes x, y, z): the chain
    derives them from the sensor preset and the geometry's noise factors. Defaults are
    the ``paper`` preset's single-sensor figures (an industrial MEMS class) and the
    default auxiliary sensors (``presets/aiding/default.toml``); ``docs/ekf.md`` lists
    where each number comes from. The options of the aid modules that own their arrays
    (``kernel.MODULES``) come from each module's ``Options`` model.
    """

    model_config = ConfigDict(extra="forbid", defer_build=True)  # validator built on first use (start-up)

    earth: str = "wgs84"
    coning: bool = True
    aids: tuple[str, ...] = DEFAULT_AIDS
    cov_rate_hz: Annotated[float, Field(gt=0.0, le=1000.0)] = 5.0
    """Covariance propagation rate (≤ the epoch rate); GNSS epochs add propagations (the
    default 5 Hz is the GNSS rate of the aiding presets: one filter epoch per fix)."""

    # --- IMU (fused, body axes)
    gyro_arw: Vec3 = (0.3 * _D2R / 60.0,) * 3
    """Angle random walk, rad/√s (0.3 °/√h)."""
    accel_vrw: Vec3 = (150e-6 * _G0,) * 3
    """Velocity random walk, m/s/√s (150 µg/√Hz)."""
    gyro_bias_sigma0: Vec3 = (100.0 * _D2R / 3600.0,) * 3
    """Initial (turn-on) gyro bias 1σ, rad/s (100 °/h)."""
    accel_bias_sigma0: Vec3 = (2e-3 * _G0,) * 3
    """Initial accelerometer bias 1σ, m/s² (2 mg)."""
    gyro_bias_instability: Vec3 = (10.0 * _D2R / 3600.0,) * 3
    """Bias instability B, rad/s (10 °/h)."""
    accel_bias_instability: Vec3 = (50e-6 * _G0,) * 3
    """Bias instability B, m/s² (50 µg)."""
    gyro_bias_rrw: Vec3 = (3.0 * _D2R / 3600.0 / 60.0,) * 3
    """Rate random walk, rad/s/√s (3 °/h/√h)."""
    accel_bias_rrw: Vec3 = (10e-6 * _G0 / 60.0,) * 3
    """Acceleration random walk, m/s²/√s (10 µg/√h)."""
    bias_time: PosF = 300.0
    """s: the bias random walk equals the flicker ADEV floor 0.664·B at this averaging time."""

    velocity_reset: bool = True
    """At filter epochs with a GNSS fix, carry the covariance through the velocity feedback
    as the modified φ-angle error model does (``docs/ekf.md``, "The velocity reset"): the
    attitude-velocity coupling then follows the GNSS-aided velocity, not the integral of
    the bias-corrupted specific force. Without GNSS (an outage) the standard model's plain
    additive reset stands. False: that everywhere (the filter before 24 Dec 2026)."""

    # --- initial uncertainty (alignment quality)
    init_pos_sigma: Vec3 = (5.0, 5.0, 10.0)
    """m, NED."""
    init_vel_sigma: Vec3 = (0.5, 0.5, 0.5)
    """m/s, NED."""
    init_att_sigma: Vec3 = (1.0 * _D2R, 1.0 * _D2R, 5.0 * _D2R)
    """rad: roll, pitch, heading."""

    # --- GNSS
    gnss_pos_white: Vec3 = (0.5, 0.5, 1.0)
    """White position noise 1σ per fix, m NED."""
    gnss_pos_gm_sigma: Vec3 = (2.0, 2.0, 4.0)
    """Correlated (Gauss-Markov state) position error 1σ, m NED; 0 = none."""
    gnss_pos_gm_tau: NonNegF = 120.0
    """Its correlation time, s (0 = no Gauss-Markov state)."""
    gnss_vel_white: Vec3 = (0.05, 0.05, 0.1)
    """White velocity noise 1σ per fix, m/s NED."""
    gnss_vel_gm_sigma: Vec3 = (0.03, 0.03, 0.05)
    """Correlated velocity error 1σ, m/s (handled by inflating R, no state)."""
    gnss_vel_gm_tau: NonNegF = 20.0
    """Its correlation time, s."""
    gnss_vel_latency: Annotated[float, Field(ge=0.0, le=2.0, allow_inf_nan=False)] = 0.0
    """s: each GNSS velocity fix is the velocity this long before its time tag (a receiver
    whose velocity is the backward difference of its positions lags by half the fix
    interval); the fix is compared with the estimate's velocity that long before,
    v̂(t − τ) = v̂(t) − Σ of the mechanisation's velocity increments over the last τ
    (``gnss._velocity_back``, at most ``layout.N_VRING`` epochs). 0 = none."""

    # --- barometer (altitude already ellipsoidal, from the chain)
    baro_sigma: PosF = 0.3
    """White noise per sample, m."""
    baro_bias_sigma0: NonNegF = 5.0
    """Initial baro bias 1σ, m."""
    baro_bias_rw: NonNegF = 0.15
    """Baro bias random walk, m/√s (weather drift ≈ 1 hPa/√h ≈ 8 m/√h)."""

    # --- magnetometer
    mag_unit: PosF = 1e-6
    """Tesla per unit of the ``mag`` input (1e-6: µT)."""
    mag_sigma: PosF = 0.35e-6
    """White noise per axis per sample, T."""
    mag_interval: NonNegF = 1.0
    """s: samples are averaged over this interval into one update."""
    hard_iron_sigma0: NonNegF = 1.0e-6
    """Initial hard-iron 1σ per axis, T."""
    hard_iron_rw: NonNegF = 0.0
    """Hard-iron random walk, T/√s."""
    declination_sigma0: NonNegF = 0.5 * _D2R
    """Error of the WMM declination, 1σ, rad."""
    declination_rw: NonNegF = 0.0
    """rad/√s (used when ``declination_tau`` is 0)."""
    declination_tau: NonNegF = 0.0
    """s: > 0 makes the declination error a first-order Gauss-Markov process of
    steady-state σ ``declination_sigma0`` (a bounded, heading-dependent deviation such as
    residual soft iron leaves); 0: a random walk of ``declination_rw``."""
    decimal_year: float = 2026.0
    """Date of t = 0 for the WMM."""
    mag_field_ned: Vec3 | None = None
    """Fixed reference field (T, NED) instead of the WMM (tests, local surveys)."""
    wmm_spacing_m: PosF = 2000.0
    """Re-evaluate the WMM when the position moved this far."""

    # --- airspeed
    airspeed_sigma: PosF = 1.0
    """m/s per sample (noise and the unmodelled pitot scale factor)."""
    airspeed_min: NonNegF = 8.0
    """m/s: no update below this airspeed."""
    wind_sigma0: NonNegF = 5.0
    """Initial wind 1σ per horizontal axis, m/s."""
    wind_rw: NonNegF = 0.05
    """m/s/√s."""

    # --- accelerometer levelling (aid "level": attitude reference without GNSS)
    level_interval: PosF = 1.0
    """s: the specific force is averaged over this interval into one levelling update."""
    level_sigma: PosF = 0.3
    """Unmodelled horizontal acceleration 1σ, m/s²: speed changes (≈ 0.1 m/s² rms, peaks
    0.6 in the simulated flights), angle of attack and sideslip, gusts; correlated over
    tens of seconds, hence larger than its rms per 1 s update."""
    level_max_dev: PosF = 0.5
    """m/s²: an interval whose mean specific force (less the centripetal term) differs
    from g by more than this is a manoeuvre: no update."""
    level_max_rate: PosF = 3.0 * _D2R
    """rad/s: without airspeed (no centripetal term) intervals turning faster than this
    are skipped: a coordinated turn tilts the specific force by the bank angle."""

    # --- gating
    gate_prob: Annotated[float, Field(gt=0.0, le=1.0)] = 0.9999
    """χ² gate: innovations beyond this quantile (dof of the aid) are rejected; 1 = no gate."""
    max_rejects: Annotated[int, Field(ge=0)] = 10
    """After more than this many consecutive rejects of an aid the state it observes is
    re-examined: its variance is widened by the innovation (GNSS: a re-initialisation of
    position or velocity) and the sample gated again; nothing is forced through."""
    reject_alarm_s: NonNegF = 30.0
    """s: an aid rejected without a break for longer than this sets its bit in the status
    output (``FilterBlock.aid_status``, bit i = ``AIDS[i]``)."""
    check_fix_accuracy: bool = True
    """Where an aid's noise is estimated (``adapt_noise``), check the fixes' own accuracies
    (``gnss_acc``) against the innovations of the accepted fixes and apply max(1, s) times
    them (``core._adapt_fix``: never below the receiver's claim). False: they are used as
    they are, as where a noise figure was given."""

    # --- noise estimated from the data (aids whose noise nobody gave)
    adapt_noise: tuple[str, ...] = ()
    """Aids whose measurement noise is estimated online from their innovations (R =
    s·R_configured, s from E[ν²] = HPHᵀ + R, robust to outliers); per-fix accuracies
    (``gnss_acc``) are used as they are."""
    adapt_weight: Annotated[float, Field(gt=0.0, le=1.0)] = 0.02
    """Smallest weight of the exponential innovation average (≈ 1/number of samples)."""
    adapt_floor: PosF = 0.01
    """An adapted R stays ≥ this × the configured one."""
    adapt_prior: PosF = 100.0
    """Starting scale of an adapted R (100: σ 10× the configured, e.g. 5 m for a 0.5 m
    GNSS figure), weighted as one sample."""
    adapt_start: tuple[PosF, ...] | None = None
    """Starting scales of the adapted aids' R instead of ``adapt_prior``, one per noise slot
    (``layout.SC_LAYOUT`` order, 9 values; slots of aids not adapted are ignored): the
    final estimates of a first pass over the same log (``redins nav``'s second pass).
    Weighted as ``1/adapt_weight`` samples: the estimator starts converged."""
    adapt_median: tuple[bool, ...] | None = None
    """Per noise slot (``layout.SC_LAYOUT`` order, 9 values): True = the R applied is the
    median-matched estimate (the median of ν² that of a consistent filter) instead of the
    mean one; ``redins nav``'s second pass sets it where the first pass's two estimates
    disagree (``docs/ekf.md``, "A lasting state error is not noise"). None: the mean
    everywhere."""

    _v3 = field_validator(
        "gyro_arw", "accel_vrw", "gyro_bias_sigma0", "accel_bias_sigma0", "gyro_bias_instability",
        "accel_bias_instability", "gyro_bias_rrw", "accel_bias_rrw", "init_pos_sigma",
        "init_vel_sigma", "init_att_sigma", "gnss_pos_white", "gnss_pos_gm_sigma",
        "gnss_vel_white", "gnss_vel_gm_sigma", mode="before")(_vec3)

    @field_validator("adapt_start", "adapt_median")
    @classmethod
    def _nine_scales(cls, v, info):
        if v is not None and len(v) != 9:
            raise ValueError(f"{info.field_name}: 9 values (one per noise slot), got {len(v)}")
        return v

    @field_validator("aids", "adapt_noise")
    @classmethod
    def _known_aids(cls, v):
        return check_filter_aids(v)

    @classmethod
    def for_fused_imu(cls, gyro, accel, h_gyro, h_accel, mount=None, **overrides) -> "EKFConfig":
        """IMU figures of the least-squares fused triad from the single-sensor error model.

        ``gyro``, ``accel``: objects with the SI fields of
        :class:`redins.sensors.presets.SensorParams` (``white_density``, ``bias_turn_on``,
        ``bias_instability``, ``rate_random_walk``); ``h_gyro``, ``h_accel`` (N,3) unit
        axes in the instrument frame; ``mount`` (3,3) v_body = mount·v_instrument. Equal,
        independent sensors fused by LS: every error process of the triad has the body
        covariance σ²·M(HᵀH)⁻¹Mᵀ, whose diagonal square roots scale each figure (the
        off-diagonal terms, zero for symmetric pyramids, are dropped). Other fields from
        ``overrides``.
        """
        m = np.eye(3) if mount is None else np.asarray(mount, dtype=float)

        def factor(h):
            h = np.asarray(h, dtype=float)
            return np.sqrt(np.diag(m @ np.linalg.inv(h.T @ h) @ m.T))

        fg, fa = factor(h_gyro), factor(h_accel)
        vals = dict(
            gyro_arw=tuple(fg * gyro.white_density), accel_vrw=tuple(fa * accel.white_density),
            gyro_bias_sigma0=tuple(fg * gyro.bias_turn_on), accel_bias_sigma0=tuple(fa * accel.bias_turn_on),
            gyro_bias_instability=tuple(fg * gyro.bias_instability),
            accel_bias_instability=tuple(fa * accel.bias_instability),
            gyro_bias_rrw=tuple(fg * gyro.rate_random_walk), accel_bias_rrw=tuple(fa * accel.rate_random_walk),
        )
        vals.update(overrides)
        return cls(**vals)

    def bias_rw_psd(self) -> tuple[np.ndarray, np.ndarray]:
        """Random-walk PSDs (gyro (rad/s)²/s, accel (m/s²)²/s) of the bias states:
        q = (0.664·B)²·3/bias_time + K², i.e. the walk's ADEV K'·√(τ/3) equals the flicker
        floor at τ = bias_time, plus the rate random walk K."""
        f = _FLICKER_ADEV**2 * 3.0 / self.bias_time
        qg = f * np.asarray(self.gyro_bias_instability) ** 2 + np.asarray(self.gyro_bias_rrw) ** 2
        qa = f * np.asarray(self.accel_bias_instability) ** 2 + np.asarray(self.accel_bias_rrw) ** 2
        return qg, qa
