"""The one processing chain: epochs of single-axis readings in, navigation epochs out.

Batch runs (`redins nav`), Monte Carlo campaigns and the real-time server all step
this same object block by block. Stages, in order:

1. fusion (Block 1): N gyro and N accelerometer readings → 3-axis rate and specific
   force in the instrument frame (LS, NaN/excluded sensors removed per epoch);
2. mounting: instrument → body (FRD);
3. strapdown (Block 2) on the epoch increments, vertical channel held by barometric
   altitude when a barometer is present.
"""

from __future__ import annotations

import bisect
import copy
import dataclasses
import math

import numpy as np
from redins.core.median import median
from redins._jit import njit
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from redins.core import aids as aid_registry, earth
from redins.core.baro import altitude_from_pressure, pressure_range
from redins.nav.strapdown import Strapdown, baro_gains
from redins.geometry.axes import rank as geometry_rank
from redins.nav.fusion import ls_fuse
from redins.nav.types import EpochBlock, InitialState, NavBlock  # noqa: F401 (re-exported)
from redins.nav.ekf import AIDS, EKFConfig, NavFilter, IBA, IBG, K_ARW, K_VRW
from redins.nav.ekf.layout import _SCO, N_SC, SC_LAYOUT
from redins.core.rotations import euler_to_quat
from redins.sensors.presets import load_sensor_preset
from redins.nav.preprocess import load_calibration, Preprocessor
from redins.nav.fdi import (
    Block1, FdiConfig, estimate_resolution, ALARM_FLOOR, ALARM_PENDING, FDI_UNISOLATED_ACCEL, FDI_UNISOLATED_GYRO,
)


@njit(cache=True)
def body_increments(w_i, f_i, mount, dt):
    """Mean rate / specific force (instrument frame) → body increments over each epoch.

    An epoch whose fusion failed (too few sensors: NaN) contributes no increment rather
    than a NaN that would poison the state; it shows in the ``fdi`` field.
    """
    m = dt.shape[0]
    dth = np.empty((m, 3))
    dv = np.empty((m, 3))
    for i in range(m):
        ok = True
        for a in range(3):
            if np.isnan(w_i[i, a]) or np.isnan(f_i[i, a]):
                ok = False
        for a in range(3):
            if ok:
                dth[i, a] = dt[i] * (mount[a, 0] * w_i[i, 0] + mount[a, 1] * w_i[i, 1] + mount[a, 2] * w_i[i, 2])
                dv[i, a] = dt[i] * (mount[a, 0] * f_i[i, 0] + mount[a, 1] * f_i[i, 1] + mount[a, 2] * f_i[i, 2])
            else:
                dth[i, a] = 0.0
                dv[i, a] = 0.0
    return dth, dv


@njit(cache=True)
def missing_bits(gyro, accel):
    """``fdi`` bits of sensors without a reading: gyro k → bit k−1, accel k → bit 15+k."""
    m = gyro.shape[0]
    out = np.zeros(m, dtype=np.int64)
    for i in range(m):
        b = 0
        for k in range(gyro.shape[1]):
            if np.isnan(gyro[i, k]):
                b |= 1 << k
        for k in range(accel.shape[1]):
            if np.isnan(accel[i, k]):
                b |= 1 << (16 + k)
        out[i] = b
    return out


def _columns3(x, y, z) -> np.ndarray:
    """(m, 3) float64 of three (m,) columns: ``np.column_stack`` for the one case the
    chain needs, in three copies (it runs once per aid and block)."""
    x = np.asarray(x, dtype=float)
    out = np.empty((x.shape[0], 3))
    out[:, 0] = x
    out[:, 1] = y
    out[:, 2] = z
    return out


CHAIN_AIDS = aid_registry.CHAIN_AIDS
"""Aid names of the chain (``ChainConfig.aids``, ``redins nav --aid``, a campaign's
``aids``), from :mod:`redins.core.aids`; ``level`` is the accelerometer levelling of an
attitude reference without GNSS; the registry describes the others."""
AID_COLUMNS = aid_registry.presence_columns()
"""The log column whose presence makes an aid available (the sensorless aids need none)."""
_BY_NAME_ONLY = tuple(a for a in CHAIN_AIDS if a not in AID_COLUMNS and a != "level")
"""Sensorless aids used only when named (``AidSpec.default`` False); ``level`` has its own default."""


_P_MIN, _P_MAX = pressure_range()  # Pa: the pressures the ISA model covers


