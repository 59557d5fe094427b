"""Temperature of each sensor module during a flight, vectorised over time.

    T_amb(h)   = T_ground − L·(min(h, h_trop) − h_ground)        ISA troposphere lapse
    T_k(t, h)  = lag(T_amb)(t) + ΔT_ss·(1 − exp(−(t − t_on)/τ_w)) + o_k      (t ≥ t_on)

* L = 6.5 K/km (ISA), h_trop = 11 km (isothermal above), T_ground at h_ground is the
  scenario's ground temperature (°C), h in metres (MSL).
* Warm-up: the block's self-heating rises exponentially to ΔT_ss (K) with the time
  constant τ_w (minutes, given in s) after power-on at t_on; before t_on there is no
  self-heating.
* o_k: a constant per-module offset (K), drawn once N(0, σ_o²) from a seeded generator
  or given explicitly.
* ``lag``: optional first-order lag of the housing behind the ambient air, time constant
  τ_lag (0 = none). It is the only stateful part; its state is carried across calls, with
  the exact discretisation for the actual (possibly uneven) time steps, so chunked calls
  give the result of one call.

Temperatures are in °C (the conventions allow °C for sensor temperatures), times in s.
"""

from __future__ import annotations

import math

from redins._jit import njit
import numpy as np

__all__ = ["ISA_LAPSE_K_PER_M", "TROPOPAUSE_M", "isa_ambient_c", "TemperatureProfile"]

ISA_LAPSE_K_PER_M = 0.0065
TROPOPAUSE_M = 11000.0


def isa_ambient_c(
    alt_m,
    ground_temp_c: float = 15.0,
    ground_alt_m: float = 0.0,
    lapse_k_per_m: float = ISA_LAPSE_K_PER_M,
    tropopause_m: float = TROPOPAUSE_M,
) -> np.ndarray:
    """Ambient air temperature (°C) at altitude ``alt_m`` (m) from the ground temperature
    with the ISA lapse rate; isothermal above the tropopause."""
    h = np.minimum(np.asarray(alt_m, dtype=float), tropopause_m)
    return ground_temp_c - lapse_k_per_m * (h - ground_alt_m)


@njit(cache=True)
def _lag(t, x, y0, t0, tau, out):
    """First-order lag y' = (x − y)/τ, x held piecewise linear between samples (exact)."""
    y = y0
    tp = t0
    xp = x[0] if x.shape[0] > 0 else 0.0
    for i in range(t.shape[0]):
        h = t[i] - tp
        if h > 0.0:
            a = np.exp(-h / tau)
            # exact response to a linear ramp from xp to x[i] over h
            slope = (x[i] - xp) / h
            y = a * (y - xp) + xp + slope * (h - tau * (1.0 - a))
        out[i] = y
        tp = t[i]
        xp = x[i]
    return y, tp, xp


@njit(cache=True, nogil=True)
def _base(t, alt, alt_scalar, ground_c, ground_alt, lapse, trop, rise, t_on, tau, out):
    """out[i] = ambient(alt_i) + warm-up(t_i) (no housing lag, no module offset): the
    arithmetic of :func:`isa_ambient_c` and :meth:`TemperatureProfile.warmup` in one pass."""
    for i in range(t.shape[0]):
        h = min(alt[0] if alt_scalar else alt[i], trop)
        amb = ground_c - lapse * (h - ground_alt)
        w = rise * -math.expm1(-max(t[i] - t_on, 0.0) / tau)
        out[i] = amb + w


@njit(cache=True, nogil=True)
def _add_offsets(base, off, out):
    """out[i, k] = base[i] + off[k] (a numpy broadcast add, without its per-row overhead
    for a handful of modules)."""
    for i in range(base.shape[0]):
        b = base[i]
        for k in range(off.shape[0]):
            out[i, k] = b + off[k]


