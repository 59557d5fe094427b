"""``redins fdi-campaign``: the fault-injection campaign (``redins.evaluation.fdi_campaign``)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def register(app: typer.Typer) -> None:
    @app.command("fdi-campaign")
    def fdi_campaign(
        out: Path = typer.Option(..., "--out", "-o", help="output directory (runs.csv, summary.md, fdi-campaign.png)"),
        configs: str = typer.Option("pyramid,orthogonal,cone:5,cone:6", help="geometries, comma list"),
        paths: str = typer.Option("adc", help="input paths: adc (epochs, as redins nav), bus (sensor-bus packets)"),
        bus_configs: str = typer.Option("pyramid", help="geometries also run on the bus path"),
        phases: Optional[str] = typer.Option(None, help="phases (default all: parked,takeoff,climb,turn,cruise,landing)"),
        faults: Optional[str] = typer.Option(None, help="fault names (default all of redins.evaluation.fdi_campaign.FAULTS)"),
        seeds: int = typer.Option(1, min=1, help="seeds per fault case"),
        every_phase: bool = typer.Option(False, help="each fault at every phase (default: every other phase, "
                                         "alternating gyro/accel: half the runs)"),
        clean_seeds: int = typer.Option(3, min=0, help="fault-free runs per geometry and path"),
        jobs: int = typer.Option(2, min=1, help="worker processes"),
        overwrite: bool = typer.Option(False, help="replace an existing summary in OUT"),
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
