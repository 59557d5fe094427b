"""``redins serve``: the real-time navigation computer over Ethernet.

Sensor-bus packets arrive in UDP datagrams (``docs/wire-formats.md``), the one processing
chain (:class:`redins.nav.chain.NavChain`) is stepped as they arrive, and every
navigation epoch is published to any number of UDP destinations: the binary navigation
packet, MAVLink 2 and NMEA 0183 (encoders in :mod:`redins.outputs`). Usage,
configuration, rates, the health log line and the robustness rules: ``docs/server.md``.

Structure:

* :class:`NavServer` — everything but the socket loop: :meth:`NavServer.handle_datagram`
  is the per-datagram entry point (decode, buffer, step the chain when an epoch is due,
  publish); it never raises and counts every rejection (:class:`ServerStats`, plus the
  decoder's :class:`redins.io.bus.BusStats`).
* :meth:`NavServer.serve_forever` — the UDP loop: drain the socket, step, log a line per
  second, stop on :meth:`NavServer.stop` (SIGINT/SIGTERM in the CLI), after
  ``exit_after`` seconds or ``idle_exit`` seconds without input.

Stepping: decoded IMU packets are accumulated and handed to ``NavChain.process_packets``
as soon as the pending packets hold the last ADC sample of an epoch (its counter is
n − 1 after the epoch anchor), or n packets, or the oldest waited ``hold_ms``. The chain is
seamless across calls, so where the cuts fall changes the latency, never the navigation.
The slow sensors (baro, magnetometer, GNSS, airspeed) are placed on the epochs the
preprocessor produced: the latest sample with t_prev < t ≤ t_epoch, NaN otherwise.
"""

from __future__ import annotations

import errno
import gc
import json
import logging
import math
import os
import resource
import select
import socket
import struct
import sys
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, Callable, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from redins.io import bus
from redins.nav.preprocess import EP_EMPTY, EP_PARTIAL, EP_RESTART
from redins.core.errors import ConfigError
from redins.outputs import (
    FDI_UNISOLATED as _FDI_UNISOLATED,
    NavEpoch,
    NavStatus,
    StatusBits as _B,
    euler_from_q,
)
from redins.outputs.navpacket import _t_us, health_bytes, nav_frame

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

log = logging.getLogger("redins.serve")
hlog = logging.getLogger("redins.serve.health")
"""the per-second health line (``--quiet`` silences only this one)"""

DEFAULT_LISTEN_PORT = 14660
"""Default UDP port of the sensor-bus input (address 127.0.0.1 unless told otherwise)."""

AUX_COLUMNS = {
    "baro": ("baro_p",),
    "mag": ("mag_x", "mag_y", "mag_z"),
    "gnss": ("gnss_lat", "gnss_lon", "gnss_alt", "gnss_vn", "gnss_ve", "gnss_vd"),
    "airspeed": ("airspeed",),
}
"""Chain ``aux`` columns the server fills, per aid (generic-log names and units)."""

_AID_OF_TYPE = {bus.PT_BARO: "baro", bus.PT_MAG: "mag", bus.PT_GNSS: "gnss", bus.PT_AIRSPEED: "airspeed"}
_U32 = 1 << 32
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35 if sys.platform.startswith("linux") else None)
"""kernel receive timestamps (CLOCK_REALTIME, ns) of each datagram: the arrival time"""
_PM_QOS_DEVICE = "/dev/cpu_dma_latency"  # Linux PM QoS: a CPU wake-up latency request, µs
_TIMESPEC = struct.Struct("qq")  # struct timespec of SO_TIMESTAMPNS (64-bit Linux)
_MSG_TRUNC = int(getattr(socket, "MSG_TRUNC", 0))  # a plain int: `flags & MsgFlag` runs enum code
_SOL_SOCKET = int(socket.SOL_SOCKET)
_FUTURE_S = 10.0  # a slow sample this far ahead of the newest epoch is from another clock
_MAX_WAITING = 1024  # slow samples waiting per stream, at most
_RESYNC_AFTER = 50  # samples of an older restart generation in a row → re-synchronise
# value plausibility of the slow sensors (beyond: aux_invalid): a magnetometer component
# above 1.2 mT (20× the Earth's field; sensors saturate near 0.8-1.2 mT), a GNSS altitude
# outside −1 km … 50 km or a velocity component above 1 km/s, an airspeed above 500 m/s
_MAG_MAX_NT = 1.2e6
_ALT_RANGE_M = (-1000.0, 50_000.0)
_SPEED_MAX_MPS = 1000.0
_AIRSPEED_MAX_MPS = 500.0


# --------------------------------------------------------------------------------------
# configuration
# --------------------------------------------------------------------------------------
def parse_endpoint(text: str, default_host: str = "127.0.0.1", what: str = "address") -> tuple[str, int]:
    """``udp:HOST:PORT``, ``HOST:PORT``, ``:PORT`` or ``PORT`` → (host, port).

    Only UDP is supported. IPv6 hosts in brackets (``udp:[::1]:9000``)."""
    s = str(text).strip()
    if s.lower().startswith("udp:"):
        s = s[4:]
    elif ":" in s and s.split(":", 1)[0].lower() in ("tcp", "serial", "tcpin", "udpin", "udpout"):
        raise ConfigError(f"{what} '{text}': only udp:HOST:PORT is supported")
    host, port_s = default_host, s
    if s.startswith("["):
        end = s.find("]")
        if end < 0 or not s[end + 1:].startswith(":"):
            raise ConfigError(f"{what} '{text}': expected udp:[HOST]:PORT")
        host, port_s = s[1:end], s[end + 2:]
    elif ":" in s:
        host, port_s = s.rsplit(":", 1)
        host = host or default_host
    try:
        port = int(port_s)
    except ValueError:
        raise ConfigError(f"{what} '{text}': port '{port_s}' is not a number") from None
    if not 0 <= port <= 65535:
        raise ConfigError(f"{what} '{text}': port {port} outside 0..65535")
    return host, port


