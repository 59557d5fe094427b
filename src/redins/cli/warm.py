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
import time
from pathlib import Path

import click


def record_and_build(logs: list[Path]) -> dict:
    """In a process started with ``REDINS_AOT_RECORD=1``: navigate ``logs`` with
    :func:`redins.cli.nav.run_nav` recording the kernels' calls, compile them
    (:func:`redins._aot.build`) and write the manifest. Returns a summary."""
    from redins import _aot, _cache, _jit
    from redins.cli.nav import run_nav

    if _jit._RECORD is None:
        raise RuntimeError("run with REDINS_AOT_RECORD=1 (use `redins warm`)")
    man_path = _jit.manifest_path()
    if man_path is None:
        raise RuntimeError("no numba cache directory (NUMBA_CACHE_DIR) to keep the compiled module in")
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as d:
        for i, log in enumerate(logs):
            run_nav(Path(log), Path(d) / f"nav{i}.parquet")
    t1 = time.perf_counter()
    kernels = {k.key: k for k in _jit.kernels()}
    so, table = _aot.build(_jit.recorded(), kernels, man_path.parent, f"redins_aot_{_cache.package_hash()}")
    _aot.write_manifest(so, table, logs)
    return {"kernels": len(table), "signatures": sum(len(v) for v in table.values()), "module": str(so),
            "navigate_s": t1 - t0, "compile_s": time.perf_counter() - t1}


def warm_logs(logs: list[Path]) -> dict:
    """Record ``logs`` and build the extension in a child process (record mode must be set
    before the first kernel is declared); returns the child's summary. Raises
    ``click.ClickException`` with the child's last line when it fails."""
    env = dict(os.environ, REDINS_AOT_RECORD="1")
    cmd = [sys.executable, "-m", "redins.cli.warm", *[str(p) for p in logs]]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True)
    lines = [ln for ln in (res.stderr or res.stdout).strip().splitlines() if ln.strip()]
    if res.returncode == 2 and lines and lines[-1].startswith("error: "):  # a log it could not navigate
        raise click.ClickException(lines[-1].removeprefix("error: "))
    if res.returncode != 0:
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


if __name__ == "__main__":  # the child of warm_logs
    from redins.core.errors import RedinsError

    try:
        summary = record_and_build([Path(a) for a in sys.argv[1:]])
    except RedinsError as exc:  # a log redins nav refuses: its own one-line message
        sys.stderr.write(f"error: {' '.join(str(exc).split())}\n")
        sys.exit(2)
    print(json.dumps(summary))
