"""The size rule of issue 21's acceptance: no function over ≈ 120 code lines and no compiled
kernel with more than ≈ 15 parameters, unless its docstring says why.

Every module of ``src/redins`` is parsed with :mod:`ast` (nothing is imported). A function's
code lines are its body's lines that hold code (its docstring, blank lines and comment-only
lines do not count); its parameters are all of them, ``*args`` and ``**kwargs`` included; a
kernel is a function decorated with numba's ``njit`` / ``jit``. A function over either
limit passes only when its docstring has a paragraph starting "Why".
"""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "redins"
MAX_LINES = 120
MAX_KERNEL_PARAMS = 15


def _code_lines(lines: list[str], fn: ast.FunctionDef) -> int:
    body = fn.body
    if body and isinstance(body[0], ast.Expr) and isinstance(getattr(body[0], "value", None), ast.Constant) \
            and isinstance(body[0].value.value, str):
        body = body[1:]
    if not body:
        return 0
    text = lines[body[0].lineno - 1: fn.end_lineno]
    return sum(1 for ln in text if ln.strip() and not ln.strip().startswith("#"))


def _is_kernel(fn: ast.FunctionDef) -> bool:
    for d in fn.decorator_list:
        target = d.func if isinstance(d, ast.Call) else d
        name = target.attr if isinstance(target, ast.Attribute) else getattr(target, "id", "")
        if name in ("njit", "jit"):
            return True
    return False


def _says_why(fn: ast.FunctionDef) -> bool:
    doc = ast.get_docstring(fn) or ""
    return any(p.lstrip().startswith("Why") for p in doc.split("\n\n"))


def offenders(source: str, name: str = "<src>") -> list[str]:
    """The functions of ``source`` over a limit whose docstring does not say why."""
    lines = source.splitlines()
    out = []
    for fn in ast.walk(ast.parse(source)):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        a = fn.args
        n_par = len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs) + (a.vararg is not None) + (a.kwarg is not None)
        n_lines = _code_lines(lines, fn)
        over = n_lines > MAX_LINES or (_is_kernel(fn) and n_par > MAX_KERNEL_PARAMS)
        if over and not _says_why(fn):
            out.append(f"{name}:{fn.lineno} {fn.name}: {n_lines} code lines, {n_par} parameters")
    return out


def test_the_checker_counts_what_it_should():
    """Not vacuous: a long function, a wide kernel; the same with a reason; comments and
    the docstring do not count as code."""
    long_body = "\n".join(f"    x{i} = {i}" for i in range(MAX_LINES + 1))
    wide = ", ".join(f"a{i}" for i in range(MAX_KERNEL_PARAMS + 1))
    src = (f"def long():\n{long_body}\n\n"
           f"@numba.njit(cache=True)\ndef wide({wide}):\n    return a0\n\n"
           f"@njit\ndef wide_ok({wide}):\n    '''Sum.\n\n    Why 16: the layouts.'''\n    return a0\n\n"
           f"def wide_python({wide}):\n    return a0\n\n"
           "def commented():\n    '''Doc.\n" + "    line\n" * 200 + "    '''\n" + "    # note\n" * 200
           + "    return 1\n")
    got = offenders(src)
    assert [g.split()[1] for g in got] == ["long:", "wide:"]
    assert f"{MAX_LINES + 1} code lines" in got[0] and f"{MAX_KERNEL_PARAMS + 1} parameters" in got[1]


def test_the_scanner_reads_the_package():
    files = list(SRC.rglob("*.py"))
    assert len(files) > 100
    kernels = sum(isinstance(f, ast.FunctionDef) and _is_kernel(f)
                  for p in files for f in ast.walk(ast.parse(p.read_text())))
    assert kernels > 50  # the package's compiled kernels were recognised


def test_no_long_function_or_wide_kernel_without_a_reason():
    bad = [o for p in sorted(SRC.rglob("*.py")) for o in offenders(p.read_text(), str(p.relative_to(SRC)))]
    assert not bad, "over the size rule without a 'Why' paragraph:\n  " + "\n  ".join(bad)
