"""Inertial-sensor presets: one gyro type and one accelerometer type per preset.

A preset is a TOML file ``redins/presets/sensors/<name>.toml`` (or any path) with the
tables ``[gyro]``, ``[accel]`` and optionally ``[thermal]``. Numbers are in datasheet units
(°/s, °/h, °/√h, g, mg, µg, µg/√Hz, m/s/√h, ppm, mrad, °C, Hz), the unit is part of every
key's name, and they are converted to SI **once**, by :meth:`GyroSpec.to_si` /
:meth:`AccelSpec.to_si`, into a frozen :class:`SensorParams`. Both system variants (the
redundant pyramid and the orthogonal triad) are built from the same preset.

Some quantities can be given in one of several units (e.g. white noise as ``arw_dpsh`` or
``noise_density_dps_rthz``); at most one of the alternatives may appear. Unknown keys are
refused, so a typo never silently falls back to a default. Errors name the file, the key
and the reason (``redins.core.config.validate``).

Preset names: ``paper`` (MA-20-like accelerometer + TG-100-like gyro, the paper's sensor
modules; aliases ``ma20-tg100``, ``ma20-like``, ``tg100-like``), ``tactical`` (ADIS16488
class), ``consumer`` (MPU-6000 / BMI160 class). A gyro of one preset can be combined with
the accelerometer of another: ``load_sensor_preset("paper", gyro="tactical")``.
See ``docs/sensors.md`` for the error model and the provenance of the numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path
from typing import Annotated, ClassVar, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from redins.core.config import load_model, preset_names
from redins.core.errors import ConfigError

__all__ = [
    "G0",
    "GyroSpec",
    "AccelSpec",
    "ThermalSpec",
    "SensorPreset",
    "SensorParams",
    "PRESET_ALIASES",
    "load_sensor_preset",
    "sensor_preset_names",
    "gm_adev_peak_factor",
    "FLICKER_ADEV_FACTOR",
]

G0 = 9.80665
"""Standard gravity (m/s²), the 'g' of datasheet units (mg, µg, °/s/g)."""

_D2R = math.pi / 180.0

FLICKER_ADEV_FACTOR = math.sqrt(2.0 * math.log(2.0) / math.pi)
"""0.6643: the flat Allan-deviation floor of flicker (1/f) rate noise of bias instability
B (IEEE Std 952 definition: two-sided PSD S(f) = B²/(2π f)) is 0.6643·B."""


def _gm_avar_shape(x):
    """Allan variance of a unit-variance first-order Gauss-Markov process at τ = x·T."""
    return (2.0 * x - 3.0 + 4.0 * np.exp(-x) - np.exp(-2.0 * x)) / (x * x)


@lru_cache(maxsize=1)  # ≈ 12 ms of CPU: evaluated on first use, not at every import
def gm_adev_peak_factor() -> float:
    """max over τ of ADEV_GM(τ)/σ for a first-order Gauss-Markov process (≈ 0.6178 at
    τ ≈ 1.89 T). Used to give a GM bias the datasheet bias instability as its ADEV peak."""
    x = np.linspace(0.5, 5.0, 200001)
    return float(np.sqrt(_gm_avar_shape(x).max()))


PRESET_ALIASES = {"ma20-tg100": "paper", "ma20-like": "paper", "tg100-like": "paper"}
"""Alternative names of shipped presets (the paper's MA-20 / TG-100-like modules)."""

NonNeg = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Pos = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, defer_build=True)  # validator built on first use (start-up)


