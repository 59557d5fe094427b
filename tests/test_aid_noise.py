"""Aid noise from what the user knows, then from the data; honest gating (issue 18).

Truths used here, none produced by the filter:

* the trajectory generator's analytic flight (``redins.sim.trajectory``) with the
  simulator's GNSS receiver set to white noise of KNOWN 1σ (5/5/10 m, 0.05 m/s) — the
  estimated noise is compared with those figures, and the chain given nothing with the
  chain given the true figures;
* the scalar Kalman formula P⁺ = P⁻R/(P⁻ + R) for the first fix of a fresh filter (the
  prior is the configured initial σ), which tells which R a fix was given;
* χ²(3) quantiles for the rejection fraction.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import chi2

from conftest import require

from redins.core import earth
from redins.nav.chain import ChainConfig, EpochBlock, InitialState, NavChain
from redins.nav.ekf import AIDS, EKFConfig
from redins.sim import aiding
from redins.sim.scenario import Airframe, Route, Scenario, Start, Waypoint, Wind
from redins.sim.trajectory import TrajectoryGenerator, TruthChunk

RATE = 100.0
DT = 1.0 / RATE
GATE3 = chi2.ppf(0.9999, 3)
TRUE_POS = (5.0, 5.0, 10.0)  # m, the receiver's white noise 1σ, NED
TRUE_VEL = 0.05  # m/s
CONVERGED_S = 120.0


def _scenario() -> Scenario:
    return Scenario(
        name="aid-noise", seed=5, start=Start(lat=47.975, lon=47.9, alt=800.0, heading_deg=20.0, speed=30.0),
        airframe=Airframe(max_turn_rate_dps=6.0, max_bank_deg=30.0, max_accel=0.6),
        route=Route(waypoints=[Waypoint(lat=48.0, lon=47.93, alt=900.0, speed=30.0),
                               Waypoint(lat=48.0, lon=47.87, alt=1000.0, speed=32.0),
                               Waypoint(lat=47.97, lon=47.87, alt=900.0, speed=30.0)], repeat=10),
        wind=Wind(speed=4.0, from_deg=270.0), duration=900.0)


@pytest.fixture(scope="module")
def truth():
    gen = TrajectoryGenerator(_scenario())
    return gen.initial_state(), TruthChunk.concatenate(list(gen.chunks(RATE, 300.0)))


def _ned_error(nav, lat, lon, alt):
    rm, rn = earth.radii_array(lat)
    return np.column_stack([(nav[:, 0] - lat) * (rm + alt), (nav[:, 1] - lon) * (rn + alt) * np.cos(lat),
                            -(nav[:, 2] - alt)])


def _inputs(s0, tr, seed):
    """Orthogonal 3 + 3 IMU with the paper preset's errors (= the filter's default model),
    GNSS 5 Hz with white noise TRUE_POS / TRUE_VEL, as generic-log columns."""
    cfg = EKFConfig()
    m = len(tr)
    rng = np.random.default_rng(seed)
    r_imu, r_aid, r_init = rng.spawn(3)
    qg, qa = cfg.bias_rw_psd()
    w = r_imu.standard_normal((m, 12))
    bg = np.asarray(cfg.gyro_bias_sigma0) * r_init.standard_normal(3) + np.cumsum(np.sqrt(qg * DT) * w[:, 6:9], axis=0)
    ba = np.asarray(cfg.accel_bias_sigma0) * r_init.standard_normal(3) + np.cumsum(np.sqrt(qa * DT) * w[:, 9:12], axis=0)
    gyro = tr.dtheta / DT + bg + np.asarray(cfg.gyro_arw) / math.sqrt(DT) * w[:, 0:3]
    accel = tr.dv / DT + ba + np.asarray(cfg.accel_vrw) / math.sqrt(DT) * w[:, 3:6]
    gcfg = aiding.GnssConfig(rate_hz=5.0, pos_sigma_m=(0.0, 0.0, 0.0), pos_tau_s=120.0, pos_white_m=TRUE_POS,
                             vel_sigma_mps=0.0, vel_white_mps=(TRUE_VEL,) * 3)
    tc = aiding.TruthChunk(t=tr.t, lat=tr.lat, lon=tr.lon, alt=tr.alt, vel_ned=tr.vel_ned, q=tr.q)
    aux = aiding.to_log_columns(tr.t, aiding.GnssReceiver(gcfg, r_aid).step(tc))
    aux = {k: np.asarray(v, float) for k, v in aux.items() if k.startswith("gnss_")}
    # initial state off by 3 m / 0.3 m/s / 1° (an alignment's quality)
    e = r_init.standard_normal(7)
    rm, rn = earth.radii(s0.lat)
    from redins.core import rotations as rot

    dq = rot.euler_to_quat(*(np.radians(1.0) * e[4:7]))
    init = InitialState(0.0, s0.lat + 3.0 * e[0] / rm, s0.lon + 3.0 * e[1] / (rn * math.cos(s0.lat)),
                        s0.alt + 3.0 * e[2], s0.vel_ned + 0.3 * e[3], np.asarray(rot.quat_mul(np.asarray(dq), np.asarray(s0.q))))
    return gyro, accel, aux, init


def _chain_run(s0, tr, seed, cfg: ChainConfig, extra_aux=None):
    gyro, accel, aux, init = _inputs(s0, tr, seed)
    aux.update(extra_aux or {})
    eye = np.eye(3)
    chain = NavChain(eye, eye, eye, init, cfg)
    m = len(tr)
    navs, stat = [], []
    for a in range(0, m, 6000):
        sl = slice(a, min(m, a + 6000))
        res = chain.process(EpochBlock(tr.t[sl], np.full(sl.stop - sl.start, DT), gyro[sl], accel[sl],
                                       {k: v[sl] for k, v in aux.items()}))
        navs.append(res.nav)
        stat.append(res.extra["aid_status"])
    nav = np.concatenate(navs)
    err = _ned_error(nav, tr.lat, tr.lon, tr.alt)
    return chain, err, np.concatenate(stat)


@pytest.mark.slow  # statistical: Monte Carlo runs / seeds; make test runs it, make test-fast not
def test_gnss_noise_estimated_from_the_data_matches_the_truth(truth):
    """GNSS with 5/5/10 m white noise, the chain told nothing: after convergence ≤ 5 % of
    the fixes rejected, the estimated noise within 15 % of the truth, and the position RMS
    within 1.2× of a chain given the true noise (pooled over 3 seeds). Control: the old
    fixed default (no estimation) rejects most fixes."""
    s0, tr = truth
    after = tr.t > CONVERGED_S
    given = ChainConfig(fdi=False, gnss_sigma_h_m=5.0, gnss_sigma_v_m=10.0, gnss_sigma_vel_mps=TRUE_VEL)
    nothing = ChainConfig(fdi=False)
    fixed = ChainConfig(fdi=False, adapt_noise=False)
    sq = {"given": 0.0, "nothing": 0.0}
    for seed in (1, 2, 3):
        for name, cfg in (("given", given), ("nothing", nothing)):
            chain, err, _ = _chain_run(s0, tr, seed, cfg)
            sq[name] = sq[name] + np.sum(err[after] ** 2, axis=0)
            if name == "nothing":
                rows = {r["aid"]: r for r in chain.aid_report()}
                assert rows["gnss_pos"]["source"] == "estimated from the innovations"
                sig = chain.ekf.noise_sigma()["gnss_pos"]
                print(f"\nseed {seed}: estimated GNSS σ {np.round(sig, 2)} m (truth {TRUE_POS}); "
                      f"velocity {np.round(chain.ekf.noise_sigma()['gnss_vel'], 3)} m/s (truth {TRUE_VEL})")
                np.testing.assert_allclose(sig, TRUE_POS, rtol=0.15)
                np.testing.assert_allclose(chain.ekf.noise_sigma()["gnss_vel"][:2], TRUE_VEL, rtol=0.25)
    n_after = after.sum() * 3
    rms = {k: np.sqrt(v / n_after) for k, v in sq.items()}
    print(f"position RMS N/E/D given the truth {np.round(rms['given'], 3)} m, given nothing "
          f"{np.round(rms['nothing'], 3)} m")
    assert np.all(rms["nothing"] <= 1.2 * rms["given"])
    # rejection fraction after convergence: the counts after the block ending at 120 s
    gyro, accel, aux, init = _inputs(s0, tr, 1)
    for cfg, bound in ((nothing, 0.05), (fixed, None)):
        chain = NavChain(np.eye(3), np.eye(3), np.eye(3), init, cfg)
        c0 = None
        for a in range(0, len(tr), 6000):
            sl = slice(a, min(len(tr), a + 6000))
            if c0 is None and tr.t[sl.start] >= CONVERGED_S:
                c0 = chain.ekf.counts["gnss_pos"]
            chain.process(EpochBlock(tr.t[sl], np.full(sl.stop - sl.start, DT), gyro[sl], accel[sl],
                                     {k: v[sl] for k, v in aux.items()}))
        u, r = chain.ekf.counts["gnss_pos"]
        frac = (r - c0[1]) / (u + r - sum(c0))
        print(f"adapt={cfg.adapt_noise}: {100 * frac:.2f} % of the fixes after {CONVERGED_S:.0f} s rejected")
        if bound is not None:
            assert frac <= bound
        else:
            assert frac > 0.5  # the fixed 0.5 m default cannot use 5 m fixes


def _first_fix_sigma_n(cfg: ChainConfig, aux_extra=None, p0=5.0):
    """σ_n after the first fix of a fresh chain at rest whose fix is at the true position:
    P⁺ = P⁻R/(P⁻+R) with P⁻ = the initial σ² (propagation over 1 µs)."""
    lat, lon, alt = math.radians(47.0), math.radians(8.0), 500.0
    init = InitialState(0.0, lat, lon, alt, np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))
    g = earth.gravity(lat, alt)
    aux = {"gnss_lat": np.array([47.0]), "gnss_lon": np.array([8.0]), "gnss_alt": np.array([alt]),
           "gnss_vn": np.zeros(1), "gnss_ve": np.zeros(1), "gnss_vd": np.zeros(1)}
    aux.update(aux_extra or {})
    chain = NavChain(np.eye(3), np.eye(3), np.eye(3), init, cfg)
    res = chain.process(EpochBlock(np.array([1e-6]), np.array([1e-6]), np.zeros((1, 3)),
                                   np.array([[0.0, 0.0, -g]]), aux))
    return float(res.extra["sigma_n"][0]), chain


def _posterior(r, p0=5.0):
    return math.sqrt(p0**2 * r**2 / (p0**2 + r**2))


def test_given_noise_and_per_fix_accuracy_are_used_exactly():
    """The R of a fix is the sidecar/option figure, or the fix's own gnss_hacc, exactly:
    checked by the posterior σ of the first fix against the scalar Kalman formula."""
    s, chain = _first_fix_sigma_n(ChainConfig(fdi=False, gnss_sigma_h_m=3.0, gnss_sigma_v_m=6.0,
                                              noise_source={"gnss_sigma_h_m": "sidecar [gnss] sigma_h_m"}))
    assert s == pytest.approx(_posterior(3.0), rel=1e-6)
    assert chain.noise_source["gnss_pos"] == "sidecar [gnss] sigma_h_m"
    s, chain = _first_fix_sigma_n(ChainConfig(fdi=False), {"gnss_hacc": np.array([1.7]),
                                                            "gnss_vacc": np.array([4.0])})
    assert s == pytest.approx(_posterior(1.7), rel=1e-6)
    assert chain.noise_source["gnss_pos"].startswith("per-fix gnss_hacc")
    # the per-fix value wins over a sidecar figure for that fix
    s, _ = _first_fix_sigma_n(ChainConfig(fdi=False, gnss_sigma_h_m=3.0), {"gnss_hacc": np.array([0.8])})
    assert s == pytest.approx(_posterior(0.8), rel=1e-6)
    # the estimated noise starts conservative: σ = 10 × the configured 0.5 m
    s, chain = _first_fix_sigma_n(ChainConfig(fdi=False))
    assert s < _posterior(5.0) * 1.01 and s > _posterior(0.5) * 2


def resting_gnss_csv(path, m, lat, alt):
    """A generic CSV log of a block at rest at (lat deg, 8° E, alt m): m + 1 rows at 100 Hz
    of zero rates and −g along z, a GNSS fix (the true position, zero velocity) every 20th
    row from row 1. Returns the path."""
    import pandas as pd

    g = earth.gravity(math.radians(lat), alt)
    t = np.arange(m + 1) * 0.01
    df = pd.DataFrame({"t": t, "gyro_1": 0.0, "gyro_2": 0.0, "gyro_3": 0.0, "accel_1": 0.0, "accel_2": 0.0,
                       "accel_3": -g})
    for c, v in (("gnss_lat", lat), ("gnss_lon", 8.0), ("gnss_alt", alt), ("gnss_vn", 0.0), ("gnss_ve", 0.0),
                 ("gnss_vd", 0.0)):
        col = np.full(m + 1, np.nan)
        col[1::20] = v
        df[c] = col
    df.to_csv(path, index=False)
    return path


def test_sidecar_noise_reaches_the_filter_through_redins_nav(tmp_path):
    """[gnss]/[baro] of a sidecar: the summary names them and the first fix uses them."""
    import pandas as pd
    import tomli_w

    from redins.cli.nav import run_nav, summary_lines

    lat, alt = 47.0, 500.0
    log = resting_gnss_csv(tmp_path / "s.csv", 200, lat, alt)
    (tmp_path / "s.toml").write_bytes(tomli_w.dumps({
        "initial": {"lat": lat, "lon": 8.0, "alt": alt},
        "gnss": {"sigma_h_m": 2.5, "sigma_v_m": 5.0, "sigma_vel_mps": 0.2}}).encode())
    rep: dict = {}
    run_nav(log, tmp_path / "o.csv", report=rep, nav_options={"fdi": False})
    out = pd.read_csv(tmp_path / "o.csv")
    # the first row is the first fix (t = 0.01 s after the initial epoch)
    assert out["sigma_n"].iloc[0] == pytest.approx(_posterior(2.5), rel=1e-4)
    rows = {r["aid"]: r for r in rep["aids"]}
    assert rows["gnss_pos"]["source"] == "sidecar [gnss] sigma_h_m" and rows["gnss_pos"]["sigma"] == "2.5/2.5/5 m"
    assert rows["gnss_vel"]["source"] == "sidecar [gnss] sigma_vel_mps"
    text = "\n".join(summary_lines(rep))
    assert "preset 'consumer' (the default" in text and "gnss_pos: 10 updates, 0 rejected" in text
    # an option overrides the sidecar and says so
    rep = {}
    run_nav(log, tmp_path / "o2.csv", report=rep, nav_options={"fdi": False, "gnss_sigma_h_m": 1.5})
    assert pd.read_csv(tmp_path / "o2.csv")["sigma_n"].iloc[0] == pytest.approx(_posterior(1.5), rel=1e-4)
    assert {r["aid"]: r for r in rep["aids"]}["gnss_pos"]["source"] == "option --gnss-sigma-h-m"


def test_a_run_of_rejects_widens_the_state_and_raises_the_status_bit(truth):
    """The fixes jump 80 m east at 300 s and stay there (a datum change): the run of
    rejects sets the status bit after reject_alarm_s, the position is re-examined
    (widened, counted) and follows the new fixes; nothing is forced in between."""
    s0, tr = truth
    gyro, accel, aux, init = _inputs(s0, tr, 7)
    k0 = int(300.0 * RATE)
    rn = earth.radii(tr.lat[0])[1]
    aux["gnss_lon"][k0:] += math.degrees(80.0 / (rn * math.cos(tr.lat[0])))
    cfg = ChainConfig(fdi=False, gnss_sigma_h_m=5.0, gnss_sigma_v_m=10.0, gnss_sigma_vel_mps=TRUE_VEL,
                      reject_alarm_s=1.0)
    chain = NavChain(np.eye(3), np.eye(3), np.eye(3), init, cfg)
    sl = slice(0, k0 + int(60 * RATE))
    res = chain.process(EpochBlock(tr.t[sl], np.full(sl.stop, DT), gyro[sl], accel[sl],
                                   {k: v[sl] for k, v in aux.items()}))
    bit = 1 << AIDS.index("gnss_pos")
    st = res.extra["aid_status"] & bit
    assert not st[:k0].any()
    on = np.flatnonzero(st)
    print(f"\nstatus bit on {tr.t[on[0]] - 300:.2f}-{tr.t[on[-1]] - 300:.2f} s after the jump; "
          f"widenings {chain.ekf.resets['gnss_pos']}, counts {chain.ekf.counts['gnss_pos']}")
    assert on.size and 1.0 <= tr.t[on[0]] - 300.0 <= 2.5
    assert chain.ekf.resets["gnss_pos"] >= 1
    assert not st[-int(10 * RATE):].any()  # the bit cleared once the fixes are used again
    e = _ned_error(res.nav, tr.lat[sl], tr.lon[sl], tr.alt[sl])
    assert abs(np.mean(e[-int(10 * RATE):, 1]) - 80.0) < 3 * 5.0  # follows the new fixes


def test_mapped_csv_through_redins_nav_equals_the_generic_log(tmp_path):
    """The same data as a generic log and as a CSV of another layout (ms time stamps, deg/s,
    g, FLU axes, a mapping TOML next to it): `redins nav` gives the same navigation."""
    import pandas as pd
    import tomli_w

    from redins.cli.nav import run_nav

    rng = np.random.default_rng(4)
    lat, lon, alt = 47.0, 8.0, 500.0
    g = earth.gravity(math.radians(lat), alt)
    m = 3000
    t = np.arange(m + 1) * 0.01 - 0.01  # row 0: the initial epoch (its readings unused)
    w = 0.002 * rng.standard_normal((m + 1, 3)) + [0.0, 0.0, 0.05]  # rad/s, FRD: a slow turn
    f = 0.02 * rng.standard_normal((m + 1, 3)) + [0.0, 0.0, -g]
    gen = {"t": t, **{f"gyro_{k + 1}": w[:, k] for k in range(3)}, **{f"accel_{k + 1}": f[:, k] for k in range(3)}}
    fix = np.zeros(m + 1, bool)
    fix[20::20] = True
    for c, v, s in (("gnss_lat", lat, 2e-5), ("gnss_lon", lon, 2e-5), ("gnss_alt", alt, 1.0),
                    ("gnss_vn", 0.0, 0.05), ("gnss_ve", 0.0, 0.05), ("gnss_vd", 0.0, 0.05)):
        col = np.full(m + 1, np.nan)
        col[fix] = v + s * rng.standard_normal(fix.sum())
        gen[c] = col
    ini = {"lat": lat, "lon": lon, "alt": alt, "vn": 0.0, "ve": 0.0, "vd": 0.0, "roll": 0.0, "pitch": 0.0,
           "heading": 10.0}
    a = tmp_path / "gen.csv"
    pd.DataFrame(gen).to_csv(a, index=False, float_format="%.17g")
    (tmp_path / "gen.toml").write_bytes(tomli_w.dumps({"initial": ini}).encode())
    flu = np.array([1.0, -1.0, -1.0])
    other = {"time_ms": np.round((t[1:] + 0.01) * 1000.0, 6)}
    for j, ax in enumerate("xyz"):
        other[f"w{ax}"] = np.degrees(w[1:, j] * flu[j])
        other[f"a{ax}"] = f[1:, j] * flu[j] / 9.80665
    for c in ("gnss_lat", "gnss_lon", "gnss_alt", "gnss_vn", "gnss_ve", "gnss_vd"):
        other["p_" + c] = gen[c][1:]
    b = tmp_path / "other.csv"
    pd.DataFrame(other).to_csv(b, index=False, float_format="%.17g")
    mapping = {"time": {"column": "time_ms", "unit": "ms", "samples": "interval"},
               "imu": [{"gyro": ["wx", "wy", "wz"], "gyro_unit": "deg/s", "accel": ["ax", "ay", "az"],
                        "accel_unit": "g", "frame": "FLU"}],
               "aux": {c: {"column": "p_" + c} for c in ("gnss_lat", "gnss_lon", "gnss_alt", "gnss_vn",
                                                         "gnss_ve", "gnss_vd")}}
    (tmp_path / "other.mapping.toml").write_bytes(tomli_w.dumps(mapping).encode())
    (tmp_path / "other.toml").write_bytes(tomli_w.dumps({"initial": ini}).encode())
    ra, rb = {}, {}
    run_nav(a, tmp_path / "a.csv", report=ra)
    run_nav(b, tmp_path / "b.csv", report=rb)
    na, nb = pd.read_csv(tmp_path / "a.csv"), pd.read_csv(tmp_path / "b.csv")
    assert len(na) == len(nb) == m
    np.testing.assert_allclose(nb["t"], na["t"], atol=1e-9)
    for c, tol in (("lat", 1e-9), ("lon", 1e-9), ("alt", 1e-5), ("vn", 1e-6), ("roll", 1e-6), ("pitch", 1e-6),
                   ("heading", 1e-6), ("sigma_n", 1e-6)):
        np.testing.assert_allclose(nb[c], na[c], atol=tol, err_msg=c)
    assert ra["preset"] == rb["preset"] == "consumer"
    assert [r["updates"] for r in ra["aids"]] == [r["updates"] for r in rb["aids"]]


DATA = __import__("pathlib").Path(__file__).resolve().parents[1].parent / "shared" / "data"


def _need(name):
    p = DATA / name
    if not p.exists():
        pytest.skip(f"sample log {p} absent (../shared/data)")
    return p


def test_readers_fill_the_receivers_accuracy_columns():
    """PX4 eph/epv/s_variance_m_s and ArduPilot GPA HAcc/VAcc/SAcc reach gnss_hacc/vacc/sacc:
    the set of values equals the raw messages' (read here with pyulog / pymavlink)."""
    from redins.nav.reallog import read_any

    p = _need("px4-vtol-static.ulg")
    ULog = require("pyulog").ULog

    u = ULog(str(p), ["vehicle_gps_position"])
    d = u.get_dataset("vehicle_gps_position").data
    ok = d["fix_type"] >= 3
    r = read_any(p)
    for col, f in (("gnss_hacc", "eph"), ("gnss_vacc", "epv"), ("gnss_sacc", "s_variance_m_s")):
        got = r.aux[col][np.isfinite(r.aux[col])]
        raw = d[f][ok].astype(float)
        assert got.size and set(np.round(got, 4)) <= set(np.round(raw, 4))
    p = _need("arduplane-test.bin")
    DFReader = require("pymavlink.DFReader")

    f = DFReader.DFReader_binary(str(p), zero_time_base=False)
    raw = []
    while (m := f.recv_match(type="GPA")) is not None:
        raw.append((m.HAcc, m.VAcc, m.SAcc))
    raw = np.array(raw, float)
    r = read_any(p)
    for j, col in enumerate(("gnss_hacc", "gnss_vacc", "gnss_sacc")):
        got = r.aux[col][np.isfinite(r.aux[col])]
        assert got.size and set(np.round(got, 4)) <= set(np.round(raw[:, j], 4))


