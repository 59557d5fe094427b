"""``redins covariance``: the linear covariance analysis, Table 1 without sampling noise and
the error budget (``docs/covariance.md``)."""

from __future__ import annotations

import math
from pathlib import Path

import click

from redins.cli.compare import DEFAULT_CAMPAIGN, _split

# the paper's Table 1 (2σ, redundant system) as the default target of the "what it would take" scan
PAPER_TARGET = {"horizontal": 450.0, "rollpitch": 0.22, "ground_speed": 8.0}


def run_covariance(campaign: str, configs: list[str] | None, out: Path, *, preset=None, aiding=None,
                   mc: Path | None = None, common_mode: dict | None = None, total: bool = False,
                   flicker_per_decade: int | None = 1, targets: dict[str, float] | None = None,
                   plots: bool = True, quiet: bool = False) -> dict:
    """Run the analysis for every configuration and write DIR/table1.md, budget.md,
    whatif.md (and mc_compare.md with ``mc``), sigma_vs_time.png and budget.png."""
    import time

    from rich.console import Console

    from redins.evaluation import covariance_report as cr
    from redins.evaluation.campaign import config_label, load_campaign
    from redins.evaluation.covariance import analyse

    con = Console(width=160)
    spec = load_campaign(campaign, preset=preset, aiding=aiding)
    cfgs = configs or list(spec.configs)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    res = {}
    for c in cfgs:
        try:
            res[c] = analyse(spec, c, total=total, flicker_per_decade=flicker_per_decade, common_mode=common_mode)
        except ValueError as exc:
            from redins.core.errors import ConfigError

            raise ConfigError(str(exc)) from None
    wall = time.perf_counter() - t0
    classes = cr.eval_classes(spec, res[cfgs[0]])
    rows = cr.table1(res, classes)
    labels = {c: config_label(c) for c in cfgs}
    md = [f"# Table 1 from the covariance analysis — campaign '{spec.name}'", "",
          "2σ = the 95th percentile of |error| pooled over the evaluation epochs of the class (the "
          "Monte Carlo's definition, from the analytic Gaussian mixture); ratio = reference / other.", ""]
    head = "| class | parameter | " + " | ".join(labels[c] for c in cfgs) + " | " + " | ".join(
        f"ratio {labels[cfgs[0]]} / {labels[c]}" for c in cfgs[1:]) + " |"
    md += [head, "|" + "---|" * (2 + 2 * len(cfgs) - 1)]
    for r in rows:
        p = r["param"]
        md.append(f"| {r['class']} | {cr.LABELS[p]} | " + " | ".join(cr.fmt(r["values"][c], cr.UNITS[p]) for c in cfgs)
                  + " | " + " | ".join(f"{r['ratio'][c]:.2f}" for c in cfgs[1:]) + " |")
    (out / "table1.md").write_text("\n".join(md) + "\n")
    # budget
    bud = {}
    bmd = ["# Error budget (share of each parameter's variance, %)", ""]
    for cname, _ in classes.items():
        for p in cr.PARAMS:
            for c in cfgs:
                bud[(cname, p, c)] = cr.budget(res[c], classes[cname], p)
    groups = [g for g in res[cfgs[0]].groups if g != "total"]
    for cname in classes:
        bmd += [f"## {cname}", "", "| group | " + " | ".join(f"{cr.LABELS[p]} {labels[c]}" for p in cr.PARAMS
                                                         for c in cfgs) + " |",
                "|---|" + "---|" * (len(cr.PARAMS) * len(cfgs))]
        for g in groups:
            bmd.append(f"| {g} | " + " | ".join(f"{100 * bud[(cname, p, c)].get(g, 0.0):.1f}" for p in cr.PARAMS
                                               for c in cfgs) + " |")
        bmd.append("| sum | " + " | ".join(
            f"{100 * sum(v for k, v in bud[(cname, p, c)].items() if k != 'total_var'):.1f}"
            for p in cr.PARAMS for c in cfgs) + " |")
        bmd.append("")
    (out / "budget.md").write_text("\n".join(bmd) + "\n")
    # what it would take: the variance factor on the largest group of the last configuration
    tg = targets if targets is not None else PAPER_TARGET
    wmd = ["# What it would take", "", "Variance factor f on one source group that brings the 2σ of the last "
           "configuration to the target (σ of that group × √f); '–': not reachable by that group alone.", "",
           "| class | parameter | target | now | group | factor f | σ factor √f |", "|---|---|---|---|---|---|---|"]
    cl = cfgs[-1]
    for cname, idx in classes.items():
        for p, target in tg.items():
            b = bud[(cname, p, cl)]
            top = sorted((k for k in b if k != "total_var"), key=lambda k: -b[k])[:3]
            now = cr.param_at(res[cl], idx, p)
            for g in top:
                f = cr.grade_needed(res[cl], idx, p, g, target)
                wmd.append(f"| {cname} | {cr.LABELS[p]} | {cr.fmt(target, cr.UNITS[p])} | {cr.fmt(now, cr.UNITS[p])} "
                           f"| {g} | {f:.3g} | {math.sqrt(f) if math.isfinite(f) else math.nan:.3g} |")
    (out / "whatif.md").write_text("\n".join(wmd) + "\n")
    cmp_rows = None
    if mc is not None:
        cmp_rows = cr.mc_compare(mc, spec, res, classes)
        cmd = ["# Covariance analysis against the Monte Carlo", "",
               f"Monte Carlo: `{mc}` ({cmp_rows[0]['runs'] if cmp_rows else 0} runs); P95 of |error| with its 95 % "
               "order-statistic interval; analytic: the same percentile from the covariance.", "",
               "| configuration | class | parameter | Monte Carlo 2σ [95 % CI] | covariance 2σ | inside | cov/MC |",
               "|---|---|---|---|---|---|---|"]
        for r in cmp_rows:
            u = cr.UNITS[r["param"]]
            cmd.append(f"| {labels[r['config']]} | {r['class']} | {cr.LABELS[r['param']]} | {cr.fmt(r['mc'], u)} "
                       f"[{cr.fmt(r['lo'], u)}, {cr.fmt(r['hi'], u)}] | {cr.fmt(r['cov'], u)} | "
                       f"{'yes' if r['inside'] else 'no'} | {r['cov'] / r['mc']:.2f} |")
        (out / "mc_compare.md").write_text("\n".join(cmd) + "\n")
    if plots:
        _plots(res, classes, bud, cfgs, labels, groups, out)
    if not quiet:
        con.print("\n".join(md[4:]), highlight=False)
        if cmp_rows is not None:
            n_in = sum(r["inside"] for r in cmp_rows)
            con.print(f"inside the Monte Carlo interval: {n_in} of {len(cmp_rows)} (mc_compare.md)", highlight=False)
        con.print(f"{len(cfgs)} configurations in {wall:.1f} s; outputs in {out.resolve()}", highlight=False)
    return {"results": res, "rows": rows, "budget": bud, "classes": classes, "mc": cmp_rows, "wall_s": wall}


