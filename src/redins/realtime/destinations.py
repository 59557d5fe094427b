"""Output destinations of the server: :class:`DestinationsMixin` turns the chain's epochs
into status bits and output values and hands them to every destination's encoder — an
:class:`~redins.outputs.encoders.OutputEncoder` found in the registry by the destination's
``kind`` (the server names no protocol) — then sends the datagrams (UDP, or a callable
sink). Part of :class:`redins.realtime.server.NavServer`."""

from __future__ import annotations

import copy
import errno
import math
import socket
import time
from dataclasses import fields
from typing import Callable

import numpy as np

from redins.core import aids as aid_registry
from redins.core.config import validate
from redins.core.errors import ConfigError
from redins.geometry.axes import ls_pinv
from redins.nav.ekf import AIDS, C_UPD
from redins.outputs import FDI_UNISOLATED as _FDI_UNISOLATED, NavEpoch, StatusBits as _B, euler_from_q
from redins.outputs.encoders import encoder_class
from redins.outputs.navpacket import health_bytes
from redins.realtime.config import DestinationConfig, parse_endpoint
from redins.realtime.loop import ServerStats

__all__ = ["DestinationsMixin"]

_SENT_COUNTERS = frozenset(f.name for f in fields(ServerStats) if f.name.endswith("_sent"))


class _Destination:
    """One output: its encoder (from the registry, by ``cfg.kind``) and where its bytes
    go (a UDP address or, for tests and embedding, a callable sink)."""

    def __init__(self, cfg: DestinationConfig, send: Callable[[bytes, tuple], None], addr):
        self.cfg, self.kind, self.addr, self._send = cfg, cfg.kind, addr, send
        self.enc = encoder_class(cfg.kind).from_config(cfg)
        # would it send anything for an epoch at time ≤ t (s)? (a look ahead; bound once: it
        # is asked for every destination at every epoch-closing sample)
        self.due_by: Callable[[float], bool] = self.enc.due_by
        self.first = bool(self.enc.from_values)  # sent from the value row, before the NavEpoch
        self.float32 = bool(self.enc.float32)
        self.counter = f"{cfg.kind}_sent" if f"{cfg.kind}_sent" in _SENT_COUNTERS else None
        self.sent = 0
        self.bytes = 0


    def datagrams(self, ep: NavEpoch, f32_ok: bool = False) -> list[bytes]:
        """The datagrams this destination sends for epoch ``ep`` (may be empty).
        ``f32_ok``: every value of ``ep`` is known to be within the float32 range."""
        if self.float32 and not f32_ok:
            ep = _float32_safe(ep)
        return self.enc.encode(ep)


_F32_MAX = float(np.finfo(np.float32).max)
_AIDED_BITS = tuple(dict((a.chain, int(a.status_bit)) for a in aid_registry.AIDS if a.status_bit is not None).items())
"""(chain aid, its *_AIDED status bit), from the aid registry."""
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
    e = copy.copy(ep)
    for f in _F32_FIELDS:
        a = getattr(ep, f).copy()
        a[np.abs(a) > _F32_MAX] = np.nan
        setattr(e, f, a)
    for f in ("alt_baro", "baro_p", "baro_t", "alt"):
        if abs(getattr(e, f)) > _F32_MAX:
            setattr(e, f, math.nan)
    return e



def _wrap_lon(lon):
    """Longitude (rad) to [−π, π): the strapdown integrates it without wrapping."""
    return np.mod(np.asarray(lon) + math.pi, 2.0 * math.pi) - math.pi