class ChainConfig(BaseModel):
    """Options of the chain (the sidecar's ``[nav]`` table maps onto these).

    Attributes
    ----------
    earth : str
        Earth model of the strapdown (``"wgs84"``).
    coning : bool
        Coning/sculling correction of the increments.
    baro_tau, aids, filter, preset, fusion, fdi, fdi_gyro, fdi_accel, calibration, resolution_gyro, resolution_accel, mag_deviation_deg, mag_deviation_time_s, ...
        As described on each field (``ChainConfig.model_fields[name].description``):
        units s, deg, rad/s, m/s² as named there.
    """

    model_config = ConfigDict(extra="ignore")
    earth: str = "wgs84"
    coning: bool = True
    baro_tau: float | None = Field(30.0, description="baro-inertial loop time constant, s (strapdown "
                                   "mode only); None = free vertical channel")
    aids: tuple[str, ...] | None = Field(None, description=f"aids to use ({', '.join(CHAIN_AIDS)}); None = every "
                                         "aid present, plus levelling when there is no GNSS (the other "
                                         f"sensorless aids, {', '.join(_BY_NAME_ONLY)}: only when named)")
    filter: Literal["auto", "ekf", "strapdown"] = Field(
        "auto", description="ekf: aided error-state filter; strapdown: free inertial (+ baro loop); "
        "auto: the filter when an aid is present, else strapdown")
    preset: str = Field("paper", description="sensor preset whose error figures tune the filter and FDI")
    fusion: Literal["ls", "wls", "kalman"] = Field(
        "ls", description="Block 1 fusion: LS (paper eqs. 6-7), WLS with online noise estimates, or the "
        "Kalman 'complexing' filter")
    fdi: bool = Field(True, description="fault detection, isolation and reconfiguration (parity tests need "
                      "N ≥ 4; with 3 sensors the signal checks, and the floor reports what they find)")
    fdi_gyro: dict = Field(default_factory=dict, description="FdiConfig overrides for the gyros")
    fdi_accel: dict = Field(default_factory=dict, description="FdiConfig overrides for the accelerometers")
    calibration: str | None = Field(None, description="calibration TOML (chain.preprocess schema)")
    resolution_gyro: float | None = Field(None, ge=0.0, description="lattice step of one gyro epoch value "
                                          "(rad/s: ADC LSB / samples averaged); None: from the sensor "
                                          "bus, else estimated from the data (fault management)")
    resolution_accel: float | None = Field(None, ge=0.0, description="the same for the accelerometers, m/s²")
    mag_deviation_deg: float = Field(0.5, ge=0.0, description="1σ heading deviation a residual soft "
                                     "iron leaves (heading-dependent, so not a constant): the filter "
                                     "tracks it as a Gauss-Markov declination error (bounded: a random "
                                     "walk would let the heading drift without GNSS), deg")
    mag_deviation_time_s: float = Field(60.0, gt=0.0, description="time over which that deviation can "
                                        "change (about a turn), s")
    thermal_rate_k_s: float | None = Field(None, ge=0.0, description="largest module temperature rate "
                                           "(K/s) whose uncompensated bias drift the filter must cover; "
                                           "None: from the preset (warm-up + ISA lapse in a 3 m/s climb); "
                                           "0 with a temperature calibration")
    manoeuvre_rate: float = Field(0.1, ge=0.0, description="typical turn rate (rad/s) exciting the "
                                  "scale-factor and misalignment errors the filter does not estimate")
    manoeuvre_accel: float = Field(2.0, ge=0.0, description="typical specific-force change (m/s²) in "
                                   "manoeuvres, same purpose for the accelerometers")
    manoeuvre_time_s: float = Field(60.0, gt=0.0, description="duration of a manoeuvre, s")
    epoch_rate_hz: float = Field(100.0, gt=0.0, description="navigation epoch rate of the packet path "
                                 "(n = ADC rate / epoch rate samples are averaged)")
    ref_window_s: float = Field(120.0, gt=0.0, description="how far back solution separation can "
                                "re-run the filter (snapshots and inputs kept), s")
    snapshot_s: float = Field(1.0, gt=0.0, description="interval of the filter snapshots, s")
    separation_margin: float = Field(25.0, gt=0.0, description="−2 log-likelihood (Σ GNSS NIS) by which "
                                     "the best hypothesis must beat the next to isolate")
    separation_min_updates: int = Field(6, ge=1, description="GNSS innovations needed per hypothesis")
    unisolated_s: float = Field(5.0, gt=0.0, description="a parity alarm with 4 sensors left that "
                                "solution separation has not isolated for this long is reported as an "
                                "unisolated fault (fdi bits 32/33) and the filter widened, s")
    # --- aid noise: what the user knows (sidecar [gnss]/[baro]/[mag]/[airspeed], options),
    # else estimated from the innovations (per-fix gnss_hacc/vacc/sacc columns first)
    gnss_sigma_h_m: float | None = Field(None, gt=0.0, description="GNSS horizontal position 1σ, m")
    gnss_sigma_v_m: float | None = Field(None, gt=0.0, description="GNSS vertical position 1σ, m")
    gnss_sigma_vel_mps: float | None = Field(None, gt=0.0, description="GNSS velocity 1σ per axis, m/s")
    gnss_vel_latency_s: float | None = Field(None, ge=0.0, le=2.0, description="latency of the GNSS velocity, "
                                             "s: each velocity fix is the velocity this long before its time "
                                             "tag (EKFConfig.gnss_vel_latency); None = none (redins nav "
                                             "measures it from the log's fixes, redins.nav.latency)")
    baro_sigma_m: float | None = Field(None, gt=0.0, description="barometric altitude noise 1σ, m")
    mag_sigma_ut: float | None = Field(None, gt=0.0, description="magnetometer noise 1σ per axis, µT")
    airspeed_sigma_mps: float | None = Field(None, gt=0.0, description="true airspeed noise 1σ, m/s")
    adapt_noise: bool = Field(True, description="estimate the noise of aids nobody gave from their "
                              "innovations; False: the preset's aiding defaults (the simulator's "
                              "models: campaigns)")
    noise_passes: int = Field(2, ge=1, le=2, description="redins nav on a log whose aid noise is estimated: "
                              "2 = navigate it twice, the second pass starting the estimator at the "
                              "first's final estimate (the output is the second's; three passes where a "
                              "GNSS axis is median-matched, see adapt_median_ratio); 1 = one pass (the "
                              "real-time server always runs one)")
    adapt_start: tuple[float, ...] | None = Field(None, description="starting scales of the estimated aid "
                                                  "noise (EKFConfig.adapt_start, 9 slots): the final "
                                                  "estimate of a first pass over the same log")
    adapt_median: tuple[bool, ...] | None = Field(None, description="per noise slot (9): the passes after "
                                                  "the first apply the median-matched estimate (EKFConfig."
                                                  "adapt_median); set by redins nav from the first pass "
                                                  "(second_pass_noise)")
    adapt_median_ratio: float = Field(2.0, gt=1.0, description="redins nav estimates a GNSS axis's noise by "
                                      "median matching where the first pass's mean estimate of R exceeds its "
                                      "median-matched one by more than this factor (variance): a second pass "
                                      "written nowhere lets the median settle, the third is written")
    noise_source: dict[str, str] = Field(default_factory=dict, description="where each given noise "
                                         "figure came from (key → 'sidecar [gnss]', 'option', …), "
                                         "for the summary")
    decimal_year: float | None = Field(None, description="date of the log for the magnetic model (decimal "
                                       "year); None: 2026.0")
    start_imu: dict | None = Field(None, description="IMU figures measured over a static start "
                                   "(redins nav --align at rest): gyro_bias, gyro_bias_sigma (rad/s), "
                                   "accel_bias, accel_bias_cov (m/s², body), gyro_arw, accel_vrw; the filter "
                                   "starts from them")
    check_fix_accuracy: bool = Field(True, description="where the GNSS noise is estimated (no figure "
                                     "given), check the fixes' own accuracies (gnss_hacc/vacc/sacc) against "
                                     "the innovations and apply them × max(1, what the data say): never "
                                     "below the receiver's claim; False: used as they are")
    reject_alarm_s: float = Field(30.0, ge=0.0, description="an aid rejected without a break for longer "
                                  "than this sets its bit in the output's aid_status column, s")
    imu_noise_from_data: bool = Field(True, description="measure the white-noise floor of the fused rates "
                                      "and specific forces on the first block (robust spread of "
                                      "consecutive epochs) and let the filter use it on the axes where it is "
                                      "more than imu_noise_ratio × the preset's (a preset that does not fit "
                                      "the data, e.g. vibration on a car)")
    imu_noise_ratio: float = Field(2.0, ge=1.0, description="see imu_noise_from_data")
    imu_noise_min_epochs: int = Field(500, ge=10, description="epochs imu_noise_from_data measures over: "
                                      "a first block this long from its start; shorter first blocks (the "
                                      "real-time server's one-epoch blocks) are gathered until there are this "
                                      "many, and the filter uses the floor from the next block on")

    @field_validator("aids")
    @classmethod
    def _known_aids(cls, v):
        if v is not None:
            aid_registry.check_chain_aids(v)
        return v


