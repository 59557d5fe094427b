"""Kernels called through their compiled entry point (chain.jitcall) against the same
kernels called through the numba dispatcher: the same outputs and state updates, bit for
bit. Each call site is run twice from equal deep copies, once with its direct call
replaced by the dispatcher; and the real-time server end to end (faults, lost, corrupt,
duplicated and reordered datagrams, a sender restart) with every direct call site off."""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest

from redins import bus
from redins.chain import ekf as E
from redins.chain import fdi as F
from redins.chain import fusion as FU
from redins.chain import preprocess as PP
from redins.chain.jitcall import Direct

DIRECT = {"ekf._run": (E, "_RUN"), "fusion._wls_static_kernel": (FU, "_WLS_STATIC"),
          "fusion._noise_kernel": (FU, "_NOISE"), "fdi._noise_runs": (F, "_NOISE_RUNS"),
          "fdi._fdi_kernel": (F, "_FDI_KERNEL"), "bus._scan": (bus, "_SCAN"),
          "bus._scan_datagrams": (bus, "_SCAN_DATAGRAMS"), "bus._extract_imu": (bus, "_EXTRACT_IMU")}


def _dispatcher_only(monkeypatch, names=None):
    """Every direct call site of ``names`` (default all) calls the dispatcher."""
    for name, (mod, attr) in DIRECT.items():
        if names is None or name in names:
            k = Direct(getattr(mod, attr).disp)
            k.fn = k.disp
            monkeypatch.setattr(mod, attr, k)
    if names is None or "preprocess._bus_push_kernel" in names:
        monkeypatch.setattr(PP, "_BUS_PUSH", [None])
        monkeypatch.setattr(PP, "entry", lambda disp, args: None)


def _same(a, b, what=""):
    if dataclasses.is_dataclass(a):
        for f in dataclasses.fields(a):
            _same(getattr(a, f.name), getattr(b, f.name), f"{what}.{f.name}")
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape, what
        assert np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"), what
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), what
        for i, (x, y) in enumerate(zip(a, b)):
            _same(x, y, f"{what}[{i}]")
    elif isinstance(a, float) and math.isnan(a):
        assert math.isnan(b), what
    else:
        assert a == b, what


def _both(monkeypatch, names, obj, run):
    """run(copy) with the direct calls, and on an equal copy through the dispatcher."""
    a, b = copy.deepcopy(obj), copy.deepcopy(obj)
    out_direct = run(a)
    with monkeypatch.context() as mp:
        _dispatcher_only(mp, names)
        out_disp = run(b)
    _same(out_direct, out_disp)
    return a, b, out_direct


def _state(obj, names):
    return [getattr(obj, n) for n in names]


def test_nav_filter_run_direct_equals_the_dispatcher(monkeypatch):
    from redins.chain.chain import InitialState

    cfg = E.EKFConfig(aids=("gnss_pos", "gnss_vel", "mag", "baro"), mag_field_ned=(20e-6, 1.5e-6, 45e-6))
    lat, lon = math.radians(47.9), math.radians(8.5)
    nf = E.NavFilter(InitialState(0.0, lat, lon, 400.0, np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0])), cfg)
    rng = np.random.default_rng(3)
    m = 300
    dt = np.full(m, 0.01)
    dth = rng.normal(0.0, 1e-5, (m, 3))
    dv = np.tile([0.0, 0.0, -9.80665 * 0.01], (m, 1)) + rng.normal(0.0, 1e-4, (m, 3))
    every = np.where(np.arange(m) % 10 == 9, 1.0, np.nan)[:, None]
    aids = {"gnss_pos": np.array([lat, lon, 400.0]) * every,
            "gnss_vel": np.zeros((m, 3)) * every, "mag": np.array([20.0, 1.5, 45.0]) * every,
            "baro_alt": 400.0 + 0.0 * every[:, 0]}
    nf.process(dt[:2], dth[:2], dv[:2], {k: v[:2] for k, v in aids.items()})  # resolved
    assert E._RUN.fn is not None and E._RUN.fn is not E._run

    def run(f):
        # one-epoch blocks (the server's), then blocks of 7
        cuts = list(range(2, 150)) + list(range(150, m + 1, 7))
        return [f.process(dt[i:j], dth[i:j], dv[i:j], {k: v[i:j] for k, v in aids.items()})
                for i, j in zip(cuts[:-1], cuts[1:])]

    a, b, outs = _both(monkeypatch, {"ekf._run"}, nf, run)
    _same(_state(a, ("x", "prev", "est", "P", "acc", "cnt", "sig")), _state(b, ("x", "prev", "est", "P", "acc",
                                                                                 "cnt", "sig")))
    assert sum(o.n_updates.sum() for o in outs) > 0


