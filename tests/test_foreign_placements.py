"""The foreign-data benchmarks' placements (issue 18): the gap moved where asked, its drift
scored before and after the first fix back, pyins's cached runs found under their keys (the
default placement's key as before the placements). No filter runs: synthetic trajectories
with known errors against the shipped reference."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"


def _load(name):
    spec = importlib.util.spec_from_file_location(f"bench_{name}_pl", BENCH / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def fo():
    mod = _load("foreign")
    if not mod.DATA.exists():
        pytest.skip(f"{mod.DATA} absent")
    return mod


def _reference_traj(d, north_m):
    """The reference at its own times, moved north by north_m(t) metres."""
    from redins.core import earth

    t = d["ref_t"]
    rm, _ = earth.radii_array(d["ref_lat"])
    lat = d["ref_lat"] + north_m(t) / (rm + d["ref_h"])
    v = d["ref_vel"]
    return pd.DataFrame({"lat": np.degrees(lat), "lon": np.degrees(d["ref_lon"]), "alt": d["ref_h"],
                         "vn": v[:, 0], "ve": v[:, 1], "vd": v[:, 2], "roll": np.degrees(d["ref_roll"]),
                         "pitch": np.degrees(d["ref_pitch"]), "heading": np.degrees(d["ref_yaw"])}, index=t)


def test_gap_drift_is_scored_at_the_first_fix_back_and_before_it(fo):
    d = dict(np.load(fo.DATA))
    gap = (140.0, 200.0)
    # 10 m north until the gap's end, 1 m from the first fix back on
    traj = _reference_traj(d, lambda t: np.where(t < gap[1] - 1e-6, 10.0, 1.0))
    s = fo.score(traj, d, vel_cols=("vn", "ve", "vd"), gap=gap)
    assert s["gap_drift"] == pytest.approx(1.0, abs=1e-6)
    assert s["gap_drift_before_fix"] == pytest.approx(10.0, abs=1e-6)
    assert max(s["vel"]) < 1e-9 and max(s["att"]) < 1e-9
    # gap=True is the default gap, False none
    assert fo._gap(True) == fo.GAP and fo._gap(False) is None
    assert "gap_drift" not in fo.score(traj, d, vel_cols=("vn", "ve", "vd"), gap=False)


def test_the_gap_removes_exactly_its_fixes(fo):
    d = dict(np.load(fo.DATA))
    for a in fo.PLACEMENTS:
        g = (a, a + 60.0)
        k, keep = fo._gnss_rows(d, d["imu_t"], g)
        tg = d["gnss_t"]
        inside = (tg >= g[0]) & (tg < g[1])
        assert not keep[inside].any()
        assert keep[~inside & (tg > 0.0) & (tg <= d["imu_t"][-1] + 1e-6)].all()
        # the kept fixes' rows are the IMU epochs at their times
        assert np.allclose(d["imu_t"][k], tg[keep], atol=1e-6)
    # the placements leave GNSS before and ≥ 50 s after every gap
    assert min(fo.PLACEMENTS) > 60.0 and max(fo.PLACEMENTS) + 60.0 < d["gnss_t"][-1] - 50.0
    assert 200.0 in fo.PLACEMENTS


def test_pyins_cache_keys_keep_the_default_placement(fo, tmp_path, monkeypatch):
    """Scores stored under the pre-placement key (default gap) and a placement's key are
    returned without running pyins (run_pyins would raise)."""
    import hashlib
    from importlib.metadata import PackageNotFoundError, version

    try:
        ver = version("python-ins")
    except PackageNotFoundError:
        pytest.skip("python-ins not installed")
    h = hashlib.sha256(fo.DATA.read_bytes()).hexdigest()[:16]
    cache = tmp_path / "c.json"
    s = fo.PYINS_SAMPLES
    cache.write_text(json.dumps({f"imu2:gap:python-ins {ver}:{s}:{h}": {"score": {"gap_drift": 1.5}},
                                 f"imu2:gap@80-140:python-ins {ver}:{s}:{h}": {"score": {"gap_drift": 2.5}},
                                 # a run from before pyins was given the samples as increments
                                 f"imu2:full:python-ins {ver}:{h}": {"score": {"gap_drift": 9.9}}}))

    def no_run(*a, **k):
        raise AssertionError("pyins was run although its score is cached")

    monkeypatch.setattr(fo, "run_pyins", no_run)
    assert fo.pyins_scores({}, "imu2", True, cache)["score"]["gap_drift"] == 1.5
    assert fo.pyins_scores({}, "imu2", (200.0, 260.0), cache)["score"]["gap_drift"] == 1.5
    assert fo.pyins_scores({}, "imu2", (80.0, 140.0), cache)["score"]["gap_drift"] == 2.5
    with pytest.raises(AssertionError, match="was run"):  # the old key is not taken for the new runs
        fo.pyins_scores({}, "imu2", False, cache)


def test_pyins_gets_each_sample_as_the_integral_over_the_interval_that_ends_at_it(fo):
    """NaveGo's samples are interval means (docs/ekf.md): for a rate and a specific force
    linear in time, a + b·t, sample k is a + b·(t_k − dt_k/2). pyins's increments must then
    sum to the exact integral ∫₀^t (a + b·s) ds at every epoch, with uneven steps too;
    taking the samples as instantaneous (pyins's "rate") would be b·dt/2 per step off."""
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.005, 0.015, 400))
    dt = np.diff(np.concatenate(([0.0], t)))
    a, b = np.array([0.1, -0.2, 0.3]), np.array([0.05, 0.02, -0.04])
    mean = a + b * (t - dt / 2)[:, None]
    d = {"imu_t": t, "imu9_wb": mean.astype(np.float32).astype(float), "imu9_fb": 10.0 * mean}
    inc = fo.pyins_increments(d, "imu9")
    assert list(inc.columns) == ["gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z"]
    np.testing.assert_array_equal(inc.index.to_numpy(), np.concatenate(([0.0], t)))
    exact = a * t[:, None] + b * (t**2 / 2)[:, None]
    g = np.cumsum(inc[["gyro_x", "gyro_y", "gyro_z"]].to_numpy()[1:], axis=0)
    f = np.cumsum(inc[["accel_x", "accel_y", "accel_z"]].to_numpy()[1:], axis=0)
    np.testing.assert_allclose(g, exact, rtol=0, atol=1e-6)  # float32 samples: 1e-8 per step
    np.testing.assert_allclose(f, 10.0 * exact, rtol=0, atol=1e-12)
    # the "before" row pyins asks for is the first sample over the first interval
    np.testing.assert_array_equal(inc.iloc[0].to_numpy(), inc.iloc[1].to_numpy())


