"""The campaign report: Table 1, the figures, ``index.html`` — from the per-run files only.

:func:`aggregate` streams the runs of a campaign directory (one run at a time: memory
does not grow with the number of runs) into the statistics of ``redins.evaluation.stats``;
:func:`render` writes ``table1.md``, the PNG figures and a self-contained ``index.html``
(figures embedded as base64, opens from disk). ``redins report DIR`` is ``render(DIR)``.
Definitions of every figure: ``docs/evaluation.md``.
"""

from __future__ import annotations

import base64
import html
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from redins.core.errors import ConfigError
from redins.evaluation import stats
from redins.evaluation.campaign import (
    CampaignDir, canonical_config, config_key, config_label, flight_duration, noise_factors_body, series_dt,
    shared_truth,
)
from redins.evaluation.plots import ground_track_png
from redins.geometry import axes as geometry
from redins.io.logio import atomic_output, write_text_atomic
from redins.geometry.spec import draw_arrows, geometry_kind
from redins.core import lazy

matplotlib = lazy.module("matplotlib")
pa = lazy.module("pyarrow")
plt = lazy.module("matplotlib.pyplot")
pq = lazy.module("pyarrow.parquet")

__all__ = ["PARAMETERS", "Aggregate", "aggregate", "render", "table_rows"]

LEVEL = 0.95           # nominal level of the ratio intervals (their measured coverage is printed)
FAMILY_MAX = 30        # member curves kept per configuration for the family plots


@dataclass(frozen=True)
class Parameter:
    """One row of Table 1: the error metrics pooled into it, the body axes whose noise
    factors predict the ratio (``None``: not an inertial quantity, predicted 1), and the
    paper's values (redundant, orthogonal, ratio; None where the paper has no number);
    ``paper_text`` is written orthogonal / redundant, the order of the table's columns."""

    key: str
    label: str
    unit: str
    metrics: tuple[str, ...]
    axes: tuple[int, ...] | None
    paper_red: float | None
    paper_orth: float | None
    paper_ratio: float
    paper_text: str


PARAMETERS: tuple[Parameter, ...] = (
    Parameter("geographic", "geographic position coordinates (3-D: φ, λ, h)", "m", ("pos3d",), (0, 1),
              600.0, 1400.0, 2.3, "±1.4 km / ±600 m"),
    Parameter("horizontal", "horizontal position", "m", ("horizontal",), (0, 1),
              450.0, 800.0, 1.8, "±800 m / ±450 m"),
    Parameter("rollpitch", "roll, pitch", "deg", ("roll", "pitch"), (0, 1),
              0.22, 0.38, 1.7, "±0.38° / ±0.22°"),
    Parameter("heading", "heading", "deg", ("heading",), (2,),
              None, None, 1.5, "±0.45°·cos φ / ±0.3°·cos φ"),
    Parameter("altitude", "altitude (navigation solution)", "m", ("down",), (2,),
              None, None, 1.0, "5 % / 5 % of flight altitude"),
    Parameter("ground_speed", "ground speed", "m/s", ("ground_speed",), (0, 1),
              8.0, 12.0, 1.5, "±12 m/s / ±8 m/s"),
    Parameter("baro", "barometric altitude error", "m", ("alt_baro",), None,
              13.0, 21.0, 1.6, "±21 m / ±13 m"),
)

PLOTS = (("north", "Δφ: north position error", "m"), ("east", "Δλ: east position error", "m"),
         ("heading", "heading error", "deg"), ("roll", "roll error", "deg"), ("pitch", "pitch error", "deg"),
         ("ground_speed", "ground-speed error", "m/s"), ("down", "altitude error (down)", "m"),
         ("alt_baro", "barometric altitude error", "m"))


def predicted_ratio(ref: str, other: str, axes) -> float:
    """The ratio the geometry predicts for errors driven by independent, equal module
    errors: RMS over ``axes`` of sqrt(diag(C(HᵀH)⁻¹Cᵀ)), reference over other."""
    if axes is None:
        return 1.0
    fr, fo = noise_factors_body(ref), noise_factors_body(other)
    ix = list(axes)
    return float(math.sqrt(np.mean(fr[ix] ** 2)) / math.sqrt(np.mean(fo[ix] ** 2)))


# =====================================================================================
# aggregation
# =====================================================================================


@dataclass(frozen=True)
class EvalClass:
    """One question the campaign answers: a set of evaluation epochs that ask the same
    thing (the ends of equally long outages, one epoch of the flight) or the whole flight.
    Each class is its own row group; no statistic pools two classes."""

    key: str
    """``outage:<τ>`` (τ s into an outage, at its end or inside it), ``t:<s>`` (a listed
    epoch outside any outage), ``mark`` (the last epoch of the flight) or ``flight``."""
    label: str
    idx: tuple[int, ...]
    """Indices into the evaluation epochs (empty for the whole flight)."""

    @property
    def per_run(self) -> int:
        return len(self.idx)


FLIGHT_CLASS = EvalClass("flight", "whole flight (every stored epoch)", ())


def _dur_text(s: float) -> str:
    if s >= 3600 and abs(s / 3600 - round(s / 3600)) < 1e-9:
        return f"{s / 3600:g} h"
    if s >= 60 and abs(s / 60 - round(s / 60)) < 1e-9:
        return f"{s / 60:g}-min"
    return f"{s:g}-s"


def eval_classes(manifest: dict[str, Any], eval_t) -> list[EvalClass]:
    """The evaluation classes of a campaign: each outage length (epochs τ s after an
    outage's start, grouped by τ), each listed epoch outside the outages, the last epoch
    of the flight (its own class, the "5 h mark" of the paper's flight), then the whole
    flight. Order: outage classes by τ, listed epochs by time, the mark, the flight."""
    et = np.asarray(eval_t, float)
    dur = float(manifest["duration"])
    rate = float(manifest.get("nav_rate", 100.0))
    eps = 0.5 / rate + 1e-9
    outs = [tuple(w) for w in manifest.get("outages", [])]
    groups: dict[str, list[int]] = {}
    labels: dict[str, str] = {}
    order: dict[str, tuple] = {}
    for i, t in enumerate(et):
        w = next(((a, b) for a, b in outs if a - eps < t <= b + eps), None)
        if abs(t - dur) <= eps:
            key = "mark"
            lab = f"the {_dur_text(dur).replace('-min', ' min').replace('-s', ' s')} mark"
            if w is not None:
                lab += f" (end of the {_dur_text(w[1] - w[0])} outage)"
            order[key] = (2, t)
        elif w is not None:
            tau = round(t - w[0])
            key = f"outage:{tau:g}"
            at_end = abs(t - w[1]) <= eps
            lab = (f"end of the {_dur_text(w[1] - w[0])} outages" if at_end else f"{tau:g} s into the outages")
            order[key] = (0, tau)
        else:
            key = f"t:{t:g}"
            lab = f"at t = {t:g} s"
            order[key] = (1, t)
        groups.setdefault(key, []).append(i)
        labels.setdefault(key, lab)
    keys = sorted(groups, key=lambda k: order[k])
    out = []
    for k in keys:
        n = len(groups[k])
        lab = labels[k] + (f", {n} per run" if n > 1 else "")
        out.append(EvalClass(k, lab, tuple(groups[k])))
    return out + [FLIGHT_CLASS]


