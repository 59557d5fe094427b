"""What `redins nav` does faster must give the same numbers (issue 21).

- Block 1 runs the gyro and the accelerometer fault managers of a long block in two threads:
  on a flight with faults of both kinds, NaN readings and status flags, every output
  (fused vectors, fdi bits, exclusions, alarms, statistics, noise estimates, events and
  the managers' state) equals, bit for bit, the same blocks run in turn; the second kind
  really ran in another thread; an error of either kind reaches the caller.
- The unit sanity checks' row norms and finite-row masks equal numpy's own
  (``np.linalg.norm(axis=1)``, ``np.isfinite(...).all(axis=1)``) bit for bit, and the
  at-rest test decides as the per-axis standard deviation does.
"""

from __future__ import annotations

import dataclasses
import threading

import numpy as np
import pytest

from redins.geometry import axes as geo
from redins.nav import fdi, sanity
from redins.nav.fdi import FdiConfig

DT = 0.01
SIG = 1e-3


def _faulty_flight(m: int, n: int = 6):
    """m epochs of n gyros and n accelerometers on a cone: a random-walk rate, a bias step
    on gyro 5 at epoch 2500, an accelerometer ramp on sensor 2 from epoch 7000, a run of NaN
    on gyro 2, a status flag on gyro 1 (readings u, epoch means)."""
    h = geo.axes(f"cone:{n}")
    rng = np.random.default_rng(7)
    w = np.cumsum(rng.normal(0, 1e-3, (m, 3)), axis=0)
    f = np.array([0.0, 0.0, -9.81]) + np.cumsum(rng.normal(0, 1e-3, (m, 3)), axis=0)
    zg = w @ h.T + rng.normal(0, SIG, (m, n))
    za = f @ h.T + rng.normal(0, 10 * SIG, (m, n))
    zg[2500:, 4] += 0.02
    za[7000:, 1] += np.linspace(0.0, 2.0, m - 7000)
    zg[100:130, 1] = np.nan
    st = np.zeros((m, n), bool)
    st[3000:3050, 0] = True
    return h, zg, za, st


def _run(h, zg, za, st, block: int):
    b1 = fdi.Block1(h, h, SIG, 10 * SIG, DT, FdiConfig(), FdiConfig())
    outs = []
    for a in range(0, zg.shape[0], block):
        s = slice(a, a + block)
        outs.append(b1.process(zg[s], za[s], np.arange(a, a + zg[s].shape[0]) * DT, status_gyro=st[s]))
    return b1, outs


def _same(x, y) -> None:
    """Two dataclass values (FdiBlock, FdiEvent) equal field by field, arrays bit for bit."""
    for fld in dataclasses.fields(x):
        a, b = getattr(x, fld.name), getattr(y, fld.name)
        if isinstance(a, list):
            assert len(a) == len(b), fld.name
            for u, v in zip(a, b):
                _same(u, v)
        elif isinstance(a, (np.ndarray, float)):
            assert np.array_equal(a, b, equal_nan=True), fld.name
        else:
            assert a == b, fld.name


