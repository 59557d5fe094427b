"""The filter's array layouts, declared once as (name, size) lists; offsets are derived.

The numba kernels work on flat float64 arrays: the error state / covariance (``NX``), the
per-interval accumulator ``acc`` (``N_ACC``), the parameters ``par`` (``N_PAR``) and the int64
counters ``cnt`` (``N_CNT``). Each layout below is the one place where a block's size is
written (in the spirit of KF-GINS's ``StateID``); the module-level ``I*``/``A_*``/``K_*``/
``C_*`` integers are the derived offsets, which numba freezes as compile-time constants.
To add a block: append a (name, size) entry and one offset name.

An aid module may instead own its arrays: it declares its own ``STATE_LAYOUT`` (carried
between blocks, zeros at the start) and ``PAR_LAYOUT`` (name, size, meaning, the
:class:`~redins.nav.ekf.config.EKFConfig` field it is packed from, see :func:`pack`) and
an ``Options`` model of those fields; the kernel lists it in ``kernel.MODULES`` and hands
it ``(state, par)``. Adding such an aid touches its record in :mod:`redins.core.aids`,
its module and its call in :mod:`~redins.nav.ekf.kernel`, nothing here
(``docs/architecture.md``, "Adding an aid").
"""

from __future__ import annotations

import numpy as np

from redins.core.aids import FILTER_AIDS

__all__ = ["STATE_LAYOUT", "ACC_LAYOUT", "PAR_LAYOUT", "CNT_LAYOUT", "STATE_NAMES", "offsets", "pack"]


def offsets(layout) -> tuple[dict[str, int], int]:
    """({name: first index}, total length) of a layout ((name, size, ...), ...)."""
    off: dict[str, int] = {}
    n = 0
    for entry in layout:
        name, size = entry[0], entry[1]
        if name in off:
            raise ValueError(f"layout: duplicate block {name!r}")
        off[name] = n
        n += size
    return off, n


def pack(layout, cfg) -> np.ndarray:
    """A parameter array from a module's ``PAR_LAYOUT`` ((name, size, meaning, field), ...):
    each entry's ``size`` slots filled from ``cfg.<field>`` (a number, or a sequence of
    ``size`` numbers), float64."""
    off, n = offsets(layout)
    out = np.empty(n)
    for name, size, _doc, field in layout:
        out[off[name]:off[name] + size] = np.broadcast_to(np.asarray(getattr(cfg, field), dtype=float), (size,))
    return out


# ---- aids: order of FILTER_AIDS (NIS columns, status bits, counters) ---------------------
AID_GPOS, AID_GVEL, AID_BARO, AID_MAG, AID_TAS, AID_LVL = (
    FILTER_AIDS.index(a) for a in ("gnss_pos", "gnss_vel", "baro", "mag", "airspeed", "level"))
N_AIDS = len(FILTER_AIDS)

# ---- error state: (name, axis suffixes, unit, meaning) -------------------------------------
STATE_LAYOUT = (
    ("dr", 3, "ned", "m", "position error, NED (estimate − truth)"),
    ("dv", 3, "ned", "m/s", "velocity error, NED (estimate − truth)"),
    ("phi", 3, "ned", "rad", "attitude error in NED: C_est = (I − [φ×]) C_true"),
    ("bg", 3, "xyz", "rad/s", "fused gyro bias, body (truth − estimate), random walk"),
    ("ba", 3, "xyz", "m/s²", "fused accelerometer bias, body (truth − estimate), random walk"),
    ("b_baro", 1, "", "m", "barometric-altitude bias (random walk)"),
    ("bmag", 3, "xyz", "nT", "magnetometer hard iron, body (random walk)"),
    ("d_decl", 1, "", "rad", "error of the WMM declination (Gauss-Markov or random walk)"),
    ("wind", 2, "ne", "m/s", "wind, north and east (random walk)"),
    ("egnss", 3, "ned", "m", "GNSS position error, NED (first-order Gauss-Markov)"),
)
_S, NX = offsets(STATE_LAYOUT)
IR, IV, IA, IBG, IBA = _S["dr"], _S["dv"], _S["phi"], _S["bg"], _S["ba"]
IBB, IHI, IDD, IW, IGP = _S["b_baro"], _S["bmag"], _S["d_decl"], _S["wind"], _S["egnss"]
NCORE = IBB  # navigation + IMU bias states: dense transition
STATE_NAMES = tuple(f"{name}_{ax}" if ax else name for name, _n, axes, _u, _d in STATE_LAYOUT
                    for ax in (axes or ("",)))

