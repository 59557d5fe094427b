"""``redins simulate`` and ``redins plot track``."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def register(app: typer.Typer) -> None:
    @app.command("simulate")
    def simulate(
        scenario: str = typer.Argument("paper", help="scenario name (shipped) or TOML path"),
        out: Path = typer.Option(..., "--out", "-o", help="output directory"),
        seed: int = typer.Option(0, help="seed of every random draw"),
        config: Optional[str] = typer.Option(None, help="sensor geometry for gyros and accels: pyramid (default "
                                             "of the scenario), orthogonal, cone:5, dodecahedron, pyramid:alpha=35.26"),
        preset: Optional[str] = typer.Option(None, help="sensor preset (paper, tactical, consumer or a path)"),
        fast: bool = typer.Option(False, help="averaged fast path (no ADC samples; statistically equivalent epochs)"),
        ideal: bool = typer.Option(False, help="perfect inertial sensors (no errors, no quantisation)"),
        csv: bool = typer.Option(False, help="write CSV instead of Parquet"),
        no_adc: bool = typer.Option(False, help="do not write the raw ADC samples"),
        duration: Optional[float] = typer.Option(None, help="simulate only the first DURATION seconds"),
        overwrite: bool = typer.Option(False, "--overwrite", help="replace the files of an earlier simulation in --out"),
    ) -> None:
        """Simulate a scenario: truth, sensor log (generic schema + sidecar) and raw ADC counts."""
        from rich.console import Console
        from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

        from redins.core.errors import ConfigError
        from redins.io.logio import check_output
        from redins.sim.run import Simulator, write_simulation
        from redins.sim.scenario import load_scenario

        import math

        if seed < 0:
            raise ConfigError(f"--seed {seed}: seeds are non-negative integers")
        if duration is not None and not (math.isfinite(duration) and duration > 0):
            raise ConfigError(f"--duration {duration}: must be a positive number of seconds")
        if out.exists() and not out.is_dir():
            raise ConfigError(f"--out {out}: is a file, expected a directory")
        fmt = "csv" if csv else "parquet"
        src = Path(scenario) if Path(scenario).is_file() else None
        for name in (f"truth.{fmt}", f"sensors.{fmt}", "sensors.toml", f"adc.{fmt}"):
            check_output(out / name, overwrite, inputs=[src])
        sc = load_scenario(scenario)
        sim = Simulator(sc, seed=seed, config=config, preset=preset, fast=fast, ideal=ideal)
        total = sim.duration if duration is None else min(sim.duration, duration)
        with Progress(TextColumn("simulating"), BarColumn(), TextColumn("{task.percentage:>5.1f}%"),
                      TimeRemainingColumn(), transient=True) as prog:
            task = prog.add_task("sim", total=total)
            paths = write_simulation(sim, out, fmt=fmt, write_adc=not no_adc,
                                     progress=lambda t: prog.update(task, completed=min(t, total)),
                                     until=duration)
        con = Console()
        con.print(f"scenario {sc.name or sc.source}: {total:.0f} s, {sim.h_gyro.shape[0]} gyros + "
                  f"{sim.h_accel.shape[0]} accels ({config or sim.geometry_section['gyro']}), preset "
                  f"{sim.preset_name}, seed {seed}, {'fast' if fast else 'ADC'} path", highlight=False)
        for k, p in paths.items():
            con.print(f"  {k:8s} {p}", highlight=False)

    plot_app = typer.Typer(help="Figures of simulated or navigated flights.", no_args_is_help=True)
    app.add_typer(plot_app, name="plot")

    @plot_app.command("track")
    def plot_track(
        run_dir: Path = typer.Argument(..., help="a `redins simulate` output directory"),
        out: Optional[Path] = typer.Option(None, help="PNG path (default RUN_DIR/track.png)"),
        overwrite: bool = typer.Option(False, "--overwrite", help="replace an existing PNG"),
    ) -> None:
        """Draw the ground track like the paper's Figure 6."""
        from redins.io.logio import check_output
        from redins.evaluation.plots import ground_track_png

        check_output(out or Path(run_dir) / "track.png", overwrite, option="--out")
        png = ground_track_png(run_dir, out)
        typer.echo(f"wrote {png}")
