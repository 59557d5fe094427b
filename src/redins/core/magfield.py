"""Earth magnetic field from the World Magnetic Model (shared by sim and nav).

Units: field vectors in **tesla** (NED: north, east, down components X, Y, Z);
declination and inclination in **radians**; latitude/longitude in degrees at this API
(the WMM's native input), altitude in metres above the WGS84 ellipsoid, time as a
decimal year.

The model is evaluated with ``pygeomag`` (a port of NOAA's legacy WMM C code) using the
coefficient files bundled inside that package (``pygeomag/wmm/WMM_20xx.COF``), so it
works offline. The coefficient file is chosen by the decimal year (WMM-2025 for
2025.0-2030.0, WMM-2020 for 2020-2025, WMM-2015v2 for 2015-2020, WMM-2010 for
2010-2015) unless one is named; each ``GeoMag`` object is created once and cached.
Dates outside a model's 5-year life span raise ``ValueError`` unless
``allow_outside_lifespan=True`` (then the secular variation is extrapolated).

Long series
-----------
``pygeomag`` evaluates one point per call (≈0.1 ms). For long tracks
:class:`TrackField` evaluates the WMM exactly only at *knots* along the track (a new knot
whenever the track has moved more than ``spacing_m`` in straight-line distance from the
current knot), together with the Jacobian of the field with respect to latitude,
longitude, altitude (central differences) and time (exact: the WMM is linear in time),
and extends each knot to its samples by the first-order Taylor expansion. The
remainder is ½·|∇²B|·δ² with δ ≤ ``spacing_m``; for the main field |∇²B| ≈ 12|B|/r²
≈ 1.5e-8 nT/m² at mid-latitudes, so the error is ≲ 0.03 nT at the default 2 km spacing
(0.2 nT at 5 km), measured at < 0.05 nT against exact evaluation in the tests — three
orders of magnitude below the WMM's own uncertainty (≈ 140 nT, 1σ, WMM2025 error model)
and a MEMS magnetometer's noise (≈ 300 nT). The evaluator is causal and keeps its knot
across calls, so a track processed chunk by chunk gives the same values as in one call.
"""

from __future__ import annotations

import datetime as _dt
import math
from functools import lru_cache

from redins._jit import njit
import numpy as np
from numpy.typing import ArrayLike
from pygeomag import GeoMag

__all__ = [
    "NT",
    "field_ned",
    "declination_inclination",
    "declination_inclination_from_ned",
    "decimal_year",
    "wmm_model",
    "TrackField",
]

NT = 1e-9  # one nanotesla in tesla

# (first year of validity, coefficient file inside the pygeomag package)
_MODELS = (
    (2025.0, "wmm/WMM_2025.COF"),
    (2020.0, "wmm/WMM_2020.COF"),
    (2015.0, "wmm/WMM_2015v2.COF"),
    (2010.0, "wmm/WMM_2010.COF"),
)

# default number of points above which field_ned switches to the along-track evaluator
_EXACT_MAX = 2000


@lru_cache(maxsize=None)
def _geomag(coefficients_file: str) -> GeoMag:
    g = GeoMag(coefficients_file=coefficients_file)
    _ = g.life_span  # loads and normalises the coefficients once
    return g


def wmm_model(decimal_year_: float, model: str | None = None) -> GeoMag:
    """The cached ``pygeomag.GeoMag`` for a date (or for a named coefficient file).

    ``model``: ``None`` (choose by year), a bundled file such as ``"wmm/WMM_2025.COF"``,
    or an absolute path to a WMM ``.COF`` file.
    """
    if model is not None:
        return _geomag(model)
    for first, fname in _MODELS:
        if decimal_year_ >= first:
            return _geomag(fname)
    return _geomag(_MODELS[-1][1])


def decimal_year(when: _dt.datetime | _dt.date) -> float:
    """Decimal year of a date/datetime (time of day included; naive = UTC)."""
    if not isinstance(when, _dt.datetime):
        when = _dt.datetime(when.year, when.month, when.day)
    if when.tzinfo is not None:
        when = when.astimezone(_dt.timezone.utc).replace(tzinfo=None)
    start = _dt.datetime(when.year, 1, 1)
    end = _dt.datetime(when.year + 1, 1, 1)
    return when.year + (when - start).total_seconds() / (end - start).total_seconds()


def _eval_nt(g: GeoMag, lat: float, lon: float, alt_m: float, year: float, allow: bool):
    """One WMM evaluation: (X, Y, Z) north/east/down in nT."""
    lon = (lon + 180.0) % 360.0 - 180.0
    r = g.calculate(
        glat=float(lat), glon=float(lon), alt=float(alt_m) / 1000.0, time=float(year),
        allow_date_outside_lifespan=allow,
    )
    return r.x, r.y, r.z


def _broadcast(lat_deg, lon_deg, alt_m, year):
    arrs = np.broadcast_arrays(
        np.asarray(lat_deg, dtype=float), np.asarray(lon_deg, dtype=float),
        np.asarray(alt_m, dtype=float), np.asarray(year, dtype=float),
    )
    scalar = arrs[0].ndim == 0
    if arrs[0].ndim > 1:
        raise ValueError("field_ned expects scalars or 1-D arrays")
    return [np.ascontiguousarray(np.atleast_1d(a), dtype=float) for a in arrs], scalar


