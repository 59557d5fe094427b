"""Linear covariance analysis of the navigation chain and the error budget.

Along a campaign's truth trajectory this propagates the covariance of the chain's *actual*
estimation error: the chain's own filter (its :class:`~redins.nav.ekf.EKFConfig`, its
initial covariance, its covariance recursion ``ekf._propagate`` evaluated along the truth,
its gains, its update schedule and the campaign's GNSS outages) run against an augmented
**truth model** holding the error sources the simulator draws (``docs/covariance.md``).

Augmented state X (closed loop, linearised about the truth)::

    X = [ e (9): navigation error δr, δv, φ (estimate − truth, the filter's signs)
          b̂ (16): the filter's running estimates of its bias-type states 9..24
          s (n_s): truth-model sources of one source group ]

Between filter epochs the navigation error follows the filter's own transition Φ (the
same 15×15 core, evaluated on the truth) driven by the *true* fused sensor error minus
the filter's bias estimate; the sources follow their own dynamics (constants,
Gauss-Markov, random walks). A scalar update of the filter with gain k (from the filter's
covariance) and the *true* measurement row h_t maps X ← X + k_X (h_tᵀX + v) with
k_X = (−k_nav, +k_bias, 0): the feedback of the closed-loop filter. The covariance Π of X
is propagated with the Joseph-like form Π ← (I + k_X h_tᵀ) Π (I + k_X h_tᵀ)ᵀ + r_t k_X k_Xᵀ.

Superposition: Π is linear in the sources' initial covariances, their driving noise and
the measurement noise, and the gains do not depend on them; so running the recursion with
one source group at a time gives that group's share, and the shares add up to the total
(checked against one pass with every source at once in ``tests/test_covariance.py``).

Everything per filter epoch is one numba kernel (``covariance_kernels._run``) over plain arrays; all
groups of one configuration are propagated in the same pass, the filter's covariance once.
Units: SI (m, m/s, rad, rad/s, m/s², Pa for the barometer's pressure errors, nT for the
magnetometer).
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from redins.core.magfield import declination_inclination, field_ned
from redins.core.rotations import dcm_to_euler, quat_to_dcm_array
from redins.evaluation import campaign as cp
from redins.nav import ekf as _ekf
from redins.nav.align import static_alignment
from redins.nav.chain import AID_COLUMNS, EpochBlock
from redins.evaluation.covariance_kernels import (
    K_ACCEL,
    K_AID,
    K_GYRO,
    N_ROLE,
    NY,
    NYB,
    R_BB,
    R_BW,
    R_GP,
    R_GV,
    R_HI,
    R_SI,
    T_CONST,
    T_GM,
    T_RW,
    _run,
)
from redins.sim.modules import _perp_basis
from redins.sim.run import Simulator
from redins.sim.trajectory import TrajectoryGenerator

__all__ = ["SourceGroup", "TruthModel", "Trajectory", "CovResult", "build_trajectory", "build_truth_model",
           "analyse", "GROUP_ORDER"]

_G0 = 9.80665
# signal indices (columns of Trajectory.sig)
S_ONE, S_W, S_F, S_DTG, S_DTA, S_DTW, S_DTF, S_P2 = 0, 1, 4, 7, 8, 9, 12, 15
# white measurement noises (index into SourceGroup.rw)
W_GP, W_GV, W_BARO, W_MAG = 0, 1, 2, 3

GROUP_ORDER = (
    "gyro turn-on bias", "gyro bias instability", "gyro rate random walk", "gyro white noise",
    "gyro scale factor", "gyro misalignment", "gyro g-sensitivity", "gyro temperature",
    "accel turn-on bias", "accel bias instability", "accel random walk", "accel white noise",
    "accel scale factor", "accel misalignment", "accel temperature",
    "GNSS", "barometer", "magnetometer", "common-mode",
)


# =========================================================================================
# data
# =========================================================================================


@dataclass
class Trajectory:
    """The truth along the filter's covariance epochs (one row per interval of length T).

    t (n,) end time s; T (n,) s; x (n,10) truth navigation state [lat, lon, alt, vn, ve, vd,
    q] at the end; fn (n,3) ∫fⁿ dt m/s; ci (n,9) ∫C_b→n dt s (row-major); sig (n, ns)
    interval means of the signals multiplying the sources (1, ω_b, f_b, ΔT_g, ΔT_a, ΔT_g ω,
    ΔT_a f, per-module p²); gnss (n,) 1 where a GNSS fix arrives at the end; mag (n,) 1
    where a magnetometer update is made; baro (n,) 1 where a barometer update is made;
    kh (n,) dh/dp m/Pa at the truth altitude; pw (n,)
    p(h)/p0 (the weather drift's factor); bb (n,3) the field in body axes at the end, nT;
    hmag (n,12) the magnetometer row's hard- and soft-iron entries averaged over the
    update's interval (:func:`_mag_rows`); bn (3,) the reference field NED nT."""

    t: np.ndarray
    T: np.ndarray
    x: np.ndarray
    fn: np.ndarray
    ci: np.ndarray
    sig: np.ndarray
    gnss: np.ndarray
    mag: np.ndarray
    baro: np.ndarray
    kh: np.ndarray
    pw: np.ndarray
    bb: np.ndarray
    hmag: np.ndarray
    bn: np.ndarray
    t0: float
    x0: np.ndarray
    kh0: float
    c0: np.ndarray  # C_b→n at t0
    sig0: np.ndarray  # signals at rest during the alignment
    align_s: float
    mag_n: int  # magnetometer samples per update
    mag_align_n: int  # samples in the alignment window


@dataclass
class SourceGroup:
    """One source group of the truth model (its states, initial covariance, driving noise).

    kind, sidx, ttype (n_s,) int; dirv (n_s,3) body direction of the fused error per unit
    state and signal; tau (n_s,) s (Gauss-Markov); P0 (n_s,n_s) initial covariance; Qv
    (n_s,n_s) noise shape (GM: stationary covariance, RW: PSD); J0 (9,n_s) initial
    navigation error per unit state (the alignment's); E0 (9,9) initial navigation error
    covariance of this group's white parts; Wg, Wa (3,3) white-noise PSD of the fused gyro
    / accelerometer, body; rw (4,) white measurement variances (GNSS pos / vel per axis in
    rgp, rgv, baro Pa², mag nT² per sample); aid (N_ROLE,) index of the aid sources (−1:
    none)."""

    name: str
    kind: np.ndarray
    sidx: np.ndarray
    ttype: np.ndarray
    dirv: np.ndarray
    tau: np.ndarray
    P0: np.ndarray
    Qv: np.ndarray
    J0: np.ndarray
    E0: np.ndarray = field(default_factory=lambda: np.zeros((9, 9)))
    Wg: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    Wa: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    rgp: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rgv: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rbaro: float = 0.0
    rmag: float = 0.0
    aid: np.ndarray = field(default_factory=lambda: np.full(N_ROLE, -1, dtype=np.int64))

    @property
    def n(self) -> int:
        return int(self.kind.size)

    def scaled(self, f: float) -> "SourceGroup":
        """The group with every variance (initial, driving, white) times f."""
        g = copy.copy(self)
        g.P0, g.Qv, g.E0, g.Wg, g.Wa = self.P0 * f, self.Qv * f, self.E0 * f, self.Wg * f, self.Wa * f
        g.rgp, g.rgv, g.rbaro, g.rmag = self.rgp * f, self.rgv * f, self.rbaro * f, self.rmag * f
        return g


def _empty_group(name: str) -> SourceGroup:
    z = np.zeros(0, dtype=np.int64)
    return SourceGroup(name, z.copy(), z.copy(), z.copy(), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 0)),
                       np.zeros((0, 0)), np.zeros((9, 0)))


