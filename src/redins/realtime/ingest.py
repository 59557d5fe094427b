"""Sensor-bus input of the server: :class:`IngestMixin` takes datagrams (decoded by
:class:`redins.io.bus.BusDecoder`, which owns packet validation, the restart / replay
session rules and their counters), buffers the IMU packets until an epoch can close,
converts and checks the slow sensors, and places them on the epochs the preprocessor
produced. Part of :class:`redins.realtime.server.NavServer`.

Stepping: decoded IMU packets are accumulated and handed to the chain as soon as the
pending packets hold the last ADC sample of an epoch (its counter is n − 1 after the epoch
anchor), or n packets, or the oldest waited ``hold_ms``. The chain is seamless across
calls, so where the cuts fall changes the latency, never the navigation. The slow sensors
(baro, magnetometer, GNSS, airspeed) go on the latest epoch with t_prev < t ≤ t_epoch.
"""

from __future__ import annotations

import math
from dataclasses import fields

import numpy as np

from redins.core import aids as aid_registry
from redins.io import bus

__all__ = ["AUX_COLUMNS", "IngestMixin"]

AUX_COLUMNS = aid_registry.chain_aid_columns()
"""Chain ``aux`` columns the server fills, per aid (generic-log names and units): the aid
registry's measurement columns of every aid with a sensor."""

_AID_OF_TYPE = {a.packet_type: a.chain for a in aid_registry.AIDS if a.packet_type is not None}
"""Sensor-bus packet type → chain aid (from the aid registry)."""
_U32 = 1 << 32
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



class IngestMixin:
    """Datagrams in, IMU packets pending and slow samples buffered, aux placed on the
    chain's epochs (state set up by ``NavServer.__init__``)."""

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



_IMU_FIELDS = tuple(f.name for f in fields(bus.ImuPackets))


def _slice_imu(imu, a: int, b: int):
    return bus.ImuPackets(**{name: getattr(imu, name)[a:b] for name in _IMU_FIELDS})


def _select_imu(imu, mask):
    return bus.ImuPackets(**{name: getattr(imu, name)[mask] for name in _IMU_FIELDS})


def _concat_imu(parts):
    ds = [p.__dict__ for p in parts]
    return bus.ImuPackets(**{name: np.concatenate([d[name] for d in ds]) for name in _IMU_FIELDS})