def test_fusion_kernels_direct_equal_the_dispatcher(monkeypatch):
    from redins.geometry import from_sidecar

    h, _, _ = from_sidecar({"gyro": "pyramid", "accel": "pyramid", "mounting": "upright"}, "test")
    n = h.shape[0]
    rng = np.random.default_rng(5)
    z = rng.normal(0.0, 1e-3, (400, n))
    z[40, 1] = np.nan
    ex = np.where(np.arange(400) % 50 < 10, 0b10, 0).astype(np.int64)
    var = np.full(n, 1e-6)
    FU.wls_fuse_static(z[:3], h, var)  # resolved
    FU.OnlineNoise(h, var, 0.01).update(z[:3])
    assert FU._WLS_STATIC.fn not in (None, FU._wls_static_kernel)
    assert FU._NOISE.fn not in (None, FU._noise_kernel)

    def run_wls(_):
        return [FU.wls_fuse_static(z[i:i + 5], h, var, ex[i:i + 5], min_sensors=3) for i in range(0, 400, 5)]

    _both(monkeypatch, {"fusion._wls_static_kernel"}, None, run_wls)
    ne = FU.OnlineNoise(h, var, 0.01, tau=0.5)

    def run_noise(e):
        outs = []
        for i in range(0, 400, 4):
            if i == 200:
                e.reconfigure(np.arange(n) != 2)  # a sensor out: new parity space, same types
            outs.append(e.update(z[i:i + 4], ex[i:i + 4]))
        return outs

    a, b, _ = _both(monkeypatch, {"fusion._noise_kernel"}, ne, run_noise)
    _same(_state(a, ("d", "pm", "S", "V", "active")), _state(b, ("d", "pm", "S", "V", "active")))


def test_fault_manager_noise_runs_direct_equals_the_dispatcher(monkeypatch):
    from redins.geometry import from_sidecar

    h, _, _ = from_sidecar({"gyro": "pyramid", "accel": "pyramid", "mounting": "upright"}, "test")
    fm = F.FaultManager(h, "gyro", 1e-3, 0.01)
    rng = np.random.default_rng(2)
    z = rng.normal(0.0, 1e-3, (3000, h.shape[0]))
    z[1000:, 3] *= 20.0  # out-of-family noise on one sensor: noise runs, an alarm
    fm.process(z[:5])
    assert F._NOISE_RUNS.fn not in (None, F._noise_runs)

    def run(f):
        return [f.process(z[i:i + 10], t=np.arange(i, i + 10) * 0.01) for i in range(5, 3000, 10)]

    a, b, outs = _both(monkeypatch, {"fdi._noise_runs"}, fm, run)
    _same(_state(a, ("noise_run", "latched")), _state(b, ("noise_run", "latched")))
    assert any(o.alarm.any() for o in outs)


def _bus_stream(n_g=4, n_a=4, m=600, seed=1):
    rng = np.random.default_rng(seed)
    t_us = (np.arange(m) + 1) * 1000
    g = rng.integers(-3000, 3000, (m, n_g)).astype(np.int16)
    a = rng.integers(-3000, 3000, (m, n_a)).astype(np.int16)
    st = np.zeros(m, np.uint16)
    st[100] = 0b10
    frames = bus.encode_imu_block(0, t_us, g, a, np.full((m, n_g), 30.0), np.full((m, n_a), 31.0), status_gyro=st)
    fr = bus.frame_size(bus.PT_IMU, n_g, n_a)
    return bytes(frames.tobytes()), fr