class DestinationsMixin:
    """Status bits, output values and the destinations of :class:`NavServer` (state set
    up by ``NavServer.__init__``)."""

    # ---- destinations ----------------------------------------------------------------
    def add_destination(self, d: DestinationConfig | str, kind: str | None = None) -> None:
        """Add a UDP destination (a :class:`DestinationConfig` or ``udp:HOST:PORT`` + kind)."""
        if isinstance(d, str):
            d = validate(DestinationConfig, {"kind": kind, "to": d}, "destination")
        addr = parse_endpoint(d.to, what="destination")
        if self._out_sock is None:
            fam = socket.AF_INET6 if ":" in addr[0] else socket.AF_INET
            self._out_sock = socket.socket(fam, socket.SOCK_DGRAM)
            self._out_sock.setblocking(False)
        try:
            dest = _Destination(d, self._sendto, addr)
        except ValueError as exc:  # e.g. an unknown message name in the rates
            raise ConfigError(f"outputs: {d.kind} → {d.to}: {exc}") from None
        self.destinations.append(dest)
        self.destinations.sort(key=lambda d: not d.first)  # (stable) the latency-critical ones first

    def _sendto(self, data: bytes, addr) -> None:
        try:
            self._out_sock.sendto(data, addr)
        except (BlockingIOError, InterruptedError):
            self.stats.send_errors += 1
        except OSError as exc:  # e.g. ECONNREFUSED reported from an earlier datagram
            self.stats.send_errors += 1
            if exc.errno not in (errno.ECONNREFUSED, errno.ENETUNREACH, errno.EHOSTUNREACH):
                self._log_error("send", exc)

    # ---- outputs -------------------------------------------------------------------------
    def _aided_bits(self, t_end: float) -> int:
        """*_AIDED bits: an update of the aid accepted by the filter (its update counters)
        within ``aided_timeout_s``; in strapdown mode the baro loop counts as baro aiding."""
        chain = self.chain
        bits = 0
        if chain.ekf is not None:
            if self._aid_slots is None:
                self._aid_slots = (C_UPD, len(AIDS), [(aid, [AIDS.index(nm) for nm in aid_registry.chain_filter_aids(aid)])
                                                      for aid, _ in _AIDED_BITS])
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
        """Epochs → every destination due: per epoch the destinations served from the
        value row first (the binary packets: the latency-critical output), then the
        NavEpoch the other encoders take. Latency is taken from the arrival of the
        datagram that completed the last epoch to its first output datagram (and to the
        last one)."""
        m = int(res.t.shape[0])
        t = res.t
        if not self._utc_set:
            self._set_utc(float(t[0]))
        nav, ex = res.nav, res.extra
        fdi = np.asarray(ex.get("fdi", np.zeros(m, np.int64)), dtype=np.int64)
        status = self._status_words(float(t[-1]), nav, fdi, gap, reset)
        self._status_bits = int(status[-1])
        if not self.destinations:
            return
        if m == 1:
            # the usual step: one epoch's values as Python floats, in the order and with the
            # operations of the array version (the same bits), no per-field arrays
            row, f32_one, f32_ok = self._values_one(t, nav, ep, ex, int(fdi[0]))
            v = f32 = None
        else:
            v, f32, f32_ok = self._values(t, nav, ep, ex, fdi)
        health = self.health()
        hb = health_bytes(health)
        first = [d for d in self.destinations if d.first]
        rest = [d for d in self.destinations if not d.first]
        first_ns = None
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
            if first:
                ns = self._send_values(first, (ti, lat, lon, alt, st_i, fdi_i, f32_i, hb), last and first_ns is None)
                first_ns = first_ns if ns is None else ns
            if v is None:  # after the binary packets: the epoch's arrays for the other encoders
                vi = np.array(row)
            e = NavEpoch.trusted(ti, lat, lon, alt, vi[3:6], vi[6:10], vi[10:13], vi[13:16], vi[16:19],
                                 vi[19:22], vi[22:25], vi[25:28], fdi_i, st_i, health, float(vi[28]),
                                 float(vi[29]), float(vi[30]))
            if rest:
                ns = self._send_epoch(rest, e, f32_ok[i], last and first_ns is None)
                first_ns = first_ns if ns is None else ns
        self.last_epoch = e
        if trig_ns is not None and first_ns is not None:
            self.latency.add((first_ns - trig_ns) * 1e-3)
            self.latency_all.add((self.clock_ns() - trig_ns) * 1e-3)

    def _set_utc(self, t0: float) -> None:
        """UTC of t = 0 for the encoders: configured, or the host clock at the first epoch
        (flight time ``t0``, s)."""
        if self._utc0 is None:
            self._utc0 = time.time() - t0
        for d in self.destinations:
            d.enc.set_utc(self._utc0)
        self._utc_set = True

    def _status_words(self, t_end: float, nav, fdi, gap, reset) -> list[int]:
        """The status bits (:class:`~redins.outputs.StatusBits`) of each epoch of a step."""
        base = self._aided_bits(t_end)
        if self.sv.simulated:
            base |= _B.SIMULATED
        if self._alarm():
            base |= _B.FDI_ALARM
        if nav.shape[0] == 1:  # the usual step: one epoch, the same bits on Python ints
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
            return [st0]
        stat = np.full(nav.shape[0], base, dtype=np.int64)
        stat |= np.where(np.isfinite(nav[:, 0]) & np.isfinite(nav[:, 6]), _B.ALIGNED, 0)
        stat |= np.where(fdi != 0, _B.DEGRADED, 0)
        stat |= np.where(fdi & _FDI_UNISOLATED, _B.UNISOLATED | _B.FDI_ALARM, 0)
        stat |= np.where(gap, _B.INPUT_GAP, 0)
        stat |= np.where(reset, _B.RESET, 0)
        return stat.tolist()

    def _send_values(self, dests, fields_, stamp: bool) -> int | None:
        """Send what the value-row encoders (``from_values``) have due for one epoch;
        ``fields_`` = (t, lat, lon, alt, status, fdi, float32 bytes, health bytes).
        ``stamp``: return the clock (ns) just after the first datagram sent (else None)."""
        st = self.stats
        sent = None
        for d in dests:
            try:
                pk = d.enc.encode_values(*fields_)
            except Exception as exc:
                st.chain_errors += 1
                self._log_error(f"{d.kind} encoder", exc)
                continue
            if pk is None:
                continue
            d._send(pk, d.addr)
            d.sent += 1
            d.bytes += len(pk)
            if d.counter is not None:
                setattr(st, d.counter, getattr(st, d.counter) + 1)
            if stamp and sent is None:
                sent = self.clock_ns()
        return sent

    def _send_epoch(self, dests, e: NavEpoch, f32_ok: bool, stamp: bool) -> int | None:
        """Send what the other encoders have due for epoch ``e``. ``stamp``: return the
        clock (ns) just after the first destination's datagrams (else None)."""
        st = self.stats
        sent = None
        for d in dests:
            try:
                dgs = d.datagrams(e, f32_ok)
            except Exception as exc:
                st.chain_errors += 1
                self._log_error(f"{d.kind} encoder", exc)
                continue
            for dg in dgs:
                d._send(dg, d.addr)
                d.sent += 1
                d.bytes += len(dg)
            if dgs:
                if stamp and sent is None:
                    sent = self.clock_ns()
                if d.counter is not None:
                    setattr(st, d.counter, getattr(st, d.counter) + len(dgs))
        return sent
