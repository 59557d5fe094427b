"""``redins warm``: compile the kernels a command calls ahead of time (see :mod:`redins._jit`).

Run as ``python -m redins._aot LOG [LOG ...]`` with ``REDINS_AOT_RECORD=1`` (the ``redins
warm`` command does both): it navigates each log with ``redins nav``'s own function
(:func:`redins.cli.nav.run_nav`), numba compiling and caching as usual, while every call of a
kernel from Python is recorded with numba's types of its arguments. Then it compiles each
recorded (kernel, argument types) pair, from the same Python function, into one extension
module with ``numba.pycc`` for the host's CPU, and writes the manifest that
:func:`redins._jit._table` reads: the module's file, numba's and numpy's stamp, and kernel
→ {argument fingerprint: exported symbol}. The module and the manifest are written to a
temporary name and renamed into place, the manifest last, so a process never sees half.

``numba.pycc`` needs a C compiler and the Python headers; without them the command says so
and nothing changes (every kernel stays numba's, as before).
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path


def _trampoline(dispatcher, nargs: int):
    """A plain function of ``nargs`` arguments calling ``dispatcher``: what is exported.
    numba.pycc compiles an exported function with its default options; compiled as the
    trampoline's callee, the kernel keeps its own (``error_model``, ``inline`` of its steps,
    ...), so its machine code is the JIT's."""
    names = ", ".join(f"a{i}" for i in range(nargs))
    ns = {"_kernel": dispatcher}
    exec(f"def trampoline({names}):\n    return _kernel({names})\n", ns)  # noqa: S102 (fixed text)
    return ns["trampoline"]


def build(records: dict, kernels: dict, out_dir: Path, stem: str) -> tuple[Path, dict]:
    """Compile ``records`` (kernel key → {fingerprint: numba argument types}) of ``kernels``
    (key → :class:`redins._jit.Kernel`, materialised) into an extension in ``out_dir``.
    Returns (the module's path, the manifest's ``kernels`` entry)."""
    import llvmlite.binding as llvm
    from numba.pycc import CC

    name = f"{stem}_{os.getpid()}_{int(time.time())}"
    cc = CC(name, source_module=__name__)
    cc.target_cpu = llvm.get_host_cpu_name()  # the JIT's target: the same machine code
    cc.verbose = False
    table: dict[str, dict[str, str]] = {}
    n = 0
    for key, calls in sorted(records.items()):
        disp = kernels[key].dispatcher
        for fp, argtypes in sorted(calls.items()):
            cres = disp.overloads.get(tuple(argtypes))
            if cres is None:  # not compiled for these types (cannot happen after a call)
                continue
            sym = f"k{n}"
            n += 1
            cc.export(sym, cres.signature)(_trampoline(disp, len(argtypes)))
            table.setdefault(key, {})[fp] = sym
    build_dir = Path(tempfile.mkdtemp(prefix="redins-aot-"))
    try:
        cc.output_dir = str(build_dir)
        cc.compile()
        built = next(build_dir.glob(f"{name}*"))
        dest = out_dir / built.name
        tmp = out_dir / (built.name + ".part")
        shutil.copy2(built, tmp)
        os.replace(tmp, dest)
    finally:
        shutil.rmtree(build_dir, ignore_errors=True)
    return dest, table


def record_and_build(logs: list[Path]) -> dict:
    """Navigate ``logs`` recording the kernels' calls, then :func:`build` them; write the
    manifest. Returns a summary (kernels, signatures, module, seconds)."""
    from redins import _cache, _jit
    from redins.cli.nav import run_nav

    if _jit._RECORD is None:
        raise RuntimeError("redins._aot must run with REDINS_AOT_RECORD=1 (use `redins warm`)")
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as d:
        for i, log in enumerate(logs):
            run_nav(Path(log), Path(d) / f"nav{i}.parquet")
    t1 = time.perf_counter()
    man_path = _jit.manifest_path()
    if man_path is None:
        raise RuntimeError("no numba cache directory (NUMBA_CACHE_DIR) to keep the compiled module in")
    records = _jit.recorded()
    kernels = {k.key: k for k in _jit.kernels()}
    stem = f"redins_aot_{_cache.package_hash()}"
    old = json.loads(man_path.read_text()) if man_path.is_file() else None
    so, table = build(records, kernels, man_path.parent, stem)
    manifest = {"module": so.name.split(".")[0], "module_file": so.name, "stamp": _jit._numba_stamp(),
                "kernels": table, "logs": [str(p) for p in logs]}
    tmp = man_path.with_suffix(".part")
    tmp.write_text(json.dumps(manifest, indent=1))
    os.replace(tmp, man_path)
    if old and old.get("module_file") and old["module_file"] != so.name:
        (man_path.parent / old["module_file"]).unlink(missing_ok=True)  # the previous build
    return {"kernels": len(table), "signatures": sum(len(v) for v in table.values()), "module": str(so),
            "navigate_s": t1 - t0, "compile_s": time.perf_counter() - t1}


def main(argv: list[str]) -> int:
    if not argv:
        print("usage: REDINS_AOT_RECORD=1 python -m redins._aot LOG [LOG ...]", file=sys.stderr)
        return 2
    print(json.dumps(record_and_build([Path(a) for a in argv])))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