def field_ned(
    lat_deg: ArrayLike,
    lon_deg: ArrayLike,
    alt_m: ArrayLike,
    decimal_year: ArrayLike,
    *,
    model: str | None = None,
    allow_outside_lifespan: bool = False,
    interpolate: bool | None = None,
    spacing_m: float = 2000.0,
) -> np.ndarray:
    """WMM main field in NED, **tesla**: shape (3,) for scalars, (m, 3) for arrays.

    ``lat_deg``, ``lon_deg`` geodetic degrees, ``alt_m`` metres above the WGS84 ellipsoid,
    ``decimal_year`` (scalar or per point). Scalars broadcast against arrays.
    ``interpolate``: ``False`` evaluates the WMM at every point; ``True`` treats the points
    as an ordered track and uses :class:`TrackField` with ``spacing_m``; ``None``
    (default) does the latter above 2000 points.
    """
    (lat, lon, alt, yr), scalar = _broadcast(lat_deg, lon_deg, alt_m, decimal_year)
    m = lat.size
    if interpolate is None:
        interpolate = m > _EXACT_MAX
    if interpolate and m > 1:
        tf = TrackField(spacing_m, model=model, allow_outside_lifespan=allow_outside_lifespan)
        out = tf(lat, lon, alt, yr)
    else:
        g = wmm_model(float(yr[0]), model)
        out = np.empty((m, 3))
        for k in range(m):
            if np.isnan(lat[k]) or np.isnan(lon[k]) or np.isnan(alt[k]) or np.isnan(yr[k]):
                out[k] = np.nan
                continue
            out[k] = _eval_nt(g, lat[k], lon[k], alt[k], yr[k], allow_outside_lifespan)
        out *= NT
    return out[0] if scalar else out


