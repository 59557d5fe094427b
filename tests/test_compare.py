"""Monte Carlo campaigns (`redins compare`, `redins report`): statistics against known
answers, the CLI end to end (files, HTML in headless Chromium), the white-noise ratio
√(4/3) of an isotropic 4-axis cone over the orthogonal triad, resume after an
interruption, and a Dask LocalCluster."""

from __future__ import annotations

import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from scipy import stats as st

from conftest import require

from redins.evaluation import stats
from redins.evaluation.campaign import (
    CampaignDir,
    OutageSpec,
    canonical_config,
    config_key,
    evaluation_times,
    load_campaign,
    run_campaign,
)
from redins.evaluation.report import PARAMETERS, aggregate, predicted_ratio, render, table_rows

REDINS = str(Path(sys.executable).parent / "redins")


def _binom_band(n: int, p: float, level: float = 0.999) -> tuple[int, int]:
    """Counts k of a binomial(n, p) inside its central ``level`` interval."""
    a = (1.0 - level) / 2.0
    return int(st.binom.ppf(a, n, p)), int(st.binom.ppf(1.0 - a, n, p))


# ======================================================================================
# statistics on synthetic samples with known answers
# ======================================================================================


def test_two_sigma_of_normal_is_1p96_sigma_within_its_sampling_interval():
    rng = np.random.default_rng(11)
    sigma = 2.5
    x = rng.normal(0.0, sigma, 40_000)
    q = stats.two_sigma(x)
    lo, hi = stats.quantile_ci(x)
    truth = stats.Z2S * sigma  # 1.95996 σ
    assert abs(stats.Z2S - 1.959964) < 1e-5
    print(f"2σ of N(0, {sigma}²), n = {x.size}: {q:.4f} in [{lo:.4f}, {hi:.4f}], truth {truth:.4f}")
    assert lo <= truth <= hi, (lo, truth, hi)
    assert lo <= q <= hi
    # the interval is informative: a few per cent wide, not everything
    assert (hi - lo) / truth < 0.05
    # and it excludes a wrong answer: 2σ exactly is 2 % off the truth
    assert not (lo <= 2.0 * sigma <= hi)


def test_quantile_interval_coverage_is_at_least_nominal():
    """The order-statistic interval covers the true 95th percentile of |e| at least 95 %
    of the time (it is conservative by construction), within a binomial bound."""
    rng = np.random.default_rng(3)
    n_exp, n = 600, 200
    truth = stats.Z2S
    hit = 0
    for _ in range(n_exp):
        lo, hi = stats.quantile_ci(rng.normal(0, 1, n))
        hit += lo <= truth <= hi
    k_lo, _ = _binom_band(n_exp, 0.95)
    print(f"order-statistic interval coverage {hit / n_exp:.3f} (≥ {k_lo / n_exp:.3f} required)")
    assert hit >= k_lo, hit / n_exp
    assert hit <= n_exp - 5  # not a vacuous interval (always covering)


def test_bootstrap_ratio_interval_covers_95_percent_within_binomial_bound():
    """Repeated synthetic experiments: 100 runs × 2 values per run of two normal errors
    with σ ratio 1.3 (so the true 2σ ratio is 1.3); the paired bootstrap interval must
    cover 1.3 in a fraction compatible with 95 % (99.9 % binomial band)."""
    rng = np.random.default_rng(7)
    n_exp, runs = 400, 100
    hit = 0
    widths = []
    for e in range(n_exp):
        common = rng.normal(0, 0.5, (runs, 2))  # shared part: correlates the pair, as a shared flight does
        a = 1.3 * (common + rng.normal(0, math.sqrt(1 - 0.25), (runs, 2)))
        b = common + rng.normal(0, math.sqrt(1 - 0.25), (runs, 2))
        r = stats.bootstrap_ratio(a, b, n_boot=800, seed=e)
        hit += r.contains(1.3)
        widths.append(r.hi - r.lo)
    k_lo, k_hi = _binom_band(n_exp, 0.95)
    print(f"bootstrap ratio coverage {hit / n_exp:.3f} (band {k_lo / n_exp:.3f}-{k_hi / n_exp:.3f})")
    assert k_lo <= hit <= k_hi, (hit / n_exp, k_lo / n_exp, k_hi / n_exp)
    assert 0.05 < np.median(widths) < 1.0


