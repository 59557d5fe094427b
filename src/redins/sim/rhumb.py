"""Plan geometry on the WGS84 ellipsoid (rhumb lines, local offsets) and a root finder."""

from __future__ import annotations

import math

import numpy as np

from redins.core import earth


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


_E = math.sqrt(earth.E2)


def _iso(lat: float) -> float:
    s = math.sin(lat)
    return math.atanh(s) - _E * math.atanh(_E * s)


def _rhumb_inverse(lat1, lon1, lat2, lon2, h):
    """Bearing (rad) and length (m, at height h) of the rhumb line 1 → 2 on WGS84."""
    dlon = _wrap(lon2 - lon1)
    dlat = lat2 - lat1
    dpsi = _iso(lat2) - _iso(lat1)
    rm, rn = earth.radii(0.5 * (lat1 + lat2))
    marc = (rm + h) * dlat
    k = marc / dpsi if abs(dpsi) > 1e-12 else (rn + h) * math.cos(0.5 * (lat1 + lat2))
    brg = math.atan2(dlon, dpsi) if (abs(dlon) > 0 or abs(dpsi) > 0) else 0.0
    return brg, math.hypot(marc, k * dlon)


def _rhumb_direct(lat1, lon1, brg, s, h):
    """End point of the rhumb line of bearing brg and length s (m, at height h)."""
    marc = s * math.cos(brg)
    dlat = 0.0
    for _ in range(3):
        rm, rn = earth.radii(lat1 + 0.5 * dlat)
        dlat = marc / (rm + h)
    lat2 = lat1 + dlat
    dpsi = _iso(lat2) - _iso(lat1)
    rm, rn = earth.radii(lat1 + 0.5 * dlat)
    k = (rm + h) * dlat / dpsi if abs(dpsi) > 1e-12 else (rn + h) * math.cos(lat1)
    return lat2, lon1 + s * math.sin(brg) / k


def _offset(lat, lon, h, chi, x, y):
    """Point displaced by x along chi and y to its right (m, local plane)."""
    north = x * math.cos(chi) - y * math.sin(chi)
    east = x * math.sin(chi) + y * math.cos(chi)
    rm, rn = earth.radii(lat)
    return lat + north / (rm + h), lon + east / ((rn + h) * math.cos(lat))


_BRENT_RTOL = 4.0 * float(np.finfo(float).eps)


def _brentq(f, xa: float, xb: float, xtol: float = 2e-12, rtol: float = _BRENT_RTOL, maxiter: int = 100) -> float:
    """Root of f in [xa, xb]: Brent's method, step for step the arithmetic of
    ``scipy.optimize.brentq`` (its C ``brentq``, so the plan is the same to the bit),
    written out here because SciPy's wrapper leaves a reference cycle per call (a
    self-referencing closure): the ~500 calls of a long plan fed the cyclic garbage
    collector enough to trigger a full collection (~0.1 s) inside every simulation."""

    def ev(x):
        fx = float(f(x))
        if math.isnan(fx):
            raise ValueError(f"The function value at x={x:.6f} is NaN; solver cannot continue.")
        return fx

    xpre, xcur = float(xa), float(xb)
    xblk = fblk = spre = scur = 0.0
    fpre = ev(xpre)
    fcur = ev(xcur)
    if fpre * fcur > 0:
        raise ValueError("f(a) and f(b) must have different signs")
    if fpre == 0:
        return xpre
    if fcur == 0:
        return xcur
    for _ in range(maxiter):
        if fpre * fcur < 0:
            xblk = xpre
            fblk = fpre
            spre = scur = xcur - xpre
        if abs(fblk) < abs(fcur):
            xpre = xcur
            xcur = xblk
            xblk = xpre
            fpre = fcur
            fcur = fblk
            fblk = fpre
        delta = (xtol + rtol * abs(xcur)) / 2
        sbis = (xblk - xcur) / 2
        if fcur == 0 or abs(sbis) < delta:
            return xcur
        if abs(spre) > delta and abs(fcur) < abs(fpre):
            if xpre == xblk:  # interpolate
                stry = -fcur * (xcur - xpre) / (fcur - fpre)
            else:  # extrapolate
                dpre = (fpre - fcur) / (xpre - xcur)
                dblk = (fblk - fcur) / (xblk - xcur)
                stry = -fcur * (fblk * dblk - fpre * dpre) / (dblk * dpre * (fblk - fpre))
            lim_a = abs(spre)
            lim_b = 3 * abs(sbis) - delta
            if 2 * abs(stry) < (lim_a if lim_a < lim_b else lim_b):  # good short step
                spre = scur
                scur = stry
            else:  # bisect
                spre = sbis
                scur = sbis
        else:  # bisect
            spre = sbis
            scur = sbis
        xpre = xcur
        fpre = fcur
        if abs(scur) > delta:
            xcur += scur
        else:
            xcur += delta if sbis > 0 else -delta
        fcur = ev(xcur)
    raise RuntimeError(f"Failed to converge after {maxiter} iterations, value is {xcur:f}.")
