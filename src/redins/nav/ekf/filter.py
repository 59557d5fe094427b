"""The filter's Python side: :class:`NavFilter` (set-up, the block interface, fault
management hooks) and its result types. The per-epoch work is the numba kernel
:func:`redins.nav.ekf.kernel._run`."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from redins.core.chi2 import chi2

from redins.core import earth
from redins.core.rotations import quat_to_dcm_into
from redins.nav.ekf.config import AIDS, EKFConfig
from redins.nav.ekf.core import _sigmas
from redins.nav.ekf.kernel import MODULES, _run
from redins.nav.ekf.layout import (
    offsets,
    pack,
    _SCO,
    A_GLI,
    A_GLS,
    A_LGV,
    A_LVA,
    A_RJ0,
    A_SC,
    A_SCF,
    A_SCM,
    A_SCN,
    A_SCV,
    A_TIME,
    C_REJ,
    C_RST,
    C_UPD,
    IA,
    IBA,
    IBB,
    IBG,
    IDD,
    IGP,
    IHI,
    IR,
    IV,
    IW,
    K_ADA,
    K_ADAPT,
    K_ADFL,
    K_ADMED,
    K_ARW,
    K_BARO,
    K_DD_SIG,
    K_DD_TAU,
    K_FIXCHK,
    K_GATE1,
    K_GATE2,
    K_GATE3,
    K_GP_SIG,
    K_GP_TAU,
    K_GP_W,
    K_GV_GM,
    K_GV_TAU,
    K_GVLAT,
    K_GV_W,
    K_LVLDEV,
    K_LVLINT,
    K_LVLRATE,
    K_LVLSIG,
    K_MAG,
    K_MAGINT,
    K_MAGSC,
    K_MAXREJ,
    K_QBA,
    K_QBB,
    K_QBG,
    K_QDD,
    K_QHI,
    K_QW,
    K_REJT,
    K_VRST,
    K_TAS,
    K_TASMIN,
    K_TCOV,
    K_USE,
    K_VRW,
    N_ACC,
    N_AIDS,
    N_BIAS,
    N_CNT,
    N_PAR,
    N_SC,
    N_SIG,
    N_SIG_NAV,
    NX,
    S_BARO,
    S_GP,
    S_GV,
    S_MAG,
    S_TAS,
    SC_LAYOUT,
)
from redins.nav.strapdown import NAV_LEN, initial_state
from redins.core.magfield import field_ned

__all__ = ["FilterBlock", "FilterState", "NavFilter", "att_sigma_to_phi_cov"]

NT_PER_T = 1e9  # the kernel keeps the magnetic field in nT
T_PER_NT = 1e-9

@dataclass
class FilterBlock:
    """Output of :meth:`NavFilter.process` for m epochs (SI units).

    nav (m,10) [lat rad, lon rad, alt m, vn, ve, vd m/s, qw, qx, qy, qz] after feedback;
    sigma (m,9) 1σ [n, e, d m, vn, ve, vd m/s, roll, pitch, heading rad]; bias (m,6)
    fused gyro (rad/s) then accelerometer (m/s²) bias estimates, body; bias_sigma (m,6);
    nis (m, N_AIDS) normalised innovation squared per aid (columns :data:`AIDS`; NaN where
    that aid had no update this epoch; gated samples included); n_updates, n_rejects
    (N_AIDS,) counts in this block; aid_status (m,) int bits (bit i: aid ``AIDS[i]``
    rejected without a break for longer than ``reject_alarm_s``); n_resets (N_AIDS,)
    widenings after a run of rejects in this block; at_rest (m,) bool: the rest detector's
    decision of the last complete window (only with ``zupt`` or ``zaru`` enabled).
    """

    nav: np.ndarray
    sigma: np.ndarray
    bias: np.ndarray
    bias_sigma: np.ndarray
    nis: np.ndarray
    n_updates: np.ndarray
    n_rejects: np.ndarray
    aids: tuple[str, ...] = AIDS
    aid_status: np.ndarray | None = None
    n_resets: np.ndarray | None = None
    at_rest: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.nav.shape[0])


@dataclass
class FilterState:
    """Snapshot of the filter (copies). nav (10,) as in :class:`FilterBlock`; est (25,)
    running estimates of the bias-type states (indices as :data:`STATE_NAMES`, entries
    0-8 zero); P (25,25) error covariance; t s."""

    t: float
    nav: np.ndarray
    est: np.ndarray
    P: np.ndarray

    @property
    def gyro_bias(self) -> np.ndarray:
        return self.est[IBG:IBG + 3]

    @property
    def accel_bias(self) -> np.ndarray:
        return self.est[IBA:IBA + 3]

    @property
    def baro_bias(self) -> float:
        return float(self.est[IBB])

    @property
    def hard_iron_t(self) -> np.ndarray:
        """Magnetometer hard iron, tesla, body."""
        return self.est[IHI:IHI + 3] * T_PER_NT

    @property
    def declination_error(self) -> float:
        return float(self.est[IDD])

    @property
    def wind(self) -> np.ndarray:
        return self.est[IW:IW + 2]

    @property
    def gnss_error(self) -> np.ndarray:
        return self.est[IGP:IGP + 3]


def att_sigma_to_phi_cov(q, sigma_rph) -> np.ndarray:
    """Covariance of φ (NED, rad²) from independent roll/pitch/heading 1σ (rad) at q_b→n."""
    w, x, y, z = (float(v) for v in q)
    th = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    psi = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    ct, st, cp, sp = math.cos(th), math.sin(th), math.cos(psi), math.sin(psi)
    a = np.array([[cp * ct, -sp, 0.0], [sp * ct, cp, 0.0], [-st, 0.0, 1.0]])
    return a @ np.diag(np.asarray(sigma_rph, dtype=float) ** 2) @ a.T


class NavFilter:
    """The aided navigation filter, stepped block by block by the chain.

    ``init``: :class:`redins.nav.chain.InitialState` (rad, m, m/s, q_b→n) at the first
    epoch; ``config``: :class:`EKFConfig`; ``att_sigma`` (3,) rad overrides
    ``config.init_att_sigma`` (roll, pitch, heading 1σ from the alignment).
    """

    def __init__(self, init, config: EKFConfig | None = None, *, att_sigma=None):
        self.cfg = cfg = config or EKFConfig()
        self.model = earth.model_id(cfg.earth)
        self.coning = bool(cfg.coning)
        self.x = initial_state(init.lat, init.lon, init.alt, np.asarray(init.vel, float),
                               np.asarray(init.q, float))
        self.prev = np.zeros(6)
        self.est = np.zeros(NX)
        self.acc = np.zeros(N_ACC)
        self.acc[A_TIME] = float(init.t)
        # the previous GNSS velocity fix, whose spacing Δt sets the white equivalent
        # σ_gm²·max(1, 2τ/Δt) of the receiver's correlated velocity error. Where that noise
        # is estimated the adapted scale is learnt on (in a second pass: starts at) the
        # regular fixes' nominal; the first fix must meet the same one, so the filter's start
        # stands for the fix before it (with none, −inf: Δt = ∞ gave it a nominal 54× smaller
        # at 5 Hz and NaveGo's first velocity fix a σ of 8 mm/s against its 51; docs/ekf.md)
        self.acc[A_LGV] = float(init.t) if "gnss_vel" in cfg.adapt_noise else -np.inf
        self.acc[A_LVA] = np.nan
        self.acc[A_SC:A_SC + N_SC] = 1.0
        sizes = dict(SC_LAYOUT)
        for a in cfg.adapt_noise:
            if a in _SCO:  # aids with a noise figure to adapt
                i0 = A_SC + _SCO[a]
                if cfg.adapt_start is None:
                    self.acc[i0:i0 + sizes[a]] = cfg.adapt_prior
                else:  # a converged start: the estimate of an earlier pass, weight 1/adapt_weight
                    self.acc[i0:i0 + sizes[a]] = cfg.adapt_start[_SCO[a]:_SCO[a] + sizes[a]]
                    self.acc[A_SCN + _SCO[a]:A_SCN + _SCO[a] + sizes[a]] = 1.0 / cfg.adapt_weight
        self.acc[A_SCM:A_SCM + N_SC] = self.acc[A_SC:A_SC + N_SC]  # the median-matched scales start alike
        self.acc[A_SCF:A_SCF + 6] = 1.0  # per-fix accuracies: the receiver's claim first (core._adapt_fix)
        self.acc[A_GLS:A_GLS + 2] = np.nan
        self.acc[A_GLI:A_GLI + 2] = np.nan
        # the velocity's per-sample variance (core._adapt_white): from the prior in every pass
        self.acc[A_SCV:A_SCV + 3] = cfg.adapt_prior if "gnss_vel" in cfg.adapt_noise else 1.0
        self.acc[A_RJ0:A_RJ0 + N_AIDS] = np.nan
        self.cnt = np.zeros(N_CNT, dtype=np.int64)
        self.par = self._params()
        # the (state, par) arrays of the aid modules that own theirs (kernel.MODULES)
        self.aux = tuple((np.zeros(offsets(m.STATE_LAYOUT)[1]), pack(m.PAR_LAYOUT, cfg)) for m in MODULES)
        self.P = self._initial_covariance(cfg.init_att_sigma if att_sigma is None else att_sigma)
        self.sig = np.zeros(N_SIG)
        self._update_sig()
        self._bn = np.zeros(3)
        self._bn_pos: tuple[float, float, float, float] | None = None

    # ---- setup ------------------------------------------------------------------------

    def _params(self) -> np.ndarray:
        cfg = self.cfg
        p = np.zeros(N_PAR)
        p[K_TCOV] = 1.0 / cfg.cov_rate_hz
        p[K_ARW:K_ARW + 3] = cfg.gyro_arw
        p[K_VRW:K_VRW + 3] = cfg.accel_vrw
        qg, qa = cfg.bias_rw_psd()
        p[K_QBG:K_QBG + 3] = qg
        p[K_QBA:K_QBA + 3] = qa
        p[K_QBB] = cfg.baro_bias_rw**2
        p[K_QHI] = (cfg.hard_iron_rw * NT_PER_T) ** 2
        p[K_QDD] = cfg.declination_rw**2
        p[K_DD_TAU] = cfg.declination_tau
        p[K_DD_SIG] = cfg.declination_sigma0
        p[K_QW] = cfg.wind_rw**2
        gm = np.asarray(cfg.gnss_pos_gm_sigma, float)
        p[K_GP_TAU] = cfg.gnss_pos_gm_tau if np.any(gm > 0) else 0.0
        p[K_GP_SIG:K_GP_SIG + 3] = gm if cfg.gnss_pos_gm_tau > 0 else 0.0
        p[K_GP_W:K_GP_W + 3] = cfg.gnss_pos_white
        p[K_GV_W:K_GV_W + 3] = cfg.gnss_vel_white
        p[K_GV_GM:K_GV_GM + 3] = cfg.gnss_vel_gm_sigma
        p[K_GV_TAU] = cfg.gnss_vel_gm_tau
        p[K_GVLAT] = cfg.gnss_vel_latency
        p[K_BARO] = cfg.baro_sigma
        p[K_MAG] = cfg.mag_sigma * NT_PER_T
        p[K_MAGSC] = cfg.mag_unit * NT_PER_T
        p[K_MAGINT] = cfg.mag_interval
        p[K_TAS] = cfg.airspeed_sigma
        p[K_TASMIN] = cfg.airspeed_min
        p[K_GATE3] = np.inf if cfg.gate_prob >= 1.0 else float(chi2.ppf(cfg.gate_prob, 3))
        p[K_GATE1] = np.inf if cfg.gate_prob >= 1.0 else float(chi2.ppf(cfg.gate_prob, 1))
        p[K_GATE2] = np.inf if cfg.gate_prob >= 1.0 else float(chi2.ppf(cfg.gate_prob, 2))
        p[K_MAXREJ] = cfg.max_rejects
        p[K_ADA] = cfg.adapt_weight
        p[K_ADFL] = cfg.adapt_floor
        p[K_REJT] = cfg.reject_alarm_s
        p[K_VRST] = 1.0 if cfg.velocity_reset else 0.0
        p[K_FIXCHK] = 1.0 if cfg.check_fix_accuracy else 0.0
        if cfg.adapt_median is not None:
            p[K_ADMED:K_ADMED + N_SC] = np.asarray(cfg.adapt_median, dtype=float)
        p[K_LVLINT] = cfg.level_interval
        p[K_LVLSIG] = cfg.level_sigma
        p[K_LVLDEV] = cfg.level_max_dev
        p[K_LVLRATE] = cfg.level_max_rate
        for i, a in enumerate(AIDS):
            p[K_USE + i] = 1.0 if a in cfg.aids else 0.0
            p[K_ADAPT + i] = 1.0 if a in cfg.adapt_noise else 0.0
        return p

    def _initial_covariance(self, att_sigma) -> np.ndarray:
        cfg = self.cfg
        P = np.zeros((NX, NX))
        P[IR:IR + 3, IR:IR + 3] = np.diag(np.asarray(cfg.init_pos_sigma, float) ** 2)
        P[IV:IV + 3, IV:IV + 3] = np.diag(np.asarray(cfg.init_vel_sigma, float) ** 2)
        P[IA:IA + 3, IA:IA + 3] = att_sigma_to_phi_cov(self.x[6:10], att_sigma)
        P[IBG:IBG + 3, IBG:IBG + 3] = np.diag(np.asarray(cfg.gyro_bias_sigma0, float) ** 2)
        P[IBA:IBA + 3, IBA:IBA + 3] = np.diag(np.asarray(cfg.accel_bias_sigma0, float) ** 2)
        P[IBB, IBB] = cfg.baro_bias_sigma0**2
        P[IHI:IHI + 3, IHI:IHI + 3] = np.eye(3) * (cfg.hard_iron_sigma0 * NT_PER_T) ** 2
        P[IDD, IDD] = cfg.declination_sigma0**2
        P[IW:IW + 2, IW:IW + 2] = np.eye(2) * cfg.wind_sigma0**2
        P[IGP:IGP + 3, IGP:IGP + 3] = np.diag(self.par[K_GP_SIG:K_GP_SIG + 3] ** 2)
        return P

    def _update_sig(self) -> None:
        _sigmas(self.P, self.x, self.sig, np.empty((3, 3)))

    def _field(self) -> np.ndarray:
        """Reference field in NED, nT, at the current position (WMM, re-evaluated when the
        track moved more than ``wmm_spacing_m``)."""
        cfg = self.cfg
        if cfg.mag_field_ned is not None:
            return np.asarray(cfg.mag_field_ned, float) * NT_PER_T
        lat, lon, alt = float(self.x[0]), float(self.x[1]), float(self.x[2])
        year = cfg.decimal_year + self.acc[A_TIME] / (365.25 * 86400.0)
        if self._bn_pos is not None:
            la0, lo0, al0, yr0 = self._bn_pos
            rm, rn = earth.radii(la0, self.model)
            d2 = ((lat - la0) * rm) ** 2 + ((lon - lo0) * rn * math.cos(la0)) ** 2 + (alt - al0) ** 2
            if d2 < cfg.wmm_spacing_m**2 and abs(year - yr0) < 0.01:
                return self._bn

        self._bn = np.asarray(field_ned(math.degrees(lat), math.degrees(lon), alt, year,
                                        allow_outside_lifespan=True), float) * NT_PER_T
        self._bn_pos = (lat, lon, alt, year)
        return self._bn

    # ---- the block interface -------------------------------------------------------------

    def process(self, dt, dtheta, dv, aids: dict[str, np.ndarray] | None = None) -> FilterBlock:
        """Filter one block of m epochs.

        dt (m,) s; dtheta (m,3) rad and dv (m,3) m/s: fused body-frame (FRD) increments of
        each epoch, NOT bias-corrected (the filter subtracts its estimates). ``aids``:
        per-epoch arrays, NaN where there is no sample: ``baro_alt`` (m,) m ellipsoidal;
        ``mag`` (m,3) body FRD in units of ``config.mag_unit`` (µT by default);
        ``gnss_pos`` (m,3) lat rad, lon rad, alt m (ellipsoidal); ``gnss_vel`` (m,3) NED
        m/s; ``airspeed`` (m,) m/s true airspeed; ``gnss_acc`` (m,3) the receiver's 1σ
        per fix: horizontal and vertical position (m), speed (m/s) — where finite it is the
        R of that fix. Missing keys = no such aid.
        """
        aids = aids or {}
        dt = np.ascontiguousarray(dt, dtype=float).reshape(-1)
        m = dt.shape[0]
        dth = np.ascontiguousarray(dtheta, dtype=float).reshape(m, 3)
        dvv = np.ascontiguousarray(dv, dtype=float).reshape(m, 3)

        def col(name, width):
            a = aids.get(name)
            if a is None:
                return np.full((m, width), np.nan) if width > 1 else np.full(m, np.nan)
            a = np.ascontiguousarray(a, dtype=float)
            return a.reshape(m, width) if width > 1 else a.reshape(m)

        baro = col("baro_alt", 1)
        mag = col("mag", 3)
        gpos = col("gnss_pos", 3)
        gvel = col("gnss_vel", 3)
        tas = col("airspeed", 1)
        gacc = col("gnss_acc", 3)
        bn = np.zeros(3)
        if "mag" in self.cfg.aids:
            # always (cached, cheap): a magnetometer average pending from an earlier block
            # may be applied in a block that has no sample of its own
            bn = self._field()
        # C order whatever m: a (1, k) array is both C and F contiguous and numba would type
        # a one-epoch block (the real-time server's) differently from a longer one, compiling
        # the kernel a second time mid-stream
        nav = np.empty((m, NAV_LEN))
        sig = np.empty((m, N_SIG_NAV))
        bias = np.empty((m, N_BIAS))
        bsig = np.empty((m, N_BIAS))
        nis = np.empty((m, N_AIDS))
        stat = np.empty(m, dtype=np.int64)
        rest = np.empty(m)
        c0 = self.cnt.copy()
        _run((self.x, self.prev, self.est, self.P, self.acc, self.cnt, self.sig, self.aux), self.par, bn,
             self.model, self.coning, (dt, dth, dvv, baro, mag, gpos, gvel, tas, gacc),
             (nav, sig, bias, bsig, nis, stat, rest))
        d = self.cnt - c0
        return FilterBlock(nav, sig, bias, bsig, nis, d[C_UPD:C_UPD + N_AIDS].copy(),
                           d[C_REJ:C_REJ + N_AIDS].copy(), aid_status=stat,
                           n_resets=d[C_RST:C_RST + N_AIDS].copy(), at_rest=rest > 0.5)

    # ---- fault management and solution separation ----------------------------------

    def shift_bias(self, gyro_delta, accel_delta, extra_var=0.0) -> None:
        """Shift the fused bias estimates when the fused output's bias changes (a sensor
        excluded or re-admitted): b̂ += delta (gyro rad/s, accel m/s², body), and add
        ``extra_var`` to their covariance: a scalar (× I6), (6,) diagonal or (6,6), units
        (rad/s)² for the first three, (m/s²)² for the last three."""
        self.est[IBG:IBG + 3] += np.asarray(gyro_delta, float).reshape(3)
        self.est[IBA:IBA + 3] += np.asarray(accel_delta, float).reshape(3)
        ev = np.asarray(extra_var, float)
        blk = self.P[IBG:IBA + 3, IBG:IBA + 3]
        if ev.ndim == 0:
            blk += np.eye(6) * float(ev)
        elif ev.shape == (6,):
            blk += np.diag(ev)
        elif ev.shape == (6, 6):
            blk += 0.5 * (ev + ev.T)
        else:
            raise ValueError(f"extra_var must be a scalar, (6,) or (6,6), got shape {ev.shape}")
        self.P[IBG:IBA + 3, IBG:IBA + 3] = blk
        self._update_sig()

    def set_imu_noise(self, gyro_arw=None, accel_vrw=None, gyro_bias_psd=None, accel_bias_psd=None) -> None:
        """Change the error figures of the fused output, e.g. after a sensor exclusion
        changed the noise factors: white-noise densities (rad/√s, m/s/√s) and bias
        random-walk PSDs ((rad/s)²/s, (m/s²)²/s; :meth:`EKFConfig.bias_rw_psd`), each (3,)
        body axes or a scalar; None keeps a figure."""
        for val, slot in ((gyro_arw, K_ARW), (accel_vrw, K_VRW), (gyro_bias_psd, K_QBG), (accel_bias_psd, K_QBA)):
            if val is not None:
                self.par[slot:slot + 3] = np.broadcast_to(np.asarray(val, float), (3,))

    def imu_noise(self) -> dict[str, np.ndarray]:
        """The fused output's error figures in force (see :meth:`set_imu_noise`)."""
        return {"gyro_arw": self.par[K_ARW:K_ARW + 3].copy(), "accel_vrw": self.par[K_VRW:K_VRW + 3].copy(),
                "gyro_bias_psd": self.par[K_QBG:K_QBG + 3].copy(),
                "accel_bias_psd": self.par[K_QBA:K_QBA + 3].copy()}

    def widen(self, att_var=None, gyro_bias_var=None, accel_bias_var=None) -> None:
        """Add (3,3) covariances (body axes) to the attitude error (rad²), the fused gyro
        bias (rad/s)² and the fused accelerometer bias (m/s²)²: what an unisolated fault
        may have put into the solution (docs/fusion-fdi.md §4.7)."""
        c_bn = np.empty((3, 3))
        q = self.x[6:10]
        quat_to_dcm_into(q[0], q[1], q[2], q[3], c_bn)  # body → NED: the attitude error is in NED
        for val, i0 in ((att_var, IA), (gyro_bias_var, IBG), (accel_bias_var, IBA)):
            if val is not None:
                v = np.asarray(val, float).reshape(3, 3)
                v = 0.5 * (v + v.T)
                if i0 == IA:
                    v = c_bn @ v @ c_bn.T
                self.P[i0:i0 + 3, i0:i0 + 3] += v
        self._update_sig()

    def state(self) -> FilterState:
        """Copy of the current navigation state, estimates and covariance."""
        return FilterState(float(self.acc[A_TIME]), self.x[:NAV_LEN].copy(), self.est.copy(),
                           self.P.copy())

    def covariance(self) -> np.ndarray:
        """Copy of the error covariance (25,25), order :data:`STATE_NAMES`."""
        return self.P.copy()

    def bias_estimate(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(gyro bias (3,) rad/s, its 3×3 covariance, accel bias (3,) m/s², its 3×3
        covariance) of the fused output, body axes — for solution separation."""
        return (self.est[IBG:IBG + 3].copy(), self.P[IBG:IBG + 3, IBG:IBG + 3].copy(),
                self.est[IBA:IBA + 3].copy(), self.P[IBA:IBA + 3, IBA:IBA + 3].copy())

    @property
    def t(self) -> float:
        """Time of the last processed epoch, s."""
        return float(self.acc[A_TIME])

    @property
    def resets(self) -> dict[str, int]:
        """Totals since the start: aid → widenings after a run of rejects."""
        return {a: int(self.cnt[C_RST + i]) for i, a in enumerate(AIDS)}

    def noise_scales(self, median: bool = False) -> np.ndarray:
        """(9,) the current scales of the adapted aids' R (``layout.SC_LAYOUT`` order; 1 for
        an aid not adapted): what ``EKFConfig.adapt_start`` takes. ``median``: the
        median-matched estimates kept alongside (``core._adapt_median``) instead of the
        scales applied."""
        return self.acc[(A_SCM if median else A_SC):(A_SCM if median else A_SC) + N_SC].copy()

    def fix_scales(self) -> dict[str, np.ndarray]:
        """The factors (3,) N/E/D on the GNSS fixes' own 1σ in use (``gnss_acc``; √max(1, s)
        of :func:`~redins.nav.ekf.core._adapt_fix`): 1 where the receiver's accuracy is
        taken as it is (the aid's noise given, or the innovations consistent with it), more
        where the innovations say it is optimistic. Keys ``gnss_pos``, ``gnss_vel``."""
        s = np.sqrt(np.maximum(1.0, self.acc[A_SCF:A_SCF + 6]))
        return {"gnss_pos": s[:3].copy(), "gnss_vel": s[3:].copy()}

    def noise_sigma(self) -> dict[str, np.ndarray]:
        """The white measurement noise 1σ in use per aid (current adapted value where
        adapted): gnss_pos (3,) m NED, gnss_vel (3,) m/s (white part; the correlated
        part's equivalent is added per sample), baro (1,) m, mag (1,) T per axis,
        airspeed (1,) m/s. Per-fix accuracies, where given, replace the GNSS figures."""
        p, sc = self.par, self.acc[A_SC:A_SC + N_SC]
        return {"gnss_pos": p[K_GP_W:K_GP_W + 3] * np.sqrt(sc[S_GP:S_GP + 3]),
                "gnss_vel": np.sqrt((p[K_GV_W:K_GV_W + 3] ** 2 + p[K_GV_GM:K_GV_GM + 3] ** 2
                                     * max(1.0, 2.0 * p[K_GV_TAU] / p[K_TCOV])) * sc[S_GV:S_GV + 3]),
                "baro": np.array([p[K_BARO] * math.sqrt(sc[S_BARO])]),
                "mag": np.array([p[K_MAG] * T_PER_NT * math.sqrt(sc[S_MAG])]),
                "airspeed": np.array([p[K_TAS] * math.sqrt(sc[S_TAS])])}

    @property
    def counts(self) -> dict[str, tuple[int, int]]:
        """Totals since the start: aid → (updates, rejects)."""
        return {a: (int(self.cnt[C_UPD + i]), int(self.cnt[C_REJ + i])) for i, a in enumerate(AIDS)}