def test_the_car_outage_pattern_starts_where_asked():
    fd = _load("foreign_drive")
    t_end = 550.0
    d = {"gnss_t": np.array([0.0, t_end])}
    for a in fd.PLACEMENTS:
        gaps = fd.outages(d, a)
        assert gaps[0] == (a, a + fd.OUTAGE_LEN)
        assert all(math.isclose(b0 - a0, fd.OUTAGE_EVERY) for (a0, _), (b0, _) in zip(gaps, gaps[1:]))
        assert gaps[-1][1] <= t_end - fd.END_MARGIN < gaps[-1][0] + fd.OUTAGE_EVERY + fd.OUTAGE_LEN
    assert fd.outages(d) == fd.outages(d, fd.OUTAGE_START)
    assert {fd.OUTAGE_START, 120.0} <= set(fd.PLACEMENTS)


def test_a_realization_is_the_datas_own_gnss_errors_moved_along_the_fixes(fo, monkeypatch, tmp_path):
    """``realization(d, r, n)``: r = 0 is the data; else each fix is the reference at its
    time plus the error of the fix r·m/n places earlier (circularly), so the errors' set,
    and with it each axis's mean and spread, is the data's own, and a fix's error is
    another fix's; the IMU and the reference are untouched. The pyins cache keys differ
    per realization (and not for r = 0)."""
    d = dict(np.load(fo.DATA))
    assert fo.realization(d, 0, 8) is d
    n = 8
    d3 = fo.realization(d, 3, n)
    tg, tr = d["gnss_t"], d["ref_t"]
    m, shift = tg.size, int(round(3 * tg.size / n))
    for k, ref in (("gnss_lat", "ref_lat"), ("gnss_lon", "ref_lon"), ("gnss_h", "ref_h")):
        base = np.interp(tg, tr, d[ref])
        e0, e3 = d[k] - base, d3[k] - base
        np.testing.assert_allclose(np.sort(e3), np.sort(e0), rtol=0, atol=1e-9 * max(1.0, np.abs(e0).max()))
        np.testing.assert_allclose(e3[shift:], e0[:m - shift], rtol=0, atol=1e-9 * max(1.0, np.abs(e0).max()))
        assert not np.allclose(e3, e0)  # another draw, not the same
    v0 = d["gnss_vel"] - np.column_stack([np.interp(tg, tr, d["ref_vel"][:, j]) for j in range(3)])
    v3 = d3["gnss_vel"] - np.column_stack([np.interp(tg, tr, d["ref_vel"][:, j]) for j in range(3)])
    np.testing.assert_allclose(v3.std(axis=0), v0.std(axis=0), rtol=1e-12)
    np.testing.assert_allclose(v3[shift:], v0[:m - shift], atol=1e-12)
    for k in ("imu_t", "imu1_wb", "imu2_fb", "ref_lat", "ref_yaw", "gnss_t"):
        assert d3[k] is d[k]
    seen = []

    def fake(dd, key, gap):
        seen.append(dd)
        return pd.DataFrame(), 1.0

    fake.cpu_s = 1.0
    import importlib.metadata

    # the cache key names pyins's version; pyins itself (the bench extra) need not be installed
    monkeypatch.setattr(importlib.metadata, "version", lambda name: "0.0-test")
    monkeypatch.setattr(fo, "run_pyins", fake)
    monkeypatch.setattr(fo, "score", lambda *a, **k: {})
    cache = tmp_path / "c.json"
    fo.pyins_scores(d, "imu1", False, cache, (0, n))
    fo.pyins_scores(d3, "imu1", False, cache, (3, n))
    keys = sorted(json.loads(cache.read_text()))
    assert seen[0] is d and seen[1] is d3  # pyins ran on the realization, not on the data
    assert len(keys) == 2 and any(k.startswith("imu1:full~3/8:") for k in keys) and any(
        k.startswith("imu1:full:") for k in keys)