def test_mapped_log_summary_counts_fixes_and_compare_ref_speaks_generically(tmp_path):
    """A 100 Hz CSV with 5 Hz fixes: the summary counts the fixes at their rate (it used to
    count every row); compare-ref on it without a [reference] says so in generic words."""
    import pandas as pd
    import tomli_w

    from redins.cli.realdata import run_compare
    from redins.core.errors import LogFormatError
    from redins.nav.reallog import read_any

    n = 1000
    t = np.arange(n) * 0.01
    df = pd.DataFrame({"t": t, "gx": 0.0, "gy": 0.0, "gz": 0.0, "ax": 0.0, "ay": 0.0, "az": -9.81})
    lat = np.full(n, np.nan)
    lat[::20] = 47.0
    df["lat"], df["lon"], df["alt"] = lat, lat / 47.0 * 8.0, lat / 47.0 * 500.0
    log = tmp_path / "m.csv"
    df.to_csv(log, index=False)
    (tmp_path / "m.mapping.toml").write_bytes(tomli_w.dumps({
        "time": {"column": "t", "unit": "s"},
        "imu": [{"gyro": ["gx", "gy", "gz"], "accel": ["ax", "ay", "az"]}],
        "aux": {"gnss_lat": {"column": "lat"}, "gnss_lon": {"column": "lon"}, "gnss_alt": {"column": "alt"}}}).encode())
    line = next(l for l in read_any(log).summary().splitlines() if "gnss_lat" in l)
    assert "50 samples, 5.00 Hz" in line, line
    with pytest.raises(LogFormatError) as exc:
        run_compare(log, tmp_path / "cmp")
    msg = str(exc.value)
    assert "no reference solution" in msg and "[reference] table" in msg and "vehicle_attitude / ATT" not in msg