def test_bus_decoder_direct_equals_the_dispatcher(monkeypatch):
    data, fr = _bus_stream()
    dec = bus.BusDecoder(4, 4)
    dec.feed_datagrams(np.frombuffer(bytearray(data[:3 * fr]), np.uint8), [0, fr, 2 * fr], [fr, 2 * fr, 3 * fr])
    dec.feed_datagram(data[3 * fr:4 * fr])
    for k in ("_SCAN", "_SCAN_DATAGRAMS", "_EXTRACT_IMU"):
        assert getattr(bus, k).fn not in (None, getattr(bus, k).disp), k
    rx = bytearray(data)
    rx[fr * 50 + 30] ^= 0xFF  # a corrupt frame
    rx_np = np.frombuffer(rx, np.uint8)

    def run(d):
        out = []
        for i in range(4, 200, 7):  # several datagrams at once (the socket loop's decoding)
            s = [j * fr for j in range(i, i + 7)]
            out.append(d.feed_datagrams(rx_np, s, [x + fr for x in s]))
        for i in range(200, 400):  # one at a time, from bytes (read-only) and the buffer
            out.append(d.feed_datagram(data[i * fr:(i + 1) * fr] if i % 2 else rx_np[i * fr:(i + 1) * fr]))
        out.append(d.feed(data[400 * fr:600 * fr - 7]))  # a stream with a carry-over
        out.append(d.flush())
        return out

    a, b, _ = _both(monkeypatch, {"bus._scan", "bus._scan_datagrams", "bus._extract_imu"}, dec, run)
    _same(_state(a, ("_seq_state", "_ring_seq", "_ring_crc", "_stats")),
          _state(b, ("_seq_state", "_ring_seq", "_ring_crc", "_stats")))


@pytest.mark.parametrize("n", [1, 10])
def test_bus_push_kernel_direct_equals_the_dispatcher_and_the_step_path(monkeypatch, n):
    """The bus path of Preprocessor.push (one kernel, outputs for the epochs m samples
    without a gap produce, again with room for more after a gap) against the same kernel
    through the dispatcher, and against the step-by-step path (float codes)."""
    from redins.sim.presets import load_sensor_preset

    P = load_sensor_preset("paper")
    H = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.577, 0.577, 0.577]])
    pp = PP.Preprocessor(n, P.params("gyro"), P.params("accel"), H, H, max_gap_epochs=40)
    M = 200 + 90 * n
    data, fr = _bus_stream(m=M, seed=4)
    dec = bus.BusDecoder(4, 4)
    # lost packets: two, a gap of 30 epochs' worth, one longer than max_gap (re-anchored)
    keep = np.ones(M, bool)
    keep[[37, 38]] = False
    keep[100:100 + 30 * n] = False
    keep[120 + 30 * n:120 + 80 * n] = False
    pk = [dec.feed_datagram(data[i * fr:(i + 1) * fr]).imu for i in range(M) if keep[i]]
    pp.push_packets(pk[0])
    assert PP._BUS_PUSH[0] is not None

    def run(p):
        out = []
        i = 1
        for s in (1, 3, 17, 1, 5, 40) * 100:
            if i >= len(pk):
                break
            blk = pk[i:i + s]
            i += s
            t = np.concatenate([b.t for b in blk])
            cols = {f: np.concatenate([getattr(b, f) for b in blk]) for f in
                    ("gyro", "accel", "temp_gyro", "temp_accel", "status_gyro", "status_accel", "counter")}
            out.append(p.push(t, cols["gyro"], cols["accel"], cols["temp_gyro"], cols["temp_accel"],
                              cols["status_gyro"], cols["status_accel"], counter=cols["counter"]))
        return out

    sizes = []
    alloc = PP._epoch_outputs
    monkeypatch.setattr(PP, "_epoch_outputs", lambda cap, C: sizes.append(cap) or alloc(cap, C))
    a, b, outs = _both(monkeypatch, {"preprocess._bus_push_kernel"}, pp, run)
    assert len(sizes) > 2 * len(outs)  # outputs too small after a gap: again, with room (both runs)
    assert sum(len(e) for e in outs) > 60
    assert any(np.any(e.flags & PP.EP_EMPTY) for e in outs)  # the gap's empty epochs

    # the step-by-step path: float codes (the same values, the same kernels one by one)
    def run_float(p):
        out = []
        i = 1
        for s in (1, 3, 17, 1, 5, 40) * 100:
            if i >= len(pk):
                break
            blk = pk[i:i + s]
            i += s
            t = np.concatenate([x.t for x in blk])
            c = {f: np.concatenate([getattr(x, f) for x in blk]) for f in
                 ("gyro", "accel", "temp_gyro", "temp_accel", "status_gyro", "status_accel", "counter")}
            out.append(p.push(t, c["gyro"].astype(float), c["accel"].astype(float), c["temp_gyro"],
                              c["temp_accel"], c["status_gyro"], c["status_accel"], counter=c["counter"]))
        return out

    _same(outs, run_float(copy.deepcopy(pp)))