def _plots(res, classes, bud, cfgs, labels, groups, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from redins.evaluation import covariance_report as cr

    fig, axs = plt.subplots(len(cr.PARAMS), 1, figsize=(10, 2.0 * len(cr.PARAMS)), sharex=True, dpi=90)
    for ax, p in zip(axs, cr.PARAMS):
        for j, c in enumerate(cfgs):
            r = res[c]
            P, vb = r.total()
            s = np.array([math.sqrt(sum(np.trace(b) for b in cr.param_cov(P[i], float(vb[i]), r.x[i], p))
                                    / (2.0 if p == "rollpitch" else 1.0)) for i in range(r.t.size)])
            col = f"C{j}"
            ax.plot(r.t / 3600.0, s, color=col, lw=0.8, label=f"{labels[c]} 1σ")
            ax.plot(r.t / 3600.0, 2 * s, color=col, lw=0.8, ls="--", label=f"{labels[c]} 2σ")
        ax.set_ylabel(f"{p} ({cr.UNITS[p]})", fontsize=8)
        ax.set_yscale("log")
        ax.grid(True, lw=0.3)
    axs[0].legend(fontsize=7, ncol=2)
    axs[-1].set_xlabel("time (h)")
    fig.tight_layout()
    fig.savefig(out / "sigma_vs_time.png")
    plt.close(fig)
    for cname in classes:
        fig, ax = plt.subplots(figsize=(12, 4.5), dpi=90)
        x = np.arange(len(cr.PARAMS))
        wd = 0.8 / len(cfgs)
        cmap = plt.get_cmap("tab20")
        # heights: each group's variance in % of the reference configuration's total, so a
        # source the geometry divides shrinks from the first bar to the next and a shared
        # aid keeps its height
        ref_tot = np.array([bud[(cname, p, cfgs[0])]["total_var"] for p in cr.PARAMS])
        for j, c in enumerate(cfgs):
            bottom = np.zeros(len(cr.PARAMS))
            scale = np.array([bud[(cname, p, c)]["total_var"] for p in cr.PARAMS]) / np.where(ref_tot > 0, ref_tot, 1)
            for gi, g in enumerate(groups):
                v = np.array([100 * bud[(cname, p, c)].get(g, 0.0) for p in cr.PARAMS]) * scale
                ax.bar(x - 0.4 + wd * (j + 0.5), v, wd * 0.9, bottom=bottom, color=cmap(gi % 20),
                       label=g if j == 0 else None, edgecolor="k" if j else "none", lw=0.3)
                bottom += v
        ax.set_xticks(x, [cr.LABELS[p].replace(" (3-D)", "\n(3-D)").replace(" position", "\nposition")
                          .replace(" altitude error", "\naltitude error") for p in cr.PARAMS], fontsize=7)
        ax.set_ylabel(f"variance, % of the {labels[cfgs[0]]} total")
        ax.set_title(f"error budget, {cname} (bars: " + ", ".join(labels[c] for c in cfgs) + ")", fontsize=9)
        ax.legend(fontsize=6, ncol=2, bbox_to_anchor=(1.0, 1.0), loc="upper left")
        fig.tight_layout()
        fig.savefig(out / f"budget_{cname.replace(' ', '_')}.png")
        plt.close(fig)


def register(app: click.Group) -> None:
    @app.command("covariance")
    @click.argument('scenario', required=False, default=DEFAULT_CAMPAIGN)
    @click.option('--configs', default=None, help="comma list of geometries, the first is the reference")
    @click.option('--out', '-o', 'out', type=click.Path(path_type=Path), required=True, help="output directory")
    @click.option('--preset', default=None, help="sensor preset")
    @click.option('--aiding', default=None, help="aiding-sensor preset")
    @click.option('--mc', 'mc', type=click.Path(path_type=Path), default=None,
                  help="a `redins compare` directory of the same campaign: "
                       "compare with its Monte Carlo (mc_compare.md)")
    @click.option('--common-mode-dph', type=float, default=0.0, show_default=True,
                  help="what-if: a gyro drift shared by all modules, 1σ °/h")
    @click.option('--common-mode-ug', type=float, default=0.0, show_default=True,
                  help="what-if: an accelerometer bias shared by all modules, 1σ µg")
    @click.option('--common-mode-tau', type=float, default=1800.0, show_default=True, help="its correlation time, s")
    @click.option('--total', 'total', is_flag=True, default=False, help="also run every source in one augmented pass "
                                                                        "(checks the superposition)")
    @click.option('--flicker-per-decade', type=int, default=1, show_default=True,
                  help="Gauss-Markov components per decade of the flicker bias "
                       "instability (the simulator: 3)")
    @click.option('--no-plots', 'no_plots', is_flag=True, default=False, help="tables only")
    def covariance(
        scenario, configs, out, preset, aiding, mc, common_mode_dph, common_mode_ug,
        common_mode_tau, total, flicker_per_decade, no_plots,
    ) -> None:
        """Linear covariance analysis: Table 1 without sampling noise, the error budget, what it would take.

        SCENARIO: campaign name or TOML path (aids gnss/baro/mag, ekf)"""
        cm = None
        if common_mode_dph > 0 or common_mode_ug > 0:
            cm = {"gyro_dph": common_mode_dph, "accel_ug": common_mode_ug, "tau_s": common_mode_tau}
        if mc is not None and not (mc / "campaign.json").exists():
            from redins.core.errors import ConfigError

            raise ConfigError(f"--mc {mc}: not a `redins compare` directory (no campaign.json)")
        run_covariance(scenario, _split(configs), out, preset=preset, aiding=aiding, mc=mc, common_mode=cm,
                       total=total, flicker_per_decade=flicker_per_decade, plots=not no_plots)
