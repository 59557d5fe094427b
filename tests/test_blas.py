"""numba's BLAS check without ``scipy.linalg``'s package (``redins/_blas.py``): compiled
linear algebra still gives numpy's numbers, ``scipy.linalg`` imported afterwards is whole,
and the shortcut steps aside when it cannot or should not apply. Each case runs a fresh
interpreter, since the point is what a process imports."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"

_KERNEL = """
import json, sys
import numpy as np
import numba

@numba.njit(cache=False)
def f(a, b):
    return np.linalg.solve(a, b), a @ b, np.linalg.cholesky(a @ a.T)

rng = np.random.default_rng(1)
a = rng.normal(size=(6, 6)) + 6.0 * np.eye(6)
b = rng.normal(size=(6, 3))
x, y, c = f(a, b)
ok = bool(np.allclose(a @ x, b, rtol=0, atol=1e-12) and np.array_equal(y, a @ b)
          and np.allclose(c @ c.T, a @ a.T, rtol=1e-12, atol=0))
package_before = "scipy.linalg" in sys.modules
children = [m for m in ("scipy.linalg.cython_blas", "scipy.linalg.cython_lapack") if m in sys.modules]
import scipy.linalg
from scipy.linalg import cython_lapack
attached = (scipy.linalg.cython_blas is sys.modules["scipy.linalg.cython_blas"]
            and cython_lapack is sys.modules["scipy.linalg.cython_lapack"])
solve_ok = bool(np.allclose(scipy.linalg.solve(a, b), x, rtol=1e-12, atol=1e-14))
print("RESULT " + json.dumps(dict(ok=ok, package_before=package_before, children=children,
                                  attached=attached, solve_ok=solve_ok)))
"""


def _run(prefix: str, **env) -> dict:
    """Run ``prefix`` + the kernel check in a fresh interpreter; its RESULT record."""
    e = {k: v for k, v in os.environ.items() if k != "REDINS_SCIPY_LINALG"}
    e.update(PYTHONPATH=os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")]), **env)
    out = subprocess.run([sys.executable, "-c", prefix + _KERNEL], env=e, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads([s for s in out.stdout.splitlines() if s.startswith("RESULT ")][-1][7:])


def test_compiled_linear_algebra_without_the_package():
    """After ``import redins``, a kernel with solve / matmul / Cholesky gives numpy's and
    scipy's numbers while ``scipy.linalg``'s package was never imported; imported later,
    the package carries the two extension modules as its attributes."""
    pytest.importorskip("scipy")
    r = _run("import redins\n")
    assert r["ok"] and r["solve_ok"]
    assert not r["package_before"]
    assert r["children"] == ["scipy.linalg.cython_blas", "scipy.linalg.cython_lapack"]
    assert r["attached"]


def test_switched_off_numba_imports_the_package_itself():
    """Not vacuous: without the shortcut, numba's check imports the whole package."""
    pytest.importorskip("scipy")
    r = _run("import redins\n", REDINS_SCIPY_LINALG="1")
    assert r["ok"] and r["solve_ok"] and r["attached"]
    assert r["package_before"]


def test_package_imported_first_is_left_alone():
    """A script that imported ``scipy.linalg`` before redins gets the normal modules."""
    pytest.importorskip("scipy")
    r = _run("import scipy.linalg\nimport redins\n")
    assert r["ok"] and r["solve_ok"] and r["attached"] and r["package_before"]


def test_package_loaded_later_keeps_its_loader_services():
    """The wrapped loader of ``scipy.linalg`` still answers what its own loader answers
    (e.g. its resource reader and source), so tools reading the package see no difference."""
    pytest.importorskip("scipy")
    code = ("import redins, numba, numpy as np, importlib.resources, json, sys\n"
            "numba.njit(cache=False)(lambda a: a @ a)(np.eye(2))\n"
            "import scipy.linalg\n"
            "files = importlib.resources.files('scipy.linalg')\n"
            "src = scipy.linalg.__loader__.get_source('scipy.linalg')\n"
            "print('RESULT ' + json.dumps(dict(init=(files / '__init__.py').is_file(), src='def ' in src or 'import' in src,\n"
            "                                 wrapped=type(scipy.linalg.__loader__).__name__)))\n")
    e = {k: v for k, v in os.environ.items() if k != "REDINS_SCIPY_LINALG"}
    e.update(PYTHONPATH=os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")]))
    out = subprocess.run([sys.executable, "-c", code], env=e, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    r = json.loads([s for s in out.stdout.splitlines() if s.startswith("RESULT ")][-1][7:])
    assert r == {"init": True, "src": True, "wrapped": "_AttachLoader"}
