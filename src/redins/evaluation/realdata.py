"""Real logs scored against their own navigation solution: the reference table at the
navigation epochs and the error statistics ``redins compare-log`` prints."""

from __future__ import annotations

import numpy as np

from redins.core.rotations import quat_to_euler_array
from redins.evaluation.errors import nav_errors

__all__ = ["compare_with_reference", "error_stats"]


def _interp_reference(ref, t):
    """The reference table at the times t: linear in each column, quaternions by
    normalised linear interpolation (sign-aligned), NaN outside the reference's span."""
    tr = np.asarray(ref["t"], float)
    out = {"t": np.asarray(t, float)}
    inside = (t >= tr[0]) & (t <= tr[-1])
    for c in ("lat", "lon", "alt", "vn", "ve", "vd"):
        v = np.asarray(ref[c], float) if c in ref else np.full(tr.size, np.nan)
        ok = np.isfinite(v)
        col = np.full(t.size, np.nan)
        if ok.sum() >= 2:
            col = np.interp(t, tr[ok], v[ok])
            col[(t < tr[ok][0]) | (t > tr[ok][-1])] = np.nan
        out[c] = col
    q = np.column_stack([np.asarray(ref[c], float) for c in ("qw", "qx", "qy", "qz")])
    s = np.sign(np.einsum("ij,ij->i", q[1:], q[:-1]))
    s = np.concatenate(([1.0], np.cumprod(np.where(s == 0, 1.0, s))))
    q = q * s[:, None]
    k = np.clip(np.searchsorted(tr, t) - 1, 0, tr.size - 2)
    w = np.clip((t - tr[k]) / np.maximum(tr[k + 1] - tr[k], 1e-12), 0.0, 1.0)
    qi = (1.0 - w)[:, None] * q[k] + w[:, None] * q[k + 1]
    qi /= np.linalg.norm(qi, axis=1)[:, None]
    qi[~inside] = np.nan
    e = quat_to_euler_array(np.ascontiguousarray(np.nan_to_num(qi, nan=1.0)))
    out["roll"] = np.where(inside, np.degrees(e[:, 0]), np.nan)
    out["pitch"] = np.where(inside, np.degrees(e[:, 1]), np.nan)
    out["heading"] = np.where(inside, np.mod(np.degrees(e[:, 2]), 360.0), np.nan)
    for j, c in enumerate(("qw", "qx", "qy", "qz")):
        out[c] = qi[:, j]
    return out


def compare_with_reference(nav, ref, t_from: float | None = None) -> dict[str, np.ndarray]:
    """Errors of a navigation table (``redins nav`` output columns) against the log's
    reference at the navigation epochs (estimate − reference: roll, pitch, heading deg,
    heading wrapped to ±180°; north, east, down m; vn, ve, vd m/s; attitude deg = total
    angle). ``t_from``: ignore epochs before this time (s)."""
    t = np.asarray(nav["t"], float)
    keep = np.ones(t.size, bool) if t_from is None else t >= t_from
    est = {c: np.asarray(nav[c], float)[keep] for c in ("t", "lat", "lon", "alt", "vn", "ve", "vd", "roll", "pitch",
                                                         "heading", "qw", "qx", "qy", "qz")}
    truth = _interp_reference(ref, est["t"])
    ok = np.isfinite(truth["qw"])
    est = {k: v[ok] for k, v in est.items()}
    truth = {k: v[ok] for k, v in truth.items()}
    with np.errstate(invalid="ignore"):
        return nav_errors(est, truth)


def error_stats(err: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """RMS, 95th percentile of |e|, mean and max |e| of each error column with data."""
    out = {}
    for k in ("roll", "pitch", "heading", "attitude", "north", "east", "down", "horizontal", "vn", "ve", "vd"):
        v = np.asarray(err.get(k, []), float)
        v = v[np.isfinite(v)]
        if v.size == 0:
            continue
        out[k] = {"rms": float(np.sqrt(np.mean(v**2))), "p95": float(np.percentile(np.abs(v), 95)),
                  "mean": float(np.mean(v)), "max": float(np.max(np.abs(v))), "n": int(v.size)}
    return out