class _Builder:
    """Accumulates the states of one group."""

    def __init__(self, name):
        self.name = name
        self.kind, self.sidx, self.ttype, self.dirv, self.tau = [], [], [], [], []
        self.blocks = []  # (indices, P0 block, Qv block)
        self.aid = np.full(N_ROLE, -1, dtype=np.int64)
        self.extra: dict[str, Any] = {}

    def add(self, kind, sidx, dirs, ttype=T_CONST, tau=0.0, P0=None, Qv=None) -> list[int]:
        dirs = np.atleast_2d(np.asarray(dirs, float))
        sidx = np.broadcast_to(np.asarray(sidx, dtype=np.int64), (dirs.shape[0],))
        i0 = len(self.kind)
        for d, s in zip(dirs, sidx):
            self.kind.append(kind)
            self.sidx.append(int(s))
            self.ttype.append(ttype)
            self.dirv.append(d)
            self.tau.append(tau)
        idx = list(range(i0, i0 + dirs.shape[0]))
        k = len(idx)
        self.blocks.append((idx, np.zeros((k, k)) if P0 is None else np.asarray(P0, float),
                            np.zeros((k, k)) if Qv is None else np.asarray(Qv, float)))
        return idx

    def build(self, J0_fn) -> SourceGroup:
        n = len(self.kind)
        P0 = np.zeros((n, n))
        Qv = np.zeros((n, n))
        for idx, p, q in self.blocks:
            ix = np.ix_(idx, idx)
            P0[ix] = p
            Qv[ix] = q
        g = SourceGroup(self.name, np.array(self.kind, dtype=np.int64), np.array(self.sidx, dtype=np.int64),
                        np.array(self.ttype, dtype=np.int64), np.array(self.dirv, float).reshape(n, 3),
                        np.array(self.tau, float), P0, Qv, np.zeros((9, n)), aid=self.aid)
        for k, v in self.extra.items():
            setattr(g, k, v)
        g.J0 = J0_fn(g)
        return g


@dataclass
class TruthModel:
    """Every source group of one configuration, with what the groups were built from."""

    config: str
    groups: list[SourceGroup]
    L_gyro: np.ndarray  # (3, N) body fused error per module error, LS
    L_accel: np.ndarray
    notes: list[str]

    def group(self, name: str) -> SourceGroup:
        for g in self.groups:
            if g.name == name:
                return g
        raise KeyError(name)


# =========================================================================================
# the trajectory along the filter epochs
# =========================================================================================


def _isa_dhdp(h_msl, T0=288.15, p0=101325.0):
    """dh/dp (m/Pa) and p(h)/p0 of the ISA troposphere at h (m MSL)."""
    Tk = T0 - 0.0065 * np.minimum(h_msl, 11000.0)
    pr = (Tk / T0) ** 5.25588
    return -287.053 * Tk / (_G0 * p0 * pr), pr


_TRUTH_CACHE: dict[tuple, dict[str, np.ndarray]] = {}


def _truth_arrays(scn, gen, truth_rate: float, dur: float) -> dict[str, np.ndarray]:
    """The truth at ``truth_rate`` up to ``dur`` (t, lat, lon, alt, vel, q, body rate w,
    specific force f, increments dv), generated once per scenario and reused by every
    configuration (the last few are kept)."""
    key = (scn.model_dump_json(), float(truth_rate), float(dur))
    hit = _TRUTH_CACHE.get(key)
    if hit is not None:
        return hit
    parts = {k: [] for k in ("t", "lat", "lon", "alt", "vel", "q", "w", "f", "dv")}
    for c in gen.chunks(truth_rate, 600.0):
        parts["t"].append(c.t)
        parts["lat"].append(c.lat)
        parts["lon"].append(c.lon)
        parts["alt"].append(c.alt)
        parts["vel"].append(c.vel_ned)
        parts["q"].append(c.q)
        parts["w"].append(c.dtheta * truth_rate)
        parts["f"].append(c.dv * truth_rate)
        parts["dv"].append(c.dv)
        if c.t[-1] >= dur - 1e-9:
            break
    a = {k: np.concatenate(v) for k, v in parts.items()}
    if len(_TRUTH_CACHE) >= 4:
        _TRUTH_CACHE.pop(next(iter(_TRUTH_CACHE)))
    _TRUTH_CACHE[key] = a
    return a


_GEN_CACHE: dict[str, TrajectoryGenerator] = {}


def _generator(scn) -> TrajectoryGenerator:
    """The scenario's trajectory generator (its flight plan), built once per scenario and
    shared by every configuration's simulator (which only reads it; the last few kept)."""
    key = scn.model_dump_json()
    gen = _GEN_CACHE.get(key)
    if gen is None:
        if len(_GEN_CACHE) >= 4:
            _GEN_CACHE.pop(next(iter(_GEN_CACHE)))
        gen = _GEN_CACHE[key] = TrajectoryGenerator(scn, workers=1)
    return gen


