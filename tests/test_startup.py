"""A command pays only for what it uses (issue 21): the structure of `redins nav`'s start-up,
not its time. Each check runs a fresh interpreter and reads its ``sys.modules``: the nav
command's import path and a nav run on a 1 s log load none of the heavy modules it does not
need (scipy's special functions and optimisers, pandas, matplotlib, rich, the simulator,
evaluation, the real-time server); the scalar memo that keeps scipy off the path returns
scipy's own numbers bit for bit.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from redins import _cache
from redins.core import memo
from redins.core.chi2 import chi2

SRC = Path(__file__).resolve().parents[1] / "src"

NOT_FOR_NAV = ("scipy.special", "scipy.optimize", "scipy.stats", "scipy.interpolate", "pandas", "matplotlib",
               "rich", "pymap3d", "redins.sim", "redins.evaluation", "redins.realtime", "redins.outputs",
               "redins.nav.reallog", "redins.io.readers")
"""Modules `redins nav` on a generic Parquet log must not load. ``scipy.linalg``'s package is
checked apart (:func:`_linalg_package`): numba's BLAS check needs two of its extension
modules, which ``redins/_blas.py`` loads without the package."""


def _linalg_package(mods: set[str]) -> bool:
    """Whether ``scipy.linalg``'s package itself (its ``__init__``) was imported."""
    return "scipy.linalg" in mods

_REPORT = ("import json, sys\n"
           "print('MODULES ' + json.dumps(sorted(sys.modules)))\n")


def _modules_of(code: str) -> set[str]:
    """The ``sys.modules`` names at the end of ``code`` run in a fresh interpreter with
    this checkout's sources first on the path (a failure of the code fails the test). The
    kernels are numba's (``REDINS_AOT=0``) even where ``redins warm`` has run: these tests
    are about the JIT path; ``tests/test_aot.py`` checks the compiled module's."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")]),
               REDINS_AOT="0")
    out = subprocess.run([sys.executable, "-c", code + "\n" + _REPORT], env=env, capture_output=True, text=True,
                         timeout=900)
    assert out.returncode == 0, out.stderr[-2000:]
    line = [s for s in out.stdout.splitlines() if s.startswith("MODULES ")][-1]
    return set(json.loads(line.removeprefix("MODULES ")))


def _loaded(mods: set[str], names=NOT_FOR_NAV) -> list[str]:
    """The names of ``names`` loaded (a package counts as loaded when any submodule is)."""
    return sorted(n for n in names if any(m == n or m.startswith(n + ".") for m in mods))


def _one_second_log(tmp_path: Path) -> Path:
    """1 s at 100 Hz of a resting 4+4 pyramid (Earth rate and gravity on each axis), as
    Parquet with its sidecar."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from redins.core import earth
    from redins.geometry import axes
    from redins.io.logio import write_sidecar

    lat = math.radians(48.0)
    h, mount = axes.axes("pyramid"), axes.mounting_matrix("upright")
    w_i = mount.T @ earth.earth_rate_ned(lat)
    f_i = mount.T @ np.array([0.0, 0.0, -earth.gravity(lat, 300.0)])
    t = np.arange(101) / 100.0
    rng = np.random.default_rng(0)
    cols = {"t": t}
    for k in range(4):
        cols[f"gyro_{k + 1}"] = h[k] @ w_i + rng.normal(0.0, 1e-4, t.size)
        cols[f"accel_{k + 1}"] = h[k] @ f_i + rng.normal(0.0, 1e-3, t.size)
    path = tmp_path / "one_second.parquet"
    pq.write_table(pa.table(cols), path)
    write_sidecar(path, {"geometry": {"gyro": "pyramid", "accel": "pyramid", "mounting": "upright"},
                         "initial": {"lat": 48.0, "lon": 11.0, "alt": 300.0, "roll": 0.0, "pitch": 0.0,
                                     "heading": 0.0}})
    return path


