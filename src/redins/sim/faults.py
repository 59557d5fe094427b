"""Sensor faults injected into a :class:`~redins.sim.modules.ModuleBank` at scheduled times.

A :class:`Fault` names the sensor (``kind`` gyro|accel, ``index`` 1..N), the ``type``,
the window ``[t_start, t_end)`` (``t_end`` omitted = until the end of the run; after
``t_end`` the fault is cleared and its effect disappears) and its size in SI:

=============  ==========================  ========================================  =======
type           effect                      ``magnitude`` (SI)                        where
=============  ==========================  ========================================  =======
bias_step      output bias += m            rad/s | m/s²                              analog
drift_ramp     bias += m·(t − t_start)     rad/s² | m/s³                             analog
noise          white-noise σ × m           factor (≥ 0)                              analog
scale_jump     scale-factor error += m     relative (0.01 = 1 %)                     analog
spikes         single-sample outliers of   amplitude rad/s | m/s²; ``rate_hz``        digital
               ±m (random sign) at Poisson events per second
               times
stuck          output frozen at the last   (unused)                                  digital
               code before t_start
dead           constant code round(m/LSB)  output value, default 0                   digital
=============  ==========================  ========================================  =======

"analog" faults act on the sensing element, before the module's low-pass filter and ADC
(so they are filtered, quantised and saturate like a real input); "digital" faults act on
the ADC codes after the converter (a glitching or frozen converter / bus interface: not
filtered, clipped to the end codes). Status: a ``dead`` module sets the module-status bit
``STATUS_DEAD`` (the module's own watchdog sees that its converter stopped); a ``stuck``
module does not (a frozen value looks valid to the module; only redundancy can find it).

Datasheet-unit aliases (converted once, exactly one of ``magnitude*`` may be given):
``magnitude_dps`` (°/s), ``magnitude_dph`` (°/h), ``magnitude_mg`` (mg), ``magnitude_ppm``
(scale_jump, ppm). For ``drift_ramp`` the alias is "that unit per second" (e.g.
``magnitude_dph = 36`` = a drift of 36 °/h more every second). Aliases of the wrong kind
(``magnitude_mg`` on a gyro) are refused.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from redins.core.errors import ConfigError
from redins.sensors.presets import G0

__all__ = ["Fault", "FAULT_CODES", "FaultTable", "build_fault_table"]

FAULT_CODES = {
    "bias_step": 1,
    "drift_ramp": 2,
    "noise": 3,
    "scale_jump": 4,
    "spikes": 5,
    "stuck": 6,
    "dead": 7,
}

_D2R = math.pi / 180.0


class Fault(BaseModel):
    """One scheduled fault of one sensor module (see the module docstring)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kind: Literal["gyro", "accel"]
    index: Annotated[int, Field(ge=1, le=64)]  # 1..N
    type: Literal["bias_step", "drift_ramp", "noise", "scale_jump", "spikes", "stuck", "dead"]
    t_start: Annotated[float, Field(allow_inf_nan=False)]
    t_end: Annotated[float, Field(allow_inf_nan=False)] | None = None
    magnitude: Annotated[float, Field(allow_inf_nan=False)] | None = None
    magnitude_dps: Annotated[float, Field(allow_inf_nan=False)] | None = None
    magnitude_dph: Annotated[float, Field(allow_inf_nan=False)] | None = None
    magnitude_mg: Annotated[float, Field(allow_inf_nan=False)] | None = None
    magnitude_ppm: Annotated[float, Field(allow_inf_nan=False)] | None = None
    rate_hz: Annotated[float, Field(ge=0.0, allow_inf_nan=False)] = 0.0  # spikes only

    @model_validator(mode="after")
    def _check(self):
        if self.t_end is not None and not self.t_end > self.t_start:
            raise ValueError(f"t_end ({self.t_end}) must be greater than t_start ({self.t_start})")
        given = [k for k in ("magnitude", "magnitude_dps", "magnitude_dph", "magnitude_mg", "magnitude_ppm")
                 if getattr(self, k) is not None]
        if len(given) > 1:
            raise ValueError(f"give only one of {', '.join(given)}")
        if self.kind == "gyro" and "magnitude_mg" in given:
            raise ValueError("magnitude_mg is an accelerometer unit; use magnitude, magnitude_dps or magnitude_dph")
        if self.kind == "accel" and ({"magnitude_dps", "magnitude_dph"} & set(given)):
            raise ValueError("°/s and °/h are gyro units; use magnitude (m/s²) or magnitude_mg")
        if "magnitude_ppm" in given and self.type != "scale_jump":
            raise ValueError("magnitude_ppm is only for scale_jump")
        if self.type in ("bias_step", "drift_ramp", "noise", "scale_jump", "spikes") and not given:
            raise ValueError(f"a {self.type} fault needs a magnitude")
        if self.type == "noise" and self.si_magnitude() < 0.0:
            raise ValueError("the noise factor must be >= 0")
        if self.type == "spikes" and not self.rate_hz > 0.0:
            raise ValueError("a spikes fault needs rate_hz > 0")
        return self

    def si_magnitude(self) -> float:
        """The magnitude in SI (aliases converted)."""
        if self.magnitude is not None:
            return float(self.magnitude)
        if self.magnitude_dps is not None:
            return float(self.magnitude_dps) * _D2R
        if self.magnitude_dph is not None:
            return float(self.magnitude_dph) * _D2R / 3600.0
        if self.magnitude_mg is not None:
            return float(self.magnitude_mg) * 1e-3 * G0
        if self.magnitude_ppm is not None:
            return float(self.magnitude_ppm) * 1e-6
        return 0.0

    @property
    def end(self) -> float:
        return math.inf if self.t_end is None else float(self.t_end)