def headline_class(manifest: dict[str, Any], classes: list[EvalClass]) -> EvalClass:
    """The class Table 1 headlines: the campaign's ``[evaluate] headline`` if it names
    one, else the outage class with the most epochs per run (the most samples of one
    question: for ``paper-outage`` the fourteen 2-min outage ends), else the mark, else the
    last listed epoch (docs/evaluation.md)."""
    want = manifest["spec"].get("evaluate", {}).get("headline")
    by_key = {c.key: c for c in classes}
    if want:
        if want not in by_key:
            raise ConfigError(f"evaluate.headline = '{want}': no such class here "
                              f"(classes: {', '.join(by_key)})")
        return by_key[want]
    outs = [c for c in classes if c.key.startswith("outage:")]
    if outs:
        return max(outs, key=lambda c: (c.per_run, -float(c.key.split(":")[1])))
    if "mark" in by_key:
        return by_key["mark"]
    evs = [c for c in classes if c.key != "flight"]
    return evs[-1] if evs else FLIGHT_CLASS


@dataclass
class Aggregate:
    """Everything the report shows, computed from the run files."""

    root: Path
    manifest: dict[str, Any]
    runs: list[int]
    configs: list[dict[str, Any]]
    eval_t: np.ndarray
    evals: dict[str, dict[str, np.ndarray]]            # key → metric → (R, n_eval)
    flight_L: dict[str, dict[str, np.ndarray]]         # key → parameter → (R,) ln RMS over the series
    flight_n: dict[str, dict[str, np.ndarray]]         # key → parameter → (R,) values used
    t_series: np.ndarray
    env_ss: dict[str, dict[str, np.ndarray]]            # key → metric → Σ e² per time
    env_n: dict[str, dict[str, np.ndarray]]
    family: dict[str, dict[str, list[np.ndarray]]]
    height_mean: float
    fdi: dict[str, list[dict[str, Any]]]
    timing: list[dict[str, float]]
    modes: dict[str, set]
    sigma_eval: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    classes: list[EvalClass] = field(default_factory=list)
    headline: EvalClass = FLIGHT_CLASS

    @property
    def ref(self) -> dict[str, Any]:
        return self.configs[0]

    def stack(self, key: str, p: Parameter, cls: EvalClass) -> np.ndarray:
        """(R, k) errors of one configuration, parameter and (non-flight) class."""
        ix = list(cls.idx)
        return np.concatenate([self.evals[key][m][:, ix] for m in p.metrics], axis=1)

    def logs(self, key: str, p: Parameter, cls: EvalClass) -> tuple[np.ndarray, np.ndarray]:
        """Per-run ln RMS and counts of one configuration, parameter and class."""
        if cls.key == "flight":
            return self.flight_L[key][p.key], self.flight_n[key][p.key]
        return stats.log_rms_rows(self.stack(key, p, cls))

    def two_sigma(self, key: str, p: Parameter, cls: EvalClass | None = None) -> float:
        """The class's 2σ figure (1.96 σ̂, stats.two_sigma_log)."""
        return stats.Z2S * stats.sigma_from_logs(*self.logs(key, p, cls or self.headline))

    def ratio(self, other: str, p: Parameter, cls: EvalClass | None = None, coverage: bool = True) -> stats.LogRatio:
        """σ̂(reference)/σ̂(other) of a class with its paired t interval (stats.log_ratio_from_logs)."""
        cls = cls or self.headline
        la, na = self.logs(self.ref["key"], p, cls)
        lb, nb = self.logs(other, p, cls)
        return stats.log_ratio_from_logs(la, na, lb, nb, LEVEL, coverage)

    # kept for callers of the former names
    def two_sigma_eval(self, key: str, p: Parameter) -> float:
        return self.two_sigma(key, p)

    def ratio_eval(self, other: str, p: Parameter) -> stats.LogRatio:
        return self.ratio(other, p)

    def envelope(self, key: str, metric: str) -> np.ndarray:
        with np.errstate(invalid="ignore", divide="ignore"):
            return 2.0 * np.sqrt(self.env_ss[key][metric] / self.env_n[key][metric])


def aggregate(root: str | Path, max_runs: int | None = None) -> Aggregate:
    """Stream every completed run of the campaign in ``root`` into an :class:`Aggregate`
    (only the first ``max_runs`` completed runs when given)."""
    cd = CampaignDir(root)
    man = cd.manifest()
    configs = man["configs"]
    keys = [c["key"] for c in configs]
    runs = cd.completed_runs(man)
    if not runs:
        raise ConfigError(f"{cd.root}: no completed run yet")
    if max_runs is not None:
        runs = runs[:max_runs]
    R = len(runs)
    # pass 1: the small eval files (and the flight-wide maxima for the histogram ranges)
    evals = {k: {} for k in keys}
    sig_eval = {k: {} for k in keys}
    metas = {k: [] for k in keys}
    eval_t = None
    cols_needed = sorted({m for p in PARAMETERS for m in p.metrics})
    for r in runs:
        for k in keys:
            ev, meta = cd.read_eval(r, k)
            metas[k].append(meta)
            if eval_t is None:
                eval_t = ev["t"]
            for m in cols_needed:
                evals[k].setdefault(m, []).append(np.asarray(ev[m], float))
            for s in ("sigma_n", "sigma_e", "sigma_heading", "sigma_roll", "sigma_pitch"):
                sig_eval[k].setdefault(s, []).append(np.asarray(ev[s], float))
    n_eval = len(eval_t)
    for k in keys:
        for m in list(evals[k]):
            evals[k][m] = np.array([a if a.size == n_eval else np.full(n_eval, np.nan) for a in evals[k][m]])
        for s in list(sig_eval[k]):
            sig_eval[k][s] = np.array([a if a.size == n_eval else np.full(n_eval, np.nan) for a in sig_eval[k][s]])
    flight_ss = {k: {p.key: np.zeros(R) for p in PARAMETERS} for k in keys}
    flight_cnt = {k: {p.key: np.zeros(R) for p in PARAMETERS} for k in keys}
    # pass 2: the series, one file at a time
    env_ss, env_n, family = {k: {} for k in keys}, {k: {} for k in keys}, {k: {} for k in keys}
    t_series = None
    h_sum, h_n = 0.0, 0
    plot_metrics = [m for m, _, _ in PLOTS]
    for i, r in enumerate(runs):
        for k in keys:
            s = cd.read_series(r, k)
            if t_series is None:
                t_series = s["t"]
                air = s["height"] > 100.0
                h_sum, h_n = float(s["height"][air].sum()), int(air.sum())
            for p in PARAMETERS:
                v = np.concatenate([s[m] for m in p.metrics])
                ok = np.isfinite(v)
                flight_ss[k][p.key][i] = float(np.sum(v[ok] * v[ok]))
                flight_cnt[k][p.key][i] = float(ok.sum())
            for m in plot_metrics:
                v = s[m]
                if v.size != t_series.size:
                    continue
                ok = np.isfinite(v)
                env_ss[k].setdefault(m, np.zeros(t_series.size))
                env_n[k].setdefault(m, np.zeros(t_series.size))
                env_ss[k][m] += np.where(ok, v * v, 0.0)
                env_n[k][m] += ok
                fam = family[k].setdefault(m, [])
                if len(fam) < FAMILY_MAX:
                    fam.append(v.astype(np.float32))
    fdi = {k: [meta["fdi"] | {"run": meta["run"], "seed": meta["seed"]} for meta in metas[k]] for k in keys}
    timing = [metas[keys[0]][i]["timing"] for i in range(R)]
    modes = {k: {meta["mode"] for meta in metas[k]} for k in keys}
    flight_L = {k: {} for k in keys}
    for k in keys:
        for p in PARAMETERS:
            with np.errstate(divide="ignore", invalid="ignore"):
                L = 0.5 * np.log(flight_ss[k][p.key] / flight_cnt[k][p.key])
            L[~np.isfinite(L)] = np.nan
            flight_L[k][p.key] = L
    classes = eval_classes(man, eval_t)
    return Aggregate(cd.root, man, runs, configs, np.asarray(eval_t), evals, flight_L, flight_cnt, t_series,
                     env_ss, env_n, family, h_sum / h_n if h_n else math.nan, fdi, timing, modes, sig_eval,
                     classes, headline_class(man, classes))