def _euler_err_deg(nav_df, q_true):
    from redins.core import rotations as rot

    e_est = rot.quat_to_euler_array(np.ascontiguousarray(nav_df[["qw", "qx", "qy", "qz"]].to_numpy()))
    e_tru = rot.quat_to_euler_array(np.ascontiguousarray(q_true))
    d = np.degrees(e_est - e_tru)
    d[:, 2] = (d[:, 2] + 180.0) % 360.0 - 180.0
    return d


def test_a_moving_start_aligns_from_gnss_within_60_s(truth, tmp_path):
    """The log starts in flight at 30 m/s, 40 s into the flight (no rest, no attitude given,
    --align), a turn 25-30 s later: the in-motion alignment from GNSS velocity and the
    filter bring roll/pitch within 1° and heading within 3° of the truth by 60 s (every
    epoch 60-180 s after the start). Before the turn the heading (track + crab of the 4 m/s
    wind) is not observable: its error must stay inside the 3σ the filter states."""
    import pandas as pd
    import tomli_w

    from redins.cli.nav import run_nav

    s0, tr = truth
    k0, n = int(40 * RATE), int(180 * RATE)
    gyro, accel, aux, _ = _inputs(s0, tr, 11)
    # a u-blox-class receiver for this test: 0.5 m, 0.05 m/s white
    rng = np.random.default_rng(12)
    fix = np.isfinite(aux["gnss_lat"])
    rm, rn = earth.radii(s0.lat)
    aux["gnss_lat"] = np.where(fix, np.degrees(tr.lat) + np.degrees(0.5 * rng.standard_normal(fix.size) / rm), np.nan)
    aux["gnss_lon"] = np.where(fix, np.degrees(tr.lon) + np.degrees(0.5 * rng.standard_normal(fix.size)
                                                                    / (rn * math.cos(s0.lat))), np.nan)
    aux["gnss_alt"] = np.where(fix, tr.alt + 1.0 * rng.standard_normal(fix.size), np.nan)
    for j, c in enumerate(("gnss_vn", "gnss_ve", "gnss_vd")):
        aux[c] = np.where(fix, tr.vel_ned[:, j] + 0.05 * rng.standard_normal(fix.size), np.nan)
    rows = slice(k0, k0 + n)
    cols = {"t": np.concatenate(([tr.t[k0 - 1]], tr.t[rows]))}
    for k in range(3):
        cols[f"gyro_{k + 1}"] = np.concatenate(([np.nan], gyro[rows, k]))
        cols[f"accel_{k + 1}"] = np.concatenate(([np.nan], accel[rows, k]))
    for c, v in aux.items():
        cols[c] = np.concatenate(([np.nan], v[rows]))
    log = tmp_path / "moving.parquet"
    pd.DataFrame(cols).to_parquet(log)
    k = k0 - 1  # the initial epoch: position given roughly (the first fix sets it within metres)
    (tmp_path / "moving.toml").write_bytes(tomli_w.dumps({
        "initial": {"lat": math.degrees(tr.lat[k]), "lon": math.degrees(tr.lon[k]), "alt": float(tr.alt[k]),
                    "align": True},
        "nav": {"preset": "paper"}, "gnss": {"sigma_h_m": 0.5, "sigma_v_m": 1.0, "sigma_vel_mps": 0.05}}).encode())
    rep: dict = {}
    run_nav(log, tmp_path / "nav.parquet", report=rep, nav_options={"fdi": False})
    assert rep["start"].startswith("in-motion alignment from GNSS velocity"), rep["start"]
    nav = pd.read_parquet(tmp_path / "nav.parquet")
    err = _euler_err_deg(nav, tr.q[rows])
    worst = np.abs(err[int(60 * RATE):]).max(axis=0)
    before = slice(0, int(20 * RATE))
    z = np.abs(err[before, 2]) / nav["sigma_heading"].to_numpy()[before]
    print(f"\n{rep['start']}\ninitial error roll/pitch/heading {np.round(err[0], 2)}°; heading error before "
          f"the turn ≤ {z.max():.2f}σ; worst over 60-180 s {np.round(worst, 3)}°")
    assert worst[0] < 1.0 and worst[1] < 1.0 and worst[2] < 3.0
    assert z.max() < 3.0