# --------------------------------------------------------------------------------------
# SI parameters (what the simulator uses)
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SensorParams:
    """Error model of one single-axis sensor type, SI units. ``u`` below is the sensed
    unit: rad/s for gyros, m/s² (specific force) for accelerometers. Every 1σ is the
    spread of a per-module draw made once when a :class:`~redins.sim.modules.ModuleBank`
    is built; densities and instabilities are in-run processes."""

    kind: str  # "gyro" | "accel"
    name: str = ""
    range: float = 1.0  # ±full scale, u (= ADC full scale)
    bias_turn_on: float = 0.0  # 1σ, u
    bias_instability: float = 0.0  # B, u (ADEV floor = 0.664·B; GM: ADEV peak = 0.664·B)
    bias_instability_model: str = "flicker"  # "flicker" | "gauss_markov" | "none"
    bias_corr_time: float = 0.0  # s, Gauss-Markov correlation time
    flicker_tau_min: float = 1.0  # s, flicker band realised by GM processes
    flicker_tau_max: float = 1.0e4  # s
    flicker_per_decade: int = 3
    white_density: float = 0.0  # u·√s (ARW rad/√s, VRW m/s/√s); σ per sample = N/√dt
    rate_random_walk: float = 0.0  # u/√s (K: ADEV = K·√(τ/3))
    scale_factor: float = 0.0  # 1σ, dimensionless
    nonlinearity: float = 0.0  # 1σ of the quadratic error at full scale / full scale
    misalignment: float = 0.0  # 1σ per tilt component, rad
    g_sensitivity: float = 0.0  # 1σ per component, (rad/s)/(m/s²) (gyros)
    bias_tempco: float = 0.0  # 1σ, u/K
    scale_factor_tempco: float = 0.0  # 1σ, 1/K
    t_ref_c: float = 25.0  # °C of zero temperature error
    filter_order: int = 1  # 0 none, 1 or 2 (Butterworth, bilinear, at the ADC rate)
    filter_cutoff_hz: float = 100.0
    adc_bits: int = 12
    adc_rate_hz: float = 1000.0
    temp_noise_c: float = 0.0  # temperature sensor white noise 1σ, °C
    temp_resolution_c: float = 0.0  # temperature sensor LSB, °C (0 = none)
    temp_offset_c: float = 0.0  # temperature sensor offset 1σ per module, °C
    temp_rate_hz: float = 10.0  # temperature sensor sample rate (held between samples)

    @property
    def lsb(self) -> float:
        """ADC step (u per count): 2·range / 2**bits."""
        return 2.0 * self.range / 2.0**self.adc_bits

    def replace(self, **changes) -> "SensorParams":
        """A copy with some fields changed (e.g. ``replace(white_density=0.0)``)."""
        return replace(self, **changes)

    def bias_components(self) -> tuple[np.ndarray, np.ndarray]:
        """(σ_i, T_i) of the first-order Gauss-Markov processes realising the bias
        instability (each: variance σ_i², correlation time T_i).

        * ``flicker``: T_i log-spaced from ``flicker_tau_min`` to ``flicker_tau_max`` with
          ``flicker_per_decade`` per decade (ratio r), σ_i² = B²·ln(r)/π. Their summed
          two-sided PSD approximates B²/(2π f) inside the band, so the ADEV is flat at
          0.664·B for τ well inside [T_min, T_max].
        * ``gauss_markov``: one process, T = ``bias_corr_time``, σ = 0.664·B / 0.6178 (its
          ADEV peak, at τ ≈ 1.89 T, equals the datasheet floor 0.664·B).
        """
        B = self.bias_instability
        if B <= 0.0 or self.bias_instability_model == "none":
            return np.zeros(0), np.zeros(0)
        if self.bias_instability_model == "gauss_markov":
            return np.array([FLICKER_ADEV_FACTOR * B / gm_adev_peak_factor()]), np.array([self.bias_corr_time])
        decades = math.log10(self.flicker_tau_max / self.flicker_tau_min)
        m = max(1, int(round(decades * self.flicker_per_decade)) + 1)
        if m == 1:
            taus = np.array([self.flicker_tau_min])
            ln_r = math.log(10.0) / self.flicker_per_decade
        else:
            taus = np.geomspace(self.flicker_tau_min, self.flicker_tau_max, m)
            ln_r = math.log(taus[1] / taus[0])
        sig = np.full(m, B * math.sqrt(ln_r / math.pi))
        return sig, taus