def _mag_rows(q: np.ndarray, ends: np.ndarray, w: int, bn: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """The magnetometer row's attitude-dependent entries averaged over the update's window
    (n, 12): dψ/d hard iron h_c = (B_N C_Ec − B_E C_Nc)/B_H² (3), then dψ/d soft-iron element
    (a, b) h_a·(Cᵀ B)_b (9), each the trapezoid mean over the truth samples ends − w … ends
    (q (m, 4) q_b→n of the truth at its rate, w samples = the update's interval; bn NED nT),
    ``chunk`` windows at a time (bounded scratch on a 5-h flight).

    The chain's update uses the mean of its per-sample rows over the interval
    (``ekf.mag``); in a turn the heading moves by several degrees in that second, and the
    row at the interval's end alone differs from that mean by as much."""
    bH2 = bn[0] ** 2 + bn[1] ** 2
    out = np.empty((ends.size, 12))
    for s0 in range(0, ends.size, chunk):
        en = ends[s0:s0 + chunk]
        lo = int(max(0, en.min() - w))
        C = quat_to_dcm_array(q[lo:int(en.max()) + 1])
        hm = (bn[0] * C[:, 1, :] - bn[1] * C[:, 0, :]) / bH2  # (m, 3)
        bb = np.einsum("kji,j->ki", C, bn)  # Cᵀ bn
        rows = np.concatenate([hm, (hm[:, :, None] * bb[:, None, :]).reshape(-1, 9)], axis=1)
        cs = np.concatenate([np.zeros((1, 12)), np.cumsum(rows, axis=0)])
        e = en - lo
        b = np.maximum(e - w, 0)
        n = (e - b).astype(float)
        # trapezoid over samples b..e: (sum b..e − (first + last)/2) / n
        o = (cs[e + 1] - cs[b] - 0.5 * (rows[b] + rows[e])) / np.maximum(n, 1.0)[:, None]
        o[n == 0] = rows[e[n == 0]]
        out[s0:s0 + chunk] = o
    return out


_INTERVAL_CACHE: dict[tuple, dict[str, Any]] = {}


def _interval_truth(scn, gen, truth_rate: float, dur: float, t0: float, t_cov: float) -> dict[str, Any]:
    """The configuration-independent part of :func:`build_trajectory`: the truth over the
    covariance intervals (∫C dt, ∫fⁿ dt, the mean body rate and specific force, the state at
    each end), the magnetometer's rows, the reference field and the alignment's values;
    computed once per scenario and interval and shared by every configuration (the last
    few are kept)."""
    key = (scn.model_dump_json(), float(truth_rate), float(dur), float(t0), float(t_cov))
    hit = _INTERVAL_CACHE.get(key)
    if hit is not None:
        return hit
    sub = int(round(t_cov * truth_rate))
    a = _truth_arrays(scn, gen, truth_rate, dur)
    keep = (a["t"] > t0 + 1e-9) & (a["t"] <= dur + 1e-9)
    i0 = int(np.flatnonzero(keep)[0])
    n_int = int(np.count_nonzero(keep)) // sub
    sl = slice(i0, i0 + n_int * sub)
    t = a["t"][sl]
    C = quat_to_dcm_array(a["q"][sl])  # (m,3,3) b→n
    dt = 1.0 / truth_rate

    def per(x):
        return x.reshape(n_int, sub, *x.shape[1:])

    ci = (per(C) * dt).sum(axis=1).reshape(n_int, 9)
    fn = per(np.einsum("kij,kj->ki", C, a["dv"][sl])).sum(axis=1)
    w = per(a["w"][sl]).mean(axis=1)
    f = per(a["f"][sl]).mean(axis=1)
    last = np.arange(n_int) * sub + sub - 1
    x = np.column_stack([a["lat"][sl][last], a["lon"][sl][last], a["alt"][sl][last], a["vel"][sl][last],
                         a["q"][sl][last]])
    tt = np.arange(1, n_int + 1) * t_cov + t0
    outs = np.asarray(scn.gnss.get("outages", []) if isinstance(scn.gnss, dict) else [], float).reshape(-1, 2)
    gn = np.ones(n_int)
    for lo, hi in outs:
        gn[(tt >= lo - 1e-9) & (tt <= hi + 1e-9)] = 0.0
    mag_int = 1.0
    k_mag = max(1, int(round(mag_int / t_cov)))
    mg = ((np.arange(n_int) + 1) % k_mag == 0).astype(float)
    ia = int(round(t0 * truth_rate)) - 1  # the last alignment sample
    lat0, lon0, alt0 = float(a["lat"][ia]), float(a["lon"][ia]), float(a["alt"][ia])
    bn = np.asarray(field_ned(math.degrees(lat0), math.degrees(lon0), alt0, 2026.0,
                              allow_outside_lifespan=True), float) * 1e9
    bb = np.einsum("kji,j->ki", C[last], bn)  # Cᵀ bn
    hmag = _mag_rows(a["q"], i0 + last, int(round(mag_int * truth_rate)), bn)
    out = dict(n_int=n_int, sub=sub, t=t, alt=a["alt"][sl], ci=ci, fn=fn, w=w, f=f, x=x, tt=tt, gn=gn, mg=mg,
               mag_int=mag_int, lat0=lat0, lon0=lon0, alt0=alt0, bn=bn, bb=np.ascontiguousarray(bb), hmag=hmag,
               x0=np.concatenate([[lat0, lon0, alt0], a["vel"][ia], a["q"][ia]]),
               c0=quat_to_dcm_array(a["q"][ia][None, :])[0], wa=a["w"][:ia + 1].mean(axis=0),
               fa=a["f"][:ia + 1].mean(axis=0))
    if len(_INTERVAL_CACHE) >= 4:
        _INTERVAL_CACHE.pop(next(iter(_INTERVAL_CACHE)))
    _INTERVAL_CACHE[key] = out
    return out


def build_trajectory(spec, config: str, t_cov: float = 0.2, truth_rate: float = 10.0) -> tuple[Trajectory, Any]:
    """Truth of a campaign (:class:`~redins.evaluation.campaign.CampaignSpec`) along the filter's
    covariance epochs (every ``t_cov`` s from the end of the alignment), and the
    simulator built for ``config`` (its axes, mounting, preset, temperature profile and
    aiding configuration; no sensor data are simulated). The configuration-independent
    part comes from :func:`_interval_truth` (shared by the configurations)."""
    scn = cp.campaign_scenario(spec)
    gen = _generator(scn)
    sim = Simulator(scn, seed=1, config=cp.canonical_config(config), preset=spec.preset, fast=True,
                    aiding=spec.aiding, truth_generator=gen, threads=False)
    dur = cp.flight_duration(spec, scn)
    t0 = cp.nav_start(spec)
    sub = int(round(t_cov * truth_rate))
    if abs(sub / truth_rate - t_cov) > 1e-9 or sub < 1:
        raise ValueError("t_cov must be a multiple of 1/truth_rate")
    it = _interval_truth(scn, gen, truth_rate, dur, t0, t_cov)
    n_int, t, w, f, x = it["n_int"], it["t"], it["w"], it["f"], it["x"]

    def per(v):
        return v.reshape(n_int, sub, *v.shape[1:])

    # module temperature: the common part (ambient + self-heating) of the banks' profile
    pg, pa = sim.preset.params("gyro"), sim.preset.params("accel")
    base = per(sim.temp_gyro.base(t, it["alt"])).mean(axis=1)
    dtg, dta = base - pg.t_ref_c, base - pa.t_ref_c
    M = sim.mount
    hg_b, ha_b = sim.h_gyro @ M.T, sim.h_accel @ M.T  # module axes in body
    p2g = (w @ hg_b.T) ** 2
    p2a = (f @ ha_b.T) ** 2
    sig = np.column_stack([np.ones(n_int), w, f, dtg, dta, dtg[:, None] * w, dta[:, None] * f, p2g, p2a])
    # aids
    gn, mg = it["gn"].copy(), it["mg"].copy()
    und = float(sim.aiding_cfg.atmosphere.geoid_undulation_m)
    T0k = float(sim.aiding_cfg.atmosphere.sea_level_temperature_c) + 273.15
    p0 = float(sim.aiding_cfg.atmosphere.sea_level_pressure_hpa) * 100.0
    kh, pw = _isa_dhdp(x[:, 2] - und, T0k, p0)
    alt0 = it["alt0"]
    kh0 = float(_isa_dhdp(np.array([alt0 - und]), T0k, p0)[0][0])
    wa, fa = it["wa"], it["fa"]
    base0 = float(sim.temp_gyro.base(np.array([t0]), np.array([alt0]))[0])
    sig0 = np.concatenate([[1.0], wa, fa, [base0 - pg.t_ref_c, base0 - pa.t_ref_c],
                           (base0 - pg.t_ref_c) * wa, (base0 - pa.t_ref_c) * fa, (hg_b @ wa) ** 2,
                           (ha_b @ fa) ** 2])
    rate_mag = float(sim.aiding_cfg.magnetometer.rate_hz)
    if "gnss" not in spec.aids:
        gn[:] = 0.0
    if "mag" not in spec.aids:
        mg[:] = 0.0
    br = np.full(n_int, 1.0 if "baro" in spec.aids else 0.0)
    mag_int = it["mag_int"]
    traj = Trajectory(t=it["tt"], T=np.full(n_int, t_cov), x=x, fn=it["fn"], ci=it["ci"],
                      sig=np.ascontiguousarray(sig), gnss=gn, mag=mg, baro=br, kh=kh, pw=pw, bb=it["bb"],
                      hmag=it["hmag"], bn=it["bn"], t0=t0, x0=it["x0"], kh0=kh0, c0=it["c0"], sig0=sig0,
                      align_s=t0, mag_n=int(round(rate_mag * mag_int)), mag_align_n=int(round(rate_mag * t0)))
    return traj, sim


# =========================================================================================
# the truth model
# =========================================================================================


def _vec_outer(cols: list[np.ndarray], sigma2: float) -> np.ndarray:
    """Σ_k σ² vec(A_k) vec(A_k)ᵀ (row-major vec of 3×3 matrices)."""
    V = np.array([c.reshape(9) for c in cols])
    return sigma2 * V.T @ V


def _matrix_states(b: _Builder, kind, cols, sigma2, sig_base):
    """Nine states vec(E) (E = fused error per unit input, body), E_ab with direction e_a
    and signal sig_base + b; initial covariance Σ σ² vec(A_k)vec(A_k)ᵀ."""
    dirs = np.repeat(np.eye(3), 3, axis=0)
    sidx = np.tile(np.arange(3), 3) + sig_base
    return b.add(kind, sidx, dirs, T_CONST, P0=_vec_outer(cols, sigma2))


class _ModelContext:
    """What the group builders of one configuration share: the fused-error maps L (body
    fused error per module error, per kind), the mounting, the alignment attitude c0
    (C_b→n), the reference field bn (nT) and the local gravity (m/s²)."""

    def __init__(self, traj: Trajectory, sim):
        self.traj = traj
        self.sim = sim
        self.M = M = sim.mount
        self.Ls = {kind: M @ np.linalg.inv(h.T @ h) @ h.T for kind, h in ((K_GYRO, sim.h_gyro),
                                                                           (K_ACCEL, sim.h_accel))}
        self.c0 = traj.c0
        self.bn = traj.bn
        self.bH2 = self.bn[0] ** 2 + self.bn[1] ** 2
        self.g_loc = float(np.linalg.norm(traj.sig0[S_F:S_F + 3]))

    def j0_of(self, grp: SourceGroup) -> np.ndarray:
        """Initial navigation error per unit state: the static alignment levels with the
        fused accelerometer error and takes the heading from the magnetometer with the
        levelled (tilted) field (φ_N = (Cε)_E/g, φ_E = −(Cε)_N/g, φ_D from the zeroed
        magnetometer residual)."""
        bn, c0, bH2, g_loc, traj = self.bn, self.c0, self.bH2, self.g_loc, self.traj
        J = np.zeros((9, grp.n))
        hmag = (bn[0] * c0[1, :] - bn[1] * c0[0, :]) / bH2
        bb0 = c0.T @ bn
        for i in range(grp.n):
            pN = pE = pD = 0.0
            if grp.kind[i] == K_ACCEL:
                e = c0 @ (grp.dirv[i] * traj.sig0[grp.sidx[i]])
                pN, pE = e[1] / g_loc, -e[0] / g_loc
            if grp.kind[i] in (K_ACCEL,):
                pD = (bn[0] * bn[2] * pN + bn[1] * bn[2] * pE) / bH2
            if grp.kind[i] == K_AID:
                for a in range(3):
                    if grp.aid[R_HI + a] == i:
                        pD += hmag[a]
                    for b_ in range(3):
                        if grp.aid[R_SI + 3 * a + b_] == i:
                            pD += hmag[a] * bb0[b_]
            J[6, i], J[7, i], J[8, i] = pN, pE, pD
        return J

    def white_align(self, Wa) -> np.ndarray:
        """Initial attitude covariance from the accelerometer white noise averaged over the
        alignment window (with the tilt's effect on the magnetic heading)."""
        bn, c0, bH2, g_loc = self.bn, self.c0, self.bH2, self.g_loc
        A = np.zeros((3, 3))
        A[0] = c0[1] / g_loc
        A[1] = -c0[0] / g_loc
        A[2] = (bn[0] * bn[2] * A[0] + bn[1] * bn[2] * A[1]) / bH2
        E = np.zeros((9, 9))
        E[6:9, 6:9] = A @ (Wa / self.traj.align_s) @ A.T
        return E


def _imu_groups(cx: _ModelContext, kind: int, par, kn: str, flicker_per_decade: int | None) -> list[SourceGroup]:
    """The source groups of one inertial bank (kind K_GYRO / K_ACCEL, its preset
    parameters par, name kn): turn-on bias, bias instability, random walk, white noise,
    scale factor, misalignment, g-sensitivity (gyros), temperature."""
    sim, M = cx.sim, cx.M
    th = sim.preset.thermal
    j0_of = cx.j0_of
    out: list[SourceGroup] = []
    L = cx.Ls[kind]
    LL = L @ L.T
    N = L.shape[1]
    Mh = (sim.h_gyro if kind == K_GYRO else sim.h_accel) @ M.T  # module axes, body
    eye = np.eye(3)
    # turn-on bias
    b = _Builder(f"{kn} turn-on bias")
    b.add(kind, S_ONE, eye, T_CONST, P0=par.bias_turn_on ** 2 * LL)
    out.append(b.build(j0_of))
    # bias instability (flicker as a sum of Gauss-Markov processes)
    b = _Builder(f"{kn} bias instability")
    p2 = par if flicker_per_decade is None else par.replace(flicker_per_decade=int(flicker_per_decade))
    sigs, taus = p2.bias_components()
    for s_j, t_j in zip(sigs, taus):
        b.add(kind, S_ONE, eye, T_GM, float(t_j), P0=s_j ** 2 * LL, Qv=s_j ** 2 * LL)
    out.append(b.build(j0_of))
    # random walk
    b = _Builder("gyro rate random walk" if kind == K_GYRO else "accel random walk")
    b.add(kind, S_ONE, eye, T_RW, P0=np.zeros((3, 3)), Qv=par.rate_random_walk ** 2 * LL)
    out.append(b.build(j0_of))
    # white noise + quantisation (LSB²/12 per ADC sample)
    q = par.white_density ** 2 + par.lsb ** 2 / (12.0 * par.adc_rate_hz)
    g = _empty_group(f"{kn} white noise")
    if kind == K_GYRO:
        g.Wg = q * LL
    else:
        g.Wa = q * LL
        g.E0 = cx.white_align(g.Wa)
    out.append(g)
    # scale factor (+ the quadratic nonlinearity per module)
    sgb = S_W if kind == K_GYRO else S_F
    b = _Builder(f"{kn} scale factor")
    cols = [np.outer(L[:, i], Mh[i]) for i in range(N)]
    _matrix_states(b, kind, cols, par.scale_factor ** 2, sgb)
    k2 = par.nonlinearity / par.range
    p2base = S_P2 if kind == K_GYRO else S_P2 + sim.h_gyro.shape[0]
    b.add(kind, p2base + np.arange(N), L.T, T_CONST, P0=np.eye(N) * k2 ** 2)
    out.append(b.build(j0_of))
    # misalignment: the axis tilted by δ ⟂ n (two components per module)
    b = _Builder(f"{kn} misalignment")
    h_inst = sim.h_gyro if kind == K_GYRO else sim.h_accel
    cols = []
    for i in range(N):
        e1, e2 = _perp_basis(h_inst[i])
        cols += [np.outer(L[:, i], M @ e1), np.outer(L[:, i], M @ e2)]
    _matrix_states(b, kind, cols, par.misalignment ** 2, sgb)
    out.append(b.build(j0_of))
    if kind == K_GYRO:
        b = _Builder("gyro g-sensitivity")
        cols = [np.outer(L[:, i], M @ eye[k]) for i in range(N) for k in range(3)]
        _matrix_states(b, kind, cols, par.g_sensitivity ** 2, S_F)
        out.append(b.build(j0_of))
    # temperature: bias tempco × ΔT(t) (common part) and × the module's own offset,
    # scale-factor tempco × ΔT(t)
    b = _Builder(f"{kn} temperature")
    b.add(kind, S_DTG if kind == K_GYRO else S_DTA, eye, T_CONST, P0=par.bias_tempco ** 2 * LL)
    b.add(kind, S_ONE, eye, T_CONST, P0=(par.bias_tempco * th.module_offset_k) ** 2 * LL)
    cols = [np.outer(L[:, i], Mh[i]) for i in range(N)]
    _matrix_states(b, kind, cols, par.scale_factor_tempco ** 2, S_DTW if kind == K_GYRO else S_DTF)
    out.append(b.build(j0_of))
    return out


_PA_PER_HPA = 100.0
_S_PER_H = 3600.0
_NT_PER_UT = 1e3


def _aid_groups(cx: _ModelContext) -> list[SourceGroup]:
    """The source groups of the aids: GNSS (Gauss-Markov position and velocity errors and
    their white parts), barometer (bias, weather drift, noise), magnetometer (hard and soft
    iron, noise)."""
    ac = cx.sim.aiding_cfg
    j0_of = cx.j0_of
    out: list[SourceGroup] = []
    b = _Builder("GNSS")
    gcfg = ac.gnss
    ps = np.asarray(gcfg.pos_sigma_m, float)
    vs = np.asarray(gcfg.vel_sigma_mps, float)
    for a in range(3):
        b.aid[R_GP + a] = b.add(K_AID, S_ONE, np.zeros(3), T_GM, float(gcfg.pos_tau_s), P0=[[ps[a] ** 2]],
                                Qv=[[ps[a] ** 2]])[0]
    for a in range(3):
        b.aid[R_GV + a] = b.add(K_AID, S_ONE, np.zeros(3), T_GM, float(gcfg.vel_tau_s), P0=[[vs[a] ** 2]],
                                Qv=[[vs[a] ** 2]])[0]
    b.extra = {"rgp": np.asarray(gcfg.pos_white_m, float) ** 2, "rgv": np.asarray(gcfg.vel_white_mps, float) ** 2}
    out.append(b.build(j0_of))
    b = _Builder("barometer")
    bc = ac.barometer
    b.aid[R_BB] = b.add(K_AID, S_ONE, np.zeros(3), T_CONST, P0=[[bc.bias_sigma_pa ** 2]])[0]
    if bc.weather_model == "gauss_markov":
        sw = bc.weather_sigma_hpa * _PA_PER_HPA
        b.aid[R_BW] = b.add(K_AID, S_ONE, np.zeros(3), T_GM, bc.weather_tau_h * _S_PER_H, P0=[[0.0]],
                            Qv=[[sw ** 2]])[0]
    elif bc.weather_model == "random_walk":
        q = (bc.weather_rw_hpa_per_sqrt_h * _PA_PER_HPA / 60.0) ** 2  # Pa²/s (√h = 60 √s)
        b.aid[R_BW] = b.add(K_AID, S_ONE, np.zeros(3), T_RW, P0=[[0.0]], Qv=[[q]])[0]
    b.extra = {"rbaro": bc.noise_pa ** 2 + bc.resolution_pa ** 2 / 12.0}
    out.append(b.build(j0_of))
    b = _Builder("magnetometer")
    mc = ac.magnetometer
    for a in range(3):
        b.aid[R_HI + a] = b.add(K_AID, S_ONE, np.zeros(3), T_CONST,
                                P0=[[(mc.hard_iron_sigma_ut * _NT_PER_UT) ** 2]])[0]
    for k in range(9):
        b.aid[R_SI + k] = b.add(K_AID, S_ONE, np.zeros(3), T_CONST, P0=[[mc.soft_iron_sigma ** 2]])[0]
    nz = float(np.mean(np.asarray(mc.noise_ut, float) ** 2)) * 1e6 + (mc.resolution_ut * _NT_PER_UT) ** 2 / 12.0
    b.extra = {"rmag": nz}
    grp = b.build(j0_of)
    # the magnetometer noise averaged over the alignment window sets part of the heading
    grp.E0 = np.zeros((9, 9))
    grp.E0[8, 8] = nz / cx.bH2 / max(cx.traj.mag_align_n, 1)
    out.append(grp)
    return out


def _common_mode_group(cx: _ModelContext, common_mode: dict) -> SourceGroup:
    """The what-if of a drift shared by every module of a bank: a Gauss-Markov bias
    {"gyro_dph": σ °/h, "accel_ug": σ µg, "tau_s": τ s}."""
    b = _Builder("common-mode")
    tau = float(common_mode.get("tau_s", 1800.0))
    for kind, key, unit in ((K_GYRO, "gyro_dph", math.pi / 180.0 / 3600.0), (K_ACCEL, "accel_ug", 1e-6 * _G0)):
        s = float(common_mode.get(key, 0.0)) * unit
        if s <= 0.0:
            continue
        L = cx.Ls[kind]
        v = L @ np.ones(L.shape[1])  # a bias b shared by every module: fused error b·L·1
        C = s ** 2 * np.outer(v, v)
        b.add(kind, S_ONE, np.eye(3), T_GM, tau, P0=C, Qv=C)
    return b.build(cx.j0_of)


def build_truth_model(traj: Trajectory, sim, config: str, *, flicker_per_decade: int | None = 1,
                      common_mode: dict | None = None, include: tuple[str, ...] | None = None) -> TruthModel:
    """The source groups of the simulator's error model for one configuration.

    Per-module sources enter the filter only through the least-squares fused output
    L·ε (L = M(HᵀH)⁻¹Hᵀ, body), so each per-module process is represented exactly by its
    image in the fused body axes: an i.i.d. bias process of variance σ² per module by 3
    states of covariance σ²LLᵀ; an error proportional to the input (scale factor,
    misalignment, g-sensitivity, scale-factor temperature coefficient) by the 9 entries of
    the fused 3×3 error matrix. ``flicker_per_decade``: Gauss-Markov components of the
    flicker bias instability per decade (the simulator uses the preset's, 3; None = the
    preset's); ``common_mode``: the what-if of a drift shared by all modules,
    {"gyro_dph": σ, "accel_ug": σ, "tau_s": τ} (a Gauss-Markov bias common to every module
    of a bank). ``include``: only these group names."""
    pre = sim.preset
    cx = _ModelContext(traj, sim)
    out: list[SourceGroup] = []
    for kind, par, kn in ((K_GYRO, pre.params("gyro"), "gyro"), (K_ACCEL, pre.params("accel"), "accel")):
        out += _imu_groups(cx, kind, par, kn, flicker_per_decade)
    out += _aid_groups(cx)
    notes = ["barometer temperature coefficient (fixed 1 Pa/K, not drawn per run): a deterministic "
             "error, not a variance; not in the model"]
    if common_mode:
        out.append(_common_mode_group(cx, common_mode))
    if include is not None:
        out = [g for g in out if g.name in include]
    return TruthModel(config, out, cx.Ls[K_GYRO], cx.Ls[K_ACCEL], notes)


def merge_groups(groups: list[SourceGroup], name: str = "total") -> SourceGroup:
    """All groups as one (block-diagonal initial covariance and noise, summed white parts):
    the full augmented truth model in one pass."""
    n = sum(g.n for g in groups)
    P0 = np.zeros((n, n))
    Qv = np.zeros((n, n))
    J0 = np.zeros((9, n))
    aid = np.full(N_ROLE, -1, dtype=np.int64)
    o = 0
    for g in groups:
        s = slice(o, o + g.n)
        P0[s, s] = g.P0
        Qv[s, s] = g.Qv
        J0[:, s] = g.J0
        for r in range(N_ROLE):
            if g.aid[r] >= 0:
                aid[r] = g.aid[r] + o
        o += g.n
    cat = np.concatenate
    m = SourceGroup(name, cat([g.kind for g in groups]).astype(np.int64),
                    cat([g.sidx for g in groups]).astype(np.int64), cat([g.ttype for g in groups]).astype(np.int64),
                    np.vstack([g.dirv for g in groups]).reshape(n, 3), cat([g.tau for g in groups]), P0, Qv, J0,
                    aid=aid)
    m.E0 = sum(g.E0 for g in groups)
    m.Wg = sum(g.Wg for g in groups)
    m.Wa = sum(g.Wa for g in groups)
    m.rgp = sum(g.rgp for g in groups)
    m.rgv = sum(g.rgv for g in groups)
    m.rbaro = float(sum(g.rbaro for g in groups))
    m.rmag = float(sum(g.rmag for g in groups))
    return m


# =========================================================================================
# driver
# =========================================================================================


@dataclass
class CovResult:
    """Output of :func:`analyse` for one configuration.

    t (m,) output times s; P (G, m, 9, 9) navigation-error covariance per group (index as
    ``groups``); Pf (m,9,9) the filter's own covariance; vb (G, m) barometric altitude
    error variance; x (m,10) truth state; groups: names; eval_idx: indices of t that are
    evaluation epochs."""

    config: str
    t: np.ndarray
    P: np.ndarray
    Pf: np.ndarray
    vb: np.ndarray
    x: np.ndarray
    groups: list[str]
    eval_idx: np.ndarray
    timing: dict[str, float]
    notes: list[str]

    def total(self) -> tuple[np.ndarray, np.ndarray]:
        """(P (m,9,9), vb (m,)) summed over the groups (superposition), excluding a pass
        named 'total' if present."""
        sel = [i for i, g in enumerate(self.groups) if g != "total"]
        return self.P[sel].sum(axis=0), self.vb[sel].sum(axis=0)


def _pack(groups: list[SourceGroup]):
    G = len(groups)
    nsm = max(1, max(g.n for g in groups))
    nmax = NY + nsm
    ns = np.array([g.n for g in groups], dtype=np.int64)
    kind = np.full((G, nsm), 3, dtype=np.int64)
    sidx = np.zeros((G, nsm), dtype=np.int64)
    ttype = np.zeros((G, nsm), dtype=np.int64)
    dirv = np.zeros((G, nsm, 3))
    tau = np.ones((G, nsm))
    nq = np.zeros(G, dtype=np.int64)
    qlist = []
    for gi, g in enumerate(groups):
        n = g.n
        kind[gi, :n] = g.kind
        sidx[gi, :n] = g.sidx
        ttype[gi, :n] = g.ttype
        dirv[gi, :n] = g.dirv
        tau[gi, :n] = np.where(g.tau > 0, g.tau, 1.0)
        ii, jj = np.nonzero(g.Qv) if n else (np.zeros(0, int), np.zeros(0, int))
        qlist.append((ii, jj, g.Qv[ii, jj] if n else np.zeros(0)))
        nq[gi] = ii.size
    qm = max(1, int(nq.max()))
    qi = np.zeros((G, qm), dtype=np.int64)
    qj = np.zeros((G, qm), dtype=np.int64)
    qv = np.zeros((G, qm))
    for gi, (ii, jj, vv) in enumerate(qlist):
        qi[gi, :ii.size], qj[gi, :ii.size], qv[gi, :ii.size] = ii, jj, vv
    Pis = np.zeros((G, nmax, nmax))
    for gi, g in enumerate(groups):
        n = g.n
        s = slice(NY, NY + n)
        Pis[gi, s, s] = g.P0
        Pis[gi, :9, s] = g.J0 @ g.P0
        Pis[gi, s, :9] = (g.J0 @ g.P0).T
        Pis[gi, :9, :9] = g.J0 @ g.P0 @ g.J0.T + g.E0
    Wg = np.array([g.Wg for g in groups])
    Wa = np.array([g.Wa for g in groups])
    rgp = np.array([g.rgp for g in groups])
    rgv = np.array([g.rgv for g in groups])
    rbaro = np.array([g.rbaro for g in groups], float)
    rmag = np.array([g.rmag for g in groups], float)
    aid = np.array([g.aid for g in groups], dtype=np.int64)
    # bit 0: gyro, bit 1: accelerometer white noise (the kernel skips the others' zero PSD)
    wflag = np.array([int(np.any(g.Wg)) | 2 * int(np.any(g.Wa)) for g in groups], dtype=np.int64)
    return Pis, ns, kind, sidx, ttype, dirv, tau, qi, qj, qv, nq, Wg, Wa, rgp, rgv, rbaro, rmag, aid, wflag


def _pack_empty():
    """The kernel's groups tuple with no group (every group batched or a sensitivity)."""
    z = np.zeros(0, dtype=np.int64)
    n1 = NY + 1
    return (np.zeros((0, n1, n1)), z, np.zeros((0, 1), dtype=np.int64), np.zeros((0, 1), dtype=np.int64),
            np.zeros((0, 1), dtype=np.int64), np.zeros((0, 1, 3)), np.ones((0, 1)), np.zeros((0, 1), dtype=np.int64),
            np.zeros((0, 1), dtype=np.int64), np.zeros((0, 1)), z.copy(), np.zeros((0, 3, 3)), np.zeros((0, 3, 3)),
            np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0), np.zeros((0, N_ROLE), dtype=np.int64),
            z.copy())