def test_block1_in_two_threads_equals_in_turn(monkeypatch):
    """A 2-block flight (each block ≥ PARALLEL_MIN_EPOCHS) with faults of both kinds: the
    threaded run and the run in turn agree bit for bit, and the accelerometer manager ran
    in the second thread."""
    m = 2 * max(fdi.PARALLEL_MIN_EPOCHS, 6000)
    h, zg, za, st = _faulty_flight(m)
    where: list[tuple[str, str]] = []
    proc = fdi.FaultManager.process

    def spy(self, *a, **k):
        where.append((self.kind, threading.current_thread().name))
        return proc(self, *a, **k)

    monkeypatch.setattr(fdi.FaultManager, "process", spy)
    b_par, o_par = _run(h, zg, za, st, m // 2)
    threads_par = list(where)
    where.clear()
    monkeypatch.setattr(fdi, "PARALLEL_MIN_EPOCHS", 10**12)
    b_seq, o_seq = _run(h, zg, za, st, m // 2)
    assert all(name == threading.main_thread().name for _, name in where)
    assert ("accel", "redins-block1") in threads_par and ("gyro", threading.main_thread().name) in threads_par
    for x, y in zip(o_par, o_seq):
        assert np.array_equal(x.w, y.w, equal_nan=True) and np.array_equal(x.f, y.f, equal_nan=True)
        assert np.array_equal(x.fdi, y.fdi)
        _same(x.gyro, y.gyro)
        _same(x.accel, y.accel)
    for fp, fs in ((b_par.fm_g, b_seq.fm_g), (b_par.fm_a, b_seq.fm_a)):
        assert np.array_equal(fp.latched, fs.latched)
        assert np.array_equal(fp.rbase, fs.rbase) and np.array_equal(fp.sum_r, fs.sum_r)
    # the flight exercises exclusions of both kinds (else the comparison proves little)
    assert b_par.fm_g.latched[4] and b_par.fm_a.latched[1]


def test_in_two_threads_raises_the_error_of_either():
    """The second call's exception reaches the caller after both calls have finished; the
    first call's takes precedence (as when the two run in turn)."""
    done = []

    def fn(tag, fail):
        done.append(tag)
        if fail:
            raise ValueError(tag)
        return tag

    assert fdi._in_two_threads(fn, ("a", False), ("b", False)) == ("a", "b")
    with pytest.raises(ValueError, match="b"):
        fdi._in_two_threads(fn, ("a", False), ("b", True))
    with pytest.raises(ValueError, match="a"):
        fdi._in_two_threads(fn, ("a", True), ("b", True))
    assert sorted(done) == ["a", "a", "a", "b", "b", "b"]


def test_sanity_row_norms_and_finite_rows_are_numpys():
    """Bit for bit numpy's norm over axis 1 and isfinite(...).all(axis=1), NaN and ±inf
    included, for 3 and 4 columns."""
    rng = np.random.default_rng(3)
    for k in (3, 4):
        x = rng.normal(0, 10, (5000, k)) * 10.0 ** rng.integers(-8, 8, (5000, 1))
        x[rng.integers(0, 5000, 50), rng.integers(0, k, 50)] = np.nan
        x[rng.integers(0, 5000, 20), rng.integers(0, k, 20)] = np.inf
        x[rng.integers(0, 5000, 20), rng.integers(0, k, 20)] = -np.inf
        assert np.array_equal(sanity._row_norms(x), np.linalg.norm(x, axis=1), equal_nan=True)
        assert np.array_equal(sanity._finite_rows(x), np.isfinite(x).all(axis=1))


@pytest.mark.parametrize("spread", [0.05, 0.099, 0.101, 0.2])
def test_sanity_at_rest_is_the_per_axis_std_rule(spread):
    """At rest ⇔ every axis' standard deviation (finite rows) below 0.1 m/s²: a block with
    a spread chosen on either side of the bound (one axis only), NaN rows mixed in."""
    rng = np.random.default_rng(int(spread * 1000))
    f = np.array([0.1, -0.2, -9.8]) + rng.normal(0, 0.01, (20000, 3))
    f[:, 1] = -0.2 + spread * rng.standard_normal(20000) / np.std(rng.standard_normal(20000))
    f[::97, 2] = np.nan
    ok = np.isfinite(f).all(axis=1)
    truth = bool(np.all(np.std(f[ok], axis=0) < 0.1))
    assert sanity._at_rest(f) == truth
    assert truth == (np.std(f[ok, 1]) < 0.1)


# ------------------------------------------------------------------ validators built on first use

_DEFERRED = ("redins.io.logio:InitialSection", "redins.nav.ekf.config:EKFConfig", "redins.nav.fusion:KalmanConfig",
             "redins.nav.preprocess:CalibrationFile", "redins.nav.preprocess:ModuleCalibration",
             "redins.sensors.presets:GyroSpec", "redins.sensors.presets:AccelSpec")
"""Models a plain `redins nav` run imports but never validates on its own."""


def test_nav_run_builds_no_validator_it_does_not_use(tmp_path):
    """A `redins nav` run (1 s log, FDI on, strapdown) in a fresh interpreter: the models
    above are still unbuilt at its end, while the sidecar and the chain configuration it
    validated are built; not vacuous — a deferred model builds as soon as it validates and
    refuses an unknown key as before."""
    import json
    import os
    import subprocess
    import sys

    from test_startup import SRC, _nav_code, _one_second_log

    log = _one_second_log(tmp_path)
    probe = ("import importlib, json\n"
             f"names = {list(_DEFERRED) + ['redins.io.logio:Sidecar', 'redins.nav.chain:ChainConfig']!r}\n"
             "done = {n: getattr(importlib.import_module(n.split(':')[0]), n.split(':')[1]).__pydantic_complete__ "
             "for n in names}\n"
             "from redins.nav.ekf.config import EKFConfig\n"
             "import pydantic\n"
             "try:\n    EKFConfig(no_such_key=1.0)\n    refused = False\n"
             "except pydantic.ValidationError:\n    refused = True\n"
             "print('BUILT ' + json.dumps([done, EKFConfig.__pydantic_complete__, refused]))\n")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")]))
    out = subprocess.run([sys.executable, "-c", _nav_code(log, tmp_path / "nav.parquet") + probe], env=env,
                         capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-2000:]
    done, ekf_after, refused = json.loads(
        [s for s in out.stdout.splitlines() if s.startswith("BUILT ")][-1].removeprefix("BUILT "))
    assert [n for n in _DEFERRED if done[n]] == []
    assert done["redins.io.logio:Sidecar"] and done["redins.nav.chain:ChainConfig"]
    assert ekf_after and refused
