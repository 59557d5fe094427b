"""``redins nav``: run the navigation chain on a generic sensor log."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Optional

import typer


def run_nav(log_path: Path, out: Path, sidecar: Path | None = None,
            overrides: dict | None = None, aids: tuple[str, ...] | None = None,
            block: int = 60_000, nav_options: dict | None = None):
    """Read a log, run the chain block by block, write the output table.

    The table is streamed block by block (memory stays flat for long logs). Returns
    (number of epochs written, the last epoch's values by column, the SensorLog)."""
    import numpy as np

    from .chain.align import level, mag_heading
    from .chain.chain import ChainConfig, EpochBlock, NavChain, initial_from_degrees
    from .chain.fusion import ls_fuse
    from .logio import TableWriter, initial_from_sidecar, nav_columns, read_log

    if Path(log_path).suffix.lower() in (".csv", ".parquet"):
        log = read_log(log_path, sidecar, overrides)
    else:  # autopilot logs (ULog, DataFlash): converted to the generic log by the readers
        from .readers import load_any_log

        log, _ref = load_any_log(log_path, sidecar, overrides)
    ini = initial_from_sidecar(log.sidecar, log.path.with_suffix(".toml") if sidecar is None else sidecar)
    roll, pitch, heading = ini.roll, ini.pitch, ini.heading
    if ini.align:
        n = max(1, int(np.searchsorted(log.t, log.t[0] + ini.align_s)))
        f_i, _ = ls_fuse(log.accel[1:n + 1], log.h_accel)
        f_b = np.nanmean(f_i, axis=0) @ log.mount.T
        r, p = level(f_b)
        roll, pitch = math.degrees(r), math.degrees(p)
        if all(c in log.aux for c in ("mag_x", "mag_y", "mag_z")):
            mag = np.nanmean(np.column_stack([log.aux[c][1:n + 1] for c in ("mag_x", "mag_y", "mag_z")]), axis=0)
            if np.isfinite(mag).all():
                from .magfield import declination_inclination

                from datetime import datetime, timezone

                from .magfield import decimal_year

                year = decimal_year(datetime.now(timezone.utc))
                decl, _ = declination_inclination(ini.lat, ini.lon, ini.alt, year)
                heading = math.degrees(mag_heading(mag, r, p, float(decl)))
    init = initial_from_degrees(log.t[0], ini.lat, ini.lon, ini.alt, [ini.vn, ini.ve, ini.vd],
                                roll, pitch, heading)
    opts = {**log.sidecar.nav.model_dump(), **{k: v for k, v in (nav_options or {}).items() if v is not None}}
    from .config import validate

    if aids is not None:  # --aid replaces the sidecar's [nav] aids
        opts["aids"] = aids
    cfg = validate(ChainConfig, opts, f"{log.path.with_suffix('.toml')} [nav] / options")
    chain = NavChain(log.h_gyro, log.h_accel, log.mount, init, cfg)

    dt_all = np.diff(log.t)
    m = log.t.shape[0] - 1
    last = {}
    with TableWriter(out) as writer:
        for a in range(0, m, block):
            b = min(m, a + block)
            rows = slice(a + 1, b + 1)
            blk = EpochBlock(log.t[rows], dt_all[a:b], log.gyro[rows], log.accel[rows],
                             {k: v[rows] for k, v in log.aux.items()})
            res = chain.process(blk)
            cols = nav_columns(res.t, res.nav, res.extra)
            writer.write(cols)
            last = {k: v[-1] for k, v in cols.items()}
    return m, last, log


def _parse_aids(aid: str | None) -> tuple[str, ...] | None:
    if aid is None:
        return None
    items = tuple(a.strip().lower() for a in aid.split(",") if a.strip())
    if items == ("none",):
        return ()
    from .chain.chain import CHAIN_AIDS

    known = set(CHAIN_AIDS)
    unknown = [a for a in items if a not in known]
    if unknown:
        from .errors import ConfigError

        raise ConfigError(f"--aid: unknown aid(s) {', '.join(unknown)}; use a comma list of "
                          f"{', '.join(sorted(known))} or 'none'")
    return items


def register(app: typer.Typer) -> None:
    @app.command("nav")
    def nav(
        log: Path = typer.Argument(..., help="generic sensor log (.csv or .parquet), PX4 ULog (.ulg) or "
                                   "ArduPilot DataFlash (.bin)"),
        out: Path = typer.Option(..., "--out", "-o", help="output table (.csv or .parquet)"),
        sidecar: Optional[Path] = typer.Option(None, help="sidecar TOML (default: LOG.toml)"),
        geometry: Optional[str] = typer.Option(None, help="geometry of gyros and accels, e.g. pyramid, orthogonal"),
        gyro_geometry: Optional[str] = typer.Option(None, help="gyro geometry (overrides --geometry)"),
        accel_geometry: Optional[str] = typer.Option(None, help="accelerometer geometry"),
        alpha: Optional[float] = typer.Option(None, help="pyramid/cone elevation α, deg"),
        beta: Optional[float] = typer.Option(None, help="pyramid azimuth β, deg"),
        mounting: Optional[str] = typer.Option(None, help="'upright' or 'identity'"),
        lat: Optional[float] = typer.Option(None, help="initial latitude, deg"),
        lon: Optional[float] = typer.Option(None, help="initial longitude, deg"),
        alt: Optional[float] = typer.Option(None, help="initial altitude, m"),
        roll: Optional[float] = typer.Option(None, help="initial roll, deg"),
        pitch: Optional[float] = typer.Option(None, help="initial pitch, deg"),
        heading: Optional[float] = typer.Option(None, help="initial heading, deg"),
        align: bool = typer.Option(False, help="align attitude from the first seconds of data"),
        aid: Optional[str] = typer.Option(None, help="aids to use: comma list of baro,mag,gnss,airspeed,level (accelerometer levelling) or 'none' (default: all present; levelling when there is no GNSS)"),
        fdi: Optional[bool] = typer.Option(None, "--fdi/--no-fdi", help="fault detection, isolation and "
                                           "reconfiguration (default: on, or the sidecar's [nav] fdi)"),
        fusion: Optional[str] = typer.Option(None, help="Block 1 fusion: ls, wls or kalman"),
        preset: Optional[str] = typer.Option(None, help="sensor preset whose figures tune the filter and FDI"),
        filter: Optional[str] = typer.Option(None, "--filter", help="auto, ekf or strapdown"),
        overwrite: bool = typer.Option(False, "--overwrite", help="replace an existing --out file"),
    ) -> None:
        """Navigate a generic sensor log: fuse the N readings, integrate, write the table."""
        from rich.console import Console

        from .logio import check_output, sidecar_path

        # refused before any work: an output that is an input, or one that exists
        check_output(out, overwrite, inputs=[log, sidecar or sidecar_path(log)])

        geo = {"gyro": gyro_geometry or geometry, "accel": accel_geometry or geometry,
               "alpha_deg": alpha, "beta_deg": beta, "mounting": mounting}
        init = {"lat": lat, "lon": lon, "alt": alt, "roll": roll, "pitch": pitch, "heading": heading,
                "align": True if align else None}
        overrides = {"geometry": {k: v for k, v in geo.items() if v is not None},
                     "initial": {k: v for k, v in init.items() if v is not None}}
        n, last, lg = run_nav(log, out, sidecar, overrides, _parse_aids(aid),
                              nav_options={"fdi": fdi, "fusion": fusion, "preset": preset, "filter": filter})
        Console().print(f"{lg.path}: {n} epochs, {lg.gyro.shape[1]} gyros + {lg.accel.shape[1]} "
                        f"accels → {out}  (final lat {last['lat']:.6f}°, lon {last['lon']:.6f}°, "
                        f"alt {last['alt']:.1f} m)", highlight=False)