# --------------------------------------------------------------------------------------
# TOML schema (datasheet units)
# --------------------------------------------------------------------------------------

# alternatives: SI field -> {key: factor to SI}; at most one key of each group may appear
_GYRO_UNITS = {
    "range": {"range_dps": _D2R},
    "bias_turn_on": {"bias_turn_on_dph": _D2R / 3600.0, "bias_turn_on_dps": _D2R},
    "bias_instability": {"bias_instability_dph": _D2R / 3600.0, "bias_instability_dps": _D2R},
    "white_density": {"arw_dpsh": _D2R / 60.0, "noise_density_dps_rthz": _D2R},
    "rate_random_walk": {"rate_random_walk_dph_rth": _D2R / 3600.0 / 60.0},
    "g_sensitivity": {
        "g_sensitivity_dps_per_g": _D2R / G0,
        "g_sensitivity_dph_per_g": _D2R / 3600.0 / G0,
    },
    "bias_tempco": {"bias_tempco_dps_per_k": _D2R, "bias_tempco_dph_per_k": _D2R / 3600.0},
}
_ACCEL_UNITS = {
    "range": {"range_g": G0},
    "bias_turn_on": {"bias_turn_on_mg": 1e-3 * G0, "bias_turn_on_ug": 1e-6 * G0},
    "bias_instability": {"bias_instability_ug": 1e-6 * G0, "bias_instability_mg": 1e-3 * G0},
    "white_density": {"vrw_ug_rthz": 1e-6 * G0, "vrw_mps_rth": 1.0 / 60.0},
    "rate_random_walk": {"accel_random_walk_ug_rth": 1e-6 * G0 / 60.0},
    "bias_tempco": {"bias_tempco_mg_per_k": 1e-3 * G0, "bias_tempco_ug_per_k": 1e-6 * G0},
}
_COMMON_UNITS = {
    "misalignment": {"misalignment_mrad": 1e-3, "misalignment_deg": _D2R},
}