def _pack_batch(groups: list[SourceGroup]):
    """The groups with driven sources or white parts as the kernel's batched tuple bt
    (``covariance_kernels._prop_b``): Y (NYB, F·NYB) with group g's y-block in the columns
    g·NYB.. (y without the wind states: ``covariance_kernels.NYB``), X (NYB, NC) their
    sources' columns side by side, S (NC, NC) block-diagonal;
    per group its column count and first column, per column the source description, the
    driving-noise entries in global columns, the white parts, the aid table in global
    columns, and whether the group has inertial sources."""
    F = len(groups)
    ns = np.array([g.n for g in groups], dtype=np.int64)
    off = np.concatenate([[0], np.cumsum(ns)[:-1]]).astype(np.int64) if F else np.zeros(0, dtype=np.int64)
    nc = int(ns.sum())
    Y = np.zeros((NYB, F * NYB))
    X = np.zeros((NYB, nc))
    S = np.zeros((nc, nc))
    kind = np.full(nc, 3, dtype=np.int64)
    sidx = np.zeros(nc, dtype=np.int64)
    ttype = np.zeros(nc, dtype=np.int64)
    dirv = np.zeros((nc, 3))
    tau = np.ones(nc)
    qi, qj, qv = [], [], []
    aid = np.full((F, N_ROLE), -1, dtype=np.int64)
    for gi, g in enumerate(groups):
        o, n = int(off[gi]), g.n
        s = slice(o, o + n)
        b = slice(gi * NYB, gi * NYB + NYB)
        Y[:9, b][:, :9] = g.J0 @ g.P0 @ g.J0.T + g.E0
        X[:9, s] = g.J0 @ g.P0
        S[s, s] = g.P0
        kind[s], sidx[s], ttype[s], dirv[s] = g.kind, g.sidx, g.ttype, g.dirv
        tau[s] = np.where(g.tau > 0, g.tau, 1.0)
        ii, jj = np.nonzero(g.Qv) if n else (np.zeros(0, int), np.zeros(0, int))
        qi.append(ii + o)
        qj.append(jj + o)
        qv.append(g.Qv[ii, jj] if n else np.zeros(0))
        on = g.aid >= 0
        aid[gi, on] = g.aid[on] + o
    cat = (lambda v, dt: np.concatenate(v).astype(dt) if v else np.zeros(0, dtype=dt))
    Wg = np.array([g.Wg for g in groups]).reshape(F, 3, 3)
    Wa = np.array([g.Wa for g in groups]).reshape(F, 3, 3)
    rgp = np.array([g.rgp for g in groups], float).reshape(F, 3)
    rgv = np.array([g.rgv for g in groups], float).reshape(F, 3)
    rbaro = np.array([g.rbaro for g in groups], float)
    rmag = np.array([g.rmag for g in groups], float)
    wflag = np.array([int(np.any(g.Wg)) | 2 * int(np.any(g.Wa)) for g in groups], dtype=np.int64)
    gimu = np.array([int(np.any(g.kind <= K_ACCEL)) for g in groups], dtype=np.int64)
    # S's non-zero pattern (P0's and the driving noise's: it stays so, covariance_kernels._decay_b)
    spr, spc = np.nonzero((S != 0.0) | _dense_q(nc, qi, qj))
    return (Y, X, S, ns, off, kind, sidx, ttype, dirv, tau, cat(qi, np.int64), cat(qj, np.int64), cat(qv, float),
            Wg, Wa, wflag, rgp, rgv, rbaro, rmag, aid, gimu, spr.astype(np.int64), spc.astype(np.int64))


