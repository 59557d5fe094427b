"""The server's socket loop, counters and health log: :class:`LoopMixin` (bind, drain
the socket, step, log a line per second, stop), :class:`ServerStats` and the latency ring.
Part of :class:`redins.realtime.server.NavServer`."""

from __future__ import annotations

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
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from redins.core.errors import ConfigError
from redins.io import bus
from redins.io.logio import write_text_atomic
from redins.outputs import NavStatus
from redins.realtime.config import parse_endpoint

__all__ = ["ServerStats", "LoopMixin"]

log = logging.getLogger("redins.serve")
hlog = logging.getLogger("redins.serve.health")
"""the per-second health line (``--quiet`` silences only this one)"""

_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35 if sys.platform.startswith("linux") else None)
"""kernel receive timestamps (CLOCK_REALTIME, ns) of each datagram: the arrival time"""
_PM_QOS_DEVICE = "/dev/cpu_dma_latency"  # Linux PM QoS: a CPU wake-up latency request, µs
_TIMESPEC = struct.Struct("qq")  # struct timespec of SO_TIMESTAMPNS (64-bit Linux)
_MSG_TRUNC = int(getattr(socket, "MSG_TRUNC", 0))  # a plain int: `flags & MsgFlag` runs enum code
_SOL_SOCKET = int(socket.SOL_SOCKET)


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



class LoopMixin:
    """The socket loop, the counters and the health log line of :class:`NavServer`
    (its state is set up by ``NavServer.__init__``)."""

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

    def _say_noise_floor(self) -> None:
        """Log once what the chain measured of the IMU's white-noise floor (its first
        ``imu_noise_min_epochs`` epochs) and whether the filter took it."""
        nz = getattr(getattr(self, "chain", None), "imu_noise", None)
        if nz is None or getattr(self, "_noise_said", False):
            return
        self._noise_said = True
        if "gyro_arw_data" not in nz:
            log.info("serve: IMU noise floor of the data not measured (imu_noise_from_data off or too few steady epochs)")
            return

        def deg_h(key):
            return "/".join(f"{math.degrees(v) * 60.0:.3f}" for v in nz[key])

        def ug_hz(key):
            return "/".join(f"{v / 9.80665e-6:.0f}" for v in nz[key])

        log.info("serve: IMU noise floor of the data (first %d epochs): ARW %s °/√h, VRW %s µg/√Hz against the "
                 "preset's %s °/√h, %s µg/√Hz; %s", self.chain.cfg.imu_noise_min_epochs, deg_h("gyro_arw_data"),
                 ug_hz("accel_vrw_data"), deg_h("gyro_arw_preset"), ug_hz("accel_vrw_preset"),
                 "the filter takes it on the axes where it exceeds the preset's by the noise ratio" if nz["used"]
                 else "within the noise ratio of the preset's: the preset's kept")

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
        self._say_noise_floor()
        return line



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