class DestinationConfig(BaseModel):
    """One output destination (``[[outputs]]`` table of the serve TOML)."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal["nav", "mavlink", "nmea"]
    to: str = Field(..., description="udp:HOST:PORT")
    rate_hz: float | None = Field(None, ge=0.0, description="binary packet rate, Hz (nav; None = every epoch)")
    rates: dict[str, float] = Field(default_factory=dict, description="per-message rates, Hz (mavlink, nmea)")
    system_id: int = Field(1, ge=1, le=255)
    component_id: int | None = Field(None, ge=0, le=255, description="MAVLink component (default 197)")
    odometry_frame: Literal["LOCAL_NED", "LOCAL_FRD"] = "LOCAL_NED"
    per_frame: bool = Field(False, description="MAVLink: one datagram per frame instead of per epoch")
    talker: str = "GN"
    heading_talker: str = "IN"
    nsats: int | None = None
    hdop: float | None = None

    @field_validator("to")
    @classmethod
    def _to(cls, v):
        parse_endpoint(v, what="destination")
        return v


class ServerSection(BaseModel):
    """``[server]`` table of the serve TOML."""

    model_config = ConfigDict(extra="forbid")
    listen: str = Field(f"127.0.0.1:{DEFAULT_LISTEN_PORT}", description="sensor-bus input, udp:HOST:PORT")
    max_datagram: int = Field(1472, ge=22, le=65507, description="larger datagrams are refused, bytes")
    rcvbuf: int = Field(4 << 20, ge=0, description="SO_RCVBUF requested, bytes (0 = system default)")
    hold_ms: float = Field(20.0, gt=0.0, description="longest wait of a decoded IMU packet for the chain, ms")
    coalesce: bool = Field(True, description="sleep until shortly before the next epoch is due instead "
                           "of waking up for every datagram (saves CPU at 1 kHz)")
    coalesce_guard_ms: float = Field(3.0, ge=0.0, description="wake up this long before the next epoch-"
                                     "closing datagram is expected (on the sender's schedule), ms")
    batch_packets: int = Field(0, ge=0, description="step the chain at the latest after this many IMU "
                               "packets (0 = the samples of one epoch, n)")
    step_with_outputs: bool = Field(True, description="step the chain at the epochs an output is due: an "
                                    "epoch for which no destination sends anything waits for the next one "
                                    "(at most max_defer_epochs); the solution is the same, fewer chain calls")
    max_defer_epochs: int = Field(9, ge=0, description="most epochs that wait for the next step (0 = step "
                                  "at every epoch)")
    log_interval_s: float = Field(1.0, gt=0.0, description="health log line period, s")
    aux_max_age_s: float = Field(1.0, ge=0.0, description="a slow-sensor sample arriving after its epoch "
                                 "was processed is put on the next epoch if at most this old, else dropped")
    aided_timeout_s: float = Field(2.0, gt=0.0, description="*_AIDED status bits: an update of the aid "
                                   "accepted by the filter within this time, s")
    display_hold_s: float = Field(0.2, ge=0.0, description="barometer reading held for the outputs, s")
    simulated: bool = Field(False, description="set the SIMULATED status bit (emulated sensor unit)")
    max_unit_time_s: float = Field(3.2e8, gt=0.0, description="packets whose unit clock t_us exceeds this "
                                   "(about 10 years) are dropped as implausible, s")
    confirm_packets: int = Field(bus.CONFIRM_PACKETS, ge=1, le=100_000, description="IMU frames of a new "
                                 "stream (a restart, or a jump beyond gap_max / dt_max_s) needed in sequence "
                                 "to confirm it; one frame never changes the stream")
    confirm_packets_slow: int = Field(bus.CONFIRM_PACKETS_SLOW, ge=1, le=10_000, description="frames of a "
                                      "new slow-sensor stream needed to confirm it")
    confirm_s: float = Field(bus.CONFIRM_S, ge=0.0, le=60.0, description="unit-clock span a new stream must "
                             "cover, and wall-clock silence of the current one, before it is confirmed, s")
    gap_max: int = Field(bus.GAP_MAX, ge=0, le=2**31 - 1, description="largest forward sequence jump "
                         "accepted from one frame (counted as lost packets), packets")
    dt_max_s: float = Field(bus.DT_MAX_S, gt=0.0, description="largest forward unit-clock step accepted "
                            "from one frame, s")
    auth_key: str | None = Field(None, description="authenticated frames only (docs/wire-formats.md): the "
                                 "shared key, 32 to 128 hex digits (16 to 64 bytes); None = off")

    @field_validator("auth_key")
    @classmethod
    def _key(cls, v):
        if v is None:
            return v
        try:
            key = bytes.fromhex(v)
        except ValueError:
            raise ValueError("auth_key: expected hex digits") from None
        if not 16 <= len(key) <= 64:
            raise ValueError(f"auth_key: {len(key)} bytes, 16 to 64 expected")
        return v
    utc: Literal["host"] | float = Field("host", description="UTC of the NMEA sentences: 'host' = the "
                                         "host clock at the first epoch, or POSIX seconds of t = 0")
    gc_freeze: bool = Field(True, description="freeze the objects that exist when serving starts "
                            "(gc.freeze): full garbage collections then skip them instead of "
                            "stalling the loop for ~100 ms every few seconds")
    nice: int | None = Field(None, ge=-20, le=19, description="nice value the service sets for itself "
                             "when it starts serving (lower = higher CPU priority against other work on "
                             "the host; below the current value needs CAP_SYS_NICE: refused → logged, "
                             "not fatal); None = unchanged")
    realtime_priority: int | None = Field(None, ge=1, le=99, description="run the service under the "
                                          "SCHED_FIFO real-time policy at this priority (1-99) when it "
                                          "starts serving: it then preempts every normal process of the "
                                          "host when a datagram arrives (needs CAP_SYS_NICE or an "
                                          "RLIMIT_RTPRIO allowance: refused → logged, not fatal; Linux "
                                          "only); None = the normal policy")
    cpu_latency_us: int | None = Field(None, ge=0, le=2_000_000_000, description="CPU wake-up latency "
                                       "the service requests while it serves (Linux PM QoS, "
                                       "/dev/cpu_dma_latency): idle CPUs then stay out of sleep states "
                                       "slower to leave than this, µs. 0 = idle CPUs poll instead of "
                                       "halting: the lowest latency, but an idle CPU is kept running "
                                       "(power; on a virtual machine the host's core is not given away). "
                                       "Needs write access to /dev/cpu_dma_latency (root): refused → "
                                       "logged, not fatal; released when the service stops. None = no "
                                       "request")


class ServeConfig(BaseModel):
    """The whole serve TOML: [server], [[outputs]], and the sensor block like a log
    sidecar: [geometry], [initial], [nav] (``shared/CONVENTIONS.md``)."""

    model_config = ConfigDict(extra="allow")
    server: ServerSection = Field(default_factory=ServerSection)
    outputs: list[DestinationConfig] = Field(default_factory=list)
    geometry: dict[str, Any] = Field(default_factory=dict)
    initial: dict[str, Any] | None = None
    nav: dict[str, Any] = Field(default_factory=dict)


def load_serve_config(path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> ServeConfig:
    """Read and validate a serve TOML (or none: defaults), then apply ``overrides``
    (``{"server": {...}, "outputs": [...extra destinations], "geometry": {...},
    "initial": {...}, "nav": {...}}``; tables are merged key by key, outputs appended)."""
    from redins.core.config import load_toml, validate

    raw: dict[str, Any] = load_toml(path) if path is not None else {}
    src = str(path) if path is not None else "<command line>"
    for section, values in (overrides or {}).items():
        if section == "outputs":
            raw["outputs"] = list(raw.get("outputs", [])) + list(values)
            continue
        values = {k: v for k, v in (values or {}).items() if v is not None}
        if values:
            raw.setdefault(section, {}).update(values)
    cfg = validate(ServeConfig, raw, src)
    cfg.__dict__["source"] = src
    return cfg


# --------------------------------------------------------------------------------------
# counters
# --------------------------------------------------------------------------------------
@dataclass
class ServerStats:
    """Counters of the server since its start (the sensor-bus decoder's own counters are
    in :attr:`NavServer.bus_stats`)."""

    datagrams: int = 0
    """datagrams handed to :meth:`NavServer.handle_datagram`"""
    bytes: int = 0
    oversize_datagrams: int = 0
    """refused: longer than ``max_datagram`` (not decoded)"""
    empty_datagrams: int = 0
    """datagrams that delivered no packet (every byte rejected, or only duplicates/late)"""
    imu_packets: int = 0
    baro_packets: int = 0
    mag_packets: int = 0
    gnss_packets: int = 0
    airspeed_packets: int = 0
    aux_late: int = 0
    """slow-sensor samples that arrived after their epoch was processed (put on the next)"""
    aux_stale: int = 0
    """slow-sensor samples dropped: too old, or from before a sensor-unit restart"""
    aux_invalid: int = 0
    """slow-sensor samples dropped: fault status bit, no 3D fix, or values out of range"""
    bad_time: int = 0
    """packets dropped here for an implausible unit clock (the decoder drops them first: its
    ``bad_time``, with ``out_of_range``, ``replayed``, ``implausible``, ``confirming``)"""
    aux_resync: int = 0
    """slow streams re-synchronised after restarts that did not match the IMU stream's"""
    chain_calls: int = 0
    epochs: int = 0
    input_gap_epochs: int = 0
    """epochs flagged INPUT_GAP (missing ADC samples bridged by the preprocessor)"""
    restarts_seen: int = 0
    """sensor-unit restarts handled (IMU stream restarted: time base re-anchored)"""
    nav_sent: int = 0
    mavlink_sent: int = 0
    nmea_sent: int = 0
    send_errors: int = 0
    chain_errors: int = 0
    """exceptions inside the chain or the encoders (logged; the pending input is dropped)"""
    handler_errors: int = 0
    """exceptions anywhere else in the datagram handler (logged; should stay 0)"""
    wakeups: int = 0
    """socket reads (each drains every datagram queued)"""
    naps: int = 0
    """coalescing sleeps until shortly before the next epoch"""

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


class _Latency:
    """Ring of arrival → output latencies (µs)."""

    def __init__(self, n: int = 1 << 16):
        self.buf = np.zeros(n)
        self.n = 0
        self.mark = 0

    def add(self, us: float) -> None:
        self.buf[self.n % self.buf.shape[0]] = us
        self.n += 1

    def window(self, since: int) -> np.ndarray:
        k = min(self.n - since, self.buf.shape[0])
        if k <= 0:
            return self.buf[:0]
        idx = np.arange(self.n - k, self.n) % self.buf.shape[0]
        return self.buf[idx]

    def percentiles(self, since: int = 0) -> tuple[float, float, float]:
        w = self.window(since)
        if not w.size:
            return math.nan, math.nan, math.nan
        p50, p99 = np.percentile(w, [50, 99])
        return float(p50), float(p99), float(w.max())


class _SlowBuffer:
    """Pending samples of one slow sensor: time (s), restart generation, values (k, C)."""

    def __init__(self, width: int):
        self.width = width
        self.t = np.zeros(0)
        self.gen = np.zeros(0, np.int64)
        self.vals = np.zeros((0, width))
        self._parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []

    def add(self, t: np.ndarray, gen: np.ndarray, vals: np.ndarray) -> None:
        if t.shape[0]:
            self._parts.append((t, gen, vals))

    def consolidate(self) -> None:
        if self._parts:
            self.t = np.concatenate([self.t] + [p[0] for p in self._parts])
            self.gen = np.concatenate([self.gen] + [p[1] for p in self._parts])
            self.vals = np.concatenate([self.vals] + [p[2] for p in self._parts])
            self._parts = []

    def keep(self, mask: np.ndarray) -> None:
        self.t, self.gen, self.vals = self.t[mask], self.gen[mask], self.vals[mask]

    def __len__(self) -> int:
        n = int(self.t.shape[0])
        if self._parts:
            n += sum(p[0].shape[0] for p in self._parts)
        return n