class NavChain:
    """Stateful navigation chain for one sensor block.

    Two entry points, one chain: :meth:`process` takes engineering-unit epochs (a log,
    the simulator's epochs), :meth:`process_packets` raw ADC samples from the sensor bus
    (decimation, averaging and calibration first). Both continue seamlessly block by
    block.

    Parameters
    ----------
    h_gyro, h_accel : array_like, shape (Ng, 3) and (Na, 3)
        Nominal sensor axes (unit vectors) in the instrument frame.
    mount : array_like, shape (3, 3)
        Instrument-to-body rotation: v_body = mount · v_instrument.
    init : InitialState
        The navigation state at the first epoch.
    config : ChainConfig, optional
        Chain options (docs/chain.md); defaults when None.
    att_sigma : array_like, shape (3,), optional
        1σ of the initial roll, pitch, heading, rad (alignment quality) for the filter.
    """

    def __init__(self, h_gyro, h_accel, mount, init: InitialState, config: ChainConfig | None = None,
                 att_sigma=None):
        self.cfg = config or ChainConfig()
        self.h_gyro_nominal = np.asarray(h_gyro, dtype=float)
        self.h_accel_nominal = np.asarray(h_accel, dtype=float)
        self.mount = np.asarray(mount, dtype=float)
        self.model = earth.model_id(self.cfg.earth)
        self.init = init
        self.att_sigma = att_sigma
        self.preset = load_sensor_preset(self.cfg.preset)
        self.cal_g = self.cal_a = None
        if self.cfg.calibration:
            cal = load_calibration(self.cfg.calibration)
            self.cal_g = cal.for_kind("gyro", self.h_gyro_nominal.shape[0], self.h_gyro_nominal)
            self.cal_a = cal.for_kind("accel", self.h_accel_nominal.shape[0], self.h_accel_nominal)
        self.h_gyro = self.cal_g.axes if self.cal_g is not None else self.h_gyro_nominal
        self.h_accel = self.cal_a.axes if self.cal_a is not None else self.h_accel_nominal
        self._baro_offset: float | None = None  # ellipsoidal − ISA altitude, fixed at the first sample
        self.baro_rejected = 0  # pressures outside the modelled atmosphere, dropped
        self.sd: Strapdown | None = None
        self.ekf = None
        self.imu_noise: dict | None = None  # the data's noise floor (_noise_from_data)
        self._noise_epochs: list = []  # (dθ, Δv, dt) of the first blocks while they are short
        self.block1 = None
        self.pre = None  # Preprocessor, created by the first process_packets
        self.mode: str | None = None  # "ekf" | "strapdown", decided at the first block
        self._level = False  # accelerometer levelling in the filter
        self.events: list = []  # every FDI reconfiguration event, in order
        self._snaps: list = []  # (t, filter copy) for solution separation
        self._window: list = []  # inputs since the oldest snapshot
        self._window_end: list[float] = []  # end time of each window entry
        self._window_sorted = True  # the end times do not decrease (no restart of the time base)
        self._alarms = None  # Block 1's alarm words of the last block (gyro, accel)
        self._pend = {"gyro": (False, math.nan), "accel": (False, math.nan)}  # pending at the end, since
        self._unisolated = {"gyro": False, "accel": False}  # an unisolated-fault episode is on
        self.unisolated_epochs = 0  # epochs flagged with an unisolated fault
        self.unisolated_episodes = 0
        self.chi2_alarms = 0  # epochs with a χ² alarm, both managers
        self.watch_from: float | None = None  # set: record the first alarm at or after this time
        self.first_alarm_t = {"gyro": math.nan, "accel": math.nan}  # detection (χ², CUSUM, hard, floor)

    # ---- set-up ----------------------------------------------------------------------

    def _aid_enabled(self, name: str) -> bool:
        return self.cfg.aids is None or name in self.cfg.aids

    def _aids_present(self, block: EpochBlock) -> list[str]:
        present = [a for a, c in AID_COLUMNS.items() if c in block.aux and self._aid_enabled(a)]
        # accelerometer levelling needs no other sensor: named, or by default the attitude
        # reference of a log that has aids but no GNSS
        if (self.cfg.aids is not None and "level" in self.cfg.aids) or (
                self.cfg.aids is None and present and "gnss" not in present):
            present.append("level")
        if self.cfg.aids is not None:
            present += [a for a in _BY_NAME_ONLY if a in self.cfg.aids]
        return present


    def _start(self, block: EpochBlock) -> None:
        present = self._aids_present(block)
        mode = self.cfg.filter
        if mode == "auto":
            mode = "ekf" if present else "strapdown"
        self.mode = mode
        self._level = mode == "ekf" and "level" in present
        dt = float(median(block.dt)) if len(block) else 0.01
        pg, pa = self.preset.params("gyro"), self.preset.params("accel")
        n_avg = max(1, int(round(pg.adc_rate_hz * dt)))
        # with 3 sensors there is no parity, but the signal checks still find dead, stuck,
        # saturated and flagged sensors (the floor then reports them as unisolated)
        if self.cfg.fdi or self.cfg.fusion != "ls":
            def fcfg(p, over):
                base = {"sf_sigma": p.scale_factor, "misalignment_sigma": p.misalignment}
                if not self.cfg.fdi:
                    base.update(isolate=False, cusum=False, noise_exclude=False)
                base.update(over)
                return FdiConfig(**base)

            res_g, res_a = self._resolutions(block)
            self.block1 = Block1(self.h_gyro, self.h_accel, epoch_sigma(pg, dt, n_avg),
                                 epoch_sigma(pa, dt, n_avg), dt,
                                 fcfg(pg, self.cfg.fdi_gyro), fcfg(pa, self.cfg.fdi_accel),
                                 fusion=self.cfg.fusion, full_scale_gyro=pg.range, full_scale_accel=pa.range,
                                 resolution_gyro=res_g, resolution_accel=res_a)
        if mode == "strapdown":
            self.sd = Strapdown(self.init.lat, self.init.lon, self.init.alt, self.init.vel, self.init.q,
                                model=self.model, coning=self.cfg.coning, baro_tau=None)
            return

        aids = tuple(a for name in present for a in aid_registry.chain_filter_aids(name) if a in AIDS)
        dev = math.radians(self.cfg.mag_deviation_deg)
        base = EKFConfig()
        pg, pa = self._with_unmodelled(pg, "gyro"), self._with_unmodelled(pa, "accel")
        self._filter_params = pg, pa
        noise = self._aid_noise(block, aids)
        cfg = EKFConfig.for_fused_imu(pg, pa, self.h_gyro, self.h_accel, self.mount,
                                      earth=self.cfg.earth, coning=self.cfg.coning, aids=aids,
                                      declination_sigma0=math.hypot(base.declination_sigma0, dev),
                                      declination_tau=self.cfg.mag_deviation_time_s if dev > 0 else 0.0,
                                      reject_alarm_s=self.cfg.reject_alarm_s,
                                      check_fix_accuracy=self.cfg.check_fix_accuracy, **noise,
                                      **({} if self.cfg.decimal_year is None else
                                         {"decimal_year": self.cfg.decimal_year}))
        self.ekf = NavFilter(self.init, cfg, att_sigma=self.att_sigma)
        self.imu_noise = None  # set by _noise_from_data on the first block
        self._noise_epochs = []
        if self.cfg.start_imu:
            self._start_from_static(self.cfg.start_imu)

    def _noise_from_data(self, dth, dv, dt) -> None:
        """The white-noise floor of the fused body rates and specific forces over this
        (the first) block: σ of an epoch = 1.4826·MAD(Δ)/√2 of consecutive epochs'
        differences (Δ of white noise has σ√2; the smooth motion of a vehicle changes
        little between epochs, and the median ignores the manoeuvres), as a density
        σ·√dt (rad/√s, m/s/√s). Where it exceeds ``imu_noise_ratio`` × the filter's
        figure the filter takes it: a preset whose noise the data do not have would make
        the filter more confident than its errors, and its gate would then reject
        consistent fixes (rtklibexplorer's car: 3-160× the datasheet in motion).
        ``self.imu_noise`` records what was measured and used (for the summary)."""
        self.imu_noise = {"used": False}
        self._noise_epochs = []
        m = dth.shape[0]
        if not self.cfg.imu_noise_from_data or m < self.cfg.imu_noise_min_epochs:
            return
        dt = np.asarray(dt, float)
        h = float(median(dt))
        if not h > 0.0:
            return
        ok = np.abs(dt - h) < 0.5 * h  # steady epochs only (no gaps)
        ok = ok[1:] & ok[:-1]

        def density(x):
            d = np.diff(x / dt[:, None], axis=0)[ok]
            d = d[np.isfinite(d).all(axis=1)]
            if d.shape[0] < self.cfg.imu_noise_min_epochs // 2:
                return None
            return 1.4826 * median(np.abs(d - median(d, axis=0)), axis=0) / math.sqrt(2.0) * math.sqrt(h)

        ng, na = density(dth), density(dv)
        if ng is None or na is None:
            return
        cur = self.ekf.imu_noise()
        k = self.cfg.imu_noise_ratio
        arw = np.where(ng > k * cur["gyro_arw"], ng, cur["gyro_arw"])
        vrw = np.where(na > k * cur["accel_vrw"], na, cur["accel_vrw"])
        used = bool((arw != cur["gyro_arw"]).any() or (vrw != cur["accel_vrw"]).any())
        self.imu_noise = {"used": used, "gyro_arw_data": ng.tolist(), "accel_vrw_data": na.tolist(),
                          "gyro_arw_preset": cur["gyro_arw"].tolist(), "accel_vrw_preset": cur["accel_vrw"].tolist()}
        if used:
            self.ekf.set_imu_noise(arw, vrw)

    def _collect_noise_epochs(self, dth, dv, dt) -> None:
        """Short first blocks (the real-time server's one-epoch blocks, the pieces of
        ``snapshot_s`` while solution separation waits): their epochs are kept until
        ``imu_noise_min_epochs`` are there, then :meth:`_noise_from_data` measures the floor
        over them and the filter uses it from the next block on (a long first block uses
        it from its own start)."""
        if not self.cfg.imu_noise_from_data:
            self.imu_noise = {"used": False}
            return
        self._noise_epochs.append((np.array(dth, float), np.array(dv, float), np.array(dt, float)))
        if sum(len(e[2]) for e in self._noise_epochs) >= self.cfg.imu_noise_min_epochs:
            parts = self._noise_epochs
            self._noise_from_data(*(np.concatenate([e[i] for e in parts]) for i in range(3)))

    def _start_from_static(self, s: dict) -> None:
        """Start the filter from the IMU figures measured over a static start: the bias
        estimates and their (smaller) covariance; the white noise where the data's is
        larger than the preset's (a preset that does not fit)."""

        nf = self.ekf
        nf.est[IBG:IBG + 3] = np.asarray(s["gyro_bias"], float)
        nf.P[IBG:IBG + 3, :] = 0.0
        nf.P[:, IBG:IBG + 3] = 0.0
        nf.P[IBG:IBG + 3, IBG:IBG + 3] = np.diag(np.asarray(s["gyro_bias_sigma"], float) ** 2)
        nf.est[IBA:IBA + 3] = np.asarray(s["accel_bias"], float)
        cov = np.asarray(s["accel_bias_cov"], float)
        nf.P[IBA:IBA + 3, :] = 0.0
        nf.P[:, IBA:IBA + 3] = 0.0
        nf.P[IBA:IBA + 3, IBA:IBA + 3] = 0.5 * (cov + cov.T)
        arw = np.maximum(np.asarray(s["gyro_arw"], float), nf.par[K_ARW:K_ARW + 3])
        vrw = np.maximum(np.asarray(s["accel_vrw"], float), nf.par[K_VRW:K_VRW + 3])
        nf.set_imu_noise(arw, vrw)
        nf._update_sig()

    def _aid_noise(self, block: EpochBlock, aids) -> dict:
        """EKFConfig noise fields from what the user gave (ChainConfig figures, per-fix
        accuracy columns); the aids left are estimated from their innovations (unless
        ``adapt_noise`` is off). Records the source of each aid's noise in
        ``self.noise_source`` (aid → words)."""
        c, src = self.cfg, self.cfg.noise_source
        out: dict = {}
        adapt: list[str] = []
        self.noise_source = ns = {}
        self._per_fix: dict[str, list[float]] = {}

        def given(key):
            return src.get(key, "given")

        if "gnss_pos" in aids:
            h, v = c.gnss_sigma_h_m, c.gnss_sigma_v_m
            per_fix = any(k in block.aux and np.isfinite(block.aux[k]).any() for k in ("gnss_hacc", "gnss_vacc"))
            if h is not None or v is not None:
                h = h if h is not None else v / 2.0
                v = v if v is not None else 2.0 * h
                out.update(gnss_pos_white=(h, h, v), gnss_pos_gm_sigma=0.0)
                what = given("gnss_sigma_h_m" if c.gnss_sigma_h_m is not None else "gnss_sigma_v_m")
                ns["gnss_pos"] = what + ("" if c.gnss_sigma_h_m is not None and c.gnss_sigma_v_m is not None
                                         else " (the missing axis: vertical = 2 × horizontal, assumed)")
            elif c.adapt_noise:
                # the data cannot tell a correlated receiver error from white noise at the
                # start: the fixes' total 1σ is estimated and treated as white
                out.update(gnss_pos_gm_sigma=0.0)
                adapt.append("gnss_pos")
                ns["gnss_pos"] = "estimated from the innovations"
            else:
                ns["gnss_pos"] = f"preset '{c.preset}' aiding default (not adapted)"
            if per_fix:
                out["gnss_pos_gm_sigma"] = 0.0
                ns["gnss_pos"] = "per-fix gnss_hacc/gnss_vacc columns (fixes without: " + ns["gnss_pos"] + ")"
                self._per_fix["gnss_pos"] = [float(np.nanmedian(block.aux[k])) if k in block.aux and
                                             np.isfinite(block.aux[k]).any() else math.nan
                                             for k in ("gnss_hacc", "gnss_hacc", "gnss_vacc")]
        if "gnss_vel" in aids:
            if c.gnss_vel_latency_s:
                out["gnss_vel_latency"] = c.gnss_vel_latency_s
            per_fix = "gnss_sacc" in block.aux and np.isfinite(block.aux["gnss_sacc"]).any()
            if c.gnss_sigma_vel_mps is not None:
                out.update(gnss_vel_white=c.gnss_sigma_vel_mps, gnss_vel_gm_sigma=0.0)
                ns["gnss_vel"] = given("gnss_sigma_vel_mps")
            elif c.adapt_noise:
                adapt.append("gnss_vel")
                ns["gnss_vel"] = "estimated from the innovations"
            else:
                ns["gnss_vel"] = f"preset '{c.preset}' aiding default (not adapted)"
            if per_fix:
                ns["gnss_vel"] = "per-fix gnss_sacc column (fixes without: " + ns["gnss_vel"] + ")"
                self._per_fix["gnss_vel"] = [float(np.nanmedian(block.aux["gnss_sacc"]))] * 3
        for aid, key, field_, scale in (("baro", "baro_sigma_m", "baro_sigma", 1.0),
                                        ("mag", "mag_sigma_ut", "mag_sigma", 1e-6),
                                        ("airspeed", "airspeed_sigma_mps", "airspeed_sigma", 1.0)):
            if aid not in aids:
                continue
            val = getattr(c, key)
            if val is not None:
                out[field_] = val * scale
                ns[aid] = given(key)
            elif c.adapt_noise:
                adapt.append(aid)
                ns[aid] = "estimated from the innovations"
            else:
                ns[aid] = f"preset '{c.preset}' aiding default (not adapted)"
        out["adapt_noise"] = tuple(adapt)
        if adapt and c.adapt_start is not None:
            out["adapt_start"] = tuple(c.adapt_start)
            med = c.adapt_median or (False,) * len(c.adapt_start)
            if any(med):
                out["adapt_median"] = tuple(bool(m) for m in med)
            sizes = dict(SC_LAYOUT)
            for a in adapt:
                o = _SCO.get(a)
                on = med[o:o + sizes[a]] if o is not None else ()
                if any(on):
                    axes = "" if all(on) else " on axes " + "/".join(str(i + 1) for i, m in enumerate(on) if m)
                    how = (f"third pass, median-matched{axes}: the first pass's mean estimate was over "
                           f"{c.adapt_median_ratio:g}× its median-matched one, a lasting state error read as noise")
                else:
                    how = "second pass, started at the first's estimate"
                ns[a] = ns[a].replace("estimated from the innovations", f"estimated from the innovations ({how})")
        return out

    def noise_estimate(self) -> tuple[tuple[str, ...], np.ndarray, np.ndarray] | None:
        """What a second pass over the same log starts its noise estimator from
        (``ChainConfig.adapt_start``).

        Returns
        -------
        tuple or None
            (the filter aids whose noise is estimated, the (9,) current scales of their R,
            ``layout.SC_LAYOUT`` order: R = scale · R_configured, the (9,) median-matched
            scales kept alongside); None without the filter. :func:`second_pass_noise`
            turns them into the second pass's start.
        """
        if self.ekf is None:
            return None
        return tuple(self.ekf.cfg.adapt_noise), self.ekf.noise_scales(), self.ekf.noise_scales(median=True)

    def aid_report(self) -> list[dict]:
        """Per filter aid: updates, rejects, widenings after a run of rejects, the noise
        1σ in use (the current estimate where estimated) and where it came from.

        Returns
        -------
        list of dict
            One row per aid in the filter: ``aid``, ``updates``, ``rejects``, ``resets``,
            ``source`` and, where the filter has one, the noise ``sigma`` with its ``unit``
            (m, m/s or µT); empty without the filter.
        """
        if self.ekf is None:
            return []
        counts, resets, sig = self.ekf.counts, self.ekf.resets, self.ekf.noise_sigma()
        units = {"gnss_pos": ("m", 1.0), "gnss_vel": ("m/s", 1.0), "baro": ("m", 1.0), "mag": ("µT", 1e6),
                 "airspeed": ("m/s", 1.0)}
        rows = []
        for aid in self.ekf.cfg.aids:
            upd, rej = counts[aid]
            row = {"aid": aid, "updates": upd, "rejects": rej, "resets": resets[aid],
                   "source": getattr(self, "noise_source", {}).get(aid, "")}
            if aid in sig:
                u, f = units[aid]
                row["sigma"] = "/".join(f"{v * f:.3g}" for v in sig[aid]) + f" {u}"
                med = getattr(self, "_per_fix", {}).get(aid)
                if med is not None:
                    fs = self.ekf.fix_scales()[aid]
                    chk = ""
                    # the fixes' own σ checked against the innovations (core._adapt_fix)
                    if aid in self.ekf.cfg.adapt_noise and self.ekf.cfg.check_fix_accuracy:
                        chk = (" × " + "/".join(f"{v:.3g}" for v in fs) + " (checked against the innovations)"
                               if np.any(fs > 1.0) else " (checked against the innovations: consistent)")
                    row["sigma"] = ("per fix, median " + "/".join(f"{v:.3g}" for v in med) + f" {u}{chk}; fixes "
                                    f"without: {row['sigma']}")
            rows.append(row)
        return rows

    def _resolutions(self, block: EpochBlock):
        """Lattice step of each sensor's epoch values (fault management's reading-only
        checks, docs/fusion-fdi.md §4.5): declared in the configuration (the log's
        sidecar), else the preprocessor's (packet path: LSB/n), else estimated from the
        first block's readings. ``self.resolution_source`` says which."""

        if self.cfg.resolution_gyro is not None and self.cfg.resolution_accel is not None:
            self.resolution_source = "configured"
            return self.cfg.resolution_gyro, self.cfg.resolution_accel
        if self.pre is not None:
            self.resolution_source = "sensor bus"
            return self.pre.epoch_resolution_gyro, self.pre.epoch_resolution_accel
        self.resolution_source = "estimated from the data"
        rg = self.cfg.resolution_gyro
        ra = self.cfg.resolution_accel
        return (estimate_resolution(block.gyro) if rg is None else rg,
                estimate_resolution(block.accel) if ra is None else ra)

    def _with_unmodelled(self, params, kind: str):
        """Sensor figures for the filter with the bias random walk widened to cover what
        the filter does not estimate: the uncompensated thermal bias drift (tempco × dT/dt,
        over the warm-up time scale) and the scale-factor/misalignment errors excited by
        manoeuvres. An honest filter covers them; the simulator draws all of them."""
        th = self.preset.thermal
        rate = self.cfg.thermal_rate_k_s
        if rate is None:
            rate = 0.0 if self.cfg.calibration else th.warmup_rise_k / th.warmup_tau_s + 0.0065 * 3.0
        q_th = params.bias_tempco * rate * math.sqrt(th.warmup_tau_s)
        excite = self.cfg.manoeuvre_rate if kind == "gyro" else self.cfg.manoeuvre_accel
        q_man = math.hypot(params.scale_factor, params.misalignment) * excite / math.sqrt(self.cfg.manoeuvre_time_s)
        rrw = math.sqrt(params.rate_random_walk**2 + q_th**2 + q_man**2)
        return params.replace(rate_random_walk=rrw)

    # ---- aiding inputs ---------------------------------------------------------------

    def _baro_altitude(self, block: EpochBlock) -> np.ndarray | None:
        p = block.aux.get("baro_p")
        if p is None or not self._aid_enabled("baro"):
            return None
        if isinstance(p, np.ndarray) and p.shape == (1,) and not math.isfinite(p[0]):  # one epoch, no sample
            return None if self._baro_offset is None else np.full(1, np.nan)
        # the samples are a few in a block of epochs: work on their indices only
        idx = np.flatnonzero(np.isfinite(p))
        if idx.size == 0:  # no sample in this block (most blocks of a real-time run)
            return None if self._baro_offset is None else np.full(len(block), np.nan)
        pv = p[idx]
        # a pressure outside the modelled atmosphere (−5 … 32 km) is a bad sample: dropped
        ok = (pv <= _P_MAX) & (pv >= _P_MIN)
        n_ok = int(np.count_nonzero(ok))
        if n_ok < idx.size:
            self.baro_rejected += idx.size - n_ok
            idx, pv = idx[ok], pv[ok]
        h = altitude_from_pressure(pv) if n_ok else pv
        if self._baro_offset is None and n_ok:
            # the barometer knows pressure altitude, not the ellipsoidal height: tie them
            # together at the first sample with the initial altitude
            self._baro_offset = self.init.alt - float(h[0])
            if self.sd is not None and self.cfg.baro_tau is not None:
                self.sd.baro_k = baro_gains(self.cfg.baro_tau)
        if self._baro_offset is None:
            return None
        out = np.full(len(block), np.nan)
        out[idx] = h + self._baro_offset
        return out

    def _filter_aids(self, block: EpochBlock, h_baro) -> dict[str, np.ndarray]:
        aux = block.aux
        out: dict[str, np.ndarray] = {}
        if h_baro is not None:
            out["baro_alt"] = h_baro
        if self._aid_enabled("mag") and "mag_x" in aux and "mag_y" in aux and "mag_z" in aux:
            out["mag"] = _columns3(aux["mag_x"], aux["mag_y"], aux["mag_z"])
        if self._aid_enabled("gnss") and "gnss_lat" in aux and "gnss_lon" in aux and "gnss_alt" in aux:
            out["gnss_pos"] = _columns3(np.radians(aux["gnss_lat"]), np.radians(aux["gnss_lon"]), aux["gnss_alt"])
            if "gnss_vn" in aux and "gnss_ve" in aux and "gnss_vd" in aux:
                out["gnss_vel"] = _columns3(aux["gnss_vn"], aux["gnss_ve"], aux["gnss_vd"])
            if any(c in aux for c in ("gnss_hacc", "gnss_vacc", "gnss_sacc")):
                nan = np.full(len(block), np.nan)
                out["gnss_acc"] = _columns3(aux.get("gnss_hacc", nan), aux.get("gnss_vacc", nan),
                                            aux.get("gnss_sacc", nan))
        if "airspeed" in aux and (self._aid_enabled("airspeed") or self._level):
            out["airspeed"] = aux["airspeed"]  # levelling uses it for the centripetal term
        return out

    # ---- Block 1 ---------------------------------------------------------------------

    def _calibrated(self, block: EpochBlock) -> tuple[np.ndarray, np.ndarray]:
        """Per-module calibration of engineering-unit epochs (the packet path calibrates in
        the preprocessor)."""
        g, a = block.gyro, block.accel
        if self.cal_g is None:
            return g, a

        def temps(prefix, n, ref):
            cols = [block.aux.get(f"{prefix}_{k + 1}") for k in range(n)]
            out = np.column_stack([c if c is not None else np.full(len(block), np.nan) for c in cols])
            return np.where(np.isnan(out), ref[None, :], out)

        g = self.cal_g.apply(g, temps("temp_gyro", g.shape[1], self.cal_g.temp_ref_c))
        a = self.cal_a.apply(a, temps("temp_accel", a.shape[1], self.cal_a.temp_ref_c))
        return g, a

    def _block1(self, block: EpochBlock, gyro, accel, flags=None, out=None):
        """Fusion with fault management: (w_i, f_i, fdi bits, events, masked) — ``masked()``
        returns (gyro, accel) with NaN where a sensor is excluded: a copy made only when
        asked for (solution separation keeps them; a strapdown run never needs them)."""
        if self.block1 is None:
            w_i, _ = ls_fuse(gyro, self.h_gyro)
            f_i, _ = ls_fuse(accel, self.h_accel)
            return w_i, f_i, missing_bits(gyro, accel), [], lambda: (gyro, accel)
        if out is not None:
            pass
        elif flags is not None:
            out = self.block1.process_epochs(flags)
        else:
            out = self.block1.process(gyro, accel, block.t)
        events = [("gyro", ev) for ev in out.gyro.events] + [("accel", ev) for ev in out.accel.events]
        self._alarms = out.gyro.alarm, out.accel.alarm
        if self.watch_from is not None and len(block):
            for kind, al in (("gyro", out.gyro.alarm), ("accel", out.accel.alarm)):
                if math.isnan(self.first_alarm_t[kind]):
                    # χ² 1 | CUSUM 2 | hard 8 | noise 16 | floor 256
                    idx = np.flatnonzero(((al & 283) != 0) & (block.t >= self.watch_from))
                    if idx.size:
                        self.first_alarm_t[kind] = float(block.t[idx[0]])
        self.chi2_alarms += int(np.count_nonzero(out.gyro.alarm & 1)) + int(np.count_nonzero(out.accel.alarm & 1))
        return (out.w, out.f, out.fdi | missing_bits(gyro, accel), events,
                lambda: (out.gyro.masked(gyro), out.accel.masked(accel)))

    def _reconfigure(self, events, ekf=None) -> None:
        """Keep the filter's fused-bias states consistent with a changed sensor set: the
        fused output's turn-on-bias part changes by ``fused_shift_healthy``."""
        for kind, ev in events:
            if ekf is None:
                self.events.append((kind, ev))
            self._shift_filter(ekf or self.ekf, kind, ev)
        if events and self.block1 is not None:
            self._retune_filter(ekf or self.ekf, self.block1.fm_g.active, self.block1.fm_a.active)

    def fdi_summary(self) -> str:
        """One line on fault management: exclusions (sensor, time, reason) and unisolated
        faults; where the reading-only checks' lattice came from.

        Returns
        -------
        str
            ``"FDI: ..."``: the exclusions (sensor, time s, reason), unisolated faults and the
            lattice source; or why FDI is off.
        """
        if self.block1 is None:
            return "FDI off (fewer than 4 sensors of each kind, or disabled)"
        ex = [f"{kind} {ev.sensor_number} at {ev.t:.2f} s ({ev.reason})" for kind, ev in self.events]
        parts = ["excluded " + ", ".join(ex) if ex else "no exclusion"]
        if self.unisolated_epochs:
            parts.append(f"UNISOLATED FAULT in {self.unisolated_epochs} epochs ({self.unisolated_episodes} "
                         "episodes: fdi bits 32/33; the solution holds a suspect sensor)")
        parts.append(f"lattice {getattr(self, 'resolution_source', 'n/a')}")
        return "FDI: " + "; ".join(parts)

    def _retune_filter(self, ekf, act_g, act_a) -> None:
        """The filter's IMU error figures for the sensors in use: after an exclusion the
        fused output's noise factors grow (pyramid, 4 → 3 gyros: 0.806/0.806/1.041 →
        1.140/1.140/1.4725 of one sensor's figures), and a filter that kept the old
        ones would claim a precision the remaining sensors do not have."""

        if ekf is None or getattr(self, "_filter_params", None) is None:
            return
        act_g, act_a = np.asarray(act_g, bool), np.asarray(act_a, bool)
        if geometry_rank(self.h_gyro[act_g]) < 3 or geometry_rank(self.h_accel[act_a]) < 3:
            return  # the floor keeps this from happening; nothing to fuse figures for
        pg, pa = self._filter_params
        cfg = EKFConfig.for_fused_imu(pg, pa, self.h_gyro[act_g], self.h_accel[act_a], self.mount)
        qg, qa = cfg.bias_rw_psd()
        arw, vrw = self._with_data_floor(np.asarray(cfg.gyro_arw, float), np.asarray(cfg.accel_vrw, float))
        ekf.set_imu_noise(arw, vrw, qg, qa)

    def _with_data_floor(self, arw, vrw):
        """The fused white-noise figures (rad/√s, m/s/√s, body axes) of a new sensor set
        with the data's measured floor kept (:meth:`_noise_from_data`): the floor measured
        on the first block, scaled by how much the preset's fused figure of each axis grew
        from that block's set to the new one, replaces the new figure where it is more than
        ``imu_noise_ratio`` × larger — the same rule as at the start. Without it an
        exclusion would fall back to the preset's figures and drop the measured floor."""
        nz = self.imu_noise or {}
        if not nz.get("used"):
            return arw, vrw
        k = self.cfg.imu_noise_ratio
        out = []
        for new, data, pre in ((arw, nz["gyro_arw_data"], nz["gyro_arw_preset"]),
                               (vrw, nz["accel_vrw_data"], nz["accel_vrw_preset"])):
            new = np.broadcast_to(np.asarray(new, float), (3,))
            scaled = np.asarray(data, float) * new / np.asarray(pre, float)
            out.append(np.where(scaled > k * new, scaled, new))
        return out[0], out[1]

    def _unisolated_bits(self, block: EpochBlock, w_i, f_i) -> np.ndarray:
        """Per epoch, the fdi bits 32 (gyro) / 33 (accel) of an unisolated fault: the
        fail-safe floor refused an exclusion (Block 1's ALARM_FLOOR), or a parity alarm
        with 4 sensors left has been pending for ``unisolated_s`` without a decision. At
        the start of each episode the filter is widened by what the fault may have put
        into the solution (docs/fusion-fdi.md §4.7)."""

        m = len(block)
        bits = np.zeros(m, np.int64)
        if self.block1 is None or self._alarms is None or m == 0:
            return bits
        t = np.asarray(block.t, dtype=float)
        for kind, alarm, fm, bit, x in (("gyro", self._alarms[0], self.block1.fm_g, FDI_UNISOLATED_GYRO, w_i),
                                        ("accel", self._alarms[1], self.block1.fm_a, FDI_UNISOLATED_ACCEL, f_i)):
            floor = (alarm & ALARM_FLOOR) != 0
            pend = (alarm & ALARM_PENDING) != 0
            was, since = self._pend[kind]
            if fm.n > 4 and fm.n_active > 4:
                pend = np.zeros(m, bool)  # with 5 or more the parity isolates by itself
            # start time of each epoch's pending run (carried over from the last block)
            start = pend & ~np.concatenate(([was], pend[:-1]))
            idx = np.where(start, np.arange(m), -1)
            last = np.maximum.accumulate(idx)
            t0 = np.where(last >= 0, t[np.maximum(last, 0)], since if was else math.nan)
            age = np.where(pend, t - t0, 0.0)
            uni = floor | (pend & (age >= self.cfg.unisolated_s))
            self._pend[kind] = (bool(pend[-1]), float(t0[-1]) if pend[-1] else math.nan)
            bits |= np.where(uni, bit, 0)
            n_uni = int(np.count_nonzero(uni))
            self.unisolated_epochs += n_uni
            if n_uni:
                # the episode's start: what the fault did while pending (a constant bias of
                # one of the candidates: the filter then holds it as a bias); where the floor
                # keeps a dead or stuck sensor in, again every block while it lasts: its
                # error follows the signal it misses
                first = not self._unisolated[kind]
                self.unisolated_episodes += first
                span = float(t[uni][-1] - t[uni][0]) + float(median(block.dt))
                if first or floor[uni].any():
                    self._widen(kind, fm, x, (float(np.nanmax(age[uni])) if first and pend[uni].any() else 0.0)
                                + span)
            self._unisolated[kind] = bool(uni[-1])
        return bits

    def _widen(self, kind: str, fm, x, age: float) -> None:
        """Widen the filter for an unisolated fault: the fused bias by C and the attitude
        (gyros) by C·age², age the time the fault has been in the solution. With a pending
        alarm, C = (1/n)·Σ_k s_k s_kᵀ, the second moment of "one of the n candidates", s_k
        each hypothesis's fused-output error (:meth:`FaultManager.pending_signatures`);
        without one (the floor refused a hard-fault exclusion) C = Σ_k s_k s_kᵀ with
        s_k = A[:, k]·max(|x̂|, manoeuvre, MDB_k), x̂ the fused vector (a dead or stuck
        sensor errs by up to the signal it misses, and which one is unknown)."""
        if self.ekf is None:
            return
        _, sig = fm.pending_signatures()
        ok = np.isfinite(sig).all(axis=1)
        scale = 1.0 / max(1, int(ok.sum()))
        if not ok.any():
            scale = 1.0
            A = fm.pinv  # (3, N)
            xm = float(np.sqrt(np.nanmax(np.sum(np.asarray(x, float) ** 2, axis=1)))) if len(x) else 0.0
            # a stuck or dead sensor misses the signal's change: at least the typical
            # manoeuvre (ChainConfig.manoeuvre_rate / manoeuvre_accel)
            xm = max(xm if math.isfinite(xm) else 0.0,
                     self.cfg.manoeuvre_rate if kind == "gyro" else self.cfg.manoeuvre_accel)
            mdb = np.where(np.isfinite(fm.mdb), fm.mdb, 0.0)
            sig = (A * np.maximum(xm, mdb)[None, :]).T
            ok = fm.active & np.isfinite(sig).all(axis=1)
        sb = sig[ok] @ self.mount.T  # instrument → body
        cov = scale * (sb.T @ sb)
        if kind == "gyro":
            self.ekf.widen(att_var=cov * age ** 2, gyro_bias_var=cov)
        else:
            self.ekf.widen(accel_bias_var=cov)

    def _shift_filter(self, ekf, kind, ev) -> None:
        if ekf is None:
            return
        body = self.mount @ np.asarray(ev.fused_shift_healthy, dtype=float)
        cov = self.mount @ np.asarray(ev.shift_cov, dtype=float) @ self.mount.T
        var = np.zeros((6, 6))
        # what the fault did while it was in the solution (its fused contribution times
        # that time): the filter did not know, so its covariance must cover it now
        fault = self.mount @ (np.asarray(ev.fused_shift, float) - np.asarray(ev.fused_shift_healthy, float))
        drift = np.outer(fault, fault) * ev.fault_s ** 2 if np.isfinite(fault).all() else None
        if kind == "gyro":
            var[:3, :3] = cov
            ekf.shift_bias(body, np.zeros(3), var)
            if drift is not None and getattr(ev, "reason", "") != "hypothesis":
                ekf.widen(att_var=drift)  # rad²: rate error × time
        else:
            var[3:, 3:] = cov
            ekf.shift_bias(np.zeros(3), body, var)

    # ---- solution separation (N = 4) -------------------------------------------------

    def _snapshot(self, t0: float) -> None:
        """Keep copies of the filter at block starts (one per ``snapshot_s``) and the
        inputs since the oldest, for re-running hypotheses from before an alarm."""
        if self._snaps and t0 - self._snaps[-1][0] < self.cfg.snapshot_s:
            return
        self._snaps.append((t0, copy.deepcopy(self.ekf)))
        while len(self._snaps) > 1 and self._snaps[1][0] < t0 - self.cfg.ref_window_s:
            self._snaps.pop(0)
        t_old = self._snaps[0][0]
        # keep the entries ending after t_old; in time order (the normal case) they are a
        # suffix, found without looking at each of the ref_window_s · rate entries
        ends = self._window_end
        if self._window_sorted:
            cut = bisect.bisect_right(ends, t_old)
            if cut:
                del self._window[:cut], ends[:cut]
        else:
            keep = [i for i, e in enumerate(ends) if e > t_old]
            self._window = [self._window[i] for i in keep]
            self._window_end = ends = [ends[i] for i in keep]
            self._window_sorted = all(a <= b for a, b in zip(ends, ends[1:]))

    def _rerun(self, ekf, t_from: float, kind: str, k: int) -> tuple[float, int]:
        """Run ``ekf`` over the stored inputs after ``t_from`` with sensor k of ``kind``
        removed; returns (Σ NIS of the GNSS updates, their count)."""
        j_sum, n_upd = 0.0, 0
        cols = [i for i, a in enumerate(ekf_aids()) if a.startswith("gnss")]
        for t, dt, zg, za, aids in self._window:
            sel = t > t_from
            if not sel.any():
                continue
            zg, za = zg[sel].copy(), za[sel].copy()
            (zg if kind == "gyro" else za)[:, k] = np.nan
            w_i, _ = ls_fuse(zg, self.h_gyro)
            f_i, _ = ls_fuse(za, self.h_accel)
            dth, dv = body_increments(w_i, f_i, self.mount, np.ascontiguousarray(dt[sel]))
            res = ekf.process(dt[sel], dth, dv, {a: v[sel] for a, v in aids.items()})
            nis = res.nis[:, cols]
            ok = np.isfinite(nis)
            j_sum += float(nis[ok].sum())
            n_upd += int(ok.sum())
        return j_sum, n_upd

    def _separate(self) -> None:
        """Isolate a pending alarm that parity cannot isolate (4 sensors left): re-run the
        aided filter from a snapshot before the alarm once per candidate, each without
        that candidate, and keep the hypothesis whose GNSS innovations are consistent."""
        if self.ekf is None or self.block1 is None or not self._snaps:
            return
        for kind, fm in (("gyro", self.block1.fm_g), ("accel", self.block1.fm_a)):
            if not fm.cfg.isolate or not fm.pending or fm.n_active != 4:
                continue  # (detection only: an alarm is reported, never isolated)
            onset = fm.pending_onset_t
            if not math.isfinite(onset):
                continue
            snaps = [sn for sn in self._snaps if sn[0] < onset]
            if not snaps:
                continue
            t_snap, snap = snaps[-1]
            cands = [k for k in range(fm.n) if fm.can_exclude(k)]
            if len(cands) < 2:
                continue
            trials = []
            for k in cands:
                ekf = copy.deepcopy(snap)
                # the hypothesis filter starts with its bias states moved to the fused
                # output of the remaining sensors (what excluding k will change), and
                # with their noise figures
                fm_k = copy.deepcopy(fm)
                self._shift_filter(ekf, kind, fm_k.exclude(k, "hypothesis"))
                other = self.block1.fm_a if kind == "gyro" else self.block1.fm_g
                act = (fm_k.active, other.active) if kind == "gyro" else (other.active, fm_k.active)
                self._retune_filter(ekf, *act)
                j, n = self._rerun(ekf, t_snap, kind, k)
                trials.append((j, n, k, ekf))
            if not trials or min(n for _, n, _, _ in trials) < self.cfg.separation_min_updates:
                continue
            trials.sort(key=lambda x: x[0])
            (j0, _n0, k0, ekf0), (j1, *_rest) = trials[0], trials[1]
            # −2 log-likelihood ratio of the best against the next hypothesis
            if j1 - j0 < self.cfg.separation_margin:
                continue
            ev = fm.exclude(k0, "solution separation")
            self.events.append((kind, ev))
            self.ekf = ekf0  # the hypothesis filter has navigated the window without the fault
            self._snaps, self._window, self._window_end, self._window_sorted = [], [], [], True

    # ---- the chain -------------------------------------------------------------------

    def _separating(self) -> bool:
        """Solution separation is on: a kind with 4 sensors or fewer whose fault manager
        isolates (``FdiConfig.isolate``; off with ``fdi = false``: detection only, and
        then no snapshots and no re-runs either)."""
        b = self.block1
        return b is not None and any(fm.cfg.isolate and h.shape[0] <= 4 for fm, h in
                                     ((b.fm_g, self.h_gyro), (b.fm_a, self.h_accel)))

    def prepare(self) -> None:
        """Do now the work due at the start of the next block — the solution-separation
        snapshot of the filter, one per ``snapshot_s``, of the state the next block starts
        from — so that a real-time caller can run it between blocks, after publishing,
        instead of on the path from a packet to its output. :meth:`process` does it
        itself when this was not called; the state copied is the same."""
        t_end = getattr(self, "_t_end", None)
        if self.mode == "ekf" and self._separating() and self.ekf is not None and t_end is not None:
            self._snapshot(t_end)

    def process(self, block: EpochBlock, flags=None) -> NavBlock:
        """Run one block of engineering-unit epochs through Block 1 and Block 2.

        Any split of the input into blocks gives the same fault decisions: solution
        separation (4 sensors left, docs/fusion-fdi.md §4.6) decides between blocks, so a
        long block in which an unisolated alarm is raised is processed up to the alarm,
        then in pieces of ``snapshot_s`` while the alarm is pending.

        Parameters
        ----------
        block : EpochBlock
            Consecutive epochs: end times t (s), lengths dt (s), mean gyro rates (rad/s) and
            specific forces (m/s²) per sensor, instrument frame, and aiding columns.
        flags : Epochs, optional
            The preprocessor's epochs for this block (module status, saturation, dead
            codes) when the block came from raw ADC samples.

        Returns
        -------
        NavBlock
            One navigation epoch per input epoch: t (s), nav (m, 10) [lat, lon (rad), alt
            (m, ellipsoidal), v_NED (m/s), q_b→n], and the extra columns (``fdi``,
            ``alt_baro``, ``sigma_*``).
        """
        if self.mode is None:
            self._start(block)
        piece = self._piece_epochs(block)
        if piece == 0 or len(block) <= 1:
            return self._process_one(block, flags)
        parts: list[NavBlock] = []
        i, m = 0, len(block)
        while i < m:
            if self._awaiting_separation() or any(self._unisolated.values()):
                j = min(m, i + piece)  # decide, and widen while unisolated, every piece
            else:
                rest = _slice_block(block, i, m), _slice_epochs(flags, i, m)
                saved = copy.deepcopy(self.block1)
                cut, out = self._first_boundary(*rest)
                if cut is None:  # the usual case: the rest in one go, Block 1 already run
                    parts.append(self._process_one(*rest, block1_out=out))
                    break
                self.block1 = saved
                # up to the exclusion or the alarm; an alarm's first piece
                j = i + cut if cut > 0 else min(m, i + piece)
            parts.append(self._process_one(_slice_block(block, i, j), _slice_epochs(flags, i, j)))
            i = j
        return _concat_nav(parts)

    def _piece_epochs(self, block: EpochBlock) -> int:
        """Epochs per piece while solution separation or an unisolated fault needs the
        filter between blocks (0: no fault management with a filter)."""
        if self.mode != "ekf" or self.block1 is None or len(block) == 0:
            return 0
        dt = float(median(block.dt))
        return max(1, int(round(self.cfg.snapshot_s / dt))) if dt > 0 else 0

    def _awaiting_separation(self) -> bool:
        b = self.block1
        return b is not None and any(fm.pending and fm.n_active == 4 for fm in (b.fm_g, b.fm_a))

    def _first_boundary(self, block: EpochBlock, flags):
        """Where the block must be cut for the filter to follow Block 1's decisions, from a
        run of Block 1 on it (which advances its state: the caller restores it when the
        index is not None): the first exclusion after the first epoch (the filter's bias
        shift and noise figures change there), the first epoch of an alarm only solution
        separation can isolate (pending while a manager has 4 active sensors) or of the
        fail-safe floor (an exclusion refused); None if there is none. Returns (index,
        Block 1's output)."""
        b = self.block1
        n_before = b.fm_g.n_active, b.fm_a.n_active
        if flags is not None:
            out = b.process_epochs(flags)
        else:
            gyro, accel = self._calibrated(block)
            out = b.process(gyro, accel, block.t)
        cuts = [ev.epoch for ev in out.gyro.events + out.accel.events if ev.epoch > 0]
        for fb, n0, fm in ((out.gyro, n_before[0], b.fm_g), (out.accel, n_before[1], b.fm_a)):
            floor = (fb.alarm & 256) != 0  # fdi.ALARM_FLOOR: an exclusion refused
            if n0 != 4 and fm.n_active != 4:
                idx = np.flatnonzero(floor)  # with 5 or more the kernel isolates by itself
            else:
                idx = np.flatnonzero(((fb.alarm & 4) != 0) | floor)
            if idx.size:
                cuts.append(int(idx[0]))
        return (min(cuts) if cuts else None), out

    def _process_one(self, block: EpochBlock, flags=None, block1_out=None) -> NavBlock:
        """One block through Block 1 and Block 2, solution separation after it
        (``block1_out``: Block 1's output for this block when it has already run)."""
        if flags is None:
            gyro, accel = self._calibrated(block)
        else:
            gyro, accel = block.gyro, block.accel
        w_i, f_i, fdi, events, masked = self._block1(block, gyro, accel, flags, block1_out)
        dth, dv = body_increments(w_i, f_i, self.mount, np.ascontiguousarray(block.dt, dtype=float))
        h_baro = self._baro_altitude(block)
        extra: dict[str, np.ndarray] = {}
        if self.mode == "strapdown":
            nav = self.sd.run(block.dt, dth, dv, baro_alt=h_baro)
        else:
            separation = self._separating() and len(block) > 0
            if separation:
                self._snapshot(float(block.t[0] - block.dt[0]))
            # Block 1's exclusions hold from their epoch on (blocks are cut there): the
            # filter's bias states and noise figures follow before it integrates them
            self._reconfigure(events)
            events = []
            first = self.imu_noise is None and not self._noise_epochs
            if first and len(block) >= self.cfg.imu_noise_min_epochs:
                self._noise_from_data(dth, dv, block.dt)  # the first block: from its start
            aids = self._filter_aids(block, h_baro)
            res = self.ekf.process(block.dt, dth, dv, aids)
            if self.imu_noise is None:
                self._collect_noise_epochs(dth, dv, block.dt)
            if separation:
                self._window.append((block.t, np.asarray(block.dt, dtype=float), *masked(), aids))
                end = self._t_end = float(block.t[-1])
                if self._window_end and end < self._window_end[-1]:
                    self._window_sorted = False
                self._window_end.append(end)
            nav = res.nav
            sig = res.sigma
            for j, name in enumerate(("sigma_n", "sigma_e", "sigma_d", "sigma_vn", "sigma_ve", "sigma_vd")):
                extra[name] = sig[:, j]
            deg = np.degrees(sig[:, 6:9])
            for j, name in enumerate(("sigma_roll", "sigma_pitch", "sigma_heading")):
                extra[name] = deg[:, j]
            extra["aid_status"] = res.aid_status
        self._reconfigure(events)
        self._separate()
        if self.block1 is not None:
            fdi = fdi | self._unisolated_bits(block, w_i, f_i)
        if h_baro is not None:
            extra["alt_baro"] = h_baro
        extra["fdi"] = fdi
        return NavBlock(block.t, nav, extra)

    def process_packets(self, imu, aux: dict[str, np.ndarray] | None = None) -> NavBlock:
        """Raw IMU samples from the sensor bus → navigation epochs.

        Decimation, averaging and calibration run in :class:`redins.nav.preprocess.Preprocessor`,
        then the epochs go through :meth:`process`.

        Parameters
        ----------
        imu : redins.io.bus.ImuPackets
            Decoded IMU packets (ADC counts, temperatures, status words, sample counter).
        aux : dict of str to ndarray, optional
            Aiding columns already placed on the epochs these samples produce.

        Returns
        -------
        NavBlock
            The navigation epochs completed by these samples (possibly none).
        """
        if self.pre is None:
            self.pre = Preprocessor(_n_avg(self.preset, self.cfg), self.preset.params("gyro"),
                                    self.preset.params("accel"), self.h_gyro_nominal, self.h_accel_nominal,
                                    calibration=self.cfg.calibration)
            self.h_gyro, self.h_accel = self.pre.h_gyro, self.pre.h_accel
        ep = self.pre.push_packets(imu)
        blk = ep.epoch_block()
        if aux:
            blk.aux.update(aux)
        return self.process(blk, flags=ep)