def test_pooled_histogram_quantile_and_its_bootstrap():
    rng = np.random.default_rng(5)
    runs = 60
    w = stats.bootstrap_weights(runs, 400, seed=1)
    assert np.all(w.sum(axis=1) == runs)
    data_a = [rng.normal(0, 3.0, 500) * rng.uniform(0.5, 1.5) for _ in range(runs)]
    data_b = [rng.normal(0, 2.0, 500) * rng.uniform(0.5, 1.5) for _ in range(runs)]
    hi = max(np.abs(np.concatenate(data_a)).max(), np.abs(np.concatenate(data_b)).max())
    edges = stats.PooledQuantile.log_edges(hi * 1e-6, hi, 600)
    pa, pb = stats.PooledQuantile(edges, w), stats.PooledQuantile(edges, w)
    for r in range(runs):
        pa.add(r, data_a[r])
        pb.add(r, data_b[r])
    exact = np.quantile(np.abs(np.concatenate(data_a)), 0.95)
    assert abs(pa.quantile() / exact - 1) < 0.01  # bins are 2.3 % wide; interpolation inside
    # the bootstrap interval of the ratio matches the direct paired bootstrap of the pooled values
    rat = stats.PooledQuantile.ratio(pa, pb)
    direct = stats.bootstrap_ratio(np.array(data_a), np.array(data_b), n_boot=400, seed=2)
    assert abs(rat.value - direct.value) < 0.02
    assert abs(rat.lo - direct.lo) < 0.06 and abs(rat.hi - direct.hi) < 0.06
    exact_b = np.quantile(np.abs(np.concatenate(data_b)), 0.95)
    assert rat.value == pytest.approx(exact / exact_b, rel=0.015)


def test_predicted_ratios_are_the_analytic_noise_factors():
    a = math.radians(28.7)
    # pyramid β = 45°: HᵀH = diag(2cos²α, 2cos²α, 4sin²α); orthogonal: I
    assert predicted_ratio("orthogonal", "pyramid", (0, 1)) == pytest.approx(math.sqrt(2) * math.cos(a), rel=1e-9)
    assert predicted_ratio("orthogonal", "pyramid", (2,)) == pytest.approx(2 * math.sin(a), rel=1e-9)
    assert predicted_ratio("orthogonal", "cone:4", (0, 1, 2)) == pytest.approx(math.sqrt(4 / 3), rel=1e-9)
    assert predicted_ratio("orthogonal", "cone:6", (2,)) == pytest.approx(math.sqrt(2), rel=1e-9)


def test_configurations_are_canonical_whatever_the_scenario_alpha():
    # the scenario's [geometry] alpha_deg = 28.7 must not leak into a cone spec
    assert canonical_config("cone:4") == "cone:4:alpha=35.2643896828"
    assert canonical_config("pyramid") == "pyramid:alpha=28.7,beta=45"
    assert canonical_config("pyramid:alpha=35.26") == "pyramid:alpha=35.26,beta=45"
    assert config_key("pyramid:alpha=35.26") == "pyramid_alpha35.26_beta45"
    with pytest.raises(Exception):
        canonical_config("tetrahedron")


def test_outage_pattern_and_evaluation_epochs():
    o = OutageSpec(every=1200.0, length=120.0, first=1200.0, last=600.0)
    w = o.resolve(18000.0)
    assert w[0] == (1200.0, 1320.0) and w[-1] == (17400.0, 18000.0)
    assert all(b - a == 120.0 for a, b in w[:-1]) and len(w) == 14 + 1
    assert all(b < 17400.0 for _, b in w[:-1])
    spec = load_campaign("paper-outage")
    et = evaluation_times(spec, 18000.0, 100.0)
    assert np.allclose(et, [b for _, b in w])
    with pytest.raises(Exception):
        OutageSpec(every=100.0, length=200.0)