# =====================================================================================
# Table 1
# =====================================================================================


def _fmt(v: float, unit: str) -> str:
    if not math.isfinite(v):
        return "–"
    a = abs(v)
    if unit == "deg":
        return f"{v:.3f}°" if a < 10 else f"{v:.1f}°"
    if unit == "m":
        if a >= 10000:
            return f"{v / 1000:.1f} km"
        return f"{v:.1f} m" if a < 1000 else f"{v:.0f} m"
    return f"{v:.2f} {unit}" if a < 100 else f"{v:.0f} {unit}"


INERTIAL_ROWS = ("geographic", "horizontal", "rollpitch", "ground_speed")
"""The rows the inertial block drives at an outage end (position, roll/pitch, ground speed):
the headline ratios that ``redins compare --target-ci`` resolves."""


def table_rows(agg: Aggregate, cls: EvalClass | None = None, coverage: bool = True) -> list[dict[str, Any]]:
    """The rows of one class (default: the headline class) as plain values (also used by
    the terminal table): per parameter the 2σ per configuration, the ratio (reference /
    other) with its interval, the geometric prediction."""
    cls = cls or agg.headline
    lat = math.radians(agg.manifest.get("start_lat_deg", 48.0))
    ref = agg.ref
    others = agg.configs[1:]
    rows = []
    for p in PARAMETERS:
        row: dict[str, Any] = {"param": p, "cls": cls, "eval": {}, "ratio": {}, "pred": {}}
        for c in agg.configs:
            row["eval"][c["key"]] = agg.two_sigma(c["key"], p, cls)
        for c in others:
            row["ratio"][c["key"]] = agg.ratio(c["key"], p, cls, coverage=coverage)
            row["pred"][c["key"]] = predicted_ratio(ref["spec"], c["spec"], p.axes)
        if p.key == "heading":
            row["cos_form"] = {k: v / math.cos(lat) for k, v in row["eval"].items()}
        if p.key == "altitude":
            row["percent"] = {k: 100.0 * v / agg.height_mean for k, v in row["eval"].items()}
        rows.append(row)
    return rows


def class_tables(agg: Aggregate, coverage: bool = True) -> list[tuple[EvalClass, list[dict[str, Any]]]]:
    """Every class's rows, the headline class first."""
    order = [agg.headline] + [c for c in agg.classes if c.key != agg.headline.key]
    return [(c, table_rows(agg, c, coverage)) for c in order]


def headline_half_widths(agg: Aggregate, rows_keys=INERTIAL_ROWS) -> dict[str, float]:
    """Half-widths of the headline class's ratio intervals, per (row, other configuration)
    label, for the rows ``rows_keys``; NaN where there is no interval yet."""
    out = {}
    by = {p.key: p for p in PARAMETERS}
    for k in rows_keys:
        for c in agg.configs[1:]:
            r = agg.ratio(c["key"], by[k], agg.headline, coverage=False)
            out[f"{k}/{c['key']}" if len(agg.configs) > 2 else k] = r.half_width
    return out


def _value_text(row, key) -> str:
    p = row["param"]
    v = row["eval"][key]
    s = _fmt(v, p.unit)
    if p.key == "heading" and math.isfinite(v):
        s += f" (= {row['cos_form'][key]:.3f}°·cos φ)"
    if p.key == "altitude" and math.isfinite(v):
        s += f" ({row['percent'][key]:.2f} % of flight height)"
    return s


def ratio_text(r: stats.LogRatio, digits: int = 2) -> str:
    """``1.21 [1.15, 1.28] ±0.07``: value, interval, half-width."""
    s = r.fmt(digits)
    if math.isfinite(r.half_width):
        s += f" ±{r.half_width:.{digits}f}"
    return s


def coverage_label(r: stats.LogRatio) -> str:
    """``95 % nominal, 94.8 % measured at R = 40``."""
    if not math.isfinite(r.coverage):
        return f"{100 * r.level:.0f} % nominal"
    return f"{100 * r.level:.0f} % nominal, {100 * r.coverage:.1f} % measured at R = {r.n_runs}"


def verdict(row, key) -> str:
    """One sentence read off the ratio's interval: a gain, no gain, a loss, or "cannot
    tell" whenever the interval allows both a gain and none (or the result rests on a
    single run); then how it stands to the geometric prediction and the paper."""
    p = row["param"]
    r: stats.LogRatio = row["ratio"][key]
    pred = row["pred"][key]
    if not math.isfinite(r.value):
        return "no ratio (no finite values)."
    if not math.isfinite(r.lo):
        return f"measured {r.value:.2f} from {r.n_runs} run(s): too few runs for an interval — cannot tell."
    parts = []
    iv = r.fmt()
    if r.contains(1.0):
        if r.contains(pred) and abs(pred - 1.0) > 0.02:
            parts.append(f"cannot tell: {iv} holds both no gain (1) and the geometric {pred:.2f}")
        elif p.axes is None:
            parts.append(f"no difference: {iv} (not an inertial quantity: the sensor is shared, expected 1)")
        elif abs(pred - 1.0) <= 0.02:
            parts.append(f"no difference: {iv}, as the geometry predicts ({pred:.2f})")
        elif r.half_width < 0.5 * abs(pred - 1.0):
            parts.append(f"no difference: {iv} holds 1 and excludes the geometric {pred:.2f} — errors the "
                         "redundancy cannot average (the shared aids) dominate")
        else:
            parts.append(f"cannot tell a gain from none: {iv} holds 1, not the geometric {pred:.2f} — the shared "
                         "aids dominate, or too few runs")
    elif r.loo_contains_one:
        parts.append(f"cannot tell: {iv} excludes 1 only because of one run (without it the interval holds 1)")
    elif r.lo > 1.0:
        if r.contains(pred):
            parts.append(f"a gain, {iv}, consistent with the geometric {pred:.2f}")
        elif r.hi < pred:
            parts.append(f"a gain, {iv}, smaller than the geometric {pred:.2f}: part of this error comes from "
                         "sources both systems share")
        else:
            parts.append(f"a gain, {iv}, larger than the geometric {pred:.2f}: not explained by averaging equal "
                         "sensors (a non-linear effect, or fault management acting on one system)")
    else:
        if r.contains(pred):
            parts.append(f"a loss, {iv}, consistent with the geometric {pred:.2f}")
        else:
            parts.append(f"a loss, {iv}, while the geometry predicts {pred:.2f}")
    if r.contains(p.paper_ratio):
        parts.append(f"the paper's {p.paper_ratio:g} is inside the interval")
    else:
        parts.append(f"the paper's {p.paper_ratio:g} is outside the interval")
    return "; ".join(parts) + "."


