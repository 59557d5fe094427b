"""``redins geometry``: figures of merit, comparison and optimisation of sensor axes.

    redins geometry pyramid --alpha 28.7 --beta 45      # figures + after-failure table
    redins geometry --compare orthogonal pyramid cone:5 dodecahedron
    redins geometry optimize --n 4 --criterion isotropy --family cone
    redins geometry show --sidecar LOG.toml              # gyro and accel axes of a log

Degrees appear only here and in the spec strings; noise factors and MDB are in units
of the per-sensor noise σ (or of ``--sigma`` when given).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional

import click

from redins.core.errors import ConfigError

_HELP = """Sensor-axis geometry: accuracy (noise factors, GDOP), fault detection (parity, MDB).

Shorthands: `redins geometry SPEC...` = `show SPEC...`;
`redins geometry --compare SPEC...` = `compare SPEC...`.
SPEC: orthogonal | pyramid[:alpha=A,beta=B] | cone[:N][:alpha=A] | dodecahedron (degrees)."""


class _GeometryGroup(click.Group):
    """Lets a geometry spec or ``--compare`` stand where a subcommand name is expected."""

    def parse_args(self, ctx: Any, args: list[str]) -> list[str]:
        args = list(args)
        head = args[: args.index("--")] if "--" in args else args
        if "--compare" in head:
            args.remove("--compare")
            args = ["compare", *args]
        elif args and args[0] not in self.commands and args[0] not in ("--help", "-h"):
            args = ["show", *args]
        return super().parse_args(ctx, args)


geometry_app = _GeometryGroup(name="geometry", help=_HELP, no_args_is_help=True)


def _console():
    from rich.console import Console

    return Console(highlight=False)


def _check_test(sigma: float, pfa: float, pmd: float) -> None:
    if not (sigma > 0):
        raise ConfigError(f"--sigma {sigma}: must be > 0")
    for name, p in (("--pfa", pfa), ("--pmd", pmd)):
        if not (0.0 < p < 1.0):
            raise ConfigError(f"{name} {p}: must be strictly between 0 and 1")


def _fmt(v: float, digits: int = 3) -> str:
    import math

    return "inf" if not math.isfinite(v) else f"{v:.{digits}f}"


def _yn(b: bool) -> str:
    return "yes" if b else "no"


def _axes_for(spec: str, alpha: Optional[float], beta: Optional[float], n: Optional[int]):
    """Axes of ``spec`` with the command-line angles applied where the geometry takes them."""
    from redins.geometry import axes as geo

    name, _ = geo.parse_spec(spec)
    extra = {k: v for k, v in (("alpha_deg", alpha), ("beta_deg", beta), ("n", n))
             if v is not None and k in geo.PARAMS[name]}
    return geo.axes(spec, **extra)


def _print_figures(con: Any, title: str, H: Any, sigma: float, pfa: float, pmd: float,
                   failures: bool) -> None:
    import numpy as np
    from rich.table import Table

    from redins.geometry import axes as geo

    f = geo.figures(H, sigma, pfa, pmd)
    az, el = geo.azimuth_elevation(H)
    unit = "σ" if sigma == 1.0 else "unit of --sigma"
    t = Table(title=f"{title}: axes (instrument frame OXYZ)")
    for c in ("sensor", "x", "y", "z", "azimuth °", "elevation °", "|V col|", f"MDB [{unit}]"):
        t.add_column(c, justify="right")
    for k in range(H.shape[0]):
        t.add_row(str(k + 1), *(f"{round(float(v), 4) + 0.0:+.4f}" for v in H[k]), f"{np.degrees(az[k]):.2f}",
                  f"{np.degrees(el[k]):.2f}", _fmt(f["parity_norms"][k]), _fmt(f["mdb"][k], 2))
    con.print(t)

    s = Table(title=f"{title}: figures (noise factors per unit sensor σ)")
    s.add_column("figure")
    s.add_column("value", justify="right")
    rows = [("N", str(f["n"])), ("noise factor x", _fmt(f["noise_x"])),
            ("noise factor y", _fmt(f["noise_y"])), ("noise factor z", _fmt(f["noise_z"])),
            ("GDOP", _fmt(f["gdop"])), ("trace (HᵀH)⁻¹", _fmt(f["trace"])),
            ("cond HᵀH", _fmt(f["cond"])), ("min |V col|", _fmt(f["min_parity_norm"])),
            (f"max MDB [{unit}] (pfa {pfa:g}, pmd {pmd:g})", _fmt(f["max_mdb"], 2)),
            ("single fault detectable", _yn(f["detectable"])),
            ("single fault isolable", _yn(f["isolable"]))]
    for r in rows:
        s.add_row(*r)
    con.print(s)

    if failures:
        ft = Table(title=f"{title}: after one sensor failed and was excluded")
        for c in ("failed", "N", "noise x", "noise y", "noise z", "GDOP", f"max MDB [{unit}]",
                  "detect", "isolate"):
            ft.add_column(c, justify="right")
        for g in geo.failure_table(H, sigma, pfa, pmd):
            ft.add_row(str(g["failed"] + 1), str(g["n"]), _fmt(g["noise_x"]), _fmt(g["noise_y"]),
                       _fmt(g["noise_z"]), _fmt(g["gdop"]), _fmt(g["max_mdb"], 2),
                       _yn(g["detectable"]), _yn(g["isolable"]))
        con.print(ft)


@geometry_app.command("show")
@click.argument('specs', nargs=-1, required=False)
@click.option('--alpha', 'alpha', type=float, default=None, help="elevation α [deg] (pyramid, cone)")
@click.option('--beta', 'beta', type=float, default=None, help="azimuth β [deg] (pyramid)")
@click.option('--n', 'n', type=int, default=None, help="number of axes (cone)")
@click.option('--sidecar', 'sidecar', type=click.Path(path_type=Path), default=None,
              help="TOML sidecar: show its [geometry] gyro and accel axes")
@click.option('--sigma', 'sigma', type=float, default=1.0, show_default=True,
              help="per-sensor noise σ for the MDB (any unit; MDB in the same unit)")
@click.option('--pfa', 'pfa', type=float, default=1e-3, show_default=True,
              help="false-alarm probability of the χ² parity test")
@click.option('--pmd', 'pmd', type=float, default=1e-3, show_default=True,
              help="missed-detection probability defining the MDB")
@click.option('--failures/--no-failures', 'failures', default=True, help="print the after-failure table")
def show(specs, alpha, beta, n, sidecar, sigma, pfa, pmd, failures) -> None:
    """Axes and figures of merit of one or more geometries (and of a sidecar's).

    SPECS: geometry specs, e.g. pyramid, cone:5:alpha=30"""
    from redins.geometry import axes as geo

    _check_test(sigma, pfa, pmd)
    con = _console()
    specs = list(specs or [])
    if not specs and sidecar is None:
        raise ConfigError("geometry show: give at least one geometry spec or --sidecar FILE")
    if specs and alpha is not None and not any("alpha_deg" in geo.PARAMS[geo.parse_spec(s)[0]] for s in specs):
        raise ConfigError("--alpha: applies to pyramid/cone only")
    if specs and beta is not None and not any("beta_deg" in geo.PARAMS[geo.parse_spec(s)[0]] for s in specs):
        raise ConfigError("--beta: applies to pyramid only")
    if specs and n is not None and not any("n" in geo.PARAMS[geo.parse_spec(s)[0]] for s in specs):
        raise ConfigError("--n: applies to cone only")
    for spec in specs:
        _print_figures(con, spec, _axes_for(spec, alpha, beta, n), sigma, pfa, pmd, failures)
    if sidecar is not None:
        from redins.core.config import load_toml

        data = load_toml(sidecar)
        if "geometry" not in data:
            raise ConfigError(f"{sidecar}: key 'geometry': missing [geometry] table")
        Hg, Ha, C = geo.from_sidecar(data["geometry"], str(sidecar))
        _print_figures(con, f"{sidecar.name} gyros", Hg, sigma, pfa, pmd, failures)
        _print_figures(con, f"{sidecar.name} accelerometers", Ha, sigma, pfa, pmd, failures)
        con.print("mounting C (v_body = C · v_instrument): " + "; ".join(
            " ".join(f"{v:+.4f}" for v in row) for row in C))


@geometry_app.command("compare")
@click.argument('specs', nargs=-1, required=True)
@click.option('--sigma', 'sigma', type=float, default=1.0, show_default=True, help="per-sensor noise σ for the MDB")
@click.option('--pfa', 'pfa', type=float, default=1e-3, show_default=True, help="false-alarm probability")
@click.option('--pmd', 'pmd', type=float, default=1e-3, show_default=True, help="missed-detection probability")
def compare(specs, sigma, pfa, pmd) -> None:
    """One row per geometry: N, noise factors, GDOP, max MDB, worst GDOP after a failure.

    SPECS: geometry specs to compare"""
    from rich.table import Table

    from redins.geometry import axes as geo

    _check_test(sigma, pfa, pmd)
    t = Table(title="geometry comparison (noise factors per unit sensor σ)")
    for c in ("geometry", "N", "noise x", "noise y", "noise z", "GDOP", "max MDB",
              "worst GDOP 1 failed", "detect", "isolate"):
        t.add_column(c, justify="right")
    for spec in specs:
        H = geo.axes(spec)
        f = geo.figures(H, sigma, pfa, pmd)
        worst = max(g["gdop"] for g in geo.failure_table(H, sigma, pfa, pmd))
        t.add_row(spec, str(f["n"]), _fmt(f["noise_x"]), _fmt(f["noise_y"]), _fmt(f["noise_z"]),
                  _fmt(f["gdop"]), _fmt(f["max_mdb"], 2), _fmt(worst),
                  _yn(f["detectable"]), _yn(f["isolable"]))
    _console().print(t)


@geometry_app.command("optimize")
@click.option('--n', 'n', type=int, default=4, show_default=True, help="number of axes")
@click.option('--criterion', 'criterion', default="isotropy", show_default=True,
              help="isotropy | horizontal | detectability | failsafe")
@click.option('--family', 'family', default="cone", show_default=True, help="pyramid | cone | free")
@click.option('--weights', 'weights', default="1,1,0.25", show_default=True, help="x,y,z weights of 'horizontal'")
@click.option('--beta', 'beta', type=float, default=None, help="fix the pyramid's β [deg]")
@click.option('--pfa', 'pfa', type=float, default=1e-3, show_default=True,
              help="false-alarm probability ('detectability')")
@click.option('--pmd', 'pmd', type=float, default=1e-3, show_default=True,
              help="missed-detection probability ('detectability')")
@click.option('--starts', 'starts', type=int, default=8, show_default=True, help="random starts (family 'free')")
@click.option('--seed', 'seed', type=int, default=0, show_default=True, help="seed of the random starts")
def optimize_cmd(n, criterion, family, weights, beta, pfa, pmd, starts, seed) -> None:
    """Optimal axes of a family under a criterion; prints the parameters and the figures."""
    from redins.geometry import design

    try:
        w = tuple(float(v) for v in weights.split(","))
    except ValueError:
        raise ConfigError(f"--weights '{weights}': expected three comma-separated numbers x,y,z") from None
    r = design.optimize(family=family, n=n, criterion=criterion, weights=w, pfa=pfa, pmd=pmd,
                        beta_deg=beta, starts=starts, seed=seed)
    con = _console()
    head = f"optimum of family '{r.family}', N = {r.n}, criterion '{r.criterion}': J = {r.value:.6f}"
    if "alpha_deg" in r.params:
        head += f"; alpha = {r.params['alpha_deg']:.3f}°"
    if "beta_deg" in r.params:
        head += f", beta = {r.params['beta_deg']:.3f}°"
    con.print(head)
    _print_figures(con, f"{r.family} optimum", r.H, 1.0, pfa, pmd, True)


def register(app: click.Group) -> None:
    """Add the ``geometry`` command group to the main ``redins`` app."""
    app.add_command(geometry_app, "geometry")