def test_run_evaluator_equals_errors_of_every_epoch_picked_afterwards():
    """The per-run evaluator (stored epochs picked per block, errors computed once per run)
    gives exactly the errors of evaluate.nav_errors over every epoch of the flight picked at
    the series grid and the evaluation epochs afterwards; the barometric altitude is the
    last sample at or before each epoch (carried across blocks); maxima and fdi counts are
    those of the whole flight."""
    from redins.evaluation.campaign import METRICS, SERIES_COLUMNS, _Evaluator
    from redins.nav.chain import NavBlock
    from redins.evaluation.errors import nav_errors
    from redins.io.logio import nav_columns
    from redins.core.rotations import euler_to_quat_array, quat_mul_array
    from redins.sim.run import truth_columns
    from redins.sim.trajectory import TruthChunk

    rng = np.random.default_rng(5)
    rate, m = 100.0, 2500
    k = np.arange(1, m + 1)
    t = k / rate
    lat, lon = np.radians(45.0) + 1e-6 * np.sin(t), np.radians(7.0) + 1e-6 * t
    alt = 300.0 + 10.0 * np.sin(0.1 * t)
    vel = rng.normal(0, 20, (m, 3))
    eul = np.column_stack([0.1 * np.sin(t), 0.05 * np.cos(t), np.mod(t, 2 * np.pi) - np.pi])
    q = euler_to_quat_array(eul[:, 0], eul[:, 1], eul[:, 2])
    z3 = np.zeros((m, 3))
    tr = TruthChunk(t, lat, lon, alt, vel, q, eul, z3, z3, z3, z3, np.full(m, 30.0), z3)
    d = rng.normal(0, 0.01, (m, 3))
    qe = quat_mul_array(q, euler_to_quat_array(d[:, 0], d[:, 1], d[:, 2]))
    nav = np.column_stack([lat + rng.normal(0, 1e-6, m), lon + rng.normal(0, 1e-6, m), alt + rng.normal(0, 5, m),
                           vel + rng.normal(0, 0.5, (m, 3)), qe])
    baro = np.where(rng.random(m) < 0.5, alt + rng.normal(0, 3, m), np.nan)
    baro[:7] = np.nan
    fdi = np.where(rng.random(m) < 0.01, 1 << 2, 0).astype(np.int64)
    sig = {s: rng.random(m) for s in ("sigma_n", "sigma_e", "sigma_d", "sigma_roll", "sigma_pitch", "sigma_heading")}
    step, eval_k = 100, np.array([250, 1337, 2400, 2500, 9999])
    ev = _Evaluator(step, eval_k, 300.0, rate)
    for a in range(0, m, 700):
        s = slice(a, a + 700)
        ev.add(tr.slice(a, min(a + 700, m)), NavBlock(t[s], nav[s], {"alt_baro": baro[s], "fdi": fdi[s],
                                                                      **{c: v[s] for c, v in sig.items()}}))
    r = ev.result()
    e = nav_errors(nav_columns(t, nav), truth_columns(tr))
    last = np.full(m, np.nan)
    for i in range(m):
        last[i] = baro[i] if np.isfinite(baro[i]) else (last[i - 1] if i else np.nan)
    e["pos3d"] = np.sqrt(e["horizontal"] ** 2 + e["down"] ** 2)
    e["alt_baro"] = last - alt
    e["height"] = alt - 300.0
    e.update(sig)
    grid, at = k % step == 0, np.isin(k, eval_k)
    for c in SERIES_COLUMNS:
        assert np.array_equal(r["series"][c], e[c][grid], equal_nan=True), c
        assert np.array_equal(r["eval"][c], e[c][at], equal_nan=True), c
    assert r["eval"]["t"].tolist() == [2.5, 13.37, 24.0, 25.0]
    for c in METRICS:
        v = np.abs(e[c][grid])
        assert r["maxabs"][c] == v[np.isfinite(v)].max()
    assert r["fdi"]["epochs"] == m and r["fdi"]["epochs_flagged"] == int((fdi != 0).sum())
    assert r["fdi"]["bits_or"] == 4 and r["fdi"]["bit_counts"][2] == int((fdi != 0).sum())


def test_shipped_campaigns_validate_and_refuse_typos(tmp_path):
    from redins.evaluation.campaign import campaign_names
    from redins.core.errors import ConfigError

    names = campaign_names()
    for n in ("paper-gnss", "paper-outage", "paper-ahrs", "free-inertial"):
        assert n in names
        load_campaign(n)
    bad = tmp_path / "bad.toml"
    bad.write_text('scenario = "short"\naids = ["gnss"]\nfliter = "ekf"\n')
    with pytest.raises(ConfigError, match="fliter"):
        load_campaign(bad)


# ======================================================================================
# the CLI end to end, and the HTML in headless Chromium
# ======================================================================================


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        p = shutil.which(name)
        if p:
            return p
    return None  # system packages are installed by .ci/run only, never by a test


