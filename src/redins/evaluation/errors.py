"""Navigation errors against a truth: the figures every evaluation reports.

Inputs are column dicts or DataFrames with the navigation-output columns of
``shared/CONVENTIONS.md`` (degrees at the edge). Errors are estimate − truth: north,
east, down position (m, on the WGS84 ellipsoid), NED velocity (m/s), roll/pitch/heading
(deg, heading wrapped to ±180°) and the total attitude error angle (deg).
"""

from __future__ import annotations

import numpy as np

from redins.core import earth
from redins.core.rotations import attitude_error_array


def _arr(tab, name):
    return np.asarray(tab[name], dtype=float)


def match_times(t_est: np.ndarray, t_true: np.ndarray, tol: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Indices (i_est, i_true) of the epochs present in both time columns (within tol s).

    Parameters
    ----------
    t_est, t_true : ndarray
        Time columns, s.
    tol : float, optional
        Match tolerance, s.

    Returns
    -------
    i_est, i_true : ndarray of int
        Indices of the shared epochs in each.
    """
    j = np.searchsorted(t_true, t_est)
    j = np.clip(j, 0, t_true.size - 1)
    jm = np.clip(j - 1, 0, t_true.size - 1)
    pick = np.where(np.abs(t_true[jm] - t_est) < np.abs(t_true[j] - t_est), jm, j)
    ok = np.abs(t_true[pick] - t_est) <= tol
    return np.flatnonzero(ok), pick[ok]


def nav_errors(est, truth) -> dict[str, np.ndarray]:
    """Errors of ``est`` at the epochs it shares with ``truth`` (both column tables).

    Parameters
    ----------
    est, truth : mapping of str to ndarray
        Navigation-output column tables (CONVENTIONS: t s, lat/lon deg, alt m, vn/ve/vd
        m/s, roll/pitch/heading deg).

    Returns
    -------
    dict of str to ndarray
        Errors est − truth at the shared epochs: ``t`` s; ``north``, ``east``, ``down``,
        ``horizontal`` m (NED at the true position); ``vn``, ``ve``, ``vd``,
        ``ground_speed`` m/s; ``roll``, ``pitch``, ``heading`` deg (wrapped to ±180°) and
        ``attitude`` deg (rotation angle of the attitude error).
    """
    ie, it = match_times(_arr(est, "t"), _arr(truth, "t"))
    lat_t = np.radians(_arr(truth, "lat")[it])
    alt_t = _arr(truth, "alt")[it]
    rm, rn = earth.radii_array(lat_t)
    dlat = np.radians(_arr(est, "lat")[ie]) - lat_t
    dlon = np.radians(_arr(est, "lon")[ie] - _arr(truth, "lon")[it])
    dlon = (dlon + np.pi) % (2 * np.pi) - np.pi
    out = {
        "t": _arr(est, "t")[ie],
        "north": dlat * (rm + alt_t),
        "east": dlon * (rn + alt_t) * np.cos(lat_t),
        "down": -(_arr(est, "alt")[ie] - alt_t),
        "vn": _arr(est, "vn")[ie] - _arr(truth, "vn")[it],
        "ve": _arr(est, "ve")[ie] - _arr(truth, "ve")[it],
        "vd": _arr(est, "vd")[ie] - _arr(truth, "vd")[it],
        "roll": _wrap180(_arr(est, "roll")[ie] - _arr(truth, "roll")[it]),
        "pitch": _arr(est, "pitch")[ie] - _arr(truth, "pitch")[it],
        "heading": _wrap180(_arr(est, "heading")[ie] - _arr(truth, "heading")[it]),
    }
    q_e = np.column_stack([_arr(est, c)[ie] for c in ("qw", "qx", "qy", "qz")])
    q_t = np.column_stack([_arr(truth, c)[it] for c in ("qw", "qx", "qy", "qz")])
    phi = attitude_error_array(np.ascontiguousarray(q_e), np.ascontiguousarray(q_t))
    out["attitude"] = np.degrees(np.linalg.norm(phi, axis=1))
    out["horizontal"] = np.hypot(out["north"], out["east"])
    out["ground_speed"] = (np.hypot(_arr(est, "vn")[ie], _arr(est, "ve")[ie])
                           - np.hypot(_arr(truth, "vn")[it], _arr(truth, "ve")[it]))
    return out


def _wrap180(d):
    return (np.asarray(d) + 180.0) % 360.0 - 180.0