# ---- accumulator (per covariance interval, per aid window) ---------------------------------
N_VRING = 256  # epochs of velocity increments kept for a GNSS velocity latency (2.56 s at 100 Hz)
# blocks reset together are contiguous: FN..C, AS..AN, LF..LCMP
ACC_LAYOUT = (
    ("T", 1, "s: time accumulated since the last propagation"),
    ("FN", 3, "m/s: Σ C·Δv (∫ f^n dt)"),
    ("C", 9, "s: Σ C·dt (row-major)"),
    ("BS", 1, "m: residual of the latest baro sample"),
    ("BN", 1, "1 if a baro sample is pending"),
    ("MS", 1, "rad: Σ magnetic declination residuals"),
    ("MH", 3, "rad/nT: Σ hard-iron rows of H"),
    ("MN", 1, "number of magnetometer samples"),
    ("AS", 1, "m/s: residual of the latest airspeed sample"),
    ("AU", 5, "its H row (δv 3, wind 2)"),
    ("AN", 1, "1 if an airspeed sample is pending"),
    ("TIME", 1, "s: filter time"),
    ("LGV", 1, "s: time of the last GNSS velocity sample"),
    ("MT", 1, "s: time accumulated since the last magnetometer update"),
    ("BAGE", 1, "s: age of the latest baro sample"),
    ("LF", 3, "m/s: Σ C·Δv over the levelling interval"),
    ("LC", 6, "s: Σ C·dt, rows north and east"),
    ("LA", 3, "m/s: Σ C·(ω × v_air)·dt, the turn's centripetal acceleration"),
    ("LT", 1, "s: time accumulated since the last levelling update"),
    ("LW", 1, "rad: Σ |Δθ| over that interval"),
    ("LNE", 1, "epochs in that interval"),
    ("LCMP", 1, "of which with the centripetal term known"),
    ("LVA", 1, "m/s: latest true airspeed (NaN: none yet)"),
    ("SC", 9, "noise scales of the adapted aids (R = scale·R_nominal), slots S_*"),
    ("SCN", 9, "number of innovations each scale has seen"),
    ("RJ0", N_AIDS, "s: time the current run of rejects of each aid began (NaN: none)"),
    ("STAT", 1, "aid status bits: bit i = aid i rejected for longer than K_REJT"),
    ("SCM", 9, "median-matched noise scales of the adapted aids, slots S_* (core._adapt)"),
    ("SCF", 6, "scales of the per-fix accuracies of an adapted GNSS aid (R = max(1, scale)·σ_fix²), "
               "position N/E/D then velocity N/E/D (core._adapt_fix)"),
    ("SCFN", 6, "number of innovations each per-fix scale has seen"),
    ("GLS", 2, "s: time of the last GNSS position / velocity sample (NaN: none yet)"),
    ("GLI", 2, "s: their regular interval (NaN: not known yet)"),
    ("VRH", 1, "next slot of the velocity-increment ring (GNSS velocity latency, gnss._velocity_back)"),
    ("VRN", 1, "epochs recorded in the ring (≤ N_VRING)"),
    ("VRT", N_VRING, "s: the ring's epoch lengths"),
    ("VRV", 3 * N_VRING, "m/s: the ring's NED velocity increments of the mechanisation (3 per slot)"),
    ("SCV", 3, "scales of an adapted GNSS velocity's per-sample variance (R = scale·σ_w², the fixes "
               "taken as white; core._adapt_white), N/E/D: the R of a fix long after the previous one"),
    ("SCVN", 3, "number of innovations each has seen"),
)
_A, N_ACC = offsets(ACC_LAYOUT)
A_T, A_FN, A_C, A_BS, A_BN, A_MS, A_MH, A_MN = (_A[k] for k in ("T", "FN", "C", "BS", "BN", "MS", "MH", "MN"))
A_AS, A_AU, A_AN, A_TIME, A_LGV, A_MT, A_BAGE = (_A[k] for k in ("AS", "AU", "AN", "TIME", "LGV", "MT", "BAGE"))
A_LF, A_LC, A_LA, A_LT, A_LW, A_LNE, A_LCMP, A_LVA = (
    _A[k] for k in ("LF", "LC", "LA", "LT", "LW", "LNE", "LCMP", "LVA"))