# --------------------------------------------------------------------------------------
# destinations
# --------------------------------------------------------------------------------------
class _Destination:
    """One output: an encoder state and where its bytes go (a UDP address or, for tests
    and embedding, a callable sink)."""

    def __init__(self, cfg: DestinationConfig, send: Callable[[bytes, tuple], None], addr, simulated: bool):
        from redins.outputs import RateScheduler

        self.cfg, self.kind, self.addr, self._send = cfg, cfg.kind, addr, send
        self.sent = 0
        self.bytes = 0
        self.seq = 0
        if cfg.kind == "nav":
            rate = math.inf if cfg.rate_hz is None else cfg.rate_hz
            self.sched = RateScheduler({"NAV": rate})
        elif cfg.kind == "mavlink":
            from redins.outputs.mavlink import DEFAULT_COMPONENT_ID, MavlinkOutput

            comp = DEFAULT_COMPONENT_ID if cfg.component_id is None else cfg.component_id
            self.enc = MavlinkOutput(cfg.system_id, comp, rates=cfg.rates, odometry_frame=cfg.odometry_frame,
                                     gnss_present=True)
        else:
            from redins.outputs.nmea import NmeaOutput

            self.enc = NmeaOutput(cfg.talker, cfg.heading_talker, rates=cfg.rates, nsats=cfg.nsats, hdop=cfg.hdop)

    def due_by(self, t: float) -> bool:
        """Would this destination send anything for an epoch at time ≤ t (s)? (A look
        ahead: nothing changes.)"""
        sched = self.sched if self.kind == "nav" else self.enc.scheduler
        return sched.any_due_by(t)

    def datagrams(self, ep, encode_nav, f32_ok: bool = False) -> list[bytes]:
        """The datagrams this destination sends for epoch ``ep`` (may be empty).
        ``f32_ok``: every value of ``ep`` is known to be within the float32 range."""
        if self.kind == "nav":
            if not self.sched.due(ep.t):
                return []
            pk = encode_nav(ep, self.seq)
            self.seq = (self.seq + 1) & 0xFFFFFFFF
            return [pk]
        if self.kind == "mavlink":
            if not f32_ok:
                ep = _float32_safe(ep)
            if self.cfg.per_frame:
                return [f for _, f in self.enc.frames(ep)]
            b = self.enc.update(ep)
            return [b] if b else []
        b = self.enc.update(ep)
        return [b] if b else []


_F32_MAX = float(np.finfo(np.float32).max)
_AIDED_BITS = (("gnss", _B.GNSS_AIDED), ("baro", _B.BARO_AIDED), ("mag", _B.MAG_AIDED),
               ("airspeed", _B.AIRSPEED_AIDED))
_SIGMA_NAMES = ("sigma_n", "sigma_e", "sigma_d", "sigma_vn", "sigma_ve", "sigma_vd", "sigma_roll", "sigma_pitch",
                "sigma_heading")
# one epoch's values as a row (NavServer._publish): lat lon alt, vel 3, q 4 (0-9), euler 10-12, omega_b
# 13-15, f_b 16-18, sigma_pos 19-21, sigma_vel 22-24, sigma_att 25-27, alt_baro 28, baro_p 29, baro_t 30
_V_SATT = slice(25, 28)
_V_F32 = np.array([28, *range(3, 28), 29, 30])  # the binary packet's float32 fields, in its order
_V_F32CHECK = np.array([*range(2, 10), *range(13, 31)])  # what MAVLink packs as float32
_V_F32_L = _V_F32.tolist()
_V_F32CHECK_L = _V_F32CHECK.tolist()

_F32_FIELDS = ("vel_ned", "q", "euler", "omega_b", "f_b", "sigma_pos", "sigma_vel", "sigma_att")


def _float32_safe(ep):
    """The epoch with every value beyond the float32 range set to NaN ("not available"):
    pymavlink cannot pack such a value into a float field (a diverged solution fed with
    garbage must not stop the MAVLink output). Returns ``ep`` itself when nothing is out
    of range (the normal case)."""
    bad = any(np.any(np.abs(getattr(ep, f)) > _F32_MAX) for f in _F32_FIELDS) or any(
        abs(v) > _F32_MAX for v in (ep.alt_baro, ep.baro_p, ep.baro_t, ep.alt) if math.isfinite(v) or math.isinf(v))
    if not bad:
        return ep
    import copy

    e = copy.copy(ep)
    for f in _F32_FIELDS:
        a = getattr(ep, f).copy()
        a[np.abs(a) > _F32_MAX] = np.nan
        setattr(e, f, a)
    for f in ("alt_baro", "baro_p", "baro_t", "alt"):
        if abs(getattr(e, f)) > _F32_MAX:
            setattr(e, f, math.nan)
    return e


