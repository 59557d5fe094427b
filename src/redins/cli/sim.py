"""``redins simulate`` and ``redins plot track``."""

from __future__ import annotations

from pathlib import Path

import click


def register(app: click.Group) -> None:
    @app.command("simulate")
    @click.argument('scenario', required=False, default="paper")
    @click.option('--out', '-o', 'out', type=click.Path(path_type=Path), required=True, help="output directory")
    @click.option('--seed', type=int, default=0, show_default=True, help="seed of every random draw")
    @click.option('--config', default=None,
                  help="sensor geometry for gyros and accels: pyramid (default "
                       "of the scenario), orthogonal, cone:5, dodecahedron, pyramid:alpha=35.26")
    @click.option('--preset', default=None, help="sensor preset (paper, tactical, consumer or a path)")
    @click.option('--fast/--no-fast', 'fast', default=False,
                  help="averaged fast path (no ADC samples; statistically equivalent epochs)")
    @click.option('--ideal/--no-ideal', 'ideal', default=False,
                  help="perfect inertial sensors (no errors, no quantisation)")
    @click.option('--csv/--no-csv', 'csv', default=False, help="write CSV instead of Parquet")
    @click.option('--no-adc/--no-no-adc', 'no_adc', default=False, help="do not write the raw ADC samples")
    @click.option('--duration', type=float, default=None, help="simulate only the first DURATION seconds")
    @click.option('--overwrite', 'overwrite', is_flag=True, default=False,
                  help="replace the files of an earlier simulation in --out")
    def simulate(scenario, out, seed, config, preset, fast, ideal, csv, no_adc, duration, overwrite) -> None:
        """Simulate a scenario: truth, sensor log (generic schema + sidecar) and raw ADC counts.

        SCENARIO: scenario name (shipped) or TOML path"""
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

    plot_app = click.Group("plot", help="Figures of simulated or navigated flights.", no_args_is_help=True)
    app.add_command(plot_app)

    @plot_app.command("track")
    @click.argument('run_dir', type=click.Path(path_type=Path))
    @click.option('--out', type=click.Path(path_type=Path), default=None, help="PNG path (default RUN_DIR/track.png)")
    @click.option('--overwrite', 'overwrite', is_flag=True, default=False, help="replace an existing PNG")
    def plot_track(run_dir, out, overwrite) -> None:
        """Draw the ground track like the paper's Figure 6.

        RUN_DIR: a `redins simulate` output directory"""
        from redins.io.logio import check_output
        from redins.evaluation.plots import ground_track_png

        check_output(out or Path(run_dir) / "track.png", overwrite, option="--out")
        png = ground_track_png(run_dir, out)
        click.echo(f"wrote {png}")
