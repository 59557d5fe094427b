"""Table 1, the error budget, the "what it would take" scan and the Monte Carlo comparison
from the covariance analysis (:mod:`redins.evaluation.covariance`); figures and Markdown.

The Monte Carlo's "2σ" is the 95th percentile of |error| pooled over runs × evaluation
epochs; the analytic counterpart is the same percentile of the *mixture* of the zero-mean
Gaussian errors the covariance gives at each evaluation epoch (for a norm — horizontal,
3-D, ground speed at rest — the distribution of the norm of a correlated Gaussian vector,
from a fixed quasi-random sample), so the two columns mean the same thing.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from redins.evaluation import campaign as cp
from redins.evaluation.campaign import CampaignDir, canonical_config, config_key, load_campaign
from redins.evaluation.covariance import CovResult, analyse
from redins.evaluation.report import PARAMETERS, predicted_ratio
from redins.evaluation.stats import quantile_ci
from redins.core import lazy

matplotlib = lazy.module("matplotlib")
plt = lazy.module("matplotlib.pyplot")

__all__ = ["param_cov", "pooled_p95", "table1", "budget", "grade_needed", "mc_compare", "eval_classes"]

PARAMS = ("geographic", "horizontal", "rollpitch", "heading", "altitude", "ground_speed", "baro")
LABELS = {"geographic": "geographic position (3-D)", "horizontal": "horizontal position", "rollpitch": "roll, pitch",
          "heading": "heading", "altitude": "altitude", "ground_speed": "ground speed",
          "baro": "barometric altitude error"}
UNITS = {"geographic": "m", "horizontal": "m", "rollpitch": "deg", "heading": "deg", "altitude": "m",
         "ground_speed": "m/s", "baro": "m"}
MC_METRICS = {"geographic": ("pos3d",), "horizontal": ("horizontal",), "rollpitch": ("roll", "pitch"),
              "heading": ("heading",), "altitude": ("down",), "ground_speed": ("ground_speed",),
              "baro": ("alt_baro",)}
_Z = np.random.default_rng(20).standard_normal((40000, 3))


def _euler_jac(q) -> np.ndarray:
    """(3,3) rows mapping φ (NED) to roll, pitch, heading errors (ekf._att_jacobian)."""
    w, x, y, z = q
    th = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    psi = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    ct = max(math.cos(th), 1e-6)
    cp, sp, tt = math.cos(psi), math.sin(psi), math.sin(th) / ct
    return np.array([[cp / ct, sp / ct, 0.0], [-sp, cp, 0.0], [tt * cp, tt * sp, 1.0]])


def param_cov(P: np.ndarray, vb: float, x: np.ndarray, key: str) -> list[np.ndarray]:
    """Covariance blocks whose norms are the parameter at one epoch (SI; angles in deg):
    a list of (k,k) matrices (roll and pitch: two scalars, pooled)."""
    if key == "geographic":
        return [P[0:3, 0:3]]
    if key == "horizontal":
        return [P[0:2, 0:2]]
    if key in ("rollpitch", "heading"):
        J = _euler_jac(x[6:10])
        A = J @ P[6:9, 6:9] @ J.T * (180.0 / math.pi) ** 2
        return [A[0:1, 0:1], A[1:2, 1:2]] if key == "rollpitch" else [A[2:3, 2:3]]
    if key == "altitude":
        return [P[2:3, 2:3]]
    if key == "ground_speed":
        v = x[3:5]
        s = float(np.hypot(*v))
        if s < 1.0:  # at rest: the error is the norm of the horizontal velocity error
            return [P[3:5, 3:5]]
        u = v / s
        return [np.array([[u @ P[3:5, 3:5] @ u]])]
    if key == "baro":
        return [np.array([[vb]])]
    raise KeyError(key)


def _exceed(C: np.ndarray, q: float) -> float:
    """P(‖e‖ > q) for e ~ N(0, C)."""
    k = C.shape[0]
    if k == 1:
        s = math.sqrt(max(C[0, 0], 0.0))
        return 0.0 if s == 0.0 else math.erfc(q / (s * math.sqrt(2.0)))
    L = np.linalg.cholesky(C + np.eye(k) * 1e-18 * max(np.trace(C), 1e-30))
    r = np.linalg.norm(_Z[:, :k] @ L.T, axis=1)
    return float(np.mean(r > q))


def pooled_p95(blocks: list[np.ndarray], p: float = 0.95) -> float:
    """The p-quantile of the pooled mixture of |e| over the blocks (equal weights)."""
    if not blocks:
        return math.nan
    hi = max(3.0 * math.sqrt(max(np.trace(b), 0.0)) for b in blocks) + 1e-30
    lo = 0.0
    f = lambda q: np.mean([_exceed(b, q) for b in blocks]) - (1.0 - p)  # noqa: E731
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if f(mid) > 0.0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def eval_classes(spec, res: CovResult) -> dict[str, np.ndarray]:
    """Evaluation classes: indices into res.t of the evaluation epochs, split by the length
    of the GNSS outage that ends there (e.g. 'outage 120 s', 'outage 600 s'), plus 'all'."""
    t_ev = res.t[res.eval_idx]
    out = {"all": res.eval_idx}
    if spec.outages is not None and spec.evaluate.at == "outage_ends":
        dur = cp.flight_duration(spec)
        win = spec.outages.resolve(dur)
        lens = []
        for te in t_ev:
            L = [b - a for a, b in win if abs(b - te) < 0.3]
            lens.append(L[0] if L else math.nan)
        lens = np.asarray(lens)
        u = np.unique(lens[np.isfinite(lens)])
        if u.size > 1:
            for L in u:
                out[f"outage {L:g} s"] = res.eval_idx[lens == L]
    return out


def param_at(res: CovResult, idx: np.ndarray, key: str, g: int | None = None) -> float:
    """Analytic 2σ (pooled P95) of a parameter over the epochs idx (g: one group, None: total)."""
    P, vb = res.total() if g is None else (res.P[g], res.vb[g])
    blocks = []
    for i in idx:
        blocks += param_cov(P[i], float(vb[i]), res.x[i], key)
    return pooled_p95(blocks)


def table1(res: dict[str, CovResult], classes: dict[str, np.ndarray]) -> list[dict[str, Any]]:
    """Table 1 rows per class and parameter: {"class", "param", "values": {config: 2σ}
    (SI, angles in degrees), "ratio": {config: reference 2σ / its 2σ}}; the same
    evaluation-epoch indices are used for every configuration (one truth)."""
    cfgs = list(res)
    rows = []
    for cname, _ in classes.items():
        for key in PARAMS:
            vals = {c: param_at(res[c], classes[cname], key) for c in cfgs}
            rows.append({"class": cname, "param": key, "values": vals,
                         "ratio": {c: vals[cfgs[0]] / vals[c] if vals[c] > 0 else math.nan for c in cfgs[1:]}})
    return rows


def budget(res: CovResult, idx: np.ndarray, key: str) -> dict[str, float]:
    """Each group's share of the parameter's variance (mean over the epochs idx of the
    summed variance of its blocks), and 'total'; shares of the total add up to 1."""
    P, vb = res.total()

    def var(Pm, v):
        return float(np.mean([sum(np.trace(b) for b in param_cov(Pm[i], float(v[i]), res.x[i], key))
                              for i in idx]))

    tot = var(P, vb)
    out = {g: var(res.P[j], res.vb[j]) / tot if tot > 0 else 0.0 for j, g in enumerate(res.groups) if g != "total"}
    out["total_var"] = tot
    return out


def grade_needed(res: CovResult, idx: np.ndarray, key: str, group: str, target: float) -> float:
    """Variance factor f on one source group that brings the parameter's 2σ to ``target``
    (variance is linear in f; the 2σ is found by bisection of the pooled P95 on
    P(f) = P_total + (f − 1) P_group). Returns NaN when unreachable (f → 0 not enough);
    the group's σ must be scaled by √f."""
    P, vb = res.total()
    j = res.groups.index(group)

    def p95(f):
        blocks = []
        for i in idx:
            blocks += param_cov(P[i] + (f - 1.0) * res.P[j, i], float(vb[i] + (f - 1.0) * res.vb[j, i]), res.x[i], key)
        return pooled_p95(blocks)

    if p95(0.0) > target:
        return math.nan
    lo, hi = 0.0, 1.0
    while p95(hi) < target and hi < 1e6:
        hi *= 4.0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if p95(mid) > target:
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi)