A_SC, A_SCN, A_RJ0, A_STAT, A_SCM = _A["SC"], _A["SCN"], _A["RJ0"], _A["STAT"], _A["SCM"]
A_SCF, A_SCFN, A_GLS, A_GLI = _A["SCF"], _A["SCFN"], _A["GLS"], _A["GLI"]
A_VRH, A_VRN, A_VRT, A_VRV = _A["VRH"], _A["VRN"], _A["VRT"], _A["VRV"]
A_SCV, A_SCVN = _A["SCV"], _A["SCVN"]
F_GP, F_GV = 0, 3  # per-fix scale slots (A_SCF + slot): GNSS position N/E/D, velocity N/E/D

# ---- slots of the adapted noise scales (A_SC + slot) ---------------------------------------
SC_LAYOUT = (("gnss_pos", 3), ("gnss_vel", 3), ("baro", 1), ("mag", 1), ("airspeed", 1))
_SCO, N_SC = offsets(SC_LAYOUT)
S_GP, S_GV, S_BARO, S_MAG, S_TAS = (_SCO[k] for k in ("gnss_pos", "gnss_vel", "baro", "mag", "airspeed"))
assert N_SC == 9 == dict((n, s) for n, s, *_ in ACC_LAYOUT)["SC"]

# ---- parameters -----------------------------------------------------------------------------
PAR_LAYOUT = (
    ("TCOV", 1, "s: covariance interval"),
    ("ARW", 3, "rad/√s: gyro white noise"),
    ("VRW", 3, "m/s/√s: accel white noise"),
    ("QBG", 3, "(rad/s)²/s: gyro bias RW PSD"),
    ("QBA", 3, "(m/s²)²/s: accel bias RW PSD"),
    ("QBB", 1, "m²/s: baro bias RW PSD"),
    ("QHI", 1, "nT²/s: hard iron RW PSD"),
    ("QDD", 1, "rad²/s: declination error RW PSD"),
    ("QW", 1, "(m/s)²/s: wind RW PSD"),
    ("GP_TAU", 1, "s: GNSS position GM correlation time (≤ 0: no GM)"),
    ("GP_SIG", 3, "m: GNSS position GM σ"),
    ("GP_W", 3, "m: GNSS position white σ"),
    ("GV_W", 3, "m/s: GNSS velocity white σ"),
    ("GV_GM", 3, "m/s: GNSS velocity correlated σ"),
    ("GV_TAU", 1, "s: its correlation time"),
    ("BARO", 1, "m: baro white σ per sample"),
    ("MAG", 1, "nT: magnetometer white σ per axis per sample"),
    ("MAGSC", 1, "nT per unit of the magnetometer input"),
    ("MAGINT", 1, "s: magnetometer update interval"),
    ("TAS", 1, "m/s: airspeed white σ per sample"),
    ("TASMIN", 1, "m/s: minimum airspeed for an update"),
    ("GATE3", 1, "χ²(3) gate"),
    ("GATE1", 1, "χ²(1) gate"),
    ("MAXREJ", 1, "consecutive rejects after which the aid's state is re-examined"),
    ("USE", N_AIDS, "per aid: 1 = enabled"),
    ("LVLINT", 1, "s: levelling update interval"),
    ("LVLSIG", 1, "m/s²: unmodelled acceleration 1σ per horizontal axis"),
    ("LVLDEV", 1, "m/s²: skip levelling when |mean specific force| − g exceeds this"),
    ("LVLRATE", 1, "rad/s: ... or, without airspeed, when the mean rotation rate exceeds this"),
    ("GATE2", 1, "χ²(2) gate"),
    ("DD_TAU", 1, "s: declination error GM correlation time (≤ 0: random walk K_QDD)"),
    ("DD_SIG", 1, "rad: its steady-state σ"),
    ("ADAPT", N_AIDS, "per aid: 1 = estimate its noise from the innovations"),
    ("ADA", 1, "smallest weight of the exponential innovation average"),
    ("ADFL", 1, "floor of an adapted scale (R ≥ floor·R_nominal)"),
    ("REJT", 1, "s: an aid rejected for longer than this sets its status bit"),
    ("VRST", 1, "1 = velocity reset of the covariance at each feedback (core._velocity_reset)"),
    ("ADMED", 9, "per noise slot S_*: 1 = the applied scale is the median-matched one (core._adapt)"),
    ("FIXCHK", 1, "1 = the per-fix accuracies of an adapted aid are checked against the innovations"),
    ("GVLAT", 1, "s: latency of the GNSS velocity (0: none; gnss.update_velocity)"),
)
_K, N_PAR = offsets(PAR_LAYOUT)
(K_TCOV, K_ARW, K_VRW, K_QBG, K_QBA, K_QBB, K_QHI, K_QDD, K_QW, K_GP_TAU, K_GP_SIG, K_GP_W, K_GV_W,
 K_GV_GM, K_GV_TAU, K_BARO, K_MAG, K_MAGSC, K_MAGINT, K_TAS, K_TASMIN, K_GATE3, K_GATE1, K_MAXREJ,
 K_USE, K_LVLINT, K_LVLSIG, K_LVLDEV, K_LVLRATE, K_GATE2, K_DD_TAU, K_DD_SIG, K_ADAPT, K_ADA, K_ADFL,
 K_REJT, K_VRST, K_ADMED, K_FIXCHK, K_GVLAT) = (_K[e[0]] for e in PAR_LAYOUT)

