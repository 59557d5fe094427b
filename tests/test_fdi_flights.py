"""Fault management on whole simulated flights through `redins nav`'s own path (issue:
fault management that never breaks a healthy flight).

The sensor logs come from the simulator's ADC path (the paper's modules: anti-alias filter,
12-bit ADC, 10 samples averaged per 100 Hz epoch): epoch values on a lattice of LSB/10,
exact repeats and exact zeros at rest. The truths are independent of the chain: the
simulator's truth trajectory, the χ² false-alarm probability per epoch, and the axes
that remain.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.stats import poisson

from redins.nav import chain as chain_mod
from redins.nav.fdi import FDI_UNISOLATED_GYRO
from redins.cli.nav import run_nav
from redins.sim.run import Simulator, write_simulation


ALIGN_S = 60.0  # s: the filter's levelling at the parked start, left out of the 1° check


def _simulate(tmp: Path, seed: int, seconds: float, faults=None, fast: bool = False) -> Path:
    sim = Simulator("paper", seed=seed, fast=fast, faults=faults, threads=False)
    write_simulation(sim, tmp, write_adc=False, until=seconds)
    return tmp / "sensors.parquet"


def _nav(log: Path, out: Path, **opts):
    """run_nav with its defaults; returns (nav table, the chain)."""
    made = []
    orig = chain_mod.NavChain.__init__

    def init(self, *a, **k):
        orig(self, *a, **k)
        made.append(self)

    chain_mod.NavChain.__init__ = init
    try:
        run_nav(log, out, nav_options=opts or None)
    finally:
        chain_mod.NavChain.__init__ = orig
    return pd.read_parquet(out), made[0]


def _att_errors(nav: pd.DataFrame, truth: pd.DataFrame) -> dict[str, np.ndarray]:
    """Attitude errors (deg) against the truth interpolated to the output epochs (the
    truth is written at 10 Hz: a step-wise look-up would add up to 0.1 s of motion)."""
    out = {}
    for c in ("roll", "pitch", "heading"):
        tr = np.degrees(np.unwrap(np.radians(truth[c].to_numpy())))
        ref = np.interp(nav["t"].to_numpy(), truth["t"].to_numpy(), tr)
        out[c] = (nav[c].to_numpy() - ref + 180.0) % 360.0 - 180.0
    return out


@pytest.mark.slow
def test_fault_free_adc_flights_keep_every_sensor(tmp_path):
    """20 seeds of the `paper` flight, 30 min each on the ADC path (parked, take-off,
    climb, turns, cruise), `redins nav` with its defaults: no sensor is excluded and roll
    and pitch stay within 1° of the truth once the filter has levelled (after the first
    ALIGN_S = 60 s of the 300 s parked start: the accelerometers' turn-on biases tilt the
    starting attitude by up to ≈ 1° until the filter separates them — 1.06° at 13.6 s on
    seed 16, 0.99° with the aids' noise not estimated). Seeds 1-3 lost three gyros each before the
    reading-only checks took the lattice into account (gyro 4 of seed 1 read exactly 0
    for 5 epochs at rest, 105 s in). The χ² alarms over all flights are compared with
    the configured pfa per epoch: at most the Poisson 99.9 % point of twice the expected
    count (the expectation is printed; it is below one alarm)."""
    epochs = alarms = 0
    pfa = None
    for seed in range(1, 21):
        d = tmp_path / f"s{seed}"
        log = _simulate(d, seed, 1800.0)
        nav, ch = _nav(log, d / "nav.parquet")
        assert ch.events == [], f"seed {seed}: healthy sensors excluded: {ch.events}"
        assert (nav["fdi"].to_numpy() == 0).all(), f"seed {seed}: fdi bits set on a healthy flight"
        err = _att_errors(nav, pd.read_parquet(d / "truth.parquet"))
        after = nav["t"].to_numpy() > ALIGN_S
        worst = max(np.abs(err["roll"][after]).max(), np.abs(err["pitch"][after]).max())
        worst_all = max(worst, np.abs(err["roll"]).max(), np.abs(err["pitch"]).max())
        print(f"seed {seed}: roll/pitch error ≤ {worst:.2f}° after {ALIGN_S:.0f} s, ≤ {worst_all:.2f}° overall")
        assert worst < 1.0, f"seed {seed}: roll/pitch error {worst:.2f}°"
        for fm in (ch.block1.fm_g, ch.block1.fm_a):
            pfa = fm.cfg.pfa
        epochs += 2 * len(nav)
        alarms += ch.chi2_alarms
    expected = pfa * epochs
    bound = poisson.isf(1e-3, 2 * expected)
    print(f"fault-free χ² alarms: {alarms} in {epochs} manager-epochs, expected {expected:.3f} "
          f"(pfa {pfa:g}); bound {bound:.0f}")
    assert alarms <= bound


def test_the_lattice_sets_the_dead_and_stuck_runs():
    """The reading-only checks take the run a healthy quantised sensor does not reach:
    p^K·3600/dt ≤ signal_fa_per_hour, p = 1.2·q/(√(2π)σ) (exact zero) and that /√2
    (exact repeat). The paper gyro (σ 0.903 mrad/s, q = 2.557e-4 rad/s at 100 Hz): p =
    0.136 → 10 epochs for the dead check (5 configured were reached at rest: seed 1's
    gyro 4 read 0 in 13 % of its parked epochs)."""
    from redins.nav.fdi import FaultManager, FdiConfig, K_NEVER, signal_run_epochs
    from redins.geometry import axes as geo

    H = geo.axes("pyramid")
    sig, q, dt = 0.90333e-3, 2.5566e-4, 0.01
    fm = FaultManager(H, "gyro", sig, dt, FdiConfig(), resolution=q)
    p0 = 1.2 * q / (math.sqrt(2 * math.pi) * sig)
    budget = 1e-3 * dt / 3600.0
    k_dead = math.ceil(math.log(budget) / math.log(p0))
    k_stuck = math.ceil(math.log(budget) / math.log(p0 / math.sqrt(2)))
    assert (fm.k_dead == k_dead).all() and (fm.k_stuck == max(k_stuck, 8)).all()
    assert fm.figures()["false_dead_per_hour"] <= 4 * 1e-3  # four sensors, each ≤ the budget
    # without a lattice the configured runs; p = 0.99 needs 1966 epochs > 10 s: off
    assert (FaultManager(H, "gyro", sig, dt, FdiConfig()).k_dead == 5).all()
    assert (signal_run_epochs(5, np.array([0.99]), 1e-3, dt, 10.0) == K_NEVER).all()


@pytest.mark.slow
def test_floor_two_then_three_gyros_fail(tmp_path):
    """Pyramid, fast path, GNSS: gyro 1 dead at 400 s, then gyro 3 stuck at 500 s and gyro
    4 dead at 600 s. The first is excluded; the others cannot be without leaving fewer than
    three independent axes, so the chain keeps using them, sets the unisolated-fault bit
    (fdi bit 32) from the second fault on, and its 3σ attitude covers the attitude error in
    ≥ 99 % of the epochs after it."""
    faults = [dict(kind="gyro", index=1, type="dead", t_start=400.0),
              dict(kind="gyro", index=3, type="stuck", t_start=500.0),
              dict(kind="gyro", index=4, type="dead", t_start=600.0)]
    log = _simulate(tmp_path, 7, 900.0, faults=faults, fast=True)
    nav, ch = _nav(log, tmp_path / "nav.parquet")
    fdi = nav["fdi"].to_numpy()
    t = nav["t"].to_numpy()
    excluded = np.array([bin(int(v) & 0xF).count("1") for v in fdi])
    assert excluded.max() == 1, "never fewer than three gyros"
    assert (fdi[t > 401.0] & 1).all(), "gyro 1 (dead) is excluded"
    uni = (fdi & FDI_UNISOLATED_GYRO) != 0
    assert not uni[t < 500.0].any()
    assert uni[t > 501.0].mean() > 0.99, "the unisolated fault is reported while it lasts"
    err = _att_errors(nav, pd.read_parquet(tmp_path / "truth.parquet"))
    after = t > 500.0
    for c in ("roll", "pitch", "heading"):
        cover = np.abs(err[c][after]) <= 3 * nav[f"sigma_{c}"].to_numpy()[after]
        print(f"{c}: max error {np.abs(err[c][after]).max():.2f}°, 3σ covers {cover.mean():.4f}")
        assert cover.mean() >= 0.99


def _outage_scenario(tmp: Path) -> Path:
    """The 10-minute `short` flight with GNSS lost for its last 2 minutes."""
    from redins.core.config import preset_path

    sc = tmp / "short-outage.toml"
    sc.write_text(Path(preset_path("scenarios", "short")).read_text() + "\n[gnss]\noutages = [[480.0, 600.0]]\n")
    return sc


@pytest.mark.slow
def test_exclusion_in_a_gnss_outage_stays_inside_3_sigma(tmp_path):
    """Pyramid, fast path, GNSS lost at 480 s, gyro 2 dead at 490 s (excluded by the dead
    check within 0.1 s), 8 seeds: attitude and NED position errors inside the filter's 3σ
    in ≥ 99 % of the epochs after the exclusion. (Before the blocks were cut at Block 1's
    exclusions, the bias shift and noise retune reached the filter only at the end of the
    600 s input block: 72 % of the roll epochs inside 3σ over seeds 1-6.) The aids' noise is
    the simulator's own model (``adapt_noise`` off, as in the campaigns): this test is about
    the inertial side; with the noise estimated from the innovations the GNSS Gauss-Markov
    error is modelled as white and the barometric vertical comes out overconfident in the
    outage (docs/ekf.md)."""
    sc = _outage_scenario(tmp_path)
    inside = {c: 0 for c in ("roll", "pitch", "heading", "n", "e", "d")}
    total = 0
    for seed in range(1, 9):
        d = tmp_path / f"s{seed}"
        sim = Simulator(str(sc), seed=seed, fast=True, threads=False,
                        faults=[dict(kind="gyro", index=2, type="dead", t_start=490.0)])
        write_simulation(sim, d, write_adc=False)
        nav, ch = _nav(d / "sensors.parquet", d / "nav.parquet", adapt_noise=False)
        assert [(k, e.sensor_number, e.reason) for k, e in ch.events] == [("gyro", 2, "dead")]
        assert 490.0 < ch.events[0][1].t <= 490.15
        tr = pd.read_parquet(d / "truth.parquet")
        t = nav["t"].to_numpy()
        sel = (t > ch.events[0][1].t) & (t <= 600.0)
        err = _att_errors(nav, tr)
        lat = np.interp(t, tr["t"], tr["lat"])
        r_n = 6378137.0  # the errors are metres of a few: the sphere is exact enough here
        err["n"] = np.radians(nav["lat"].to_numpy() - lat) * r_n
        err["e"] = np.radians(nav["lon"].to_numpy() - np.interp(t, tr["t"], tr["lon"])) * r_n * np.cos(np.radians(lat))
        err["d"] = -(nav["alt"].to_numpy() - np.interp(t, tr["t"], tr["alt"]))
        for c in inside:
            inside[c] += int(np.count_nonzero(np.abs(err[c][sel]) <= 3 * nav[f"sigma_{c}"].to_numpy()[sel]))
        total += int(sel.sum())
    frac = {c: v / total for c, v in inside.items()}
    print("inside 3σ after the exclusion:", {c: round(v, 4) for c, v in frac.items()})
    assert min(frac.values()) >= 0.99


def test_the_filter_takes_the_remaining_sensors_noise_factors():
    """After one pyramid gyro (and one accelerometer) is excluded, the filter's white-noise
    and bias figures are those of the LS-fused remaining three: the noise factors
    sqrt(diag(M (HᵀH)⁻¹ Mᵀ)) go from 0.806/0.806/1.041 to 1.140/1.140/1.4725 (α = 28.7°)."""
    from redins.geometry import axes as geo
    from redins.nav.chain import ChainConfig, NavChain, initial_from_degrees, EpochBlock

    H = geo.axes("pyramid")
    mount = geo.mounting_matrix("upright")
    init = initial_from_degrees(0.0, 48.0, 47.9, 100.0, [0, 0, 0], 0.0, 0.0, 0.0)
    ch = NavChain(H, H, mount, init, ChainConfig(fdi=True))
    m = 200
    rng = np.random.default_rng(1)
    g = rng.normal(0, 1e-3, (m, 4))
    a = np.tile(H @ np.array([0.0, 0.0, 9.80]), (m, 1)) + rng.normal(0, 1e-2, (m, 4))
    blk = EpochBlock(np.arange(1, m + 1) * 0.01, np.full(m, 0.01), g, a,
                     {"baro_p": np.full(m, 100000.0)})
    ch.process(blk)
    pg, pa = ch._filter_params
    f4 = ch.ekf.imu_noise()["gyro_arw"] / pg.white_density
    np.testing.assert_allclose(f4, [0.806, 0.806, 1.041], atol=1e-3)
    ch._reconfigure([("gyro", ch.block1.fm_g.exclude(1, "manual")),
                     ("accel", ch.block1.fm_a.exclude(1, "manual"))])
    f3 = ch.ekf.imu_noise()["gyro_arw"] / pg.white_density
    np.testing.assert_allclose(f3, [1.140, 1.140, 1.4725], atol=1e-3)
    np.testing.assert_allclose(ch.ekf.imu_noise()["accel_vrw"] / pa.white_density, [1.140, 1.140, 1.4725], atol=1e-3)
    # the bias random walk scales with the square of the same factors
    from redins.nav.ekf import EKFConfig

    qg, _ = EKFConfig.for_fused_imu(pg, pa, H[[0, 2, 3]], H[[0, 2, 3]], mount).bias_rw_psd()
    np.testing.assert_allclose(ch.ekf.imu_noise()["gyro_bias_psd"], qg, rtol=1e-12)


@pytest.mark.slow
def test_fault_free_through_emulate_and_serve(tmp_path):
    """10 minutes of the `paper` flight (parked, take-off, climb, first turns) from the
    sensor-block emulator over UDP into `redins serve` (sensor-bus packets, the chain's own
    preprocessor): no sensor excluded, no degraded or unisolated status, and the served
    roll/pitch within 1° of the truth. Compared by content (time stamps matched to the
    truth), so packets the loaded host drops do not matter."""
    from test_server import Collector, Server, _wait_for_output, nav_records, udp_socket

    from redins.realtime.emulator import SensorUnitEmulator
    from redins.outputs import NavStatus

    T, seed = 600.0, 5
    # as fast as the server keeps up (speed 0, paced by acknowledgement below): the test is
    # about content, not real time, and 10 min at 3x real time had cost 200 s of the suite
    emu = SensorUnitEmulator("paper", seed=seed, until=T, speed=0.0)
    nav_s, nav_port = udp_socket()
    rx = Collector(nav_s)
    # a start-up that compiles the kernels on a loaded host can take minutes
    srv = Server(tmp_path, emu.server_config(), "--nav", f"udp:127.0.0.1:{nav_port}", timeout=600.0)
    rx.start()
    try:
        # paced by acknowledgement: no datagram more than 0.5 s of flight ahead of the last
        # navigation packet received, so a host too busy to keep up slows the test down
        # instead of overflowing a socket buffer; then wait for the flight's last epochs
        emu.run(("127.0.0.1", srv.port), on_send=lambda t_due, _dg: _wait_for_output(rx, t_due - 0.5))
        _wait_for_output(rx, T - 1.0, timeout=120.0)
    finally:
        rc, stats = srv.stop()
        rx.stop()
    assert rc == 0, srv.lines[-10:]
    recs = nav_records(rx.data)
    t_served = np.array([r["t"] for r in recs])
    # the whole flight went through (a loaded host may drop some datagrams on the way)
    assert len(recs) > 0.5 * T * 100 and t_served.max() > T - 5.0, \
        f"{len(recs)} epochs served, last at {t_served.max() if len(recs) else 0:.1f} s"
    fdi = np.array([r["fdi"] for r in recs])
    status = np.array([r["status"] for r in recs])
    # epochs that lost their sensor-bus samples (INPUT_GAP: a loaded host drops datagrams)
    # carry every sensor as "no reading this epoch"; no other epoch may flag one, and
    # nothing stays excluded
    ok = (status & NavStatus.INPUT_GAP) == 0
    assert (fdi[ok] == 0).all() and fdi[-1] == 0, (
        f"a healthy sensor was excluded: fdi {sorted(set(fdi[ok].tolist()))}, bus {stats.get('bus')}")
    assert not (status[ok] & (NavStatus.DEGRADED | NavStatus.UNISOLATED)).any()
    print(f"{int((~ok).sum())} epochs with lost input (bus gaps {stats.get('bus', {}).get('gaps')})")
    truth = pd.read_parquet(write_simulation(Simulator("paper", seed=seed), tmp_path / "truth", write_adc=False,
                                             until=T)["truth"])
    t = np.array([r["t"] for r in recs])
    eul = np.degrees(np.array([r["euler"] for r in recs]))  # roll, pitch, heading (rad on the wire)
    worst = 0.0
    for j, c in enumerate(("roll", "pitch")):
        ref = np.interp(t, truth["t"].to_numpy(), truth[c].to_numpy())
        worst = max(worst, float(np.abs(eul[:, j] - ref).max()))
    print(f"served {len(recs)} epochs, roll/pitch error ≤ {worst:.2f}°; server latency {stats.get('latency_us')}")
    assert worst < 1.0


def test_an_input_gap_is_not_a_missing_sensor():
    """1 s with no reading from any gyro (packets lost on the bus) latches no 'missing'
    exclusion; 1 s without sensor 2 alone does (after missing_latch_s = 0.5 s)."""
    from redins.geometry import axes as geo
    from redins.nav.fdi import FaultManager, FdiConfig

    H = geo.axes("pyramid")
    rng = np.random.default_rng(3)
    z = rng.normal(0.0, 1e-3, (400, 4))
    z[100:200, :] = np.nan
    fm = FaultManager(H, "gyro", 1e-3, 0.01, FdiConfig())
    out = fm.process(z)
    assert out.events == [] and not fm.latched.any()
    z[250:350, 1] = np.nan
    out = fm.process(z[200:])
    assert [(e.sensor, e.reason) for e in out.events] == [(1, "missing")]
    assert out.events[0].epoch == 50 + 49  # the 50th epoch without it


def test_an_exclusion_keeps_the_noise_floor_measured_from_the_data():
    """The chain measured the data's white-noise floor on the first block and, that being far
    above the preset's, gave it to the filter; after one pyramid gyro and one accelerometer
    are excluded the filter's figures are that floor times the growth of the LS noise
    factors (0.806/0.806/1.041 → 1.140/1.140/1.4725, α = 28.7°) — not the preset's figures
    again. Truth: the injected per-sensor noise σ·√dt times the three-sensor factors."""
    from redins.geometry import axes as geo
    from redins.nav.chain import ChainConfig, NavChain, initial_from_degrees, EpochBlock

    H = geo.axes("pyramid")
    mount = geo.mounting_matrix("upright")
    init = initial_from_degrees(0.0, 48.0, 47.9, 100.0, [0, 0, 0], 0.0, 0.0, 0.0)
    # fault management on without isolation (wls fusion): the manual exclusions below only;
    # snapshots 50 s apart: the chain steps the filter in pieces of snapshot_s, and the
    # floor needs imu_noise_min_epochs (500) in the first one
    ch = NavChain(H, H, mount, init, ChainConfig(fdi=False, fusion="wls", filter="ekf", snapshot_s=50.0))
    m, dt, sg, sa = 4000, 0.01, 0.01, 0.1  # rad/s and m/s² per epoch: ≫ the 'paper' preset
    rng = np.random.default_rng(3)
    g = rng.normal(0, sg, (m, 4))
    a = np.tile(H @ np.array([0.0, 0.0, 9.80]), (m, 1)) + rng.normal(0, sa, (m, 4))
    blk = EpochBlock(np.arange(1, m + 1) * dt, np.full(m, dt), g, a, {"baro_p": np.full(m, 100000.0)})
    ch.process(blk)
    assert ch.imu_noise["used"]
    f3 = np.array([1.140, 1.140, 1.4725])
    ch._reconfigure([("gyro", ch.block1.fm_g.exclude(1, "manual")),
                     ("accel", ch.block1.fm_a.exclude(1, "manual"))])
    np.testing.assert_allclose(ch.ekf.imu_noise()["gyro_arw"], sg * math.sqrt(dt) * f3, rtol=0.1)
    np.testing.assert_allclose(ch.ekf.imu_noise()["accel_vrw"], sa * math.sqrt(dt) * f3, rtol=0.1)


def test_one_epoch_blocks_measure_the_noise_floor_too():
    """The real-time server steps the chain one epoch at a time: the chain gathers the first
    imu_noise_min_epochs (500) epochs, measures the floor over them and the filter uses it
    from the next epoch on — the injected per-sensor σ·√dt times the pyramid's LS noise
    factors (0.806/0.806/1.041, α = 28.7°); until then the preset's figures."""
    from redins.geometry import axes as geo
    from redins.nav.chain import ChainConfig, NavChain, initial_from_degrees, EpochBlock

    H = geo.axes("pyramid")
    mount = geo.mounting_matrix("upright")
    init = initial_from_degrees(0.0, 48.0, 47.9, 100.0, [0, 0, 0], 0.0, 0.0, 0.0)
    ch = NavChain(H, H, mount, init, ChainConfig(fdi=False, fusion="wls", filter="ekf"))
    m, dt, sg, sa = 520, 0.01, 0.01, 0.1  # rad/s and m/s² per epoch: ≫ the 'paper' preset
    rng = np.random.default_rng(4)
    g = rng.normal(0, sg, (m, 4))
    a = np.tile(H @ np.array([0.0, 0.0, 9.80]), (m, 1)) + rng.normal(0, sa, (m, 4))
    preset = None
    for k in range(m):
        ch.process(EpochBlock(np.array([(k + 1) * dt]), np.array([dt]), g[k:k + 1], a[k:k + 1],
                              {"baro_p": np.array([100000.0])}))
        if k == 0:
            preset = ch.ekf.imu_noise()["gyro_arw"].copy()
        if k == 498:  # 499 epochs: not yet measured
            assert ch.imu_noise is None
            np.testing.assert_array_equal(ch.ekf.imu_noise()["gyro_arw"], preset)
    assert ch.imu_noise["used"]
    f4 = np.array([0.806, 0.806, 1.041])
    np.testing.assert_allclose(ch.ekf.imu_noise()["gyro_arw"], sg * math.sqrt(dt) * f4, rtol=0.1)
    np.testing.assert_allclose(ch.ekf.imu_noise()["accel_vrw"], sa * math.sqrt(dt) * f4, rtol=0.1)
    assert (preset < 0.5 * sg * math.sqrt(dt) * f4).all()
