"""Kernels compiled ahead of time (``redins warm``; ``redins._jit``, ``redins._aot``).

The truths: numba's own typing (``numba.typeof``) for the argument fingerprints, and the
same log navigated by numba's JIT for the compiled module's output (bit for bit)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from redins import _jit

numba = pytest.importorskip("numba")


def _arguments():
    """Arguments numba types in many different ways (and some alike)."""
    a = np.zeros((3, 4))
    ro = np.zeros(5)
    ro.flags.writeable = False
    rec = np.zeros(3, dtype=[("x", "f8"), ("n", "i4")])
    unaligned = np.frombuffer(b"\0" * 41, dtype=np.uint8)[1:].view("<f8")
    return [a, a.T, a[:, ::2], a[:, 1:], np.zeros((1, 4)), np.zeros(4), np.zeros(4, np.float32), np.zeros(4, np.int64),
            np.zeros(4, np.int32), np.zeros(4, bool), np.zeros((2, 3), order="F"), np.zeros((2, 2, 2)), ro, rec,
            np.zeros(0), np.zeros(()), unaligned, 1.0, 2.5, 3, -7, 1 << 63, True, False, np.float64(1.0),
            np.float32(1.0), np.int64(2), np.int32(2), np.bool_(True), None, (1.0, 2.0), (1.0, 2), (a, 1.0),
            (np.zeros(4), np.zeros(4))]


def test_fingerprints_are_equal_exactly_when_numba_types_alike():
    args = _arguments()
    fps = [_jit.fingerprint((x,)) for x in args]
    types = [numba.typeof(x) for x in args]
    for i in range(len(args)):
        for j in range(len(args)):
            assert (fps[i] == fps[j]) == (types[i] == types[j]), (i, j, fps[i], fps[j], types[i], types[j])


def test_arguments_it_does_not_know_go_to_numba():
    from collections import namedtuple

    p = namedtuple("P", "x y")(1.0, 2.0)
    assert _jit.fingerprint((p,)) is None
    assert _jit.fingerprint(([1.0],)) is None
    assert _jit.fingerprint(("s",)) is None


def _compiler() -> str | None:
    """A C compiler, when the Python headers numba.pycc compiles against exist too."""
    import sysconfig

    if not (Path(sysconfig.get_paths()["include"]) / "Python.h").is_file():
        return None
    return shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")


def _cache_copy(dest: Path) -> Path:
    """``dest``: a copy of this source version's numba cache (its compiled kernels: nothing
    recompiled) without any ahead-of-time module, or an empty directory."""
    src = os.environ.get("NUMBA_CACHE_DIR")
    if src and Path(src).is_dir():
        shutil.copytree(src, dest, ignore=shutil.ignore_patterns("*-redins-aot.json", "redins_aot_*"))
    else:
        dest.mkdir(parents=True)
    return dest


@pytest.fixture(scope="module")
def warmed(tmp_path_factory):
    """A copy of this source version's numba cache with `redins warm` run on two rest logs
    (IMU only; with GNSS, baro and magnetometer): (environment, logs)."""
    if _compiler() is None:
        pytest.skip("no C compiler or Python headers: numba.pycc cannot build the ahead-of-time module here")
    from redins.sim.restlog import rest_log

    root = tmp_path_factory.mktemp("aot")
    cache = _cache_copy(root / "cache")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    env.pop("REDINS_AOT", None)
    logs = [rest_log(root / "imu.parquet", 5.0), rest_log(root / "aided.parquet", 20.0, aids=True)]
    exe = str(Path(sys.executable).parent / "redins")
    res = subprocess.run([exe, "warm", *map(str, logs)], env=env, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "kernel signatures" in res.stdout
    return env, logs


_NAV_IN_PROCESS = (
    "import sys\n"
    "from redins.cli.app import main\n"
    "sys.argv = ['redins', 'nav', sys.argv[1], '--out', sys.argv[2], '--overwrite']\n"
    "try:\n    main()\nexcept SystemExit as e:\n    assert not e.code, e.code\n"
    "print('NUMBA', 'numba' in sys.modules, file=sys.stderr)\n"
    "print('SCIPY', 'scipy' in sys.modules, file=sys.stderr)\n"
)


def _nav(env, log: Path, out: Path, scipy: bool | None = None) -> bool:
    """`redins nav LOG` in a child; True when the child imported numba (``scipy``: whether
    it must have imported scipy, when not None)."""
    res = subprocess.run([sys.executable, "-c", _NAV_IN_PROCESS, str(log), str(out)], env=env,
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-2000:]
    if scipy is not None:
        assert (f"SCIPY {scipy}") in res.stderr
    return "NUMBA True" in res.stderr


@pytest.mark.slow  # builds the module: compiles the nav kernels (≈ 1 min on a cold cache)
def test_nav_runs_the_compiled_module_without_numba_and_equals_the_jit(warmed, tmp_path):
    import pandas as pd

    env, logs = warmed
    for log in logs:
        aot, jit = tmp_path / f"{log.stem}-aot.parquet", tmp_path / f"{log.stem}-jit.parquet"
        # every kernel call went to the compiled module; the χ² thresholds came from the memo
        assert _nav(env, log, aot, scipy=False) is False
        assert _nav(dict(env, REDINS_AOT="0"), log, jit) is True
        a, b = pd.read_parquet(aot), pd.read_parquet(jit)
        assert list(a.columns) == list(b.columns) and len(a) == len(b) > 0
        for c in a.columns:
            x, y = a[c].to_numpy(), b[c].to_numpy()
            assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), c  # bit for bit


@pytest.mark.slow  # builds the module: compiles the nav kernels (≈ 1 min on a cold cache)
def test_a_call_with_other_types_falls_back_to_numba_with_the_same_result(warmed):
    env, _ = warmed
    code = ("import sys, numpy as np\n"
            "from redins.core.rotations import euler_to_quat\n"
            "a = euler_to_quat(0.1, -0.2, 0.3)\n"  # recorded types: the compiled module
            "first = 'numba' in sys.modules\n"
            "b = euler_to_quat(np.float32(0.1), np.float32(-0.2), np.float32(0.3))\n"  # not recorded
            "import numba\n"
            "c = numba.njit(euler_to_quat.py_func)(0.1, -0.2, 0.3)\n"
            "print(first, 'numba' in sys.modules, np.array_equal(a, c), np.allclose(a, b, atol=1e-7))\n")
    res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.split() == ["False", "True", "True", "True"]


@pytest.mark.slow  # builds the module: compiles the nav kernels (≈ 1 min on a cold cache)
def test_a_module_built_against_another_numba_is_not_used(warmed, tmp_path):
    env, logs = warmed
    cache = Path(env["NUMBA_CACHE_DIR"])
    man = next(cache.glob("*-redins-aot.json"))
    saved = man.read_text()
    try:
        data = json.loads(saved)
        data["stamp"] = "numba:0:0;numpy:0"
        man.write_text(json.dumps(data))
        assert _nav(env, logs[0], tmp_path / "o.parquet") is True  # numba compiled instead
    finally:
        man.write_text(saved)


@pytest.mark.slow  # builds the module: compiles the nav kernels (≈ 1 min on a cold cache)
def test_warm_says_why_when_the_compiler_fails(tmp_path):
    from redins.sim.restlog import rest_log

    if _compiler() is None:
        pytest.skip("no C compiler or Python headers: nothing to fail here")
    log = rest_log(tmp_path / "imu.parquet", 2.0)
    env = dict(os.environ, CC="/bin/false", NUMBA_CACHE_DIR=str(_cache_copy(tmp_path / "cache")))
    exe = str(Path(sys.executable).parent / "redins")
    res = subprocess.run([exe, "warm", str(log)], env=env, capture_output=True, text=True)
    assert res.returncode != 0
    assert res.stderr.startswith("error: ahead-of-time compilation failed") and "Traceback" not in res.stderr
    assert not list((tmp_path / "cache").glob("*-redins-aot.json"))


def test_warm_names_a_log_it_cannot_navigate(tmp_path):
    bad = tmp_path / "bad.parquet"
    bad.write_bytes(b"not a parquet file")
    exe = str(Path(sys.executable).parent / "redins")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    res = subprocess.run([exe, "warm", str(bad)], env=env, capture_output=True, text=True)
    assert res.returncode == 2 and res.stderr.startswith("error: ") and "bad.parquet" in res.stderr
    assert "compiler" not in res.stderr and "Traceback" not in res.stderr


@pytest.mark.slow  # builds the module: compiles the nav kernels (≈ 1 min on a cold cache)
def test_once_numba_is_needed_the_modules_hold_its_dispatchers(warmed):
    env, _ = warmed
    code = ("import sys, numpy as np\n"
            "import redins.core.rotations as r\n"
            "from redins.core.rotations import euler_to_quat as imported\n"
            "holder = [imported]\n"
            "before = type(r.euler_to_quat).__name__\n"
            "a = r.euler_to_quat(np.float32(0.1), np.float32(0.2), np.float32(0.3))\n"  # not recorded: numba
            "from numba.core.registry import CPUDispatcher\n"
            "b = holder[0](np.float32(0.1), np.float32(0.2), np.float32(0.3))\n"
            "print(before, isinstance(r.euler_to_quat, CPUDispatcher), isinstance(imported, CPUDispatcher),\n"
            "      type(holder[0]).__name__, np.array_equal(a, b))\n")
    res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-2000:]
    # every module's name now holds the dispatcher; a Kernel kept in a list still forwards to it
    assert res.stdout.split() == ["Kernel", "True", "True", "Kernel", "True"]
