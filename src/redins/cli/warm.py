"""``redins warm``: compile the kernels ``redins nav`` calls ahead of time, for a fast start.

Navigates the given logs (or, with none, two built-in logs of a resting block: IMU only, and
with GNSS, barometer and magnetometer; :mod:`redins.sim.restlog`) in a child process that
records every kernel call with its argument types, then compiles exactly those into one
extension module beside the numba cache (:mod:`redins._aot`, ``numba.pycc``). From then on a
``redins nav`` whose calls are among the recorded ones runs without importing numba
(:mod:`redins._jit`); any other call falls back to numba as before. Logs of another layout
(other dtypes, other aids) are added by passing them: each run replaces the module with
one built from the logs given.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import click


def warm_logs(logs: list[Path]) -> dict:
    """Record ``logs`` and build the extension in a child process (record mode must be set
    before the first kernel is declared); returns the child's summary. Raises
    ``click.ClickException`` with the child's last line when it fails."""
    env = dict(os.environ, REDINS_AOT_RECORD="1")
    cmd = [sys.executable, "-m", "redins._aot", *[str(p) for p in logs]]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if res.returncode != 0:
        lines = [ln for ln in (res.stderr or res.stdout).strip().splitlines() if ln.strip()]
        raise click.ClickException("ahead-of-time compilation failed (numba.pycc needs a C compiler and "
                                   f"the Python headers): {lines[-1] if lines else 'no message'}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def register(app: click.Group) -> None:
    @app.command("warm")
    @click.argument("logs", nargs=-1, type=click.Path(exists=True, dir_okay=False, path_type=Path))
    def warm(logs: tuple[Path, ...]):
        """Compile the kernels `redins nav` calls on LOGS ahead of time (fast start-up).

        LOGS: generic logs of the kinds you navigate (default: two built-in logs of a
        resting 4 + 4 pyramid block, IMU only and with GNSS, barometer and magnetometer).
        """
        from redins.sim.restlog import rest_log

        with tempfile.TemporaryDirectory() as d:
            paths = [Path(p) for p in logs]
            if not paths:
                paths = [rest_log(Path(d) / "rest_imu.parquet", 10.0),
                         rest_log(Path(d) / "rest_aided.parquet", 30.0, aids=True)]
            info = warm_logs(paths)
        click.echo(f"compiled {info['signatures']} kernel signatures of {info['kernels']} kernels ahead of "
                   f"time ({info['navigate_s']:.0f} s navigating, {info['compile_s']:.0f} s compiling) → "
                   f"{info['module']}")
