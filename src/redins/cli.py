"""The ``redins`` command line. Each command lives in a ``cli_*`` module that
registers itself on ``app``; heavy imports stay inside the command functions so
that ``redins --help`` is fast."""

from __future__ import annotations

import sys

import typer
from rich.console import Console

from .errors import RedinsError

app = typer.Typer(
    name="redins",
    help="Redundant skewed-axis MEMS inertial navigation: geometry, simulation, navigation.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
console = Console()

# Command modules, in pipeline order. Each defines ``register(app)``.
_MODULES = [
    "redins.cli_geometry",
    "redins.cli_nav",
    "redins.cli_sim",
    "redins.cli_compare",
    "redins.cli_fdi",
    "redins.cli_covariance",
    "redins.cli_realdata",
    "redins.cli_serve",
]


def _register() -> None:
    import importlib

    for name in _MODULES:
        importlib.import_module(name).register(app)


_register()


def main() -> None:
    """Console-script entry point: RedinsError becomes a one-line message and exit 2."""
    try:
        app()
    except RedinsError as exc:
        # plain text: a message that names file/key must not be re-wrapped
        sys.stderr.write(f"error: {exc}\n")
        sys.exit(2)
