"""The whole chain on simulated flights: N = 4 isolation by solution separation with
GNSS aiding, hard faults through the sensor bus, the packet path ≡ the log path,
attitude consistency after an exclusion, no false exclusions."""

import math

import numpy as np
import pytest

from redins.io import bus
from redins.geometry import axes as geometry
from redins.nav.chain import ChainConfig, EpochBlock, NavChain, initial_from_degrees
from redins.evaluation.errors import nav_errors
from redins.io.logio import nav_columns
from redins.sensors.presets import load_sensor_preset
from redins.sim.run import Simulator, truth_columns


def _init(sim):
    ini = sim.initial()
    return initial_from_degrees(0.0, ini["lat"], ini["lon"], ini["alt"], [ini["vn"], ini["ve"], ini["vd"]],
                                ini["roll"], ini["pitch"], ini["heading"])


def _epoch_block(sim, b, t_prev):
    t = b.log["t"]
    dt = np.diff(np.concatenate([[t_prev], t]))
    g = np.column_stack([b.log[f"gyro_{k + 1}"] for k in range(sim.h_gyro.shape[0])])
    a = np.column_stack([b.log[f"accel_{k + 1}"] for k in range(sim.h_accel.shape[0])])
    aux = {k: v for k, v in b.log.items() if not k.startswith(("gyro_", "accel_"))}
    return EpochBlock(t, dt, g, a, aux)


def _fly(sim, chain, until, block_s=1.0):
    """Run the chain on the simulator's epochs; returns per-epoch errors and σ's."""
    t_prev, rows = 0.0, []
    for b in sim.blocks(block_s, with_adc=False, until=until):
        blk = _epoch_block(sim, b, t_prev)
        t_prev = float(blk.t[-1])
        res = chain.process(blk)
        cols = nav_columns(res.t, res.nav, res.extra)
        e = nav_errors(cols, truth_columns(b.truth))
        rows.append(np.column_stack([e["t"], e["attitude"], cols["sigma_roll"], cols["sigma_pitch"],
                                     cols["sigma_heading"], e["horizontal"]]))
    return np.concatenate(rows)


def _mdb(kind, n=4):
    """Minimum detectable bias of one sensor of the paper pyramid, from the preset's
    per-epoch noise (white + quantisation of 10 samples) at the chain's χ² design."""
    p = load_sensor_preset("paper").params(kind)
    sigma = math.sqrt(p.white_density**2 / 0.01 + p.lsb**2 / 120.0)
    return float(geometry.mdb(geometry.axes("pyramid"), sigma, 1e-7, 1e-3)[0])


