"""``redins serve``: the real-time navigation computer over Ethernet.

Sensor-bus packets arrive in UDP datagrams (``docs/wire-formats.md``), the one processing
chain (:class:`redins.nav.chain.NavChain`) is stepped as they arrive, and every
navigation epoch is published to any number of UDP destinations: the binary navigation
packet, MAVLink 2 and NMEA 0183 (encoders in :mod:`redins.outputs`). Usage,
configuration, rates, the health log line and the robustness rules: ``docs/server.md``.

Structure (one module per part; :class:`NavServer` assembles them):

* :mod:`redins.realtime.config` — the serve TOML (``[server]``, ``[[outputs]]``, the block);
* :mod:`redins.realtime.ingest` — :meth:`NavServer.handle_datagram`, the per-datagram entry
  point (decode, buffer, decide when an epoch is due); it never raises and counts every
  rejection (:class:`ServerStats`, plus the decoder's :class:`redins.io.bus.BusStats`);
  the slow sensors placed on the chain's epochs;
* this module — the chain: built, warmed up, stepped (:meth:`NavServer.step`);
* :mod:`redins.realtime.destinations` — status bits, output values, the destinations and
  their encoders (:mod:`redins.outputs.encoders`: one registry of output protocols);
* :mod:`redins.realtime.loop` — :meth:`NavServer.serve_forever`, the UDP loop: drain the
  socket, step, log a line per second, stop on :meth:`NavServer.stop` (SIGINT/SIGTERM in
  the CLI), after ``exit_after`` seconds or ``idle_exit`` seconds without input.

Stepping: decoded IMU packets are accumulated and handed to ``NavChain.process_packets``
as soon as the pending packets hold the last ADC sample of an epoch (its counter is
n − 1 after the epoch anchor), or n packets, or the oldest waited ``hold_ms``. The chain is
seamless across calls, so where the cuts fall changes the latency, never the navigation.
The slow sensors (baro, magnetometer, GNSS, airspeed) are placed on the epochs the
preprocessor produced: the latest sample with t_prev < t ≤ t_epoch, NaN otherwise.
"""

from __future__ import annotations

import copy
import math
import socket
import struct
import time
from typing import Callable

import numpy as np

from redins.core.baro import pressure_range
from redins.core.config import validate
from redins.core.errors import ConfigError
from redins.core.rotations import quat_to_dcm, quat_to_euler
from redins.geometry import axes as geometry
from redins.io import bus
from redins.io.logio import InitialSection
from redins.nav.chain import ChainConfig, EpochBlock, NavBlock, NavChain, _n_avg, initial_from_degrees
from redins.nav.fusion import ls_fuse
from redins.nav.preprocess import EP_EMPTY, EP_PARTIAL, EP_RESTART
from redins.nav.strapdown import Strapdown
from redins.realtime.config import (  # noqa: F401  (re-exported: the server's public API)
    DEFAULT_LISTEN_PORT,
    DestinationConfig,
    ServeConfig,
    ServerSection,
    load_serve_config,
    parse_endpoint,
)
from redins.realtime.destinations import (  # noqa: F401  (_AIDED_BITS: read by the aid registry's users)
    _AIDED_BITS,
    DestinationsMixin,
    _Destination,
)
from redins.realtime.ingest import (  # noqa: F401
    _AID_OF_TYPE,
    AUX_COLUMNS,
    IngestMixin,
    _concat_imu,
    _slice_imu,
    _SlowBuffer,
)
from redins.realtime.loop import (  # noqa: F401  (the socket constants: bench/run.py, tests)
    _PM_QOS_DEVICE,
    _SO_TIMESTAMPNS,
    _TIMESPEC,
    LoopMixin,
    ServerStats,
    _Latency,
    hlog,
    log,
)

__all__ = [
    "DEFAULT_LISTEN_PORT",
    "DestinationConfig",
    "ServerSection",
    "ServeConfig",
    "ServerStats",
    "NavServer",
    "parse_endpoint",
    "load_serve_config",
    "AUX_COLUMNS",
]