class TemperatureProfile:
    """Per-module temperature T (°C) of N modules as a function of time and altitude.

    Args:
        n_modules: N.
        ground_temp_c, ground_alt_m: the ISA reference (scenario ground temperature at the
            ground altitude).
        warmup_rise_k, warmup_tau_s, t_on: self-heating ΔT_ss (K), τ_w (s), power-on time.
        module_offset_k: 1σ of the per-module offsets (drawn with ``rng``), or
        offsets_k: explicit (N,) offsets (K), overriding the draw.
        lag_tau_s: housing lag behind the ambient air (s), 0 = none.
        rng: seed, SeedSequence or numpy Generator for the offsets (required unless
            offsets_k is given or module_offset_k is 0).
    """

    def __init__(
        self,
        n_modules: int,
        ground_temp_c: float = 15.0,
        ground_alt_m: float = 0.0,
        warmup_rise_k: float = 8.0,
        warmup_tau_s: float = 600.0,
        t_on: float = 0.0,
        module_offset_k: float = 0.5,
        offsets_k=None,
        lag_tau_s: float = 0.0,
        lapse_k_per_m: float = ISA_LAPSE_K_PER_M,
        rng=None,
    ):
        self.n = int(n_modules)
        self.ground_temp_c = float(ground_temp_c)
        self.ground_alt_m = float(ground_alt_m)
        self.warmup_rise_k = float(warmup_rise_k)
        if not warmup_tau_s > 0.0:
            raise ValueError("warmup_tau_s must be positive")
        self.warmup_tau_s = float(warmup_tau_s)
        self.t_on = float(t_on)
        self.lapse = float(lapse_k_per_m)
        self.lag_tau_s = float(lag_tau_s)
        if offsets_k is not None:
            off = np.asarray(offsets_k, dtype=float).reshape(-1)
            if off.shape != (self.n,):
                raise ValueError(f"offsets_k must have {self.n} values, got {off.shape}")
            self.offsets_k = off.copy()
        elif module_offset_k == 0.0:
            self.offsets_k = np.zeros(self.n)
        else:
            if rng is None:
                raise ValueError("TemperatureProfile: give rng (seed, SeedSequence or Generator) for the "
                                 "module offsets, or offsets_k (every random draw is seeded)")
            g = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
            self.offsets_k = module_offset_k * g.standard_normal(self.n)
        self._lag_state = None  # (y, t_prev, x_prev)

    @classmethod
    def from_preset(cls, thermal, n_modules: int, ground_temp_c: float = 15.0, ground_alt_m: float = 0.0,
                    t_on: float = 0.0, rng=None) -> "TemperatureProfile":
        """Build from a preset's ``[thermal]`` table (:class:`~redins.sensors.presets.ThermalSpec`)."""
        return cls(
            n_modules,
            ground_temp_c=ground_temp_c,
            ground_alt_m=ground_alt_m,
            warmup_rise_k=thermal.warmup_rise_k,
            warmup_tau_s=thermal.warmup_tau_s,
            t_on=t_on,
            module_offset_k=thermal.module_offset_k,
            lag_tau_s=thermal.lag_tau_s,
            rng=rng,
        )

    def ambient(self, alt_m) -> np.ndarray:
        """ISA ambient temperature (°C) at altitude(s) ``alt_m``."""
        return isa_ambient_c(alt_m, self.ground_temp_c, self.ground_alt_m, self.lapse)

    def warmup(self, t) -> np.ndarray:
        """Self-heating (K) at times ``t``."""
        dt = np.maximum(np.asarray(t, dtype=float) - self.t_on, 0.0)
        return self.warmup_rise_k * -np.expm1(-dt / self.warmup_tau_s)

    def reset(self) -> None:
        """Forget the lag state (start a new run)."""
        self._lag_state = None

    def shares_base_with(self, other: "TemperatureProfile") -> bool:
        """Whether ``other`` differs from this profile only by its module offsets and has
        no housing lag either: then both are :meth:`from_base` of one :meth:`base`."""
        key = ("ground_temp_c", "ground_alt_m", "warmup_rise_k", "warmup_tau_s", "t_on", "lapse")
        return (self.lag_tau_s <= 0.0 and other.lag_tau_s <= 0.0
                and all(getattr(self, k) == getattr(other, k) for k in key))

    def base(self, t, alt_m=0.0) -> np.ndarray:
        """(m,) ambient + self-heating (°C), without the module offsets, at times ``t``
        (m,) and altitudes ``alt_m`` ((m,) or scalar); only without a housing lag."""
        if self.lag_tau_s > 0.0:
            raise ValueError("TemperatureProfile.base: not with a housing lag (stateful)")
        t = np.ascontiguousarray(np.atleast_1d(np.asarray(t, dtype=float)))
        a = np.ascontiguousarray(np.asarray(alt_m, dtype=float).reshape(-1))
        if t.ndim != 1 or a.shape[0] not in (1, t.shape[0]):
            raise ValueError(f"TemperatureProfile.base: t {t.shape} and alt_m {a.shape} do not match")
        out = np.empty(t.shape[0])
        _base(t, a, a.shape[0] == 1 and t.shape[0] != 1, self.ground_temp_c, self.ground_alt_m, self.lapse,
              TROPOPAUSE_M, self.warmup_rise_k, self.t_on, self.warmup_tau_s, out)
        return out

    def from_base(self, base: np.ndarray) -> np.ndarray:
        """(m, N) module temperatures from :meth:`base` (this profile's, or that of one
        it :meth:`shares_base_with`)."""
        out = np.empty((base.shape[0], self.n))
        _add_offsets(np.ascontiguousarray(base, dtype=float), self.offsets_k, out)
        return out

    def __call__(self, t, alt_m=0.0) -> np.ndarray:
        """(m, N) module temperatures (°C) at times ``t`` (m,) s and altitudes ``alt_m``
        ((m,) or scalar, m). Successive calls must continue in time (lag state)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if self.lag_tau_s <= 0.0 and t.ndim == 1:
            a = np.asarray(alt_m, dtype=float).reshape(-1)
            if a.shape[0] in (1, t.shape[0]):
                return self.from_base(self.base(t, a))
        amb = np.broadcast_to(self.ambient(alt_m), t.shape).astype(float)
        if self.lag_tau_s > 0.0 and t.size:
            if self._lag_state is None:
                self._lag_state = (float(amb[0]), float(t[0]), float(amb[0]))
            y0, tp, xp = self._lag_state
            if t[0] < tp:
                raise ValueError("TemperatureProfile: time went backwards")
            x = np.concatenate(([xp], amb))
            tt = np.concatenate(([tp], t))
            out = np.empty_like(tt)
            y, tp2, xp2 = _lag(tt, x, y0, tp, self.lag_tau_s, out)
            self._lag_state = (float(y), float(tp2), float(xp2))
            amb = out[1:]
        base = amb + self.warmup(t)
        return base[:, None] + self.offsets_k[None, :]
