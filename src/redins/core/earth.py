"""Earth model: WGS84 ellipsoid (default) or the paper's spherical Earth.

All angles in radians, lengths in metres, rates in rad/s, gravity in m/s².
Frames: the navigation frame is local geographic NED. Functions are numba-compiled
so that the strapdown kernel and the filters can call them inside their loops.
``model`` selects the Earth: ``WGS84`` (0) or ``SPHERE`` (1).
"""

from __future__ import annotations

import math

import numpy as np
from redins._jit import njit

WGS84 = 0
SPHERE = 1

A = 6378137.0                       # WGS84 semi-major axis, m
F = 1.0 / 298.257223563             # WGS84 flattening
B = A * (1.0 - F)                   # semi-minor axis, m
E2 = F * (2.0 - F)                  # first eccentricity squared
OMEGA_E = 7.292115e-5               # Earth rotation rate, rad/s
GM = 3.986004418e14                 # gravitational constant × Earth mass, m³/s²
GAMMA_E = 9.7803253359              # normal gravity at the equator, m/s²
GAMMA_P = 9.8321849378              # normal gravity at the poles, m/s²
K_SOMIGLIANA = (B * GAMMA_P) / (A * GAMMA_E) - 1.0
M_GRAV = OMEGA_E**2 * A**2 * B / GM
R_SPHERE = 6371008.8                # mean Earth radius for the spherical option, m
G0_SPHERE = 9.80665                 # standard gravity at R_SPHERE, m/s²


def model_id(name: str) -> int:
    """'wgs84' → WGS84, 'sphere'/'spherical' → SPHERE (for configuration files)."""
    key = name.strip().lower()
    if key == "wgs84":
        return WGS84
    if key in ("sphere", "spherical"):
        return SPHERE
    raise ValueError(f"unknown Earth model '{name}' (use 'wgs84' or 'sphere')")


@njit(cache=True)
def radii(lat, model=WGS84):
    """Meridian (north-south) and prime-vertical (east-west) radii of curvature, m."""
    if model == SPHERE:
        return R_SPHERE, R_SPHERE
    s2 = math.sin(lat) ** 2
    d = 1.0 - E2 * s2
    rn = A / math.sqrt(d)
    rm = rn * (1.0 - E2) / d
    return rm, rn


@njit(cache=True)
def gravity(lat, alt, model=WGS84):
    """Magnitude of normal gravity (gravitation + centrifugal), m/s², positive down.

    WGS84: Somigliana's closed formula on the ellipsoid with the second-order
    free-air correction in altitude (NIMA TR8350.2, eq. 4-1 and 4-3).
    Sphere: inverse-square law from standard gravity at the mean radius.
    """
    return gravity_sin2(math.sin(lat) ** 2, alt, model)


@njit(cache=True)
def gravity_sin2(s2, alt, model=WGS84):
    """:func:`gravity` from sin²(latitude) (for a caller that has the sine already)."""
    if model == SPHERE:
        r = R_SPHERE / (R_SPHERE + alt)
        return G0_SPHERE * r * r
    g0 = GAMMA_E * (1.0 + K_SOMIGLIANA * s2) / math.sqrt(1.0 - E2 * s2)
    return g0 * (1.0 - 2.0 / A * (1.0 + F + M_GRAV - 2.0 * F * s2) * alt + 3.0 / (A * A) * alt * alt)


@njit(cache=True)
def earth_rate_ned(lat):
    """Earth rotation rate ω_ie expressed in NED, rad/s."""
    out = np.empty(3)
    out[0] = OMEGA_E * math.cos(lat)
    out[1] = 0.0
    out[2] = -OMEGA_E * math.sin(lat)
    return out


@njit(cache=True)
def transport_rate_ned(lat, alt, vn, ve, model=WGS84):
    """Transport rate ω_en (rotation of NED relative to the Earth) in NED, rad/s."""
    rm, rn = radii(lat, model)
    out = np.empty(3)
    out[0] = ve / (rn + alt)
    out[1] = -vn / (rm + alt)
    out[2] = -ve * math.tan(lat) / (rn + alt)
    return out


@njit(cache=True)
def position_rates(lat, alt, vn, ve, vd, model=WGS84):
    """Time derivatives of (lat, lon, alt): rad/s, rad/s, m/s (alt positive up)."""
    rm, rn = radii(lat, model)
    return vn / (rm + alt), ve / ((rn + alt) * math.cos(lat)), -vd


def gravity_array(lat, alt, model=WGS84):
    """Vectorised normal gravity for arrays of latitude (rad) and altitude (m)."""
    lat = np.asarray(lat, dtype=float)
    alt = np.asarray(alt, dtype=float)
    if model == SPHERE:
        r = R_SPHERE / (R_SPHERE + alt)
        return G0_SPHERE * r * r
    s2 = np.sin(lat) ** 2
    g0 = GAMMA_E * (1.0 + K_SOMIGLIANA * s2) / np.sqrt(1.0 - E2 * s2)
    return g0 * (1.0 - 2.0 / A * (1.0 + F + M_GRAV - 2.0 * F * s2) * alt + 3.0 / (A * A) * alt * alt)


def radii_array(lat, model=WGS84):
    """Vectorised meridian and prime-vertical radii, m."""
    lat = np.asarray(lat, dtype=float)
    if model == SPHERE:
        r = np.full_like(lat, R_SPHERE)
        return r, r.copy()
    d = 1.0 - E2 * np.sin(lat) ** 2
    rn = A / np.sqrt(d)
    return rn * (1.0 - E2) / d, rn
