"""The ``redins`` command line (click). Each command lives in a ``redins.cli.*`` module that
registers itself on a click group (``register(group)``). The modules are imported lazily:
a command pays for its own module only (``redins nav`` never imports the simulator's or
the campaign's command code), and heavy imports stay inside the command functions so
that ``redins --help`` is fast."""

from __future__ import annotations

import importlib
import os
import signal
import sys

# One BLAS thread per process, unless the user says otherwise. Every matrix redins hands to
# BLAS is small (3×3 mountings, filter covariances of a few dozen states), so BLAS threads
# never pay; on two cores filled by campaign workers they spin against each other (a
# campaign run costs 0.69× the CPU with one thread: BENCHMARKS.md, `bench/run.py
# campaign_blas_threads`; the campaign also holds it itself, evaluation/campaign.run_seed).
# Set before numpy is first imported.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import click
from click import exceptions as click_exc
from click.exceptions import Abort, Exit

from redins.core.errors import RedinsError

COMMANDS = {
    "geometry": "redins.cli.geometry",
    "nav": "redins.cli.nav",
    "simulate": "redins.cli.sim",
    "plot": "redins.cli.sim",
    "compare": "redins.cli.compare",
    "report": "redins.cli.compare",
    "sweep": "redins.cli.compare",
    "paper-fit": "redins.cli.compare",
    "fdi-campaign": "redins.cli.fdi",
    "covariance": "redins.cli.covariance",
    "compare-ref": "redins.cli.realdata",
    "allan": "redins.cli.realdata",
    "calibrate": "redins.cli.realdata",
    "serve": "redins.cli.serve",
    "emulate": "redins.cli.serve",
    "warm": "redins.cli.warm",
}
"""Command name → the module that registers it, in pipeline order (``redins --help``
lists them in this order)."""

_LOADED: dict[str, click.Group] = {}


def _module_group(module: str) -> click.Group:
    """The click group of one command module (imported and registered on first use)."""
    sub = _LOADED.get(module)
    if sub is None:
        sub = click.Group()
        importlib.import_module(module).register(sub)
        _LOADED[module] = sub
    return sub


class LazyGroup(click.Group):
    """The root group: lists :data:`COMMANDS` and imports a command's module only when
    that command is looked up."""

    def list_commands(self, ctx) -> list[str]:
        return list(COMMANDS)

    def get_command(self, ctx, cmd_name: str):
        module = COMMANDS.get(cmd_name)
        if module is None:
            return None
        return _module_group(module).get_command(ctx, cmd_name)


# click, not typer: typer (0.2x) builds a pydantic validator for every option of a command
# on each call, ≈ 0.1 s of `redins nav`'s start-up for its 32 options (BENCHMARKS.md,
# nav_startup); click parses the same options in milliseconds.



app = LazyGroup(
    name="redins",
    help="Redundant skewed-axis MEMS inertial navigation: geometry, simulation, navigation.",
    no_args_is_help=True,
)


def _one_line(text: str) -> str:
    """A message on one line (the error contract of the CLI: one line, then exit 2)."""
    return " ".join(str(text).split())


def _interrupted_message() -> str:
    from redins.io.logio import INTERRUPTED_OUTPUTS  # (the CLI may import lazily)

    names = list(dict.fromkeys(str(p) for p in INTERRUPTED_OUTPUTS))
    if not names:
        return "interrupted"
    return (f"interrupted; not written: {', '.join(names)} (any previous file there is unchanged)")


def _term_as_interrupt(signum, _frame):
    raise KeyboardInterrupt


def main() -> None:
    """Console-script entry point: a user mistake becomes one line ``error: ...`` and exit
    2 (RedinsError, a bad option value, a file-system error such as a missing directory);
    Ctrl-C or SIGTERM leaves every output as it was before, says so, and exits 130."""
    if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        signal.signal(signal.SIGTERM, _term_as_interrupt)  # serve/emulate install their own
    try:
        rv = app(standalone_mode=False)
    except RedinsError as exc:
        # plain text: a message that names file/key must not be re-wrapped
        sys.stderr.write(f"error: {_one_line(exc)}\n")
        sys.exit(2)
    except Exit as exc:
        rv = exc.exit_code
    except click_exc.NoArgsIsHelpError as exc:
        exc.show()
        sys.exit(exc.exit_code)
    except click_exc.ClickException as exc:  # bad option value, missing argument, no such command
        hint = ""
        ctx = getattr(exc, "ctx", None)
        if ctx is not None:
            hint = f" (see '{ctx.command_path} --help')"
        sys.stderr.write(f"error: {_one_line(exc.format_message())}{hint}\n")
        sys.exit(2)
    except (Abort, KeyboardInterrupt):
        sys.stderr.write(f"error: {_interrupted_message()}\n")
        sys.exit(130)
    except OSError as exc:  # e.g. an output into a missing or read-only directory
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        sys.stderr.write(f"error: {where}{_one_line(exc.strerror or exc)}\n")
        sys.exit(2)
    if rv == 130:  # a command that caught Ctrl-C itself and returned 130
        sys.stderr.write(f"error: {_interrupted_message()}\n")
    if isinstance(rv, int) and rv:
        sys.exit(rv)


def _teardown_can_be_skipped() -> bool:
    """Nothing the interpreter's teardown would still wait for: no live non-daemon thread
    besides this one, no live child process of ``multiprocessing``."""
    import threading

    if any(t is not threading.current_thread() and not t.daemon and t.is_alive() for t in threading.enumerate()):
        return False
    mp = sys.modules.get("multiprocessing")
    return mp is None or not mp.active_children()


def run() -> None:
    """The ``redins`` executable: :func:`main`, then the process ends without the
    interpreter's teardown (freeing every module and object one by one: ≈ 0.1 s of a
    `redins nav` on a short log, for memory the system frees at once), after flushing the
    output streams and the logging handlers. Every file a command writes is closed by the
    command itself, so nothing is lost; when a thread or a child process is still running,
    the normal exit waits for it as before."""
    try:
        main()
        code = 0
    except SystemExit as exc:
        if exc.code is not None and not isinstance(exc.code, int):
            raise  # a message to print: Python's own exit does that
        code = exc.code or 0
    if not _teardown_can_be_skipped():
        sys.exit(code)
    if "logging" in sys.modules:
        sys.modules["logging"].shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe: what the normal exit would meet too
            pass
    os._exit(code)
