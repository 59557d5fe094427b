"""Allan-variance characterisation of inertial sensors (IEEE Std 952/1431 noise terms).

Input: a static record of one single-axis sensor, its epoch means (rad/s or m/s²) at a
fixed rate (the generic log, or a simulator output). Method:
1. overlapping Allan deviation σ(τ) at log-spaced τ = m·τ0 (``allantools.oadev``,
   "frequency" data: the epoch means are rate samples; NaN epochs are filled by linear
   interpolation before, and counted);
2. the noise model, linear in the squared coefficients,

       σ²(τ) = N²/τ + (2 ln2/π)·B² + K²·τ/3

   N: white noise (angle / velocity random walk, u·√s = u/√Hz), B: bias instability
   (flicker; σ floor = 0.664·B, the convention of ``sensors/presets.py``), K: rate / acceleration
   random walk (u/√s) — the slopes −1/2, 0, +1/2 of the log-log plot —
   is fitted by weighted non-negative least squares on σ²(τ) over [τ_min, τ_max]
   (default 5·τ0 … T/10), weights 1/var(σ̂²) with var(σ̂²)/σ⁴ ≈ 2/(T/τ − 1) (the
   equivalent number of independent τ-blocks, Lesage-Audoin style), iterated with the
   model's σ² in the weights (so noisy low points do not pull the fit down);
3. the coefficients' 1σ come from the fit's covariance, inflated by the number of τ
   points per decade (neighbouring points of an overlapping estimate are strongly
   correlated); the reported bias instability is B (not 0.664·B).

``to_preset`` turns fitted gyro/accelerometer figures into a sensor preset TOML (the
``sensors/presets.py`` schema, datasheet units) so that a measured sensor drives the
simulator and tunes the chain's filter (``[nav] preset = "measured.toml"``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tomli_w

from redins.core.config import validate
from redins.io.logio import atomic_output, write_text_atomic
from redins.sensors.presets import SensorPreset, load_sensor_preset
from redins.core import lazy

optimize = lazy.module("scipy.optimize")

allantools = lazy.module("allantools")
matplotlib = lazy.module("matplotlib")
plt = lazy.module("matplotlib.pyplot")

__all__ = ["FLICKER", "AllanResult", "allan_deviation", "fit_noise", "characterise", "plot_allan",
           "to_preset", "write_preset"]

FLICKER = 2.0 * math.log(2.0) / math.pi  # σ² floor of flicker noise of bias instability B is FLICKER·B²
_D2R = math.pi / 180.0
G0 = 9.80665
TERMS = ("white", "bias_instability", "rate_random_walk")
MAX_REL_SIGMA = 0.5
"""a fitted term with a larger relative 1σ is not supported by the record"""
MIN_SPAN_DECADES = 1.0
"""bias instability and random walk need a fit range of at least this many decades of τ"""


@dataclass
class AllanResult:
    """Allan deviation of one sensor and its fitted noise terms (SI: u = rad/s or m/s²).

    tau (s), adev (u), n_eff (independent τ-blocks ≈ T/τ); white N (u·√s), bias_instability
    B (u), rate_random_walk K (u/√s) and their 1σ; fit range; rms of the log residual."""

    name: str
    kind: str
    rate_hz: float
    duration_s: float
    tau: np.ndarray
    adev: np.ndarray
    n_eff: np.ndarray
    white: float
    bias_instability: float
    rate_random_walk: float
    sigma: dict[str, float]
    fit_range: tuple[float, float]
    log_residual_rms: float
    n_filled: int = 0
    notes: list[str] = field(default_factory=list)
    supported: dict[str, bool] = field(default_factory=lambda: dict.fromkeys(TERMS, True))
    """per term: can the record support the figure (see :func:`supported_terms`)? An
    unsupported figure is shown as n/a and never written into a preset"""

    def model(self, tau) -> np.ndarray:
        tau = np.asarray(tau, float)
        return np.sqrt(self.white**2 / tau + FLICKER * self.bias_instability**2 + self.rate_random_walk**2 * tau / 3.0)

    def datasheet(self) -> dict[str, float]:
        """The figures in datasheet units (gyro: °/√h, °/h, °/h/√h; accel: µg/√Hz, µg, µg/√h)."""
        if self.kind == "gyro":
            return {"arw_dpsh": self.white / _D2R * 60.0, "bias_instability_dph": self.bias_instability / _D2R * 3600.0,
                    "rate_random_walk_dph_rth": self.rate_random_walk / _D2R * 3600.0 * 60.0}
        return {"vrw_ug_rthz": self.white / (1e-6 * G0), "bias_instability_ug": self.bias_instability / (1e-6 * G0),
                "accel_random_walk_ug_rth": self.rate_random_walk * 60.0 / (1e-6 * G0)}

    def datasheet_supported(self) -> dict[str, float | None]:
        """:meth:`datasheet` with the figures the record cannot support as None."""
        keys = DATASHEET_KEYS[self.kind]
        return {k: (v if self.supported[term] else None)
                for (term, k), v in zip(keys.items(), self.datasheet().values())}

    def _fig(self, term: str, value: float, unit: str) -> str:
        if not self.supported[term]:
            return "n/a (not supported by the record)"
        return f"{value:.4g} {unit} (±{100 * self.sigma[term + '_rel']:.0f} %)"

    def line(self) -> str:
        d = self.datasheet()
        if self.kind == "gyro":
            return (f"{self.name}: ARW {self._fig('white', d['arw_dpsh'], '°/√h')}, bias instability "
                    f"{self._fig('bias_instability', d['bias_instability_dph'], '°/h')}, RRW "
                    f"{self._fig('rate_random_walk', d['rate_random_walk_dph_rth'], '°/h/√h')}")
        return (f"{self.name}: VRW {self._fig('white', d['vrw_ug_rthz'], 'µg/√Hz')}, bias instability "
                f"{self._fig('bias_instability', d['bias_instability_ug'], 'µg')}, random walk "
                f"{self._fig('rate_random_walk', d['accel_random_walk_ug_rth'], 'µg/√h')}")


DATASHEET_KEYS = {
    "gyro": {"white": "arw_dpsh", "bias_instability": "bias_instability_dph",
             "rate_random_walk": "rate_random_walk_dph_rth"},
    "accel": {"white": "vrw_ug_rthz", "bias_instability": "bias_instability_ug",
              "rate_random_walk": "accel_random_walk_ug_rth"},
}
"""preset keys (datasheet units) of the three terms"""
_ALT_KEYS = {"arw_dpsh": ("noise_density_dps_rthz",), "bias_instability_dph": ("bias_instability_dps",),
             "vrw_ug_rthz": ("vrw_mps_rth",), "bias_instability_ug": ("bias_instability_mg",)}


def supported_terms(values: dict[str, float], rel: dict[str, float], fit_range: tuple[float, float],
                    duration_s: float) -> tuple[dict[str, bool], list[str]]:
    """Which fitted terms the record supports, and why not for the others.

    A term is supported when its coefficient is positive and determined to ±50 % (1σ,
    ``MAX_REL_SIGMA``); bias instability and rate random walk, the long-τ terms, also need
    a fit range spanning ``MIN_SPAN_DECADES`` decade(s) of τ and a record ≥ 10× the
    longest τ fitted (a flat or rising stretch of the curve must have been seen)."""
    lo, hi = fit_range
    span = math.log10(hi / lo) if lo > 0 and hi > lo else 0.0
    ok, why = {}, []
    for term in TERMS:
        good = values[term] > 0.0 and math.isfinite(rel[term + "_rel"]) and rel[term + "_rel"] <= MAX_REL_SIGMA
        reason = "" if good else f"{term.replace('_', ' ')} not determined (fitted 0 or ±>{MAX_REL_SIGMA:.0%})"
        if good and term != "white" and (span < MIN_SPAN_DECADES or duration_s < 10.0 * hi):
            good = False
            reason = (f"{term.replace('_', ' ')}: record of {duration_s:.1f} s, fit range {lo:.3g}-{hi:.3g} s "
                      f"too short to support it")
        ok[term] = good
        if reason:
            why.append(reason)
    return ok, why


def _fill_nan(x) -> tuple[np.ndarray, int]:
    x = np.asarray(x, float)
    bad = ~np.isfinite(x)
    if not bad.any():
        return x, 0
    if bad.all():
        raise ValueError("no finite sample")
    i = np.arange(x.size)
    y = x.copy()
    y[bad] = np.interp(i[bad], i[~bad], x[~bad])
    return y, int(bad.sum())


def allan_deviation(x, rate_hz: float, taus=None, points_per_decade: int = 10):
    """Overlapping Allan deviation of rate samples ``x`` at ``rate_hz``: (tau, adev, n_eff).
    ``taus`` default: log-spaced from 1/rate to T/4 with ``points_per_decade``."""

    x, _ = _fill_nan(x)
    T = x.size / rate_hz
    if taus is None:
        t0 = 1.0 / rate_hz
        hi = T / 4.0
        if hi <= 2 * t0:
            raise ValueError(f"record too short for an Allan deviation ({T:.2f} s at {rate_hz} Hz)")
        taus = np.unique(np.round(np.logspace(0, math.log10(hi / t0), int(points_per_decade
                                                                         * math.log10(hi / t0)) + 1)) * t0)
    tau, adev, _err, _n = allantools.oadev(x, rate=rate_hz, data_type="freq", taus=np.asarray(taus, float))
    n_eff = np.maximum(T / tau - 1.0, 1.0)
    ok = np.isfinite(adev) & (adev > 0)
    return tau[ok], adev[ok], n_eff[ok]


def fit_noise(tau, adev, n_eff, tau_min=None, tau_max=None, iterations: int = 4):
    """Weighted NNLS fit of σ²(τ) = N²/τ + FLICKER·B² + K²τ/3 (module docstring).
    Returns ({white, bias_instability, rate_random_walk}, {…_rel 1σ}, (τ_lo, τ_hi), log-rms)."""

    tau = np.asarray(tau, float)
    av = np.asarray(adev, float) ** 2
    n_eff = np.asarray(n_eff, float)
    sel = np.ones(tau.size, bool)
    if tau_min is not None:
        sel &= tau >= tau_min
    if tau_max is not None:
        sel &= tau <= tau_max
    if sel.sum() < 3:
        raise ValueError("fewer than 3 Allan points in the fit range")
    t, a, ne = tau[sel], av[sel], n_eff[sel]
    A = np.column_stack([1.0 / t, np.full(t.size, FLICKER), t / 3.0])
    model = a.copy()
    c = np.zeros(3)
    for _ in range(iterations):
        w = np.sqrt(ne / 2.0) / model  # 1/σ(σ̂²), σ(σ̂²) = σ²·√(2/n_eff)
        c, _ = optimize.nnls(A * w[:, None], a * w)
        model = np.maximum(A @ c, 1e-300)
    Aw = A * (np.sqrt(ne / 2.0) / model)[:, None]
    # neighbouring τ points share most of their data: treating them as independent
    # understates the spread; inflate by the number of points per decade (≈ the points
    # sharing one decade's information)
    ppd = (t.size - 1) / max(math.log10(t[-1] / t[0]), 1e-9)
    cov = np.linalg.pinv(Aw.T @ Aw) * max(ppd, 1.0)
    sig_c = np.sqrt(np.maximum(np.diag(cov), 0.0))
    coef = np.sqrt(c)
    names = ("white", "bias_instability", "rate_random_walk")
    vals = dict(zip(names, coef))
    # σ of √c from σ of c: σ_√c = σ_c / (2√c); relative σ = σ_c / (2c)
    rel = {f"{n}_rel": (float(sig_c[i] / (2.0 * c[i])) if c[i] > 0 else float("inf")) for i, n in enumerate(names)}
    resid = np.log(np.sqrt(a) / np.sqrt(model))
    return vals, rel, (float(t[0]), float(t[-1])), float(np.sqrt(np.mean(resid**2)))


def characterise(x, rate_hz: float, kind: str, name: str = "", tau_min=None, tau_max=None) -> AllanResult:
    """Allan deviation + noise fit of one sensor's static record (u = rad/s or m/s²)."""
    xf, nf = _fill_nan(x)
    T = xf.size / rate_hz
    tau, adev, ne = allan_deviation(xf, rate_hz)
    lo = tau_min if tau_min is not None else 5.0 / rate_hz
    hi = tau_max if tau_max is not None else T / 10.0
    vals, rel, rng, lr = fit_noise(tau, adev, ne, lo, hi)
    notes = []
    if nf:
        notes.append(f"{nf} NaN epochs filled by linear interpolation")
    if T < 100.0 * lo:
        notes.append(f"short record ({T:.0f} s): the bias instability and random walk are poorly determined")
    sup, why = supported_terms(vals, rel, rng, T)
    notes.extend(why)
    return AllanResult(name, kind, float(rate_hz), float(T), tau, adev, ne, vals["white"], vals["bias_instability"],
                       vals["rate_random_walk"], rel, rng, lr, nf, notes, sup)