def mc_compare(mc_dir: str | Path, spec, res: dict[str, CovResult], classes: dict[str, np.ndarray]):
    """Monte Carlo P95 with its 95 % order-statistic interval (``stats.quantile_ci``) per
    parameter, configuration and class, beside the analytic value; 'inside' flags."""
    d = CampaignDir(mc_dir)
    man = d.manifest()
    runs = d.completed_runs(man)
    rows = []
    for c, r in res.items():
        key = config_key(canonical_config(c))
        cols: dict[str, list] = {}
        for run in runs:
            e, _ = d.read_eval(run, key)
            for m_ in set(sum(MC_METRICS.values(), ())):
                cols.setdefault(m_, []).append(np.asarray(e[m_], float))
            cols.setdefault("t", []).append(np.asarray(e["t"], float))
        tcat = np.concatenate(cols["t"])
        for cname, idx in classes.items():
            tsel = r.t[idx]
            mask = np.isin(np.round(tcat, 1), np.round(tsel, 1))
            for p in PARAMS:
                v = np.concatenate([np.abs(np.concatenate(cols[m_])[mask]) for m_ in MC_METRICS[p]])
                v = v[np.isfinite(v)]
                if v.size == 0:
                    continue
                q = float(np.quantile(v, 0.95))
                lo, hi = quantile_ci(v, 0.95, 0.95)
                a = param_at(r, idx, p)
                rows.append({"config": c, "class": cname, "param": p, "mc": q, "lo": lo, "hi": hi, "cov": a,
                             "inside": bool(lo <= a <= hi), "n": int(v.size), "runs": len(runs)})
    return rows


