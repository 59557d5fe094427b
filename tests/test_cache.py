"""The kernel cache directory follows the sources (redins/_cache.py)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from redins import _cache


def test_source_hash_changes_with_any_source_file_and_only_then(tmp_path):
    (tmp_path / "a.py").write_text("x = 1\n")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "b.py").write_text("y = 2\n")
    (tmp_path / "data.toml").write_text("k = 1\n")
    h0 = _cache.source_hash(tmp_path)
    assert _cache.source_hash(tmp_path) == h0  # deterministic
    (tmp_path / "data.toml").write_text("k = 2\n")  # not a source file
    assert _cache.source_hash(tmp_path) == h0
    (tmp_path / "sub" / "b.py").write_text("y = 3\n")  # a dependency module changed
    h1 = _cache.source_hash(tmp_path)
    assert h1 != h0
    (tmp_path / "sub" / "b.py").rename(tmp_path / "b2.py")  # same bytes, another module
    assert _cache.source_hash(tmp_path) not in (h0, h1)


def test_numba_cache_dir_is_set_per_source_version_unless_the_user_set_it(tmp_path):
    src = Path(_cache.__file__).resolve().parents[1]
    code = "import os, redins; print(os.environ.get('NUMBA_CACHE_DIR', ''))"
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(PYTHONPATH=str(src), REDINS_NUMBA_CACHE=str(tmp_path))
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    expect = tmp_path / f"numba-{_cache.source_hash(src / 'redins')}"
    assert out.stdout.strip() == str(expect) and expect.is_dir()
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "mine")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == str(tmp_path / "mine")


def test_a_script_that_imports_numba_first_still_gets_this_versions_cache(tmp_path):
    """numba reads NUMBA_CACHE_DIR when it is imported: a script importing numba before
    redins must still cache redins's kernels in the directory of this source version."""
    src = Path(_cache.__file__).resolve().parents[1]
    code = ("import numba, numpy as np, numba.core.config as c, redins; "
            "from redins.core.rotations import quat_mul; "
            "q = np.array([1.0, 0.0, 0.0, 0.0]); quat_mul(q, q); print(c.CACHE_DIR)")
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(PYTHONPATH=str(src), REDINS_NUMBA_CACHE=str(tmp_path))
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    expect = tmp_path / f"numba-{_cache.source_hash(src / 'redins')}"
    assert out.stdout.strip() == str(expect)
    assert any("quat_mul" in p.name for p in expect.rglob("*.nbi")), "the kernel was not cached there"


def test_stored_source_hash_reads_back_and_rehashes_on_any_change(tmp_path, monkeypatch):
    import os

    src = tmp_path / "pkg"
    (src / "sub").mkdir(parents=True)
    (src / "a.py").write_text("x = 1\n")
    (src / "sub" / "b.py").write_text("y = 2\n")
    store = tmp_path / "hashes.json"
    h0 = _cache.stored_source_hash(src, store)
    assert h0 == _cache.source_hash(src) and store.is_file()
    real = _cache.source_hash
    monkeypatch.setattr(_cache, "source_hash", lambda root: (_ for _ in ()).throw(AssertionError("hashed")))
    assert _cache.stored_source_hash(src, store) == h0  # unchanged files: read back, not hashed
    monkeypatch.setattr(_cache, "source_hash", real)
    st = (src / "sub" / "b.py").stat()
    (src / "sub" / "b.py").write_text("y = 3\n")  # same size
    os.utime(src / "sub" / "b.py", ns=(st.st_atime_ns, st.st_mtime_ns + 1))
    h1 = _cache.stored_source_hash(src, store)
    assert h1 == _cache.source_hash(src) != h0
    (src / "c.py").write_text("")  # a new file
    assert _cache.stored_source_hash(src, store) == _cache.source_hash(src) not in (h0, h1)
    store.write_text("{damaged")
    assert _cache.stored_source_hash(src, store) == _cache.source_hash(src)  # a damaged store: hashed