def _rows_markdown(agg: Aggregate, rows, paper: bool) -> list[str]:
    cfg = agg.configs
    ref = agg.ref
    head = ["parameter (2σ)"] + [f"{c['label']}" for c in cfg]
    for c in cfg[1:]:
        head += [f"ratio {ref['label']} / {c['label']} [CI] ±half-width", "geometry predicts"]
    if paper:
        head += ["paper (orthogonal / redundant)", "paper ratio"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        p = row["param"]
        cells = [p.label] + [_value_text(row, c["key"]) for c in cfg]
        for c in cfg[1:]:
            cells += [ratio_text(row["ratio"][c["key"]]), f"{row['pred'][c['key']]:.2f}"]
        if paper:
            cells += [p.paper_text, f"{p.paper_ratio:g}"]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def table1_markdown(agg: Aggregate, tables) -> str:
    """Table 1 as Markdown: one row group per evaluation class, the headline first."""
    lines = []
    for i, (cls, rows) in enumerate(tables):
        r0 = rows[0]["ratio"][agg.configs[1]["key"]] if len(agg.configs) > 1 else None
        cov = f"; intervals {coverage_label(r0)}" if r0 is not None else ""
        tag = "**Table 1 (headline)** — " if i == 0 else ""
        lines += [f"{tag}**{cls.label}** — {len(agg.runs)} runs{cov}:", ""]
        lines += _rows_markdown(agg, rows, paper=(i == 0))
        lines.append("")
    return "\n".join(lines)


def _definitions(agg: Aggregate) -> list[str]:
    man = agg.manifest
    classes = "; ".join(c.label for c in agg.classes)
    return [
        f"Evaluation classes (each its own row group, never pooled with another): {classes}. Table 1's "
        f"headline is '{agg.headline.label}' (docs/evaluation.md says why).",
        "2σ of a class = 1.96·σ̂, σ̂ = exp(mean over the runs of ln RMS_run − b(k)), RMS_run the RMS of the "
        "run's k values in the class (roll and pitch together), b(k) = ½(ψ(k/2) − ln(k/2)) the mean of ln RMS "
        "of k unit normal values: for a zero-mean normal error 2σ = 1.96σ. The log-scale mean is the "
        "statistic of the run (the independent unit); a few runs with huge errors do not set it the way they "
        "set a pooled tail percentile.",
        f"Whole flight: the same over every stored epoch (every {man['series_dt']:g} s) of each run.",
        f"Ratio = σ̂({agg.ref['label']}) / σ̂(other) = exp(mean of the paired differences of ln RMS_run); "
        f"interval: Student t on those {len(agg.runs)} differences (same seeds: same flight, same aiding "
        f"errors), {100 * LEVEL:.0f} % nominal. Its coverage, measured by simulation at this run count on "
        "paired heavy-tailed errors (Student-t(3) values, log-normal run scales, stats.log_ratio_coverage), is "
        "printed with the table. ±h = half the interval's width.",
        "Geometry predicts: RMS over the relevant body axes (x, y for position, ground speed, roll, pitch; "
        "z for heading and altitude) of sqrt(diag(C(HᵀH)⁻¹Cᵀ)), reference over other — the gain of a "
        "least-squares combination of equal, independent sensors. It bounds what the redundancy can buy for "
        "errors driven by the inertial modules; errors of the shared aids are not averaged (ratio 1).",
        "Geographic position = the 3-D error of (φ, λ, h) in metres; horizontal = the error of (φ, λ) in "
        "metres; heading also as the coefficient of the paper's '°·cos φ' form (φ = start latitude); altitude "
        "= the navigation solution's height error, also in % of the mean flight height above the runway; "
        "barometric altitude = the barometer's own altitude (ISA, tied to the initial altitude) minus the truth.",
    ]


def _scenario_text(agg: Aggregate) -> str:
    man = agg.manifest
    spec = man["spec"]
    parts = [f"campaign '{spec.get('name') or '?'}' — {spec.get('description', '')}",
             f"flight scenario '{spec['scenario']}', {man['duration'] / 3600:.2f} h navigated, "
             f"sensor preset '{man['preset']}', aiding preset '{spec.get('aiding') or 'default'}', "
             f"aids used by the chain: {', '.join(spec['aids']) or 'none'}, filter '{spec['filter']}', "
             f"initialisation '{spec['init']}'",
             f"{len(agg.runs)} runs (seeds {spec['first_seed']}…{spec['first_seed'] + max(agg.runs)}), "
             f"configurations: " + ", ".join(f"{c['label']} ({c['spec']})" for c in agg.configs)]
    if man.get("outages"):
        o = man["outages"]
        parts.append(f"{len(o)} GNSS outages: " + ", ".join(f"[{a:.0f}, {b:.0f}] s" for a, b in o[:4])
                     + (" …" if len(o) > 4 else ""))
    return "; ".join(parts) + "."


# =====================================================================================
# figures
# =====================================================================================


def _plt():
    matplotlib.use("Agg")

    return plt


def _save(fig, out: Path) -> Path:
    """Lay out, write and close a figure; returns its path."""
    fig.tight_layout()
    with atomic_output(out) as tmp:  # never a half-written figure over a good one
        fig.savefig(tmp)
    _plt().close(fig)
    return out


COLORS = ("tab:red", "tab:blue", "tab:green", "tab:purple", "tab:orange", "tab:brown", "tab:pink", "tab:olive")


def _time_axis(agg: Aggregate):
    t = agg.t_series
    if agg.manifest["duration"] > 7200:
        return t / 3600.0, "flight time, h"
    if agg.manifest["duration"] > 600:
        return t / 60.0, "flight time, min"
    return t, "flight time, s"


def _family_png(agg: Aggregate, metrics, out: Path, title: str) -> Path:
    plt = _plt()
    x, xl = _time_axis(agg)
    fig, axs = plt.subplots(len(metrics), 1, figsize=(9, 3.2 * len(metrics)), dpi=100, squeeze=False)
    fam_key = agg.configs[-1]["key"]
    for ax, (m, lab, unit) in zip(axs[:, 0], metrics):
        for v in agg.family[fam_key].get(m, []):
            ax.plot(x, v, lw=0.4, color="0.6", alpha=0.7)
        for ci, c in enumerate(agg.configs):
            if m not in agg.env_ss[c["key"]]:
                continue
            env = agg.envelope(c["key"], m)
            col = COLORS[ci % len(COLORS)]
            ax.plot(x, env, lw=1.6, color=col, label=f"±2σ {c['label']}")
            ax.plot(x, -env, lw=1.6, color=col)
        ax.set_ylabel(f"{lab}, {unit}")
        envs = [agg.envelope(c["key"], m) for c in agg.configs if m in agg.env_ss[c["key"]]]
        envs = np.concatenate(envs) if envs else np.zeros(0)
        envs = envs[np.isfinite(envs) & (envs > 0)]
        if envs.size and envs.max() > 30.0 * np.median(envs):
            # errors spanning orders of magnitude (outages of different lengths): linear
            # near zero, logarithmic beyond the typical envelope
            ax.set_yscale("symlog", linthresh=float(np.median(envs)))
            ax.set_ylabel(f"{lab}, {unit} (symlog)")
        ax.grid(True, lw=0.3)
        ax.legend(loc="upper left", fontsize=8)
        for a, b in agg.manifest.get("outages", []):
            sc = 3600.0 if agg.manifest["duration"] > 7200 else (60.0 if agg.manifest["duration"] > 600 else 1.0)
            ax.axvspan(a / sc, b / sc, color="0.9", zorder=0)
    axs[-1, 0].set_xlabel(xl)
    fig.suptitle(title + f"\n(grey: {min(len(agg.runs), FAMILY_MAX)} runs of {agg.configs[-1]['label']}; "
                 "envelope: ±2·RMS over runs)", fontsize=10)
    return _save(fig, out)


def _geometry_png(agg: Aggregate, out: Path) -> Path:
    plt = _plt()

    n = len(agg.configs)
    fig = plt.figure(figsize=(4.2 * n, 4.4), dpi=100)
    for i, c in enumerate(agg.configs):
        ax = fig.add_subplot(1, n, i + 1, projection="3d")
        h = geometry.axes(c["spec"])
        name, prm = geometry.parse_spec(c["spec"])
        # the kind's drawing of its block (redins.geometry.spec), else the axes alone
        (geometry_kind(name).draw or draw_arrows)(ax, h, prm, COLORS)
        f = geometry.noise_factors(h)
        ax.set_title(f"{c['label']}\nN = {h.shape[0]}, noise factors X,Y,Z = "
                     f"{f[0]:.2f}, {f[1]:.2f}, {f[2]:.2f}", fontsize=9)
        ax.set_xlabel("X")
        ax.set_ylabel("Y")
        ax.set_zlabel("Z")
        ax.set_box_aspect((1, 1, 0.8))
        ax.view_init(elev=22, azim=-50)
        lim = 1.3
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_zlim(0, 1.8)
    fig.suptitle("Sensitivity axes in the instrument frame OXYZ (axes normal to the faces)", fontsize=10)
    return _save(fig, out)


def _fdi_summary(agg: Aggregate) -> list[dict[str, Any]]:
    out = []
    for c in agg.configs:
        recs = agg.fdi[c["key"]]
        n_any = sum(1 for r in recs if r["bits_or"] != 0)
        flagged = sum(r["epochs_flagged"] for r in recs)
        epochs = sum(r["epochs"] for r in recs)
        bits = np.sum([r["bit_counts"] for r in recs], axis=0)
        seen = []
        for b in np.flatnonzero(bits):
            name = f"gyro {b + 1}" if b < 16 else f"accel {b - 15}"
            runs_b = sum(1 for r in recs if (r["bits_or"] >> int(b)) & 1)
            seen.append((name, runs_b, float(bits[b]) / max(epochs, 1)))
        out.append({"config": c, "runs_any": n_any, "runs": len(recs), "frac_flagged": flagged / max(epochs, 1),
                    "seen": seen, "modes": sorted(str(m) for m in agg.modes[c["key"]])})
    return out


def _fdi_png(agg: Aggregate, summ, out: Path) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 3.2), dpi=100)
    labels, vals, cols = [], [], []
    for ci, s in enumerate(summ):
        for name, nr, frac in s["seen"]:
            labels.append(f"{s['config']['label']}\n{name}")
            vals.append(nr)
            cols.append(COLORS[ci % len(COLORS)])
    if labels:
        ax.bar(range(len(vals)), vals, color=cols)
        ax.set_xticks(range(len(vals)), labels, fontsize=7)
    else:
        ax.text(0.5, 0.5, "no sensor exclusion in any run", ha="center", va="center", transform=ax.transAxes)
        ax.set_xticks([])
    ax.set_ylabel("runs with the sensor excluded")
    ax.set_ylim(0, max([len(agg.runs)] + vals) * 1.05)
    ax.set_title("Fault management: fdi bits seen per run", fontsize=10)
    return _save(fig, out)