def epoch_sigma(params, dt: float, n_avg: int) -> float:
    """1σ of one sensor's epoch mean (u): white noise over the epoch ``dt`` (s) plus the
    quantisation of the ``n_avg`` samples averaged (LSB²/12 each).

    Parameters
    ----------
    params : SensorParams
        The sensor's error figures (``white_density`` u/√Hz, ``lsb`` u).
    dt : float
        Epoch length, s.
    n_avg : int
        ADC samples averaged per epoch.

    Returns
    -------
    float
        1σ of one epoch mean, u (rad/s for gyros, m/s² for accelerometers).
    """
    white2 = params.white_density**2 / dt
    q2 = params.lsb**2 / (12.0 * max(1, n_avg))
    return math.sqrt(white2 + q2)


_GNSS_SLOTS = np.zeros(N_SC, dtype=bool)  # the noise slots (layout.SC_LAYOUT order) of the GNSS aids
for _a, _n in SC_LAYOUT:
    if _a.startswith("gnss"):
        _GNSS_SLOTS[_SCO[_a]:_SCO[_a] + _n] = True


def second_pass_noise(mean, median, ratio: float) -> tuple[tuple[float, ...], tuple[bool, ...]]:
    """The second pass's noise start from a first pass's two estimates of each slot.

    The mean estimate (covariance matching of ν²) reads an error of the state that lasts
    for many fixes — a car's position after a GNSS outage, corrected slowly when R is large
    — as measurement noise, and the larger R keeps it from being corrected; the median of
    ν² is not moved by such a minority of fixes. Where the mean estimate exceeds the
    median-matched one by more than ``ratio`` the second pass applies (and keeps adapting)
    the median-matched estimate; elsewhere the mean, as in the first pass. Only the GNSS
    position and velocity axes are chosen so: on the simulated flights the magnetometer's
    two estimates differ by up to 21× (its innovations are not Gaussian: turns, hard
    iron), and what the median does there has not been measured.

    Parameters
    ----------
    mean, median : array_like, shape (9,)
        The scales of R (``layout.SC_LAYOUT`` order) at the end of the first pass
        (:meth:`NavChain.noise_estimate`).
    ratio : float
        ``ChainConfig.adapt_median_ratio`` (> 1).

    Returns
    -------
    tuple
        (``adapt_start``: 9 starting scales, ``adapt_median``: 9 flags).
    """
    mean = np.asarray(mean, dtype=float)
    median = np.asarray(median, dtype=float)
    use = (mean > ratio * median) & _GNSS_SLOTS
    return tuple(float(v) for v in np.where(use, median, mean)), tuple(bool(u) for u in use)