def declination_inclination_from_ned(b_ned: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Declination D = atan2(Y, X) and inclination I = atan2(Z, H), radians, from NED field."""
    b = np.asarray(b_ned, dtype=float)
    d = np.arctan2(b[..., 1], b[..., 0])
    i = np.arctan2(b[..., 2], np.hypot(b[..., 0], b[..., 1]))
    return d, i


def declination_inclination(
    lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike, decimal_year: ArrayLike, **kwargs
) -> tuple[np.ndarray | float, np.ndarray | float]:
    """Magnetic declination (east of true north positive) and inclination (down positive),
    both in **radians**, from the WMM. Arguments as :func:`field_ned`."""
    d, i = declination_inclination_from_ned(field_ned(lat_deg, lon_deg, alt_m, decimal_year, **kwargs))
    if np.ndim(d) == 0:
        return float(d), float(i)
    return d, i


_R_KNOT = 6371000.0  # sphere radius used only to measure the knot spacing, m


@njit(cache=True, nogil=True)
def _select_knots(lat, lon, alt, k_lat, k_lon, k_alt, has_knot, spacing_m):
    """Boolean mask of samples that become new knots (causal, sequential)."""
    n = lat.size
    mask = np.zeros(n, dtype=np.bool_)
    d2max = spacing_m * spacing_m
    deg = math.pi / 180.0
    ck = math.cos(k_lat * deg)  # of the current knot (recomputed when it changes)
    for i in range(n):
        if np.isnan(lat[i]) or np.isnan(lon[i]) or np.isnan(alt[i]):
            continue
        new = not has_knot
        if not new:
            dn = (lat[i] - k_lat) * deg * _R_KNOT
            dl = lon[i] - k_lon
            dl = (dl + 180.0) % 360.0 - 180.0
            de = dl * deg * _R_KNOT * ck
            dd = alt[i] - k_alt
            new = dn * dn + de * de + dd * dd > d2max
        if new:
            mask[i] = True
            has_knot = True
            k_lat, k_lon, k_alt = lat[i], lon[i], alt[i]
            ck = math.cos(k_lat * deg)
    return mask


@njit(cache=True, nogil=True)
def _expand(lat, lon, alt, yr, mask, owner0, k_arr, b_arr, j_arr, out):
    """out[i] = (B_k + J_k·d_i)·NT for every valid sample i, k its knot (the running count
    of knots selected up to i, + owner0), d_i = (lat, lon wrapped to ±180°, alt, year)
    − knot's; samples with a NaN coordinate or without a knot are left as they are."""
    k = owner0
    for i in range(lat.shape[0]):
        if mask[i]:
            k += 1
        if k < 0 or np.isnan(lat[i]) or np.isnan(lon[i]) or np.isnan(alt[i]) or np.isnan(yr[i]):
            continue
        d0 = lat[i] - k_arr[k, 0]
        d1 = lon[i] - k_arr[k, 1]
        d1 = (d1 + 180.0) % 360.0 - 180.0
        d2 = alt[i] - k_arr[k, 2]
        d3 = yr[i] - k_arr[k, 3]
        for r in range(3):
            out[i, r] = (b_arr[k, r] + (((j_arr[k, r, 0] * d0 + j_arr[k, r, 1] * d1) + j_arr[k, r, 2] * d2)
                                        + j_arr[k, r, 3] * d3)) * NT


class TrackField:
    """Causal along-track WMM evaluator (tesla, NED) for long series; see module doc.

    Call it with consecutive chunks of an ordered track; it keeps the current knot
    between calls. ``spacing_m`` bounds the straight-line distance of any sample from the
    knot it is expanded about.
    """

    # finite-difference steps: degrees, degrees, metres; time derivative is exact (linear)
    _STEP_LAT = 0.01
    _STEP_LON = 0.01
    _STEP_ALT = 200.0

    def __init__(self, spacing_m: float = 2000.0, *, model: str | None = None,
                 allow_outside_lifespan: bool = False) -> None:
        if not spacing_m > 0:
            raise ValueError("spacing_m must be positive")
        self.spacing_m = float(spacing_m)
        self.model = model
        self.allow = allow_outside_lifespan
        self.n_evaluations = 0  # WMM calls made (for diagnostics)
        self._knot: tuple | None = None  # (lat, lon, alt, year, B_nt (3,), J (3, 4))
        self._anchor: tuple = (0.0, 0.0, 0.0)  # track point where the current knot was selected

    def reset(self) -> None:
        self._knot = None
        self._anchor = (0.0, 0.0, 0.0)

    # knots sit at the centres of cells of this size (deg, deg, m, years) and are shared
    # by every TrackField of the process: a circuit flown again, or the next Monte Carlo
    # run, reuses them. The farthest point of a cell is ~0.8 km from its centre at 48° N,
    # well inside the expansion bound ``spacing_m``.
    _CELL = (0.01, 0.015, 500.0, 0.01)
    _CACHE: dict = {}
    _CACHE_MAX = 200_000

    def _make_knot(self, lat, lon, alt, year):
        c = self._CELL
        key = (self.model, self.allow, round(lat / c[0]), round(lon / c[1]), round(alt / c[2]), round(year / c[3]))
        hit = self._CACHE.get(key)
        if hit is not None:
            return hit
        knot = self._compute_knot(key[2] * c[0], key[3] * c[1], key[4] * c[2], key[5] * c[3])
        if len(self._CACHE) >= self._CACHE_MAX:
            self._CACHE.clear()
        self._CACHE[key] = knot
        return knot

    def _compute_knot(self, lat, lon, alt, year):
        g = wmm_model(year, self.model)
        allow = self.allow

        def ev(la, lo, al, yr, allow_=allow):
            self.n_evaluations += 1
            return np.array(_eval_nt(g, la, lo, al, yr, allow_))

        b0 = ev(lat, lon, alt, year)
        sl, so, sa = self._STEP_LAT, self._STEP_LON, self._STEP_ALT
        j = np.empty((3, 4))
        j[:, 0] = (ev(lat + sl, lon, alt, year) - ev(lat - sl, lon, alt, year)) / (2 * sl)
        j[:, 1] = (ev(lat, lon + so, alt, year) - ev(lat, lon - so, alt, year)) / (2 * so)
        j[:, 2] = (ev(lat, lon, alt + sa, year) - ev(lat, lon, alt - sa, year)) / (2 * sa)
        j[:, 3] = (ev(lat, lon, alt, year + 0.5, True) - ev(lat, lon, alt, year - 0.5, True))
        return (float(lat), float(lon), float(alt), float(year), b0, j)

    def __call__(self, lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike,
                 decimal_year: ArrayLike) -> np.ndarray:
        """Field (m, 3) in tesla at the track points (1-D arrays; year may be scalar)."""
        (lat, lon, alt, yr), _ = _broadcast(lat_deg, lon_deg, alt_m, decimal_year)
        n = lat.size
        out = np.full((n, 3), np.nan)
        if n == 0:
            return out
        if self._knot is None:
            has, kl, ko, ka = False, 0.0, 0.0, 0.0
        else:
            # knots are selected where the track is (the anchor), expanded at a cell centre
            has, (kl, ko, ka) = True, self._anchor
        mask = _select_knots(lat, lon, alt, kl, ko, ka, has, self.spacing_m)
        knots = [] if self._knot is None else [self._knot]
        sel = np.flatnonzero(mask)
        for i in sel:
            knots.append(self._make_knot(lat[i], lon[i], alt[i], yr[i]))
        if sel.size:
            i = sel[-1]
            self._anchor = (float(lat[i]), float(lon[i]), float(alt[i]))
        if not knots:  # all NaN and no previous knot
            return out
        k_arr = np.array([k[:4] for k in knots])  # (K, 4): lat, lon, alt, year
        b_arr = np.array([k[4] for k in knots])  # (K, 3)
        j_arr = np.array([k[5] for k in knots])  # (K, 3, 4)
        _expand(lat, lon, alt, yr, mask, 0 if self._knot is not None else -1, k_arr, b_arr, j_arr, out)
        self._knot = knots[-1]
        return out