@pytest.fixture(scope="module")
def small_campaign(tmp_path_factory):
    out = tmp_path_factory.mktemp("cmp") / "c"
    p = subprocess.run([REDINS, "compare", "free-inertial", "--runs", "3", "--duration", "90",
                        "--configs", "orthogonal,pyramid,cone:5", "--out", str(out), "--jobs", "2"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    return out, p.stdout


def test_cli_compare_produces_every_file(small_campaign):
    out, stdout = small_campaign
    assert "Table 1" in stdout and "report:" in stdout and str(out / "index.html") in stdout
    for name in ("index.html", "table1.md", "campaign.json", "truth.parquet", "fig6_track.png", "fig7_latlon.png",
                 "fig8_heading.png", "roll_pitch.png", "ground_speed.png", "altitude.png", "geometry.png",
                 "fdi.png", "ratios.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    cd = CampaignDir(out)
    man = cd.manifest()
    assert [c["spec"] for c in man["configs"]] == ["orthogonal", "pyramid:alpha=28.7,beta=45", "cone:5:alpha=35.2643896828"]
    assert cd.completed_runs() == [0, 1, 2]
    ev, meta = cd.read_eval(0, "orthogonal")
    assert meta["seed"] == 1 and "fdi" in meta and meta["mode"] == "strapdown"
    s = cd.read_series(0, "orthogonal")
    assert np.allclose(np.diff(s["t"]), 1.0) and s["t"][-1] == pytest.approx(90.0)
    md = (out / "table1.md").read_text()
    for p in PARAMETERS:
        assert p.label in md
    # re-render without recomputing
    before = {p: p.stat().st_mtime_ns for p in (out / "runs").rglob("*.parquet")}
    r = subprocess.run([REDINS, "report", str(out)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "Table 1" in r.stdout
    assert {p: p.stat().st_mtime_ns for p in (out / "runs").rglob("*.parquet")} == before


def test_report_html_loads_in_headless_chromium(small_campaign, tmp_path):
    out, _ = small_campaign
    exe = _chromium()
    if exe is None:
        pytest.skip("Chromium is not installed: .ci/run installs it (apt-get, as root); the tests never "
                    "install system packages")
    cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
           "--disable-component-update", "--disable-sync", "--no-first-run", f"--user-data-dir={tmp_path / 'prof'}",
           "--enable-logging=stderr", "--v=0", "--virtual-time-budget=10000", "--dump-dom",
           (out / "index.html").resolve().as_uri()]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    dom = p.stdout
    # the page's own script ran after load: every embedded figure decoded, 7 table rows
    assert 'data-report="images-ok rows=7"' in dom, dom[:500]
    assert '<table id="table1">' in dom and "horizontal position" in dom
    errors = [ln for ln in p.stderr.splitlines() if "Uncaught" in ln or ("CONSOLE" in ln and "rror" in ln)]
    assert not errors, errors


# ======================================================================================
# white noise only: the isotropic cone's gain is √(4/3)
# ======================================================================================


WHITE_NOISE_PRESET = """
description = "white noise only: every other error zero, 16-bit converters"
[gyro]
range_dps = 300.0
arw_dpsh = 0.3
bias_instability_model = "none"
adc_bits = 16
[accel]
range_g = 10.0
vrw_ug_rthz = 150.0
bias_instability_model = "none"
adc_bits = 16
filter_cutoff_hz = 200.0
[thermal]
warmup_rise_k = 0.0
module_offset_k = 0.0
"""


@pytest.mark.slow  # statistical: Monte Carlo runs / seeds; make test runs it, make test-fast not
def test_white_noise_attitude_ratio_is_sqrt_4_over_3(tmp_path):
    """Free-inertial attitude over 3 minutes from the true initial state, sensors with
    white noise only: every error is linear in the noise, and the LS-fused noise of the
    isotropic cone (N = 4, α = 35.26°) has covariance 3/4 of the orthogonal triad's on every
    axis, so the 2σ of the roll, pitch and heading errors differ by √(4/3) = 1.155."""
    from redins.sensors.presets import load_sensor_preset

    preset = tmp_path / "white-noise.toml"
    preset.write_text(WHITE_NOISE_PRESET)
    g = load_sensor_preset(preset).params("gyro")
    ref = load_sensor_preset("paper").params("gyro")
    assert g.white_density == ref.white_density and g.bias_turn_on == 0 and g.scale_factor == 0
    assert g.misalignment == 0 and g.bias_tempco == 0 and g.rate_random_walk == 0
    spec = load_campaign("free-inertial", preset=str(preset), duration=180.0, series_dt=30.0)
    spec = load_campaign(spec, evaluate={"at": [60.0, 120.0, 180.0]})
    out = tmp_path / "wn"
    run_campaign(spec, out, configs=["orthogonal", "cone:4"], runs=400, jobs=2)
    agg = aggregate(out)
    k0, k1 = (c["key"] for c in agg.configs)
    assert k1 == "cone_4_alpha35.2643896828"
    att = ("roll", "pitch", "heading")
    a = np.concatenate([agg.evals[k0][m] for m in att], axis=1)
    b = np.concatenate([agg.evals[k1][m] for m in att], axis=1)
    r = stats.bootstrap_ratio(a, b, n_boot=2000, seed=1)
    print(f"white-noise attitude ratio orthogonal/cone:4 = {r.fmt(3)} (√(4/3) = {math.sqrt(4 / 3):.4f})")
    assert r.contains(math.sqrt(4.0 / 3.0)), r
    assert r.lo > 1.0, r  # and the campaign resolves the gain: not compatible with no gain
    # the report's own row and prediction say the same
    rows = {row["param"].key: row for row in table_rows(agg)}
    assert rows["heading"]["pred"][k1] == pytest.approx(math.sqrt(4 / 3))
    assert rows["rollpitch"]["ratio"][k1].contains(math.sqrt(4 / 3))


# ======================================================================================
# resume
# ======================================================================================


def _table_part(path: Path) -> str:
    md = path.read_text()
    return md.split("## Where the time went")[0]


def test_resume_gives_the_same_table_as_an_uninterrupted_campaign(tmp_path):
    spec = load_campaign("free-inertial", duration=60.0)
    full, part = tmp_path / "full", tmp_path / "part"
    run_campaign(spec, full, runs=6, jobs=1)
    render(full)
    r1 = run_campaign(spec, part, runs=3, jobs=1)
    assert sorted(r1.ran) == [0, 1, 2]
    with pytest.raises(Exception, match="resume"):
        run_campaign(spec, part, runs=6, jobs=1)  # refuses to overwrite without --resume
    r2 = run_campaign(spec, part, runs=6, jobs=2, resume=True)
    assert sorted(r2.ran) == [3, 4, 5] and sorted(r2.skipped) == [0, 1, 2]
    render(part)
    assert _table_part(full / "table1.md") == _table_part(part / "table1.md")
    # a different campaign in the same directory is refused, unless asked to replace it
    with pytest.raises(Exception, match="differs"):
        run_campaign(load_campaign(spec, duration=30.0), part, runs=6, resume=True)
    r3 = run_campaign(load_campaign(spec, duration=30.0), part, runs=2, jobs=1, overwrite=True)
    assert sorted(r3.ran) == [0, 1] and CampaignDir(part).completed_runs() == [0, 1]


def test_killed_campaign_resumes_to_the_same_table(tmp_path):
    args = ["free-inertial", "--runs", "16", "--duration", "240", "--configs", "orthogonal,pyramid"]
    ref = tmp_path / "ref"
    p = subprocess.run([REDINS, "compare", *args, "--out", str(ref), "--jobs", "2"], capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    out = tmp_path / "killed"
    proc = subprocess.Popen([REDINS, "compare", *args, "--out", str(out), "--jobs", "1"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    t0 = time.time()
    try:
        while time.time() - t0 < 120:
            if (out / "campaign.json").exists() and len(CampaignDir(out).completed_runs()) >= 2:
                break
            if proc.poll() is not None:
                break
            time.sleep(0.02)
        assert proc.poll() is None, "the campaign finished before it could be interrupted"
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    done = CampaignDir(out).completed_runs()
    assert 2 <= len(done) < 16
    p = subprocess.run([REDINS, "compare", *args, "--out", str(out), "--resume", "--jobs", "2"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert f"{16 - len(done)} runs computed, {len(done)} kept from before" in p.stdout
    assert _table_part(ref / "table1.md") == _table_part(out / "table1.md")


# ======================================================================================
# Dask
# ======================================================================================


def test_dask_local_cluster_gives_the_same_runs(tmp_path):
    distributed = require("dask.distributed")
    spec = load_campaign("free-inertial", duration=60.0)
    local = tmp_path / "local"
    run_campaign(spec, local, runs=4, jobs=1)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        res = run_campaign(spec, tmp_path / "dask", runs=4, scheduler=cluster.scheduler_address)
        assert sorted(res.ran) == [0, 1, 2, 3]
        res2 = run_campaign(spec, tmp_path / "dask2", runs=2, scheduler=client)
        assert sorted(res2.ran) == [0, 1]
    a, b = CampaignDir(local), CampaignDir(tmp_path / "dask")
    for r in range(4):
        for k in ("orthogonal", "pyramid_alpha28.7_beta45"):
            ea, _ = a.read_eval(r, k)
            eb, _ = b.read_eval(r, k)
            for m in ("north", "heading", "roll", "alt_baro"):
                assert np.array_equal(ea[m], eb[m]), (r, k, m)