def test_align_refuses_a_moving_start_without_gnss(truth, tmp_path):
    """--align on a log that starts manoeuvring and has nothing to align in motion with:
    refused, naming why (not a silent 14° pitch). (A steady straight flight looks like rest
    to the IMU alone; GNSS velocity tells them apart.)"""
    import pandas as pd
    import tomli_w

    from redins.cli.nav import run_nav
    from redins.core.errors import ConfigError

    s0, tr = truth
    gyro, accel, _, _ = _inputs(s0, tr, 13)
    rows = slice(int(65 * RATE), int(85 * RATE))  # in the first turn
    cols = {"t": np.concatenate(([tr.t[rows.start - 1]], tr.t[rows]))}
    for k in range(3):
        cols[f"gyro_{k + 1}"] = np.concatenate(([np.nan], gyro[rows, k]))
        cols[f"accel_{k + 1}"] = np.concatenate(([np.nan], accel[rows, k]))
    log = tmp_path / "m.csv"
    pd.DataFrame(cols).to_csv(log, index=False)
    (tmp_path / "m.toml").write_bytes(tomli_w.dumps({"initial": {"lat": 47.975, "lon": 47.9, "alt": 800.0,
                                                                 "align": True}}).encode())
    with pytest.raises(ConfigError, match="does not start at rest .* no GNSS velocity"):
        run_nav(log, tmp_path / "o.csv")


