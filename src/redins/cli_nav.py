"""``redins nav``: run the navigation chain on a generic sensor log."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Optional

import typer


MAX_GAP_S = 1.0
"""Default largest step of a log's time column integrated over, s (``redins nav --max-gap``)."""


def time_gaps(t, max_gap_s: float):
    """Row indices k whose step t[k] − t[k−1] exceeds ``max_gap_s`` (and 50 median steps):
    the chain is not integrated across them."""
    import numpy as np

    dt = np.diff(t)
    lim = max(float(max_gap_s), 50.0 * float(np.median(dt))) if dt.size else float(max_gap_s)
    return (np.flatnonzero(dt > lim) + 1).tolist()


def run_nav(log_path: Path, out: Path, sidecar: Path | None = None,
            overrides: dict | None = None, aids: tuple[str, ...] | None = None,
            block: int = 60_000, nav_options: dict | None = None, max_gap_s: float = MAX_GAP_S):
    """Read a log, run the chain block by block, write the output table.

    The table is streamed block by block (memory stays flat for long logs). A step of the
    time column beyond ``max_gap_s`` (:func:`time_gaps`) is never integrated over: the
    chain is restarted after it from the last solution (the row after the gap is the new
    initial epoch, no output row), and the SensorLog's ``time_gaps`` says so. Returns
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
    dt_all = np.diff(log.t)
    gaps = time_gaps(log.t, max_gap_s)
    # segments of rows [s, e]: row s is the segment's initial epoch, rows s+1..e are integrated
    starts = [0] + gaps
    ends = [g - 1 for g in gaps] + [log.t.shape[0] - 1]
    log.time_gaps = [f"time gap of {log.t[g] - log.t[g - 1]:.6g} s at t = {log.t[g - 1]:.6g} s (row {g}): not "
                     f"integrated across; the chain restarted after it from the last solution" for g in gaps]
    n_out = 0
    last = {}
    with TableWriter(out) as writer:
        for s0, e0 in zip(starts, ends):
            if s0 > 0:
                if not last:  # a segment of one row before: nothing integrated yet
                    last = {"lat": ini.lat, "lon": ini.lon, "alt": ini.alt, "vn": ini.vn, "ve": ini.ve,
                            "vd": ini.vd, "roll": roll, "pitch": pitch, "heading": heading}
                init = initial_from_degrees(log.t[s0], float(last["lat"]), float(last["lon"]), float(last["alt"]),
                                            [float(last["vn"]), float(last["ve"]), float(last["vd"])],
                                            float(last["roll"]), float(last["pitch"]), float(last["heading"]))
            if e0 <= s0:
                continue
            chain = NavChain(log.h_gyro, log.h_accel, log.mount, init, cfg)
            for a in range(s0, e0, block):
                b = min(e0, a + block)
                rows = slice(a + 1, b + 1)
                blk = EpochBlock(log.t[rows], dt_all[a:b], log.gyro[rows], log.accel[rows],
                                 {k: v[rows] for k, v in log.aux.items()})
                res = chain.process(blk)
                cols = nav_columns(res.t, res.nav, res.extra)
                writer.write(cols)
                n_out += len(cols["t"])
                last = {k: v[-1] for k, v in cols.items()}
    if not n_out:
        from .errors import LogFormatError

        raise LogFormatError(f"{log.path}: no epoch to navigate (each row follows a time gap longer than "
                             f"--max-gap {max_gap_s:g} s)")
    return n_out, last, log


def _say_assumptions(lg) -> None:
    """Print (stderr) what the run assumed rather than read: a position the log did not hold,
    time gaps the chain was restarted across."""
    import sys

    src = getattr(lg, "position_source", None) or ""
    if src.startswith("unknown"):
        ini = lg.sidecar.initial
        sys.stderr.write(f"note: {lg.path}: the log holds no position; navigated from the assumed lat "
                         f"{ini.lat:g}°, lon {ini.lon:g}°, alt {ini.alt:g} m (gravity, Earth rate and the magnetic "
                         "declination are evaluated there): give --lat/--lon/--alt\n")
    for g in getattr(lg, "time_gaps", []):
        sys.stderr.write(f"note: {lg.path}: {g}\n")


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
        max_gap: float = typer.Option(MAX_GAP_S, "--max-gap", help="largest time step integrated over, s "
                                      "(longer gaps: the chain restarts after them, with a note)"),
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
        if not (math.isfinite(max_gap) and max_gap > 0):
            from .errors import ConfigError

            raise ConfigError(f"--max-gap {max_gap}: must be a positive number of seconds")
        n, last, lg = run_nav(log, out, sidecar, overrides, _parse_aids(aid),
                              nav_options={"fdi": fdi, "fusion": fusion, "preset": preset, "filter": filter},
                              max_gap_s=max_gap)
        _say_assumptions(lg)
        Console().print(f"{lg.path}: {n} epochs, {lg.gyro.shape[1]} gyros + {lg.accel.shape[1]} "
                        f"accels → {out}  (final lat {last['lat']:.6f}°, lon {last['lon']:.6f}°, "
                        f"alt {last['alt']:.1f} m)", highlight=False)