@pytest.mark.slow
def test_n4_isolation_by_solution_separation_with_gnss():
    """5×MDB bias steps on a random sensor of the 4 + 4 pyramid, GNSS + baro + mag aiding:
    parity detects but cannot isolate; re-running the aided filter per hypothesis must
    pick the right sensor in ≥ 95 % of trials, and afterwards the attitude error stays
    inside the filter's 3σ."""
    trials, correct, inside, total = 20, 0, 0, 0
    for i in range(trials):
        kind = "gyro" if i % 2 == 0 else "accel"
        k = 1 + (i // 2) % 4
        sign = 1 if (i // 8) % 2 == 0 else -1
        fault = {"kind": kind, "index": k, "type": "bias_step", "t_start": 150.0,
                 "magnitude": sign * 5.0 * _mdb(kind)}
        sim = Simulator("short", seed=100 + i, fast=True, faults=[fault])
        chain = NavChain(sim.h_gyro, sim.h_accel, sim.mount, _init(sim), ChainConfig())
        rows = _fly(sim, chain, until=200.0)
        evs = [(kd, ev.sensor, ev.t) for kd, ev in chain.events]
        ok = len(evs) == 1 and evs[0][0] == kind and evs[0][1] == k - 1 and evs[0][2] - 150.0 < 10.0
        correct += ok
        if ok:
            post = rows[:, 0] > evs[0][2]
            s3 = 3.0 * np.sqrt(rows[post, 2] ** 2 + rows[post, 3] ** 2 + rows[post, 4] ** 2)
            inside += int(np.sum(rows[post, 1] <= s3))
            total += int(post.sum())
        print(f"trial {i}: {kind} {k} {'+' if sign > 0 else '-'}5×MDB → events {evs}")
    print(f"N = 4 solution separation: {correct}/{trials} correct; attitude inside 3σ after the "
          f"exclusion in {inside}/{total} epochs ({inside / max(total, 1):.4f})")
    assert correct >= 19  # ≥ 95 %
    assert inside / total >= 0.99


def test_detection_only_never_isolates_by_solution_separation():
    """FDI off (``fdi = false``: detection only, ``FdiConfig.isolate`` False) with a
    Block 1 that still detects (``fusion = "wls"``): a 5×MDB gyro bias step that the full
    FDI isolates by solution separation (N = 4, GNSS aiding) is reported as an alarm and
    never excluded — and no filter snapshot is kept for a separation that cannot run."""
    fault = {"kind": "gyro", "index": 2, "type": "bias_step", "t_start": 60.0, "magnitude": 5.0 * _mdb("gyro")}
    got = {}
    for name, cfg in (("full", ChainConfig()), ("detect", ChainConfig(fdi=False, fusion="wls"))):
        sim = Simulator("short", seed=101, fast=True, faults=[fault])
        chain = NavChain(sim.h_gyro, sim.h_accel, sim.mount, _init(sim), cfg)
        t_prev, alarmed = 0.0, False
        for b in sim.blocks(0.5, with_adc=False, until=100.0):
            blk = _epoch_block(sim, b, t_prev)
            t_prev = float(blk.t[-1])
            chain.process(blk)
            alarmed |= bool(chain.block1.fm_g.pending)
        got[name] = ([(k, ev.sensor, ev.reason) for k, ev in chain.events], alarmed, len(chain._snaps))
    assert got["full"][0] == [("gyro", 1, "solution separation")]  # the fault is isolable
    events, alarmed, n_snaps = got["detect"]
    assert events == [] and alarmed and n_snaps == 0


def test_prepare_between_blocks_changes_nothing():
    """NavChain.prepare() (the real-time server's: the next block's solution-separation
    snapshot taken between blocks) gives the same solution, the same FDI events and the
    same snapshots as the snapshot taken at the start of the next block — through a
    bias step that parity detects and solution separation isolates."""
    fault = {"kind": "gyro", "index": 2, "type": "bias_step", "t_start": 60.0, "magnitude": 5.0 * _mdb("gyro")}
    out = []
    for prep in (False, True):
        sim = Simulator("short", seed=101, fast=True, faults=[fault])
        chain = NavChain(sim.h_gyro, sim.h_accel, sim.mount, _init(sim), ChainConfig())
        t_prev, navs, snaps = 0.0, [], []
        for b in sim.blocks(0.5, with_adc=False, until=100.0):
            blk = _epoch_block(sim, b, t_prev)
            t_prev = float(blk.t[-1])
            navs.append(chain.process(blk).nav)
            if prep:
                chain.prepare()
            snaps.append([t for t, _ in chain._snaps])
        evs = [(k, ev.sensor, ev.t, ev.reason) for k, ev in chain.events]
        out.append((np.concatenate(navs), evs, snaps))
    (n0, e0, s0), (n1, e1, s1) = out
    assert len(e0) == 1 and e0[0][0] == "gyro" and e0[0][1] == 1  # the test exercises separation
    assert e1 == e0
    assert np.array_equal(n0, n1)
    # the same snapshots, taken one call earlier (keyed by the state's time, to round-off);
    # prepare() also shows the one the isolation discards within the next call, and the
    # one after the last block
    all0 = {round(t, 6) for lst in s0 for t in lst}
    all1 = {round(t, 6) for lst in s1 for t in lst}
    assert len(all0) > 50 and all0 <= all1 and len(all1 - all0) <= len(e0) + 1


def _packet_stream(sim, until):
    """The simulator's raw ADC samples as sensor-bus datagrams (1 kHz IMU packets)."""
    seq = 0
    for b in sim.blocks(1.0, with_adc=True, until=until):
        adc = b.adc
        m = adc["t"].size
        t_us = np.round(adc["t"] * 1e6).astype(np.int64)
        pk = bus.encode_imu_block(seq, t_us, adc["gyro_counts"], adc["accel_counts"],
                                  adc["temp_gyro"], adc["temp_accel"], adc["status_gyro"], adc["status_accel"],
                                  counter=np.arange(seq, seq + m))
        seq += m
        yield b, pk.tobytes()


def _aux_for(epochs_t, b):
    aux = {k: v for k, v in b.log.items()
           if not k.startswith(("gyro_", "accel_", "temp_")) and k != "t"}
    # the aiding columns of this block, on the epochs the preprocessor produced
    idx = np.searchsorted(b.log["t"], epochs_t)
    idx = np.clip(idx, 0, b.log["t"].size - 1)
    return {k: v[idx] for k, v in aux.items()}


@pytest.mark.parametrize("ftype,kind,mag", [("stuck", "gyro", None), ("dead", "accel", None),
                                            ("bias_step", "gyro", 8.0)])
def test_hard_faults_excluded_within_100ms_through_the_bus(ftype, kind, mag):
    """Stuck, dead and saturated (a step to beyond full scale) modules, raw 1 kHz ADC
    samples through the sensor bus, decoder and preprocessor: excluded ≤ 0.1 s."""
    t_f = 30.0
    fault = {"kind": kind, "index": 3, "type": ftype, "t_start": t_f}
    if mag is not None:
        fault["magnitude"] = mag  # rad/s: beyond the ±300 °/s range → saturated codes
    sim = Simulator("short", seed=7, faults=[fault])
    chain = NavChain(sim.h_gyro, sim.h_accel, sim.mount, _init(sim), ChainConfig(filter="strapdown"))
    dec = bus.BusDecoder()
    for b, data in _packet_stream(sim, until=32.0):
        out = dec.feed(data)
        if out.imu is not None and len(out.imu.seq):
            chain.process_packets(out.imu)
    assert dec.stats.bad_crc == 0 and dec.stats.gaps == 0
    evs = [(kd, ev.sensor, ev.t, ev.reason) for kd, ev in chain.events]
    print(f"{ftype} {kind} 3 at {t_f} s → {evs}")
    assert evs and evs[0][0] == kind and evs[0][1] == 2
    assert 0.0 <= evs[0][2] - t_f <= 0.1


def test_packet_path_equals_log_path():
    """The same flight through the generic-log epochs and through raw packets gives the
    same navigation (one chain; the only difference is float rounding of the counts)."""
    until = 20.0
    sim_a = Simulator("short", seed=9)
    sim_b = Simulator("short", seed=9)
    cfg = ChainConfig(filter="strapdown", fdi=False)
    ch_log = NavChain(sim_a.h_gyro, sim_a.h_accel, sim_a.mount, _init(sim_a), cfg)
    ch_pk = NavChain(sim_b.h_gyro, sim_b.h_accel, sim_b.mount, _init(sim_b), cfg)
    nav_log, t_prev = [], 0.0
    for b in sim_a.blocks(1.0, with_adc=False, until=until):
        blk = _epoch_block(sim_a, b, t_prev)
        t_prev = float(blk.t[-1])
        blk.aux = {}
        nav_log.append(ch_log.process(blk).nav)
    nav_pk = []
    dec = bus.BusDecoder()
    for b, data in _packet_stream(sim_b, until=until):
        out = dec.feed(data)
        nav_pk.append(ch_pk.process_packets(out.imu).nav)
    a, p = np.concatenate(nav_log), np.concatenate(nav_pk)
    assert a.shape == p.shape
    dpos = np.abs(a[:, 0] - p[:, 0]).max() * 6.4e6
    datt = np.abs(a[:, 6:] - p[:, 6:]).max()
    print(f"log vs packets, 20 s: max |Δlat| {dpos:.2e} m, max |Δq| {datt:.2e}")
    assert dpos < 1e-6 and datt < 1e-9


@pytest.mark.slow
def test_no_false_exclusions_on_a_fault_free_hour():
    sim = Simulator("paper", seed=21, fast=True)
    chain = NavChain(sim.h_gyro, sim.h_accel, sim.mount, _init(sim), ChainConfig())
    rows = _fly(sim, chain, until=3600.0, block_s=60.0)
    print(f"1 h fault-free: {len(chain.events)} exclusions; final horizontal error {rows[-1, 5]:.1f} m")
    assert chain.events == []


def test_attitude_reference_without_gnss_on_the_paper_flight():
    """No GNSS (the paper-ahrs aids): accelerometer levelling with the pitot's centripetal
    term, magnetic heading, baro altitude. Roll and pitch stay within tenths of a degree
    and the heading within the magnetometer's hard-iron/soft-iron budget (1 µT of hard
    iron over a 21 µT horizontal field ≈ 3°) through an hour of take-off, climb and turns."""
    sim = Simulator("paper", seed=5, fast=True)
    chain = NavChain(sim.h_gyro, sim.h_accel, sim.mount, _init(sim),
                     ChainConfig(aids=("baro", "mag", "airspeed", "level")))
    t_prev, rows = 0.0, []
    for b in sim.blocks(60.0, with_adc=False, until=3600.0):
        blk = _epoch_block(sim, b, t_prev)
        t_prev = float(blk.t[-1])
        res = chain.process(blk)
        e = nav_errors(nav_columns(res.t, res.nav, res.extra), truth_columns(b.truth))
        rows.append(np.column_stack([e["t"], e["roll"], e["pitch"], e["heading"]]))
    e = np.concatenate(rows)
    rms = np.sqrt(np.mean(e[e[:, 0] > 120.0, 1:] ** 2, axis=0))
    upd, rej = chain.ekf.counts["level"]
    print(f"\nAHRS 1 h: roll RMS {rms[0]:.3f}°, pitch RMS {rms[1]:.3f}°, heading RMS {rms[2]:.2f}°; "
          f"levelling {upd} updates, {rej} skipped/rejected")
    assert rms[0] < 0.75 and rms[1] < 0.75 and rms[2] < 5.0
    assert upd > 3000
