"""Irregular sensor samples → the fixed epoch grid of the generic sensor log.

Autopilot logs timestamp every sample; the intervals jitter, samples are dropped, the
logger pauses, and the instances of a multi-IMU board run on their own clocks. The
generic log (``shared/CONVENTIONS.md``) needs one row per epoch with the MEAN rate /
specific force over the epoch ``(T_{j-1}, T_j]`` (so that ``value·dt`` is the increment).
This module does that explicitly, by integrating, never by point interpolation:

* **interval samples** (``kind="interval"``): sample k is the mean over its own interval
  ``(t_k − d_k, t_k]`` (PX4 ``sensor_combined``: gyro_rad = ∫ω dt / integral_dt; integrated
  delta angles). The rate is taken piecewise constant over each interval; the cumulative
  integral F(t) is then piecewise linear and F(T_j) − F(T_{j−1}) is exact for that model.
* **point samples** (``kind="point"``): sample k is the instantaneous (filtered) value at
  t_k (PX4 ``sensor_gyro``/``sensor_accel``, ArduPilot ``IMU``). The rate is the linear
  interpolant between samples; F(t) is its exact (piecewise quadratic) integral.

Epoch mean = (F(T_j) − F(T_{j−1})) / (covered length of the epoch). Time not covered by
data — before the first sample, after the last, or inside a gap longer than ``max_gap``
(default 3 × the median sample interval) — does not count; an epoch less than
``min_coverage`` covered (default 0.5) is NaN ("no sample this epoch").

Aiding samples (GNSS fixes, barometer, magnetometer, airspeed) are not averaged: each
sample is placed in the epoch that contains its time (:func:`place_samples`), NaN in the
others; the time quantisation is at most one epoch.

:func:`timing_report` reports rate, jitter and gaps of a time stamp series.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["TimingReport", "timing_report", "epoch_grid", "mean_over_epochs", "place_samples"]


@dataclass
class TimingReport:
    """Timing of one sample stream: n samples over ``span_s``; ``rate_hz`` = 1/median
    interval; jitter = standard deviation and maximum absolute deviation of the
    intervals from the median (gaps excluded); gaps = intervals longer than
    ``gap_factor`` × median (count, longest, total time); ``non_increasing`` = samples
    whose time does not increase (dropped).

    Attributes
    ----------
    name : str
        The stream.
    n : int
        Samples.
    span_s, dt_median_s : float
        Time spanned and median interval, s.
    rate_hz : float
        1 / median interval, Hz.
    jitter_std_s, jitter_max_s : float
        Std and largest absolute deviation of the intervals from the median, s.
    n_gaps : int
        Intervals longer than ``gap_factor`` × median.
    max_gap_s, gap_time_s : float
        Longest gap and total gap time, s.
    non_increasing : int
        Samples whose time does not increase.
    gap_factor : float
        The gap threshold, in median intervals.
    """

    name: str
    n: int
    span_s: float
    rate_hz: float
    dt_median_s: float
    jitter_std_s: float
    jitter_max_s: float
    n_gaps: int
    max_gap_s: float
    gap_time_s: float
    non_increasing: int
    gap_factor: float = 1.5

    def as_dict(self) -> dict:
        """The report as a plain dict.

        Returns
        -------
        dict
            The fields by name.
        """
        return asdict(self)

    def line(self) -> str:
        """The report as one line.

        Returns
        -------
        str
            One human-readable line.
        """
        return (f"{self.name}: {self.n} samples, {self.rate_hz:.2f} Hz, jitter {1e6 * self.jitter_std_s:.0f} µs rms"
                f" ({1e6 * self.jitter_max_s:.0f} µs max), {self.n_gaps} gaps"
                + (f" (longest {1e3 * self.max_gap_s:.1f} ms, total {self.gap_time_s:.3f} s)" if self.n_gaps else "")
                + (f", {self.non_increasing} non-increasing stamps dropped" if self.non_increasing else ""))


def timing_report(t, name: str = "", gap_factor: float = 1.5) -> TimingReport:
    """Rate, jitter and gaps of the sample times ``t`` (s).

    Parameters
    ----------
    t : array_like, shape (n,)
        Sample times, s.
    name : str, optional
        The stream's name.
    gap_factor : float, optional
        Intervals longer than this × median are gaps.

    Returns
    -------
    TimingReport
        Rate, jitter and gaps.
    """
    t = np.asarray(t, dtype=float)
    n = int(t.size)
    if n < 2:
        return TimingReport(name, n, 0.0, float("nan"), float("nan"), float("nan"), float("nan"), 0, 0.0, 0.0, 0,
                            gap_factor)
    d = np.diff(t)
    bad = int(np.sum(d <= 0))
    d = d[d > 0]
    med = float(np.median(d)) if d.size else float("nan")
    gap = d > gap_factor * med
    dev = d[~gap] - med
    return TimingReport(
        name=name, n=n, span_s=float(t[-1] - t[0]), rate_hz=1.0 / med if med > 0 else float("nan"),
        dt_median_s=med, jitter_std_s=float(np.sqrt(np.mean(dev**2))) if dev.size else 0.0,
        jitter_max_s=float(np.max(np.abs(dev))) if dev.size else 0.0,
        n_gaps=int(gap.sum()), max_gap_s=float(d[gap].max()) if gap.any() else 0.0,
        gap_time_s=float(np.sum(d[gap])) if gap.any() else 0.0, non_increasing=bad, gap_factor=gap_factor)


def clean_times(t, *arrays):
    """Drop samples whose time does not strictly increase (duplicates, steps back);
    returns (t, arrays...) with the kept rows."""
    t = np.asarray(t, dtype=float)
    keep = np.ones(t.size, bool)
    last = -np.inf
    for i, ti in enumerate(t):  # a running maximum: a step back drops every sample until time passes it again
        if not ti > last:
            keep[i] = False
        else:
            last = ti
    return (t[keep],) + tuple(np.asarray(a)[keep] for a in arrays)


def epoch_grid(t_start: float, t_end: float, rate_hz: float) -> np.ndarray:
    """Epoch boundaries T_0 < T_1 < … < T_m = T_0 + m/rate ≤ t_end (s): row j of the log
    (j ≥ 1) covers (T_{j−1}, T_j]; row 0 is the initial epoch at T_0.

    Parameters
    ----------
    t_start, t_end : float
        Time span, s.
    rate_hz : float
        Epoch rate, Hz.

    Returns
    -------
    ndarray, shape (m+1,)
        The epoch boundaries, s.
    """
    if not rate_hz > 0:
        raise ValueError("rate_hz must be positive")
    dt = 1.0 / float(rate_hz)
    m = int(math.floor((t_end - t_start) / dt + 1e-9))
    if m < 1:
        raise ValueError(f"the data span {t_end - t_start:.4f} s is shorter than one epoch ({dt:.4f} s)")
    return t_start + dt * np.arange(m + 1)


def _segments(t, kind, dt_first, max_gap):
    """Knots of the covered segments: for interval samples, segment k = (t_k − d_k, t_k]
    with d_k = t_k − t_{k−1} (d_0 = dt_first); for point samples, segment k = (t_k, t_{k+1}].
    A segment longer than max_gap is not covered."""
    if kind == "interval":
        lo = np.concatenate(([t[0] - dt_first], t[:-1]))
        hi = t.copy()
    else:
        lo, hi = t[:-1], t[1:]
    ok = (hi - lo) <= max_gap
    return lo, hi, ok


def mean_over_epochs(t, values, edges, *, kind: str = "interval", dt_first: float | None = None,
                     max_gap: float | None = None, min_coverage: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Mean of a rate-like signal over each epoch (T_{j−1}, T_j] of ``edges`` (m+1,).

    t (n,) sample times, strictly increasing (see :func:`clean_times`); values (n,) or
    (n, C), NaN allowed (that sample's segment is then not covered for that channel);
    kind "interval" or "point" (module docstring); dt_first: length of the first
    interval sample's interval (default: the median interval). Returns (means (m, C),
    coverage (m, C) ∈ [0, 1]: fraction of the epoch covered by data).

    Parameters
    ----------
    t : ndarray, shape (n,)
        Sample times, s, strictly increasing.
    values : ndarray, shape (n,) or (n, C)
        Samples (NaN allowed).
    edges : ndarray, shape (m+1,)
        Epoch boundaries, s (:func:`epoch_grid`).
    kind : str, optional
        ``"interval"`` or ``"point"``.
    dt_first : float, optional
        Interval of the first sample, s.
    max_gap : float, optional
        Longest interval bridged, s.
    min_coverage : float, optional
        Least covered fraction of an epoch for a mean.

    Returns
    -------
    means : ndarray, shape (m, C)
        Mean per epoch, the unit of ``values``.
    coverage : ndarray, shape (m, C)
        Fraction of each epoch covered, in [0, 1].
    """
    t = np.asarray(t, dtype=float)
    v = np.asarray(values, dtype=float)
    one = v.ndim == 1
    if one:
        v = v[:, None]
    T = np.asarray(edges, dtype=float)
    m = T.size - 1
    C = v.shape[1]
    out = np.full((m, C), np.nan)
    cov = np.zeros((m, C))
    if t.size < (1 if kind == "interval" else 2):
        return (out[:, 0], cov[:, 0]) if one else (out, cov)
    if kind not in ("interval", "point"):
        raise ValueError("kind must be 'interval' or 'point'")
    med = float(np.median(np.diff(t))) if t.size > 1 else (dt_first or 0.0)
    if dt_first is None:
        dt_first = med
    if max_gap is None:
        max_gap = 3.0 * med if med > 0 else np.inf
    lo, hi, ok_seg = _segments(t, kind, dt_first, max_gap)
    L = hi - lo
    for c in range(C):
        x = v[:, c]
        if kind == "interval":
            ok = ok_seg & np.isfinite(x)
            area = np.where(ok, x * L, 0.0)
            slope0 = np.where(ok, x, 0.0)
            slope1 = slope0
        else:
            ok = ok_seg & np.isfinite(x[:-1]) & np.isfinite(x[1:])
            a, b = np.where(ok, x[:-1], 0.0), np.where(ok, x[1:], 0.0)
            area = 0.5 * (a + b) * L
            slope0, slope1 = a, b
        okf = ok.astype(float)
        # cumulative integral F and covered length G at the segment starts
        F0 = np.concatenate(([0.0], np.cumsum(area)))
        G0 = np.concatenate(([0.0], np.cumsum(okf * L)))
        FT = _cum_at(T, lo, hi, L, F0, G0, slope0, slope1, okf, kind)
        F, G = FT
        dF = np.diff(F)
        dG = np.diff(G)
        dT = np.diff(T)
        frac = dG / dT
        cov[:, c] = np.clip(frac, 0.0, 1.0)
        good = frac >= min_coverage
        out[good, c] = dF[good] / dG[good]
    if one:
        return out[:, 0], cov[:, 0]
    return out, cov