class _SensorSpec(_Strict):
    """Fields shared by gyro and accelerometer presets (datasheet units)."""

    model: str = ""  # free text: which part / class this describes
    source: str = ""  # free text: provenance of the numbers
    bias_instability_model: Literal["flicker", "gauss_markov", "none"] = "flicker"
    bias_corr_time_s: Pos | None = None  # required with gauss_markov
    flicker_tau_min_s: Pos = 1.0
    flicker_tau_max_s: Pos = 1.0e4
    flicker_per_decade: Annotated[int, Field(ge=1, le=10)] = 3
    scale_factor_ppm: NonNeg = 0.0  # 1σ
    nonlinearity_ppm_fs: NonNeg = 0.0  # 1σ, quadratic, error at full scale in ppm of FS
    misalignment_mrad: NonNeg | None = None  # 1σ per tilt component
    misalignment_deg: NonNeg | None = None
    scale_factor_tempco_ppm_per_k: NonNeg = 0.0  # 1σ
    t_ref_c: Annotated[float, Field(ge=-60.0, le=125.0)] = 25.0
    filter_order: Literal[0, 1, 2] = 1
    filter_cutoff_hz: Pos = 100.0
    adc_bits: Annotated[int, Field(ge=4, le=16)] = 12
    adc_rate_hz: Annotated[float, Field(gt=0.0, le=100000.0)] = 1000.0
    temp_noise_c: NonNeg = 0.1
    temp_resolution_c: NonNeg = 0.0625
    temp_offset_c: NonNeg = 0.5
    temp_rate_hz: Annotated[float, Field(gt=0.0, le=100000.0)] = 10.0

    _UNITS: ClassVar[dict] = {}
    _KIND: ClassVar[str] = ""

    @model_validator(mode="after")
    def _check(self):
        groups = {**self._UNITS, **_COMMON_UNITS}
        for si, keys in groups.items():
            given = [k for k in keys if getattr(self, k) is not None]
            if len(given) > 1:
                raise ValueError(f"give only one of {', '.join(given)} (the same quantity in different units)")
            if si in ("range", "white_density") and not given:
                raise ValueError(f"missing: one of {', '.join(keys)}")
        rng = next(getattr(self, k) for k in self._UNITS["range"] if getattr(self, k) is not None)
        if not rng > 0.0:
            raise ValueError("the range must be positive")
        if self.filter_order > 0 and not self.filter_cutoff_hz < 0.5 * self.adc_rate_hz:
            raise ValueError(
                f"filter_cutoff_hz ({self.filter_cutoff_hz}) must be below the Nyquist frequency "
                f"adc_rate_hz/2 ({0.5 * self.adc_rate_hz})"
            )
        if self.bias_instability_model == "gauss_markov" and self.bias_corr_time_s is None:
            raise ValueError("bias_instability_model = 'gauss_markov' needs bias_corr_time_s")
        if not self.flicker_tau_max_s >= self.flicker_tau_min_s:
            raise ValueError("flicker_tau_max_s must be >= flicker_tau_min_s")
        return self

    def to_si(self) -> SensorParams:
        """Convert once to SI (:class:`SensorParams`)."""
        vals = {}
        for si, keys in {**self._UNITS, **_COMMON_UNITS}.items():
            v = 0.0
            for k, f in keys.items():
                x = getattr(self, k)
                if x is not None:
                    v = float(x) * f
            vals[si] = v
        return SensorParams(
            kind=self._KIND,
            name=self.model,
            range=vals["range"],
            bias_turn_on=vals["bias_turn_on"],
            bias_instability=vals["bias_instability"],
            bias_instability_model=self.bias_instability_model,
            bias_corr_time=float(self.bias_corr_time_s or 0.0),
            flicker_tau_min=self.flicker_tau_min_s,
            flicker_tau_max=self.flicker_tau_max_s,
            flicker_per_decade=self.flicker_per_decade,
            white_density=vals["white_density"],
            rate_random_walk=vals["rate_random_walk"],
            scale_factor=self.scale_factor_ppm * 1e-6,
            nonlinearity=self.nonlinearity_ppm_fs * 1e-6,
            misalignment=vals["misalignment"],
            g_sensitivity=vals.get("g_sensitivity", 0.0),
            bias_tempco=vals["bias_tempco"],
            scale_factor_tempco=self.scale_factor_tempco_ppm_per_k * 1e-6,
            t_ref_c=self.t_ref_c,
            filter_order=int(self.filter_order),
            filter_cutoff_hz=self.filter_cutoff_hz,
            adc_bits=self.adc_bits,
            adc_rate_hz=self.adc_rate_hz,
            temp_noise_c=self.temp_noise_c,
            temp_resolution_c=self.temp_resolution_c,
            temp_offset_c=self.temp_offset_c,
            temp_rate_hz=self.temp_rate_hz,
        )


class GyroSpec(_SensorSpec):
    """``[gyro]`` table: a single-axis angular-rate sensor (DUS) with filter and ADC."""

    _KIND: ClassVar[str] = "gyro"
    _UNITS: ClassVar[dict] = _GYRO_UNITS
    range_dps: Pos | None = None
    bias_turn_on_dph: NonNeg | None = None
    bias_turn_on_dps: NonNeg | None = None
    bias_instability_dph: NonNeg | None = None
    bias_instability_dps: NonNeg | None = None
    arw_dpsh: NonNeg | None = None  # angle random walk, °/√h
    noise_density_dps_rthz: NonNeg | None = None  # white rate noise, °/s/√Hz
    rate_random_walk_dph_rth: NonNeg | None = None  # °/h/√h
    g_sensitivity_dps_per_g: NonNeg | None = None  # 1σ per component
    g_sensitivity_dph_per_g: NonNeg | None = None
    bias_tempco_dps_per_k: NonNeg | None = None  # 1σ
    bias_tempco_dph_per_k: NonNeg | None = None


