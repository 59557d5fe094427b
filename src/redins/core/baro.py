"""International Standard Atmosphere: static pressure <-> altitude (shared by sim and nav).

Units: altitude in metres, pressure in Pa, temperature in K.

The model is the ICAO / ISO 2533 / U.S. Standard Atmosphere 1976 layer structure from
-5 km to 32 km geopotential altitude (troposphere 0-11 km with a lapse rate of
6.5 K/km, isothermal lower stratosphere 11-20 km, +1 K/km from 20 to 32 km), in closed
form, vectorised with numpy. The sea-level reference is configurable (QNH-style):

* ``p0`` (Pa) is the pressure at zero altitude. The pressure *ratio* p/p0 at a given
  altitude does not depend on p0, so changing p0 scales the whole profile.
* ``T0`` (K) is the temperature at zero altitude. A non-standard T0 is modelled as an
  "ISA + ΔT" day: every layer's base temperature is shifted by ΔT = T0 − 288.15 K while
  the layer boundaries (in geopotential altitude) and lapse rates keep their standard
  values.

With p0 = 101325 Pa and T0 = 288.15 K the forward model is the standard atmosphere and
agrees with the ``ambiance`` package (the independent reference in the tests) to 1e-12
relative in the troposphere and 2.1e-6 relative above 11 km, where ``ambiance`` starts
each layer from the rounded tabulated base pressures (22632.0 Pa, 5474.87 Pa) whereas
here the bases are integrated continuously from p0 (22632.04 Pa at 11 km). ``ambiance``
is not used as the forward path because it fixes the sea-level state (no QNH or ISA+ΔT)
and has no closed-form inverse p -> h.

Heights
-------
The ISA altitude is a height above mean sea level (the geoid). The navigation output and
the simulator's truth use WGS84 *ellipsoidal* altitude. The two differ by the geoid
undulation N (h_ellipsoid = h_msl + N). The simulator takes N as one constant per
scenario (default 0 m, i.e. ISA altitude = ellipsoidal altitude); see
:func:`msl_from_ellipsoidal`. Within a UAV flight area N varies by well under a metre per
10 km, far below the barometric error budget.

By default the altitudes here are *geometric* heights above MSL (what a truth trajectory
holds); pass ``geopotential=True`` to work directly in geopotential metres (the ISA's
native coordinate). Geometric h and geopotential H are related by H = r0·h / (r0 + h)
with r0 = 6 356 766 m (U.S. Standard Atmosphere 1976).
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "G0",
    "R_AIR",
    "P0_STD",
    "T0_STD",
    "R0_GEOPOTENTIAL",
    "H_MIN",
    "H_MAX",
    "geopotential_from_geometric",
    "geometric_from_geopotential",
    "temperature_from_altitude",
    "pressure_from_altitude",
    "altitude_from_pressure",
    "pressure_range",
    "air_density",
    "msl_from_ellipsoidal",
    "ellipsoidal_from_msl",
]

G0 = 9.80665  # standard gravity, m/s²
R_AIR = 287.05287  # specific gas constant of dry air, J/(kg·K) (= R*/M0 of USSA 1976)
P0_STD = 101325.0  # standard sea-level pressure, Pa
T0_STD = 288.15  # standard sea-level temperature, K
R0_GEOPOTENTIAL = 6356766.0  # Earth radius for geopotential altitude, m (USSA 1976)

# Layer bases (geopotential m) and temperature gradients dT/dH (K/m), standard day.
_H_BASE = np.array([0.0, 11000.0, 20000.0])
_DTDH = np.array([-0.0065, 0.0, 0.0010])
H_MIN = -5000.0  # lowest geopotential altitude accepted, m (tropospheric gradient extended)
H_MAX = 32000.0  # highest geopotential altitude accepted, m


def geopotential_from_geometric(h_m: ArrayLike) -> np.ndarray | float:
    """Geopotential altitude H (m') from geometric height h (m): H = r0·h/(r0+h)."""
    h = np.asarray(h_m, dtype=float)
    return _out(R0_GEOPOTENTIAL * h / (R0_GEOPOTENTIAL + h))


def geometric_from_geopotential(H_m: ArrayLike) -> np.ndarray | float:
    """Geometric height h (m) from geopotential altitude H (m'): h = r0·H/(r0−H)."""
    H = np.asarray(H_m, dtype=float)
    return _out(R0_GEOPOTENTIAL * H / (R0_GEOPOTENTIAL - H))


def _out(x: np.ndarray) -> np.ndarray | float:
    return float(x) if np.ndim(x) == 0 else x


def _layer_bases(p0: float, T0: float) -> tuple[np.ndarray, np.ndarray]:
    """Base temperature (K) and base pressure (Pa) of each layer for (p0, T0)."""
    if not (p0 > 0.0 and np.isfinite(p0)):
        raise ValueError(f"sea-level pressure p0 must be positive and finite, got {p0!r} Pa")
    if not (T0 > 0.0 and np.isfinite(T0)):
        raise ValueError(f"sea-level temperature T0 must be positive and finite, got {T0!r} K")
    n = len(_H_BASE)
    Tb = np.empty(n)
    pb = np.empty(n)
    Tb[0], pb[0] = T0, p0
    for i in range(1, n):
        dH = _H_BASE[i] - _H_BASE[i - 1]
        Tb[i] = Tb[i - 1] + _DTDH[i - 1] * dH
        pb[i] = _p_in_layer(dH, Tb[i - 1], pb[i - 1], _DTDH[i - 1])
        if Tb[i] <= 0.0:
            raise ValueError(f"T0 = {T0} K gives a non-positive layer temperature")
    return Tb, pb


def _p_in_layer(dH, Tb, pb, a):
    """Pressure at dH above a layer base (hydrostatic, ideal gas, linear T)."""
    if a == 0.0:
        return pb * np.exp(-G0 * dH / (R_AIR * Tb))
    return pb * ((Tb + a * dH) / Tb) ** (-G0 / (a * R_AIR))


def _check_range(H: np.ndarray) -> None:
    bad = (H < H_MIN - 1e-6) | (H > H_MAX + 1e-6)
    if np.any(bad):
        v = H[bad].flat[0]
        raise ValueError(
            f"geopotential altitude {v:.1f} m outside the modelled ISA range "
            f"[{H_MIN:.0f}, {H_MAX:.0f}] m"
        )


def _to_geopotential(h_m: ArrayLike, geopotential: bool) -> np.ndarray:
    h = np.asarray(h_m, dtype=float)
    return h if geopotential else R0_GEOPOTENTIAL * h / (R0_GEOPOTENTIAL + h)


def _layer_index(H: np.ndarray) -> np.ndarray:
    return np.clip(np.searchsorted(_H_BASE, H, side="right") - 1, 0, len(_H_BASE) - 1)


def _common_layer(keys: np.ndarray, bases: np.ndarray, side: str) -> int:
    """The layer clip(searchsorted(bases, key, side) − 1) of every value of ``keys`` (a
    1-D array of two or more; increasing ``bases``) if it is the same for all, else −1
    (also with a NaN): found from the smallest and the largest key only."""
    if keys.ndim != 1 or keys.size < 2:
        return -1
    lo, hi = float(keys.min()), float(keys.max())
    if math.isnan(lo):
        return -1
    n = len(bases)
    j_lo, j_hi = (min(max(int(np.searchsorted(bases, v, side=side)) - 1, 0), n - 1) for v in (lo, hi))
    return j_lo if j_lo == j_hi else -1


def _single_layer(H: np.ndarray) -> int:
    """The layer of every altitude in H (as :func:`_layer_index`) if it is the same for
    all, else −1."""
    return _common_layer(H, _H_BASE, "right")


def temperature_from_altitude(
    h_m: ArrayLike, T0: float = T0_STD, *, geopotential: bool = False
) -> np.ndarray | float:
    """ISA air temperature (K) at altitude ``h_m`` (m above MSL) for sea-level T0 (K)."""
    H = _to_geopotential(h_m, geopotential)
    _check_range(H)
    Tb, _ = _layer_bases(P0_STD, T0)
    j = _single_layer(H)
    if j >= 0:  # one layer: the layer's scalars (the same values)
        return Tb[j] + _DTDH[j] * (H - _H_BASE[j])
    i = _layer_index(H)
    return _out(Tb[i] + _DTDH[i] * (H - _H_BASE[i]))


def pressure_from_altitude(
    h_m: ArrayLike, p0: float = P0_STD, T0: float = T0_STD, *, geopotential: bool = False
) -> np.ndarray | float:
    """ISA static pressure (Pa) at altitude ``h_m`` (m above MSL).

    ``p0`` (Pa) and ``T0`` (K) are the sea-level pressure and temperature (QNH-style).
    ``h_m`` is geometric height unless ``geopotential=True``. Scalars give a float, arrays
    an array of the same shape. NaN propagates; altitudes outside [-5, 32] km
    (geopotential) raise ValueError.
    """
    H = _to_geopotential(h_m, geopotential)
    _check_range(H)
    Tb, pb = _layer_bases(p0, T0)
    j = _single_layer(H)
    if j >= 0:  # one layer (a flight below 11 km): that layer's formula with its scalars
        dH = H - _H_BASE[j]  # (the values of the general path below, bit for bit)
        if _DTDH[j] == 0.0:
            return pb[j] * np.exp(-G0 * dH / (R_AIR * Tb[j]))
        return pb[j] * ((Tb[j] + _DTDH[j] * dH) / Tb[j]) ** (-G0 / (_DTDH[j] * R_AIR))
    i = _layer_index(H)
    dH = H - _H_BASE[i]
    a = _DTDH[i]
    iso = a == 0.0
    a_safe = np.where(iso, 1.0, a)
    with np.errstate(invalid="ignore", divide="ignore"):
        p_grad = pb[i] * ((Tb[i] + a * dH) / Tb[i]) ** (-G0 / (a_safe * R_AIR))
        p_iso = pb[i] * np.exp(-G0 * dH / (R_AIR * Tb[i]))
    return _out(np.where(iso, p_iso, p_grad))


def altitude_from_pressure(
    p_pa: ArrayLike, p0: float = P0_STD, T0: float = T0_STD, *, geopotential: bool = False
) -> np.ndarray | float:
    """ISA altitude (m above MSL) of static pressure ``p_pa`` (Pa): the closed-form inverse.

    ``p0`` (Pa) and ``T0`` (K) as in :func:`pressure_from_altitude`. Returns geometric
    height unless ``geopotential=True``. Non-positive pressure or pressure outside the
    modelled range raises ValueError; NaN propagates.
    """
    p = np.asarray(p_pa, dtype=float)
    if p.size <= 2:  # a sample or two (the real-time chain, at 50 Hz): the same formulas on floats
        out = [_altitude_one(float(v), float(p0), float(T0), geopotential) for v in p.flat]
        return out[0] if p.ndim == 0 else np.array(out, dtype=float).reshape(p.shape)
    if np.any(p <= 0.0):
        raise ValueError("pressure must be positive (Pa)")
    Tb, pb, p_top, p_bot = _inverse_constants(float(p0), float(T0))
    bad = (p < p_top * (1 - 1e-12)) | (p > p_bot * (1 + 1e-12))
    if np.any(bad):
        v = p[bad].flat[0]
        raise ValueError(
            f"pressure {v:.2f} Pa outside the modelled ISA range [{p_top:.1f}, {p_bot:.1f}] Pa "
            f"for p0={p0} Pa, T0={T0} K"
        )
    # layer: the last base whose pressure is >= p (pressure decreases with altitude)
    j = _single_pressure_layer(p, pb)
    if j >= 0:  # one layer (a flight below 11 km): its formula with scalars, the same bits
        ratio = p / pb[j]
        if _DTDH[j] == 0.0:
            H = _H_BASE[j] + -R_AIR * Tb[j] / G0 * np.log(ratio)
        else:
            H = _H_BASE[j] + Tb[j] / _DTDH[j] * (ratio ** (-_DTDH[j] * R_AIR / G0) - 1.0)
        return _out(H) if geopotential else _out(R0_GEOPOTENTIAL * H / (R0_GEOPOTENTIAL - H))
    i = np.clip(np.searchsorted(-pb, -p, side="left") - 1, 0, len(pb) - 1)
    a = _DTDH[i]
    iso = a == 0.0
    a_safe = np.where(iso, 1.0, a)
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = p / pb[i]
        dH_grad = Tb[i] / a_safe * (ratio ** (-a_safe * R_AIR / G0) - 1.0)
        dH_iso = -R_AIR * Tb[i] / G0 * np.log(ratio)
    H = _H_BASE[i] + np.where(iso, dH_iso, dH_grad)
    if geopotential:
        return _out(H)
    return _out(R0_GEOPOTENTIAL * H / (R0_GEOPOTENTIAL - H))


def _single_pressure_layer(p: np.ndarray, pb: np.ndarray) -> int:
    """The layer of every pressure in p (as the general path of
    :func:`altitude_from_pressure`: pressure decreases with altitude) if it is the same
    for all, else −1."""
    return _common_layer(-p, -pb, "left")


def _altitude_one(p: float, p0: float, T0: float, geopotential: bool) -> float:
    """:func:`altitude_from_pressure` of one pressure, with the same checks and formulas."""
    if p <= 0.0:
        raise ValueError("pressure must be positive (Pa)")
    Tb, pb, p_top, p_bot = _inverse_constants(p0, T0)
    if p < p_top * (1 - 1e-12) or p > p_bot * (1 + 1e-12):
        raise ValueError(
            f"pressure {p:.2f} Pa outside the modelled ISA range [{p_top:.1f}, {p_bot:.1f}] Pa "
            f"for p0={p0} Pa, T0={T0} K"
        )
    if math.isnan(p):
        return math.nan
    i = max(0, min(len(pb) - 1, sum(1 for b in pb.tolist() if b > p) - 1))
    a = float(_DTDH[i])
    ratio = p / float(pb[i])
    if a == 0.0:
        dH = -R_AIR * float(Tb[i]) / G0 * math.log(ratio)
    else:
        dH = float(Tb[i]) / a * (ratio ** (-a * R_AIR / G0) - 1.0)
    H = float(_H_BASE[i]) + dH
    return H if geopotential else R0_GEOPOTENTIAL * H / (R0_GEOPOTENTIAL - H)


@functools.lru_cache(maxsize=64)
def _inverse_constants(p0: float, T0: float) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Layer bases and the pressures at the top and bottom of the modelled range for
    (p0, T0), computed once (the real-time chain inverts single samples at 50 Hz)."""
    Tb, pb = _layer_bases(p0, T0)
    Tb.setflags(write=False)
    pb.setflags(write=False)
    p_top = float(_p_in_layer(H_MAX - _H_BASE[-1], Tb[-1], pb[-1], _DTDH[-1]))
    p_bot = float(_p_in_layer(H_MIN, Tb[0], pb[0], _DTDH[0]))
    return Tb, pb, p_top, p_bot


def pressure_range(p0: float = P0_STD, T0: float = T0_STD) -> tuple[float, float]:
    """(lowest, highest) static pressure, Pa, the model covers for (p0, T0): the ISA
    pressures at H_MAX and H_MIN (geopotential). Outside them a reading is invalid."""
    return _inverse_constants(float(p0), float(T0))[2:]


def air_density(p_pa: ArrayLike, T_k: ArrayLike) -> np.ndarray | float:
    """Dry-air density (kg/m³) from pressure (Pa) and temperature (K): ρ = p/(R·T)."""
    return _out(np.asarray(p_pa, dtype=float) / (R_AIR * np.asarray(T_k, dtype=float)))


def msl_from_ellipsoidal(h_ellipsoidal_m: ArrayLike, undulation_m: float = 0.0):
    """Height above MSL (m) from WGS84 ellipsoidal height (m): h_msl = h_ell − N."""
    return _out(np.asarray(h_ellipsoidal_m, dtype=float) - undulation_m)


def ellipsoidal_from_msl(h_msl_m: ArrayLike, undulation_m: float = 0.0):
    """WGS84 ellipsoidal height (m) from height above MSL (m): h_ell = h_msl + N."""
    return _out(np.asarray(h_msl_m, dtype=float) + undulation_m)
