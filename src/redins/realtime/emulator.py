"""``redins emulate``: the sensor block on the network.

Runs the simulator on its ADC path (:class:`redins.sim.run.Simulator`) and sends what a
sensor block would put on the Ethernet sensor bus (``docs/wire-formats.md``): one IMU
packet per ADC sample (the raw counts, module status and temperatures, sample counter),
and barometer, magnetometer, GNSS and airspeed packets at their own rates from the
simulated log columns, converted to the bus units (Pa → 0.01 Pa, µT body FRD → nT
instrument frame, deg → 1e-7 deg, m → mm, m/s → mm/s).

Pacing: packets are grouped into datagrams by ADC sample: a datagram ends with the IMU
packet whose counter is a multiple of ``batch`` minus 1 (``batch`` = 1, the default: one
IMU packet per datagram, 1000 datagrams/s at 1 kHz; ``batch`` = 10: one datagram per
10 ms, aligned with the navigation computer's epochs of n = 10 samples, so the datagram
that completes an epoch is sent as soon as its last sample exists); the slow packets of a
sample instant go in front of that instant's IMU packet; ``max_datagram`` bytes at most.
Each datagram is sent when its last sample is due: the emulator sleeps to an absolute
schedule (``t0 + t / speed``; a late send is not made up by sending faster later, it is
counted). ``speed`` = 0 sends as fast as possible.

Impairments (each a probability per packet, seeded, mutually exclusive per packet): loss
(the packet is not sent), corruption (one bit flipped after the length field: the CRC
fails), duplication (a second copy right after the first), reordering (the packet is
held back and sent right after the next packet of its type), and a sensor-unit restart
at a given time (every sequence counter, the ADC counter and the unit clock start again
at 0). Impairments are applied inside a window (default: after 1 s and until 1 s before
the end) and not within ``guard_s`` of the restart, so that the decoder's counters follow
from them exactly (:meth:`EmulatorStats.expected_bus_counts`). Sensor faults come from the
scenario's ``[faults]`` (and ``faults=`` extra ones), injected by the simulator.
"""

from __future__ import annotations

import math
import socket
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Iterator

import numpy as np

from redins.io import bus
from redins.sim.run import SimBlock, Simulator

__all__ = ["Impairments", "EmulatorStats", "SensorUnitEmulator"]

_PRIO = {bus.PT_BARO: 0, bus.PT_MAG: 1, bus.PT_GNSS: 2, bus.PT_AIRSPEED: 3, bus.PT_IMU: 4}
TYPE_NAMES = {bus.PT_IMU: "imu", bus.PT_BARO: "baro", bus.PT_MAG: "mag", bus.PT_GNSS: "gnss",
              bus.PT_AIRSPEED: "airspeed"}