def _dense_q(nc: int, qi: list[np.ndarray], qj: list[np.ndarray]) -> np.ndarray:
    """(nc, nc) bool: where the batched groups' driving noise has entries."""
    m = np.zeros((nc, nc), bool)
    if qi:
        m[np.concatenate(qi).astype(np.int64), np.concatenate(qj).astype(np.int64)] = True
    return m


def _is_constant(g: SourceGroup) -> bool:
    """A group of constant sources only (turn-on biases, scale factors, misalignments,
    g-sensitivities, temperature coefficients, magnetometer iron): carried as a sensitivity."""
    return g.n > 0 and bool(np.all(g.ttype == T_CONST))


def _has_white(g: SourceGroup) -> bool:
    """Whether the group has white parts (initial navigation error, white sensor or
    measurement noise) beside its sources."""
    return bool(np.any(g.E0) or np.any(g.Wg) or np.any(g.Wa) or np.any(g.rgp) or np.any(g.rgv) or g.rbaro
                or g.rmag)


def _white_part(g: SourceGroup) -> SourceGroup:
    """The group's white parts alone (no sources): the companion of a constant group."""
    w = _empty_group(g.name + " (white)")
    w.E0, w.Wg, w.Wa, w.rgp, w.rgv, w.rbaro, w.rmag = g.E0, g.Wg, g.Wa, g.rgp, g.rgv, g.rbaro, g.rmag
    return w


