"""Pre-processing of the ADC-rate sensor stream (paper Fig. 3: reception of the packets,
decimation, averaging, primary calibration and drift correction).

Pipeline per module k (u = rad/s for gyros, m/s² for accelerometers):

1. counts → engineering units: ``v = (count − adc_offset_k) · adc_scale_k``; the defaults
   come from the sensor preset's ADC (scale = LSB = 2·range/2^bits, offset 0 — the same
   convention as ``sim.modules.ModuleBank``: value = code·LSB); a calibration file may
   override them per module. A count at an end code (−2^(bits−1) or 2^(bits−1) − 1) flags
   saturation.
2. decimation and averaging (:class:`Decimator`): epochs of n ADC samples, t = n·Δt; the
   epoch value is the mean of the samples present (NaN samples and lost samples are left
   out and the epoch is flagged), time = end of the epoch (the time of its last ADC
   sample), stateful across blocks: a partial epoch at the end of a block waits for the
   next block; :meth:`Decimator.flush` emits it, flagged. The ADC sample counter places
   the samples, so lost packets shorten the average instead of shifting the epochs; an
   epoch without any sample is emitted as NaN (the generic log's "no sample this epoch").
3. calibration (:class:`Calibration`, TOML, ``docs/fusion-fdi.md``): per module bias and
   scale-factor error as polynomials in the module temperature,
   ``z_corrected = (z − b(T)) / (1 + s(T))``, with
   ``b(T) = bias + Σ_j bias_tc[j]·(T − temp_ref_c)^(j+1)`` and
   ``s(T) = scale_factor + Σ_j sf_tc[j]·(T − temp_ref_c)^(j+1)``, and the actual axis
   direction, returned by :attr:`Preprocessor.h_gyro` / ``h_accel`` so that fusion uses
   the calibrated axes instead of the nominal ones.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import tomli_w
from redins._jit import njit
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from redins.core.config import load_toml, validate
from redins.core.errors import ConfigError
from redins.nav.types import EpochBlock

__all__ = [
    "EP_PARTIAL",
    "EP_EMPTY",
    "EP_RESTART",
    "EP_FLUSHED",
    "S_SAT",
    "S_STATUS",
    "S_ZERO",
    "Decimator",
    "DecimatedBlock",
    "ModuleCalibration",
    "CalibrationFile",
    "Calibration",
    "ChannelCalibration",
    "load_calibration",
    "save_calibration",
    "counts_to_units",
    "Preprocessor",
    "Epochs",
]

# per-epoch flags (DecimatedBlock.flags / Epochs.flags)
EP_PARTIAL = 1  #: some channel had fewer than n samples (lost or NaN samples)
EP_EMPTY = 2  #: no sample at all in this epoch (values NaN)
EP_RESTART = 4  #: first epoch after a counter restart / re-anchoring
EP_FLUSHED = 8  #: incomplete last epoch emitted by flush()

# per-sample flag bits (input of the Decimator)
S_SAT = 1  #: the ADC code is at an end code
S_STATUS = 2  #: the module's status bit is set
S_ZERO = 4  #: the ADC code is exactly the dead code (0)

_U32 = 1 << 32


# --------------------------------------------------------------------------------------
# decimation / averaging
# --------------------------------------------------------------------------------------

@njit(cache=True, nogil=True)
def _emit(e_idx, n, adc_dt, c_last, t_last, anchor, flag, acc, out, j):
    """Write epoch ``e_idx`` (counter slots anchor + [e_idx·n, (e_idx+1)·n − 1]) as row j
    of ``out`` and clear the accumulators.

    Parameters
    ----------
    e_idx, n : int
        Epoch index since the anchor; ADC samples per epoch.
    adc_dt : float
        ADC sample period, s.
    c_last, t_last : int, float
        Counter and time (s) of the last sample present; the epoch's time is its last
        counter slot, extrapolated from it with ``adc_dt``.
    anchor, flag : int
        Counter of epoch 0; the epoch's EP_* bits so far (EP_PARTIAL / EP_EMPTY added here).
    acc : tuple
        The accumulators (sums, cnt, nsat, nstat, nzero), each (C,).
    out : tuple
        The eight output arrays of :func:`_alloc_epochs`.
    j : int
        Output row.
    """
    sums, cnt, nsat, nstat, nzero = acc
    out_t, out_dt, out_mean, out_cnt, out_sat, out_stat, out_zero, out_flag = out
    C = sums.shape[0]
    c_end = anchor + (e_idx + 1) * n - 1
    out_t[j] = t_last + (c_end - c_last) * adc_dt
    out_dt[j] = n * adc_dt
    partial = False
    empty = True
    for ch in range(C):
        if cnt[ch] > 0:
            empty = False
        out_cnt[j, ch] = cnt[ch]
        out_sat[j, ch] = nsat[ch]
        out_stat[j, ch] = nstat[ch]
        out_zero[j, ch] = nzero[ch]
        out_mean[j, ch] = sums[ch] / cnt[ch] if cnt[ch] > 0 else np.nan
        if cnt[ch] < n:
            partial = True
        sums[ch] = 0.0
        cnt[ch] = 0
        nsat[ch] = 0
        nstat[ch] = 0
        nzero[ch] = 0
    f = flag
    if partial:
        f |= 1
    if empty:
        f |= 2
    out_flag[j] = f


@njit(cache=True, nogil=True)
def _decimate_kernel(vals, flags, cnt64, t, dcfg, ist, fst, acc, out):
    """Decimate m samples of C channels into epochs (:class:`Decimator`).

    Parameters
    ----------
    vals, flags : ndarray, shape (m, C)
        Sample values (NaN: no sample) and their S_* bits.
    cnt64, t : ndarray, shape (m,)
        Unwrapped ADC sample counter and sample times, s.
    dcfg : tuple
        (n samples per epoch, ADC period s, max_gap epochs, restart_back samples).
    ist, fst : ndarray
        int64 state [started, anchor, cur_epoch, c_last, pending_flag, dropped,
        has_samples] and float state [t_last], updated in place.
    acc : tuple
        The accumulators (sums, cnt, nsat, nstat, nzero) of the current epoch, each (C,).
    out : tuple
        The eight output arrays of :func:`_alloc_epochs`.

    Returns
    -------
    int
        The number of epochs written.
    """
    n, adc_dt, max_gap, restart_back = dcfg
    sums, cnt, nsat, nstat, nzero = acc
    m, C = vals.shape
    j = 0
    for s in range(m):
        c = cnt64[s]
        if ist[0] == 0:
            ist[0] = 1
            ist[1] = c  # anchor: epochs start at the first sample
            ist[2] = 0
            ist[3] = c - 1
            fst[0] = t[s] - adc_dt
        if c <= ist[3]:
            if ist[3] - c >= restart_back:
                # the sender restarted: close the current epoch (if it holds samples; its
                # time is its nominal end), re-anchor at c
                if ist[6] != 0:
                    _emit(ist[2], n, adc_dt, ist[3], fst[0], ist[1], ist[4], acc, out, j)
                    j += 1
                    ist[6] = 0
                ist[1] = c
                ist[2] = 0
                ist[4] = 4
            else:
                ist[5] += 1  # duplicate or late sample: dropped
                continue
        else:
            e = (c - ist[1]) // n
            if e > ist[2]:
                # close the current epoch (samples lost at its end, or none at all) ...
                _emit(ist[2], n, adc_dt, ist[3], fst[0], ist[1], ist[4], acc, out, j)
                j += 1
                ist[4] = 0
                ist[6] = 0
                # ... and the epochs without any sample between it and this sample's one
                gap = e - ist[2] - 1
                if gap > max_gap:
                    ist[1] = c
                    ist[2] = 0
                    ist[4] = 4
                else:
                    for g in range(gap):
                        _emit(ist[2] + 1 + g, n, adc_dt, ist[3], fst[0], ist[1], 2, acc, out, j)
                        j += 1
                    ist[2] = e
        for ch in range(C):
            v = vals[s, ch]
            if not np.isnan(v):
                sums[ch] += v
                cnt[ch] += 1
                f = flags[s, ch]
                if f & 1:
                    nsat[ch] += 1
                if f & 2:
                    nstat[ch] += 1
                if f & 4:
                    nzero[ch] += 1
            elif flags[s, ch] & 2:
                nstat[ch] += 1
        ist[3] = c
        fst[0] = t[s]
        ist[6] = 1  # the current epoch holds samples
        if c == ist[1] + (ist[2] + 1) * n - 1:
            # last counter slot of the epoch: emit at once (no wait for the next sample)
            _emit(ist[2], n, adc_dt, c, t[s], ist[1], ist[4], acc, out, j)
            j += 1
            ist[4] = 0
            ist[2] += 1
            ist[6] = 0
    return j


@njit(cache=True, nogil=True)
def _unwrap_kernel(raw, ust, out):
    """Counter (m,) integers, reduced modulo 2**32, → unwrapped int64 in ``out``: steps
    modulo 2**32, those of 2**31 or more taken as steps back. ust = [has_last, raw_last,
    unwrapped_last] (the first counter ever starts at its own value)."""
    m = raw.shape[0]
    if m == 0:
        return
    if ust[0] != 0:
        prev = ust[1]
        acc = ust[2]
    else:
        prev = np.int64(raw[0]) % _U32
        acc = prev
    for i in range(m):
        r = np.int64(raw[i]) % _U32
        d = (r - prev) % _U32
        if d >= _U32 // 2:
            d -= _U32
        acc += d
        out[i] = acc
        prev = r
    ust[0] = 1
    ust[1] = prev
    ust[2] = acc


@njit(cache=True, nogil=True)
def _decimate_capacity(c64, ist, n, max_gap):
    """Epochs m samples can produce at most: each closes at most one epoch, plus the
    empty epochs of the gaps before it (max_gap at most), plus 2."""
    prev = ist[3] if ist[0] != 0 else c64[0] - 1
    cap = 2
    for i in range(c64.shape[0]):
        q = (c64[i] - prev) // n + 1
        cap += min(max(q, 1), max_gap + 1)
        prev = c64[i]
    return cap


@njit(cache=True, nogil=True)
def _alloc_epochs(cap, C):
    return (np.empty(cap), np.empty(cap), np.empty((cap, C)), np.empty((cap, C), np.int64),
            np.empty((cap, C), np.int64), np.empty((cap, C), np.int64), np.empty((cap, C), np.int64),
            np.empty(cap, np.uint8))


@njit(cache=True, nogil=True)
def _bus_push_kernel(g, a, st_g, st_a, tg, ta, counter, t, adc, dcfg, ust, ist, fst, acc):
    """The sensor-bus path of :meth:`Preprocessor.push` in one call: the same kernels as
    the step-by-step path (counts → values and flags, counter unwrapping, capacity,
    decimation).

    ``g``, ``a``, ``st_g``, ``st_a``, ``tg``, ``ta`` and ``adc`` are those of
    :func:`_prepare_kernel`; ``counter`` (m,) the raw ADC sample counter, ``t`` (m,) s;
    ``ust`` the unwrapping state (:func:`_unwrap_kernel`); ``dcfg``, ``ist``, ``fst`` and
    ``acc`` those of :func:`_decimate_kernel`. Returns (epochs written, the eight output
    arrays)."""
    n, adc_dt, max_gap, restart_back = dcfg
    m, ng = g.shape
    na = a.shape[1]
    C = 2 * (ng + na)
    vals = np.empty((m, C))
    flags = np.empty((m, C), np.uint8)
    _prepare_kernel(g, a, st_g, st_a, tg, ta, adc, vals, flags)
    c64 = np.empty(m, np.int64)
    _unwrap_kernel(counter, ust, c64)
    cap = _decimate_capacity(c64, ist, n, max_gap) if m else 1
    o = _alloc_epochs(cap, C)
    k = _decimate_kernel(vals, flags, c64, t, dcfg, ist, fst, acc, o)
    return k, o


@dataclass
class DecimatedBlock:
    """Epochs out of :class:`Decimator`: t (m,) end time of each epoch (s); dt (m,) epoch
    length (s); mean (m, C) channel means of the samples present (NaN: none); count
    (m, C) samples averaged; n_sat, n_status, n_zero (m, C) samples with each flag;
    flags (m,) EP_* bits.

    Attributes
    ----------
    t, dt : ndarray, shape (m,)
        End time and length of each epoch, s.
    mean : ndarray, shape (m, C)
        Channel means, engineering units (NaN: no sample).
    count, n_sat, n_status, n_zero : ndarray of int64, shape (m, C)
        Samples averaged, and those with each S_* flag.
    flags : ndarray of uint8, shape (m,)
        EP_* bits.
    """

    t: np.ndarray
    dt: np.ndarray
    mean: np.ndarray
    count: np.ndarray
    n_sat: np.ndarray
    n_status: np.ndarray
    n_zero: np.ndarray
    flags: np.ndarray

    def __len__(self) -> int:
        return int(self.t.shape[0])


class Decimator:
    """Stateful decimation + averaging of C channels sampled at the ADC rate.

    Epoch j holds the samples with counter c ∈ [c0 + j·n, c0 + (j+1)·n − 1], c0 the first
    sample's counter (or, with ``align=True``, c0 rounded down to a multiple of n so that
    epochs line up with the unit's counter; the first epoch may then be partial). Its
    time is the time of its last counter slot (measured if that sample arrived, else
    extrapolated from the last sample present with the nominal ADC period).

    Args:
        n: ADC samples per epoch (≥ 1). adc_rate_hz: ADC sample rate.
        n_channels: C. max_gap_epochs: a counter jump of more epochs than this re-anchors
        (no NaN filling); restart_back: a counter going back by at least this many samples
        is a sender restart (smaller steps back are duplicates/late samples, dropped).

    Parameters
    ----------
    n : int
        ADC samples per epoch (≥ 1).
    adc_rate_hz : float
        ADC sample rate, Hz.
    n_channels : int
        Channels C.
    max_gap_epochs : int, optional
        A counter jump of more epochs than this re-anchors (no NaN filling).
    restart_back : int, optional
        A counter going back by at least this many samples is a sender restart.
    align : bool, optional
        Anchor the epochs on counter multiples of n.
    """

    def __init__(self, n: int, adc_rate_hz: float, n_channels: int, max_gap_epochs: int = 1000,
                 restart_back: int = 1000, align: bool = False):
        if int(n) < 1:
            raise ValueError("n must be >= 1")
        if not adc_rate_hz > 0:
            raise ValueError("adc_rate_hz must be positive")
        self.n = int(n)
        self.adc_dt = 1.0 / float(adc_rate_hz)
        self.C = int(n_channels)
        self.max_gap = int(max_gap_epochs)
        self.restart_back = int(restart_back)
        self.align = bool(align)
        self.ist = np.zeros(7, np.int64)
        self.ist[2] = -1
        self.fst = np.zeros(1)
        self.sums = np.zeros(self.C)
        self.cnt = np.zeros(self.C, np.int64)
        self.nsat = np.zeros(self.C, np.int64)
        self.nstat = np.zeros(self.C, np.int64)
        self.nzero = np.zeros(self.C, np.int64)
        self._ust = np.zeros(3, np.int64)  # counter unwrapping: [has_last, raw_last, unwrapped_last]
        self._next_index = 0

    def _config(self) -> tuple[int, float, int, int]:
        """The kernels' decimation constants: (n, adc_dt, max_gap, restart_back)."""
        return self.n, self.adc_dt, self.max_gap, self.restart_back

    def _acc(self) -> tuple[np.ndarray, ...]:
        """The accumulators of the current epoch: (sums, cnt, nsat, nstat, nzero)."""
        return self.sums, self.cnt, self.nsat, self.nstat, self.nzero

    @property
    def dropped(self) -> int:
        """Samples dropped as duplicates or late."""
        return int(self.ist[5])

    def _unwrap(self, counter, m) -> np.ndarray:
        if counter is None:
            c = self._next_index + np.arange(m, dtype=np.int64)
            self._next_index += m
            return c
        raw = np.asarray(counter)
        if raw.shape != (m,):
            raise ValueError(f"counter must be ({m},)")
        if raw.dtype.kind not in "iu":
            raw = raw.astype(np.int64)
        out = np.empty(m, np.int64)
        _unwrap_kernel(raw, self._ust, out)  # steps back are negative
        return out

    def push(self, values, t, counter=None, flags=None) -> DecimatedBlock:
        """Feed m ADC samples: values (m, C) (NaN = no sample), t (m,) sample times (s),
        counter (m,) ADC sample counter (uint32, wraps; None: consecutive samples),
        flags (m, C) uint8 S_* bits. Returns the epochs completed by these samples.

        Parameters
        ----------
        values : ndarray, shape (m, C)
            Sample values in engineering units (NaN = no sample).
        t : ndarray, shape (m,)
            Sample times, s.
        counter : ndarray, shape (m,), optional
            ADC sample counter (uint32, wraps); None: consecutive samples.
        flags : ndarray of uint8, shape (m, C), optional
            S_* bits per sample.

        Returns
        -------
        DecimatedBlock
            The epochs these samples complete.
        """
        v = np.ascontiguousarray(values, dtype=float)
        if v.ndim != 2 or v.shape[1] != self.C:
            raise ValueError(f"values must be (m, {self.C}), got {v.shape}")
        m = v.shape[0]
        tt = np.ascontiguousarray(t, dtype=float).reshape(-1)
        if tt.shape != (m,):
            raise ValueError(f"t must be ({m},)")
        f = np.zeros((m, self.C), np.uint8) if flags is None else np.ascontiguousarray(flags, dtype=np.uint8)
        c64 = self._unwrap(counter, m)
        if self.align and self.ist[0] == 0 and m:
            # anchor on a multiple of n: start as if the epoch had begun at that counter
            c0 = int(c64[0])
            a = (c0 // self.n) * self.n
            self.ist[0] = 1
            self.ist[1] = a
            self.ist[2] = (c0 - a) // self.n
            self.ist[3] = c0 - 1
            self.fst[0] = tt[0] - self.adc_dt
        # capacity: every sample closes at most one epoch, plus the empty epochs of gaps
        cap = _decimate_capacity(c64, self.ist, self.n, self.max_gap) if m else 1
        out = _alloc_epochs(cap, self.C)
        k = _decimate_kernel(v, f, c64, tt, self._config(), self.ist, self.fst, self._acc(), out)
        return DecimatedBlock(*(a[:k] for a in out))

    def flush(self) -> DecimatedBlock:
        """Emit the incomplete current epoch (if it holds any sample), flagged EP_FLUSHED
        (+ EP_PARTIAL); its time is its last sample's time and dt the span it covers.

        Returns
        -------
        DecimatedBlock
            The current incomplete epoch (one row) or an empty block.
        """
        empty = DecimatedBlock(np.zeros(0), np.zeros(0), np.zeros((0, self.C)), np.zeros((0, self.C), np.int64),
                               np.zeros((0, self.C), np.int64), np.zeros((0, self.C), np.int64),
                               np.zeros((0, self.C), np.int64), np.zeros(0, np.uint8))
        if self.ist[0] == 0 or self.ist[6] == 0:
            return empty
        start = self.ist[1] + self.ist[2] * self.n
        span = int(self.ist[3] - start + 1)
        cnt = self.cnt.copy()
        mean = np.where(cnt > 0, self.sums / np.maximum(cnt, 1), np.nan)
        flag = EP_FLUSHED | (EP_PARTIAL if np.any(cnt < self.n) else 0) | int(self.ist[4])
        blk = DecimatedBlock(np.array([self.fst[0]]), np.array([span * self.adc_dt]), mean[None, :],
                             cnt[None, :], self.nsat.copy()[None, :], self.nstat.copy()[None, :],
                             self.nzero.copy()[None, :], np.array([flag], np.uint8))
        for a in (self.sums, self.cnt, self.nsat, self.nstat, self.nzero):
            a[...] = 0
        self.ist[2] += 1  # the next sample starts a new epoch
        self.ist[6] = 0
        self.ist[4] = 0
        return blk


# --------------------------------------------------------------------------------------
# calibration file
# --------------------------------------------------------------------------------------

Finite = Annotated[float, Field(allow_inf_nan=False)]
_MAX_POLY = 4


class ModuleCalibration(BaseModel):
    """One ``[[gyro]]`` / ``[[accel]]`` table of a calibration file (SI units: rad/s for
    gyros, m/s² for accelerometers; temperatures °C).

    Attributes
    ----------
    index : int
        Module number, 1-based.
    bias : float
        Bias, u (rad/s or m/s²).
    scale_factor : float
        Scale-factor error s (dimensionless, |s| < 0.5).
    axis : list of float, optional
        Actual sensitive axis in the instrument frame (normalised on use).
    temp_ref_c : float
        Reference temperature of the polynomials, °C.
    bias_tc, sf_tc : float or list of float
        Polynomial coefficients in (T − temp_ref_c)^1.., u/°C^j and 1/°C^j.
    adc_scale : float, optional
        u per count (default: the preset's LSB).
    adc_offset : float
        Offset, counts.
    """

    model_config = ConfigDict(extra="forbid", defer_build=True)  # validator built on first use (start-up)
    index: Annotated[int, Field(ge=1, le=16)]
    bias: Finite = 0.0
    scale_factor: Annotated[float, Field(gt=-0.5, lt=0.5, allow_inf_nan=False)] = 0.0
    axis: list[Finite] | None = None
    temp_ref_c: Annotated[float, Field(ge=-60.0, le=125.0)] = 25.0
    bias_tc: Finite | list[Finite] = Field(0.0, validate_default=True)
    sf_tc: Finite | list[Finite] = Field(0.0, validate_default=True)
    adc_scale: Annotated[float, Field(gt=0.0, allow_inf_nan=False)] | None = None
    adc_offset: Finite = 0.0

    @field_validator("bias_tc", "sf_tc")
    @classmethod
    def _poly(cls, v):
        lst = [v] if isinstance(v, (int, float)) else list(v)
        if not 1 <= len(lst) <= _MAX_POLY:
            raise ValueError(f"give 1 to {_MAX_POLY} coefficients (per °C, per °C², ...)")
        return lst

    @field_validator("axis")
    @classmethod
    def _axis(cls, v):
        if v is None:
            return v
        if len(v) != 3:
            raise ValueError("axis must be [x, y, z]")
        nrm = math.sqrt(sum(x * x for x in v))
        if not nrm > 1e-6:
            raise ValueError("axis must be a non-zero vector")
        return v


class CalibrationFile(BaseModel):
    """A calibration file: ``version = 1``, optional ``[meta]``, ``[[gyro]]`` and
    ``[[accel]]`` module tables.

    Attributes
    ----------
    version : int
        File format version (1).
    meta : dict
        Free-form provenance.
    gyro, accel : list of ModuleCalibration
        The module tables.
    """

    model_config = ConfigDict(extra="forbid", defer_build=True)  # validator built on first use (start-up)
    version: int = 1
    meta: dict[str, Any] = {}
    gyro: list[ModuleCalibration] = []
    accel: list[ModuleCalibration] = []

    @field_validator("version")
    @classmethod
    def _version(cls, v):
        if v != 1:
            raise ValueError(f"unsupported calibration format version {v} (this is version 1)")
        return v

    @model_validator(mode="after")
    def _unique(self):
        for kind in ("gyro", "accel"):
            seen: dict[int, int] = {}
            for i, mc in enumerate(getattr(self, kind)):
                if mc.index in seen:
                    raise ValueError(f"{kind}[{i}]: module index {mc.index} given twice "
                                     f"(also {kind}[{seen[mc.index]}])")
                seen[mc.index] = i
        return self


@dataclass
class ChannelCalibration:
    """Calibration of the N modules of one kind as arrays (identity where a module has no
    table): bias (N,), scale_factor (N,), temp_ref_c (N,), bias_tc (N, P), sf_tc (N, P)
    (polynomial coefficients of ΔT^1..ΔT^P), axes (N, 3) unit rows (instrument frame),
    adc_scale (N,) (NaN: the preset's LSB), adc_offset (N,) counts.

    Parameters
    ----------
    bias, scale_factor, temp_ref_c : ndarray, shape (N,)
        Bias (u), scale-factor error, reference temperature (°C).
    bias_tc, sf_tc : ndarray, shape (N, P)
        Temperature polynomial coefficients.
    axes : ndarray, shape (N, 3)
        Unit sensitive axes, instrument frame.
    adc_scale, adc_offset : ndarray, shape (N,)
        u per count (NaN: the preset's LSB) and offset, counts.
    """

    bias: np.ndarray
    scale_factor: np.ndarray
    temp_ref_c: np.ndarray
    bias_tc: np.ndarray
    sf_tc: np.ndarray
    axes: np.ndarray
    adc_scale: np.ndarray
    adc_offset: np.ndarray

    def apply(self, z, temp_c) -> np.ndarray:
        """z_corrected = (z − b(T)) / (1 + s(T)) for z (m, N), temperatures (m, N) °C
        (NaN temperatures must be filled by the caller; see Preprocessor).

        Parameters
        ----------
        z : ndarray, shape (m, N)
            Readings, u.
        temp_c : ndarray, shape (m, N)
            Module temperatures, °C (no NaN).

        Returns
        -------
        ndarray, shape (m, N)
            Calibrated readings, u.
        """
        cnz = np.count_nonzero  # (C-level: cheaper than .any() on these few values)
        if not (cnz(self.bias) or cnz(self.scale_factor) or cnz(self.bias_tc) or cnz(self.sf_tc)):
            # no calibration: z − 0 and / (1 + 0) change no value; only a temperature
            # whose polynomial powers overflow (0·inf = NaN) or a NaN could, so those take
            # the general path
            tc = np.asarray(temp_c, dtype=float)
            if cnz(np.abs(tc) < 1e60) == tc.size:
                out = np.array(z, dtype=float)
                if out.shape == tc.shape:
                    return out
        dT = np.asarray(temp_c, dtype=float) - self.temp_ref_c[None, :]
        b = np.broadcast_to(self.bias, dT.shape).copy()
        s = np.broadcast_to(self.scale_factor, dT.shape).copy()
        p = np.ones_like(dT)
        for j in range(self.bias_tc.shape[1]):
            p = p * dT
            b += self.bias_tc[None, :, j] * p
            s += self.sf_tc[None, :, j] * p
        return (np.asarray(z, dtype=float) - b) / (1.0 + s)


def _coeffs(v) -> list[float]:
    return [float(v)] if isinstance(v, (int, float)) else [float(x) for x in v]


class Calibration:
    """A validated calibration file. ``for_kind`` turns it into arrays for one block.

    Parameters
    ----------
    data : CalibrationFile
        The validated file contents.
    source : str, optional
        Where it came from (named in errors).
    """

    def __init__(self, data: CalibrationFile, source: str = "<calibration>"):
        self.data = data
        self.source = str(source)

    def for_kind(self, kind: str, n: int, nominal_axes, max_axis_deviation_deg: float = 10.0) -> ChannelCalibration:
        """Arrays for the n modules of ``kind`` with the nominal axes (n, 3). A module index
        above n, or a calibrated axis more than ``max_axis_deviation_deg`` from its nominal
        axis (a wrong index or sign, not a calibration), is refused naming the file and
        the key.

        Parameters
        ----------
        kind : str
            ``"gyro"`` or ``"accel"``.
        n : int
            Number of modules of that kind.
        nominal_axes : array_like, shape (n, 3)
            Nominal axes, instrument frame.
        max_axis_deviation_deg : float, optional
            Largest accepted angle between a calibrated and its nominal axis, deg.

        Returns
        -------
        ChannelCalibration
            The arrays for the n modules.
        """
        H = np.asarray(nominal_axes, dtype=float)
        H = H / np.linalg.norm(H, axis=1)[:, None]
        tables = getattr(self.data, kind)
        P = max([1] + [len(_coeffs(t.bias_tc)) for t in tables] + [len(_coeffs(t.sf_tc)) for t in tables])
        cal = ChannelCalibration(np.zeros(n), np.zeros(n), np.full(n, 25.0), np.zeros((n, P)), np.zeros((n, P)),
                                 H.copy(), np.full(n, np.nan), np.zeros(n))
        for i, t in enumerate(tables):
            key = f"{kind}.{i}"
            if t.index > n:
                raise ConfigError(f"{self.source}: key '{key}.index': module {t.index} but the block has "
                                  f"only {n} {kind} modules")
            k = t.index - 1
            cal.bias[k] = t.bias
            cal.scale_factor[k] = t.scale_factor
            cal.temp_ref_c[k] = t.temp_ref_c
            btc, stc = _coeffs(t.bias_tc), _coeffs(t.sf_tc)
            cal.bias_tc[k, :len(btc)] = btc
            cal.sf_tc[k, :len(stc)] = stc
            if t.adc_scale is not None:
                cal.adc_scale[k] = t.adc_scale
            cal.adc_offset[k] = t.adc_offset
            if t.axis is not None:
                a = np.asarray(t.axis, dtype=float)
                a = a / np.linalg.norm(a)
                ang = math.degrees(math.acos(min(1.0, max(-1.0, float(a @ H[k])))))
                if ang > max_axis_deviation_deg:
                    raise ConfigError(f"{self.source}: key '{key}.axis': {ang:.2f}° from the nominal axis of "
                                      f"{kind} {t.index} (more than {max_axis_deviation_deg}°: wrong index or sign?)")
                cal.axes[k] = a
        if np.linalg.matrix_rank(cal.axes) < 3:
            raise ConfigError(f"{self.source}: key '{kind}': the calibrated axes do not span 3-D")
        return cal

    def to_dict(self) -> dict:
        """The calibration as plain data (``None`` fields left out).

        Returns
        -------
        dict
            The file's contents as TOML-ready data.
        """
        d = self.data.model_dump(exclude_none=True)
        return d


def load_calibration(path: str | Path) -> Calibration:
    """Read and validate a calibration TOML; errors name the file, the key and the reason.

    Parameters
    ----------
    path : str or Path
        Calibration TOML.

    Returns
    -------
    Calibration
        The validated calibration.
    """
    p = Path(path)
    data = load_toml(p)
    return Calibration(validate(CalibrationFile, data, p), str(p))


def save_calibration(path: str | Path, cal: Calibration | CalibrationFile | dict) -> None:
    """Write a calibration TOML (the format :func:`load_calibration` reads).

    Parameters
    ----------
    path : str or Path
        File to write.
    cal : Calibration, CalibrationFile or dict
        The calibration (a dict is validated first).
    """
    if isinstance(cal, Calibration):
        d = cal.to_dict()
    elif isinstance(cal, CalibrationFile):
        d = cal.model_dump(exclude_none=True)
    else:
        d = validate(CalibrationFile, cal, "<calibration>").model_dump(exclude_none=True)
    if not d.get("meta"):
        d.pop("meta", None)
    Path(path).write_bytes(tomli_w.dumps(d).encode())


# --------------------------------------------------------------------------------------
# counts → units
# --------------------------------------------------------------------------------------

def counts_to_units(counts, scale, offset=0.0, bits: int = 12):
    """Raw ADC counts (m, N) → (values (m, N) float, flags (m, N) uint8 S_* bits).

    value = (count − offset)·scale (per-module scale u/count and offset counts);
    S_SAT where the count is at an end code −2^(bits−1) or 2^(bits−1) − 1; S_ZERO where it
    is exactly 0 (the dead code).

    Parameters
    ----------
    counts : array_like, shape (m, N)
        Raw ADC codes.
    scale : float or array_like, shape (N,)
        u per count (rad/s or m/s² per count).
    offset : float or array_like, shape (N,), optional
        Offset, counts.
    bits : int, optional
        ADC resolution, bits.

    Returns
    -------
    values : ndarray, shape (m, N)
        Engineering values, u.
    flags : ndarray of uint8, shape (m, N)
        S_SAT / S_ZERO bits.
    """
    c = np.asarray(counts)
    lo, hi = -(2 ** (bits - 1)), 2 ** (bits - 1) - 1
    v = (c.astype(float) - np.asarray(offset, float)) * np.asarray(scale, float)
    f = np.where((c <= lo) | (c >= hi), S_SAT, 0).astype(np.uint8)
    f |= np.where(c == 0, S_ZERO, 0).astype(np.uint8)
    return v, f


# --------------------------------------------------------------------------------------
# the whole pre-processing
# --------------------------------------------------------------------------------------

@dataclass
class Epochs:
    """Pre-processed epochs (engineering units, calibrated, instrument frame).

    t (m,) end time of each epoch, s; dt (m,) s; gyro (m, Ng) rad/s; accel (m, Na) m/s²;
    temp_gyro, temp_accel (m, N) mean module temperatures °C (NaN: none);
    n_gyro, n_accel (m, N) samples averaged; sat_*, status_*, dead_* (m, N) bool: a sample
    at an end code / the status bit set in a sample / every sample at the dead code;
    temp_held_* (m, N) bool: the temperature was held (no reading this epoch);
    flags (m,) EP_* bits.

    Parameters
    ----------
    t, dt : ndarray, shape (m,)
        Epoch end times and lengths, s.
    gyro, accel : ndarray, shape (m, N)
        Calibrated means, rad/s and m/s², per module (sensor axis).
    temp_gyro, temp_accel, n_gyro, n_accel, sat_gyro, sat_accel, status_gyro, status_accel, dead_gyro, dead_accel, temp_held_gyro, temp_held_accel, flags
        As in the class description above (°C, counts, bool, EP_* bits).
    """

    t: np.ndarray
    dt: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    temp_gyro: np.ndarray
    temp_accel: np.ndarray
    n_gyro: np.ndarray
    n_accel: np.ndarray
    sat_gyro: np.ndarray
    sat_accel: np.ndarray
    status_gyro: np.ndarray
    status_accel: np.ndarray
    dead_gyro: np.ndarray
    dead_accel: np.ndarray
    temp_held_gyro: np.ndarray
    temp_held_accel: np.ndarray
    flags: np.ndarray

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def epoch_block(self):
        """The chain's EpochBlock (t, dt, gyro, accel; temperatures in aux).

        Returns
        -------
        EpochBlock
            t, dt, gyro, accel and the module temperatures as aux columns.
        """
        aux = {}
        ng, na = self.temp_gyro.shape[1], self.temp_accel.shape[1]
        names = _TEMP_NAMES.get((ng, na))
        if names is None:
            names = _TEMP_NAMES[(ng, na)] = ([f"temp_gyro_{k + 1}" for k in range(ng)],
                                             [f"temp_accel_{k + 1}" for k in range(na)])
        for k, name in enumerate(names[0]):
            aux[name] = self.temp_gyro[:, k]
        for k, name in enumerate(names[1]):
            aux[name] = self.temp_accel[:, k]
        return EpochBlock(self.t, self.dt, self.gyro, self.accel, aux)


_TEMP_NAMES: dict[tuple[int, int], tuple[list[str], list[str]]] = {}
"""aux column names of the module temperatures, per (N_g, N_a)"""


@njit(cache=True, nogil=True)
def _prepare_kernel(g, a, st_g, st_a, tg, ta, adc, vals, flags):
    """One pass over m integer ADC samples: engineering values and S_* flags of every
    channel, laid out as the decimator's (m, C) input [gyro, accel, temp gyro, temp accel].

    ``g`` (m, N_g) and ``a`` (m, N_a) int64 codes; ``st_g``, ``st_a`` (m,) status words
    (bit k = module k + 1); ``tg``, ``ta`` module temperatures, °C; ``adc`` =
    (scale_g, off_g, scale_a, off_a, lo_g, hi_g, lo_a, hi_a): per-module scale (rad/s
    or m/s² per count) and offset (counts) and the end codes flagging saturation;
    ``vals``, ``flags`` (m, C) the outputs."""
    scale_g, off_g, scale_a, off_a, lo_g, hi_g, lo_a, hi_a = adc
    m, ng = g.shape
    na = a.shape[1]
    for i in range(m):
        sg, sa = st_g[i], st_a[i]
        for k in range(ng):
            c = g[i, k]
            vals[i, k] = (c - off_g[k]) * scale_g[k]
            f = 0
            if c <= lo_g or c >= hi_g:
                f |= S_SAT
            if c == 0:
                f |= S_ZERO
            if (sg >> k) & 1:
                f |= S_STATUS
            flags[i, k] = f
            vals[i, ng + na + k] = tg[i, k]
            flags[i, ng + na + k] = 0
        for k in range(na):
            c = a[i, k]
            vals[i, ng + k] = (c - off_a[k]) * scale_a[k]
            f = 0
            if c <= lo_a or c >= hi_a:
                f |= S_SAT
            if c == 0:
                f |= S_ZERO
            if (sa >> k) & 1:
                f |= S_STATUS
            flags[i, ng + k] = f
            vals[i, 2 * ng + na + k] = ta[i, k]
            flags[i, 2 * ng + na + k] = 0


def _status_matrix(st, m, n):
    if st is None:
        return np.zeros((m, n), bool)
    a = np.asarray(st)
    if a.ndim == 1:  # packet word: bit k−1 = module k
        return ((a.astype(np.int64)[:, None] >> np.arange(n)[None, :]) & 1).astype(bool)
    if a.shape != (m, n):
        raise ValueError(f"status must be (m,) words or (m, {n}), got {a.shape}")
    return a != 0


class Preprocessor:
    """Counts in, calibrated epochs out, for one block of N_g gyro and N_a accelerometer
    modules (stateful across calls).

    Parameters
    ----------
    n : int
        ADC samples per epoch.
    gyro, accel : SensorParams
        The sensor parameters of each kind (range, adc_bits, adc_rate_hz: the ADC scale
        LSB = 2·range/2^bits).
    h_gyro, h_accel : array_like, shape (N, 3)
        Nominal sensor axes in the instrument frame.
    calibration : Calibration or path, optional
        Per-module bias, scale factor and axis (docs/fusion-fdi.md §2).
    adc_rate_hz : float, optional
        ADC sample rate, Hz (default: the gyro parameters' ``adc_rate_hz``).
    align : bool
        Anchor the epochs on counter multiples of n.
    max_gap_epochs : int
        A sample-counter jump of more epochs than this re-anchors the epoch grid.
    """

    def __init__(self, n: int, gyro, accel, h_gyro, h_accel, calibration: Calibration | str | Path | None = None,
                 adc_rate_hz: float | None = None, align: bool = False, max_gap_epochs: int = 1000):
        self.n = int(n)
        self.hg_nom = np.asarray(h_gyro, dtype=float)
        self.ha_nom = np.asarray(h_accel, dtype=float)
        self.ng, self.na = self.hg_nom.shape[0], self.ha_nom.shape[0]
        if calibration is not None and not isinstance(calibration, Calibration):
            calibration = load_calibration(calibration)
        self.calibration = calibration
        if calibration is not None:
            self.cal_g = calibration.for_kind("gyro", self.ng, self.hg_nom)
            self.cal_a = calibration.for_kind("accel", self.na, self.ha_nom)
        else:
            self.cal_g = Calibration(CalibrationFile()).for_kind("gyro", self.ng, self.hg_nom)
            self.cal_a = Calibration(CalibrationFile()).for_kind("accel", self.na, self.ha_nom)
        rate = float(adc_rate_hz if adc_rate_hz is not None else gyro.adc_rate_hz)
        self.bits_g, self.bits_a = int(gyro.adc_bits), int(accel.adc_bits)
        lsb_g = 2.0 * gyro.range / 2.0 ** gyro.adc_bits
        lsb_a = 2.0 * accel.range / 2.0 ** accel.adc_bits
        self.scale_g = np.where(np.isnan(self.cal_g.adc_scale), lsb_g, self.cal_g.adc_scale)
        self.scale_a = np.where(np.isnan(self.cal_a.adc_scale), lsb_a, self.cal_a.adc_scale)
        self.range_g, self.range_a = float(gyro.range), float(accel.range)
        C = 2 * (self.ng + self.na)
        self.dec = Decimator(self.n, rate, C, max_gap_epochs=max_gap_epochs, align=align)
        self._t_hold = np.concatenate([self.cal_g.temp_ref_c, self.cal_a.temp_ref_c])
        self._kernel_args = None  # (sources, derived constant arguments of _prepare_kernel)

    @property
    def h_gyro(self) -> np.ndarray:
        """Calibrated gyro axes (N_g, 3), instrument frame — use these in fusion/FDI."""
        return self.cal_g.axes.copy()

    @property
    def h_accel(self) -> np.ndarray:
        return self.cal_a.axes.copy()

    @property
    def epoch_resolution_gyro(self) -> np.ndarray:
        """Quantum of a complete epoch value (LSB/n / (1 + s)), rad/s."""
        return self.scale_g / self.n / (1.0 + self.cal_g.scale_factor)

    @property
    def epoch_resolution_accel(self) -> np.ndarray:
        return self.scale_a / self.n / (1.0 + self.cal_a.scale_factor)

    def push(self, t, gyro_counts, accel_counts, temp_gyro=None, temp_accel=None, status_gyro=None,
             status_accel=None, counter=None) -> Epochs:
        """Feed m ADC samples (one per packet): t (m,) s; *_counts (m, N) int (raw codes,
        NaN allowed in a float array for a missing sample); temp_* (m, N) °C (NaN: no
        reading); status_* (m,) uint16 words (bit k−1 = module k) or (m, N) bool; counter
        (m,) ADC sample counter. Returns the completed epochs.

        Parameters
        ----------
        t : array_like, shape (m,)
            Sample times, s.
        gyro_counts, accel_counts : array_like, shape (m, N_g), (m, N_a)
            Raw ADC codes (a float array may hold NaN for a missing sample).
        temp_gyro, temp_accel : array_like, shape (m, N), optional
            Module temperatures, °C (NaN: no reading).
        status_gyro, status_accel : array_like, optional
            (m,) uint16 status words (bit k−1 = module k) or (m, N) bool.
        counter : array_like, shape (m,), optional
            ADC sample counter (wraps modulo 2**32).

        Returns
        -------
        Epochs
            The epochs these samples complete.
        """
        g = np.asarray(gyro_counts)
        a = np.asarray(accel_counts)
        m = g.shape[0]
        if g.shape != (m, self.ng) or a.shape != (m, self.na):
            raise ValueError(f"counts must be (m, {self.ng}) and (m, {self.na})")
        words = (status_gyro is not None and status_accel is not None and np.ndim(status_gyro) == 1
                 and np.ndim(status_accel) == 1)
        if g.dtype.kind == "i" and a.dtype.kind == "i" and words:
            # the sensor-bus path: integer codes and per-packet status words, one pass
            C = 2 * (self.ng + self.na)
            tg = np.full((m, self.ng), np.nan) if temp_gyro is None else np.asarray(temp_gyro, float)
            ta = np.full((m, self.na), np.nan) if temp_accel is None else np.asarray(temp_accel, float)
            src = (self.scale_g, self.cal_g.adc_offset, self.scale_a, self.cal_a.adc_offset,
                   self.bits_g, self.bits_a)
            ka = self._kernel_args
            k0 = None if ka is None else ka[0]
            if (k0 is None or k0[0] is not src[0] or k0[1] is not src[1] or k0[2] is not src[2]
                    or k0[3] is not src[3] or k0[4] is not src[4] or k0[5] is not src[5]):
                # the kernel's constant arguments, derived once (again if one is replaced)
                ka = self._kernel_args = (src, (
                    np.ascontiguousarray(np.broadcast_to(self.scale_g, (self.ng,)), float),
                    np.ascontiguousarray(np.broadcast_to(self.cal_g.adc_offset, (self.ng,)), float),
                    np.ascontiguousarray(np.broadcast_to(self.scale_a, (self.na,)), float),
                    np.ascontiguousarray(np.broadcast_to(self.cal_a.adc_offset, (self.na,)), float),
                    -(2 ** (self.bits_g - 1)), 2 ** (self.bits_g - 1) - 1,
                    -(2 ** (self.bits_a - 1)), 2 ** (self.bits_a - 1) - 1))
            dec = self.dec
            tt = np.ascontiguousarray(t, dtype=float).reshape(-1)
            cn = None if counter is None else np.asarray(counter)
            sg, sa = np.asarray(status_gyro), np.asarray(status_accel)
            if (cn is not None and cn.shape == (m,) and cn.dtype.kind in "iu" and tt.shape == (m,)
                    and sg.dtype.kind in "iu" and sa.dtype.kind in "iu" and (dec.ist[0] or not dec.align)):
                # the whole bus path in one kernel call (the same kernels as below)
                k, out = _bus_push_kernel(
                    np.ascontiguousarray(g), np.ascontiguousarray(a), np.ascontiguousarray(sg),
                    np.ascontiguousarray(sa), np.ascontiguousarray(tg), np.ascontiguousarray(ta),
                    np.ascontiguousarray(cn), tt, ka[1], dec._config(), dec._ust, dec.ist, dec.fst, dec._acc())
                return self._finish(DecimatedBlock(out[0][:k], out[1][:k], out[2][:k], out[3][:k], out[4][:k],
                                                   out[5][:k], out[6][:k], out[7][:k]))
            vals = np.empty((m, C))
            flags = np.empty((m, C), np.uint8)
            _prepare_kernel(np.ascontiguousarray(g, np.int64), np.ascontiguousarray(a, np.int64),
                            np.asarray(status_gyro, np.int64), np.asarray(status_accel, np.int64),
                            np.ascontiguousarray(tg), np.ascontiguousarray(ta), ka[1], vals, flags)
            return self._finish(dec.push(vals, t, counter, flags))
        vg, fg = counts_to_units(np.nan_to_num(g.astype(float), nan=0.0), self.scale_g, self.cal_g.adc_offset,
                                 self.bits_g)
        va, fa = counts_to_units(np.nan_to_num(a.astype(float), nan=0.0), self.scale_a, self.cal_a.adc_offset,
                                 self.bits_a)
        if np.issubdtype(g.dtype, np.floating):
            vg[np.isnan(g)] = np.nan
        if np.issubdtype(a.dtype, np.floating):
            va[np.isnan(a)] = np.nan
        fg |= np.where(_status_matrix(status_gyro, m, self.ng), S_STATUS, 0).astype(np.uint8)
        fa |= np.where(_status_matrix(status_accel, m, self.na), S_STATUS, 0).astype(np.uint8)
        tg = np.full((m, self.ng), np.nan) if temp_gyro is None else np.asarray(temp_gyro, float)
        ta = np.full((m, self.na), np.nan) if temp_accel is None else np.asarray(temp_accel, float)
        vals = np.concatenate([vg, va, tg, ta], axis=1)
        flags = np.concatenate([fg, fa, np.zeros((m, self.ng + self.na), np.uint8)], axis=1)
        return self._finish(self.dec.push(vals, t, counter, flags))

    def push_packets(self, pk) -> Epochs:
        """Feed decoded IMU packets.

        Parameters
        ----------
        pk : redins.io.bus.ImuPackets
            IMU packets from the bus decoder (counts, temperatures, status, counter).

        Returns
        -------
        Epochs
            The epochs these samples complete: calibrated means in SI units, instrument
            frame, with the per-module flags.
        """
        return self.push(pk.t, pk.gyro, pk.accel, pk.temp_gyro, pk.temp_accel, pk.status_gyro,
                         pk.status_accel, counter=pk.counter)

    def flush(self) -> Epochs:
        """Emit the incomplete last epoch (flagged EP_FLUSHED).

        Returns
        -------
        Epochs
            The incomplete last epoch (or none).
        """
        return self._finish(self.dec.flush())

    def _finish(self, d: DecimatedBlock) -> Epochs:
        ng, na = self.ng, self.na
        m = len(d)
        sl_g, sl_a = slice(0, ng), slice(ng, ng + na)
        sl_tg, sl_ta = slice(ng + na, 2 * ng + na), slice(2 * ng + na, 2 * (ng + na))
        temps = d.mean[:, ng + na:]
        held = np.isnan(temps)
        # hold the last valid temperature per module (forward fill, carried across blocks)
        if m and not np.count_nonzero(held):  # every module read its temperature: nothing to hold
            filled = temps
            self._t_hold = temps[-1].copy()
        elif m:
            idx = np.where(~held, np.arange(m)[:, None], -1)
            last = np.maximum.accumulate(idx, axis=0)
            filled = np.where(last >= 0, temps[np.maximum(last, 0), np.arange(temps.shape[1])[None, :]],
                              self._t_hold[None, :])
            self._t_hold = filled[-1].copy()
        else:
            filled = temps
        zg = self.cal_g.apply(d.mean[:, sl_g], filled[:, :ng])
        za = self.cal_a.apply(d.mean[:, sl_a], filled[:, ng:])
        cnt = d.count
        return Epochs(
            t=d.t, dt=d.dt, gyro=zg, accel=za,
            temp_gyro=d.mean[:, sl_tg], temp_accel=d.mean[:, sl_ta],
            n_gyro=cnt[:, sl_g], n_accel=cnt[:, sl_a],
            sat_gyro=d.n_sat[:, sl_g] > 0, sat_accel=d.n_sat[:, sl_a] > 0,
            status_gyro=d.n_status[:, sl_g] > 0, status_accel=d.n_status[:, sl_a] > 0,
            dead_gyro=(cnt[:, sl_g] > 0) & (d.n_zero[:, sl_g] == cnt[:, sl_g]),
            dead_accel=(cnt[:, sl_a] > 0) & (d.n_zero[:, sl_a] == cnt[:, sl_a]),
            temp_held_gyro=held[:, :ng], temp_held_accel=held[:, ng:],
            flags=d.flags,
        )