def plot_allan(results: list[AllanResult], path: str | Path, title: str = "") -> Path:
    """Log-log plot of the Allan deviations with the fitted model and its three slopes."""

    matplotlib.use("Agg")

    kinds = sorted({r.kind for r in results})
    fig, axs = plt.subplots(1, len(kinds), figsize=(6.5 * len(kinds), 5), squeeze=False)
    for ax, kind in zip(axs[0], kinds):
        scale, unit = (1.0 / _D2R * 3600.0, "°/h") if kind == "gyro" else (1.0 / (1e-6 * G0), "µg")
        for i, r in enumerate([r for r in results if r.kind == kind]):
            col = f"C{i % 10}"
            ax.loglog(r.tau, r.adev * scale, ".", color=col, ms=4, label=r.name)
            tt = np.logspace(math.log10(r.tau[0]), math.log10(r.tau[-1]), 200)
            ax.loglog(tt, r.model(tt) * scale, "-", color=col, lw=1.2)
            if i == 0:  # the three fitted slopes of the first sensor
                ax.loglog(tt, r.white / np.sqrt(tt) * scale, ":", color="k", lw=0.8, label="slope −1/2 (N)")
                ax.loglog(tt, np.full(tt.size, math.sqrt(FLICKER) * r.bias_instability) * scale, "--", color="k",
                          lw=0.8, label="slope 0 (0.664·B)")
                ax.loglog(tt, r.rate_random_walk * np.sqrt(tt / 3.0) * scale, "-.", color="k", lw=0.8,
                          label="slope +1/2 (K)")
                ax.axvspan(*r.fit_range, color="0.92", zorder=0)
        lo = min(np.min(r.adev) for r in results if r.kind == kind) * scale
        hi = max(np.max(r.adev) for r in results if r.kind == kind) * scale
        ax.set_ylim(lo / 3.0, hi * 3.0)
        ax.set_xlabel("τ (s)")
        ax.set_ylabel(f"Allan deviation ({unit})")
        ax.set_title(f"{kind} {title}".strip())
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    p = Path(path)

    with atomic_output(p) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return p


