"""The kernels a command called, compiled ahead of time into one extension module
(``redins warm``, :mod:`redins.cli.warm`; the calls are recorded by :mod:`redins._jit`).

:func:`build` compiles each recorded (kernel, argument types) pair, from the same Python
function, with ``numba.pycc`` for the host's CPU; :func:`write_manifest` writes what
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
import tempfile
import time
from pathlib import Path

from redins import _jit
from redins.core import lazy

pycc = lazy.module("numba.pycc")
llvm = lazy.module("llvmlite.binding")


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
    name = f"{stem}_{os.getpid()}_{int(time.time())}"
    cc = pycc.CC(name, source_module=__name__)
    cc.target_cpu = llvm.get_host_cpu_name()  # the JIT's target: the same machine code
    cc.verbose = False
    table: dict[str, dict[str, str]] = {}
    n = 0
    for key, calls in sorted(records.items()):
        disp = kernels[key].dispatcher
        compiled = {sig.args: sig for sig in disp.nopython_signatures}  # argument types → signature
        for fp, argtypes in sorted(calls.items()):
            sig = compiled.get(tuple(argtypes))
            if sig is None:  # not compiled for these types (cannot happen after a call)
                continue
            sym = f"k{n}"
            n += 1
            cc.export(sym, sig)(_trampoline(disp, len(argtypes)))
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


def write_manifest(so: Path, table: dict, logs: list[Path]) -> None:
    """Point this source version's manifest at ``so`` (atomically) and remove the module
    of the previous build, if any."""
    man_path = _jit.manifest_path()
    old = json.loads(man_path.read_text()) if man_path.is_file() else None
    manifest = {"module": so.name.split(".")[0], "module_file": so.name, "stamp": _jit._numba_stamp(),
                "kernels": table, "logs": [str(p) for p in logs]}
    tmp = man_path.with_suffix(".part")
    tmp.write_text(json.dumps(manifest, indent=1))
    os.replace(tmp, man_path)
    if old and old.get("module_file") and old["module_file"] != so.name:
        (man_path.parent / old["module_file"]).unlink(missing_ok=True)
