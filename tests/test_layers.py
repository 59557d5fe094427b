"""The package layering of ``src/redins`` (issue 21, Deliver 2 and its acceptance items
"no import cycle; no function-local import outside the CLI").

Every module is parsed with :mod:`ast` (nothing is imported), and its imports — the
module-level ones and those inside functions — are resolved to ``redins`` modules. Three
rules:

(a) a module never imports a module of a higher layer (``LAYERS``, lowest first);
(b) the module-level imports among ``redins`` modules form no cycle;
(c) outside ``redins/cli/`` no import sits inside a function: a third-party module that
    a command may not need (an optional extra, or a heavy one used by a rare path) is
    declared at the module's top with :func:`redins.core.lazy.module` and imported at its
    first use.

``PENDING`` lists known violations still to be mended, one (module, imported module, rule)
triple each; it is empty, and an entry that no longer occurs fails the test, so that the
list can only shrink.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "redins"

LAYERS = ("core", "geometry", "io", "sensors", "sim", "nav", "outputs", "realtime", "evaluation", "cli")
"""The pipeline order of the sub-packages, lowest first: a module may import its own
layer and the layers before it."""

LAZY_ALLOWED: dict[str, str] = {}
"""Third-party packages that may stay imported inside functions (outside the CLI), and why:
none (they are declared with ``redins.core.lazy`` instead)."""

PENDING: set[tuple[str, str, str]] = set()


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


MODULES = {_module_name(p): p for p in sorted(SRC.rglob("*.py"))}


def _targets(mod: str, is_pkg: bool, node: ast.stmt) -> list[str]:
    """The modules an import statement names (a ``from P import name`` of a submodule
    name resolves to ``P.name``)."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    if node.level:
        base = mod.split(".") if is_pkg else mod.split(".")[:-1]
        base = base[:len(base) - (node.level - 1)]
        pkg = ".".join(base + ([node.module] if node.module else []))
    else:
        pkg = node.module or ""
    out = []
    for a in node.names:
        sub = f"{pkg}.{a.name}"
        out.append(sub if sub in MODULES else pkg)
    return out


def _walk_imports(tree: ast.Module):
    """(node, local) for every import: local = inside a function or a class body
    (module-level ``if``/``try`` blocks count as module level)."""
    def visit(node, local):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.Import, ast.ImportFrom)):
                yield child, local
            else:
                inner = local or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef,
                                                    ast.Lambda))
                yield from visit(child, inner)
    yield from visit(tree, False)


def _imports():
    """{module: [(imported module, local, line)]} over all of src/redins."""
    out = {}
    for mod, path in MODULES.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
        rows = []
        for node, local in _walk_imports(tree):
            if isinstance(node, ast.ImportFrom) and node.module == "__future__":
                continue
            for t in _targets(mod, path.name == "__init__.py", node):
                rows.append((t, local, node.lineno))
        out[mod] = rows
    return out


IMPORTS = _imports()


def _layer(mod: str) -> str | None:
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 and parts[0] == "redins" and parts[1] in LAYERS else None


def _violations() -> dict[tuple[str, str, str], list[str]]:
    found: dict[tuple[str, str, str], list[str]] = {}
    stdlib = set(sys.stdlib_module_names)
    for mod, rows in IMPORTS.items():
        lm = _layer(mod)
        for t, local, line in rows:
            where = f"{MODULES[mod].relative_to(SRC.parent)}:{line}"
            lt = _layer(t)
            if lm and lt and LAYERS.index(lt) > LAYERS.index(lm):
                found.setdefault((mod, t, "up"), []).append(where)
            if local and lm != "cli":
                top = t.split(".")[0]
                if top == "redins" or top in stdlib or top not in LAZY_ALLOWED:
                    key = t if top == "redins" else top if top in stdlib else t
                    found.setdefault((mod, key if top != "redins" else t, "local"), []).append(where)
    return found


def _cycles() -> list[list[str]]:
    """Strongly connected components (size > 1, or a self-import) of the module-level
    import graph among redins modules (Tarjan)."""
    graph = {m: sorted({t for t, local, _ in rows if not local and t in MODULES and t != m})
             for m, rows in IMPORTS.items()}
    # importing redins.a.b runs redins.a/__init__ first: an edge to each parent package
    for m in list(graph):
        for t in list(graph[m]):
            parts = t.split(".")
            for k in range(2, len(parts)):
                p = ".".join(parts[:k])
                if p in MODULES and p != m and not m.startswith(p + "."):
                    graph[m].append(p)
    index, low, stack, on, comps = {}, {}, [], set(), []
    counter = [0]

    def strong(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(sorted(comp))

    sys.setrecursionlimit(max(10_000, sys.getrecursionlimit()))
    for v in graph:
        if v not in index:
            strong(v)
    return comps


def test_the_scanner_sees_the_package():
    """The scan is not vacuous: it finds the packages of every layer and resolves a
    known module-level import and a relative one."""
    assert {(_layer(m)) for m in MODULES} >= set(LAYERS)
    chain = {t for t, local, _ in IMPORTS["redins.nav.chain"] if not local}
    assert "redins.nav.strapdown" in chain and "numpy" in chain
    assert _targets("redins.io.readers", True, ast.parse("from . import resample").body[0]) == \
        ["redins.io.readers.resample"]
    assert _targets("redins.nav.chain", False, ast.parse("from ..core import earth").body[0]) == ["redins.core.earth"]


def test_the_rules_catch_what_they_should():
    """Each rule flags a made-up violation (so that an empty result means something)."""
    tree = ast.parse("import os\ndef f():\n    from redins.sim import run\n    import numpy\n")
    rows = [(t, local) for node, local in _walk_imports(tree) for t in _targets("redins.core.x", False, node)]
    assert rows == [("os", False), ("redins.sim.run", True), ("numpy", True)]
    assert LAYERS.index(_layer("redins.sim.run")) > LAYERS.index(_layer("redins.core.x"))


@pytest.mark.parametrize("rule", ["up", "local"])
def test_no_layer_violation(rule):
    """(a) no import of a higher layer; (c) no function-local import outside the CLI —
    beyond the PENDING entries."""
    found = {k: v for k, v in _violations().items() if k[2] == rule}
    new = {k: v for k, v in found.items() if k not in PENDING}
    assert not new, "layering violations:\n" + "\n".join(f"  {k[0]} → {k[1]} ({k[2]}): {', '.join(v)}"
                                                        for k, v in sorted(new.items()))


def test_pending_only_shrinks():
    """Every PENDING entry still occurs: a fixed one must leave the list."""
    found = _violations()
    stale = sorted(k for k in PENDING if k not in found)
    assert not stale, "PENDING entries no longer violated (drop them): " + ", ".join(map(str, stale))


def test_no_import_cycle():
    """(b) the module-level imports among redins modules form no cycle."""
    assert _cycles() == []