class _RealTimeChain(NavChain):
    """:class:`~redins.nav.chain.NavChain` whose ``process`` fills the aiding columns
    from a callback on the epochs the preprocessor produced (``process_packets`` takes
    them as already placed, but the epochs are only known once the preprocessor ran)
    and keeps those epochs (flags: partial/empty/restart) for the status bits."""

    aux_for = None
    last_epochs = None

    def process(self, block, flags=None):
        self.last_epochs = flags
        if not len(block):  # nothing completed yet: the filter is not touched
            return NavBlock(block.t, np.zeros((0, 10)), {})
        if self.aux_for is not None:
            block.aux.update(self.aux_for(block.t))
        return super().process(block, flags)


class NavServer(IngestMixin, DestinationsMixin, LoopMixin):
    """The navigation computer: sensor-bus datagrams in, navigation outputs out.

    Args:
        config: a :class:`ServeConfig` (see :func:`load_serve_config`).
        sinks: optional extra destinations without sockets, ``[(kind, callable(bytes))]``
            with kind a registered output kind (default rates) or a
            :class:`DestinationConfig` — for tests and embedding.
        clock_ns: the clock of arrival/send times (default ``time.time_ns``, the clock of
            the kernel's receive timestamps).
    """

    def __init__(self, config: ServeConfig | None = None, sinks=None, clock_ns: Callable[[], int] = time.time_ns):
        self.cfg = config or ServeConfig()
        src = getattr(self.cfg, "source", "<serve config>")
        sv = self.cfg.server
        self.realtime = False  # running under SCHED_FIFO (set when serving starts)
        self._qos_fd: int | None = None  # the PM QoS request held while serving (cpu_latency_us)
        self.cpu_latency_held_us: int | None = None  # the request obtained (kept after release)
        self.sv = sv
        self._init_chain(src)
        self.stats = ServerStats()
        self.latency = _Latency()  # arrival → first output datagram of the epoch, µs
        self.latency_all = _Latency()  # arrival → last output datagram of the epoch, µs
        self.clock_ns = clock_ns
        self.batch = sv.batch_packets or self.n_avg
        self._max_us = int(sv.max_unit_time_s * 1e6)
        # pressures the barometric altitude model covers (outside: the sample is invalid)
        p_top, p_bot = pressure_range()
        self._p_range = (p_top * (1 + 1e-9), p_bot * (1 - 1e-9))
        self.hold_ns = int(sv.hold_ms * 1e6)
        # output-driven stepping: half an epoch of tolerance on the predicted epoch time
        self._half_epoch_s = 0.5 * self.n_avg / self.adc_rate
        self._max_defer = sv.max_defer_epochs if sv.step_with_outputs else 0
        self._n_deferred = 0  # closed epochs waiting for the next step
        # outputs
        self._out_sock: socket.socket | None = None
        self.destinations: list[_Destination] = []
        for d in self.cfg.outputs:
            self.add_destination(d)
        for kind, fn in sinks or []:
            dc = kind if isinstance(kind, DestinationConfig) else validate(
                DestinationConfig, {"kind": kind, "to": "udp:127.0.0.1:0"}, "sinks")
            self.destinations.append(_Destination(dc, lambda b, _a, fn=fn: fn(b), None))
        # the value-row encoders (binary packets) first: they are the latency-critical output
        self.destinations.sort(key=lambda d: not d.first)
        self._init_stepping()

    def _init_chain(self, src: str) -> None:
        """The sensor block (axes, mounting), the initial state, the chain (warmed up) and
        the bus decoder from the configuration; ``src`` names it in errors."""
        sv = self.sv
        geo = self.cfg.geometry or {"gyro": "pyramid", "accel": "pyramid", "mounting": "upright"}
        self.h_gyro, self.h_accel, self.mount = geometry.from_sidecar(dict(geo), src)
        if self.cfg.initial is None:
            raise ConfigError(f"{src}: key 'initial': missing (lat, lon, alt and attitude of the sensor "
                              "block at start); give an [initial] table or --lat/--lon/--alt/--heading")
        ini = validate(InitialSection, dict(self.cfg.initial), f"{src}: [initial]")
        if ini.align:
            raise ConfigError(f"{src}: key 'initial.align': alignment from the data is not supported by the "
                              "server; give roll, pitch and heading")
        init = initial_from_degrees(0.0, ini.lat, ini.lon, ini.alt, [ini.vn, ini.ve, ini.vd],
                                    ini.roll, ini.pitch, ini.heading)
        try:
            ccfg = ChainConfig(**dict(self.cfg.nav))
        except Exception as exc:  # pydantic's message, with the file in front
            raise ConfigError(f"{src}: key 'nav': {exc}") from None
        _warm_up(self.h_gyro, self.h_accel, self.mount, init, ccfg)
        self.chain = _RealTimeChain(self.h_gyro, self.h_accel, self.mount, init, ccfg)
        self.chain.aux_for = self._place_aux
        self._ls_fuse = ls_fuse
        self.n_avg = _n_avg(self.chain.preset, ccfg)
        self.adc_rate = float(self.chain.preset.params("gyro").adc_rate_hz)
        aids = ccfg.aids if ccfg.aids is not None else tuple(AUX_COLUMNS)
        self.aids = tuple(a for a in AUX_COLUMNS if a in aids)
        self.aux_cols = [c for a in self.aids for c in AUX_COLUMNS[a]]
        self.ng, self.na = self.h_gyro.shape[0], self.h_accel.shape[0]
        gp = self.chain.preset.params("gyro")
        ap = self.chain.preset.params("accel")
        half = 1 << (max(int(gp.adc_bits), int(ap.adc_bits)) - 1)  # codes the block's ADCs can produce
        self.decoder = bus.BusDecoder(
            self.ng, self.na, confirm_packets=sv.confirm_packets, confirm_packets_slow=sv.confirm_packets_slow,
            confirm_s=sv.confirm_s, silence_s=sv.confirm_s, gap_max=sv.gap_max, dt_max_s=sv.dt_max_s,
            max_unit_time_s=sv.max_unit_time_s, count_range=(-half, half - 1),
            auth_key=bytes.fromhex(sv.auth_key) if sv.auth_key else None)

    def _init_stepping(self) -> None:
        """The state of the stepping, the slow-sensor buffers and the outputs."""
        sv = self.sv
        # stepping state
        self._pending: list = []  # ImuPackets chunks not yet given to the chain
        self._pending_n = 0  # IMU packets pending (decoded, plus the deferred datagrams)
        # datagrams of one IMU packet that cannot close an epoch, read into the receive
        # buffer back to back and decoded together when an epoch can close (_recv_all)
        self._dfr_starts: list[int] = []
        self._dfr_stops: list[int] = []
        self._dfr_end = 0  # receive-buffer bytes they occupy
        self._dfr_last: int | None = None  # arrival (ns) of the newest
        self._dfr_closers = 0  # of which close an epoch that may wait (step_with_outputs)
        self._dfr_seq = 0  # sequence number and ADC counter of the newest (raw uint32)
        self._dfr_cnt = 0
        self._rx_np: np.ndarray | None = None  # the receive buffer as a uint8 array
        auth = self.decoder.authenticated
        self._imu_frame = bus.frame_size(bus.PT_IMU, self.ng, self.na) + (bus.TAG_SIZE if auth else 0)
        self._imu_head = bytes([bus.SYNC[0], bus.SYNC[1], bus.AUTH_VERSION if auth else bus.VERSION,
                                bus.PT_IMU]) + struct.pack("<H", bus.imu_payload_size(self.ng, self.na))
        self._last_seq: int | None = None  # sequence number of the last IMU packet decoded
        self._pending_since: int | None = None  # arrival (ns) of the oldest pending packet
        self._due = False  # an epoch-closing sample is pending
        self._trigger_arrival: int | None = None
        self._last_trig_ns: int | None = None
        self._trig_period_ns = 0
        self._next_trig_ns: int | None = None  # expected arrival of the next epoch-closing datagram
        self._anchor: int | None = None  # (unwrapped) ADC counter of the epoch grid's origin
        self._c_raw: int | None = None  # last IMU counter seen (raw uint32) and unwrapped
        self._c_unw = 0
        self._last_idx = 0  # epoch index of the last IMU sample seen, and whether it closed it
        self._last_closer = True
        self._imu_gen = 0  # sensor-unit restarts seen on the IMU stream
        self._slow_gen = {a: 0 for a in AUX_COLUMNS}  # restarts seen on each slow stream
        self._gen_off = {a: 0 for a in AUX_COLUMNS}  # slow generation − IMU generation in step
        self._mismatch = {a: 0 for a in AUX_COLUMNS}
        self._slow = {a: _SlowBuffer(len(AUX_COLUMNS[a]) + (1 if a == "baro" else 0)) for a in AUX_COLUMNS}
        self._t_last: float | None = None  # time of the last epoch produced (current generation)
        self._last_update_t = {a: -math.inf for a in AUX_COLUMNS}
        self._ekf_ref = None
        self._aid_slots = None
        self._ekf_cnt = None
        self._baro_hold = (math.nan, math.nan, -math.inf)  # p, T, t
        self._alt_baro_hold = (math.nan, -math.inf)
        self._utc0: float | None = None if sv.utc == "host" else float(sv.utc)
        self._utc_set = False
        self._stop = False
        self._err_logged = 0
        self._sock: socket.socket | None = None
        self.address: tuple[str, int] | None = None
        self.last_epoch = None  # the last NavEpoch published (for logs and tests)
        self._placed: dict = {}
        self._pinv: dict = {}
        self._status_bits = 0

    # ---- stepping the chain ------------------------------------------------------------
    def step(self, now: int | None = None) -> int:
        """Run the chain on the pending IMU packets and publish the epochs produced.
        Returns the number of epochs. Never raises (errors are counted and logged)."""
        if self._dfr_starts:
            try:
                self._flush_deferred()
            except Exception as exc:
                self.stats.handler_errors += 1
                self._log_error("datagram handler", exc)
        if not self._pending_n:
            return 0
        now = self.clock_ns() if now is None else now
        trig = self._trigger_arrival if self._trigger_arrival is not None else self._pending_since
        if self._trigger_arrival is not None:
            # wall-clock period of the epoch-closing datagrams (for the coalescing wait)
            if self._last_trig_ns is not None:
                d = self._trigger_arrival - self._last_trig_ns
                if 0 < d < 1_000_000_000:
                    self._trig_period_ns = d if not self._trig_period_ns else int(
                        0.8 * self._trig_period_ns + 0.2 * d)
            self._last_trig_ns = a = self._trigger_arrival
            per = self._trig_period_ns
            if per:
                # expected arrival of the next one: the sender's schedule, whose datagrams
                # come on time or late. An early arrival moves the phase at once, a late one
                # only by 1/8 (one late datagram must not delay the wake-up of the next)
                pred = self._next_trig_ns
                ph = a if pred is None or a <= pred or a - pred > per else pred + (a - pred) // 8
                self._next_trig_ns = ph + per
        parts, self._pending = self._pending, []
        self._pending_n, self._pending_since, self._due, self._trigger_arrival = 0, None, False, None
        self._n_deferred = 0
        imu = parts[0] if len(parts) == 1 else _concat_imu(parts)
        n_ep = 0
        try:
            # a sensor-unit restart inside the batch: the part before it belongs to the old
            # time base (and its slow samples), the rest to the new one
            if not np.count_nonzero(imu.restart):  # (the usual case: no restart)
                return self._run_chain(imu, trig)
            cuts = [int(c) for c in np.flatnonzero(imu.restart)]
            bounds = sorted(set([0] + cuts + [len(imu)]))
            for a, b in zip(bounds[:-1], bounds[1:]):
                piece = imu if (a == 0 and b == len(imu)) else _slice_imu(imu, a, b)
                if piece.restart[0]:
                    self._imu_gen += 1
                    self.stats.restarts_seen += 1
                    self._t_last = None
                    if self.sv.utc == "host":  # the unit clock restarted: UTC of t = 0 moved
                        self._utc0, self._utc_set = None, False
                n_ep += self._run_chain(piece, trig)
        except Exception as exc:
            self.stats.chain_errors += 1
            self._log_error("chain", exc)
        return n_ep

    def _run_chain(self, imu, trig_ns: int | None) -> int:
        res = self.chain.process_packets(imu)
        self.stats.chain_calls += 1
        m = int(res.t.shape[0])
        if not m:
            return 0
        ep = self.chain.last_epochs
        self.stats.epochs += m
        self._t_last = float(res.t[-1])
        flags = ep.flags
        if m == 1:
            f0 = int(flags[0])
            gap, reset = [f0 & (EP_PARTIAL | EP_EMPTY) != 0], [f0 & EP_RESTART != 0]
            self.stats.input_gap_epochs += gap[0]
        else:
            gap = (flags & (EP_PARTIAL | EP_EMPTY)) != 0
            reset = (flags & EP_RESTART) != 0
            self.stats.input_gap_epochs += int(np.count_nonzero(gap))
        self._publish(res, ep, gap, reset, trig_ns)
        # the next block's start-of-block work (the 1 Hz filter snapshot of solution
        # separation) now, after the outputs, rather than before the next block's
        self.chain.prepare()
        return m



