"""``redins compare-ref``, ``redins allan`` and ``redins calibrate``: real data in.

* ``compare-ref LOG`` — read an autopilot log (ULog, DataFlash, mapped CSV/Parquet), run
  the one navigation chain on it exactly as ``redins nav`` does (``redins.cli.nav.run_nav`` on the
  log converted to the generic schema), and report the difference against the log's own
  solution: RMS and 95 % of |error| of roll, pitch, heading, and of position and velocity
  where the log has them, with a figure.
* ``allan LOG`` — overlapping Allan deviation of every single-axis sensor of a static log,
  fitted ARW/VRW, bias instability, rate random walk, log-log figure, preset TOML export.
* ``calibrate LOG`` — multi-position calibration of the block (``redins.nav.calibrate``),
  written as the chain's calibration TOML (``nav/preprocess.py`` schema).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import click

_READER_HELP = "IMU source of a ULog: auto, combined, instances (raw multi-instance), imu (vehicle_imu)"


def _reader_opts(source, lat, lon, alt, initial, stationary_aid, rate, preset, px4_cal):
    """The reader options the user set (None = the reader's default)."""
    given = {"source": source, "lat": lat, "lon": lon, "alt": alt, "initial_attitude": initial,
             "stationary_aid": stationary_aid, "rate_hz": rate, "preset": preset, "px4_calibration": px4_cal}
    return {k: v for k, v in given.items() if v is not None}


def _read(log: Path, opts: dict):
    from redins.nav.reallog import read_any

    if log.suffix.lower() != ".ulg":
        opts = {k: v for k, v in opts.items() if k not in ("source", "px4_calibration")}
    return read_any(log, **opts)


def run_compare(log: Path, out_dir: Path, opts: dict | None = None, aids: tuple[str, ...] | None = None,
                t_from: float | None = None, sidecar: Path | None = None, overrides: dict | None = None,
                report: dict | None = None):
    """Read ``log``, navigate it with ``redins.cli.nav.run_nav`` and compare with its reference.
    ``report``: filled with the filter's summary (preset, per-aid counts and noise).
    Returns (RealLog, navigation table, errors, stats, paths)."""
    from redins.cli.nav import run_nav
    from redins.core.errors import LogFormatError
    from redins.io.logio import read_table
    from redins.evaluation.realdata import compare_with_reference, error_stats

    real = _read(Path(log), dict(opts or {}))
    if real.reference is None:
        where = {"ulog": "PX4 logs carry it in vehicle_attitude", "dataflash": "ArduPilot logs in ATT",
                 "mapped": "a mapped CSV/Parquet names its columns in a [reference] table of the mapping"}
        hint = where.get(str(real.meta.get("format")), "")
        raise LogFormatError(f"{log}: the log holds no reference solution (the attitude of another "
                             f"navigator) to compare with" + (f"; {hint}" if hint else "")
                             + "; `redins nav` navigates it without one")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = Path(log).stem
    gen, sc = real.write_generic(out_dir / f"{stem}.generic.parquet")
    if sidecar is not None:  # a user sidecar overrides the derived one key by key
        from redins.core.config import load_toml
        from redins.io.logio import write_sidecar

        merged = real.sidecar_dict()
        for section, values in load_toml(sidecar).items():
            if isinstance(values, dict):
                merged.setdefault(section, {}).update(values)
        sc = write_sidecar(gen, merged)
    nav_path = out_dir / f"{stem}.nav.parquet"
    report = {} if report is None else report
    run_nav(gen, nav_path, sc, overrides, aids, report=report)
    nav = read_table(nav_path)
    err = compare_with_reference(nav, real.reference, t_from=t_from)
    stats = error_stats(err)
    png = compare_png(real, nav, err, out_dir / f"{stem}.compare.png")
    js = out_dir / f"{stem}.compare.json"
    from redins.io.logio import write_text_atomic

    write_text_atomic(js, json.dumps({"log": str(log), "stats": stats, "initial": real.initial, "filter": report,
                              "meta": {k: v for k, v in real.meta.items() if k != "aux_timing"}},
                             indent=2, default=str))
    return real, nav, err, stats, {"generic": gen, "sidecar": sc, "nav": nav_path, "figure": png, "json": js}


def compare_png(real, nav, err, path: Path) -> Path:
    """Attitude (ours vs the log's) and the errors; velocity when the reference has it."""
    import matplotlib
    import numpy as np

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ref = real.reference
    has_v = np.isfinite(np.asarray(err.get("vn", []), float)).any() or np.isfinite(
        np.asarray(err.get("vd", []), float)).any()
    rows = 4 if has_v else 3
    fig, axs = plt.subplots(rows, 2, figsize=(12, 2.6 * rows), sharex=True, squeeze=False)
    for r, c in enumerate(("roll", "pitch", "heading")):
        ax = axs[r, 0]
        ax.plot(ref["t"], ref[c], lw=1.0, color="tab:blue", label="log's own solution")
        ax.plot(nav["t"], nav[c], lw=0.8, color="tab:orange", label="redins chain")
        ax.set_ylabel(f"{c}, °")
        ax.grid(True, lw=0.3)
        ax2 = axs[r, 1]
        ax2.plot(err["t"], err[c], lw=0.8, color="tab:red")
        ax2.set_ylabel(f"Δ{c}, °")
        ax2.grid(True, lw=0.3)
    axs[0, 0].legend(fontsize=8)
    if has_v:
        for c, col in (("vn", "tab:blue"), ("ve", "tab:green"), ("vd", "tab:purple")):
            axs[3, 0].plot(nav["t"], nav[c], lw=0.8, color=col, label=f"{c} (chain)")
            axs[3, 0].plot(ref["t"], ref[c], lw=0.6, ls="--", color=col, label=f"{c} (log)")
            axs[3, 1].plot(err["t"], err[c], lw=0.8, color=col, label=f"Δ{c}")
        axs[3, 0].set_ylabel("velocity, m/s")
        axs[3, 1].set_ylabel("Δv, m/s")
        axs[3, 0].legend(fontsize=7, ncol=3)
        axs[3, 1].legend(fontsize=7)
        for ax in axs[3]:
            ax.grid(True, lw=0.3)
    for ax in axs[-1]:
        ax.set_xlabel("t, s")
    fig.suptitle(f"{real.path.name}: redins chain vs the log's own solution", fontsize=10)
    fig.tight_layout()
    from redins.io.logio import atomic_output

    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return path


def _stats_table(stats: dict):
    from rich.table import Table

    tab = Table(title="difference against the log's own solution (estimate − log)")
    for c in ("quantity", "RMS", "95 %", "mean", "max |e|", "unit", "n"):
        tab.add_column(c, justify="right" if c not in ("quantity", "unit") else "left")
    units = {"roll": "°", "pitch": "°", "heading": "°", "attitude": "°", "north": "m", "east": "m", "down": "m",
             "horizontal": "m", "vn": "m/s", "ve": "m/s", "vd": "m/s"}
    for k, v in stats.items():
        tab.add_row(k, f"{v['rms']:.3f}", f"{v['p95']:.3f}", f"{v['mean']:+.3f}", f"{v['max']:.3f}", units[k],
                    str(v["n"]))
    return tab


def register(app: click.Group) -> None:
    """Register the real-log commands on ``app`` (in this order in ``redins --help``)."""
    _register_compare_ref(app)
    _register_allan(app)
    _register_calibrate(app)


def _register_compare_ref(app: click.Group) -> None:
    """``redins compare-ref``: the chain on a real log against the log's own solution."""

    @app.command("compare-ref")
    @click.argument('log', type=click.Path(path_type=Path))
    @click.option('--out-dir', '-o', 'out_dir', type=click.Path(path_type=Path), default=Path("compare"),
                  show_default=True,
                  help="directory for the outputs")
    @click.option('--source', default=None, help=_READER_HELP)
    @click.option('--lat', type=float, default=None, help="position when the log has none, deg")
    @click.option('--lon', type=float, default=None, help="longitude, deg")
    @click.option('--alt', type=float, default=None, help="altitude, m")
    @click.option('--initial', default=None, help="initial attitude: level (static levelling + magnetic "
                                                  "heading, default) or reference (the log's first sample)")
    @click.option('--stationary-aid/--no-stationary-aid', 'stationary_aid', default=None,
                  help="without GNSS: pseudo-position fixes at the start point, "
                       "for a log known to be static (default off: attitude and "
                       "heading reference with accelerometer levelling)")
    @click.option('--rate', type=float, default=None, help="epoch rate of the resampled log, Hz")
    @click.option('--preset', default=None, help="sensor preset tuning the filter (default consumer)")
    @click.option('--px4-cal/--no-px4-cal', 'px4_calibration', default=None,
                  help="apply PX4's CAL_* to raw instances (default on)")
    @click.option('--aid', default=None, help="aids: comma list of baro,mag,gnss,airspeed,level or 'none'")
    @click.option('--t-from', type=float, default=None, help="compare from this time on, s")
    @click.option('--sidecar', type=click.Path(path_type=Path), default=None,
                  help="sidecar TOML overriding the derived one")
    @click.option('--overwrite', 'overwrite', is_flag=True, default=False,
                  help="replace the outputs of an earlier run in --out-dir")
    def compare_ref(
        log, out_dir, source, lat, lon, alt, initial, stationary_aid, rate, preset, px4_calibration,
        aid, t_from, sidecar, overwrite,
    ) -> None:
        """Run the chain on a real log and compare with the log's own solution (figures, JSON).

        LOG: autopilot log (.ulg, .bin) or CSV/Parquet with LOG.mapping.toml"""
        from rich.console import Console

        from redins.cli.nav import _parse_aids
        from redins.io.logio import check_output

        stem = log.stem
        for suffix in (".generic.parquet", ".generic.toml", ".nav.parquet", ".compare.png", ".compare.json"):
            check_output(out_dir / f"{stem}{suffix}", overwrite, inputs=[log, sidecar], option="--out-dir")

        con = Console()
        opts = _reader_opts(source, lat, lon, alt, initial, stationary_aid, rate, preset, px4_calibration)
        report: dict = {}
        real, nav, err, stats, paths = run_compare(log, out_dir, opts, _parse_aids(aid), t_from, sidecar,
                                                   report=report)
        con.print(real.summary(), highlight=False)
        from redins.cli.nav import summary_lines

        for line in summary_lines(report):
            con.print(line, highlight=False, markup=False)
        con.print(_stats_table(stats))
        for k, p in paths.items():
            con.print(f"  {k:8s} {p}", highlight=False)


def _register_allan(app: click.Group) -> None:
    """``redins allan``: Allan deviation and noise terms of a static log."""

    @app.command("allan")
    @click.argument('log', type=click.Path(path_type=Path))
    @click.option('--out-dir', '-o', 'out_dir', type=click.Path(path_type=Path), default=Path("allan"),
                  show_default=True,
                  help="directory for the outputs")
    @click.option('--t-start', type=float, default=None, help="use data from this time, s")
    @click.option('--t-end', type=float, default=None, help="use data up to this time, s")
    @click.option('--preset-out', type=click.Path(path_type=Path), default=None,
                  help="write a sensor preset TOML with the measured noise")
    @click.option('--base', default="consumer", show_default=True,
                  help="preset supplying the fields the Allan fit does not measure")
    @click.option('--source', default=None, help=_READER_HELP)
    @click.option('--tau-min', type=float, default=None, help="fit from this τ, s (default 5 epochs)")
    @click.option('--tau-max', type=float, default=None, help="fit up to this τ, s (default T/10)")
    @click.option('--overwrite', 'overwrite', is_flag=True, default=False,
                  help="replace existing outputs (figure, table, preset)")
    def allan(log, out_dir, t_start, t_end, preset_out, base, source, tau_min, tau_max, overwrite) -> None:
        """Allan deviation per sensor, fitted noise terms, log-log plot, preset export.

        LOG: static log: generic CSV/Parquet (+ sidecar), .ulg, .bin"""
        import numpy as np
        from rich.console import Console

        from redins.sensors.allan import characterise, plot_allan, to_preset, write_preset
        from redins.io.logio import check_output, write_text_atomic

        for p in (out_dir / f"{log.stem}.allan.png", out_dir / f"{log.stem}.allan.json"):
            check_output(p, overwrite, inputs=[log], option="--out-dir")
        if preset_out is not None:
            check_output(preset_out, overwrite, inputs=[log], option="--preset-out")
        from redins.core.errors import ConfigError, LogFormatError

        for name, v in (("--tau-min", tau_min), ("--tau-max", tau_max)):
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ConfigError(f"{name} {v}: must be a positive number of seconds")
        con = Console()
        t, gyro, accel = _sensor_arrays(log, source)
        sel = np.ones(t.size, bool)
        sel[0] = False  # row 0 is the initial epoch (no data in converted logs)
        if t_start is not None:
            sel &= t >= t_start
        if t_end is not None:
            sel &= t <= t_end
        if np.count_nonzero(sel) < 3:
            raise LogFormatError(f"{log}: {np.count_nonzero(sel)} samples between --t-start and --t-end "
                                 f"(the log covers {t[0]:.3f} … {t[-1]:.3f} s)")
        rate = 1.0 / float(np.median(np.diff(t[sel])))
        res = []
        for kind, z in (("gyro", gyro), ("accel", accel)):
            for k in range(z.shape[1]):
                x = z[sel, k]
                if np.isfinite(x).sum() < 50:
                    continue
                try:
                    res.append(characterise(x, rate, kind, f"{kind}_{k + 1}", tau_min, tau_max))
                except ValueError as exc:  # too short a record for the τ range asked
                    raise LogFormatError(f"{log}: {kind}_{k + 1}: {exc} ({np.count_nonzero(sel)} samples at "
                                         f"{rate:.4g} Hz; check --t-start/--t-end/--tau-min/--tau-max)") from None
        if not res:
            raise LogFormatError(f"{log}: no sensor has 50 finite samples in the selected time range")
        for r in res:
            con.print(r.line(), highlight=False)
            for n in r.notes:
                con.print(f"    note: {n}", highlight=False)
        out_dir.mkdir(parents=True, exist_ok=True)
        png = plot_allan(res, out_dir / f"{log.stem}.allan.png", log.name)
        # figures the record cannot support are null (and "unsupported" names them), never numbers
        rows = [{"sensor": r.name, "kind": r.kind, **r.datasheet_supported(),
                 "unsupported": [k for k, ok in r.supported.items() if not ok],
                 **{f"sigma_{k}": v for k, v in r.sigma.items()},
                 "tau_min": r.fit_range[0], "tau_max": r.fit_range[1], "duration_s": r.duration_s} for r in res]
        js = out_dir / f"{log.stem}.allan.json"
        write_text_atomic(js, json.dumps(rows, indent=2))
        con.print(f"  figure  {png}\n  table   {js}", highlight=False)
        if preset_out is not None:
            pre = to_preset([r for r in res if r.kind == "gyro"], [r for r in res if r.kind == "accel"], base=base,
                            source=f"redins allan {log.name}")
            con.print(f"  preset  {write_preset(preset_out, pre)}", highlight=False)


def _register_calibrate(app: click.Group) -> None:
    """``redins calibrate``: multi-position calibration of a block."""

    @app.command("calibrate")
    @click.argument('log', type=click.Path(path_type=Path))
    @click.option('--out', '-o', 'out', type=click.Path(path_type=Path), required=True,
                  help="calibration TOML to write (the schema of nav/preprocess.py)")
    @click.option('--lat', type=float, default=None, help="latitude, deg (default: the log's initial state)")
    @click.option('--alt', type=float, default=None, help="altitude, m")
    @click.option('--gravity', type=float, default=None, help="local gravity, m/s² (default: WGS84 normal gravity)")
    @click.option('--rotation-deg', type=float, default=360.0, show_default=True,
                  help="known angle of the turns about the vertical, deg")
    @click.option('--gauge', default="nominal", show_default=True,
                  help="attitude gauge: nominal (no net rotation of the axis set) or "
                       "triad (axis 1 nominal, axis 2 in its nominal plane)")
    @click.option('--min-static', type=float, default=5.0, show_default=True, help="minimum static window, s")
    @click.option('--still-rate', type=float, default=0.01, show_default=True,
                  help="rate below which the block is at rest, rad/s")
    @click.option('--no-gyros/--no-no-gyros', 'no_gyros', default=False, help="calibrate the accelerometers only")
    @click.option('--source', default=None, help=_READER_HELP)
    @click.option('--overwrite', 'overwrite', is_flag=True, default=False, help="replace an existing --out file")
    def calibrate_cmd(
        log, out, lat, alt, gravity, rotation_deg, gauge, min_static, still_rate, no_gyros, source,
        overwrite,
    ) -> None:
        """Multi-position calibration: biases, scale factors, actual axes (+ their 1σ).

        LOG: log of a multi-position calibration (generic CSV/Parquet + sidecar, .ulg, .bin)"""
        from rich.console import Console

        from redins.io.logio import atomic_output, check_output, sidecar_path

        check_output(out, overwrite, inputs=[log, sidecar_path(log)])
        from redins.nav.calibrate import calibrate, calibration_file
        from redins.nav.preprocess import save_calibration
        from redins.nav.reallog import load_any_log

        con = Console()
        sl, _ = load_any_log(log, **({"source": source} if source and log.suffix.lower() == ".ulg" else {}))
        ini = sl.sidecar.initial
        la = lat if lat is not None else (ini.lat if ini is not None else None)
        if la is None and gravity is None:
            from redins.core.errors import ConfigError

            raise ConfigError(f"{log}: give --lat (or --gravity): the local gravity and Earth rate depend on it")
        la = 0.0 if la is None else la
        al = alt if alt is not None else (ini.alt if ini is not None else 0.0)
        # the calibration is in the instrument frame of the sidecar's axes
        res = calibrate(sl.t, sl.gyro, sl.accel, sl.h_gyro, sl.h_accel, lat=math.radians(la), alt=al,
                        g_local=gravity, rotation_deg=rotation_deg, gauge=gauge, min_static_s=min_static,
                        still_rate=still_rate, calibrate_gyros=not no_gyros)
        cal = calibration_file(res, {"source": str(log)})
        with atomic_output(out) as tmp:
            save_calibration(tmp, cal)
        con.print(res.report(), highlight=False)
        con.print(f"wrote {out}", highlight=False)


def _sensor_arrays(log: Path, source: str | None):
    """(t, gyro, accel) of any log (generic logs by their columns, autopilot logs converted)."""
    p = Path(log)
    if p.suffix.lower() in (".csv", ".parquet"):
        from redins.io.logio import _numbered, _stack, read_table

        df = read_table(p)
        g = _numbered(df, "gyro", p)
        a = _numbered(df, "accel", p)
        return df["t"].to_numpy(float), _stack(df, g, p), _stack(df, a, p)
    real = _read(p, {"source": source} if source else {})
    return real.t, real.gyro, real.accel