def _split(groups: list[SourceGroup], factor: bool):
    """The passes of the kernel: (full groups (augmented Π), constant groups (sensitivity S),
    parts: per input group the output indices whose sum is its covariance). With factor,
    a constant group's Π = [[S P0 Sᵀ + Z, S P0], [P0 Sᵀ, P0]] with S the navigation
    error's (and the filter's estimates') sensitivity to its sources and Z its white
    parts' covariance (a source-less companion pass, if any) — the same analysis."""
    full, const, where = [], [], []
    for g in groups:
        if factor and _is_constant(g):
            const.append(g)
            w = []
            if _has_white(g):
                w.append(("f", len(full)))
                full.append(_white_part(g))
            where.append(w + [("c", len(const) - 1)])
        else:
            where.append([("f", len(full))])
            full.append(g)
    G = len(full)
    parts = [[i if k == "f" else G + i for k, i in w] for w in where]
    return full, const, parts


def _const_key(g: SourceGroup, j: int):
    """What defines the sensitivity column of source j of a constant group: an inertial
    source's kind, signal, direction and initial navigation error (two sources equal in all
    of them, e.g. a turn-on bias and the temperature offset, or a scale-factor and a
    misalignment entry, have the same column at every step); None for an aid source (its
    own column: it enters through its measurement row)."""
    if g.kind[j] > K_ACCEL:
        return None
    return (int(g.kind[j]), int(g.sidx[j]), int(g.ttype[j]), g.dirv[j].tobytes(), g.J0[:, j].tobytes())


