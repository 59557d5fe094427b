"""The GNSS velocity's latency, measured from the fixes themselves (``redins nav``).

A receiver's velocity is not always the velocity at its time tag: RTKLIB's, for one, is
the backward difference of its positions, the mean velocity over the last fix interval,
i.e. the velocity half an interval earlier. Given as is, such fixes disagree with the
positions by the acceleration × the latency (13-14 cm/s in a car's turns at 4 Hz against a
stated σ of 4 cm/s), and a filter that believes both is pulled off one by the other
(``docs/ekf.md``, "The GNSS velocity's latency").

The positions tell the latency without any filter: their central difference
c_k = (p_{k+1} − p_{k−1})/(t_{k+1} − t_{k−1}) is the velocity at t_k (to second order in
the interval), so the velocity fix v_k − c_k ≈ −L·a_k, with a_k the acceleration, taken
from the velocity fixes' own central difference (they share the latency, and are less
noisy than the positions' second difference). L is the least-squares slope, refitted once
without the residuals beyond 5 robust σ (the fixes around a jump, an outage); its
standard error is the residuals' robust σ over √Σa². With 5 m fixes the central difference
carries 18 m/s of noise at 5 Hz and the error of L is a second or more: nothing is
applied; with RTK's 1 cm the error is milliseconds. The acceleration of the velocity fixes
is that of t_k − L: it is moved to t_k with the latency of the previous fit (four fits).
Noise in the velocities biases L towards 0 by the share of their differences' noise in
the accelerations' variance (errors in the variables; ≈ 2 % for 5 cm/s fixes at 5 Hz in
3 m/s² turns), never away from it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from redins.core import earth
from redins.core.median import median  # np.median imports numpy.ma: ≈ 12 ms of redins nav's start

MIN_TRIPLETS = 50
"""Fix triplets needed for an estimate."""
SIGNIFICANCE = 5.0
"""The latency is applied only where it exceeds this many standard errors ..."""
MIN_LATENCY_S = 0.01
"""... and this many seconds (10 ms at 3 m/s² is 3 cm/s, below a receiver's velocity noise)."""
MAX_LATENCY_S = 2.0
"""The filter's limit (``EKFConfig.gnss_vel_latency``)."""


@dataclass(frozen=True)
class LatencyEstimate:
    """The GNSS velocity's latency measured from the fixes.

    Attributes
    ----------
    latency_s : float
        Least-squares latency L, s (> 0: the velocity is late); NaN when not measurable.
    se_s : float
        Its standard error, s (NaN when not measurable).
    n : int
        Fix triplets used (after the robust refit).
    applied : bool
        Whether L is significant (> SIGNIFICANCE·se and > MIN_LATENCY_S, ≤ MAX_LATENCY_S).
    why : str
        One line saying what was found and why it is or is not applied.
    """

    latency_s: float
    se_s: float
    n: int
    applied: bool
    why: str


def _ned_steps(lat, lon, alt):
    """NED displacement (m) from fix i to fix i+1, (n−1, 3): the local radii of each step."""
    la = 0.5 * (lat[1:] + lat[:-1])
    h = 0.5 * (alt[1:] + alt[:-1])
    rm, rn = earth.radii_array(la)
    dlon = (lon[1:] - lon[:-1] + math.pi) % (2.0 * math.pi) - math.pi
    return np.column_stack([(lat[1:] - lat[:-1]) * (rm + h), dlon * (rn + h) * np.cos(la), -(alt[1:] - alt[:-1])])


def gnss_velocity_latency(t, lat, lon, alt, vel) -> LatencyEstimate:
    """Measure the latency of GNSS velocity fixes against their positions.

    Parameters
    ----------
    t : array_like, shape (n,)
        Fix times, s, increasing (the fixes holding both a position and a velocity).
    lat, lon : array_like, shape (n,)
        Geodetic latitude and longitude, rad.
    alt : array_like, shape (n,)
        Height, m.
    vel : array_like, shape (n, 3)
        The fixes' velocity, NED, m/s.

    Returns
    -------
    LatencyEstimate
        The latency, its standard error, the triplets used and whether it is applied.
    """
    t = np.asarray(t, float)
    vel = np.asarray(vel, float).reshape(-1, 3)
    n = t.size
    if n < MIN_TRIPLETS + 2:
        return LatencyEstimate(math.nan, math.nan, 0, False, f"{n} fixes with position and velocity: too few "
                               f"to measure (≥ {MIN_TRIPLETS + 2})")
    dt = np.diff(t)
    step = float(median(dt))
    d = _ned_steps(np.asarray(lat, float), np.asarray(lon, float), np.asarray(alt, float))
    # triplets k−1, k, k+1 of regular intervals (within 10 % of the median, ≤ 1 s): the
    # central differences are then centred on t_k
    reg = (np.abs(dt - step) <= 0.1 * step) & (dt <= 1.0)
    ok = reg[:-1] & reg[1:]
    span = (dt[:-1] + dt[1:])[ok]
    tk = t[1:-1][ok]
    c = (d[:-1] + d[1:])[ok] / span[:, None]  # velocity at t_k from the positions
    # acceleration from the velocities' central difference: that of the time t_k − L
    a_tag = (vel[2:] - vel[:-2])[ok] / span[:, None]
    r = (vel[1:-1][ok] - c).ravel()
    if tk.size < MIN_TRIPLETS:
        return LatencyEstimate(math.nan, math.nan, int(tk.size), False,
                               f"{tk.size} regular triplets of fixes: too few to measure (≥ {MIN_TRIPLETS})")
    lat_s, se, used = 0.0, math.nan, 0
    keep = np.isfinite(r) & np.isfinite(a_tag.ravel())
    for it in range(4):
        # the acceleration at t_k is the velocities' at the tag t_k + L (L from the last
        # fit: a turn's entry and exit would otherwise be compared L apart); then least
        # squares, and from the second fit on without the residuals beyond 5 robust σ
        a = np.column_stack([np.interp(tk + lat_s, tk, a_tag[:, j]) for j in range(3)]).ravel()
        rr, aa = r[keep], a[keep]
        saa = float(aa @ aa)
        if saa <= 0.0 or rr.size < MIN_TRIPLETS:
            return LatencyEstimate(math.nan, math.nan, int(rr.size) // 3, False,
                                   "the fixes show no acceleration: the latency is not measurable")
        lat_s = -float(rr @ aa) / saa
        res = r + lat_s * a
        sig = 1.4826 * float(median(np.abs(res[keep] - median(res[keep]))))
        se = sig / math.sqrt(saa)
        used = int(keep.sum()) // 3
        keep = np.isfinite(res) & (np.abs(res) <= 5.0 * max(sig, 1e-12))
        if not math.isfinite(lat_s) or abs(lat_s) > 10.0:
            break
    applied = bool(lat_s > SIGNIFICANCE * se and MIN_LATENCY_S < lat_s <= MAX_LATENCY_S)
    what = (f"{lat_s:.4g} ± {se:.2g} s (the velocity against the central difference of the positions, "
            f"{used} fix triplets)")
    if applied:
        why = what
    elif lat_s > MAX_LATENCY_S:
        why = f"{what}: beyond the filter's {MAX_LATENCY_S:g} s, not applied; give [gnss] vel_latency_s"
    elif lat_s <= SIGNIFICANCE * se:
        why = f"{what}: not significant, none applied"
    else:
        why = f"{what}: below {MIN_LATENCY_S:g} s, none applied"
    return LatencyEstimate(lat_s, se, used, applied, why)
