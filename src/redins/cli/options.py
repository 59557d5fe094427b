"""Option groups that several commands share, declared once: the sensor block's geometry
and the initial state. Each group is a decorator that adds its click options to a command,
in the order of the help listing; the command's function takes them by their usual names.
"""

from __future__ import annotations

from typing import Callable

import click


def _group(*options: Callable) -> Callable:
    """A decorator applying ``options`` (click option decorators) to a command, the first
    of them listed first in its help."""

    def apply(f: Callable) -> Callable:
        for opt in reversed(options):
            f = opt(f)
        return f

    return apply


geometry_options = _group(
    click.option('--geometry', default=None, help="geometry of gyros and accels, e.g. pyramid, orthogonal"),
    click.option('--alpha', type=float, default=None, help="pyramid/cone elevation α, deg"),
    click.option('--beta', type=float, default=None, help="pyramid azimuth β, deg"),
    click.option('--mounting', default=None, help="'upright' or 'identity'"),
)
"""``--geometry``, ``--alpha``, ``--beta``, ``--mounting`` (parameters ``geometry``,
``alpha``, ``beta``, ``mounting``; None when not given: the sidecar or the default)."""

initial_state_options = _group(
    click.option('--lat', type=float, default=None, help="initial latitude, deg"),
    click.option('--lon', type=float, default=None, help="initial longitude, deg"),
    click.option('--alt', type=float, default=None, help="initial altitude, m (WGS84)"),
    click.option('--roll', type=float, default=None, help="initial roll, deg"),
    click.option('--pitch', type=float, default=None, help="initial pitch, deg"),
    click.option('--heading', type=float, default=None, help="initial heading, deg"),
)
"""``--lat``, ``--lon``, ``--alt``, ``--roll``, ``--pitch``, ``--heading`` (deg, deg, m
WGS84, deg, deg, deg; None when not given)."""
