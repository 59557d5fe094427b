"""Auxiliary sensor models of the UAV simulator: magnetometer, barometer, GNSS, airspeed.

Every model takes truth arrays chunk by chunk (:class:`TruthChunk`: t in s, lat/lon in
rad, WGS84 ellipsoidal altitude in m, NED velocity in m/s, attitude quaternion q_b→n
scalar-first) and a seeded ``numpy.random.Generator``, keeps its state across chunks
(Gauss-Markov states, weather drift, sample schedule, GNSS latency buffer) and returns
only the epochs that fall on its own sample times:
``{"t": (k,) s, "counter": (k,) int64, <log columns>: (k,) ...}``.

Sample timing: a sensor of rate f has nominal sample times t0 + n/f (t0 = the first truth
time it sees unless given); each is taken at the first truth epoch at or after it (to
1e-6 of a period), so every returned time is a truth/log epoch and the orchestrator can
place it on the log grid exactly (:func:`to_log_columns`). If f does not divide the truth
rate the spacing jitters by at most one truth step; if the truth is coarser than 1/f the
effective rate is the truth rate.

Random draws: each model splits its Generator (``Generator.spawn``) into one stream per
noise source, so a run split into chunks of any size draws exactly the same numbers as one
run — outputs are reproducible from (preset, seed) and chunk-invariant.

Units inside are SI (tesla, Pa, K, m, m/s, s); the configuration holds datasheet units
(µT, hPa, °C, hours) converted once at construction; outputs follow the generic log
(``shared/CONVENTIONS.md``): ``mag_x/y/z`` µT body FRD, ``baro_p`` Pa, ``baro_t`` °C,
``gnss_lat/lon`` deg, ``gnss_alt`` m ellipsoidal, ``gnss_vn/ve/vd`` m/s, ``airspeed`` m/s.
See ``docs/aiding-sensors.md`` for the models, parameters and provenance.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

from redins._jit import njit
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from redins.core import baro
from redins.core.config import load_model
from redins.core.earth import radii_array
from redins.core.rotations import quat_to_dcm_array
from redins.core.magfield import TrackField
from redins.sim.rng import normals
from redins.sim.truth import TruthChunk

__all__ = [
    "AtmosphereConfig",
    "MagnetometerConfig",
    "BarometerConfig",
    "GnssConfig",
    "AirspeedConfig",
    "AuxConfig",
    "load_aux_config",
    "TruthChunk",
    "Magnetometer",
    "Barometer",
    "GnssReceiver",
    "Airspeed",
    "AuxSensors",
    "to_log_columns",
    "quat_to_dcm",
]

SECONDS_PER_YEAR = 365.25 * 86400.0
_UT = 1e-6  # one microtesla in tesla

# --------------------------------------------------------------------------------------
# configuration (datasheet units; validated when loaded)
# --------------------------------------------------------------------------------------

NonNeg = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]
Vec3 = tuple[Finite, Finite, Finite]
NonNegVec3 = tuple[NonNeg, NonNeg, NonNeg]
Rate = Annotated[float, Field(gt=0.0, le=10000.0, allow_inf_nan=False)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _scalar_to_vec3(v):
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return (v, v, v)
    return v


class AtmosphereConfig(_Strict):
    """Sea-level reference of the ISA (QNH-style) and the geoid undulation."""

    sea_level_pressure_hpa: Annotated[float, Field(gt=0.0, allow_inf_nan=False)] = 1013.25
    sea_level_temperature_c: Annotated[float, Field(gt=-100.0, lt=100.0)] = 15.0
    geoid_undulation_m: Annotated[float, Field(ge=-200.0, le=200.0)] = 0.0
    """N: h_ellipsoidal = h_msl + N, one constant per scenario."""


class MagnetometerConfig(_Strict):
    """3-axis magnetometer, body FRD. Field quantities in µT."""

    rate_hz: Rate = 50.0
    noise_ut: NonNegVec3 = (0.32, 0.32, 0.35)  # white noise 1σ per axis
    hard_iron_ut: Vec3 = (0.0, 0.0, 0.0)  # fixed offset (hard iron + sensor zero offset)
    hard_iron_sigma_ut: NonNeg = 0.0  # per-run random part of the offset, 1σ per axis
    soft_iron: tuple[Vec3, Vec3, Vec3] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    soft_iron_sigma: NonNeg = 0.0  # per-run random perturbation of each element, 1σ
    resolution_ut: NonNeg = 0.0  # LSB; 0 = no quantisation
    range_ut: Annotated[float, Field(gt=0.0)] | None = None  # saturation ±range; None = none

    _vec = field_validator("noise_ut", mode="before")(_scalar_to_vec3)

    @field_validator("soft_iron")
    @classmethod
    def _proper(cls, m):
        d = float(np.linalg.det(np.array(m, dtype=float)))
        if not d > 0.05:
            raise ValueError(f"soft_iron must be a proper, well-conditioned matrix (det = {d:.3g})")
        return m


class BarometerConfig(_Strict):
    """Static-pressure sensor with its temperature sensor. Pa, hPa, °C, hours as named."""

    rate_hz: Rate = 50.0
    noise_pa: NonNeg = 1.2  # white noise 1σ
    bias_pa: Finite = 0.0  # fixed offset
    bias_sigma_pa: NonNeg = 0.0  # per-run random offset, 1σ
    temp_coeff_pa_per_k: Finite = 0.0  # residual temperature sensitivity
    t_ref_c: Finite = 25.0  # temperature of zero temperature error
    resolution_pa: NonNeg = 0.0  # LSB; 0 = none
    weather_model: Literal["gauss_markov", "random_walk", "none"] = "gauss_markov"
    weather_sigma_hpa: NonNeg = 5.0  # GM: 1σ of the sea-level pressure deviation
    weather_tau_h: Annotated[float, Field(gt=0.0, allow_inf_nan=False)] = 48.0  # GM time constant
    weather_rw_hpa_per_sqrt_h: NonNeg = 1.0  # random walk: σ growth per √hour
    temp_noise_c: NonNeg = 0.01
    temp_bias_c: Finite = 0.0
    temp_bias_sigma_c: NonNeg = 0.0
    temp_resolution_c: NonNeg = 0.0
    housing_offset_c: Finite = 0.0  # sensor temperature − ambient air, when no temperature truth


class GnssConfig(_Strict):
    """GNSS receiver: position and NED velocity with Gauss-Markov + white errors (1σ)."""

    rate_hz: Annotated[float, Field(gt=0.0, le=100.0)] = 5.0
    pos_sigma_m: NonNegVec3 = (2.0, 2.0, 4.0)  # GM 1σ: north, east, down
    pos_tau_s: Annotated[float, Field(gt=0.0, allow_inf_nan=False)] = 120.0
    pos_white_m: NonNegVec3 = (0.5, 0.5, 1.0)
    vel_sigma_mps: NonNegVec3 = (0.03, 0.03, 0.05)
    vel_tau_s: Annotated[float, Field(gt=0.0, allow_inf_nan=False)] = 20.0
    vel_white_mps: NonNegVec3 = (0.05, 0.05, 0.1)
    latency_s: Annotated[float, Field(ge=0.0, le=10.0)] = 0.0
    outages: list[tuple[Finite, Finite]] = []  # [t_start, t_end] s, NaN output inside (inclusive)

    _vec = field_validator(
        "pos_sigma_m", "pos_white_m", "vel_sigma_mps", "vel_white_mps", mode="before"
    )(_scalar_to_vec3)

    @field_validator("outages")
    @classmethod
    def _ordered(cls, v):
        for k, (a, b) in enumerate(v):
            if not b > a:
                raise ValueError(f"outage {k}: t_end ({b}) must be greater than t_start ({a})")
        return v


class AirspeedConfig(_Strict):
    """True airspeed (pitot-static), m/s."""

    enabled: bool = True
    rate_hz: Rate = 20.0
    noise_mps: NonNeg = 0.5
    bias_mps: Finite = 0.0
    scale_factor_error: Annotated[float, Field(gt=-0.5, lt=0.5)] = 0.0  # out = (1+s)·TAS
    scale_factor_sigma: NonNeg = 0.0  # per-run random part of s, 1σ
    resolution_mps: NonNeg = 0.0


class AuxConfig(_Strict):
    """An auxiliary-sensor preset (``presets/aiding/<name>.toml``); absent sections = no sensor."""

    description: str = ""
    atmosphere: AtmosphereConfig = AtmosphereConfig()
    magnetometer: MagnetometerConfig | None = None
    barometer: BarometerConfig | None = None
    gnss: GnssConfig | None = None
    airspeed: AirspeedConfig | None = None


def load_aux_config(name_or_path: str | Path = "default") -> AuxConfig:
    """Load a shipped aux preset by name (``"default"``) or a TOML path; ConfigError names
    the file, the key and the reason when invalid."""
    return load_model(AuxConfig, "aiding", name_or_path)


# --------------------------------------------------------------------------------------
# truth input and helpers
# --------------------------------------------------------------------------------------


def quat_to_dcm(q: np.ndarray) -> np.ndarray:
    """DCM C_b→n (m,3,3) from quaternions q_b→n (m,4) scalar-first (normalised here)."""
    return quat_to_dcm_array(np.asarray(q, dtype=float))


def _radii(lat_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """WGS84 meridian (M) and prime-vertical (N) radii of curvature, m."""
    return radii_array(lat_rad)


def _quantise(x: np.ndarray, lsb: float) -> np.ndarray:
    return np.round(x / lsb) * lsb if lsb > 0 else x


class _Schedule:
    """Sample times t0 + n/rate mapped onto the first truth epoch at or after each."""

    def __init__(self, rate_hz: float, t0: float | None = None) -> None:
        self.period = 1.0 / float(rate_hz)
        self.t0 = t0
        self.n = 0
        # the last selection as an index for the truth arrays: a slice when the indices
        # are evenly spaced (a view instead of a gather), else the index array
        self.rows: slice | np.ndarray = np.empty(0, np.int64)

    def select(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.rows = np.empty(0, np.int64)
        if t.size == 0:
            return np.empty(0, np.int64), np.empty(0, np.int64)
        if self.t0 is None:
            self.t0 = float(t[0])
        eps = 1e-6
        k_max = math.floor((t[-1] - self.t0) / self.period + eps)
        if k_max < self.n:
            return np.empty(0, np.int64), np.empty(0, np.int64)
        idx, ks, step = _schedule_kernel(t, float(self.t0), self.period, self.n, k_max, eps * self.period)
        self.n = k_max + 1
        self.rows = slice(int(idx[0]), int(idx[-1]) + 1, int(step)) if step > 0 else idx
        return idx, ks


@njit(cache=True, nogil=True)
def _schedule_kernel(t, t0, period, n0, k_max, tol):
    """_Schedule.select in one merge pass: for k = n0..k_max the first index i with
    t[i] ≥ t0 + k·period − tol (np.searchsorted, side="left", of the sorted due times),
    keeping the first k of every distinct index (np.unique, return_index). Also the
    common step of the indices if they are evenly spaced (1 for a single one), else −1."""
    m = t.shape[0]
    nk = k_max + 1 - n0
    idx = np.empty(nk, np.int64)
    ks = np.empty(nk, np.int64)
    i = 0
    c = 0
    for k in range(n0, k_max + 1):
        key = (t0 + k * period) - tol
        while i < m and t[i] < key:
            i += 1
        if c == 0 or idx[c - 1] != i:
            idx[c] = i
            ks[c] = k
            c += 1
    return idx[:c], ks[:c], _even_step(idx[:c])


@njit(cache=True, nogil=True)
def _log_positions(t_log, ts):
    """np.searchsorted(t_log, ts) (side="left") for sorted ts in one merge pass, and
    whether every ts is a log epoch (within 1e-9·max(1, |ts|))."""
    m = t_log.shape[0]
    pos = np.empty(ts.shape[0], np.int64)
    ok = True
    i = 0
    for j in range(ts.shape[0]):
        x = ts[j]
        if j > 0 and x < ts[j - 1]:
            i = 0  # not sorted: restart the search (never with sensor samples)
        while i < m and t_log[i] < x:
            i += 1
        pos[j] = i
        if i >= m:
            ok = False
        elif not abs(t_log[i] - x) <= 1e-9 * max(1.0, abs(x)):  # NaN: not on the grid
            ok = False
    return pos, ok


@njit(cache=True, nogil=True)
def _gm_run(x, dt, tau, sigma, w):
    """First-order Gauss-Markov, exact discretisation; x (k,) updated in place.

    x_i = φ_i·x_{i-1} + σ·√(1−φ_i²)·w_i with φ_i = exp(−Δt_i/τ); returns (n, k).
    """
    n, k = w.shape
    out = np.empty((n, k))
    dt_last = math.nan
    phi = s = 0.0
    for i in range(n):
        if dt[i] != dt_last:  # (an even schedule: computed once)
            dt_last = dt[i]
            phi = math.exp(-dt[i] / tau)
            s = math.sqrt(max(0.0, 1.0 - phi * phi))
        for j in range(k):
            x[j] = phi * x[j] + sigma[j] * s * w[i, j]
            out[i, j] = x[j]
    return out


class _GaussMarkov:
    """Vector first-order GM process, continuous across chunks.

    Starts from its stationary distribution N(0, σ²), or from 0 with ``start_at_zero``
    (then Var x(t) = σ²·(1 − exp(−2t/τ))).
    """

    def __init__(self, sigma, tau_s: float, rng: np.random.Generator, start_at_zero: bool = False) -> None:
        self.sigma = np.atleast_1d(np.asarray(sigma, dtype=float))
        self.tau = float(tau_s)
        self._rng = rng
        x0 = rng.standard_normal(self.sigma.size)
        self.x = np.zeros(self.sigma.size) if start_at_zero else self.sigma * x0
        self._t_last: float | None = None

    def sample(self, t: np.ndarray) -> np.ndarray:
        n = t.size
        w = normals(self._rng, (n, self.sigma.size))
        if n == 0:
            return np.empty((0, self.sigma.size))
        t_prev = t[0] if self._t_last is None else self._t_last
        dt = np.diff(t, prepend=t_prev)
        self._t_last = float(t[-1])
        return _gm_run(self.x, dt, self.tau, self.sigma, w)


class _RandomWalk:
    """Scalar random walk x(t) with σ(x(t)−x(t0)) = q·√(t−t0), starting at 0."""

    def __init__(self, q_per_sqrt_s: float, rng: np.random.Generator) -> None:
        self.q = float(q_per_sqrt_s)
        self._rng = rng
        self.x = 0.0
        self._t_last: float | None = None

    def sample(self, t: np.ndarray) -> np.ndarray:
        w = normals(self._rng, t.size)
        if t.size == 0:
            return np.empty(0)
        t_prev = t[0] if self._t_last is None else self._t_last
        dt = np.diff(t, prepend=t_prev)
        out = self.x + np.cumsum(self.q * np.sqrt(dt) * w)
        self.x = float(out[-1])
        self._t_last = float(t[-1])
        return out


def _empty(columns) -> dict[str, np.ndarray]:
    d = {"t": np.empty(0), "counter": np.empty(0, np.int64)}
    d.update({c: np.empty(0) for c in columns})
    return d


# --------------------------------------------------------------------------------------
# sensor models
# --------------------------------------------------------------------------------------


@njit(cache=True, nogil=True)
def _mag_body(q, b_ned, soft, hard, noise, sig, range_t, lsb, unit, out):
    """m = S·(C_n→b·B_ned) + b_hard + σ·n per sample, C_b→n from the normalised q_b→n (the
    arithmetic of rotations.quat_to_dcm_array, without the (k, 3, 3) array), then held at
    ±range_t (range_t ≤ 0: no range), quantised to lsb (lsb ≤ 0: none) and divided by
    unit: np.clip, np.round(m / lsb)·lsb and / unit, value by value."""
    for i in range(q.shape[0]):
        nq = math.sqrt(q[i, 0] * q[i, 0] + q[i, 1] * q[i, 1] + q[i, 2] * q[i, 2] + q[i, 3] * q[i, 3])
        w = q[i, 0] / nq
        x = q[i, 1] / nq
        y = q[i, 2] / nq
        z = q[i, 3] / nq
        c00 = 1 - 2 * (y * y + z * z)
        c01 = 2 * (x * y - w * z)
        c02 = 2 * (x * z + w * y)
        c10 = 2 * (x * y + w * z)
        c11 = 1 - 2 * (x * x + z * z)
        c12 = 2 * (y * z - w * x)
        c20 = 2 * (x * z - w * y)
        c21 = 2 * (y * z + w * x)
        c22 = 1 - 2 * (x * x + y * y)
        bn, be, bd = b_ned[i, 0], b_ned[i, 1], b_ned[i, 2]
        b0 = c00 * bn + c10 * be + c20 * bd
        b1 = c01 * bn + c11 * be + c21 * bd
        b2 = c02 * bn + c12 * be + c22 * bd
        for r in range(3):
            out[i, r] = soft[r, 0] * b0 + soft[r, 1] * b1 + soft[r, 2] * b2 + hard[r] + noise[i, r] * sig[r]
    # the output stages in flat passes (they vectorise; one loop with all of them did not)
    o = out.ravel()
    if range_t > 0.0:
        for k in range(o.shape[0]):
            o[k] = min(max(o[k], -range_t), range_t)
    if lsb > 0.0:
        for k in range(o.shape[0]):
            o[k] = np.rint(o[k] / lsb) * lsb
    for k in range(o.shape[0]):
        o[k] = o[k] / unit


class Magnetometer:
    """3-axis magnetometer in body FRD.

    m = S·(C_n→b·B_ned) + b_hard + n, saturated at ±range and quantised; B_ned from the
    WMM (tesla, :class:`redins.core.magfield.TrackField`). S (soft iron, 3×3) and b_hard are
    drawn once per run from the config. Output columns ``mag_x/y/z`` in **µT**.
    ``decimal_year0`` is the date at t = 0 s of the run.
    """

    columns = ("mag_x", "mag_y", "mag_z")

    def __init__(self, cfg: MagnetometerConfig, rng: np.random.Generator, *,
                 decimal_year0: float = 2026.0, field_spacing_m: float = 10000.0,
                 t0: float | None = None) -> None:
        init_rng, self._noise_rng = rng.spawn(2)
        self.cfg = cfg
        self.decimal_year0 = float(decimal_year0)
        self.soft_iron = np.array(cfg.soft_iron, dtype=float) + cfg.soft_iron_sigma * init_rng.standard_normal((3, 3))
        self.hard_iron_t = (np.array(cfg.hard_iron_ut) + cfg.hard_iron_sigma_ut * init_rng.standard_normal(3)) * _UT
        self.noise_t = np.array(cfg.noise_ut) * _UT
        self.lsb_t = cfg.resolution_ut * _UT
        self.range_t = None if cfg.range_ut is None else cfg.range_ut * _UT
        self._field = TrackField(field_spacing_m)
        self._sched = _Schedule(cfg.rate_hz, t0)

    def field_ned(self, truth: TruthChunk, idx: np.ndarray | None = None) -> np.ndarray:
        """True WMM field (k,3) in tesla, NED, at truth epochs ``idx`` (stateful: call in order)."""
        idx = np.arange(len(truth)) if idx is None else idx
        year = self.decimal_year0 + truth.t[idx] / SECONDS_PER_YEAR
        return self._field(np.degrees(truth.lat[idx]), np.degrees(truth.lon[idx]), truth.alt[idx], year)

    def step(self, truth: TruthChunk) -> dict[str, np.ndarray]:
        idx, cnt = self._sched.select(truth.t)
        noise = normals(self._noise_rng, (idx.size, 3))
        if idx.size == 0:
            return _empty(self.columns)
        rows = self._sched.rows  # = idx, as a view where it can be
        b_ned = np.ascontiguousarray(self.field_ned(truth, rows))
        m = np.empty((idx.size, 3))
        _mag_body(np.ascontiguousarray(truth.q[rows]), b_ned, self.soft_iron, self.hard_iron_t, noise,
                  self.noise_t, -1.0 if self.range_t is None else float(self.range_t), float(self.lsb_t), _UT,
                  m)  # C_n→b = C_b→nᵀ
        return {"t": truth.t[rows], "counter": cnt, "mag_x": m[:, 0], "mag_y": m[:, 1], "mag_z": m[:, 2]}


class Barometer:
    """Static pressure from the ISA at the true altitude, and the sensor's temperature.

    h_msl = alt_ellipsoidal − N;  p_true = (p0 + w(t))·δ(h_msl; T0), δ = ISA p/p0;
    baro_p = p_true + b + k_T·(T_s − T_ref) + n, quantised;  baro_t = T_s + b_T + n_T.
    w(t) is the weather drift of the sea-level pressure (Gauss-Markov or random walk,
    Pa), zero at the start of the run: the configured p0 is the QNH known at take-off; T_s is the housing temperature from the truth (``temp_c``) or else the ISA air
    temperature at h_msl plus ``housing_offset_c``. p0 (Pa), T0 (K) and N (m) come from
    ``atmosphere`` unless given. ``last_truth`` holds the last chunk's p_true (Pa),
    sea-level pressure (Pa) and T_s (°C) for diagnostics.
    """

    columns = ("baro_p", "baro_t")

    def __init__(self, cfg: BarometerConfig, rng: np.random.Generator, *,
                 atmosphere: AtmosphereConfig | None = None, p0_pa: float | None = None,
                 T0_k: float | None = None, geoid_undulation_m: float | None = None,
                 t0: float | None = None) -> None:
        atm = atmosphere or AtmosphereConfig()
        init_rng, w_rng, n_rng, nt_rng = rng.spawn(4)
        self.cfg = cfg
        self.p0_pa = float(atm.sea_level_pressure_hpa * 100.0 if p0_pa is None else p0_pa)
        self.T0_k = float(atm.sea_level_temperature_c + 273.15 if T0_k is None else T0_k)
        self.undulation_m = float(atm.geoid_undulation_m if geoid_undulation_m is None else geoid_undulation_m)
        self.bias_pa = cfg.bias_pa + cfg.bias_sigma_pa * float(init_rng.standard_normal())
        self.temp_bias_c = cfg.temp_bias_c + cfg.temp_bias_sigma_c * float(init_rng.standard_normal())
        if cfg.weather_model == "gauss_markov":
            self._weather = _GaussMarkov([cfg.weather_sigma_hpa * 100.0], cfg.weather_tau_h * 3600.0, w_rng,
                                         start_at_zero=True)
        elif cfg.weather_model == "random_walk":
            self._weather = _RandomWalk(cfg.weather_rw_hpa_per_sqrt_h * 100.0 / 60.0, w_rng)
        else:
            self._weather = None
        self._noise_rng, self._tnoise_rng = n_rng, nt_rng
        self._sched = _Schedule(cfg.rate_hz, t0)
        self.last_truth: dict[str, np.ndarray] = {}

    def step(self, truth: TruthChunk) -> dict[str, np.ndarray]:
        idx, cnt = self._sched.select(truth.t)
        n = idx.size
        noise = normals(self._noise_rng, n)
        tnoise = normals(self._tnoise_rng, n)
        rows = self._sched.rows  # = idx, as a view where it can be
        t = truth.t[rows]
        if self._weather is None:
            w = np.zeros(n)
        else:
            w = self._weather.sample(t).reshape(n)
        if n == 0:
            return _empty(self.columns)
        cfg = self.cfg
        h_msl = baro.msl_from_ellipsoidal(truth.alt[rows], self.undulation_m)
        p0 = self.p0_pa + w
        p_true = p0 * baro.pressure_from_altitude(h_msl, 1.0, self.T0_k)
        if truth.temp_c is not None:
            ts = truth.temp_c[rows]
        else:
            ts = baro.temperature_from_altitude(h_msl, self.T0_k) - 273.15 + cfg.housing_offset_c
        p = p_true + self.bias_pa + cfg.temp_coeff_pa_per_k * (ts - cfg.t_ref_c) + cfg.noise_pa * noise
        tc = ts + self.temp_bias_c + cfg.temp_noise_c * tnoise
        self.last_truth = {"t": t, "p_true": p_true, "p0": p0, "temp_c": ts}
        return {"t": t, "counter": cnt, "baro_p": _quantise(p, cfg.resolution_pa),
                "baro_t": _quantise(tc, cfg.temp_resolution_c)}


class GnssReceiver:
    """GNSS position (lat/lon deg, ellipsoidal alt m) and NED velocity (m/s).

    Errors per NED axis: first-order Gauss-Markov (σ, τ; exact discretisation on the
    actual sample spacing, stationary start) plus white noise, for position and for
    velocity separately. A fix reported at t describes the truth at t − latency (linear
    interpolation of the truth, kept across chunks; NaN before the truth starts). Inside
    any outage window [t_start, t_end] (inclusive, in run time) every column is NaN; the
    error processes keep running. ``outages`` overrides the config's list.
    """

    columns = ("gnss_lat", "gnss_lon", "gnss_alt", "gnss_vn", "gnss_ve", "gnss_vd")

    def __init__(self, cfg: GnssConfig, rng: np.random.Generator, *,
                 outages: list[tuple[float, float]] | None = None, t0: float | None = None) -> None:
        pos_gm_rng, pos_w_rng, vel_gm_rng, vel_w_rng = rng.spawn(4)
        self.cfg = cfg
        self._pos_gm = _GaussMarkov(cfg.pos_sigma_m, cfg.pos_tau_s, pos_gm_rng)
        self._vel_gm = _GaussMarkov(cfg.vel_sigma_mps, cfg.vel_tau_s, vel_gm_rng)
        self._pos_w_rng, self._vel_w_rng = pos_w_rng, vel_w_rng
        ol = cfg.outages if outages is None else outages
        self.outages = np.array(ol, dtype=float).reshape(-1, 2)
        if np.any(self.outages[:, 1] <= self.outages[:, 0]):
            raise ValueError("every outage needs t_end > t_start")
        self.latency_s = float(cfg.latency_s)
        self._sched = _Schedule(cfg.rate_hz, t0)
        self._buf: dict[str, np.ndarray] | None = None  # truth history for the latency

    def in_outage(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        if self.outages.size == 0:
            return np.zeros(t.shape, bool)
        return np.any((t[:, None] >= self.outages[None, :, 0]) & (t[:, None] <= self.outages[None, :, 1]), axis=1)

    def _delayed_truth(self, truth: TruthChunk, idx: np.ndarray):
        if self.latency_s == 0.0:
            return truth.lat[idx], truth.lon[idx], truth.alt[idx], truth.vel_ned[idx]
        cols = {"t": truth.t, "lat": truth.lat, "lon": truth.lon, "alt": truth.alt, "v": truth.vel_ned}
        if self._buf is not None:
            cols = {k: np.concatenate([self._buf[k], v]) for k, v in cols.items()}
        tq = truth.t[idx] - self.latency_s
        tt = cols["t"]
        lon_u = np.unwrap(cols["lon"])
        lat = np.interp(tq, tt, cols["lat"], left=np.nan)
        lon = np.interp(tq, tt, lon_u, left=np.nan)
        alt = np.interp(tq, tt, cols["alt"], left=np.nan)
        v = np.stack([np.interp(tq, tt, cols["v"][:, j], left=np.nan) for j in range(3)], axis=1)
        keep = tt >= tt[-1] - self.latency_s - 1e-9
        keep[max(0, np.flatnonzero(keep)[0] - 1)] = True  # one epoch before the window
        self._buf = {k: v_[keep] for k, v_ in cols.items()}
        self._buf["lon"] = lon_u[keep]
        return lat, lon, alt, v

    def step(self, truth: TruthChunk) -> dict[str, np.ndarray]:
        if len(truth) == 0:
            return _empty(self.columns)
        idx, cnt = self._sched.select(truth.t)
        n = idx.size
        t = truth.t[idx]
        e_pos = self._pos_gm.sample(t) + normals(self._pos_w_rng, (n, 3)) * np.array(self.cfg.pos_white_m)
        e_vel = self._vel_gm.sample(t) + normals(self._vel_w_rng, (n, 3)) * np.array(self.cfg.vel_white_mps)
        lat, lon, alt, v = self._delayed_truth(truth, idx)  # also feeds the latency buffer
        if n == 0:
            return _empty(self.columns)
        rm, rn = _radii(lat)
        lat_m = lat + e_pos[:, 0] / (rm + alt)
        lon_m = lon + e_pos[:, 1] / ((rn + alt) * np.cos(lat))
        alt_m = alt - e_pos[:, 2]
        v_m = v + e_vel
        out = {"t": t, "counter": cnt,
               "gnss_lat": np.degrees(lat_m), "gnss_lon": (np.degrees(lon_m) + 180.0) % 360.0 - 180.0,
               "gnss_alt": alt_m, "gnss_vn": v_m[:, 0], "gnss_ve": v_m[:, 1], "gnss_vd": v_m[:, 2]}
        dark = self.in_outage(t)
        for c in self.columns:
            out[c][dark] = np.nan
        return out


@njit(cache=True, nogil=True)
def _airspeed_kernel(v, wind, has_wind, noise, sf1, bias, sig, res, out):
    """out = |v − wind|·sf1 + bias + sig·noise, quantised to res (res ≤ 0: none): the
    arithmetic of np.linalg.norm (√ of the squares summed in order) and _quantise."""
    for i in range(v.shape[0]):
        a0 = v[i, 0]
        a1 = v[i, 1]
        a2 = v[i, 2]
        if has_wind:
            a0 -= wind[i, 0]
            a1 -= wind[i, 1]
            a2 -= wind[i, 2]
        a = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2) * sf1 + bias + sig * noise[i]
        out[i] = np.rint(a / res) * res if res > 0.0 else a


class Airspeed:
    """True airspeed: |v_ned − wind|·(1 + s) + b + n (m/s), optional quantisation."""

    columns = ("airspeed",)

    def __init__(self, cfg: AirspeedConfig, rng: np.random.Generator, *, t0: float | None = None) -> None:
        init_rng, self._noise_rng = rng.spawn(2)
        self.cfg = cfg
        self.scale_factor = cfg.scale_factor_error + cfg.scale_factor_sigma * float(init_rng.standard_normal())
        self._sched = _Schedule(cfg.rate_hz, t0)

    def step(self, truth: TruthChunk) -> dict[str, np.ndarray]:
        idx, cnt = self._sched.select(truth.t)
        noise = normals(self._noise_rng, idx.size)
        if idx.size == 0:
            return _empty(self.columns)
        rows = self._sched.rows  # = idx, as a view where it can be
        cfg = self.cfg
        wind = truth.wind_ned[rows] if truth.wind_ned is not None else np.zeros((0, 3))
        a = np.empty(idx.size)
        _airspeed_kernel(truth.vel_ned[rows], wind, truth.wind_ned is not None, noise, 1.0 + self.scale_factor,
                         float(cfg.bias_mps), float(cfg.noise_mps), float(cfg.resolution_mps), a)
        return {"t": truth.t[rows], "counter": cnt, "airspeed": a}


class AuxSensors:
    """All auxiliary sensors of a preset, stepped together chunk by chunk.

    ``rng`` is split into four fixed streams (magnetometer, barometer, GNSS, airspeed)
    whether or not each sensor is present, so enabling one does not change the others.
    ``step`` returns ``{"magnetometer": {...}, "barometer": {...}, "gnss": {...},
    "airspeed": {...}}`` for the sensors present.
    """

    def __init__(self, cfg: AuxConfig, rng: np.random.Generator, *, decimal_year0: float = 2026.0,
                 t0: float | None = None, p0_pa: float | None = None, T0_k: float | None = None,
                 geoid_undulation_m: float | None = None,
                 gnss_outages: list[tuple[float, float]] | None = None) -> None:
        r_mag, r_baro, r_gnss, r_air = rng.spawn(4)
        self.sensors: dict[str, object] = {}
        if cfg.magnetometer is not None:
            self.sensors["magnetometer"] = Magnetometer(cfg.magnetometer, r_mag, decimal_year0=decimal_year0, t0=t0)
        if cfg.barometer is not None:
            self.sensors["barometer"] = Barometer(
                cfg.barometer, r_baro, atmosphere=cfg.atmosphere, p0_pa=p0_pa, T0_k=T0_k,
                geoid_undulation_m=geoid_undulation_m, t0=t0)
        if cfg.gnss is not None:
            self.sensors["gnss"] = GnssReceiver(cfg.gnss, r_gnss, outages=gnss_outages, t0=t0)
        if cfg.airspeed is not None and cfg.airspeed.enabled:
            self.sensors["airspeed"] = Airspeed(cfg.airspeed, r_air, t0=t0)

    def step(self, truth: TruthChunk) -> dict[str, dict[str, np.ndarray]]:
        return {name: s.step(truth) for name, s in self.sensors.items()}


def to_log_columns(t_log: np.ndarray, samples: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Place one sensor's samples on the log's epoch grid: NaN where there is no sample.

    Sample times must be log epochs (they are, when the truth grid is the log grid).
    """
    t_log = np.ascontiguousarray(t_log, dtype=float)
    ts = np.ascontiguousarray(samples["t"], dtype=float)
    pos, ok = _log_positions(t_log, ts)
    if not ok:
        raise ValueError("sample times are not on the log epoch grid")
    step = _even_step(pos)
    at = slice(int(pos[0]), int(pos[-1]) + 1, step) if step > 0 else pos  # (a strided copy, not a scatter)
    out = {}
    for k, v in samples.items():
        if k in ("t", "counter"):
            continue
        col = np.full(t_log.size, np.nan)
        col[at] = v
        out[k] = col
    return out


@njit(cache=True, nogil=True)
def _even_step(pos):
    """The common difference of the increasing positions ``pos`` if they are evenly
    spaced (1 for a single one), else −1 (also for none)."""
    if pos.shape[0] == 0:
        return -1
    step = pos[1] - pos[0] if pos.shape[0] > 1 else 1
    if step <= 0:
        return -1
    for j in range(2, pos.shape[0]):
        if pos[j] - pos[j - 1] != step:
            return -1
    return step
