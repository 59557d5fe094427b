"""Statistics of Monte Carlo campaigns: the "2σ" figure, its sampling interval, and
bootstrap intervals of ratios between configurations.

Definitions (``docs/evaluation.md``):

* **2σ figure** of an error e: the 95th percentile of |e| over the pooled samples
  (runs × evaluation epochs). For a zero-mean normal error it equals 1.95996·σ, the
  "2σ" of a datasheet; it makes no normality assumption.
* its **sampling interval**: the distribution-free order-statistic interval of a
  quantile (the number of samples below the true quantile is binomial).
* **ratio** of two configurations (reference / other) and its **bootstrap interval**:
  the runs are resampled with replacement, *paired* (a resampled run brings every
  configuration's values of that seed, so the correlations through the shared flight and
  aiding are kept), B times; the percentile interval of the B ratios.
* **whole-flight 2σ**: the same percentile over every stored epoch of every run,
  accumulated run by run in a log-spaced histogram (:class:`PooledQuantile`) so memory
  does not grow with the number of runs; its bootstrap uses multinomial run weights
  drawn up front and applied as the runs stream past.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import stats as _st
from redins.core import lazy

special = lazy.module("scipy.special")

__all__ = [
    "P2S",
    "Z2S",
    "two_sigma",
    "nan_quantile_rows",
    "quantile_ci",
    "Ratio",
    "bootstrap_ratio",
    "bootstrap_weights",
    "PooledQuantile",
    "binomial_interval",
    "log_rms_rows",
    "normal_log_rms_bias",
    "sigma_log",
    "two_sigma_log",
    "LogRatio",
    "paired_log_ratio",
    "log_ratio_from_logs",
    "sigma_from_logs",
    "heavy_tailed_pairs",
    "coverage_of",
    "log_ratio_coverage",
]

P2S = 0.95
"""Probability content of the "2σ" figure: the 95th percentile of |e|."""
Z2S = float(_st.norm.ppf(0.5 + P2S / 2.0))
"""1.95996: the 95th percentile of |e| of a zero-mean normal error, in σ."""


def nan_quantile_rows(a: np.ndarray, p: float) -> np.ndarray:
    """p-quantile of each row of a 2-D array, NaN ignored (numpy's default 'linear'
    definition), vectorised: rows are sorted (NaN last) and interpolated at p·(n−1).

    Parameters
    ----------
    a : array_like, shape (R, n)
        R rows of n values, any unit; NaN marks a missing value.
    p : float
        Probability of the quantile, in [0, 1].

    Returns
    -------
    ndarray, shape (R,)
        The p-quantile of each row's non-NaN values, unit of ``a``; NaN for a row with
        none (and for every row when n = 0).
    """
    a = np.asarray(a, dtype=float)
    if not np.isnan(a).any():
        return np.quantile(a, p, axis=1) if a.shape[1] else np.full(a.shape[0], np.nan)
    s = np.sort(a, axis=1)
    n = np.sum(np.isfinite(s), axis=1)
    pos = p * np.maximum(n - 1, 0)
    lo = np.floor(pos).astype(np.int64)
    hi = np.minimum(lo + 1, np.maximum(n - 1, 0))
    rows = np.arange(a.shape[0])
    frac = pos - lo
    out = s[rows, lo] + frac * (s[rows, hi] - s[rows, lo])
    out[n == 0] = np.nan
    return out


def two_sigma(x, axis=None) -> np.ndarray | float:
    """The 2σ figure: 95th percentile of |x| (NaN ignored; NaN if nothing is finite).
    ``axis=None`` pools every value; otherwise the percentile along that axis.

    Parameters
    ----------
    x : array_like
        Error values, any shape and unit.
    axis : int, optional
        Axis along which the percentile is taken; None (default) pools every value.

    Returns
    -------
    float or ndarray
        The 95th percentile (:data:`P2S`) of |x|, unit of ``x``: a float for
        ``axis=None``, else an array of ``x``'s shape without ``axis``.
    """
    a = np.abs(np.asarray(x, dtype=float))
    if axis is None:
        return float(nan_quantile_rows(a.reshape(1, -1), P2S)[0])
    a = np.moveaxis(a, axis, -1)
    shp = a.shape[:-1]
    return nan_quantile_rows(a.reshape(-1, a.shape[-1]), P2S).reshape(shp)


def quantile_ci(x, p: float = P2S, level: float = 0.95) -> tuple[float, float]:
    """Distribution-free interval for the p-quantile of |x| from the order statistics:
    (x_(l), x_(u)) with l, u the binomial(n, p) quantiles, coverage ≥ ``level`` (NaN
    where the sample is too small for that coverage).

    Parameters
    ----------
    x : array_like
        Samples, any shape and unit (flattened; non-finite values dropped).
    p : float, default :data:`P2S`
        Probability of the quantile.
    level : float, default 0.95
        Coverage of the interval.

    Returns
    -------
    (lo, hi) : tuple of float
        Order statistics of |x| bounding the p-quantile, unit of ``x``; (NaN, NaN) when
        no value is finite, and either bound NaN where its order statistic falls
        outside the sample.
    """
    a = np.sort(np.abs(np.asarray(x, dtype=float).ravel()))
    a = a[np.isfinite(a)]
    n = a.size
    if n == 0:
        return math.nan, math.nan
    alpha = 1.0 - level
    lo = int(_st.binom.ppf(alpha / 2.0, n, p))  # P(B ≤ lo) ≥ α/2 → use x_(lo) (1-based)
    hi = int(_st.binom.ppf(1.0 - alpha / 2.0, n, p)) + 1
    lo_v = a[lo - 1] if lo >= 1 else math.nan
    hi_v = a[hi - 1] if hi <= n else math.nan
    return float(lo_v), float(hi_v)


def binomial_interval(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Clopper-Pearson interval of a binomial proportion k/n.

    Parameters
    ----------
    k : int
        Successes, 0 ≤ k ≤ n.
    n : int
        Trials.
    level : float, default 0.95
        Two-sided confidence level.

    Returns
    -------
    (lo, hi) : tuple of float
        Bounds of the proportion, in [0, 1] (lo = 0 for k = 0, hi = 1 for k = n).
    """
    a = 1.0 - level
    lo = 0.0 if k == 0 else float(_st.beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(_st.beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


@dataclass
class Ratio:
    """A ratio of two 2σ figures (reference / other) with its bootstrap interval.

    Attributes
    ----------
    value : float
        The ratio on the whole sample (NaN where the other figure is not > 0).
    lo, hi : float
        Percentile-bootstrap interval of the ratio (NaN where none could be formed).
    n_runs : int
        Runs (the resampling unit) behind the ratio.
    n_boot : int
        Bootstrap resamples drawn (0 when none was).
    """

    value: float
    lo: float
    hi: float
    n_runs: int
    n_boot: int

    def contains(self, x: float) -> bool:
        """Whether x lies in the closed interval [lo, hi].

        Parameters
        ----------
        x : float
            A ratio, e.g. the paper's.

        Returns
        -------
        bool
            lo ≤ x ≤ hi (False when the interval is NaN).
        """
        return bool(self.lo <= x <= self.hi)

    def fmt(self, digits: int = 2) -> str:
        """The ratio and its interval as text.

        Parameters
        ----------
        digits : int, default 2
            Decimals of each number.

        Returns
        -------
        str
            ``"v [lo, hi]"``, or ``"–"`` when the value is not finite.
        """
        if not math.isfinite(self.value):
            return "–"
        return f"{self.value:.{digits}f} [{self.lo:.{digits}f}, {self.hi:.{digits}f}]"


def bootstrap_weights(n_runs: int, n_boot: int, seed: int = 0) -> np.ndarray:
    """(n_boot, n_runs) multinomial multiplicities: how often each run appears in each
    bootstrap resample (rows sum to n_runs).

    Parameters
    ----------
    n_runs : int
        Runs per resample (drawn with replacement from n_runs).
    n_boot : int
        Bootstrap resamples.
    seed : int, default 0
        Seed of the numpy generator (the same seed gives the same weights).

    Returns
    -------
    ndarray of int32, shape (n_boot, n_runs)
        Multiplicity of each run in each resample.
    """
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n_runs, size=(n_boot, n_runs))
    w = np.zeros((n_boot, n_runs), dtype=np.int32)
    np.add.at(w, (np.repeat(np.arange(n_boot), n_runs), idx.ravel()), 1)
    return w


def _resampled_q(a: np.ndarray, idx: np.ndarray, p: float) -> np.ndarray:
    """p-quantile of |a| over the runs picked by each row of idx; a (R, k)."""
    out = np.empty(idx.shape[0])
    step = max(1, int(2_000_000 // max(1, idx.shape[1] * a.shape[1])))
    aa = np.abs(a)
    for s in range(0, idx.shape[0], step):
        blk = aa[idx[s:s + step]].reshape(idx[s:s + step].shape[0], -1)
        out[s:s + step] = nan_quantile_rows(blk, p)
    return out


def bootstrap_ratio(ref, other, n_boot: int = 2000, level: float = 0.95, seed: int = 0,
                    p: float = P2S) -> Ratio:
    """Ratio q_p(|ref|)/q_p(|other|) with a paired percentile-bootstrap interval.

    Parameters
    ----------
    ref, other : array_like, shape (R, k) or (R,)
        R runs (the resampling unit, the same seeds in both), k values per run
        (evaluation epochs), the same unit in both; 1-D arrays are (R,).
    n_boot : int, default 2000
        Bootstrap resamples of the runs (the same run indices for both: paired).
    level : float, default 0.95
        Level of the percentile interval.
    seed : int, default 0
        Seed of the resampling.
    p : float, default :data:`P2S`
        Probability of the quantile compared.

    Returns
    -------
    Ratio
        value = q_p(|ref|)/q_p(|other|) over the pooled values (NaN if the other is
        not > 0); no interval (NaN) below 2 runs or with fewer than 10 finite
        resampled ratios.

    Raises
    ------
    ValueError
        ``ref`` and ``other`` have different numbers of runs.
    """
    a = np.asarray(ref, dtype=float)
    b = np.asarray(other, dtype=float)
    a = a.reshape(a.shape[0], -1)
    b = b.reshape(b.shape[0], -1)
    if a.shape[0] != b.shape[0]:
        raise ValueError("ref and other need the same runs (paired)")
    r = a.shape[0]
    qa = float(nan_quantile_rows(np.abs(a).reshape(1, -1), p)[0])
    qb = float(nan_quantile_rows(np.abs(b).reshape(1, -1), p)[0])
    value = qa / qb if qb > 0 else math.nan
    if r < 2:
        return Ratio(value, math.nan, math.nan, r, 0)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, r, size=(n_boot, r))
    ra = _resampled_q(a, idx, p)
    rb = _resampled_q(b, idx, p)
    with np.errstate(divide="ignore", invalid="ignore"):
        rat = ra / rb
    rat = rat[np.isfinite(rat)]
    if rat.size < 10:
        return Ratio(value, math.nan, math.nan, r, n_boot)
    lo, hi = np.quantile(rat, [(1 - level) / 2, 1 - (1 - level) / 2])
    return Ratio(value, float(lo), float(hi), r, n_boot)


class PooledQuantile:
    """Streaming pooled quantile of |x| over many runs, with a paired bootstrap.

    Memory: B × bins, whatever the number of runs. The quantile interpolates log-linearly
    inside a bin.

    Parameters
    ----------
    edges : ndarray, shape (bins + 1,)
        Increasing, positive bin edges (log-spaced from ``lo`` to ``hi`` by
        :meth:`log_edges`), unit of the values; values below the first edge count in the
        first bin, above the last in the last.
    weights : ndarray, shape (B, R), optional
        Run multiplicities (:func:`bootstrap_weights`) shared by every accumulator whose
        ratios are taken, or None (no bootstrap).
    """

    def __init__(self, edges: np.ndarray, weights: np.ndarray | None = None):
        self.edges = np.asarray(edges, dtype=float)
        nb = self.edges.size - 1
        self.hist = np.zeros(nb)
        self.w = weights
        self.bhist = None if weights is None else np.zeros((weights.shape[0], nb), dtype=np.float32)
        self.n = 0

    @staticmethod
    def log_edges(lo: float, hi: float, bins: int = 600) -> np.ndarray:
        """Log-spaced bin edges from ``lo`` to just above ``hi``.

        Parameters
        ----------
        lo : float
            Lowest edge, unit of the values (raised to 1e-300 if not positive).
        hi : float
            Highest value to resolve (raised to 10·lo if smaller).
        bins : int, default 600
            Number of bins.

        Returns
        -------
        ndarray, shape (bins + 1,)
            Geometric edges lo … hi·(1 + 1e-12).
        """
        lo = max(float(lo), 1e-300)
        hi = max(float(hi), lo * 10.0)
        return np.geomspace(lo, hi * (1 + 1e-12), bins + 1)

    def add(self, run: int, x) -> None:
        """Accumulate the values of one run (non-finite ones are skipped).

        Parameters
        ----------
        run : int
            Index of the run: its column of ``weights`` (unused without weights).
        x : array_like
            The run's values, any shape, unit of the edges; |x| is binned.
        """
        a = np.abs(np.asarray(x, dtype=float).ravel())
        a = a[np.isfinite(a)]
        if a.size == 0:
            return
        i = np.clip(np.searchsorted(self.edges, a, side="right") - 1, 0, self.hist.size - 1)
        h = np.bincount(i, minlength=self.hist.size).astype(float)
        self.hist += h
        self.n += a.size
        if self.bhist is not None:
            wr = self.w[:, run].astype(np.float32)
            nz = np.flatnonzero(h)
            self.bhist[:, nz] += wr[:, None] * h[nz][None, :].astype(np.float32)

    def _q(self, hist: np.ndarray, p: float) -> np.ndarray:
        h = np.atleast_2d(hist).astype(float)
        c = np.cumsum(h, axis=1)
        tot = c[:, -1:]
        target = p * tot
        j = np.argmax(c >= target, axis=1)
        rows = np.arange(h.shape[0])
        below = np.where(j > 0, c[rows, np.maximum(j - 1, 0)], 0.0)
        frac = np.where(h[rows, j] > 0, (target[:, 0] - below) / np.maximum(h[rows, j], 1e-300), 0.5)
        le, re = np.log(self.edges[j]), np.log(self.edges[j + 1])
        out = np.exp(le + np.clip(frac, 0, 1) * (re - le))
        out[tot[:, 0] <= 0] = np.nan
        return out

    def quantile(self, p: float = P2S) -> float:
        """The pooled p-quantile of |x| over every value added.

        Parameters
        ----------
        p : float, default :data:`P2S`
            Probability of the quantile.

        Returns
        -------
        float
            The quantile, unit of the values; NaN when nothing was added.
        """
        return float(self._q(self.hist, p)[0])

    def boot_quantiles(self, p: float = P2S) -> np.ndarray:
        """The p-quantile of each bootstrap resample.

        Parameters
        ----------
        p : float, default :data:`P2S`
            As :meth:`quantile`.

        Returns
        -------
        ndarray, shape (B,)
            One quantile per row of ``weights``, unit of the values.

        Raises
        ------
        ValueError
            The accumulator was made without bootstrap weights.
        """
        if self.bhist is None:
            raise ValueError("no bootstrap weights")
        return self._q(self.bhist, p)

    @staticmethod
    def ratio(ref: "PooledQuantile", other: "PooledQuantile", level: float = 0.95, p: float = P2S) -> Ratio:
        """Ratio of two accumulators' quantiles with the paired bootstrap interval.

        Parameters
        ----------
        ref, other : PooledQuantile
            Accumulators fed with the same runs and sharing the same ``weights``.
        level : float, default 0.95
            Level of the percentile interval.
        p : float, default :data:`P2S`
            Probability of the quantile.

        Returns
        -------
        Ratio
            value = ref.quantile(p) / other.quantile(p) (NaN if the other is not > 0);
            no interval (NaN) without weights on both, below 2 runs or with fewer than
            10 finite resampled ratios.
        """
        qa, qb = ref.quantile(p), other.quantile(p)
        value = qa / qb if qb > 0 else math.nan
        if ref.bhist is None or other.bhist is None:
            return Ratio(value, math.nan, math.nan, 0, 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            rat = ref.boot_quantiles(p) / other.boot_quantiles(p)
        rat = rat[np.isfinite(rat)]
        n_runs = ref.w.shape[1]
        if rat.size < 10 or n_runs < 2:
            return Ratio(value, math.nan, math.nan, n_runs, rat.size)
        lo, hi = np.quantile(rat, [(1 - level) / 2, 1 - (1 - level) / 2])
        return Ratio(value, float(lo), float(hi), n_runs, rat.size)


# =====================================================================================
# one statistic per evaluation class: log-RMS per run, a paired t interval on the log ratio
# =====================================================================================
#
# Why not the pooled P95 and its bootstrap: with 12-40 runs a tail quantile is set by a
# handful of samples (one long outage among short ones fills the top 5 % of a pool), and
# its percentile bootstrap under-covers. The run is the independent unit; on the log
# scale the per-run RMS of a class is close to normal whatever the tails of the errors,
# and the paired difference of two configurations' log-RMS (same seed: same flight, same
# aiding errors) has a small spread, so a t interval on it holds its level at these run
# counts (checked by :func:`log_ratio_coverage`, which the report quotes).


def log_rms_rows(a) -> tuple[np.ndarray, np.ndarray]:
    """Per-run log of the RMS of the finite values, and their count.

    Parameters
    ----------
    a : array (R, k)
        R runs, k error values per run (evaluation epochs × metrics), any unit.

    Returns
    -------
    (L, n) : arrays (R,)
        ln RMS of each run (NaN where the run has no finite value or only zeros) and
        the number of finite values it used.
    """
    a = np.asarray(a, dtype=float)
    a = a.reshape(a.shape[0], -1)
    ok = np.isfinite(a)
    n = ok.sum(axis=1)
    ss = np.where(ok, a * a, 0.0).sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ms = ss / n
        L = 0.5 * np.log(ms)
    L[~np.isfinite(L)] = np.nan
    return L, n


def normal_log_rms_bias(k) -> np.ndarray:
    """E[ln RMS] of k independent N(0, 1) values: ½(ψ(k/2) − ln(k/2)) (RMS² ~ χ²_k / k).

    Subtracting it makes exp(mean ln RMS) an unbiased-on-the-log-scale estimate of σ for
    zero-mean normal errors (≈ −0.635 for k = 1, −0.036 for k = 14).

    Parameters
    ----------
    k : array_like
        Number of values per run (any shape).

    Returns
    -------
    ndarray
        The bias, dimensionless (ln of a ratio), shape of ``k``; NaN for k ≤ 0.
    """

    k = np.asarray(k, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return 0.5 * (special.digamma(k / 2.0) - np.log(k / 2.0))


def sigma_log(a) -> float:
    """Scale σ̂ of the errors of one class: exp(mean over runs of (ln RMS_run − bias(k_run))).

    For zero-mean normal errors of standard deviation σ this estimates σ (unbiased on the
    log scale); for other shapes it is a typical per-run RMS. Runs without finite values
    are skipped.

    Parameters
    ----------
    a : array_like, shape (R, k)
        R runs, k error values per run, any unit.

    Returns
    -------
    float
        σ̂, unit of ``a``; NaN when no run has a finite value.
    """
    return sigma_from_logs(*log_rms_rows(a))


def two_sigma_log(a) -> float:
    """The class's "2σ" figure: Z2S · :func:`sigma_log` (1.96 σ for a zero-mean normal
    error, the datasheet 2σ).

    Parameters
    ----------
    a : array_like, shape (R, k)
        As :func:`sigma_log`.

    Returns
    -------
    float
        :data:`Z2S` · σ̂, unit of ``a``; NaN when no run has a finite value.
    """
    return Z2S * sigma_log(a)


@dataclass
class LogRatio(Ratio):
    """A ratio of two classes' σ̂ (reference / other), exp(mean paired ln-RMS difference),
    with a t interval (``level`` nominal) and the coverage measured by simulation for this
    run count (``coverage``: fraction, NaN until measured).

    Attributes
    ----------
    value, lo, hi, n_runs, n_boot : float, float, float, int, int
        As in :class:`Ratio`: the ratio, its t interval (NaN below 3 paired runs), the
        paired runs used, and 0 (no bootstrap).
    level : float, default 0.95
        Nominal level of the t interval.
    coverage : float
        Coverage of the interval measured by :func:`log_ratio_coverage`, fraction; NaN
        when not measured.
    sd_log : float
        Sample standard deviation of the paired ln-RMS differences (NaN below 3 runs).
    loo_contains_one : bool
        True when dropping one run puts 1 inside an interval that excludes 1.
    """

    level: float = 0.95
    coverage: float = math.nan
    sd_log: float = math.nan
    loo_contains_one: bool = False
    """True when dropping one run puts 1 inside an interval that excludes 1: the gain (or
    loss) rests on a single run — the report then says it cannot tell."""

    @property
    def half_width(self) -> float:
        """(hi − lo) / 2 on the ratio scale (NaN without an interval)."""
        return 0.5 * (self.hi - self.lo) if math.isfinite(self.lo) and math.isfinite(self.hi) else math.nan

    def fmt(self, digits: int = 2) -> str:
        """The ratio and its interval as text.

        Parameters
        ----------
        digits : int, default 2
            As :meth:`Ratio.fmt`.

        Returns
        -------
        str
            ``"v [lo, hi]"``; ``"v"`` without an interval; ``"–"`` when the value is
            not finite.
        """
        if not math.isfinite(self.value):
            return "–"
        if not math.isfinite(self.lo):
            return f"{self.value:.{digits}f}"
        return f"{self.value:.{digits}f} [{self.lo:.{digits}f}, {self.hi:.{digits}f}]"


def paired_log_ratio(ref, other, level: float = 0.95, coverage: bool = True) -> LogRatio:
    """Ratio σ̂(ref)/σ̂(other) of one evaluation class with a paired t interval.

    Parameters
    ----------
    ref, other : arrays (R, k)
        The same R runs (seeds) of two configurations, k values per run.
    level : float
        Nominal level of the t interval (Student t, R − 1 degrees of freedom) on the mean
        of d = ln RMS_ref − ln RMS_other over the runs.
    coverage : bool
        Also measure the interval's coverage at this R and k by simulation
        (:func:`log_ratio_coverage`, cached).

    Returns
    -------
    LogRatio
        value = exp(mean d) (the normal-bias terms cancel where k is the same in both),
        interval exp(mean d ± t·sd/√R); no interval below 3 paired runs.
    """
    la, na = log_rms_rows(ref)
    lb, nb = log_rms_rows(other)
    if la.shape != lb.shape:
        raise ValueError("ref and other need the same runs (paired)")
    return log_ratio_from_logs(la, na, lb, nb, level, coverage)


def log_ratio_from_logs(la, na, lb, nb, level: float = 0.95, coverage: bool = True) -> LogRatio:
    """:func:`paired_log_ratio` from per-run ln RMS and counts (arrays (R,)) — what a
    streaming accumulator keeps (Σe² and n per run).

    Parameters
    ----------
    la, lb : array_like, shape (R,)
        ln RMS per run of the reference and of the other configuration (ln of the
        error's unit); a run is used where both are finite and both counts > 0.
    na, nb : array_like, shape (R,)
        Number of values behind each run's RMS.
    level : float, default 0.95
        Nominal level of the t interval.
    coverage : bool, default True
        Also measure the interval's coverage (:func:`log_ratio_coverage`).

    Returns
    -------
    LogRatio
        As :func:`paired_log_ratio`; all NaN with no usable run, no interval below 3.
    """
    la, lb = np.asarray(la, float), np.asarray(lb, float)
    na, nb = np.asarray(na, float), np.asarray(nb, float)
    ok = np.isfinite(la) & np.isfinite(lb) & (na > 0) & (nb > 0)
    d = (la - normal_log_rms_bias(na) - (lb - normal_log_rms_bias(nb)))[ok]
    r = int(d.size)
    if r == 0:
        return LogRatio(math.nan, math.nan, math.nan, 0, 0, level=level)
    m = float(d.mean())
    if r < 3:
        return LogRatio(math.exp(m), math.nan, math.nan, r, 0, level=level)
    sd = float(d.std(ddof=1))
    tq = float(_st.t.ppf(0.5 + level / 2.0, r - 1))
    h = tq * sd / math.sqrt(r)
    lo, hi = math.exp(m - h), math.exp(m + h)
    loo = False
    if (lo > 1.0 or hi < 1.0) and r >= 4:
        # leave-one-out: does the conclusion survive without each single run?
        s1, s2 = d.sum(), (d * d).sum()
        mj = (s1 - d) / (r - 1)
        vj = np.maximum((s2 - d * d - (r - 1) * mj * mj) / (r - 2), 0.0)
        tj = float(_st.t.ppf(0.5 + level / 2.0, r - 2))
        hj = tj * np.sqrt(vj / (r - 1))
        loo = bool(np.any((mj - hj <= 0.0) & (mj + hj >= 0.0)))
    kk = int(np.median(np.minimum(na[ok], nb[ok])))
    cov = log_ratio_coverage(r, kk, level) if coverage else math.nan
    return LogRatio(math.exp(m), lo, hi, r, 0, level=level, coverage=cov, sd_log=sd, loo_contains_one=loo)


def sigma_from_logs(L, n) -> float:
    """:func:`sigma_log` from per-run ln RMS and counts (arrays (R,)).

    Parameters
    ----------
    L : array_like, shape (R,)
        ln RMS per run (NaN for a run without values).
    n : array_like, shape (R,)
        Number of values behind each run's RMS; runs with n = 0 are skipped.

    Returns
    -------
    float
        σ̂ = exp(mean(L − bias(n))) over the usable runs, unit of the errors; NaN when
        no run is usable.
    """
    L, n = np.asarray(L, float), np.asarray(n, float)
    ok = np.isfinite(L) & (n > 0)
    if not ok.any():
        return math.nan
    return float(np.exp(np.mean(L[ok] - normal_log_rms_bias(n[ok]))))


def heavy_tailed_pairs(rng: np.random.Generator, n_exp: int, runs: int, k: int, ratio: float,
                       df: float = 3.0, run_sigma: float = 0.5, own_sigma: float = 0.3,
                       shared: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Synthetic paired campaign errors with a known scale ratio (the coverage model).

    Per experiment and run a log-normal scale shared by both configurations (the common
    flight and aids, σ_ln = ``run_sigma``) times a configuration's own log-normal scale
    (σ_ln = ``own_sigma``); per value a Student-t(``df``) error whose fraction
    ``shared`` of variance is common to both configurations. The reference is ``ratio``
    times the other: exp(E ln RMS_ref − E ln RMS_other) = ratio exactly (symmetry).

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of the draws.
    n_exp : int
        Experiments (independent synthetic campaigns).
    runs : int
        Runs per experiment.
    k : int
        Values per run.
    ratio : float
        True scale ratio reference / other.
    df : float, default 3
        Degrees of freedom of the Student-t values.
    run_sigma : float, default 0.5
        σ of the ln of the per-run scale shared by both configurations.
    own_sigma : float, default 0.3
        σ of the ln of each configuration's own per-run scale.
    shared : float, default 0.5
        Fraction of the values' variance common to both configurations, in [0, 1].

    Returns
    -------
    (ref, other) : arrays (n_exp, runs, k)
    """
    s = rng.normal(0.0, run_sigma, (n_exp, runs, 1))
    ua = rng.normal(0.0, own_sigma, (n_exp, runs, 1))
    ub = rng.normal(0.0, own_sigma, (n_exp, runs, 1))
    c = rng.standard_t(df, (n_exp, runs, k))
    ta = math.sqrt(shared) * c + math.sqrt(1.0 - shared) * rng.standard_t(df, (n_exp, runs, k))
    tb = math.sqrt(shared) * c + math.sqrt(1.0 - shared) * rng.standard_t(df, (n_exp, runs, k))
    return ratio * np.exp(s + ua) * ta, np.exp(s + ub) * tb


def coverage_of(ref, other, ratio: float, level: float = 0.95) -> float:
    """Fraction of experiments whose paired log-RMS t interval holds ``ratio``.

    Parameters
    ----------
    ref, other : array_like, shape (n_exp, R, k)
        Paired synthetic errors (vectorised over the experiments), R ≥ 2.
    ratio : float
        True ratio of the scales, reference / other.
    level : float, default 0.95
        Nominal level of the t interval.

    Returns
    -------
    float
        Fraction of the experiments whose interval (without the normal-bias terms, which
        cancel at equal k) contains ``ratio``, in [0, 1].
    """
    a = np.asarray(ref, float)
    b = np.asarray(other, float)
    e, r, k = a.shape
    la = 0.5 * np.log(np.mean(a * a, axis=2))
    lb = 0.5 * np.log(np.mean(b * b, axis=2))
    d = la - lb
    m = d.mean(axis=1)
    sd = d.std(axis=1, ddof=1)
    h = float(_st.t.ppf(0.5 + level / 2.0, r - 1)) * sd / math.sqrt(r)
    t = math.log(ratio)
    return float(np.mean((m - h <= t) & (t <= m + h)))


_COVERAGE_CACHE: dict[tuple[int, int, float], float] = {}
COVERAGE_EXPERIMENTS = 4000
COVERAGE_SEED = 20261223
COVERAGE_K_MAX = 32
"""Values per run simulated at most: above ~30 the per-run RMS is set by the run's scale,
not by its own sampling, and the coverage no longer depends on k (the whole flight has
1800 values per run)."""


def log_ratio_coverage(runs: int, k: int, level: float = 0.95, n_exp: int = COVERAGE_EXPERIMENTS) -> float:
    """Coverage of :func:`paired_log_ratio`'s interval at ``runs`` runs × ``k`` values per
    run, measured on :func:`heavy_tailed_pairs` (Student-t(3) errors, log-normal run
    scales, true ratio 1.25; ``n_exp`` experiments, fixed seed, cached). Its binomial
    standard error is √(c(1−c)/n_exp) ≈ 0.35 points at 4000.

    Parameters
    ----------
    runs : int
        Paired runs of the interval.
    k : int
        Values per run (capped at :data:`COVERAGE_K_MAX`).
    level : float, default 0.95
        Nominal level of the interval.
    n_exp : int, default :data:`COVERAGE_EXPERIMENTS`
        Simulated experiments.

    Returns
    -------
    float
        The measured coverage, fraction in [0, 1]; NaN below 3 runs or k < 1. Cached by
        (runs, min(k, K_MAX), level), whatever ``n_exp``.
    """
    k = min(int(k), COVERAGE_K_MAX)
    key = (int(runs), k, float(level))
    if key in _COVERAGE_CACHE:
        return _COVERAGE_CACHE[key]
    if runs < 3 or k < 1:
        return math.nan
    rng = np.random.default_rng([COVERAGE_SEED, runs, k])
    hit, done = 0.0, 0
    step = max(1, int(4_000_000 // max(1, runs * k)))
    while done < n_exp:
        m = min(step, n_exp - done)
        a, b = heavy_tailed_pairs(rng, m, runs, k, 1.25)
        hit += coverage_of(a, b, 1.25, level) * m
        done += m
    c = hit / n_exp
    _COVERAGE_CACHE[key] = c
    return c