def _slice_block(block: EpochBlock, i: int, j: int) -> EpochBlock:
    """Epochs i..j−1 of a block (views)."""
    return EpochBlock(block.t[i:j], block.dt[i:j], block.gyro[i:j], block.accel[i:j],
                      {k: v[i:j] for k, v in block.aux.items()})


def _slice_epochs(ep, i: int, j: int):
    """Epochs i..j−1 of the preprocessor's Epochs (None stays None)."""
    if ep is None:
        return None
    return dataclasses.replace(ep, **{f.name: getattr(ep, f.name)[i:j] for f in dataclasses.fields(ep)})


def _concat_nav(parts: list[NavBlock]) -> NavBlock:
    """One NavBlock from consecutive ones (the same extra columns in each)."""
    if len(parts) == 1:
        return parts[0]
    keys = list(dict.fromkeys(k for p in parts for k in p.extra))  # alt_baro starts late
    def col(p, k):
        v = p.extra.get(k)
        return v if v is not None else np.full(len(p.t), np.nan)
    return NavBlock(np.concatenate([p.t for p in parts]), np.concatenate([p.nav for p in parts]),
                    {k: np.concatenate([col(p, k) for p in parts]) for k in keys})


def ekf_aids() -> tuple[str, ...]:
    """The aids of the aided filter.

    Returns
    -------
    tuple of str
        The aid names the aided filter knows (``redins.nav.ekf.AIDS``).
    """
    return AIDS


def _n_avg(preset, cfg) -> int:
    """ADC samples per navigation epoch: the preset's ADC rate over the epoch rate."""
    return max(1, int(round(preset.params("gyro").adc_rate_hz / cfg.epoch_rate_hz)))


def initial_from_degrees(t, lat_deg, lon_deg, alt, vel, roll_deg, pitch_deg, heading_deg) -> InitialState:
    """InitialState from the degree-valued sidecar fields.

    Parameters
    ----------
    t : float
        Time of the initial state, s.
    lat_deg, lon_deg : float
        Geodetic latitude and longitude, deg (WGS84).
    alt : float
        Height above the ellipsoid, m.
    vel : array_like, shape (3,)
        Velocity in NED, m/s.
    roll_deg, pitch_deg, heading_deg : float
        Euler angles body FRD → NED, deg.

    Returns
    -------
    InitialState
        The state in rad, m, m/s and q_b→n (scalar first).
    """

    q = euler_to_quat(math.radians(roll_deg), math.radians(pitch_deg), math.radians(heading_deg))
    return InitialState(float(t), math.radians(lat_deg), math.radians(lon_deg), float(alt),
                        np.asarray(vel, dtype=float), np.asarray(q))
