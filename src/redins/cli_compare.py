"""``redins compare``, ``redins report`` and ``redins sweep``: the paper's evaluation."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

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


def print_table(rows, agg, console=None) -> None:
    """Table 1 in the terminal (rich): 2σ at the evaluation epochs per configuration, the
    ratio reference/other with its 95 % bootstrap interval, the geometric prediction and
    the paper's figures (the report adds the whole-flight columns)."""
    import math

    from rich.console import Console
    from rich.table import Table

    from .report import _fmt

    con = console or Console()
    ref = agg.ref
    t = Table(title=f"Table 1 (2σ = P95 of |error|), {len(agg.runs)} runs, campaign "
                    f"'{agg.manifest['spec'].get('name')}'", title_justify="left")
    t.add_column("parameter", no_wrap=True)
    for c in agg.configs:
        t.add_column(c["label"], justify="right", no_wrap=True)
    for c in agg.configs[1:]:
        t.add_column(f"ratio [95% CI]" if len(agg.configs) == 2 else f"ratio vs {c['label']}",
                     justify="right", no_wrap=True)
        t.add_column("geometry", justify="right", no_wrap=True)
    t.add_column("paper: orth. / red. (ratio)", justify="right")
    for row in rows:
        p = row["param"]
        cells = [SHORT.get(p.key, p.label)] + [_fmt(row["eval"][c["key"]], p.unit) for c in agg.configs]
        for c in agg.configs[1:]:
            cells += [row["ratio"][c["key"]].fmt(), f"{row['pred'][c['key']]:.2f}"]
        cells.append(f"{p.paper_text} ({p.paper_ratio:g})")
        t.add_row(*cells)
    con.print(t)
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

    from .errors import ConfigError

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
    from .errors import ConfigError

    try:
        return [kind(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ConfigError(f"{option} '{text}': expected a comma list of {kind.__name__} numbers") from None


def do_compare(campaign: str, runs, configs, out: Path, preset=None, aiding=None, jobs=None, scheduler=None,
               resume=False, first_seed=None, duration=None, series_dt=None, report=True, quiet=False,
               label="Monte Carlo", overwrite=False):
    from .campaign import load_campaign, run_campaign
    from .report import render, write_truth_track

    _check_counts(runs, jobs, first_seed, duration, series_dt)

    con = _console()
    spec = load_campaign(campaign, preset=preset, aiding=aiding, first_seed=first_seed, duration=duration,
                         series_dt=series_dt)
    cfgs = configs or spec.configs
    n = runs or spec.runs
    prog = _progress_runner(label)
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
    if not quiet:
        print_table(rep["rows"], rep["aggregate"], con)
        con.print(f"report: {rep['paths']['index'].resolve()}", highlight=False)
    return res, rep


def register(app: typer.Typer) -> None:
    @app.command("compare")
    def compare(
        scenario: str = typer.Argument(DEFAULT_CAMPAIGN, help="campaign (paper-outage, paper-gnss, paper-ahrs, "
                                       "free-inertial, short-outage) or a campaign TOML path"),
        runs: Optional[int] = typer.Option(None, "--runs", "-n", help="Monte Carlo runs (seeds)"),
        configs: Optional[str] = typer.Option(None, help="comma list of geometries, the first is the reference: "
                                              "orthogonal,pyramid,cone:5,dodecahedron,pyramid:alpha=35.26"),
        out: Path = typer.Option(..., "--out", "-o", help="campaign directory (runs, report)"),
        preset: Optional[str] = typer.Option(None, help="sensor preset (paper, tactical, consumer or a path)"),
        aiding: Optional[str] = typer.Option(None, help="aiding-sensor preset (default, low-cost or a path)"),
        jobs: Optional[int] = typer.Option(None, "--jobs", "-j", help="local worker processes (default: all cores)"),
        scheduler: Optional[str] = typer.Option(None, help="Dask scheduler address tcp://HOST:PORT"),
        resume: bool = typer.Option(False, "--resume", help="keep the runs already in --out and compute the rest"),
        overwrite: bool = typer.Option(False, "--overwrite", help="replace a previous campaign in --out"),
        first_seed: Optional[int] = typer.Option(None, help="seed of run 0 (run i uses first_seed + i)"),
        duration: Optional[float] = typer.Option(None, help="navigate only the first DURATION seconds"),
        series_dt: Optional[float] = typer.Option(None, help="spacing of the stored error series, s"),
        no_report: bool = typer.Option(False, "--no-report", help="only run (render later with `redins report`)"),
    ) -> None:
        """Monte Carlo comparison of sensor configurations: Table 1 and Figures 6-8."""
        do_compare(scenario, runs, _split(configs), out, preset, aiding, jobs, scheduler, resume, first_seed,
                   duration, series_dt, report=not no_report, overwrite=overwrite)

    @app.command("report")
    def report(directory: Path = typer.Argument(..., help="a `redins compare` directory")) -> None:
        """Re-render a campaign's report (index.html, table1.md, figures) from its run files."""
        from .report import render

        rep = render(directory)
        con = _console()
        if rep.get("incomplete"):
            con.print(f"[bold red]{rep['incomplete']}[/]", highlight=False)
        print_table(rep["rows"], rep["aggregate"], con)
        con.print(f"report: {rep['paths']['index'].resolve()}", highlight=False)

    @app.command("sweep")
    def sweep(
        scenario: str = typer.Argument("short-outage", help="campaign to sweep (name or TOML path)"),
        runs: int = typer.Option(30, "--runs", "-n", help="Monte Carlo runs per sensor grade"),
        out: Path = typer.Option(..., "--out", "-o", help="sweep directory"),
        alphas: str = typer.Option("20,25,28.7,30,35.26,40,45,50", help="pyramid elevations α, deg"),
        ns: str = typer.Option("3,4,5,6,7,8", help="cone sizes N (at the isotropic α = 35.26°)"),
        presets: str = typer.Option("paper,tactical,consumer", help="sensor grades (presets)"),
        jobs: Optional[int] = typer.Option(None, "--jobs", "-j", help="local worker processes"),
        scheduler: Optional[str] = typer.Option(None, help="Dask scheduler address tcp://HOST:PORT"),
        resume: bool = typer.Option(False, "--resume", help="keep finished runs"),
        overwrite: bool = typer.Option(False, "--overwrite", help="replace previous sweep campaigns in --out"),
    ) -> None:
        """The same metrics across α (pyramid), N (cone) and sensor grade, drawn as curves."""
        from .report import render_sweep

        con = _console()
        _check_counts(runs, jobs)
        a_list = _numbers(alphas, float, "--alphas")
        n_list = _numbers(ns, int, "--ns")
        from .errors import ConfigError

        if any(not 0.0 < a < 90.0 for a in a_list):
            raise ConfigError(f"--alphas '{alphas}': elevations must be in (0, 90)°")
        if any(n < 3 for n in n_list):
            raise ConfigError(f"--ns '{ns}': a cone needs N ≥ 3 axes")
        p_list = [p.strip() for p in presets.split(",") if p.strip()]
        cfgs = ["orthogonal"] + [f"pyramid:alpha={a:g}" for a in a_list] + [f"cone:{n}" for n in n_list]
        for p in p_list:
            do_compare(scenario, runs, cfgs, out / p, preset=p, jobs=jobs, scheduler=scheduler, resume=resume,
                       report=False, quiet=True, label=f"sweep {p}", overwrite=overwrite)
        res = render_sweep(out, p_list, a_list, n_list)
        for line in res["summary"]:
            con.print(line, highlight=False)
        con.print(f"sweep report: {res['paths']['index'].resolve()}", highlight=False)