# ---- counters (int64) --------------------------------------------------------------------------
CNT_LAYOUT = (
    ("UPD", N_AIDS, "updates per aid"),
    ("REJ", N_AIDS, "rejects per aid (sensorless aids: also the windows found moving)"),
    ("CONS", N_AIDS, "consecutive rejects per aid"),
    ("RST", N_AIDS, "widenings after a run of rejects per aid (state re-examined)"),
)
_C, N_CNT = offsets(CNT_LAYOUT)
C_UPD, C_REJ, C_CONS, C_RST = _C["UPD"], _C["REJ"], _C["CONS"], _C["RST"]

# ---- sigma vector: σ_n, σ_e, σ_d, σ_vn, σ_ve, σ_vd, σ_roll, σ_pitch, σ_heading, bias σ (6)
N_SIG = 15
N_SIG_NAV = 9  # of which the navigation 1σ (the rest: the fused IMU biases)
N_BIAS = 6  # fused gyro (3) then accelerometer (3) bias estimates

# ---- numerical guards ------------------------------------------------------------------------------
EPOCH_TOL = 1e-9  # s: an interval counts as complete this close to its length (float sums of dt)
COS_PITCH_MIN = 1e-6  # cos(pitch) floor of the Euler-angle Jacobian (gimbal lock)
SMALL_ANGLE2 = 1e-8  # rad²: below this, the rotation-vector quaternion from its series
N_SPARSE = 8  # non-zeros a sparse measurement row can hold