def test_parked_start_with_a_large_gyro_bias_is_rest_and_unknown_heading_is_honest(tmp_path):
    """A parked block whose gyros read 0.021 rad/s of bias (above the old fixed 0.02 rad/s
    threshold) is at rest by its own statistics; with no magnetometer and no heading the
    heading σ is large (90°), not a confident default."""
    import pandas as pd
    import tomli_w

    from redins.nav.align import rest_epochs
    from redins.cli.nav import run_nav

    rng = np.random.default_rng(2)
    g = earth.gravity(math.radians(47.0), 500.0)
    m = 2000
    w = 0.002 * rng.standard_normal((m, 3)) + [0.021, -0.02, 0.021]
    f = 0.02 * rng.standard_normal((m, 3)) + [0.0, 0.0, -g]
    rep = rest_epochs(w, f, 0.01, g=g)
    assert rep.n * 0.01 >= 9.5, rep
    f2 = f.copy()
    f2[600:] += 0.5 * np.sin(np.arange(m - 600) * 0.3)[:, None]  # the vehicle starts moving at 6 s
    rep2 = rest_epochs(w, f2, 0.01, g=g)
    assert 5.0 <= rep2.n * 0.01 <= 6.0 and "spread" in rep2.reason
    cols = {"t": np.arange(m + 1) * 0.01}
    for k in range(3):
        cols[f"gyro_{k + 1}"] = np.concatenate(([np.nan], w[:, k]))
        cols[f"accel_{k + 1}"] = np.concatenate(([np.nan], f[:, k]))
    log = tmp_path / "p.csv"
    pd.DataFrame(cols).to_csv(log, index=False)
    (tmp_path / "p.toml").write_bytes(tomli_w.dumps({"initial": {"lat": 47.0, "lon": 8.0, "alt": 500.0,
                                                                 "align": True}}).encode())
    out: dict = {}
    run_nav(log, tmp_path / "o.csv", report=out, nav_options={"filter": "ekf"})
    nav = pd.read_csv(tmp_path / "o.csv")
    assert out["start"].startswith("static alignment") and "heading unobservable" in out["start"]
    assert nav["sigma_heading"].iloc[0] > 80.0
    # the IMU figures of the static start: the injected bias less the Earth rate seen by the
    # levelled block (heading unknown: its horizontal part is inside the stated σ), the
    # white noise per epoch 0.002 rad/s, 0.02 m/s² → ×√dt
    from redins.cli.nav import summary_lines

    imu = out["imu"]
    w_ie = earth.OMEGA_E * np.array([math.cos(math.radians(47.0)), 0.0, -math.sin(math.radians(47.0))])
    z = (np.array(imu["gyro_bias"]) - ([0.021, -0.02, 0.021] - w_ie * [0.0, 0.0, 1.0])) / np.array(imu["gyro_bias_sigma"])
    assert np.all(np.abs(z) < 3.0), z
    np.testing.assert_allclose(imu["gyro_arw"], 0.002 * math.sqrt(0.01), rtol=0.25)
    np.testing.assert_allclose(imu["accel_vrw"], 0.02 * math.sqrt(0.01), rtol=0.25)
    assert any("IMU over the static start" in ln for ln in summary_lines(out))
    # the noise floor measured over the first block (white noise: the MAD of the epoch
    # differences / √2) is the injected one, and the summary prints it in °/√h and µg/√Hz
    fl = out["imu_noise"]
    np.testing.assert_allclose(fl["gyro_arw_data"], 0.002 * math.sqrt(0.01), rtol=0.15)
    np.testing.assert_allclose(fl["accel_vrw_data"], 0.02 * math.sqrt(0.01), rtol=0.15)
    line = next(ln for ln in summary_lines(out) if "IMU noise floor of the data" in ln)
    arw = [float(v) for v in line.split("ARW ")[1].split(" ")[0].split("/")]
    np.testing.assert_allclose(arw, math.degrees(0.002 * math.sqrt(0.01)) * 60.0, rtol=0.15)
