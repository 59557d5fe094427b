"""``redins paper-fit``: fit the model's free knobs so the *orthogonal* column matches the
paper's orthogonal column, then read the *pyramid* column at the same knobs as a
prediction of the paper's redundant column.

The paper gives neither its sensors' figures, nor its aiding or outage pattern, nor where
in the flight its "2σ over 5 hours" is taken (PAPER.md §8). Those are the knobs:

* ``s`` — a **sensor-grade scale**: every error figure of the sensor preset (biases, bias
  instability, noise densities, random walks, scale factor, non-linearity, misalignment,
  g-sensitivity, temperature coefficients) multiplied by s; range, filter, ADC unchanged;
* ``τ`` — the **outage length** (equivalently, the evaluation epoch: τ seconds into a GNSS
  outage; the navigation at t0 + τ does not depend on how long the outage goes on after).

Procedure (docs/evaluation.md, "Fitting the paper's orthogonal column"):

1. for each s of a grid, one campaign ``paper-fit`` (the paper flight, GNSS + baro +
   magnetometer, 10-min outages every 20 min) with both configurations, evaluated at
   τ ∈ ``TAUS`` into every outage — each τ its own evaluation class;
2. the orthogonal 2σ of the seven Table-1 rows on that (s, τ) grid, interpolated
   bilinearly in (ln s, ln τ) (exact for power laws);
3. (s*, τ*) = argmin Σ_rows (ln model_orth − ln paper_orth)² (least squares on log ratios
   over the seven rows), by a grid start and a bounded Nelder-Mead refinement;
4. a confirmation campaign at s* evaluated at τ*: both columns, the pyramid's beside the
   paper's redundant column, with the ratio and its interval.

Which rows a knob can move is measured, not asserted: the sensitivity ∂ln y/∂ln s and
∂ln y/∂ln τ on the grid; a row both leave within 5 % is one "no honest knob can" reach.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import tomli_w

from redins.core.config import load_toml, preset_path
from redins.core.errors import ConfigError
from redins.evaluation.campaign import flight_duration, load_campaign, run_campaign
from redins.evaluation.report import PARAMETERS, _fmt, aggregate, ratio_text, table_rows
from redins.sensors.presets import load_sensor_preset
from redins.core import lazy

interpolate = lazy.module("scipy.interpolate")
optimize = lazy.module("scipy.optimize")

__all__ = ["TAUS", "SCALES", "ERROR_KEYS", "scaled_preset", "fit_spec", "grid_from_dirs", "fit_knobs",
           "paper_targets", "row_value", "FitResult"]

TAUS = (30.0, 60.0, 90.0, 120.0, 180.0, 240.0, 360.0, 480.0, 600.0)
"""s into each outage at which the errors are taken (the τ grid)."""
SCALES = (0.25, 0.5, 1.0)
"""Default sensor-grade scales of the grid."""

ERROR_KEYS = ("bias_turn_on_", "bias_instability_dph", "bias_instability_dps", "bias_instability_ug",
              "bias_instability_mg", "arw_", "noise_density_", "rate_random_walk_", "vrw_",
              "accel_random_walk_", "scale_factor_ppm", "nonlinearity_ppm_fs", "misalignment_",
              "g_sensitivity_", "bias_tempco_", "scale_factor_tempco_")
"""Prefixes of the preset keys that are error figures (scaled by s)."""


def scaled_preset(preset: str, s: float, out: str | Path) -> Path:
    """Write the sensor preset ``preset`` with every error figure × ``s`` to ``out``.

    Parameters
    ----------
    preset : str
        A preset name (presets/sensors) or a TOML path.
    s : float
        Sensor-grade scale (> 0): 1 is the preset itself, 0.5 a sensor twice as good.
    out : path
        The TOML file to write.
    """
    if not (s > 0 and math.isfinite(s)):
        raise ConfigError(f"sensor-grade scale {s}: must be > 0")
    data = load_toml(preset_path("sensors", preset))
    for kind in ("gyro", "accel"):
        tab = data.get(kind, {})
        for k, v in list(tab.items()):
            if isinstance(v, (int, float)) and not isinstance(v, bool) and k.startswith(ERROR_KEYS):
                tab[k] = float(v) * float(s)
    data["description"] = f"{data.get('description', preset)} — error figures × {s:g} (paper-fit)"
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(tomli_w.dumps(data))
    load_sensor_preset(out)  # validated
    return out


def fit_spec(preset_path: str | Path, taus=TAUS, every: float = 1200.0, length: float = 600.0,
             first: float = 1200.0, runs: int = 12):
    """The ``paper-fit`` campaign for one sensor-grade scale: its preset, outages of
    ``length`` s every ``every`` s from ``first``, evaluated τ s into each outage."""
    spec = load_campaign("paper-fit", preset=str(preset_path), runs=runs)
    dur = flight_duration(spec)
    starts = [w[0] for w in spec.outages.resolve(dur)]
    at = sorted({round(a + t, 2) for a in starts for t in taus if t <= length and a + t <= dur})
    return load_campaign(spec, evaluate={"at": at, "headline": f"outage:{max(t for t in taus if t <= length):g}"})


def row_value(row, key: str) -> float:
    """A Table-1 row's value in the paper's form: heading as the °·cos φ coefficient,
    altitude in % of the flight height, the rest the 2σ itself."""
    p = row["param"]
    if p.key == "heading":
        return float(row["cos_form"][key])
    if p.key == "altitude":
        return float(row["percent"][key])
    return float(row["eval"][key])


def paper_targets() -> dict[str, tuple[float, float]]:
    """The paper's (orthogonal, redundant) values per row, in the paper's form
    (heading °·cos φ coefficient, altitude %)."""
    out = {}
    for p in PARAMETERS:
        if p.key == "heading":
            out[p.key] = (0.45, 0.3)
        elif p.key == "altitude":
            out[p.key] = (5.0, 5.0)
        else:
            out[p.key] = (float(p.paper_orth), float(p.paper_red))
    return out


def grid_from_dirs(dirs: dict[float, str | Path]) -> dict[str, Any]:
    """The (s, τ) grid of both columns from one campaign directory per scale.

    Returns
    -------
    dict
        ``scales`` (S,), ``taus`` (T,), ``rows`` (names), ``orth``/``red`` arrays
        (S, T, rows) of row values in the paper's form, and ``ratio`` (S, T, rows) of
        report.LogRatio.
    """
    scales = sorted(dirs)
    taus = None
    orth, red, ratio = [], [], []
    rows_names = None
    for s in scales:
        agg = aggregate(dirs[s])
        cls = [c for c in agg.classes if c.key.startswith("outage:")]
        t_here = [float(c.key.split(":")[1]) for c in cls]
        if taus is None:
            taus = t_here
        elif t_here != taus:
            raise ConfigError(f"{dirs[s]}: evaluation epochs {t_here} differ from the other scales' {taus}")
        k0 = agg.configs[0]["key"]
        k1 = agg.configs[1]["key"] if len(agg.configs) > 1 else None
        o_s, r_s, q_s = [], [], []
        for c in cls:
            rows = table_rows(agg, c, coverage=False)
            rows_names = [r["param"].key for r in rows]
            o_s.append([row_value(r, k0) for r in rows])
            r_s.append([row_value(r, k1) if k1 else math.nan for r in rows])
            q_s.append([r["ratio"].get(k1) for r in rows])
        orth.append(o_s)
        red.append(r_s)
        ratio.append(q_s)
    return {"scales": np.asarray(scales, float), "taus": np.asarray(taus, float), "rows": rows_names,
            "orth": np.asarray(orth, float), "red": np.asarray(red, float), "ratio": ratio}


def _interp(grid_vals: np.ndarray, ls: np.ndarray, lt: np.ndarray, x: float, y: float) -> np.ndarray:
    """Bilinear interpolation of ln values (S, T, rows) at (ln s = x, ln τ = y)."""

    f = interpolate.RegularGridInterpolator((ls, lt), np.log(grid_vals), method="linear", bounds_error=False, fill_value=None)
    return f([[x, y]])[0]


@dataclass
class FitResult:
    """The fitted knobs, the model's orthogonal and pyramid rows at them, the residuals
    ln(model/paper) per row, and the rows' sensitivities to each knob on the grid."""

    s: float
    tau: float
    rows: list[str]
    orth: np.ndarray
    red: np.ndarray
    resid: np.ndarray
    cost: float
    sens_s: np.ndarray
    sens_tau: np.ndarray
    targets: dict[str, tuple[float, float]] = field(default_factory=dict)
    best_alone: np.ndarray | None = None
    """Per row, the smallest |ln(model/paper)| any (s, τ) of the grid gives that row on its own."""
    fit_rows: list[str] = field(default_factory=list)
    at_edge: str = ""
    """Which knob ended on the grid's edge ("" when neither)."""

    def reachable(self, tol: float = 0.05) -> np.ndarray:
        """Rows some knob moves by more than ``tol`` in ln per e-fold of the knob."""
        return (np.abs(self.sens_s) > tol) | (np.abs(self.sens_tau) > tol)