def _ratio_png(agg: Aggregate, rows, out: Path) -> Path:
    plt = _plt()
    others = agg.configs[1:]
    fig, ax = plt.subplots(figsize=(9, 3.8), dpi=100)
    x = np.arange(len(rows))
    wd = 0.8 / max(1, len(others))
    for j, c in enumerate(others):
        v = np.array([r["ratio"][c["key"]].value for r in rows])
        lo = np.array([r["ratio"][c["key"]].lo for r in rows])
        hi = np.array([r["ratio"][c["key"]].hi for r in rows])
        xx = x - 0.4 + wd * (j + 0.5)
        ax.bar(xx, v, width=wd * 0.9, color=COLORS[(j + 1) % len(COLORS)], alpha=0.6,
               label=f"measured {agg.ref['label']} / {c['label']}")
        ok = np.isfinite(lo) & np.isfinite(hi)
        ax.errorbar(xx[ok], v[ok], yerr=[v[ok] - lo[ok], hi[ok] - v[ok]], fmt="none", color="k", capsize=3)
        pr = [r["pred"][c["key"]] for r in rows]
        ax.plot(xx, pr, "k_", ms=18, mew=2, label="geometry predicts" if j == 0 else None)
    ax.plot(x, [r["param"].paper_ratio for r in rows], "D", color="tab:orange", label="paper (Table 1)")
    ax.axhline(1.0, color="0.5", lw=0.8)
    ax.set_xticks(x, [r["param"].label.split(" (")[0] for r in rows], fontsize=8, rotation=15)
    ax.set_ylabel("2σ ratio")
    ax.legend(fontsize=8)
    ax.grid(True, axis="y", lw=0.3)
    ax.set_title(f"Orthogonal / redundant, {agg.headline.label}: measured (paired t interval), geometry, paper",
                 fontsize=10)
    return _save(fig, out)


