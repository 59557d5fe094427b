"""``redins compare``, ``redins report`` and ``redins sweep``: the paper's evaluation."""

from __future__ import annotations

from pathlib import Path

import click

DEFAULT_CAMPAIGN = "paper-outage"


def _split(s: str | None) -> list[str] | None:
    if s is None:
        return None
    # commas separate configurations, except inside a "key=value,key=value" parameter list
    out, cur = [], ""
    for tok in s.split(","):
        tok = tok.strip()
        if not tok:
            continue
        if cur and "=" in tok and ":" not in tok and "=" in cur:
            cur += "," + tok
            continue
        if cur:
            out.append(cur)
        cur = tok
    if cur:
        out.append(cur)
    return out


SHORT = {"geographic": "geographic (3-D)", "horizontal": "horizontal position", "rollpitch": "roll, pitch",
         "heading": "heading", "altitude": "altitude", "ground_speed": "ground speed",
         "baro": "baro altitude error"}


def print_table(tables, agg, console=None) -> None:
    """Table 1 in the terminal (rich): one row group per evaluation class, the headline
    class first with the paper's figures; per row the 2σ of each configuration, the ratio
    reference/other with its paired t interval and half-width, the geometric prediction.
    ``tables``: report.class_tables (a plain row list is taken as the headline class)."""
    import math

    from rich.console import Console
    from rich.table import Table

    from redins.evaluation.report import _fmt, coverage_label, ratio_text

    if tables and isinstance(tables[0], dict):
        tables = [(agg.headline, tables)]
    con = console or Console()
    cov = ""
    if len(agg.configs) > 1 and tables:
        cov = "; intervals " + coverage_label(tables[0][1][0]["ratio"][agg.configs[1]["key"]])
    t = Table(title=f"Table 1 (2σ = 1.96·σ̂, one statistic per class), {len(agg.runs)} runs, campaign "
                    f"'{agg.manifest['spec'].get('name')}'{cov}", title_justify="left")
    t.add_column("parameter", no_wrap=True)
    for c in agg.configs:
        t.add_column(c["label"], justify="right", no_wrap=True)
    for c in agg.configs[1:]:
        t.add_column("ratio [CI] ±half-width" if len(agg.configs) == 2 else f"ratio vs {c['label']}",
                     justify="right", no_wrap=True)
        t.add_column("geometry", justify="right", no_wrap=True)
    t.add_column("paper: orth. / red. (ratio)", justify="right")
    for i, (cls, rows) in enumerate(tables):
        t.add_row(("[bold]headline: " if i == 0 else "[bold]") + cls.label + "[/bold]", end_section=False)
        for j, row in enumerate(rows):
            p = row["param"]
            cells = ["  " + SHORT.get(p.key, p.label)] + [_fmt(row["eval"][c["key"]], p.unit) for c in agg.configs]
            for c in agg.configs[1:]:
                cells += [ratio_text(row["ratio"][c["key"]]), f"{row['pred'][c['key']]:.2f}"]
            cells.append(f"{p.paper_text} ({p.paper_ratio:g})" if i == 0 else "")
            t.add_row(*cells, end_section=(j == len(rows) - 1))
    con.print(t)
    rows = tables[0][1]
    notes = []
    for row in rows:
        if row["param"].key == "heading":
            notes.append("heading in the paper's form: " + ", ".join(
                f"{c['label']} {row['cos_form'][c['key']]:.3f}°·cos φ" for c in agg.configs))
        if row["param"].key == "altitude" and math.isfinite(agg.height_mean):
            notes.append(f"altitude in % of the mean flight height ({agg.height_mean:.0f} m): " + ", ".join(
                f"{c['label']} {row['percent'][c['key']]:.2f} %" for c in agg.configs))
    for n in notes:
        con.print(n, highlight=False)


def _console():
    import sys

    from rich.console import Console

    return Console() if sys.stdout.isatty() else Console(width=160)


def _progress_runner(label: str):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, \
        TimeRemainingColumn

    prog = Progress(TextColumn(label), BarColumn(), MofNCompleteColumn(), TextColumn("runs"),
                    TimeElapsedColumn(), TimeRemainingColumn(), transient=False)
    return prog