def fit_knobs(grid: dict[str, Any], targets: dict[str, tuple[float, float]] | None = None,
              rows: list[str] | None = None) -> FitResult:
    """Least squares on log ratios: (s*, τ*) minimising Σ (ln orth(s, τ) − ln paper_orth)²
    over ``rows`` (default: all seven), inside the grid.

    Parameters
    ----------
    grid : dict
        :func:`grid_from_dirs`.
    targets : dict, optional
        Row → (orthogonal, redundant) target in the paper's form; default :func:`paper_targets`.
    """

    targets = targets or paper_targets()
    names = grid["rows"]
    use = [i for i, n in enumerate(names) if (rows is None or n in rows) and n in targets]
    ls, lt = np.log(grid["scales"]), np.log(grid["taus"])
    orth = grid["orth"]
    lp = np.log([targets[names[i]][0] for i in use])

    def cost(v):
        m = _interp(orth, ls, lt, float(v[0]), float(v[1]))[use]
        return float(np.sum((m - lp) ** 2))

    # start: the best grid node, then a bounded refinement
    best = min(((cost([a, b]), a, b) for a in ls for b in lt))
    bounds = [(ls[0], ls[-1]), (lt[0], lt[-1])]
    opt = optimize.minimize(cost, x0=[best[1], best[2]], method="Nelder-Mead", bounds=bounds,
                   options={"xatol": 1e-4, "fatol": 1e-8, "maxiter": 2000})
    x, y = (opt.x if opt.fun <= best[0] else (best[1], best[2]))
    lo = _interp(orth, ls, lt, x, y)
    lr = _interp(grid["red"], ls, lt, x, y) if np.isfinite(grid["red"]).all() else np.full(len(names), np.nan)
    # sensitivities: finite differences of the interpolant over the grid's extent
    hs, ht = 0.25 * (ls[-1] - ls[0]), 0.25 * (lt[-1] - lt[0])
    xs = np.clip([x - hs, x + hs], ls[0], ls[-1])
    ys = np.clip([y - ht, y + ht], lt[0], lt[-1])
    sens_s = (_interp(orth, ls, lt, xs[1], y) - _interp(orth, ls, lt, xs[0], y)) / max(xs[1] - xs[0], 1e-12)
    sens_t = (_interp(orth, ls, lt, x, ys[1]) - _interp(orth, ls, lt, x, ys[0])) / max(ys[1] - ys[0], 1e-12)
    lp_all = np.array([math.log(targets[n][0]) if n in targets else math.nan for n in names])
    resid = lo - lp_all
    # what each row could reach on its own: a fine sweep of the interpolant over the grid
    xx, yy = np.meshgrid(np.linspace(ls[0], ls[-1], 41), np.linspace(lt[0], lt[-1], 41), indexing="ij")

    f = interpolate.RegularGridInterpolator((ls, lt), np.log(orth), method="linear")
    dev = np.abs(f(np.column_stack([xx.ravel(), yy.ravel()])) - lp_all[None, :])
    edge = []
    for v, ax, name in ((x, ls, "s"), (y, lt, "τ")):
        if abs(v - ax[0]) < 1e-3 or abs(v - ax[-1]) < 1e-3:
            edge.append(f"{name} = {math.exp(v):.4g}, grid {math.exp(ax[0]):.4g} … {math.exp(ax[-1]):.4g}")
    return FitResult(float(math.exp(x)), float(math.exp(y)), list(names), np.exp(lo), np.exp(lr), resid,
                     float(cost([x, y])), sens_s, sens_t, targets, dev.min(axis=0),
                     [names[i] for i in use], "; ".join(edge))