def _median(results, attr):
    return float(np.median([getattr(r, attr) for r in results]))


def to_preset(gyro: list[AllanResult], accel: list[AllanResult], base: str | Path = "consumer",
              description: str = "", source: str = "") -> dict:
    """A sensor preset (``sensors/presets.py`` TOML schema, datasheet units) with the measured
    noise figures (median over the sensors of each kind), the flicker band of the
    simulator widened to a decade beyond the fitted τ range, and every other field
    (range, ADC, filter, turn-on bias, scale factor, …) from the preset ``base``.
    Validated against the preset schema."""
    pre = load_sensor_preset(base)
    d = pre.model_dump(exclude_none=True)
    for kind, res in (("gyro", gyro), ("accel", accel)):
        if not res:
            continue
        t = d[kind]
        # a term no sensor's record supports keeps the base preset's figure, never a 0 or inf
        use = {term: [r for r in res if r.supported[term]] for term in TERMS}
        med = {term: (_median(use[term], term) if use[term] else 0.0) for term in TERMS}
        fig = AllanResult("median", kind, 0.0, 0.0, np.zeros(0), np.zeros(0), np.zeros(0),
                          med["white"], med["bias_instability"], med["rate_random_walk"],
                          {}, (0.0, 0.0), 0.0).datasheet()
        kept = []
        for term, key in DATASHEET_KEYS[kind].items():
            if not use[term]:
                kept.append(term.replace("_", " "))
                continue
            for k in (key, *_ALT_KEYS.get(key, ())):
                t.pop(k, None)
            t[key] = float(f"{fig[key]:.6g}")
        t["bias_instability_model"] = "flicker"
        # the simulator realises flicker by Gauss-Markov processes over a band of correlation
        # times; its Allan deviation is flat only well inside the band: cover the measured
        # τ range by a decade on each side
        lo = min(r.fit_range[0] for r in res) / 10.0
        hi = max(r.fit_range[1] for r in res) * 10.0
        t["flicker_tau_min_s"] = float(f"{lo:.3g}")
        t["flicker_tau_max_s"] = float(f"{max(hi, t.get('flicker_tau_max_s', hi)):.3g}")
        t["source"] = (source or "measured") + f": Allan fit (median of {len(res)} sensors); other fields from " \
                                                f"preset '{base}'" + (
            f" (also {', '.join(kept)}: the record does not support a measured value)" if kept else "")
    d["description"] = description or f"measured noise (Allan), base preset '{base}'"

    validate(SensorPreset, d, "<allan preset>")
    return d


def write_preset(path: str | Path, preset: dict) -> Path:
    return write_text_atomic(path, tomli_w.dumps(preset).encode())