class FaultTable:
    """The faults of one bank as plain arrays for the numba kernels, plus the spike
    event generators (chunk-independent: events are drawn in fixed time blocks)."""

    SPIKE_BLOCK_S = 64.0

    def __init__(self, faults: list[Fault], seed_seq: np.random.SeedSequence):
        self.faults = list(faults)
        f = self.faults
        self.ftype = np.array([FAULT_CODES[x.type] for x in f], dtype=np.int64)
        self.fmod = np.array([x.index - 1 for x in f], dtype=np.int64)
        self.ft0 = np.array([x.t_start for x in f], dtype=np.float64)
        self.ft1 = np.array([x.end for x in f], dtype=np.float64)
        self.fmag = np.array([x.si_magnitude() for x in f], dtype=np.float64)
        self.frate = np.array([x.rate_hz for x in f], dtype=np.float64)
        self._kids = seed_seq.spawn(len(f)) if f else []
        self.reset()

    def reset(self) -> None:
        n = len(self.faults)
        self.frozen = np.full(n, np.nan)  # stuck value (ADC path: code; fast path: value)
        self.frozen_avg = np.full(n, np.nan)
        self._rngs = [np.random.default_rng(k) for k in self._kids]
        self._next_block = [0] * n
        self._events = [np.zeros(0) for _ in range(n)]  # pending times
        self._signs = [np.zeros(0) for _ in range(n)]

    @property
    def has_noise(self) -> bool:
        return bool(np.any(self.ftype == FAULT_CODES["noise"]))

    def spike_events(self, t_lo: float, t_hi: float):
        """Spike events with times in (t_lo, t_hi]: (times, module index, signed amplitude),
        sorted by time. Events at or before t_lo are discarded (time only moves on)."""
        ts, ms, amps = [], [], []
        for f in range(len(self.faults)):
            if self.ftype[f] != FAULT_CODES["spikes"]:
                continue
            t0, t1 = self.ft0[f], self.ft1[f]
            D = self.SPIKE_BLOCK_S
            # generate blocks until they cover t_hi (or the window ends)
            while True:
                b = self._next_block[f]
                bs = t0 + b * D
                if bs > t_hi or bs >= t1:
                    break
                be = min(bs + D, t1)
                g = self._rngs[f]
                k = g.poisson(self.frate[f] * (be - bs))
                tt = np.sort(bs + (be - bs) * g.random(k))
                sg = np.where(g.random(k) < 0.5, -1.0, 1.0)
                self._events[f] = np.concatenate((self._events[f], tt))
                self._signs[f] = np.concatenate((self._signs[f], sg))
                self._next_block[f] = b + 1
            ev, sg = self._events[f], self._signs[f]
            keep = ev > t_lo
            ev, sg = ev[keep], sg[keep]
            sel = ev <= t_hi
            ts.append(ev[sel])
            ms.append(np.full(int(sel.sum()), self.fmod[f], dtype=np.int64))
            amps.append(sg[sel] * self.fmag[f])
            self._events[f], self._signs[f] = ev[~sel], sg[~sel]
        if not ts:
            return np.zeros(0), np.zeros(0, np.int64), np.zeros(0)
        t = np.concatenate(ts)
        m = np.concatenate(ms)
        a = np.concatenate(amps)
        o = np.argsort(t, kind="stable")
        return t[o], m[o], a[o]


def build_fault_table(kind: str, n_modules: int, faults, seed_seq) -> FaultTable:
    """The faults of one bank (those of other kinds are ignored); validates indices."""
    mine = []
    for x in faults or []:
        if isinstance(x, dict):
            try:
                x = Fault.model_validate(x)
            except Exception as exc:  # pydantic ValidationError
                raise ConfigError(f"fault {x!r}: {exc}") from None
        if x.kind != kind:
            continue
        if x.index > n_modules:
            raise ConfigError(f"fault on {x.kind} {x.index}: the bank has only {n_modules} modules")
        mine.append(x)
    return FaultTable(mine, seed_seq)
