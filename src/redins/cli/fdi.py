"""``redins fdi-campaign``: the fault-injection campaign (``redins.evaluation.fdi_campaign``)."""

from __future__ import annotations

from pathlib import Path

import click


def register(app: click.Group) -> None:
    @app.command("fdi-campaign")
    @click.option('--out', '-o', 'out', type=click.Path(path_type=Path), required=True,
                  help="output directory (runs.csv, summary.md, fdi-campaign.png)")
    @click.option('--configs', default="pyramid,orthogonal,cone:5,cone:6", show_default=True,
                  help="geometries, comma list")
    @click.option('--paths', default="adc", show_default=True,
                  help="input paths: adc (epochs, as redins nav), bus (sensor-bus packets)")
    @click.option('--bus-configs', default="pyramid", show_default=True, help="geometries also run on the bus path")
    @click.option('--phases', default=None, help="phases (default all: parked,takeoff,climb,turn,cruise,landing)")
    @click.option('--faults', default=None, help="fault names (default all of redins.evaluation.fdi_campaign.FAULTS)")
    @click.option('--seeds', type=click.IntRange(min=1, max=None), default=1, show_default=True,
                  help="seeds per fault case")
    @click.option('--every-phase/--no-every-phase', 'every_phase', default=False,
                  help="each fault at every phase (default: every other phase, "
                       "alternating gyro/accel: half the runs)")
    @click.option('--clean-seeds', type=click.IntRange(min=0, max=None), default=3, show_default=True,
                  help="fault-free runs per geometry and path")
    @click.option('--jobs', type=click.IntRange(min=1, max=None), default=2, show_default=True, help="worker processes")
    @click.option('--overwrite/--no-overwrite', 'overwrite', default=False, help="replace an existing summary in OUT")
    def fdi_campaign(
        out, configs, paths, bus_configs, phases, faults, seeds, every_phase, clean_seeds, jobs,
        overwrite,
    ) -> None:
        """Inject every simulator fault type into gyros and accelerometers at every phase of
        the fdi-phases flight and measure detection, isolation and the navigation error."""
        import pandas as pd
        from rich.console import Console
        from rich.progress import Progress

        from redins.evaluation import fdi_campaign as fc
        from redins.core.errors import ConfigError

        def items(s):
            return tuple(x.strip() for x in s.split(",") if x.strip())

        ph = items(phases) if phases else tuple(fc.PHASES)
        bad = [p for p in ph if p not in fc.PHASES]
        if bad:
            raise ConfigError(f"--phases: unknown {', '.join(bad)}; use {', '.join(fc.PHASES)}")
        names = [f[0] for f in fc.FAULTS]
        fl = items(faults) if faults else tuple(names)
        bad = [f for f in fl if f not in names]
        if bad:
            raise ConfigError(f"--faults: unknown {', '.join(bad)}; use {', '.join(names)}")
        pt = items(paths)
        bad = [p for p in pt if p not in ("adc", "bus")]
        if bad:
            raise ConfigError(f"--paths: unknown {', '.join(bad)}; use adc, bus")
        out.mkdir(parents=True, exist_ok=True)
        if (out / "summary.md").exists() and not overwrite:
            raise ConfigError(f"{out / 'summary.md'} exists (use --overwrite)")
        cl = fc.cases(configs=items(configs), paths=pt, phases=ph, faults=fl, seeds=tuple(range(1, seeds + 1)),
                      clean_seeds=tuple(range(1, clean_seeds + 1)), every_phase=every_phase)
        if "bus" not in pt and bus_configs:
            cl += fc.cases(configs=items(bus_configs), paths=("bus",), phases=ph, faults=fl,
                           seeds=tuple(range(1, seeds + 1)), clean_seeds=tuple(range(1, clean_seeds + 1)),
                           every_phase=every_phase)
        con = Console()
        with Progress(transient=True) as prog:
            task = prog.add_task("runs", total=len(cl))
            rows = fc.run_campaign(cl, jobs=jobs, progress=lambda n: prog.update(task, completed=n))
        df = pd.DataFrame(rows)
        tmp = out / "runs.csv.tmp"
        df.to_csv(tmp, index=False)
        tmp.replace(out / "runs.csv")
        tab, clean = fc.summarise(rows)
        cmd = "redins fdi-campaign " + " ".join(f"--{k} {v}" for k, v in
                                                 (("configs", configs), ("paths", paths), ("bus-configs", bus_configs),
                                                  ("seeds", seeds), ("clean-seeds", clean_seeds))) + \
            (" --every-phase" if every_phase else "")
        md = fc.markdown(tab, clean, cmd)
        (out / "summary.md").write_text(md)
        fc.figure(tab, out / "fdi-campaign.png")
        con.print(md, highlight=False)
        con.print(f"wrote {out / 'runs.csv'}, {out / 'summary.md'}, {out / 'fdi-campaign.png'}", highlight=False)