def _nav_code(log: Path, out: Path, *opts: str) -> str:
    args = ["redins", "nav", str(log), "--out", str(out), "--overwrite", *opts]
    return ("import sys\nfrom redins.cli.app import main\n"
            f"sys.argv = {args!r}\n"
            "try:\n    main()\nexcept SystemExit as e:\n    assert not e.code, e.code\n")


def test_the_check_sees_a_heavy_import():
    """Not vacuous: a process that imports scipy.optimize and the simulator is caught."""
    mods = _modules_of("import scipy.optimize, redins.sim")
    assert {"scipy.optimize", "scipy.special", "redins.sim"} <= set(_loaded(mods))


def test_redins_help_imports_no_numerical_stack():
    """`redins --help` lists every command (importing each command module) without numpy,
    numba, pydantic or scipy: the commands import them inside their functions."""
    mods = _modules_of("import sys\nfrom redins.cli.app import main\nsys.argv = ['redins', '--help']\n"
                       "try:\n    main()\nexcept SystemExit:\n    pass\n")
    assert "redins.cli.nav" in mods and "redins.cli.sim" in mods  # the listing did look them up
    assert _loaded(mods, ("numpy", "numba", "pydantic", "scipy", "pyarrow", "pandas", "matplotlib")) == []


def test_nav_import_path_loads_only_what_nav_needs():
    """The nav command and every module its run imports: no scipy beyond numba's own
    top-level import, no pandas, plotting, rich, simulator, evaluation or server."""
    mods = _modules_of("import redins.cli.app as app\n"
                       "app._module_group('redins.cli.nav')\n"
                       "import redins.cli.nav, redins.nav.chain, redins.io.logio, redins.nav.sanity, "
                       "redins.nav.align, redins.nav.fusion, redins.core.config, redins.core.magfield, "
                       "redins.sensors.presets\n")
    assert "redins.nav.chain" in mods and "numba" in mods
    assert _loaded(mods, NOT_FOR_NAV + ("scipy.linalg",)) == []


def test_nav_run_without_fdi_loads_only_what_it_uses(tmp_path):
    """A whole `redins nav --no-fdi` on a 1 s log (read Parquet, fuse, integrate, write)."""
    log = _one_second_log(tmp_path)
    mods = _modules_of(_nav_code(log, tmp_path / "nav.parquet", "--no-fdi"))
    assert "redins.nav.strapdown" in mods and (tmp_path / "nav.parquet").is_file()
    assert _loaded(mods) == []
    assert "scipy.linalg.cython_blas" in mods and not _linalg_package(mods)


def test_nav_run_with_fdi_loads_only_what_it_uses(tmp_path):
    """`redins nav` with fault management on, after a first run has kept its thresholds
    (χ² quantiles, noncentralities) in the memo."""
    log = _one_second_log(tmp_path)
    _modules_of(_nav_code(log, tmp_path / "warm.parquet"))  # the memo filled (and the kernels compiled)
    mods = _modules_of(_nav_code(log, tmp_path / "nav.parquet"))
    assert "redins.nav.fdi" in mods
    assert _loaded(mods) == []
    assert "scipy.linalg.cython_blas" in mods and not _linalg_package(mods)


# ------------------------------------------------------------------ the scalar memo


@pytest.fixture
def memo_dir(tmp_path, monkeypatch):
    """A memo file of its own for the test (the cache directory of this test only)."""
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "cache"))
    memo.reset()
    yield tmp_path / "cache"
    memo.reset()


def test_memo_returns_scipy_bits_from_disk_in_a_fresh_table(memo_dir):
    stats = pytest.importorskip("scipy.stats")
    want = {(p, dof): stats.chi2.isf(p, dof) for p in (1e-7, 1e-3, 0.05) for dof in (1, 2, 3, 5)}
    first = {k: chi2.isf(*k) for k in want}  # computed, written to the file
    path = _cache.memo_path()
    assert path.parent == memo_dir and path.is_file()
    stored = json.loads(path.read_text())
    assert len([k for k in stored if "_chdtri" in k]) == len(want)
    memo.reset()  # as a new process: the numbers come from the file
    again = {k: chi2.isf(*k) for k in want}
    for k, v in want.items():
        assert first[k] == v and again[k] == v and type(again[k]) is type(v)
    assert chi2.ppf(0.99, 3) == stats.chi2.ppf(0.99, 3)