def fit_markdown(fit: FitResult, confirm: tuple[list[dict[str, Any]], str, str] | None = None,
                 command: str = "") -> str:
    """The fit's report: knobs, per row the model's orthogonal value against the paper's,
    the residual, whether a knob can move the row; then the pyramid column beside the
    paper's redundant column (from the confirmation campaign when given)."""
    by = {p.key: p for p in PARAMETERS}

    def val(k, v):
        if k == "heading":
            return f"{v:.3f}°·cos φ"
        if k == "altitude":
            return f"{v:.2f} %"
        return _fmt(v, by[k].unit)

    src = ("the confirmation campaign at the fitted knobs" if confirm else "the grid, interpolated")
    lines = [f"Fitted knobs: sensor-grade scale s = {fit.s:.3f} (every error figure of the preset × s), "
             f"outage length / evaluation epoch τ = {fit.tau:.0f} s into each GNSS outage; "
             f"cost Σ ln² = {fit.cost:.3f} over {len(fit.fit_rows)} rows" + (f"; {command}" if command else "") + f". Model columns from {src}.", ""]
    conf = {r["param"].key: r for r in confirm[0]} if confirm else None
    if fit.at_edge:
        lines += [f"**The optimum is on the edge of the grid** ({fit.at_edge}): the least-squares minimum lies "
                  "outside it; extend the grid (`--scales`) to locate it.", ""]
    head = ["row", "paper orthogonal", "model orthogonal", "ln(model/paper)", "∂ln/∂ln s", "∂ln/∂ln τ",
            "a knob moves it", "paper redundant", "model pyramid", "paper ratio", "model ratio"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    reach = fit.reachable()
    for i, k in enumerate(fit.rows):
        po, pr = fit.targets[k]
        mo, mr = fit.orth[i], fit.red[i]
        rt = f"{mo / mr:.2f}" if math.isfinite(mr) else "–"
        if conf is not None:
            row, k0, k1 = conf[k], confirm[1], confirm[2]
            mo, mr = row_value(row, k0), row_value(row, k1)
            rt = ratio_text(row["ratio"][k1])
        lines.append("| " + " | ".join([
            by[k].label, val(k, po), val(k, mo), f"{math.log(mo / po):+.2f}", f"{fit.sens_s[i]:+.2f}",
            f"{fit.sens_tau[i]:+.2f}", "yes" if reach[i] else "**no**", val(k, pr), val(k, mr),
            f"{by[k].paper_ratio:g}", rt]) + " |")
    lines.append("")
    tol = math.log(1.25)
    near = [k for i, k in enumerate(fit.rows) if abs(fit.resid[i]) <= tol]
    alone = [k for i, k in enumerate(fit.rows) if abs(fit.resid[i]) > tol and fit.best_alone is not None
             and fit.best_alone[i] <= tol]
    never = [k for i, k in enumerate(fit.rows) if abs(fit.resid[i]) > tol and k not in alone]
    lab = {k: by[k].label for k in fit.rows}
    lines.append(f"Fitted over: {', '.join(lab[k] for k in fit.fit_rows)}. Within 25 % of the paper's orthogonal "
                 f"value at the fitted knobs: {', '.join(lab[k] for k in near) or 'none'}. Reachable on its own by "
                 f"some knob setting of the grid, but not together with the others: "
                 f"{', '.join(lab[k] for k in alone) or 'none'}. No knob setting of the grid brings within 25 %: "
                 f"{', '.join(lab[k] + (f' (best {math.exp(fit.best_alone[fit.rows.index(k)]):.1f}× off)' if fit.best_alone is not None else '') for k in never) or 'none'}.")
    if conf is not None:
        k1 = confirm[2]
        inside = [k for k in fit.rows if conf[k]["ratio"][k1].contains(by[k].paper_ratio)]
        outside = [k for k in fit.rows if k not in inside]
        lines.append("")
        lines.append(f"The pyramid at the same knobs (the prediction of the paper's redundant column): the paper's "
                     f"ratio is inside the measured interval for {', '.join(lab[k] for k in inside) or 'no row'}; "
                     f"outside for {', '.join(lab[k] for k in outside) or 'no row'}. A shared sensor (barometer, "
                     "magnetometer) gives both systems the same error whatever the knobs: its ratio is 1.")
    return "\n".join(lines) + "\n"


def run_paper_fit(out: str | Path, scales=SCALES, runs: int = 12, preset: str = "paper", jobs: int | None = None,
                  resume: bool = False, overwrite: bool = False, confirm_runs: int | None = None,
                  runner: Callable[..., Any] | None = None,
                  progress: Callable[[str, int, int], None] | None = None) -> dict[str, Any]:
    """The whole procedure into ``out``: one campaign per scale (``out/s<scale>``), the
    fit, the confirmation campaign at (s*, τ*) (``out/confirm``, ``confirm_runs`` runs,
    default ``runs``; 0: none), and ``out/paper-fit.md``. Returns the grid, the fit and the
    confirmation rows."""
    run = runner or run_campaign
    out = Path(out)
    dirs = {}
    for s in scales:
        pth = scaled_preset(preset, s, out / "presets" / f"s{s:g}.toml")
        d = out / f"s{s:g}"
        run(fit_spec(pth, runs=runs), d, runs=runs, jobs=jobs, resume=resume, overwrite=overwrite,
            progress=(lambda dn, tot, s=s: progress(f"s = {s:g}", dn, tot)) if progress else None)
        dirs[float(s)] = d
    grid = grid_from_dirs(dirs)
    fit7 = fit_knobs(grid)
    # rows no knob setting of the grid brings within 25 % would only drag the knobs to the
    # grid's edge: the confirmed fit leaves them out (both fits are printed)
    reach = [k for i, k in enumerate(fit7.rows) if fit7.best_alone[i] <= math.log(1.25)]
    fit = fit_knobs(grid, rows=reach) if reach and len(reach) < len(fit7.rows) else fit7
    conf = None
    n_conf = runs if confirm_runs is None else int(confirm_runs)
    if n_conf > 0:
        s_fit, tau = round(fit.s, 3), round(fit.tau)
        # named by the knobs: a refit that moves them runs a new confirmation
        pth = scaled_preset(preset, s_fit, out / "presets" / f"fitted_s{s_fit:g}.toml")
        d = out / f"confirm_s{s_fit:g}_tau{tau:g}"
        run(fit_spec(pth, taus=(float(tau),), runs=n_conf), d, runs=n_conf, jobs=jobs, resume=resume,
            overwrite=overwrite,
            progress=(lambda dn, tot: progress("confirm", dn, tot)) if progress else None)
        agg = aggregate(d)
        rows = table_rows(agg, agg.headline)
        conf = (rows, agg.configs[0]["key"], agg.configs[1]["key"])
    md = ["# Fitting the paper's orthogonal column", "",
          f"Grid: sensor-grade scales {', '.join(f'{s:g}' for s in scales)} × τ = "
          f"{', '.join(f'{t:g}' for t in grid['taus'])} s, {runs} runs per scale (campaign `paper-fit`, preset "
          f"'{preset}'); confirmation: {n_conf} runs at the fitted knobs.", "",
          "## 1. Least squares over the seven rows (from the grid)", "",
          fit_markdown(fit7),
          "## 2. Least squares over the rows some knob setting can reach, confirmed at its knobs", "",
          fit_markdown(fit, conf, command=f"`redins paper-fit --out {out}`")]
    (out / "paper-fit.md").write_text("\n".join(md))
    return {"grid": grid, "fit": fit, "fit7": fit7, "confirm": conf, "path": out / "paper-fit.md"}