# --------------------------------------------------------------------------------------
# the server
# --------------------------------------------------------------------------------------
class NavServer:
    """The navigation computer: sensor-bus datagrams in, navigation outputs out.

    Args:
        config: a :class:`ServeConfig` (see :func:`load_serve_config`).
        sinks: optional extra destinations without sockets, ``[(kind, callable(bytes))]``
            with kind "nav" | "mavlink" | "nmea" (default rates) or a
            :class:`DestinationConfig` — for tests and embedding.
        clock_ns: the clock of arrival/send times (default ``time.time_ns``, the clock of
            the kernel's receive timestamps).
    """

    def __init__(self, config: ServeConfig | None = None, sinks=None, clock_ns: Callable[[], int] = time.time_ns):
        from redins.geometry import axes as geometry
        from redins.nav.chain import ChainConfig, initial_from_degrees, _n_avg
        from redins.nav.fusion import ls_fuse
        from redins.io.logio import InitialSection
        from redins.core.config import validate

        self.cfg = config or ServeConfig()
        src = getattr(self.cfg, "source", "<serve config>")
        sv = self.cfg.server
        self.realtime = False  # running under SCHED_FIFO (set when serving starts)
        self._qos_fd: int | None = None  # the PM QoS request held while serving (cpu_latency_us)
        self.cpu_latency_held_us: int | None = None  # the request obtained (kept after release)
        self.sv = sv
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
        self.chain = _realtime_chain_class()(self.h_gyro, self.h_accel, self.mount, init, ccfg)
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
        self.stats = ServerStats()
        self.latency = _Latency()  # arrival → first output datagram of the epoch, µs
        self.latency_all = _Latency()  # arrival → last output datagram of the epoch, µs
        self.clock_ns = clock_ns
        self.batch = sv.batch_packets or self.n_avg
        self._max_us = int(sv.max_unit_time_s * 1e6)
        from redins.core.baro import pressure_range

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
            dc = kind if isinstance(kind, DestinationConfig) else DestinationConfig(kind=kind, to="udp:127.0.0.1:0")
            self.destinations.append(_Destination(dc, lambda b, _a, fn=fn: fn(b), None, sv.simulated))
        # binary packets first: they are the latency-critical output
        self.destinations.sort(key=lambda d: d.kind != "nav")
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

    # ---- destinations ----------------------------------------------------------------
    def add_destination(self, d: DestinationConfig | str, kind: str | None = None) -> None:
        """Add a UDP destination (a :class:`DestinationConfig` or ``udp:HOST:PORT`` + kind)."""
        if isinstance(d, str):
            d = DestinationConfig(kind=kind, to=d)
        addr = parse_endpoint(d.to, what="destination")
        if self._out_sock is None:
            fam = socket.AF_INET6 if ":" in addr[0] else socket.AF_INET
            self._out_sock = socket.socket(fam, socket.SOCK_DGRAM)
            self._out_sock.setblocking(False)
        try:
            dest = _Destination(d, self._sendto, addr, self.sv.simulated)
        except ValueError as exc:  # e.g. an unknown message name in the rates
            raise ConfigError(f"outputs: {d.kind} → {d.to}: {exc}") from None
        self.destinations.append(dest)

    def _sendto(self, data: bytes, addr) -> None:
        try:
            self._out_sock.sendto(data, addr)
        except (BlockingIOError, InterruptedError):
            self.stats.send_errors += 1
        except OSError as exc:  # e.g. ECONNREFUSED reported from an earlier datagram
            self.stats.send_errors += 1
            if exc.errno not in (errno.ECONNREFUSED, errno.ENETUNREACH, errno.EHOSTUNREACH):
                self._log_error("send", exc)

    # ---- counters --------------------------------------------------------------------
    @property
    def bus_stats(self) -> bus.BusStats:
        return self.decoder.stats

    def health(self) -> dict[str, int]:
        """Published health counters: the bus decoder's, with refused oversize datagrams
        added to ``bad_other``."""
        h = self.decoder.health_counts()
        h["bad_other"] += self.stats.oversize_datagrams
        return h

    def _rejects_text(self) -> str:
        """' | rejected gnss_pos 3/120 …': each filter aid's rejects of its samples since
        the start (empty before the filter exists)."""
        ekf = getattr(getattr(self, "chain", None), "ekf", None)
        if ekf is None:
            return ""
        parts = [f"{a} {r}/{u + r}" for a, (u, r) in ekf.counts.items() if u + r]
        return (" | rejected " + " ".join(parts)) if parts else ""

    def snapshot(self) -> dict[str, Any]:
        """All counters as one JSON-able dict (server, bus, latency)."""
        p50, p99, pmax = self.latency.percentiles()
        a50, a99, amax = self.latency_all.percentiles()
        bs = asdict(self.decoder.stats)
        return {"server": self.stats.as_dict(), "bus": bs, "health": self.health(),
                "latency_us": {"n": self.latency.n, "p50": p50, "p99": p99, "max": pmax},
                "latency_all_us": {"n": self.latency_all.n, "p50": a50, "p99": a99, "max": amax},
                "status": self._status_bits,
                "cpu_latency_request_us": self.cpu_latency_held_us,
                "destinations": [{"kind": d.kind, "to": d.cfg.to, "sent": d.sent, "bytes": d.bytes}
                                 for d in self.destinations]}

    def _log_error(self, where: str, exc: BaseException) -> None:
        if self._err_logged < 20:
            log.error("%s: %s: %s", where, type(exc).__name__, exc, exc_info=self._err_logged < 3)
            self._err_logged += 1
            if self._err_logged == 20:
                log.error("further errors are counted, not logged")

    # ---- the per-datagram entry point ------------------------------------------------
    def handle_datagram(self, data, arrival_ns: int | None = None, process: bool = True) -> int:
        """Handle one UDP datagram of sensor-bus packets. Never raises.

        Oversize datagrams are refused; the rest goes through the bus decoder (every
        rejected byte and sequence defect counted in :attr:`bus_stats`); delivered
        packets are buffered and the chain is stepped when an epoch is due (unless
        ``process`` is false: then :meth:`step` does it). Returns the number of packets
        delivered."""
        st = self.stats
        try:
            if self._dfr_starts:  # datagrams read before this one come first
                self._flush_deferred()
            n = len(data)
            st.datagrams += 1
            st.bytes += n
            if n > self.sv.max_datagram:
                st.oversize_datagrams += 1
                return 0
            now = self.clock_ns() if arrival_ns is None else int(arrival_ns)
            # the wall-clock part of the session rules needs a true arrival time; without
            # one (offline feeding) the frames alone decide, deterministically
            blk = self.decoder.feed_datagram(data, None if arrival_ns is None else now)
            k = self._take_block(blk, now)
            if k == 0:
                st.empty_datagrams += 1
                return 0
            if process and self._step_due(now):
                self.step(now)
            return k
        except Exception as exc:  # never stop the service on input
            st.handler_errors += 1
            self._log_error("datagram handler", exc)
            return 0

    def _take_block(self, blk, now: int) -> int:
        """Buffer the packets of a decoded block (slow samples converted, IMU packets
        pending for the chain); returns the number of packets."""
        imu = blk.imu
        n_imu = imu.seq.shape[0]
        slow = len(blk.baro) + len(blk.mag) + len(blk.gnss) + len(blk.airspeed)
        if slow:
            self._buffer_slow(blk)
        if n_imu:
            if int(imu.t_us[0] if n_imu == 1 else imu.t_us.max()) > self._max_us:
                ok = imu.t_us <= np.uint64(self._max_us)
                self.stats.bad_time += int(n_imu - np.count_nonzero(ok))
                imu = _select_imu(imu, ok)
            if len(imu):
                self.stats.imu_packets += len(imu)
                self._last_seq = int(imu.seq[-1])
                self._add_imu(imu, now)
        return n_imu + slow

    def _deferrable(self, view, nbytes: int) -> bool:
        """Can this datagram wait, undecoded, for the next one? Only a datagram of exactly
        one IMU frame whose sequence number and ADC counter follow the last IMU packet's
        by one and whose counter is not the last of an epoch: if it is intact, it is
        delivered (no gap, duplicate or restart) and does not close an epoch, so decoding
        it later, together with the datagram that does, gives the same packets, counters
        and steps. Anything else (a damaged frame included) is decoded at once."""
        if nbytes != self._imu_frame or self._c_raw is None or self._last_seq is None:
            return False
        if view[:6] != self._imu_head:
            return False  # (an authenticated frame's head says version 2 and its size includes the tag)
        seq = int.from_bytes(view[6:10], "little")
        cnt = int.from_bytes(view[20:24], "little")
        if self._dfr_starts:
            pseq, pcnt = self._dfr_seq, self._dfr_cnt
        else:
            pseq, pcnt = self._last_seq, self._c_raw
        if seq != (pseq + 1) & 0xFFFFFFFF or cnt != (pcnt + 1) & 0xFFFFFFFF:
            return False
        rel = self._c_unw + len(self._dfr_starts) + 1 - self._anchor
        closer = rel % self.n_avg == self.n_avg - 1
        if closer and not self._may_wait(int.from_bytes(view[10:18], "little"), self._dfr_closers):
            return False
        if closer:
            self._dfr_closers += 1
        self._dfr_seq, self._dfr_cnt = seq, cnt
        return True

    def _flush_deferred(self, stop: int | None = None, arrival: int | None = None) -> int:
        """Decode the deferred datagrams (and the one read after them, ending at byte
        ``stop`` of the receive buffer, arrived at ``arrival``) in one call and buffer
        their packets. Returns the packets of the last datagram."""
        starts, stops = self._dfr_starts, self._dfr_stops
        nd0 = len(starts)
        if stop is not None:
            starts.append(self._dfr_end)
            stops.append(stop)
        now = arrival if arrival is not None else self._dfr_last
        self._dfr_starts, self._dfr_stops, self._dfr_end, self._dfr_last = [], [], 0, None
        self._dfr_closers = 0
        self._pending_n -= nd0  # counted as pending while deferred; decoded below
        st = self.stats
        nd = len(starts)
        st.datagrams += nd
        st.bytes += stops[-1] - starts[0]  # back to back in the buffer
        if nd == 1:
            blk = self.decoder.feed_datagram(self._rx_np[starts[0]:stops[0]], now)
            counts = [len(blk)]
        else:
            blk, counts = self.decoder.feed_datagrams(self._rx_np, starts, stops, now)
            counts = counts.tolist()
        st.empty_datagrams += counts.count(0)
        self._take_block(blk, now)
        if not self._pending_n:
            self._pending_since = None
        return counts[-1]

    def _step_due(self, now: int) -> bool:
        if not self._pending_n:  # (deferred datagrams included)
            return False
        if self._due or self._pending_n >= self.batch * (1 + self._n_deferred + self._dfr_closers):
            return True
        return self._pending_since is not None and now - self._pending_since >= self.hold_ns

    def _may_wait(self, t_us: int, ahead: int = 0) -> bool:
        """May the epoch closed by the sample at unit time t_us wait for the next one? Only
        if no destination would send anything for it (its time, the time of its last
        sample, with half an epoch of tolerance) and fewer than ``max_defer_epochs`` wait
        already (``ahead``: closers read but not decoded yet). Decides only when the chain
        is called, never what it computes."""
        if self._n_deferred + ahead >= self._max_defer:
            return False
        t = t_us * 1e-6 + self._half_epoch_s
        for d in self.destinations:
            if d.due_by(t):
                return False
        return True

    def _add_imu(self, imu, now: int) -> None:
        """Buffer decoded IMU packets; mark a step as due when they close an epoch.

        The epoch grid is the preprocessor's (epoch j = ADC counters anchor + j·n …
        anchor + (j+1)·n − 1, anchored at the first sample and at a restart): an epoch is
        closed by its last sample or by a sample of a later epoch (its last one was lost).
        This only decides *when* the chain is called; a wrong guess (e.g. after the
        preprocessor re-anchored on a long gap) costs at most ``batch_packets`` samples
        of latency, never a different result."""
        n = self.n_avg
        k = len(imu)
        if k <= 32 and self._c_raw is not None and not imu.restart.any():
            # a few packets (1 kHz: one per datagram; or one epoch's): the same arithmetic
            # on Python ints, cheaper than the array version below at this size
            c_raw, c_unw, anchor = self._c_raw, self._c_unw, self._anchor
            last_idx, last_closer = self._last_idx, self._last_closer
            due = False
            waited = False
            for j, raw1 in enumerate(imu.counter.tolist()):
                d1 = (raw1 - c_raw) % _U32
                if d1 >= _U32 // 2:
                    d1 -= _U32
                c_raw, c_unw = raw1, c_unw + d1
                rel1 = c_unw - anchor
                idx1, closer1 = rel1 // n, rel1 % n == n - 1
                if idx1 > last_idx and not last_closer:
                    due = True  # the last sample of an epoch was lost: step now
                elif closer1 and not due:
                    if self._may_wait(int(imu.t_us[j])):
                        self._n_deferred += 1
                        waited = True
                    else:
                        due = True
                last_idx, last_closer = idx1, closer1
            self._c_raw, self._c_unw = c_raw, c_unw
            self._last_idx, self._last_closer = last_idx, last_closer
            if due:
                self._due = True
                self._trigger_arrival = now
            self._pending.append(imu)
            self._pending_n += k
            if self._pending_since is None or (waited and not due):
                # an epoch that waits restarts the hold: it is the next epoch's packets
                # that are waited for
                self._pending_since = now
            return
        raw = imu.counter.astype(np.int64)
        rst = np.flatnonzero(imu.restart)
        if self._c_raw is None or rst.size:
            a = int(rst[-1]) if rst.size else 0
            raw = raw[a:]
            self._c_raw, self._c_unw = int(raw[0]), int(raw[0])
            self._anchor = int(raw[0])
            self._last_idx, self._last_closer = 0, False
            first = raw[:1] - raw[0]  # the first sample after (re)anchoring opens epoch 0
            d = np.concatenate([first, np.diff(raw)])
        else:
            d = np.diff(np.concatenate([[self._c_raw], raw]))
        d = d % _U32
        d = np.where(d >= _U32 // 2, d - _U32, d)  # steps back (duplicates) are negative
        c = self._c_unw + np.cumsum(d)
        self._c_raw, self._c_unw = int(raw[-1]), int(c[-1])
        rel = c - self._anchor
        idx = rel // n
        closer = rel % n == n - 1
        prev_idx = np.concatenate([[self._last_idx], idx[:-1]])
        prev_closed = np.concatenate([[self._last_closer], closer[:-1]])
        if np.any(closer) or np.any((idx > prev_idx) & ~prev_closed):
            self._due = True
            self._trigger_arrival = now
        self._last_idx, self._last_closer = int(idx[-1]), bool(closer[-1])
        self._pending.append(imu)
        self._pending_n += len(imu)
        if self._pending_since is None:
            self._pending_since = now

    def _buffer_slow(self, blk) -> None:
        """Convert the slow packets of a datagram to the chain's aux units and buffer
        them with the restart generation of their stream."""
        st = self.stats
        for ptype, pk in ((bus.PT_BARO, blk.baro), (bus.PT_MAG, blk.mag), (bus.PT_GNSS, blk.gnss),
                          (bus.PT_AIRSPEED, blk.airspeed)):
            m = len(pk)
            if not m:
                continue
            aid = _AID_OF_TYPE[ptype]
            setattr(st, f"{aid}_packets", getattr(st, f"{aid}_packets") + m)
            if int(pk.t_us.max()) > self._max_us:
                okt = pk.t_us <= np.uint64(self._max_us)
                st.bad_time += int(m - np.count_nonzero(okt))
                pk = type(pk)(**{f.name: getattr(pk, f.name)[okt] for f in fields(pk)})
                m = len(pk)
                if not m:
                    continue
            # restart generation of each sample: +1 from each packet flagged restart on
            gen = self._slow_gen[aid] + np.cumsum(pk.restart.astype(np.int64))
            self._slow_gen[aid] = int(gen[-1])
            t = pk.t_us.astype(np.float64) * 1e-6
            if ptype == bus.PT_BARO:
                vals = np.column_stack([pk.pressure, pk.temperature])
                lo, hi = self._p_range
                ok = ((pk.status & 1) == 0) & (pk.pressure > lo) & (pk.pressure < hi)
            elif ptype == bus.PT_MAG:
                # nT, instrument frame → µT, body FRD (the mounting of the sensor block)
                vals = (pk.field @ self.mount.T) * 1e-3
                ok = ((pk.status & 1) == 0) & (np.abs(pk.field).max(axis=1) <= _MAG_MAX_NT)
            elif ptype == bus.PT_GNSS:
                vals = np.column_stack([pk.lat, pk.lon, pk.alt, pk.vel])
                ok = ((pk.fix_type >= 3) & (np.abs(pk.lat) <= 90.0) & (np.abs(pk.lon) <= 180.0)
                      & (pk.alt >= _ALT_RANGE_M[0]) & (pk.alt <= _ALT_RANGE_M[1])
                      & (np.abs(pk.vel).max(axis=1) <= _SPEED_MAX_MPS))
            else:
                vals = pk.tas.reshape(-1, 1)
                ok = ((pk.status & 1) == 0) & (np.abs(pk.tas) <= _AIRSPEED_MAX_MPS)
            if aid not in self.aids:
                continue
            bad = int(m - np.count_nonzero(ok))
            if bad:
                st.aux_invalid += bad
            if bad < m:
                self._slow[aid].add(t[ok], gen[ok], vals[ok])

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

    def _place_aux(self, t_ep: np.ndarray) -> dict[str, np.ndarray]:
        """The slow sensors on these epochs (called by the chain with the epochs the
        preprocessor produced): per epoch the latest sample with t_prev < t ≤ t_epoch,
        NaN elsewhere. A sample that arrived after its epoch was processed goes on the
        first epoch if at most ``aux_max_age_s`` old, else it is dropped (stale); so is a
        sample from before a sensor-unit restart. Samples ahead of the epochs wait."""
        m = t_ep.shape[0]
        # one NaN block, a row per column (the rows are written below, each on its own)
        out = dict(zip(self.aux_cols, np.full((len(self.aux_cols), m), np.nan)))
        self._placed = {}
        if not m:
            return out
        t_prev = self._t_last if self._t_last is not None else -math.inf
        gen = self._imu_gen
        max_age = self.sv.aux_max_age_s
        for aid in self.aids:
            buf = self._slow[aid]
            if not len(buf):
                continue
            buf.consolidate()
            if buf.t.shape[0] == 1:
                # one sample waiting (the normal case): the rules below on scalars
                ts0 = float(buf.t[0])
                if int(buf.gen[0]) - self._gen_off[aid] == gen and t_prev < ts0 <= t_ep[-1] + _FUTURE_S:
                    k0 = int(np.searchsorted(t_ep, ts0, side="left"))
                    if k0 < m:
                        vals = buf.vals.copy()
                        for j, col in enumerate(AUX_COLUMNS[aid]):
                            out[col][k0] = vals[0, j]
                        self._placed[aid] = (np.array([k0], np.int64), vals)
                        self._mismatch[aid] = 0
                        buf.keep(np.zeros(1, bool))
                    continue  # else: ahead of these epochs, it waits
            g = buf.gen - self._gen_off[aid]
            ts = buf.t
            older, newer = g < gen, g > gen
            cur = ~(older | newer)
            late = cur & (ts <= t_prev)
            stale = older | (late & (t_prev - ts > max_age)) | (cur & (ts > t_ep[-1] + _FUTURE_S))
            late &= ~stale
            k = np.searchsorted(t_ep, ts, side="left")
            k = np.where(late, 0, k)
            use = cur & ~stale & (k < m)
            n_stale = int(np.count_nonzero(stale))
            self.stats.aux_stale += n_stale
            self.stats.aux_late += int(np.count_nonzero(late))
            idx = np.flatnonzero(use)
            if idx.size:
                # the latest sample of each epoch: sort by (epoch, time, arrival), keep the last
                order = idx[np.lexsort((idx, ts[idx], k[idx]))]
                kk = k[order]
                last = np.flatnonzero(np.append(kk[1:] != kk[:-1], True))
                sel, ke = order[last], kk[last]
                vals = buf.vals[sel]
                for j, col in enumerate(AUX_COLUMNS[aid]):
                    out[col][ke] = vals[:, j]
                self._placed[aid] = (ke, vals)
                self._mismatch[aid] = 0
            else:
                self._mismatch[aid] += int(np.count_nonzero(older))
            keep = ~(use | stale)
            if np.count_nonzero(keep) > _MAX_WAITING:
                drop = np.flatnonzero(keep)[:-_MAX_WAITING]
                keep[drop] = False
                self.stats.aux_stale += drop.size
            buf.keep(keep)
            # a stream whose restarts do not match the IMU's (a glitch, or a unit that
            # resets only some streams) is re-synchronised instead of starved
            if self._mismatch[aid] >= _RESYNC_AFTER or np.count_nonzero(newer & keep) >= _MAX_WAITING // 2:
                self._gen_off[aid] = self._slow_gen[aid] - gen
                self._mismatch[aid] = 0
                self.stats.aux_resync += 1
        return out

    # ---- outputs -------------------------------------------------------------------------
    def _aided_bits(self, t_end: float) -> int:
        """*_AIDED bits: an update of the aid accepted by the filter (its update counters)
        within ``aided_timeout_s``; in strapdown mode the baro loop counts as baro aiding."""
        chain = self.chain
        bits = 0
        if chain.ekf is not None:
            if self._aid_slots is None:
                from redins.nav.ekf import AIDS, C_UPD

                self._aid_slots = (C_UPD, len(AIDS), [(aid, [AIDS.index(nm) for nm in names]) for aid, names in (
                    ("gnss", ("gnss_pos", "gnss_vel")), ("baro", ("baro",)), ("mag", ("mag",)),
                    ("airspeed", ("airspeed",)))])
            c0, na, slots = self._aid_slots
            cnt = np.asarray(chain.ekf.cnt)[c0:c0 + na].tolist()
            if self._ekf_ref is chain.ekf and self._ekf_cnt is not None:
                prev = self._ekf_cnt
                for aid, ks in slots:
                    if any(cnt[k] > prev[k] for k in ks):
                        self._last_update_t[aid] = t_end
            self._ekf_ref, self._ekf_cnt = chain.ekf, cnt
        elif "baro" in self._placed and chain.cfg.baro_tau is not None:
            self._last_update_t["baro"] = t_end  # strapdown: the baro loop holds the vertical
        to = self.sv.aided_timeout_s
        for aid, bit in _AIDED_BITS:
            if 0.0 <= t_end - self._last_update_t[aid] <= to:
                bits |= bit
        return bits

    def _alarm(self) -> bool:
        b1 = self.chain.block1
        if b1 is None:
            return False
        return bool(b1.fm_g.pending or b1.fm_a.pending)

    def _pinv_of(self, h, key) -> tuple:
        """(h, the mounted LS pseudo-inverse (3, N), its transpose as rows of Python floats)
        of the sensor set ``key`` ('g' or 'a'), derived again when h is replaced."""
        cache = self._pinv.get(key)
        if cache is None or cache[0] is not h:
            from redins.geometry.axes import ls_pinv

            pinv = self.mount @ ls_pinv(h)
            cache = self._pinv[key] = (h, pinv, pinv.T.tolist())
        return cache

    def _fused_body(self, z, bits, h, key) -> np.ndarray:
        """Body-frame (FRD) LS fusion of epoch means z (m, N) without the excluded
        sensors (bit k−1 of ``bits``): the precomputed pseudo-inverse when every sensor
        is in and finite, else :func:`redins.nav.fusion.ls_fuse`."""
        cache = self._pinv_of(h, key)
        if not np.any(bits) and np.isfinite(z).all():
            # column by column in a fixed order (not a matmul, whose BLAS kernel and so
            # its rounding depend on the number of rows): the same bits however many
            # epochs a step holds
            pt = cache[1].T
            out = z[:, :1] * pt[0]
            for j in range(1, z.shape[1]):
                out += z[:, j:j + 1] * pt[j]
            return out
        n = z.shape[1]
        zm = np.where(((np.asarray(bits)[:, None] >> np.arange(n)[None, :]) & 1) != 0, np.nan, z)
        return self._ls_fuse(np.ascontiguousarray(zm), h)[0] @ self.mount.T

    def _values(self, t, nav, ep, ex, fdi):
        """(v (m, 31) every value of each epoch (layout _V_*), the binary packets' float32
        fields (m, 28), per epoch whether every value is within the float32 range)."""
        m = int(t.shape[0])
        # body rate and specific force of the outputs: LS fusion of the epoch means of the
        # sensors not excluded (bit set in fdi), mounted into body FRD (not bias-corrected)
        w_b = self._fused_body(ep.gyro, fdi & 0xFFFF, self.chain.h_gyro, "g")
        f_b = self._fused_body(ep.accel, fdi >> 16, self.chain.h_accel, "a")
        # barometer values for the outputs (held a little: the baro runs slower than epochs)
        alt_b = ex.get("alt_baro")
        alt_b = np.full(m, np.nan) if alt_b is None else np.array(alt_b, dtype=float)
        baro_p = np.full(m, np.nan)
        baro_t = np.full(m, np.nan)
        pl = self._placed.get("baro")
        if pl is not None:
            baro_p[pl[0]], baro_t[pl[0]] = pl[1][:, 0], pl[1][:, 1]
        hold = self.sv.display_hold_s
        for i in range(m):
            ti = float(t[i])
            if math.isfinite(baro_p[i]):
                self._baro_hold = (baro_p[i], baro_t[i], ti)
            elif 0.0 <= ti - self._baro_hold[2] <= hold:
                baro_p[i], baro_t[i] = self._baro_hold[0], self._baro_hold[1]
            if math.isfinite(alt_b[i]):
                self._alt_baro_hold = (alt_b[i], ti)
            elif 0.0 <= ti - self._alt_baro_hold[1] <= hold:
                alt_b[i] = self._alt_baro_hold[0]
        # every value of an epoch in one row (layout _V_*): nav, euler, body rate, specific
        # force, σ position/velocity/attitude, alt_baro, baro_p, baro_t
        v = np.empty((m, 31))
        v[:, :10] = nav[:, :10]
        v[:, 1] = _wrap_lon(v[:, 1])  # the integrated longitude is continuous: ±π at the edge
        for i in range(m):
            v[i, 10:13] = euler_from_q(nav[i, 6:10])
        v[:, 13:16] = w_b
        v[:, 16:19] = f_b
        if all(nm in ex for nm in _SIGMA_NAMES):
            for j, nm in enumerate(_SIGMA_NAMES):
                v[:, 19 + j] = ex[nm]
            v[:, _V_SATT] *= math.pi / 180.0
        else:
            v[:, 19:28] = np.nan
        v[:, 28] = alt_b
        v[:, 29] = baro_p
        v[:, 30] = baro_t
        with np.errstate(invalid="ignore", over="ignore"):
            # epochs with a value beyond the float32 range (a diverged solution): only those
            # go through _float32_safe before the MAVLink encoder (NaN and inf as there)
            f32_ok = (~(np.abs(v[:, _V_F32CHECK]) > _F32_MAX).any(axis=1)).tolist()
            f32 = v[:, _V_F32].astype("<f4")  # the binary packet's float32 fields
        return v, f32, f32_ok

    def _values_one(self, t, nav, ep, ex, fdi0: int):
        """:meth:`_values` of a one-epoch step as Python floats: (the 31 values as a list,
        the binary packet's float32 fields as bytes, [within the float32 range]). The same
        operations in the same order on the same doubles, so the same bits."""
        row = nav[0, :10].tolist()
        row[1] = float(_wrap_lon(row[1]))
        row.extend(euler_from_q(nav[0, 6:10]))
        row.extend(self._fused_body_one(ep.gyro, fdi0 & 0xFFFF, self.chain.h_gyro, "g"))
        row.extend(self._fused_body_one(ep.accel, fdi0 >> 16, self.chain.h_accel, "a"))
        if all(nm in ex for nm in _SIGMA_NAMES):
            sg = [float(ex[nm][0]) for nm in _SIGMA_NAMES]
            k = math.pi / 180.0
            sg[6], sg[7], sg[8] = sg[6] * k, sg[7] * k, sg[8] * k
            row.extend(sg)
        else:
            row.extend([math.nan] * 9)
        # barometer values for the outputs (held a little: the baro runs slower than epochs)
        alt_b = ex.get("alt_baro")
        alt_b = math.nan if alt_b is None else float(alt_b[0])
        bp = bt = math.nan
        pl = self._placed.get("baro")
        if pl is not None and pl[0].shape[0]:
            bp, bt = float(pl[1][-1, 0]), float(pl[1][-1, 1])
        hold = self.sv.display_hold_s
        ti = float(t[0])
        if math.isfinite(bp):
            self._baro_hold = (bp, bt, ti)
        elif 0.0 <= ti - self._baro_hold[2] <= hold:
            bp, bt = float(self._baro_hold[0]), float(self._baro_hold[1])
        if math.isfinite(alt_b):
            self._alt_baro_hold = (alt_b, ti)
        elif 0.0 <= ti - self._alt_baro_hold[1] <= hold:
            alt_b = float(self._alt_baro_hold[0])
        row.append(alt_b)
        row.append(bp)
        row.append(bt)
        ok = True
        for j in _V_F32CHECK_L:
            if abs(row[j]) > _F32_MAX:
                ok = False
                break
        vals = np.array([row[j] for j in _V_F32_L])
        if ok and not any(abs(x) > _F32_MAX for x in row[10:13]):
            f32 = vals.astype("<f4").tobytes()
        else:
            with np.errstate(invalid="ignore", over="ignore"):
                f32 = vals.astype("<f4").tobytes()
        return row, f32, [ok]

    def _fused_body_one(self, z, bits: int, h, key) -> list[float]:
        """:meth:`_fused_body` of one epoch (z (1, N)) as three Python floats: the same
        products and sums in the same order as its column loop."""
        if bits:
            return self._fused_body(z, np.array([bits]), h, key)[0].tolist()
        zl = z[0].tolist()
        for x in zl:
            if not math.isfinite(x):
                return self._fused_body(z, np.zeros(1, np.int64), h, key)[0].tolist()
        pt = self._pinv_of(h, key)[2]
        p0 = pt[0]
        z0 = zl[0]
        o0, o1, o2 = z0 * p0[0], z0 * p0[1], z0 * p0[2]
        for j in range(1, len(zl)):
            zj, pj = zl[j], pt[j]
            o0 += zj * pj[0]
            o1 += zj * pj[1]
            o2 += zj * pj[2]
        return [o0, o1, o2]

    def _publish(self, res, ep, gap, reset, trig_ns) -> None:
        """Epochs → every destination due: per epoch the binary packets first (encoded
        from the epoch's values: they are the latency-critical output), then the
        NavEpoch that MAVLink and NMEA encode. Latency is taken from the arrival of the
        datagram that completed the last epoch to its first output datagram (and to the
        last one)."""
        m = int(res.t.shape[0])
        t = res.t
        t_end = float(t[-1])
        if not self._utc_set:
            # UTC of t = 0 for NMEA: configured, or the host clock at the first epoch
            if self._utc0 is None:
                self._utc0 = time.time() - float(t[0])
            for d in self.destinations:
                if d.kind == "nmea":
                    d.enc.epoch_unix = self._utc0
            self._utc_set = True
        base = self._aided_bits(t_end)
        if self.sv.simulated:
            base |= _B.SIMULATED
        if self._alarm():
            base |= _B.FDI_ALARM
        nav, ex = res.nav, res.extra
        fdi = np.asarray(ex.get("fdi", np.zeros(m, np.int64)), dtype=np.int64)
        if m == 1:  # the usual step: one epoch, the same bits on Python ints
            n0 = nav[0]
            st0 = base
            if math.isfinite(n0[0]) and math.isfinite(n0[6]):
                st0 |= _B.ALIGNED
            if fdi[0] != 0:
                st0 |= _B.DEGRADED
                if fdi[0] & _FDI_UNISOLATED:
                    st0 |= _B.UNISOLATED | _B.FDI_ALARM
            if gap[0]:
                st0 |= _B.INPUT_GAP
            if reset[0]:
                st0 |= _B.RESET
            status = [st0]
        else:
            stat = np.full(m, base, dtype=np.int64)
            stat |= np.where(np.isfinite(nav[:, 0]) & np.isfinite(nav[:, 6]), _B.ALIGNED, 0)
            stat |= np.where(fdi != 0, _B.DEGRADED, 0)
            stat |= np.where(fdi & _FDI_UNISOLATED, _B.UNISOLATED | _B.FDI_ALARM, 0)
            stat |= np.where(gap, _B.INPUT_GAP, 0)
            stat |= np.where(reset, _B.RESET, 0)
            status = stat.tolist()
        self._status_bits = int(status[-1])
        if not self.destinations:
            return
        if m == 1:
            # the usual step: one epoch's values as Python floats, in the order and with the
            # operations of the array version below (the same bits), no per-field arrays
            row, f32_one, f32_ok = self._values_one(t, nav, ep, ex, int(fdi[0]))
            v = f32 = None
        else:
            v, f32, f32_ok = self._values(t, nav, ep, ex, fdi)
        health = self.health()
        hb = health_bytes(health)
        first_ns = None
        st = self.stats
        dest = self.destinations
        e = None
        for i in range(m):
            if v is None:
                ti = max(0.0, float(t[0]))
                lat, lon, alt = row[0], row[1], row[2]
                f32_i = f32_one
            else:
                vi = v[i]
                ti = max(0.0, float(t[i]))
                lat, lon, alt = float(vi[0]), float(vi[1]), float(vi[2])
                f32_i = f32[i].tobytes()
            fdi_i = int(fdi[i]) & 0xFFFFFFFF
            st_i = status[i] & 0xFFFF
            last = i == m - 1
            # binary packets first, straight from the values
            for d in dest:
                if d.kind != "nav":
                    continue
                try:
                    if not d.sched.due(ti):
                        continue
                    pk = nav_frame(d.seq, _t_us(ti), math.nan, lat, lon, alt, st_i, fdi_i, f32_i, hb)
                except Exception as exc:
                    st.chain_errors += 1
                    self._log_error("nav encoder", exc)
                    continue
                d.seq = (d.seq + 1) & 0xFFFFFFFF
                d._send(pk, d.addr)
                d.sent += 1
                d.bytes += len(pk)
                st.nav_sent += 1
                if last and first_ns is None:
                    first_ns = self.clock_ns()
            if v is None:  # after the binary packets: the epoch's arrays for the other encoders
                vi = np.array(row)
            e = NavEpoch.trusted(ti, lat, lon, alt, vi[3:6], vi[6:10], vi[10:13], vi[13:16], vi[16:19],
                                 vi[19:22], vi[22:25], vi[25:28], fdi_i, st_i, health, float(vi[28]),
                                 float(vi[29]), float(vi[30]))
            for d in dest:
                if d.kind == "nav":
                    continue
                try:
                    dgs = d.datagrams(e, None, f32_ok[i])
                except Exception as exc:
                    st.chain_errors += 1
                    self._log_error(f"{d.kind} encoder", exc)
                    continue
                for dg in dgs:
                    d._send(dg, d.addr)
                    d.sent += 1
                    d.bytes += len(dg)
                if dgs:
                    if last and first_ns is None:
                        first_ns = self.clock_ns()
                    if d.kind == "mavlink":
                        st.mavlink_sent += len(dgs)
                    else:
                        st.nmea_sent += len(dgs)
        self.last_epoch = e
        if trig_ns is not None and first_ns is not None:
            self.latency.add((first_ns - trig_ns) * 1e-3)
            self.latency_all.add((self.clock_ns() - trig_ns) * 1e-3)

    # ---- the socket loop -----------------------------------------------------------------
    def bind(self) -> tuple[str, int]:
        """Open the input socket (``[server] listen``); returns the bound (host, port)."""
        host, port = parse_endpoint(self.sv.listen, what="listen address")
        fam = socket.AF_INET6 if ":" in host else socket.AF_INET
        s = socket.socket(fam, socket.SOCK_DGRAM)
        if self.sv.rcvbuf:
            try:
                s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self.sv.rcvbuf)
            except OSError:
                pass
        self._ts = False
        if _SO_TIMESTAMPNS is not None:
            try:
                s.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
                self._ts = self.clock_ns is time.time_ns
            except OSError:
                self._ts = False
        try:
            s.bind((host, port))
        except OSError as exc:
            s.close()
            raise ConfigError(f"listen address '{self.sv.listen}': cannot bind: {exc.strerror or exc}") from None
        s.setblocking(False)
        self._sock = s
        self.address = s.getsockname()[:2]
        return self.address

    def _set_priority(self) -> None:
        """[server] nice, realtime_priority and cpu_latency_us, applied when serving starts
        (refused: logged)."""
        if self.sv.cpu_latency_us is not None and self._qos_fd is None:
            us = int(self.sv.cpu_latency_us)
            try:
                fd = os.open(_PM_QOS_DEVICE, os.O_WRONLY)
                try:
                    os.write(fd, struct.pack("=i", us))  # held while fd stays open (us ≤ 2e9: an s32)
                except OSError:
                    os.close(fd)
                    raise
                self._qos_fd = fd
                self.cpu_latency_held_us = us
                log.info("serve: CPU wake-up latency request %d µs held (%s)", us, _PM_QOS_DEVICE)
            except OSError as exc:
                log.warning("serve: cannot request a CPU wake-up latency of %d µs (%s: %s); idle CPUs "
                            "sleep as the system decides", us, _PM_QOS_DEVICE, exc.strerror or exc)
        if self.sv.nice is not None:
            try:
                os.setpriority(os.PRIO_PROCESS, 0, int(self.sv.nice))
            except (OSError, AttributeError) as exc:
                log.warning("serve: cannot set nice %d (%s); running at nice %d", self.sv.nice,
                            getattr(exc, "strerror", None) or exc, os.getpriority(os.PRIO_PROCESS, 0)
                            if hasattr(os, "getpriority") else 0)
        if self.sv.realtime_priority is not None:
            prio = int(self.sv.realtime_priority)
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
                self.realtime = True
                log.info("serve: running under SCHED_FIFO, priority %d", prio)
            except (OSError, AttributeError) as exc:
                log.warning("serve: cannot run under SCHED_FIFO priority %d (%s); running under the "
                            "normal policy", prio, getattr(exc, "strerror", None) or exc)

    def stop(self) -> None:
        """Ask :meth:`serve_forever` to return (safe from a signal handler or a thread)."""
        self._stop = True

    def close(self) -> None:
        for s in (self._sock, self._out_sock):
            if s is not None:
                s.close()
        self._sock = self._out_sock = None
        if self._qos_fd is not None:  # closing the device releases the latency request
            os.close(self._qos_fd)
            self._qos_fd = None

    def _recv_all(self, buf: bytearray, view: memoryview, limit: int = 256) -> int:
        """Drain the input socket (at most ``limit`` datagrams); returns datagrams read.

        Datagrams that cannot close an epoch (:meth:`_deferrable`) are read back to back
        into ``buf`` and decoded together with the next one that can (or by
        :meth:`step`): one decoder call per epoch instead of one per datagram at 1 kHz.
        ``buf`` holds ``limit`` datagrams of ``max_datagram`` + 1 bytes."""
        s = self._sock
        k = 0
        self._drained = False
        cmsg = socket.CMSG_SPACE(16) if self._ts else 0
        max_dg = self.sv.max_datagram
        size = max_dg + 1
        if self._rx_np is None or self._rx_np.shape[0] != len(buf):
            self._rx_np = np.frombuffer(buf, dtype=np.uint8)
        limit = min(limit, len(buf) // size)
        while k < limit:
            at = self._dfr_end
            if at + size > len(buf):
                self._flush_deferred()
                at = 0
            into = view[at:at + size]
            try:
                if self._ts:
                    nbytes, anc, flags, _addr = s.recvmsg_into([into], cmsg)
                    arr = None
                    for lvl, typ, data in anc:
                        if lvl == _SOL_SOCKET and len(data) >= 16:
                            sec, nsec = _TIMESPEC.unpack_from(data)
                            arr = sec * 1_000_000_000 + nsec
                    if arr is None:
                        arr = self.clock_ns()
                else:
                    nbytes, _addr = s.recvfrom_into(into)
                    flags = 0
                    arr = self.clock_ns()
            except (BlockingIOError, InterruptedError):
                self._drained = True
                break
            except OSError as exc:
                self.stats.handler_errors += 1
                self._log_error("recv", exc)
                break
            k += 1
            if flags & _MSG_TRUNC or nbytes > max_dg:
                # refused unread: count it as the handler would
                self.stats.datagrams += 1
                self.stats.bytes += nbytes
                self.stats.oversize_datagrams += 1
                continue
            closers = self._dfr_closers
            if self._deferrable(into, nbytes):
                self._dfr_starts.append(at)
                self._dfr_stops.append(at + nbytes)
                self._dfr_end = at + nbytes
                self._dfr_last = arr
                self._pending_n += 1
                if self._pending_since is None or self._dfr_closers > closers:
                    self._pending_since = arr  # (an epoch that waits restarts the hold)
                continue
            try:
                self._flush_deferred(at + nbytes, arr)
            except Exception as exc:  # never stop the service on input
                self.stats.handler_errors += 1
                self._log_error("datagram handler", exc)
            if self._due:  # an epoch is complete: publish it before reading further
                break
        return k

    def serve_forever(self, exit_after: float | None = None, idle_exit: float | None = None,
                      stats_path: str | Path | None = None) -> dict[str, Any]:
        """Receive, step and publish until :meth:`stop`, ``exit_after`` seconds, or
        ``idle_exit`` seconds without a datagram (after the first). Returns the final
        counters (:meth:`snapshot`), also written as JSON to ``stats_path``."""
        if self._sock is None:
            self.bind()
        size = self.sv.max_datagram + 1
        buf = bytearray(size * 256)  # _recv_all: up to 256 datagrams back to back
        view = memoryview(buf)
        t_start = time.monotonic()
        next_log = t_start + self.sv.log_interval_s
        last_rx = None
        self._log_state = self._log_marks()
        self._set_priority()
        frozen = False
        if self.sv.gc_freeze and gc.isenabled():
            # the interpreter, numba, pymavlink, the warmed-up chain: hundreds of thousands
            # of long-lived objects that a full collection (every few seconds) would scan
            # in one go, stalling the loop ~100 ms. Frozen, they are left out of it; what
            # the service creates while it runs is still collected.
            gc.collect()
            gc.freeze()
            frozen = True
        log.info("serve: listening on udp:%s:%d, %d+%d modules, n=%d samples/epoch, aids %s, outputs %s",
                 self.address[0], self.address[1], self.ng, self.na, self.n_avg, ",".join(self.aids) or "none",
                 ", ".join(f"{d.kind}→{d.cfg.to}" for d in self.destinations) or "none")
        guard_ns = int(self.sv.coalesce_guard_ms * 1e6)
        self._drained = False
        try:
            while not self._stop:
                now_m = time.monotonic()
                timeout = max(0.0, min(next_log - now_m, 0.2))
                if self._pending_n:
                    wait_ns = self._pending_since + self.hold_ns - self.clock_ns()
                    timeout = min(timeout, max(0.0, wait_ns * 1e-9))
                if self.sv.coalesce and self._drained and self._trig_period_ns and self._next_trig_ns:
                    # interrupt coalescing: no epoch can close before the next one is due,
                    # so let the datagrams until shortly before then queue up and read
                    # them in one go instead of waking up for every one
                    nap = (self._next_trig_ns - guard_ns - self.clock_ns()) * 1e-9
                    if nap > 2e-4:
                        self.stats.naps += 1
                        time.sleep(min(nap, timeout))
                        self._drained = False
                        timeout = 0.0
                try:
                    r, _, _ = select.select([self._sock], [], [], timeout)
                except InterruptedError:
                    r = []
                if r:
                    self.stats.wakeups += 1
                    if self._recv_all(buf, view):
                        last_rx = time.monotonic()
                now = self.clock_ns()
                if self._step_due(now):
                    self.step(now)
                    if frozen:
                        _collect_between_steps()
                elif self._drained and (self._n_deferred or self._dfr_closers):
                    # epochs waiting for the next output epoch, and nothing else to do: run
                    # them now, while its datagrams are awaited, so that its step holds
                    # only its own epoch and finds the caches warm
                    self.step(now)
                now_m = time.monotonic()
                if now_m >= next_log:
                    self._log_line(now_m - (next_log - self.sv.log_interval_s))
                    next_log = max(next_log + self.sv.log_interval_s, now_m)
                if exit_after is not None and now_m - t_start >= exit_after:
                    break
                if idle_exit is not None and last_rx is not None and now_m - last_rx >= idle_exit:
                    break
        finally:
            self.step()
            snap = self.snapshot()
            log.info("serve: stopped; %s", json.dumps({"server": snap["server"], "health": snap["health"],
                                                       "latency_us": snap["latency_us"]}))
            if stats_path is not None:
                self._write_stats(stats_path, snap)
            self.close()
            if frozen:
                gc.unfreeze()
        return snap

    @staticmethod
    def _write_stats(path: str | Path, snap: dict[str, Any]) -> None:
        """Write the final counters (atomically); if that fails they go to the log
        instead of being lost."""
        from redins.io.logio import write_text_atomic

        text = json.dumps(snap, indent=1, default=float)
        try:
            write_text_atomic(path, text)
        except OSError as exc:
            log.error("serve: cannot write the counters to %s (%s); here they are: %s", path,
                      exc.strerror or exc, json.dumps(snap, default=float))

    # ---- the health log line -------------------------------------------------------------
    def _log_marks(self) -> dict[str, Any]:
        ru = resource.getrusage(resource.RUSAGE_SELF)
        return {"stats": self.stats.as_dict(), "bus": asdict(self.decoder.stats), "lat": self.latency.n,
                "cpu": ru.ru_utime + ru.ru_stime, "t": time.monotonic()}

    def _log_line(self, span: float) -> str:
        """One line per interval: input rates, loss, health counters, epochs, outputs,
        latency, CPU, status. Also returned (for tests)."""
        cur = self._log_marks()
        prev = self._log_state
        self._log_state = cur
        dt = max(1e-9, cur["t"] - prev["t"])
        d = {k: v - prev["stats"][k] for k, v in cur["stats"].items()}
        b = {k: v - prev["bus"][k] for k, v in cur["bus"].items()}
        h = self.health()
        # loss: sequence numbers missing from the accepted streams (a packet lost or damaged
        # on the way is one); junk and replays are counted apart and do not inflate it
        lost = b["gaps"]
        got = b["packets_ok"]
        loss = 100.0 * lost / (got + lost) if got + lost else 0.0
        junk = (b["bad_crc"] + b["bad_length"] + b["bad_version"] + b["unknown_type"] + b["oversize"]
                + b["bad_layout"] + b["bad_time"] + b["out_of_range"] + b["implausible"] + b["auth_failed"])
        p50, p99, _ = self.latency.percentiles(prev["lat"])
        cpu = 100.0 * (cur["cpu"] - prev["cpu"]) / dt
        st = self._status_bits
        names = "|".join(f.name for f in NavStatus if st & f) or "-"
        e = self.last_epoch
        pos = (f" lat {math.degrees(e.lat):.6f} lon {math.degrees(e.lon):.6f} alt {e.alt:.1f}"
               if e is not None and math.isfinite(e.lat) else "")
        line = (f"serve: in {d['datagrams'] / dt:.0f} dg/s {got / dt:.0f} pk/s (imu {d['imu_packets'] / dt:.0f} "
                f"baro {d['baro_packets'] / dt:.0f} mag {d['mag_packets'] / dt:.0f} gnss {d['gnss_packets'] / dt:.0f} "
                f"air {d['airspeed_packets'] / dt:.0f}) loss {loss:.2f}% | health ok {h['packets_ok']} gaps "
                f"{h['gaps']} crc {h['bad_crc']} len {h['bad_length']} other {h['bad_other']} dup {h['duplicates']} "
                f"late {h['reordered']} rst {h['restarts']} oversize-dg {self.stats.oversize_datagrams} junk {junk} "
                f"replayed {b['replayed']} | epochs "
                f"{d['epochs'] / dt:.0f}/s gap-epochs {d['input_gap_epochs']} | out nav {d['nav_sent'] / dt:.0f} "
                f"mav {d['mavlink_sent'] / dt:.0f} nmea {d['nmea_sent'] / dt:.0f} dg/s | latency p50 {p50 / 1e3:.2f} "
                f"p99 {p99 / 1e3:.2f} ms | cpu {cpu:.1f}% wakeups {d['wakeups'] / dt:.0f}/s | {names} fdi 0x{(e.fdi if e else 0):08x}{pos}"
                f"{self._rejects_text()}"
                f"{' | errors ' + str(self.stats.chain_errors + self.stats.handler_errors) if self.stats.chain_errors + self.stats.handler_errors else ''}")
        hlog.info("%s", line)
        return line


def _wrap_lon(lon):
    """Longitude (rad) to [−π, π): the strapdown integrates it without wrapping."""
    return np.mod(np.asarray(lon) + math.pi, 2.0 * math.pi) - math.pi


def _warm_up(h_gyro, h_accel, mount, init, ccfg) -> None:
    """Run a throwaway chain over 2 s of synthetic packets and aiding before serving, so
    that every numba kernel is compiled or loaded from the cache now: a first call in the
    socket loop would stall the service for seconds and overflow the receive buffer."""
    import copy

    from redins.nav.chain import EpochBlock, NavChain
    from redins.nav.strapdown import Strapdown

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
    from redins.core.rotations import quat_to_dcm, quat_to_euler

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


def _collect_between_steps() -> None:
    """The garbage collector's due work now, between steps, instead of inside the next
    one: once generation 0 is half-way to its threshold, collect the generation the
    automatic collector would pick (its thresholds and counts), so that a collection
    rarely lands on the path from a datagram to its outputs. The automatic collector
    stays on as the backstop."""
    c0, c1, c2 = gc.get_count()
    t0, t1, t2 = gc.get_threshold()
    if c0 * 2 < t0:
        return
    gc.collect(2 if c2 >= t2 else 1 if c1 >= t1 else 0)


def _realtime_chain_class():
    """:class:`~redins.nav.chain.NavChain` whose ``process`` fills the aiding columns
    from a callback on the epochs the preprocessor produced (``process_packets`` takes
    them as already placed, but the epochs are only known once the preprocessor ran)
    and keeps those epochs (flags: partial/empty/restart) for the status bits."""
    from redins.nav.chain import NavBlock, NavChain

    global _RealTimeChain
    if _RealTimeChain is None:
        class _RealTimeChainCls(NavChain):
            aux_for = None
            last_epochs = None

            def process(self, block, flags=None):
                self.last_epochs = flags
                if not len(block):  # nothing completed yet: the filter is not touched
                    return NavBlock(block.t, np.zeros((0, 10)), {})
                if self.aux_for is not None:
                    block.aux.update(self.aux_for(block.t))
                return super().process(block, flags)

        _RealTimeChain = _RealTimeChainCls
    return _RealTimeChain


_RealTimeChain = None


_IMU_FIELDS = tuple(f.name for f in fields(bus.ImuPackets))


def _slice_imu(imu, a: int, b: int):
    return bus.ImuPackets(**{name: getattr(imu, name)[a:b] for name in _IMU_FIELDS})


def _select_imu(imu, mask):
    return bus.ImuPackets(**{name: getattr(imu, name)[mask] for name in _IMU_FIELDS})


def _concat_imu(parts):
    ds = [p.__dict__ for p in parts]
    return bus.ImuPackets(**{name: np.concatenate([d[name] for d in ds]) for name in _IMU_FIELDS})