def fmt(v: float, unit: str) -> str:
    if not math.isfinite(v):
        return "–"
    if unit == "m" and v >= 1000:
        return f"{v / 1000:.2f} km"
    if unit == "deg":
        return f"{v:.3f}°"
    return f"{v:.3g} {unit}" if v < 100 else f"{v:.0f} {unit}"


# =====================================================================================
# the design sweep on the covariance analysis
# =====================================================================================

SWEEP_KEYS = ("horizontal", "rollpitch", "heading", "altitude")


def sweep_covariance(campaign: str, presets: list[str], alphas: list[float], ns: list[int], out: Path,
                     merged: bool = True) -> dict[str, Any]:
    """The Monte Carlo sweep's curves (gain = 2σ orthogonal / 2σ configuration against α of
    the pyramid, N of the isotropic cone, and by sensor grade) from the covariance
    analysis: no sampling noise, so no interval; DIR/sweep_alpha.png, sweep_n.png,
    sweep_grade.png, sweep.md. ``merged``: one augmented pass per configuration (every
    source at once) instead of the per-group budget."""

    matplotlib.use("Agg")

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfgs = ["orthogonal"] + [f"pyramid:alpha={a:g}" for a in alphas] + [f"cone:{n}" for n in ns]
    t0 = time.perf_counter()
    c0 = time.process_time()
    vals: dict[str, dict[str, dict[str, float]]] = {}
    for p in presets:
        spec = load_campaign(campaign, preset=p)
        vals[p] = {}
        for c in cfgs:
            r = analyse(spec, canonical_config(c), merged=merged)
            idx = r.eval_idx
            vals[p][c] = {k: param_at(r, idx, k) for k in SWEEP_KEYS}
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    params = [q for q in PARAMETERS if q.key in SWEEP_KEYS]

    def gain(p, c, k):
        return vals[p]["orthogonal"][k] / vals[p][c][k]

    paths = {}
    a_dense = np.linspace(min(alphas), max(alphas), 200)
    for name, xs, specs, dense, dspecs, xl in (
            ("sweep_alpha", alphas, [f"pyramid:alpha={a:g}" for a in alphas], a_dense,
             [f"pyramid:alpha={a:.4f}" for a in a_dense], "pyramid elevation α, deg (β = 45°)"),
            ("sweep_n", ns, [f"cone:{n}" for n in ns], np.array(ns, float), [f"cone:{n}" for n in ns],
             "cone size N (α = 35.26°, isotropic)")):
        fig, axs = plt.subplots(1, len(params), figsize=(4.2 * len(params), 3.6), dpi=100, squeeze=False)
        for ax, q in zip(axs[0], params):
            for j, p in enumerate(presets):
                ax.plot(xs, [gain(p, c, q.key) for c in specs], "o-", ms=3, color=f"C{j}", label=f"covariance, {p}")
            ax.plot(dense, [predicted_ratio("orthogonal", s, q.axes) for s in dspecs], "k--", lw=1,
                    label="geometry predicts")
            ax.axhline(1.0, color="0.5", lw=0.8)
            ax.set_title(q.label.split(" (")[0], fontsize=9)
            ax.set_xlabel(xl, fontsize=8)
            ax.grid(True, lw=0.3)
        axs[0, 0].set_ylabel("gain = 2σ orthogonal / 2σ configuration")
        axs[0, 0].legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / f"{name}.png")
        plt.close(fig)
        paths[name] = out / f"{name}.png"
    fig, ax = plt.subplots(figsize=(8, 3.6), dpi=100)
    x = np.arange(len(params))
    sel = ["pyramid:alpha=28.7", "cone:4"]
    wd = 0.8 / (len(presets) * len(sel))
    i = 0
    for j, p in enumerate(presets):
        for s in sel:
            if s not in vals[p]:
                continue
            ax.bar(x - 0.4 + wd * (i + 0.5), [gain(p, s, q.key) for q in params], wd * 0.9, color=f"C{j}",
                   alpha=0.4 if "cone" in s else 0.8, label=f"{p}: {s}")
            i += 1
    ax.axhline(1.0, color="0.5", lw=0.8)
    ax.set_xticks(x, [q.label.split(" (")[0] for q in params], fontsize=8)
    ax.set_ylabel("gain over the orthogonal triad")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(out / "sweep_grade.png")
    plt.close(fig)
    paths["sweep_grade"] = out / "sweep_grade.png"
    md = ["# Design sweep (covariance analysis)", "",
          f"Campaign '{campaign}'; gain = 2σ(orthogonal) / 2σ(configuration) at the evaluation epochs, from "
          f"the covariance (no sampling noise); {len(cfgs)} configurations × {len(presets)} grades in {wall:.1f} s "
          f"wall, {cpu:.1f} s CPU.", ""]
    for p in presets:
        md += [f"## {p}", "", "| configuration | " + " | ".join(f"{q.label.split(' (')[0]} 2σ | gain | geometry"
                                                             for q in params) + " |",
               "|---|" + "---|---|---|" * len(params)]
        for c in cfgs:
            cells = [c]
            for q in params:
                cells += [fmt(vals[p][c][q.key], q.unit), f"{gain(p, c, q.key):.3f}",
                          f"{predicted_ratio('orthogonal', canonical_config(c), q.axes):.3f}"]
            md.append("| " + " | ".join(cells) + " |")
        md.append("")
    (out / "sweep.md").write_text("\n".join(md) + "\n")
    paths["sweep_md"] = out / "sweep.md"
    return {"values": vals, "paths": paths, "wall_s": wall, "cpu_s": cpu}