def _pack_const(groups: list[SourceGroup]):
    """The constant groups as the kernel's cg tuple: side by side as the columns of blocks
    (a new block only where two groups would share an aid role), S = [J0; 0] (B, NY, nsc)
    with one column per distinct source (:func:`_const_key`: the same column is carried once
    for every group that has it), ns, kind, sidx, ttype, dirv, tau of those columns, P0 (B,
    nsl, nsl) block-diagonal over the groups' own (logical) columns, aid (B, N_ROLE) in
    S's columns; per group its block, first logical column, count and aid indices (gb, go,
    gn, gaid); cmap (B, nsl): S's column of each logical column."""
    blocks: list[list[int]] = []
    for gi, g in enumerate(groups):
        roles = set(np.nonzero(g.aid >= 0)[0])
        for b in blocks:
            if not roles & set().union(*(set(np.nonzero(groups[i].aid >= 0)[0]) for i in b)):
                b.append(gi)
                break
        else:
            blocks.append([gi])
    B = len(blocks)
    nsl = max([1] + [sum(groups[i].n for i in b) for b in blocks])
    # the distinct columns of each block
    cmap = np.zeros((B, nsl), dtype=np.int64)
    firsts: list[list[tuple[int, int]]] = []  # per block, per S column: (group, source) it comes from
    for bi, b in enumerate(blocks):
        seen: dict = {}
        cols: list[tuple[int, int]] = []
        o = 0
        for gi in b:
            g = groups[gi]
            for j in range(g.n):
                key = _const_key(g, j)
                c = seen.get(key) if key is not None else None
                if c is None:
                    c = len(cols)
                    cols.append((gi, j))
                    if key is not None:
                        seen[key] = c
                cmap[bi, o + j] = c
            o += g.n
        firsts.append(cols)
    nsm = max([1] + [len(c) for c in firsts])
    S = np.zeros((B, NY, nsm))
    ns = np.zeros(B, dtype=np.int64)
    kind = np.full((B, nsm), 3, dtype=np.int64)
    sidx = np.zeros((B, nsm), dtype=np.int64)
    ttype = np.zeros((B, nsm), dtype=np.int64)
    dirv = np.zeros((B, nsm, 3))
    tau = np.ones((B, nsm))
    P0 = np.zeros((B, nsl, nsl))
    aid = np.full((B, N_ROLE), -1, dtype=np.int64)
    Gc = len(groups)
    gb, go, gn = (np.zeros(Gc, dtype=np.int64) for _ in range(3))
    gaid = np.full((Gc, N_ROLE), -1, dtype=np.int64)
    for bi, b in enumerate(blocks):
        for c, (gi, j) in enumerate(firsts[bi]):
            g = groups[gi]
            S[bi, :9, c] = g.J0[:, j]
            kind[bi, c], sidx[bi, c], ttype[bi, c], dirv[bi, c] = g.kind[j], g.sidx[j], g.ttype[j], g.dirv[j]
        ns[bi] = len(firsts[bi])
        o = 0
        for gi in b:
            g = groups[gi]
            n = g.n
            s = slice(o, o + n)
            P0[bi, s, s] = g.P0
            on = g.aid >= 0
            aid[bi, on] = cmap[bi, g.aid[on] + o]
            gb[gi], go[gi], gn[gi] = bi, o, n
            gaid[gi] = g.aid
            o += n
    return S, ns, kind, sidx, ttype, dirv, tau, P0, aid, gb, go, gn, gaid, cmap