def _check_counts(runs=None, jobs=None, first_seed=None, duration=None, series_dt=None) -> None:
    """Refuse counts and times that cannot be meant (``--runs 0`` is not 'the default')."""
    import math

    from redins.core.errors import ConfigError

    if runs is not None and runs < 1:
        raise ConfigError(f"--runs {runs}: at least 1 run")
    if jobs is not None and jobs < 1:
        raise ConfigError(f"--jobs {jobs}: at least 1 worker")
    if first_seed is not None and first_seed < 0:
        raise ConfigError(f"--first-seed {first_seed}: seeds are non-negative")
    for name, v in (("--duration", duration), ("--series-dt", series_dt)):
        if v is not None and not (math.isfinite(v) and v > 0):
            raise ConfigError(f"{name} {v}: must be a positive number of seconds")


def _numbers(text: str, kind, option: str) -> list:
    """A comma list of numbers of an option, or a one-line error naming it."""
    from redins.core.errors import ConfigError

    try:
        return [kind(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ConfigError(f"{option} '{text}': expected a comma list of {kind.__name__} numbers") from None


def do_compare(campaign: str, runs, configs, out: Path, preset=None, aiding=None, jobs=None, scheduler=None,
               resume=False, first_seed=None, duration=None, series_dt=None, report=True, quiet=False,
               label="Monte Carlo", overwrite=False, target_ci=None, max_runs=None, target_rows=None,
               summary=None):
    from redins.evaluation.campaign import load_campaign, run_campaign
    from redins.evaluation.target import run_to_target
    from redins.evaluation.report import render, write_truth_track

    _check_counts(runs, jobs, first_seed, duration, series_dt)

    con = _console()
    spec = load_campaign(campaign, preset=preset, aiding=aiding, first_seed=first_seed, duration=duration,
                         series_dt=series_dt)
    cfgs = configs or spec.configs
    n = runs or spec.runs
    prog = _progress_runner(label)
    if target_ci is not None:
        def checkpoint(k, hw, nxt):
            if quiet:
                return
            worst = ", ".join(f"{r} ±{h:.3f}" for r, h in hw.items())
            tail = f" → {nxt} runs" if nxt else (" → target met" if all(h <= target_ci for h in hw.values())
                                                  else " → run limit")
            prog.console.print(f"{k} runs: half-widths {worst}{tail}", highlight=False)

        with prog:
            task = prog.add_task("runs", total=runs or None)
            tr = run_to_target(spec, out, target_ci, configs=cfgs, first_runs=runs, max_runs=max_runs or 400,
                               jobs=jobs, scheduler=scheduler, resume=resume, overwrite=overwrite,
                               rows=target_rows, on_checkpoint=checkpoint,
                               progress=lambda d, tot: prog.update(task, completed=d, total=tot))
        n = tr.runs
        write_truth_track(out, load_campaign(spec, configs=cfgs, runs=n))
        if not quiet:
            con.print(f"{tr.runs} runs ({tr.ran} computed now), target ±{target_ci:g} "
                      f"{'met' if tr.met else 'NOT met (run limit ' + str(max_runs or 400) + ')'}, "
                      f"{tr.wall_s:.1f} s", highlight=False)
        res = tr
    else:
        with prog:
            task = prog.add_task("runs", total=n)
            res = run_campaign(spec, out, configs=cfgs, runs=n, jobs=jobs, scheduler=scheduler, resume=resume,
                               overwrite=overwrite, progress=lambda d, tot: prog.update(task, completed=d, total=tot))
        write_truth_track(out, load_campaign(spec, configs=cfgs, runs=n))
        if not quiet:
            con.print(f"{len(res.ran)} runs computed, {len(res.skipped)} kept from before, {res.wall_s:.1f} s",
                      highlight=False)
    if not report:
        return res, None
    rep = render(out)
    if summary is not None:
        from redins.evaluation.report import summary_markdown

        summary = Path(summary)
        summary.parent.mkdir(parents=True, exist_ok=True)
        summary.write_text(summary_markdown(rep["aggregate"], rep["tables"], f"redins report {out} --summary {summary}"))
    if not quiet:
        print_table(rep["tables"], rep["aggregate"], con)
        con.print(f"report: {rep['paths']['index'].resolve()}", highlight=False)
        if summary is not None:
            con.print(f"summary: {summary}", highlight=False)
    return res, rep


def register(app: click.Group) -> None:
    """Register the campaign commands on ``app`` (in this order in ``redins --help``)."""
    register_paper_fit(app)
    _register_compare(app)
    _register_report(app)
    _register_sweep(app)


def _register_compare(app: click.Group) -> None:
    """``redins compare``: run (and render) a Monte Carlo campaign."""

    @app.command("compare")
    @click.argument('scenario', required=False, default=DEFAULT_CAMPAIGN)
    @click.option('--runs', '-n', 'runs', type=int, default=None, help="Monte Carlo runs (seeds)")
    @click.option('--configs', default=None, help="comma list of geometries, the first is the reference: "
                                                  "orthogonal,pyramid,cone:5,dodecahedron,pyramid:alpha=35.26")
    @click.option('--out', '-o', 'out', type=click.Path(path_type=Path), required=True,
                  help="campaign directory (runs, report)")
    @click.option('--preset', default=None, help="sensor preset (paper, tactical, consumer or a path)")
    @click.option('--aiding', default=None, help="aiding-sensor preset (default, low-cost or a path)")
    @click.option('--jobs', '-j', 'jobs', type=int, default=None, help="local worker processes (default: all cores)")
    @click.option('--scheduler', default=None, help="Dask scheduler address tcp://HOST:PORT")
    @click.option('--resume', 'resume', is_flag=True, default=False,
                  help="keep the runs already in --out and compute the rest")
    @click.option('--overwrite', 'overwrite', is_flag=True, default=False, help="replace a previous campaign in --out")
    @click.option('--first-seed', type=int, default=None, help="seed of run 0 (run i uses first_seed + i)")
    @click.option('--duration', type=float, default=None, help="navigate only the first DURATION seconds")
    @click.option('--series-dt', type=float, default=None, help="spacing of the stored error series, s")
    @click.option('--no-report', 'no_report', is_flag=True, default=False,
                  help="only run (render later with `redins report`)")
    @click.option('--target-ci', 'target_ci', type=float, default=None,
                  help="add runs in batches until every headline ratio's interval half-width is "
                       "≤ this (--runs: the first batch); resumable with --resume")
    @click.option('--max-runs', 'max_runs', type=int, default=None, help="run limit of --target-ci (default 400)")
    @click.option('--summary', 'summary', type=click.Path(path_type=Path), default=None,
                  help="also write the Markdown summary fragment "
                       "(see `redins report --summary`)")
    @click.option('--target-rows', 'target_rows', default=None,
                  help="rows --target-ci must resolve (default geographic,horizontal,rollpitch,"
                       "ground_speed; also heading, altitude, baro)")
    def compare(
        scenario, runs, configs, out, preset, aiding, jobs, scheduler, resume, overwrite,
        first_seed, duration, series_dt, no_report, target_ci, max_runs, summary, target_rows,
    ) -> None:
        """Monte Carlo comparison of sensor configurations: Table 1 and Figures 6-8.

        SCENARIO: campaign (paper-outage, paper-gnss, paper-ahrs, free-inertial, short-outage) or a
        campaign TOML path"""
        from redins.core.errors import ConfigError
        from redins.evaluation.report import PARAMETERS

        rows = None
        if target_rows is not None:
            rows = [r.strip() for r in target_rows.split(",") if r.strip()]
            known = {p.key for p in PARAMETERS}
            bad = [r for r in rows if r not in known]
            if bad or not rows:
                raise ConfigError(f"--target-rows: unknown row(s) {', '.join(bad) or '(none given)'}; "
                                  f"choose from {', '.join(sorted(known))}")
        if max_runs is not None and target_ci is None:
            raise ConfigError("--max-runs goes with --target-ci")
        do_compare(scenario, runs, _split(configs), out, preset, aiding, jobs, scheduler, resume, first_seed,
                   duration, series_dt, report=not no_report, overwrite=overwrite, target_ci=target_ci,
                   max_runs=max_runs, target_rows=rows, summary=summary)


def _register_report(app: click.Group) -> None:
    """``redins report``: re-render a campaign's report from its run files."""

    @app.command("report")
    @click.argument('directory', type=click.Path(path_type=Path))
    @click.option('--summary', 'summary', type=click.Path(path_type=Path), default=None,
                  help="also write the Markdown fragment README "
                       "and docs/evaluation.md quote to this file")
    @click.option('--into', 'into', type=click.Path(path_type=Path), multiple=True,
                  help="put the fragment between the "
                       "redins-summary markers of this file (repeatable)")
    def report(directory, summary, into) -> None:
        """Re-render a campaign's report (index.html, table1.md, figures) from its run files.

        DIRECTORY: a `redins compare` directory"""
        from redins.evaluation.report import render, splice_summary, summary_markdown

        if into and summary is None:
            from redins.core.errors import ConfigError

            raise ConfigError("--into needs --summary FILE")
        from redins.evaluation.report import SUMMARY_BEGIN, SUMMARY_END

        for f in into or []:
            if not f.is_file() or SUMMARY_BEGIN not in f.read_text() or SUMMARY_END not in f.read_text():
                from redins.core.errors import ConfigError

                raise ConfigError(f"--into {f}: no '{SUMMARY_BEGIN}' … '{SUMMARY_END}' markers in it")
        rep = render(directory)
        con = _console()
        if summary is not None:
            cmd = f"redins report {directory} --summary {summary}"
            frag = summary_markdown(rep["aggregate"], rep["tables"], cmd)
            summary.parent.mkdir(parents=True, exist_ok=True)
            summary.write_text(frag)
            con.print(f"summary: {summary}", highlight=False)
            for f in into or []:
                changed = splice_summary(f, frag)
                con.print(f"{f}: {'updated' if changed else 'already current'}", highlight=False)
        if rep.get("incomplete"):
            con.print(f"[bold red]{rep['incomplete']}[/]", highlight=False)
        print_table(rep["tables"], rep["aggregate"], con)
        con.print(f"report: {rep['paths']['index'].resolve()}", highlight=False)


def _register_sweep(app: click.Group) -> None:
    """``redins sweep``: the metrics across α, N and sensor grade."""

    @app.command("sweep")
    @click.argument('scenario', required=False, default="short-outage")
    @click.option('--runs', '-n', 'runs', type=int, default=30, show_default=True,
                  help="Monte Carlo runs per sensor grade")
    @click.option('--out', '-o', 'out', type=click.Path(path_type=Path), required=True, help="sweep directory")
    @click.option('--alphas', default="20,25,28.7,30,35.26,40,45,50", show_default=True,
                  help="pyramid elevations α, deg")
    @click.option('--ns', default="3,4,5,6,7,8", show_default=True, help="cone sizes N (at the isotropic α = 35.26°)")
    @click.option('--presets', default="paper,tactical,consumer", show_default=True, help="sensor grades (presets)")
    @click.option('--jobs', '-j', 'jobs', type=int, default=None, help="local worker processes")
    @click.option('--scheduler', default=None, help="Dask scheduler address tcp://HOST:PORT")
    @click.option('--resume', 'resume', is_flag=True, default=False, help="keep finished runs")
    @click.option('--overwrite', 'overwrite', is_flag=True, default=False,
                  help="replace previous sweep campaigns in --out")
    @click.option('--method', 'method', default="montecarlo", show_default=True,
                  help="montecarlo (the chain's runs) or covariance "
                       "(the linear covariance analysis, docs/covariance.md)")
    def sweep(scenario, runs, out, alphas, ns, presets, jobs, scheduler, resume, overwrite, method) -> None:
        """The same metrics across α (pyramid), N (cone) and sensor grade, drawn as curves.

        SCENARIO: campaign to sweep (name or TOML path)"""
        from redins.evaluation.report import render_sweep

        con = _console()
        _check_counts(runs, jobs)
        a_list = _numbers(alphas, float, "--alphas")
        n_list = _numbers(ns, int, "--ns")
        from redins.core.errors import ConfigError

        if any(not 0.0 < a < 90.0 for a in a_list):
            raise ConfigError(f"--alphas '{alphas}': elevations must be in (0, 90)°")
        if any(n < 3 for n in n_list):
            raise ConfigError(f"--ns '{ns}': a cone needs N ≥ 3 axes")
        p_list = [p.strip() for p in presets.split(",") if p.strip()]
        if method not in ("montecarlo", "covariance"):
            from redins.core.errors import ConfigError

            raise ConfigError(f"--method {method!r}: give montecarlo or covariance")
        if method == "covariance":
            from redins.evaluation.covariance_report import sweep_covariance

            try:
                res = sweep_covariance(scenario, p_list, a_list, n_list, out)
            except ValueError as exc:
                from redins.core.errors import ConfigError

                raise ConfigError(str(exc)) from None
            con.print(f"{res['wall_s']:.1f} s ({res['cpu_s']:.1f} s CPU); sweep report: "
                      f"{res['paths']['sweep_md'].resolve()}", highlight=False)
            return
        cfgs = ["orthogonal"] + [f"pyramid:alpha={a:g}" for a in a_list] + [f"cone:{n}" for n in n_list]
        for p in p_list:
            do_compare(scenario, runs, cfgs, out / p, preset=p, jobs=jobs, scheduler=scheduler, resume=resume,
                       report=False, quiet=True, label=f"sweep {p}", overwrite=overwrite)
        res = render_sweep(out, p_list, a_list, n_list)
        for line in res["summary"]:
            con.print(line, highlight=False)
        con.print(f"sweep report: {res['paths']['index'].resolve()}", highlight=False)


def register_paper_fit(app: click.Group) -> None:
    @app.command("paper-fit")
    @click.option('--out', '-o', 'out', type=click.Path(path_type=Path), required=True,
                  help="directory: one campaign per scale, the fit, paper-fit.md")
    @click.option('--scales', default="0.25,0.5,1", show_default=True,
                  help="sensor-grade scales of the grid (error figures × s)")
    @click.option('--runs', '-n', 'runs', type=int, default=12, show_default=True, help="Monte Carlo runs per scale")
    @click.option('--confirm-runs', type=int, default=None, help="runs of the confirmation campaign at the fitted "
                                                                 "knobs (default --runs; 0: none)")
    @click.option('--preset', default="paper", show_default=True, help="sensor preset to scale")
    @click.option('--jobs', '-j', 'jobs', type=int, default=None, help="local worker processes")
    @click.option('--resume', 'resume', is_flag=True, default=False, help="keep finished runs")
    @click.option('--overwrite', 'overwrite', is_flag=True, default=False, help="replace previous campaigns in --out")
    def paper_fit(out, scales, runs, confirm_runs, preset, jobs, resume, overwrite) -> None:
        """Fit the sensor grade and the outage length so the orthogonal column matches the paper's, then
        set the pyramid's column at the same knobs beside the paper's redundant column."""
        from redins.core.errors import ConfigError
        from redins.evaluation.paperfit import run_paper_fit

        try:
            s_list = [float(x) for x in scales.split(",") if x.strip()]
        except ValueError:
            raise ConfigError(f"--scales '{scales}': give numbers, e.g. 0.25,0.5,1") from None
        if len(s_list) < 2 or any(not (x > 0) for x in s_list) or len(set(s_list)) != len(s_list):
            raise ConfigError(f"--scales '{scales}': at least two different scales > 0")
        if runs < 3:
            raise ConfigError(f"--runs {runs}: the fit needs at least 3 runs per scale")
        con = _console()
        prog = _progress_runner("paper-fit")
        with prog:
            task = prog.add_task("runs", total=runs)
            res = run_paper_fit(out, sorted(s_list), runs, preset, jobs, resume, overwrite, confirm_runs,
                                progress=lambda lab, d, tot: prog.update(task, completed=d, total=tot,
                                                                         description=lab))
        con.print(res["path"].read_text(), highlight=False)
        con.print(f"fit: {res['path'].resolve()}", highlight=False)
