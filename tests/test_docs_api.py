"""The user-facing API documents itself: every public callable of these modules' ``__all__``
(or, without one, their public top-level names)
has numpydoc ``Parameters`` (when it takes parameters) and ``Returns``/``Yields`` (when it
returns a value) sections, which the mkdocstrings API pages render (``make docs``)."""

from __future__ import annotations

import ast
import importlib
import inspect
import pkgutil
import textwrap

import pytest

import redins.io.readers
import redins.outputs

MODULES = [
    "redins.nav.chain", "redins.nav.strapdown", "redins.nav.align", "redins.nav.fusion", "redins.nav.preprocess",
    "redins.geometry.axes", "redins.geometry.design", "redins.io.logio", "redins.sim.run", "redins.sim.scenario",
    "redins.evaluation.campaign", "redins.evaluation.stats", "redins.evaluation.errors",
] + [f"redins.io.readers.{m.name}" for m in pkgutil.iter_modules(redins.io.readers.__path__)
     if not m.name.startswith("_")] + [f"redins.outputs.{m.name}" for m in pkgutil.iter_modules(redins.outputs.__path__)
                                       if not m.name.startswith("_")]


def _sections(doc: str) -> set[str]:
    """The numpydoc section titles of a docstring (a title line underlined with dashes)."""
    lines = inspect.cleandoc(doc or "").splitlines()
    return {lines[i].strip() for i in range(len(lines) - 1)
            if lines[i].strip() and set(lines[i + 1].strip()) == {"-"} and len(lines[i + 1].strip()) >= 3}


def _returns_value(fn) -> tuple[bool, bool]:
    """(returns a value, is a generator) from the function's source (its own body, not nested ones)."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(fn)))
    except (OSError, TypeError, SyntaxError):
        return False, False
    top = tree.body[0]
    ret = gen = False
    stack = list(ast.iter_child_nodes(top))
    while stack:
        node = stack.pop()
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda, ast.ClassDef)):
            continue
        if isinstance(node, ast.Return) and node.value is not None and not (
                isinstance(node.value, ast.Constant) and node.value.value is None):
            ret = True
        if isinstance(node, (ast.Yield, ast.YieldFrom)):
            gen = True
        stack.extend(ast.iter_child_nodes(node))
    return ret, gen


def _params(fn, drop_first: bool) -> list[str]:
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):
        return []
    names = [p for p in sig.parameters if p not in ("self", "cls")]
    return names


def _problems(qual: str, fn, doc: str, drop_first: bool = False) -> list[str]:
    out = []
    sec = _sections(doc)
    if _params(fn, drop_first) and "Parameters" not in sec:
        out.append(f"{qual}: no Parameters section")
    ret, gen = _returns_value(fn)
    if gen and "Yields" not in sec:
        out.append(f"{qual}: no Yields section")
    elif ret and not gen and "Returns" not in sec:
        out.append(f"{qual}: no Returns section")
    return out


def _class_problems(qual: str, cls) -> list[str]:
    out = []
    init = cls.__dict__.get("__init__")
    doc = cls.__doc__ or ""
    sec = _sections(doc)
    if hasattr(cls, "__dataclass_fields__") or hasattr(cls, "model_fields"):
        if not ({"Attributes", "Parameters"} & sec):
            out.append(f"{qual}: no Attributes (or Parameters) section for its fields")
    elif init is not None and inspect.isfunction(init):
        if _params(init, True) and "Parameters" not in sec and "Parameters" not in _sections(init.__doc__ or ""):
            out.append(f"{qual}: no Parameters section (class or __init__ docstring)")
    for name, member in vars(cls).items():
        if name.startswith("_"):
            continue
        if isinstance(member, (staticmethod, classmethod)):
            member = member.__func__
        if inspect.isfunction(member) and member.__module__ == cls.__module__:
            out += _problems(f"{qual}.{name}", member, member.__doc__ or "")
    return out


def api_problems(modname: str) -> list[str]:
    mod = importlib.import_module(modname)
    out = []
    names = getattr(mod, "__all__", None)
    if names is None:  # no __all__: its public top-level names
        names = [n for n in vars(mod) if not n.startswith("_")]
    for name in names:
        obj = getattr(mod, name)
        if getattr(obj, "__module__", None) != modname:
            continue  # re-exported: checked where it is defined
        qual = f"{modname}.{name}"
        if inspect.isclass(obj):
            if issubclass(obj, BaseException):
                continue
            out += _class_problems(qual, obj)
        elif inspect.isfunction(obj):
            out += _problems(qual, obj, obj.__doc__ or "")
    return out


# modules whose docstrings are not yet in numpydoc sections (none left: issue 21, item 6);
# strict, so that a module brought in line fails here until it leaves this set
PENDING: set[str] = set()


@pytest.mark.parametrize("modname", [
    pytest.param(m, marks=pytest.mark.xfail(strict=True, reason="docstrings not yet in numpydoc sections"))
    if m in PENDING else m for m in MODULES])
def test_public_api_has_numpydoc_sections(modname):
    problems = api_problems(modname)
    assert not problems, "\n".join(problems)


def test_checker_finds_missing_sections():
    """The checker itself: a function without the sections is reported, one with them is not."""

    def bad(x):
        """Doubles x."""
        return 2 * x

    def good(x):
        """Doubles x.

        Parameters
        ----------
        x : float
            Any number.

        Returns
        -------
        float
            2·x.
        """
        return 2 * x

    def gen(n):
        """Counts.

        Parameters
        ----------
        n : int
            How far.
        """
        yield from range(n)

    assert _problems("bad", bad, bad.__doc__) == ["bad: no Parameters section", "bad: no Returns section"]
    assert _problems("good", good, good.__doc__) == []
    assert _problems("gen", gen, gen.__doc__) == ["gen: no Yields section"]