def test_server_with_and_without_direct_calls_sends_the_same_bytes(tmp_path, monkeypatch):
    """The real-time server over an impaired stream with sensor faults (exclusions,
    alarms, re-initialisations of the estimators): every output datagram and counter is
    the same with every direct call site through the dispatcher."""
    from redins.emulator import Impairments, SensorUnitEmulator
    from redins.server import DestinationConfig, NavServer, load_serve_config

    faults = [{"kind": "gyro", "index": 3, "type": "stuck", "t_start": 4.0},
              {"kind": "accel", "index": 2, "type": "bias_step", "t_start": 6.0, "magnitude": 0.5}]
    imp = Impairments(loss=0.002, corrupt=0.001, duplicate=0.001, reorder=0.001, restart_at=9.0, seed=3)
    emu = SensorUnitEmulator("short", seed=5, until=12.0, speed=0, batch=1, faults=faults, impair=imp)
    dgs = list(emu.datagrams())

    def serve():
        cfg = emu.server_config()
        cfg["server"] = {"utc": 1.7e9}
        got = {"nav": [], "mavlink": [], "nmea": []}
        srv = NavServer(load_serve_config(None, cfg), sinks=[
            (DestinationConfig(kind="nav", to="udp:127.0.0.1:0", rate_hz=50.0), got["nav"].append),
            (DestinationConfig(kind="mavlink", to="udp:127.0.0.1:0"), got["mavlink"].append),
            (DestinationConfig(kind="nmea", to="udp:127.0.0.1:0"), got["nmea"].append)])
        for t, d in dgs:
            srv.handle_datagram(d, arrival_ns=int(t * 1e9))
        srv.step()
        stats = {k: v for k, v in srv.stats.as_dict().items() if k not in ("wakeups", "naps")}
        return got, stats

    direct = serve()
    with monkeypatch.context() as mp:
        _dispatcher_only(mp)
        disp = serve()
    assert direct == disp
    assert len(direct[0]["nav"]) > 400 and direct[1]["chain_errors"] == 0


def test_chain_kernels_into_given_outputs_equal_the_returning_ones():
    """The chain's per-block body increments and missing-sensor bits, written into
    arrays allocated by the caller, equal the kernels that return new arrays."""
    from redins.chain import chain as C

    rng = np.random.default_rng(8)
    for m in (0, 1, 9):
        w, f = rng.normal(size=(m, 3)), rng.normal(size=(m, 3))
        g, a = rng.normal(size=(m, 6)), rng.normal(size=(m, 5))
        if m > 1:
            w[1, 2] = np.nan  # a failed fusion: no increment
            g[0, 3] = a[1, 0] = np.nan
        mount = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        dt = np.full(m, 0.01)
        _same(C._increments(w, f, mount, dt), C.body_increments(w, f, mount, dt))
        _same(C._missing(g, a), C.missing_bits(g, a))
    assert C._missing(g, a)[0] == 1 << 3 and C._missing(g, a)[1] == 1 << 16