@dataclass
class Impairments:
    """What the emulated network/unit does wrong. Probabilities are per packet."""

    loss: float = 0.0
    corrupt: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    restart_at: float | None = None
    """flight time (s) of a sensor-unit restart: sequence numbers, ADC counter and unit
    clock start again at 0"""
    seed: int = 0
    start: float = 1.0
    """impairments only from this flight time (s) ..."""
    end: float | None = None
    """... until this one (None: 1 s before the end of the run)"""
    guard_s: float = 1.0
    """no impairment within this time of the restart"""

    def __post_init__(self):
        for name in ("loss", "corrupt", "duplicate", "reorder"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{name} probability {p} outside [0, 1]")
        if self.loss + self.corrupt + self.duplicate + self.reorder > 1.0:
            raise ValueError("loss + corrupt + duplicate + reorder must not exceed 1")

    @property
    def any(self) -> bool:
        return bool(self.loss or self.corrupt or self.duplicate or self.reorder)


@dataclass
class EmulatorStats:
    """What the emulator sent and injected."""

    datagrams: int = 0
    bytes: int = 0
    frames: int = 0
    """frames put into datagrams (copies and corrupted ones included)"""
    corrupted_bytes: int = 0
    """bytes of the corrupted frames (the decoder counts them in bad_sync_bytes)"""
    packets: dict[str, int] = field(default_factory=lambda: {n: 0 for n in TYPE_NAMES.values()})
    """packets generated per type (before impairments)"""
    lost: int = 0
    corrupted: int = 0
    duplicated: int = 0
    reordered: int = 0
    restarts: int = 0
    """stream restarts: one per packet type sent after a unit restart"""
    t_end: float = 0.0
    """flight time of the last sample sent, s"""
    wall_s: float = 0.0
    max_late_s: float = 0.0
    """largest lateness of a send against the schedule, s (speed > 0)"""
    late_sends: int = 0
    """sends more than 1 ms late"""
    authenticated: bool = False
    """frames carried a keyed tag (``auth_key``)"""

    def expected_bus_counts(self) -> dict[str, int]:
        """The sensor-bus decoder counters these impairments give by the sequence rules of
        ``docs/wire-formats.md``, if the network adds nothing: a corrupted packet is one
        bad_crc (authenticated: one auth_failed) and one gap, a lost one a gap, a copy a
        duplicate, a held-back packet one gap (seen at its successor) and one reordered.
        ``packets_ok`` here includes the frames a restart spends confirming its new streams
        (the decoder counts those in ``confirming``)."""
        bad = "auth_failed" if self.authenticated else "bad_crc"
        return {bad: self.corrupted, "duplicates": self.duplicated, "reordered": self.reordered,
                "gaps": self.lost + self.corrupted + self.reordered, "restarts": self.restarts,
                "packets_ok": self.frames - self.corrupted - self.duplicated - self.reordered}

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


class SensorUnitEmulator:
    """A simulated sensor block sending sensor-bus packets.

    Args:
        scenario: scenario name or path (``redins.sim.scenario``); seed, preset, config
            (geometry spec), faults (extra faults): as :class:`redins.sim.run.Simulator`.
        until: flight time (s) to stop at (None: the scenario's duration).
        speed: 1 = real time, X = X times faster, 0 = as fast as possible.
        impair: :class:`Impairments`.
        batch: IMU samples per datagram (aligned on the ADC counter); max_datagram: bytes.
        gnss_nsats: satellites reported in the GNSS packets.
    """

    def __init__(self, scenario="short", seed: int = 0, *, preset: str | None = None, config: str | None = None,
                 faults=None, until: float | None = None, speed: float = 1.0, impair: Impairments | None = None,
                 batch: int = 1, max_datagram: int = 1472, gnss_nsats: int = 12, chunk_s: float = 1.0,
                 auth_key: bytes | None = None):
        if not speed >= 0.0:
            raise ValueError(f"speed {speed} must be >= 0")
        if int(batch) < 1:
            raise ValueError("batch must be >= 1")
        if max_datagram < 64 + 60:
            raise ValueError(f"max_datagram {max_datagram} too small for an IMU and a GNSS packet")
        self.sim = Simulator(scenario, seed=seed, config=config, preset=preset, faults=faults)
        self.until = min(self.sim.duration, until) if until is not None else self.sim.duration
        self.speed = float(speed)
        self.impair = impair or Impairments()
        self.batch = int(batch)
        self.max_datagram = int(max_datagram)
        self.gnss_nsats = int(gnss_nsats)
        self.chunk_s = float(chunk_s)
        g = self.sim.aiding_cfg.gnss
        self._gnss_acc = (math.hypot(g.pos_sigma_m[0], g.pos_white_m[0]), math.hypot(g.pos_sigma_m[2], g.pos_white_m[2]),
                          math.hypot(g.vel_sigma_mps[0], g.vel_white_mps[0]))
        self.auth_key = None if auth_key is None else bytes(auth_key)
        self._auth = bus.FrameAuth(self.auth_key) if self.auth_key is not None else None
        self.stats = EmulatorStats(authenticated=self._auth is not None)

    # ---- what the navigation computer needs to know about this block -------------------
    def server_config(self) -> dict[str, Any]:
        """[geometry], [initial], [nav] tables for ``redins serve`` (as the log sidecar),
        and [server] auth_key when the block authenticates its frames."""
        sc = self.sim.sidecar()
        cfg = {"geometry": sc["geometry"], "initial": sc["initial"],
               "nav": {**sc.get("nav", {}), "preset": self.sim.preset_name,
                       "epoch_rate_hz": self.sim.nav_rate}}
        if self.auth_key is not None:
            cfg["server"] = {"auth_key": self.auth_key.hex()}
        return cfg

    # ---- packets -----------------------------------------------------------------------
    def _block_frames(self, blk, seqs: dict[int, int], t_off_us: int, counter0: int) -> list[tuple[int, int, int, bytes]]:
        """(t_us on the flight clock, priority, type, frame) of one simulator block. The
        unit clock t_us in the frame is the flight time minus ``t_off_us``."""
        out: list[tuple[int, int, int, bytes]] = []
        adc = blk.adc
        t_fl = np.round(adc["t"] * 1e6).astype(np.int64)
        m = t_fl.shape[0]
        seq = seqs[bus.PT_IMU]
        imu = bus.encode_imu_block(seq, t_fl - t_off_us, adc["gyro_counts"], adc["accel_counts"], adc["temp_gyro"],
                                   adc["temp_accel"], adc["status_gyro"], adc["status_accel"],
                                   counter=(np.arange(m, dtype=np.int64) + counter0) & 0xFFFFFFFF)
        seqs[bus.PT_IMU] = seq + m
        L = imu.shape[0] // m
        rows = imu.reshape(m, L)
        out += [(int(t_fl[i]), _PRIO[bus.PT_IMU], bus.PT_IMU, rows[i].tobytes()) for i in range(m)]
        lg = blk.log
        tl = np.round(lg["t"] * 1e6).astype(np.int64)

        def add(ptype, sel, frames):
            k = int(np.count_nonzero(sel))
            if not k:
                return
            rr = frames.reshape(k, -1)
            ts = tl[sel]
            seqs[ptype] += k
            out.extend((int(ts[i]), _PRIO[ptype], ptype, rr[i].tobytes()) for i in range(k))

        def col(name):
            return lg.get(name, np.full(tl.shape[0], np.nan))

        p = col("baro_p")
        sel = np.isfinite(p)
        if sel.any():
            add(bus.PT_BARO, sel, bus.encode_baro_block(seqs[bus.PT_BARO], tl[sel] - t_off_us, p[sel],
                                                         col("baro_t")[sel]))
        mag = np.column_stack([col("mag_x"), col("mag_y"), col("mag_z")])
        sel = np.all(np.isfinite(mag), axis=1)
        if sel.any():
            # µT body FRD → nT along the instrument axes: v_inst = Cᵀ · v_body
            b_inst = (mag[sel] @ self.sim.mount) * 1e3
            add(bus.PT_MAG, sel, bus.encode_mag_block(seqs[bus.PT_MAG], tl[sel] - t_off_us, b_inst))
        gn = np.column_stack([col(c) for c in ("gnss_lat", "gnss_lon", "gnss_alt", "gnss_vn", "gnss_ve", "gnss_vd")])
        sel = np.all(np.isfinite(gn), axis=1)
        if sel.any():
            h, v, s = self._gnss_acc
            add(bus.PT_GNSS, sel, bus.encode_gnss_block(seqs[bus.PT_GNSS], tl[sel] - t_off_us, gn[sel, 0], gn[sel, 1],
                                                         gn[sel, 2], gn[sel, 3:6], h, v, s, 3, self.gnss_nsats))
        tas = col("airspeed")
        sel = np.isfinite(tas)
        if sel.any():
            add(bus.PT_AIRSPEED, sel, bus.encode_airspeed_block(seqs[bus.PT_AIRSPEED], tl[sel] - t_off_us, tas[sel]))
        out.sort(key=lambda r: (r[0], r[1]))
        return out

    def frames(self) -> Iterator[tuple[int, int, bytes]]:
        """(flight t_us, type, frame) in sending order, impairments applied."""
        imp = self.impair
        rng = np.random.default_rng(np.random.SeedSequence([int(imp.seed), 0xE3A1]))
        end = imp.end if imp.end is not None else self.until - 1.0
        r_us = None if imp.restart_at is None else int(round(imp.restart_at * 1e6))
        seqs = {pt: 0 for pt in TYPE_NAMES}
        t_off = 0
        counter0 = 0
        restarted = False
        held: dict[int, tuple[int, int, bytes]] = {}
        st = self.stats
        p_l, p_c, p_d, p_r = imp.loss, imp.corrupt, imp.duplicate, imp.reorder
        after_restart_types: set[int] = set()
        for blk in self.sim.blocks(self.chunk_s, with_adc=True, until=self.until):
            t_adc = np.round(blk.adc["t"] * 1e6).astype(np.int64)
            pieces = [blk]
            if r_us is not None and not restarted and t_adc[-1] >= r_us:
                pieces = _split_block(blk, r_us)
            for piece in pieces:
                if r_us is not None and not restarted and piece.adc["t"].size and \
                        round(piece.adc["t"][0] * 1e6) >= r_us:
                    restarted = True
                    seqs = {pt: 0 for pt in TYPE_NAMES}
                    t_off = r_us
                    counter0 = 0
                if not piece.adc["t"].size:
                    continue
                c0 = counter0
                counter0 += piece.adc["t"].size
                rows = self._block_frames(piece, seqs, t_off, c0)
                if self._auth is not None:  # tagged before the network can damage them
                    sign = self._auth.sign
                    rows = [(t, pr, pt, sign(fr)) for t, pr, pt, fr in rows]
                u = rng.random(len(rows))
                flip = rng.integers(0, 1 << 30, len(rows))
                for i, (t_us, _prio, ptype, fr) in enumerate(rows):
                    st.packets[TYPE_NAMES[ptype]] += 1
                    if restarted:
                        after_restart_types.add(ptype)
                    t_s = t_us * 1e-6
                    clean = (held.get(ptype) is not None or not imp.any or t_s < imp.start or t_s >= end or
                             (r_us is not None and abs(t_us - r_us) < imp.guard_s * 1e6))
                    x = 1.0 if clean else u[i]
                    if x < p_l:
                        st.lost += 1
                        continue
                    if x < p_l + p_c:
                        b = bytearray(fr)
                        pos = 48 + flip[i] % ((len(b) - 6) * 8)  # a bit of bytes 6 … end
                        b[pos // 8] ^= 1 << (pos % 8)
                        st.corrupted += 1
                        st.corrupted_bytes += len(b)
                        yield t_us, ptype, bytes(b)
                        continue
                    if x < p_l + p_c + p_d:
                        st.duplicated += 1
                        yield t_us, ptype, fr
                        yield t_us, ptype, fr
                        continue
                    if x < p_l + p_c + p_d + p_r:
                        held[ptype] = (t_us, ptype, fr)
                        continue
                    yield t_us, ptype, fr
                    h = held.pop(ptype, None)
                    if h is not None:
                        st.reordered += 1
                        yield t_us, ptype, h[2]
        for ptype, h in held.items():  # nothing came after it: it goes out in order
            yield h
        st.restarts = len(after_restart_types)

    def datagrams(self) -> Iterator[tuple[float, bytes]]:
        """(flight time when due, s; datagram) in sending order."""
        nb = self.batch
        cur: list[bytes] = []
        size = 0
        t_due = 0
        st = self.stats
        for t_us, ptype, fr in self.frames():
            if cur and size + len(fr) > self.max_datagram:
                st.frames += len(cur)
                yield t_due * 1e-6, b"".join(cur)
                cur, size = [], 0
            cur.append(fr)
            size += len(fr)
            t_due = max(t_due, t_us)
            # an IMU packet whose ADC counter ends a batch closes the datagram
            if ptype == bus.PT_IMU and (nb == 1 or (fr[20] | fr[21] << 8 | fr[22] << 16 | fr[23] << 24) % nb == nb - 1):
                st.frames += len(cur)
                yield t_due * 1e-6, b"".join(cur)
                cur, size = [], 0
        if cur:
            st.frames += len(cur)
            yield t_due * 1e-6, b"".join(cur)

    # ---- sending -----------------------------------------------------------------------
    def run(self, to: tuple[str, int], sock: socket.socket | None = None,
            stop: Callable[[], bool] | None = None, on_send: Callable[[float, bytes], None] | None = None) -> EmulatorStats:
        """Send every datagram to ``to`` = (host, port) at the configured pace. ``stop``:
        polled between datagrams; ``on_send(flight_t, datagram)`` after each send."""
        own = sock is None
        if own:
            fam = socket.AF_INET6 if ":" in to[0] else socket.AF_INET
            sock = socket.socket(fam, socket.SOCK_DGRAM)
            try:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
            except OSError:
                pass
        st = self.stats
        t0 = None
        first = None
        w0 = time.perf_counter()
        try:
            for t_due, dg in self.datagrams():
                if stop is not None and stop():
                    break
                if self.speed > 0.0:
                    now = time.perf_counter()
                    if t0 is None:
                        t0, first = now, t_due
                    target = t0 + (t_due - first) / self.speed
                    delay = target - now
                    if delay > 0:
                        time.sleep(delay)
                    elif -delay > st.max_late_s:
                        st.max_late_s = -delay
                    if delay < -1e-3:
                        st.late_sends += 1
                while True:
                    try:
                        sock.sendto(dg, to)
                        break
                    except (BlockingIOError, InterruptedError):
                        time.sleep(1e-4)
                    except OSError:  # e.g. ECONNREFUSED from an earlier datagram (no listener yet)
                        break
                st.datagrams += 1
                st.bytes += len(dg)
                st.t_end = t_due
                if on_send is not None:
                    on_send(t_due, dg)
        finally:
            st.wall_s = time.perf_counter() - w0
            if own:
                sock.close()
        return st


def _split_block(blk, r_us: int):
    """A simulator block cut at flight time r_us (ADC samples and log rows)."""
    t_adc = np.round(blk.adc["t"] * 1e6).astype(np.int64)
    t_log = np.round(blk.log["t"] * 1e6).astype(np.int64)
    ia = int(np.searchsorted(t_adc, r_us, side="left"))
    il = int(np.searchsorted(t_log, r_us, side="left"))
    out = []
    for sa, sl in ((slice(0, ia), slice(0, il)), (slice(ia, None), slice(il, None))):
        adc = {k: v[sa] for k, v in blk.adc.items()}
        log = {k: v[sl] for k, v in blk.log.items()}
        out.append(SimBlock(None, log, adc))
    return out