def test_memo_reads_the_file_instead_of_computing(memo_dir):
    calls = []

    @memo.disk_memo("numpy")
    def f(x, n):
        calls.append(x)
        return math.exp(x) / n, math.pi * n

    a = f(0.1, 3)
    assert calls == [0.1] and f(0.1, 3) == a  # in memory
    memo.reset()
    assert f(0.1, 3) == a and calls == [0.1]  # from disk, bit for bit (a tuple stays a tuple)
    assert a == (math.exp(0.1) / 3, math.pi * 3)
    assert f(0.2, 3) != a and calls == [0.1, 0.2]


def test_memo_survives_a_damaged_or_unwritable_file(memo_dir, monkeypatch):
    calls = []

    @memo.disk_memo()
    def g(x):
        calls.append(x)
        return 2.0 * x

    memo_dir.mkdir(parents=True)
    _cache.memo_path().write_text("{not json")
    assert g(1.5) == 3.0 and calls == [1.5]  # a damaged file is an empty table, then rewritten
    memo.reset()
    assert g(1.5) == 3.0 and calls == [1.5]
    _cache.memo_path().write_text(json.dumps({"x": "a string", "y": [1, "b"]}))  # foreign entries ignored
    memo.reset()
    assert g(1.5) == 3.0 and calls == [1.5, 1.5]
    blocked = memo_dir / "a-file"
    blocked.write_text("")
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(blocked))  # a "directory" no one can create or write
    assert g(4.0) == 8.0 and g(4.0) == 8.0 and calls == [1.5, 1.5, 4.0]  # kept in memory only
    assert not list(memo_dir.glob("*.tmp"))


def test_memo_key_holds_the_versions_of_the_packages_it_names(memo_dir, monkeypatch):
    calls = []

    @memo.disk_memo("numpy")
    def h(x):
        calls.append(x)
        return x + 1.0

    h(1.0)
    monkeypatch.setattr(np, "__version__", "0.0-other")
    assert h(1.0) == 2.0 and calls == [1.0, 1.0]  # another numpy: computed afresh
    keys = list(json.loads(_cache.memo_path().read_text()))
    assert len(keys) == 2 and any("numpy 0.0-other" in k for k in keys)


def test_memo_reads_a_package_version_without_importing_it():
    code = ("import sys\nfrom redins.core import memo\nv = memo._version('scipy')\n"
            "before = 'scipy' in sys.modules\nimport scipy\nprint(before, v == scipy.__version__)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "True"]


def test_the_executable_skips_the_teardown_but_keeps_outputs_and_exit_codes(tmp_path):
    """`redins` (cli.app.run) ends with os._exit after flushing: the output and the table are
    complete, and the exit codes are main()'s (0; 2 for a user error)."""
    exe = str(Path(sys.executable).parent / "redins")
    log = _one_second_log(tmp_path)
    out = tmp_path / "nav.parquet"
    ok = subprocess.run([exe, "nav", str(log), "--out", str(out)], capture_output=True, text=True)
    assert ok.returncode == 0 and "100 epochs" in ok.stdout and out.is_file()
    import pyarrow.parquet as pq

    assert pq.read_table(out).num_rows == 100
    again = subprocess.run([exe, "nav", str(log), "--out", str(out)], capture_output=True, text=True)
    assert again.returncode == 2 and again.stderr.startswith("error: ") and "exists" in again.stderr
    helptext = subprocess.run([exe, "--help"], capture_output=True, text=True)
    assert helptext.returncode == 0 and "warm" in helptext.stdout and helptext.stdout.endswith("\n")