def _warm_up(h_gyro, h_accel, mount, init, ccfg) -> None:
    """Run a throwaway chain over 2 s of synthetic packets and aiding before serving, so
    that every numba kernel is compiled or loaded from the cache now: a first call in the
    socket loop would stall the service for seconds and overflow the receive buffer."""
    ch = NavChain(h_gyro, h_accel, mount, init, copy.deepcopy(ccfg))
    n_adc, rate = 2000, float(ch.preset.params("gyro").adc_rate_hz)
    t_us = (np.arange(1, n_adc + 1) * 1e6 / rate).astype(np.int64)
    pk = bus.encode_imu_block(0, t_us, np.ones((n_adc, h_gyro.shape[0]), np.int16),
                              np.ones((n_adc, h_accel.shape[0]), np.int16))
    imu = bus.BusDecoder().feed(pk.tobytes()).imu
    # a datagram with a slow-sensor packet, and the outputs' attitude conversions
    baro = bus.encode_baro_block(0, t_us[:1], [95000.0], [20.0]).tobytes()
    bus.BusDecoder().feed_datagram(baro)
    # the socket loop's decoding: datagrams in a writable receive buffer (numba types a
    # writable array apart from the read-only one of bytes), one at a time and several at once
    fr = bus.frame_size(bus.PT_IMU, h_gyro.shape[0], h_accel.shape[0])
    rx = bytearray(pk[:4 * fr].tobytes() + baro)
    rx_np = np.frombuffer(rx, dtype=np.uint8)
    dec = bus.BusDecoder(h_gyro.shape[0], h_accel.shape[0])
    dec.feed_datagram(rx_np[:fr])
    dec.feed_datagram(memoryview(rx)[fr:2 * fr])
    dec.feed_datagrams(rx_np, [2 * fr, 3 * fr, 4 * fr], [3 * fr, 4 * fr, len(rx)])
    dec.feed_datagram(rx_np[4 * fr:])
    quat_to_euler(np.array([1.0, 0.0, 0.0, 0.0]))
    quat_to_dcm(np.array([1.0, 0.0, 0.0, 0.0]))
    m = n_adc // 10
    t = np.arange(1, m + 1) / 100.0
    g = np.zeros((m, h_gyro.shape[0]))
    a = np.tile(h_accel @ (mount.T @ np.array([0.0, 0.0, -9.8])), (m, 1))
    nan = np.full(m, np.nan)
    every = np.where(np.arange(m) % 20 == 0, 1.0, np.nan)
    aux = {"baro_p": 95000.0 * every, "mag_x": 20.0 * every, "mag_y": 0.0 * every, "mag_z": 40.0 * every,
           "gnss_lat": np.degrees(init.lat) * every, "gnss_lon": np.degrees(init.lon) * every,
           "gnss_alt": init.alt * every, "gnss_vn": 0.0 * every, "gnss_ve": 0.0 * every, "gnss_vd": 0.0 * every,
           "airspeed": nan}
    ch.process(EpochBlock(t, np.full(m, 0.01), g, a, aux))
    # one-epoch blocks, as the server steps them (their arrays can type differently)
    for k in range(m - 2, m):
        ch.process(EpochBlock(t[k:k + 1] + 1.0, np.full(1, 0.01), g[k:k + 1], a[k:k + 1],
                              {c: v[k:k + 1] for c, v in aux.items()}))
    Strapdown(init.lat, init.lon, init.alt, init.vel, init.q).run(np.full(1, 0.01), np.zeros((1, 3)),
                                                                  np.zeros((1, 3)))
    ch2 = NavChain(h_gyro, h_accel, mount, init, copy.deepcopy(ccfg))
    ch2.process_packets(imu)