def _cum_at(T, lo, hi, L, F0, G0, s0, s1, okf, kind):
    """Cumulative integral F and covered length G at the times T (segments are disjoint
    and ordered; between segments nothing accumulates)."""
    k = np.searchsorted(lo, T, side="right") - 1  # last segment starting at or before T
    F = np.empty(T.size)
    G = np.empty(T.size)
    before = k < 0
    F[before] = 0.0
    G[before] = 0.0
    kk = np.clip(k, 0, lo.size - 1)
    tau = np.clip(T - lo[kk], 0.0, L[kk])  # time into segment (capped at its end)
    with np.errstate(invalid="ignore", divide="ignore"):
        if kind == "interval":
            part = s0[kk] * tau
        else:
            frac = np.where(L[kk] > 0, tau / L[kk], 0.0)
            part = s0[kk] * tau + 0.5 * (s1[kk] - s0[kk]) * frac * tau
    F[~before] = (F0[kk] + part * okf[kk])[~before]
    G[~before] = (G0[kk] + tau * okf[kk])[~before]
    return F, G


def place_samples(t, values, edges, how: str = "last") -> np.ndarray:
    """Put each sample into the epoch (T_{j−1}, T_j] containing its time: (m+1, C) rows
    aligned with the log rows (row 0 = T_0 takes samples at exactly T_0), NaN where the
    epoch holds no sample. ``how``: "last" keeps the latest sample of an epoch, "mean"
    averages them.

    Parameters
    ----------
    t : ndarray, shape (n,)
        Sample times, s.
    values : ndarray, shape (n,) or (n, C)
        Samples.
    edges : ndarray, shape (m+1,)
        Epoch boundaries, s.
    how : str, optional
        ``"last"`` or ``"mean"``.

    Returns
    -------
    ndarray, shape (m+1, C)
        The samples on the log rows, NaN where none.
    """
    t = np.asarray(t, dtype=float)
    v = np.asarray(values, dtype=float)
    one = v.ndim == 1
    if one:
        v = v[:, None]
    T = np.asarray(edges, dtype=float)
    out = np.full((T.size, v.shape[1]), np.nan)
    j = np.searchsorted(T, t, side="left")  # T[j-1] < t <= T[j]
    inside = (j >= 0) & (j < T.size) & (t >= T[0])
    j, vv = j[inside], v[inside]
    if how == "last":
        for c in range(v.shape[1]):
            ok = np.isfinite(vv[:, c])
            out[j[ok], c] = vv[ok, c]  # later samples overwrite earlier ones (t increasing)
    elif how == "mean":
        for c in range(v.shape[1]):
            ok = np.isfinite(vv[:, c])
            s = np.bincount(j[ok], weights=vv[ok, c], minlength=T.size)
            n = np.bincount(j[ok], minlength=T.size)
            out[n > 0, c] = s[n > 0] / n[n > 0]
    else:
        raise ValueError("how must be 'last' or 'mean'")
    return out[:, 0] if one else out