def chain_filter(spec, sim, traj: Trajectory):
    """The chain's own filter for this configuration, built as the campaign builds it
    (``campaign._chain_for``), with the alignment's 1σ of the static alignment: returns
    (par, model, P0) of its :class:`~redins.nav.ekf.NavFilter`."""
    x0 = traj.x0
    k = max(1, int(round(traj.align_s * sim.nav_rate)))
    f_b = np.tile(traj.sig0[S_F:S_F + 3], (k, 1))
    pre = sim.preset.params("accel")
    fa = cp._fused_factor(sim.h_accel, sim.mount)
    kw = dict(dt=1.0 / sim.nav_rate, accel_bias_sigma=fa * pre.bias_turn_on, accel_vrw=fa * pre.white_density)
    lat, lon, alt = float(x0[0]), float(x0[1]), float(x0[2])
    if "mag" in spec.aids:
        decl, _ = declination_inclination(math.degrees(lat), math.degrees(lon), alt, 2026.0)
        mb = traj.c0.T @ traj.bn * 1e-3  # µT
        mc = sim.aiding_cfg.magnetometer
        n_m = max(1, traj.mag_align_n)
        al = static_alignment(f_b, np.tile(mb, (n_m, 1)), declination=float(decl),
                              mag_noise=float(np.mean(mc.noise_ut)),
                              mag_bias_sigma=max(float(mc.hard_iron_sigma_ut), 0.05), **kw)
    else:
        al = static_alignment(f_b, None, heading=float(dcm_to_euler(traj.c0)[2]), heading_sigma=math.radians(2.0),
                              **kw)
    init = al.initial_state(traj.t0, lat, lon, alt, x0[3:6])
    ch = cp._chain_for(spec, sim, init, al.sigma)
    ng, na = sim.h_gyro.shape[0], sim.h_accel.shape[0]
    aux = {AID_COLUMNS[a]: np.full(1, np.nan) for a in spec.aids if a in AID_COLUMNS}
    ch._start(EpochBlock(np.array([traj.t0 + 1.0 / sim.nav_rate]), np.array([1.0 / sim.nav_rate]),
                         np.zeros((1, ng)), np.zeros((1, na)), aux))
    if ch.ekf is None:
        raise ValueError(f"campaign '{spec.name}': the covariance analysis needs the aided filter (filter = ekf)")
    nf = ch.ekf
    return nf.par.copy(), nf.model, nf.P.copy(), nf.cfg


def analyse(spec, config: str, *, groups: list[str] | None = None, total: bool = False,
            out_dt: float | None = None, flicker_per_decade: int | None = 1, common_mode: dict | None = None,
            scale: dict[str, float] | None = None, traj_sim=None, merged: bool = False,
            factor: bool = True) -> CovResult:
    """Covariance analysis of one configuration of a campaign.

    groups: the source groups to run (default: all); total: also run every source in one
    augmented pass (named 'total'); out_dt: spacing of the stored outputs (default: the
    campaign's series spacing), evaluation epochs always; scale: {group: variance factor}
    (the "what it would take" scan); traj_sim: a (Trajectory, Simulator) already built;
    merged: only the one augmented pass with every source (no budget; its group is named
    'all sources'); factor: carry the groups of constant sources as their sensitivity
    (:func:`_split`; the same covariance, O(NY·n_s) per step instead of O((NY + n_s)²))
    and the others batched (:func:`_pack_batch`: their y-blocks side by side, updated on
    the upper triangle; not with merged, one group), False: every group as its full
    augmented Π (the reference form)."""

    t_a = time.perf_counter()
    if spec.filter == "strapdown":
        raise ValueError(f"campaign '{spec.name}': the covariance analysis needs the aided filter (filter = ekf)")
    for a in spec.aids:
        if a not in ("gnss", "baro", "mag"):
            raise ValueError(f"campaign '{spec.name}': aid '{a}' is not in the covariance analysis "
                             f"(gnss, baro, mag are)")
    if spec.init != "align":
        raise ValueError(f"campaign '{spec.name}': the covariance analysis models the static alignment (init = align)")
    traj, sim = traj_sim or build_trajectory(spec, config)
    par, model, P0f, fcfg = chain_filter(spec, sim, traj)
    if abs(par[_ekf.K_TCOV] - float(traj.T[0])) > 1e-9:
        raise ValueError("the trajectory's interval differs from the filter's covariance interval")
    tm = build_truth_model(traj, sim, config, flicker_per_decade=flicker_per_decade, common_mode=common_mode)
    gl = [g for g in tm.groups if groups is None or g.name in groups]
    if scale:
        gl = [g.scaled(scale.get(g.name, 1.0)) for g in gl]
    if merged:
        gl = [merge_groups(gl, "all sources")]
    elif total:
        gl = gl + [merge_groups(gl)]
    t_b = time.perf_counter()
    # outputs: a regular grid and the evaluation epochs
    dur = cp.flight_duration(spec, sim.scenario)
    od = out_dt or cp.series_dt(spec, dur)
    ev = cp.evaluation_times(spec, dur, sim.nav_rate)
    tt = traj.t
    on = np.zeros(tt.size, bool)
    step = max(1, int(round(od / traj.T[0])))
    on[step - 1::step] = True
    ev_i = np.searchsorted(tt, ev - 1e-6)
    ev_i = ev_i[ev_i < tt.size]
    on[ev_i] = True
    slot = np.full(tt.size, -1, dtype=np.int64)
    slot[on] = np.arange(int(on.sum()))
    m = int(on.sum())
    full, const, parts = _split(gl, factor)
    # the batched form (one layout for every group with driven sources) where the constant
    # groups are sensitivities; the full augmented Π per group otherwise (factor=False,
    # the reference form) and for one merged pass (a single large group: nothing to batch)
    batch = factor and not merged
    bat, full = (full, []) if batch else ([], full)
    packed = _pack(full) if full else _pack_empty()
    bt = _pack_batch(bat)
    cg = _pack_const(const)
    G = len(full) + len(bat) + len(const)
    out_P = np.zeros((G, m, 9, 9))
    out_Pf = np.zeros((m, 9, 9))
    out_vb = np.zeros((G, m))
    Pf = np.ascontiguousarray(P0f)
    ta = (traj.x, traj.T, traj.fn, traj.ci, traj.sig, traj.gnss, traj.mag, traj.baro, traj.kh, traj.pw, traj.hmag,
          traj.bn, traj.kh0, float(traj.mag_n))
    _run(Pf, (par, model), ta, packed, (slot, out_P, out_Pf, out_vb), cg, bt)
    if G:
        out_P = np.stack([sum(out_P[i] for i in p) for p in parts])
        out_vb = np.stack([sum(out_vb[i] for i in p) for p in parts])
    t_c = time.perf_counter()
    eval_idx = slot[ev_i]
    return CovResult(config, tt[on], out_P, out_Pf, out_vb, traj.x[on], [g.name for g in gl], eval_idx,
                     {"setup": t_b - t_a, "kernel": t_c - t_b}, tm.notes)