def _eval_times_png(agg: Aggregate, out: Path) -> Path | None:
    if agg.eval_t.size < 2:
        return None
    plt = _plt()
    fig, axs = plt.subplots(1, 2, figsize=(10, 3.4), dpi=100)
    for ax, (p, unit) in zip(axs, ((PARAMETERS[1], "m"), (PARAMETERS[3], "deg"))):
        for ci, c in enumerate(agg.configs):
            per = [stats.two_sigma_log(np.concatenate([agg.evals[c["key"]][m][:, [i]] for m in p.metrics], axis=1))
                   for i in range(agg.eval_t.size)]
            ax.plot(agg.eval_t / 3600.0, per, "o-", ms=3, color=COLORS[ci % len(COLORS)], label=c["label"])
        ax.set_yscale("log")
        ax.set_xlabel("evaluation time, h")
        ax.set_ylabel(f"2σ {p.label.split(' (')[0]}, {unit}")
        ax.grid(True, lw=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("2σ at each evaluation epoch", fontsize=10)
    return _save(fig, out)


def _track_png(agg: Aggregate, out: Path) -> Path | None:
    """Figure 6 with ``report_plots.ground_track_png`` over the stored truth track."""
    if not (agg.root / "truth.parquet").exists():
        return None
    return ground_track_png(agg.root, out)


def _timing_summary(agg: Aggregate) -> dict[str, float]:
    keys = ("sim", "chain", "eval", "total")
    tot = {k: float(np.sum([t.get(k, 0.0) for t in agg.timing])) for k in keys}
    tot["truth"] = float(max([t.get("truth", 0.0) for t in agg.timing] + [agg.manifest.get("truth_s", 0.0)]))
    tot["runs"] = len(agg.timing)
    return tot


# =====================================================================================
# rendering
# =====================================================================================


def _img(path: Path | None, alt: str) -> str:
    if path is None:
        return ""
    b = base64.b64encode(Path(path).read_bytes()).decode()
    return f'<figure><img alt="{html.escape(alt)}" src="data:image/png;base64,{b}"><figcaption>{html.escape(alt)}</figcaption></figure>'


def _html_rows(agg: Aggregate, rows, table_id: str, paper: bool) -> str:
    cfg = agg.configs
    ref = agg.ref
    h = [f'<table id="{table_id}"><thead><tr><th>parameter (2σ)</th>']
    h += [f"<th>{html.escape(c['label'])}</th>" for c in cfg]
    for c in cfg[1:]:
        h.append(f"<th>ratio {html.escape(ref['label'])} / {html.escape(c['label'])} [CI] ±half-width</th>"
                 "<th>geometry predicts</th>")
    if paper:
        h.append("<th>paper (orthogonal / redundant)</th><th>paper ratio</th>")
    h.append("</tr></thead><tbody>")
    for row in rows:
        p = row["param"]
        h.append(f'<tr class="param"><td>{html.escape(p.label)}</td>')
        h += [f"<td>{html.escape(_value_text(row, c['key']))}</td>" for c in cfg]
        for c in cfg[1:]:
            h.append(f"<td>{html.escape(ratio_text(row['ratio'][c['key']]))}</td><td>{row['pred'][c['key']]:.2f}</td>")
        if paper:
            h.append(f"<td>{html.escape(p.paper_text)}</td><td>{p.paper_ratio:g}</td>")
        h.append("</tr>")
    h.append("</tbody></table>")
    return "".join(h)


def _html_table(agg: Aggregate, tables) -> str:
    """The headline class as ``#table1`` (seven rows), every other class below it."""
    out = []
    for i, (cls, rows) in enumerate(tables):
        r0 = rows[0]["ratio"][agg.configs[1]["key"]] if len(agg.configs) > 1 else None
        cov = f"; intervals {coverage_label(r0)}" if r0 is not None else ""
        out.append(f"<p><b>{'Table 1 (headline): ' if i == 0 else ''}{html.escape(cls.label)}</b> — "
                   f"{len(agg.runs)} runs{html.escape(cov)}</p>")
        out.append(_html_rows(agg, rows, "table1" if i == 0 else f"class{i}", paper=(i == 0)))
    return "".join(out)


_CSS = """body{font-family:sans-serif;max-width:1250px;margin:1em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;font-size:13px;margin:1em 0}td,th{border:1px solid #bbb;padding:3px 6px;vertical-align:top}
th{background:#eee}figure{margin:1em 0}img{max-width:100%}figcaption{font-size:12px;color:#555}
li{margin:.3em 0}code{background:#f4f4f4;padding:0 3px}"""

_JS = """window.addEventListener('load',function(){var im=Array.prototype.slice.call(document.images);
var ok=im.every(function(i){return i.complete&&i.naturalWidth>0;});
var rows=document.querySelectorAll('#table1 tbody tr').length;
document.body.setAttribute('data-report',(ok?'images-ok':'images-broken')+' rows='+rows);
document.getElementById('status').textContent='report rendered: '+im.length+' figures, '+rows+' table rows'+(ok?'':' (BROKEN IMAGES)');});"""


# --- incomplete campaigns: said at the top of every output, never silent -------
def _write_text(path: Path, text: str) -> None:
    """Write a report file atomically (temporary name, renamed when complete)."""
    write_text_atomic(path, text)


def incomplete_banner(agg) -> str | None:
    """One sentence when the campaign directory holds fewer runs than its manifest asks
    for (an interrupted or partial campaign), else None."""
    want = int(agg.manifest.get("runs", len(agg.runs)))
    have = len(agg.runs)
    if have >= want:
        return None
    return (f"INCOMPLETE CAMPAIGN: {have} of {want} runs present, {want - have} missing; every figure "
            f"below is from the {have} present (`redins compare --resume` computes the rest).")


def render(root: str | Path, quiet: bool = True) -> dict[str, Any]:
    """Write table1.md, the PNG figures and index.html into ``root`` from its run files.
    Returns {"rows": Table-1 rows, "paths": {name: Path}, "aggregate": Aggregate}."""
    agg = aggregate(root)
    root = agg.root
    tables = class_tables(agg)
    rows = tables[0][1]
    paths: dict[str, Path] = {}
    paths["fig6_track"] = _track_png(agg, root / "fig6_track.png")
    paths["fig7_latlon"] = _family_png(agg, PLOTS[0:2], root / "fig7_latlon.png",
                                       "Figure 7: latitude and longitude errors (Monte Carlo family)")
    paths["fig8_heading"] = _family_png(agg, PLOTS[2:3], root / "fig8_heading.png",
                                        "Figure 8: heading error (Monte Carlo family)")
    paths["roll_pitch"] = _family_png(agg, PLOTS[3:5], root / "roll_pitch.png", "Roll and pitch errors")
    paths["ground_speed"] = _family_png(agg, PLOTS[5:6], root / "ground_speed.png", "Ground-speed error")
    paths["altitude"] = _family_png(agg, PLOTS[6:8], root / "altitude.png", "Altitude errors")
    paths["geometry"] = _geometry_png(agg, root / "geometry.png")
    summ = _fdi_summary(agg)
    paths["fdi"] = _fdi_png(agg, summ, root / "fdi.png")
    paths["ratios"] = _ratio_png(agg, rows, root / "ratios.png")
    et = _eval_times_png(agg, root / "eval_times.png")
    if et is not None:
        paths["eval_times"] = et
    tm = _timing_summary(agg)
    banner = incomplete_banner(agg)
    md = ["# Table 1 — Monte Carlo comparison", ""] + ([f"**{banner}**", ""] if banner else []) + [
          _scenario_text(agg), "", table1_markdown(agg, tables),
          "## Definitions", ""] + [f"- {d}" for d in _definitions(agg)] + ["", "## Reading the ratios", ""]
    for cls, crow in tables:
        md += [f"### {cls.label}", ""]
        for row in crow:
            for c in agg.configs[1:]:
                md.append(f"- **{row['param'].label}** ({c['label']}): {verdict(row, c['key'])}")
        md.append("")
    md += ["", "## Fault management", ""]
    for s in summ:
        seen = ", ".join(f"{n} in {r} run(s)" for n, r, _ in s["seen"]) or "none"
        md.append(f"- {s['config']['label']}: {s['runs_any']} of {s['runs']} runs with an exclusion; "
                  f"{100 * s['frac_flagged']:.3f} % of epochs flagged; sensors: {seen}; chain mode "
                  f"{', '.join(s['modes'])}")
    md += ["", "## Where the time went", "",
           f"- per run (sum over {tm['runs']} runs): simulation {tm['sim']:.1f} s, chain {tm['chain']:.1f} s, "
           f"evaluation {tm['eval']:.1f} s, total {tm['total']:.1f} s; truth generated once per process "
           f"({tm['truth']:.1f} s)"]
    _write_text(root / "table1.md", "\n".join(md) + "\n")
    paths["table1"] = root / "table1.md"
    # --- html
    figs = [("fig6_track", "Figure 6: ground track of the simulated flight"),
            ("fig7_latlon", "Figure 7: latitude (north) and longitude (east) errors"),
            ("fig8_heading", "Figure 8: heading-error family"),
            ("roll_pitch", "Roll and pitch errors"), ("ground_speed", "Ground-speed error"),
            ("altitude", "Altitude errors: navigation solution and barometer"),
            ("eval_times", "2σ at each evaluation epoch"),
            ("ratios", "Ratios: measured, geometry, paper"),
            ("geometry", "Sensor geometry on the truncated pyramid"), ("fdi", "Fault management")]
    body = [f"<h1>Monte Carlo comparison — {html.escape(agg.manifest['spec'].get('name') or '')}</h1>",
            '<p id="status">report not rendered (JavaScript disabled?)</p>',
            *([f'<p class="incomplete" style="background:#fdd;padding:0.5em;font-weight:bold">'
               f'{html.escape(banner)}</p>'] if banner else []),
            f"<p>{html.escape(_scenario_text(agg))}</p>", "<h2>Table 1</h2>", _html_table(agg, tables),
            "<h2>Definitions</h2><ul>" + "".join(f"<li>{html.escape(d)}</li>" for d in _definitions(agg)) + "</ul>",
            "<h2>Reading the ratios (our figures against the geometry and the paper)</h2><ul>"]
    for cls, crow in tables:
        body.append(f"<li><i>{html.escape(cls.label)}</i><ul>")
        for row in crow:
            for c in agg.configs[1:]:
                body.append(f"<li><b>{html.escape(row['param'].label)}</b> ({html.escape(c['label'])}): "
                            f"{html.escape(verdict(row, c['key']))}</li>")
        body.append("</ul></li>")
    body.append("</ul><p>Modelling choices and the full comparison with the paper: "
                "<code>docs/evaluation.md</code>.</p><h2>Figures</h2>")
    for k, cap in figs:
        if k in paths:
            body.append(_img(paths[k], cap))
    body.append("<h2>Fault management</h2><table><tr><th>configuration</th><th>runs with an exclusion</th>"
                "<th>epochs flagged</th><th>sensors excluded (runs)</th><th>chain mode</th></tr>")
    for s in summ:
        seen = ", ".join(f"{n} ({r})" for n, r, _ in s["seen"]) or "none"
        body.append(f"<tr><td>{html.escape(s['config']['label'])}</td><td>{s['runs_any']} / {s['runs']}</td>"
                    f"<td>{100 * s['frac_flagged']:.3f} %</td><td>{html.escape(seen)}</td>"
                    f"<td>{html.escape(', '.join(s['modes']))}</td></tr>")
    body.append("</table>")
    body.append(f"<h2>Timing</h2><p>simulation {tm['sim']:.1f} s, chain {tm['chain']:.1f} s, evaluation "
                f"{tm['eval']:.1f} s summed over {tm['runs']} runs; truth generated once per process "
                f"({tm['truth']:.1f} s).</p>")
    doc = ("<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>redins — Table 1</title>"
           f"<style>{_CSS}</style></head><body>" + "\n".join(body) + f"<script>{_JS}</script></body></html>")
    _write_text(root / "index.html", doc)
    paths["index"] = root / "index.html"
    return {"rows": rows, "tables": tables, "paths": paths, "aggregate": agg, "incomplete": banner}


def write_truth_track(root: str | Path, spec) -> Path:
    """The flight's truth track (t, lat, lon deg, alt m) for Figure 6, once per campaign."""

    tr = shared_truth(spec)
    dur = flight_duration(spec)
    trk = tr.track(series_dt(spec, dur))
    keep = trk["t"] <= dur + 1e-9
    trk = {k: v[keep] for k, v in trk.items()}
    path = Path(root) / "truth.parquet"

    with atomic_output(path) as tmp:
        pq.write_table(pa.table(trk), tmp)
    return path


# =====================================================================================
# the design sweep
# =====================================================================================

SWEEP_PARAMS = ("horizontal", "rollpitch", "heading", "altitude")


def render_sweep(root: str | Path, presets: list[str], alphas: list[float], ns: list[int]) -> dict[str, Any]:
    """Curves of the measured gain (orthogonal 2σ / configuration 2σ, 95 % bootstrap
    interval) against the pyramid elevation α, the cone size N and the sensor grade, with
    the gain the geometry predicts; ``sweep.md`` and a self-contained ``index.html``."""
    root = Path(root)
    plt = _plt()
    params = [p for p in PARAMETERS if p.key in SWEEP_PARAMS]
    res: dict[str, Any] = {}
    for pr in presets:
        agg = aggregate(root / pr)
        rows = {r["param"].key: r for r in table_rows(agg)}
        res[pr] = (agg, rows)
    pyr = [canonical_config(f"pyramid:alpha={a:g}") for a in alphas]
    cones = [canonical_config(f"cone:{n}") for n in ns]

    def gain(pr, spec, pkey):
        agg, rows = res[pr]
        r = rows[pkey]["ratio"].get(config_key(spec))
        return (math.nan, math.nan, math.nan) if r is None else (r.value, r.lo, r.hi)

    paths = {}
    a_dense = np.linspace(min(alphas), max(alphas), 200)
    for name, xs, specs, dense, dense_specs, xl in (
            ("sweep_alpha", alphas, pyr, a_dense, [f"pyramid:alpha={a:.4f}" for a in a_dense],
             "pyramid elevation α, deg (β = 45°)"),
            ("sweep_n", ns, cones, np.array(ns, float), cones, "cone size N (α = 35.26°, isotropic)")):
        fig, axs = plt.subplots(1, len(params), figsize=(4.2 * len(params), 3.6), dpi=100, squeeze=False)
        for ax, p in zip(axs[0], params):
            for j, pr in enumerate(presets):
                g = np.array([gain(pr, s, p.key) for s in specs])
                ok = np.isfinite(g[:, 1])
                ax.errorbar(np.asarray(xs)[ok], g[ok, 0], yerr=[g[ok, 0] - g[ok, 1], g[ok, 2] - g[ok, 0]], fmt="o-",
                            ms=3, capsize=2, color=COLORS[j % len(COLORS)], label=f"measured, {pr}")
            pred = [predicted_ratio("orthogonal", s, p.axes) for s in dense_specs]
            ax.plot(dense, pred, "k--", lw=1, label="geometry predicts")
            ax.axhline(1.0, color="0.5", lw=0.8)
            if name == "sweep_alpha":
                ax.axvline(35.264, color="0.7", lw=0.8, ls=":")
                ax.axvline(28.7, color="tab:orange", lw=0.8, ls=":")
            ax.set_title(p.label.split(" (")[0], fontsize=9)
            ax.set_xlabel(xl, fontsize=8)
            ax.grid(True, lw=0.3)
        axs[0, 0].set_ylabel("gain = 2σ orthogonal / 2σ configuration")
        axs[0, 0].legend(fontsize=7)
        paths[name] = _save(fig, root / f"{name}.png")
    # by grade: the paper's pyramid and the isotropic cone
    fig, ax = plt.subplots(figsize=(8, 3.6), dpi=100)
    sel = [canonical_config("pyramid"), canonical_config("cone:4")]
    x = np.arange(len(params))
    wd = 0.8 / (len(presets) * len(sel))
    i = 0
    for j, pr in enumerate(presets):
        for s in sel:
            if config_key(s) not in [c["key"] for c in res[pr][0].configs]:
                continue
            g = np.array([gain(pr, s, p.key) for p in params])
            xx = x - 0.4 + wd * (i + 0.5)
            ax.bar(xx, g[:, 0], width=wd * 0.9, color=COLORS[j % len(COLORS)], alpha=0.4 if "cone" in s else 0.8,
                   label=f"{pr}: {config_label_short(s)}")
            ok = np.isfinite(g[:, 1])
            ax.errorbar(xx[ok], g[ok, 0], yerr=[g[ok, 0] - g[ok, 1], g[ok, 2] - g[ok, 0]], fmt="none", color="k",
                        capsize=2)
            i += 1
    ax.axhline(1.0, color="0.5", lw=0.8)
    ax.set_xticks(x, [p.label.split(" (")[0] for p in params], fontsize=8)
    ax.set_ylabel("gain over the orthogonal triad")
    ax.legend(fontsize=7, ncol=2)
    ax.set_title("Gain by sensor grade", fontsize=10)
    paths["sweep_grade"] = _save(fig, root / "sweep_grade.png")
    # tables
    md = ["# Design sweep", "", f"Campaign '{res[presets[0]][0].manifest['spec'].get('name')}', "
          f"{len(res[presets[0]][0].runs)} runs per grade; gain = 2σ(orthogonal) / 2σ(configuration) at the "
          "evaluation epochs, 95 % paired bootstrap interval; 'geometry' = the LS prediction.", ""]
    summary = []
    for pr in presets:
        agg, rows = res[pr]
        md += [f"## {pr}", "", "| configuration | " + " | ".join(f"{p.label.split(' (')[0]} 2σ | gain | geometry"
                                                              for p in params) + " |",
               "|---|" + "---|---|---|" * len(params)]
        for c in agg.configs:
            cells = [c["label"]]
            for p in params:
                v = rows[p.key]["eval"][c["key"]]
                if c is agg.configs[0]:
                    cells += [_fmt(v, p.unit), "1", "1"]
                else:
                    cells += [_fmt(v, p.unit), rows[p.key]["ratio"][c["key"]].fmt(),
                              f"{rows[p.key]['pred'][c['key']]:.2f}"]
            md.append("| " + " | ".join(cells) + " |")
        md.append("")
        for p in params:
            g = [gain(pr, s, p.key)[0] for s in pyr]
            if np.isfinite(g).any():
                k = int(np.nanargmax(g))
                gp = [predicted_ratio("orthogonal", s, p.axes) for s in pyr]
                kp = int(np.argmax(gp))
                line = (f"{pr}: {p.label.split(' (')[0]}: best measured α = {alphas[k]:g}° (gain {g[k]:.2f}); "
                        f"geometry favours α = {alphas[kp]:g}° (gain {gp[kp]:.2f}) in this range")
                summary.append(line)
                md.append(f"- {line}")
        md.append("")
    _write_text(root / "sweep.md", "\n".join(md) + "\n")
    paths["sweep_md"] = root / "sweep.md"
    body = ["<h1>Design sweep</h1>", '<p id="status">report not rendered</p>',
            "<pre>" + html.escape("\n".join(md)) + "</pre>"]
    for k, cap in (("sweep_alpha", "gain against α"), ("sweep_n", "gain against N"),
                   ("sweep_grade", "gain by grade")):
        body.append(_img(paths[k], cap))
    doc = ("<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>redins — sweep</title>"
           f"<style>{_CSS}</style></head><body>" + "\n".join(body) +
           "<table id='table1'><tbody><tr><td>sweep</td></tr></tbody></table>"
           f"<script>{_JS}</script></body></html>")
    _write_text(root / "index.html", doc)
    paths["index"] = root / "index.html"
    return {"paths": paths, "summary": summary, "results": res}


def config_label_short(spec: str) -> str:
    return config_label(spec)


# =====================================================================================
# the summary that README and docs quote (words follow numbers)
# =====================================================================================

SUMMARY_BEGIN = "<!-- redins-summary:begin -->"
SUMMARY_END = "<!-- redins-summary:end -->"


def summary_markdown(agg: Aggregate, tables=None, command: str | None = None) -> str:
    """The Markdown fragment README.md and docs/evaluation.md quote: the headline class's
    Table 1 with half-widths, the other classes' ratios, and the reading sentences — all
    generated from the campaign's files (``redins report DIR --summary FILE``)."""
    tables = tables or class_tables(agg)
    cfg = agg.configs
    man = agg.manifest
    spec = man["spec"]
    k1 = cfg[1]["key"] if len(cfg) > 1 else None
    head_cls, head_rows = tables[0]
    cov = coverage_label(head_rows[0]["ratio"][k1]) if k1 else ""
    runs = len(agg.runs)
    out = [f"<!-- generated by `{command or 'redins report DIR --summary FILE'}` from {runs} runs of "
           f"campaign '{spec.get('name')}'; regenerate, do not edit -->", "",
           f"Campaign `{spec.get('name')}`: {runs} runs (seeds {spec['first_seed']}–"
           f"{spec['first_seed'] + max(agg.runs)}), sensor preset '{man['preset']}', aids "
           f"{', '.join(spec['aids'])}; 2σ = 1.96·σ̂ per evaluation class (per-run log-RMS); ratio "
           f"{cfg[0]['label']} / {cfg[1]['label'] if k1 else '–'} with a paired t interval, {cov}.", "",
           f"Headline — **{head_cls.label}**:", ""]
    out += _rows_markdown(agg, head_rows, paper=True)
    rest = tables[1:]
    if rest and k1:
        out += ["", "The other classes (ratio [CI] ±half-width; 2σ " + cfg[0]["label"] + " / " + cfg[1]["label"]
                + "):", ""]
        head = ["parameter"] + [c.label for c, _ in rest]
        out += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for i, p in enumerate(PARAMETERS):
            cells = [p.label]
            for _, rows in rest:
                r = rows[i]
                cells.append(f"{ratio_text(r['ratio'][k1])} ({_fmt(r['eval'][cfg[0]['key']], p.unit)} / "
                             f"{_fmt(r['eval'][k1], p.unit)})")
            out.append("| " + " | ".join(cells) + " |")
    if k1:
        out += ["", f"Reading ({head_cls.label}; generated from the intervals):", ""]
        for row in head_rows:
            out.append(f"- **{row['param'].label}**: {verdict(row, k1)}")
        for cls, rows in rest:
            tell = [r["param"].label for r in rows if verdict(r, k1).startswith("cannot tell")]
            if tell:
                out.append(f"- {cls.label}: cannot tell for {', '.join(tell)}.")
    return "\n".join(out) + "\n"


def splice_summary(path: str | Path, fragment: str) -> bool:
    """Replace the text between SUMMARY_BEGIN and SUMMARY_END in ``path`` by ``fragment``.
    Returns whether the file changed; ConfigError if the markers are missing."""
    path = Path(path)
    text = path.read_text()
    a, b = text.find(SUMMARY_BEGIN), text.find(SUMMARY_END)
    if a < 0 or b < a:
        raise ConfigError(f"{path}: no '{SUMMARY_BEGIN}' … '{SUMMARY_END}' markers to put the summary between")
    new = text[:a + len(SUMMARY_BEGIN)] + "\n" + fragment + text[b:]
    if new != text:
        path.write_text(new)
    return new != text