class AccelSpec(_SensorSpec):
    """``[accel]`` table: a single-axis accelerometer with filter and ADC."""

    _KIND: ClassVar[str] = "accel"
    _UNITS: ClassVar[dict] = _ACCEL_UNITS
    range_g: Pos | None = None
    bias_turn_on_mg: NonNeg | None = None
    bias_turn_on_ug: NonNeg | None = None
    bias_instability_ug: NonNeg | None = None
    bias_instability_mg: NonNeg | None = None
    vrw_ug_rthz: NonNeg | None = None  # white noise density, µg/√Hz
    vrw_mps_rth: NonNeg | None = None  # velocity random walk, m/s/√h
    accel_random_walk_ug_rth: NonNeg | None = None  # bias random walk, µg/√h
    bias_tempco_mg_per_k: NonNeg | None = None  # 1σ
    bias_tempco_ug_per_k: NonNeg | None = None


class ThermalSpec(_Strict):
    """``[thermal]`` table: self-heating of the sensor block (see ``sim/temperature.py``)."""

    warmup_rise_k: Finite = 8.0  # steady self-heating above ambient, K
    warmup_tau_s: Pos = 600.0  # warm-up time constant, s
    module_offset_k: NonNeg = 0.5  # 1σ of each module's constant offset, K
    lag_tau_s: NonNeg = 0.0  # housing lag behind the ambient air, s (0 = none)


class SensorPreset(_Strict):
    """A whole sensor preset: one gyro type, one accelerometer type, the thermal model."""

    description: str = ""
    gyro: GyroSpec
    accel: AccelSpec
    thermal: ThermalSpec = ThermalSpec()

    def params(self, kind: str) -> SensorParams:
        """SI parameters of ``kind`` ("gyro" or "accel")."""
        if kind == "gyro":
            return self.gyro.to_si()
        if kind == "accel":
            return self.accel.to_si()
        raise ValueError(f"kind must be 'gyro' or 'accel', got {kind!r}")


def sensor_preset_names() -> list[str]:
    """Shipped preset names and aliases."""
    return sorted(set(preset_names("sensors")) | set(PRESET_ALIASES))


def _load_one(name_or_path: str | Path) -> SensorPreset:
    key = str(name_or_path)
    key = PRESET_ALIASES.get(key, key)
    return load_model(SensorPreset, "sensors", key)


def load_sensor_preset(
    name_or_path: str | Path = "paper",
    *,
    gyro: str | Path | None = None,
    accel: str | Path | None = None,
) -> SensorPreset:
    """Load a sensor preset by name (``paper``, ``tactical``, ``consumer`` or an alias) or
    TOML path. ``gyro`` / ``accel`` take that table from another preset instead, e.g.
    ``load_sensor_preset("paper", gyro="tactical")``. Raises ConfigError naming the file,
    the key and the reason when invalid."""
    p = _load_one(name_or_path)
    upd = {}
    if gyro is not None:
        upd["gyro"] = _load_one(gyro).gyro
    if accel is not None:
        upd["accel"] = _load_one(accel).accel
    return p.model_copy(update=upd) if upd else p


def resolve_params(kind: str, preset) -> SensorParams:
    """SensorParams of ``kind`` from a SensorParams, a spec table, a SensorPreset or a
    preset name/path."""
    if isinstance(preset, SensorParams):
        if preset.kind != kind:
            raise ValueError(f"parameters are for a {preset.kind}, the bank is a {kind} bank")
        return preset
    if isinstance(preset, _SensorSpec):
        p = preset.to_si()
        if p.kind != kind:
            raise ValueError(f"parameters are for a {p.kind}, the bank is a {kind} bank")
        return p
    if isinstance(preset, SensorPreset):
        return preset.params(kind)
    if isinstance(preset, (str, Path)):
        return load_sensor_preset(preset).params(kind)
    raise ConfigError(f"cannot use {type(preset).__name__} as sensor parameters")
