"""Optimisation of the sensitivity axes ("optimisation of the sensors' sensitivity axes",
paper section 5, Block 1, step 2 — which the paper leaves undefined).

Families (all in the instrument frame OXYZ):

* ``"cone"``: N equally spaced azimuths, one elevation α (1 parameter);
* ``"pyramid"``: the paper's 4 axes (eq. 3), elevation α and azimuth half-spacing β
  (β may be fixed);
* ``"free"``: N axes, each with its own azimuth and elevation (2N parameters).

Criteria (all dimensionless: noise in units of the per-sensor σ, MDB in units of σ):

* ``"isotropy"``: J = trace((HᵀH)⁻¹) + A, A = Σ(λᵢ/λ̄ − 1)² over the eigenvalues of HᵀH
  (0 when HᵀH ∝ I). For unit axes trace(HᵀH) = N, so trace((HᵀH)⁻¹) ≥ 9/N with equality
  iff HᵀH = (N/3)·I: both terms are minimised by an isotropic design.
* ``"horizontal"``: J = w_x·P_xx + w_y·P_yy + w_z·P_zz, P = (HᵀH)⁻¹, weights > 0
  (default (1, 1, 0.25): horizontal errors count 4× vertical ones, since the vertical
  channel is baro-aided). Free optimum J* = (Σ√wᵢ)²/N; on a cone the optimum is
  tan⁴α = w_z / (2(w_x + w_y)).
* ``"detectability"``: J = max_k MDB_k (σ = 1) of the χ² parity test (N ≥ 4). Since
  Σ_k |V[:, k]|² = N − 3, J ≥ sqrt(λ0)/sqrt(1 − 3/N), reached when every sensor has the
  same leverage 3/N (every isotropic design does).
* ``"failsafe"``: J = max_k GDOP of the block left after sensor k failed (N ≥ 4).

The max-type criteria are flat in some directions (every equally spaced cone has the same
MDB for any α), so the optimiser adds a tie-break ε·trace((HᵀH)⁻¹), ε = 1e-4, and reports
the exact J without it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from redins.geometry import axes as geo
from redins.geometry.spec import GEOMETRIES, GeometryKind, geometry_kind
from redins.core.errors import ConfigError
from redins.core import lazy

sciopt = lazy.module("scipy.optimize")

CRITERIA: tuple[str, ...] = ("isotropy", "horizontal", "detectability", "failsafe")


def families() -> tuple[str, ...]:
    """The design families: every registered geometry kind with a
    :class:`~redins.geometry.spec.DesignFamily` (cone, pyramid, …), then ``"free"``.

    Returns
    -------
    tuple of str
        The family names.
    """
    return tuple(sorted(k.name for k in GEOMETRIES.values() if k.design is not None)) + ("free",)


FAMILIES: tuple[str, ...] = families()
"""the built-in families (:func:`families` holds any registered since)"""
DEFAULT_WEIGHTS = (1.0, 1.0, 0.25)

_TIE = 1e-4
_BAD = 1e6  # objective value of a rank-deficient design
_ANG_LO, _ANG_HI = math.radians(0.5), math.radians(89.5)


@dataclass(frozen=True)
class DesignResult:
    """Optimal design. ``params``: ``alpha_deg`` (cone, pyramid), ``beta_deg`` (pyramid),
    ``azimuth_deg``/``elevation_deg`` lists (free). ``H``: the axes (N, 3), instrument frame.
    ``value``: the criterion J at the optimum. ``figures``: ``geometry.figures(H)``.

    Attributes
    ----------
    family, criterion : str
        The design family and the criterion optimised.
    n : int
        Number of sensors.
    params : dict
        The optimal parameters, deg.
    H : ndarray, shape (N, 3)
        The axes, instrument frame.
    value : float
        The criterion at the optimum.
    figures : dict
        ``geometry.figures(H)``.
    """

    family: str
    criterion: str
    n: int
    params: dict[str, Any]
    H: np.ndarray
    value: float
    figures: dict[str, Any] = field(repr=False)


def _check_weights(weights: Any) -> np.ndarray:
    try:
        w = np.asarray(weights, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"weights {weights!r}: expected three positive numbers (x, y, z)") from None
    if w.shape != (3,) or not np.all(np.isfinite(w)) or np.any(w <= 0):
        raise ConfigError(f"weights {weights!r}: expected three positive numbers (x, y, z)")
    return w


def _P(H: np.ndarray) -> np.ndarray | None:
    M = H.T @ H
    lam = np.linalg.eigvalsh(M)
    if lam[0] <= 1e-10 * max(lam[-1], 1e-300):
        return None
    return np.linalg.inv(M)


def _terms(H: np.ndarray, criterion: str, w: np.ndarray, lam0: float) -> tuple[float, float]:
    """(J, tie-break) for one design; J = _BAD when H is rank deficient."""
    P = _P(H)
    if P is None:
        return _BAD, _BAD
    tr = float(np.trace(P))
    if criterion == "isotropy":
        lam = np.linalg.eigvalsh(H.T @ H)
        return tr + float(np.sum((lam / lam.mean() - 1.0) ** 2)), 0.0
    if criterion == "horizontal":
        return float(w @ np.diag(P)), 0.0
    if criterion == "detectability":
        # |V[:, k]|² = 1 − leverage_k (the diagonal of I − H P Hᵀ)
        vn2 = 1.0 - np.einsum("ij,jk,ik->i", H, P, H)
        if np.min(vn2) <= 1e-12:
            return _BAD, tr
        return float(math.sqrt(lam0) / math.sqrt(np.min(vn2))), tr
    if criterion == "failsafe":
        worst = 0.0
        for k in range(H.shape[0]):
            Pk = _P(np.delete(H, k, axis=0))
            if Pk is None:
                return _BAD, tr
            worst = max(worst, float(np.trace(Pk)))
        return math.sqrt(worst), tr
    raise ConfigError(f"criterion '{criterion}': expected one of {', '.join(CRITERIA)}")


def criterion_value(H: Any, criterion: str = "isotropy", weights: Any = DEFAULT_WEIGHTS,
                    pfa: float = 1e-3, pmd: float = 1e-3) -> float:
    """The criterion J (see the module docstring) of the axes ``H`` (N, 3); inf if rank < 3.

    Parameters
    ----------
    H : array_like, shape (N, 3)
        Sensor axes, instrument frame.
    criterion : str, optional
        ``"isotropy"``, ``"horizontal"``, ``"detectability"``, … (module docstring).
    weights : array_like, shape (3,), optional
        Axis weights (x, y, z) of ``"horizontal"``.
    pfa, pmd : float, optional
        Test probabilities of ``"detectability"``.

    Returns
    -------
    float
        J (inf if rank < 3).
    """
    H = np.asarray(H, dtype=float)
    lam0 = _lam0(criterion, H.shape[0], pfa, pmd)
    J, _ = _terms(H, criterion, _check_weights(weights), lam0)
    return math.inf if J >= _BAD else J


def _lam0(criterion: str, n: int, pfa: float, pmd: float) -> float:
    if criterion not in CRITERIA:
        raise ConfigError(f"criterion '{criterion}': expected one of {', '.join(CRITERIA)}")
    if criterion in ("detectability", "failsafe") and n < 4:
        raise ConfigError(f"criterion '{criterion}': needs n >= 4 sensors (a fault needs redundancy), got n = {n}")
    for name, p in (("pfa", pfa), ("pmd", pmd)):
        if not (0.0 < p < 1.0):
            raise ConfigError(f"{name} = {p}: must be strictly between 0 and 1")
    if criterion != "detectability":
        return 0.0
    return geo.noncentrality(n - 3, float(pfa), float(pmd))


def _free_axes(x: np.ndarray, n: int) -> np.ndarray:
    az, el = x[:n], x[n:]
    ce = np.cos(el)
    return np.column_stack([ce * np.cos(az), ce * np.sin(az), np.sin(el)])


def _local(obj: Callable[[np.ndarray], float], x0: np.ndarray, bounds: list[tuple[float, float]] | None,
           smooth: bool) -> tuple[np.ndarray, float]:

    if smooth:
        r = sciopt.minimize(obj, x0, method="L-BFGS-B", bounds=bounds,
                     options={"ftol": 1e-15, "gtol": 1e-10, "maxiter": 2000})
    else:
        r = sciopt.minimize(obj, x0, method="Nelder-Mead", bounds=bounds,
                     options={"xatol": 1e-10, "fatol": 1e-14, "maxiter": 4000 * len(x0)})
    return np.asarray(r.x, dtype=float), float(r.fun)


def _epigraph(H_of: Callable[[np.ndarray], np.ndarray], criterion: str, x0: np.ndarray,
              lam0: float) -> np.ndarray:
    """min t + ε·trace(P) s.t. t ≥ f_k(x) for every sensor k: a smooth (SLSQP) form of the
    max-type criteria for the many-parameter free family."""

    n = len(x0) // 2

    def parts(x: np.ndarray) -> tuple[np.ndarray, float]:
        H = H_of(x)
        P = _P(H)
        if P is None:
            return np.full(n, _BAD), _BAD
        tr = float(np.trace(P))
        if criterion == "detectability":
            vn2 = np.maximum(1.0 - np.einsum("ij,jk,ik->i", H, P, H), 1e-12)
            return math.sqrt(lam0) / np.sqrt(vn2), tr
        f = np.empty(n)
        for k in range(n):
            Pk = _P(np.delete(H, k, axis=0))
            f[k] = math.sqrt(np.trace(Pk)) if Pk is not None else _BAD
        return f, tr

    f0, _ = parts(x0)
    y0 = np.append(x0, f0.max())
    cons = {"type": "ineq", "fun": lambda y: y[-1] - parts(y[:-1])[0]}
    r = sciopt.minimize(lambda y: y[-1] + _TIE * parts(y[:-1])[1], y0, method="SLSQP",
                 constraints=[cons], options={"ftol": 1e-12, "maxiter": 500})
    return np.asarray(r.x[:-1], dtype=float)


def optimize(family: str = "cone", n: int | None = None, criterion: str = "isotropy",
             weights: Any = DEFAULT_WEIGHTS, pfa: float = 1e-3, pmd: float = 1e-3,
             beta_deg: float | None = None, starts: int = 8, seed: int = 0) -> DesignResult:
    """Optimal axes of ``family`` (``"cone"``, ``"pyramid"``, ``"free"``) with ``n`` sensors
    (default 4; the pyramid has exactly 4) under ``criterion``. ``weights`` (x, y, z) are used
    by ``"horizontal"``, ``pfa``/``pmd`` by ``"detectability"``. ``beta_deg`` fixes the
    pyramid's β (degrees) instead of optimising it. ``starts`` random starts (seeded by
    ``seed``) for the free family; cone and pyramid are searched on a grid then polished.

    Parameters
    ----------
    family : str, optional
        ``"cone"``, ``"pyramid"`` or ``"free"``.
    n : int, optional
        Number of sensors (default 4).
    criterion : str, optional
        The criterion (see :func:`criterion_value`).
    weights : array_like, shape (3,), optional
        Axis weights of ``"horizontal"``.
    pfa, pmd : float, optional
        Test probabilities of ``"detectability"``.
    beta_deg : float, optional
        Fixed pyramid β, deg.
    starts : int, optional
        Random starts of the free family.
    seed : int, optional
        Their seed.

    Returns
    -------
    DesignResult
        The optimal design.
    """
    family = str(family).lower()
    criterion = str(criterion).lower()
    if family not in families():
        raise ConfigError(f"family '{family}': expected one of {', '.join(families())}")
    kind = geometry_kind(family) if family != "free" else None
    if n is None:
        n = 4
    if isinstance(n, bool) or int(n) != n or n < 3:
        raise ConfigError(f"n = {n!r}: must be an integer >= 3")
    n = int(n)
    fixed_n = kind.design.n_fixed if kind is not None else None
    if fixed_n is not None and n != fixed_n:
        raise ConfigError(f"n = {n}: the {family} family has exactly {fixed_n} axes (use family 'cone' or 'free')")
    if starts < 1:
        raise ConfigError(f"starts = {starts}: must be >= 1")
    w = _check_weights(weights)
    lam0 = _lam0(criterion, n, pfa, pmd)
    smooth = criterion in ("isotropy", "horizontal")

    def J_of(H: np.ndarray) -> float:
        J, tie = _terms(H, criterion, w, lam0)
        return J + _TIE * tie

    if kind is not None:
        H, params = _optimize_angles(kind, n, J_of, smooth, beta_deg)
    else:
        H, params = _optimize_free(n, criterion, J_of, smooth, lam0, starts, seed)
    value = criterion_value(H, criterion, w, pfa, pmd)
    return DesignResult(family=family, criterion=criterion, n=n, params=params, H=H, value=value,
                        figures=geo.figures(H, 1.0, pfa, pmd))


def _optimize_angles(kind: GeometryKind, n: int, J_of, smooth: bool, beta_deg: float | None):
    """The optimum of a registered family over its angles (rad inside, degrees out): a grid
    (179 points for one free angle, 45 × 45 for two) then a local polish. ``beta_deg``
    fixes the angle ``beta_deg`` where the family has one. Returns (H, params)."""
    fam = kind.design
    fixed: dict[int, float] = {}
    if beta_deg is not None and "beta_deg" in fam.angles:
        if not (0.0 < beta_deg < 90.0):
            raise ConfigError(f"beta_deg = {beta_deg}: must be strictly between 0 and 90 degrees")
        fixed[fam.angles.index("beta_deg")] = math.radians(beta_deg)
    free = [i for i in range(len(fam.angles)) if i not in fixed]

    def full(x) -> tuple[float, ...]:
        v = dict(fixed)
        v.update({i: float(x[j]) for j, i in enumerate(free)})
        return tuple(v[i] for i in range(len(fam.angles)))

    obj = lambda x: J_of(fam.axes_rad(n, full(x)))  # noqa: E731
    if len(free) == 1:
        grid = np.linspace(_ANG_LO, _ANG_HI, 179)
        x0 = np.array([grid[int(np.argmin([obj([a]) for a in grid]))]])
    elif len(free) == 2:
        g = np.linspace(_ANG_LO, _ANG_HI, 45)
        vals = np.array([[obj([a, bb]) for bb in g] for a in g])
        i, j = np.unravel_index(int(np.argmin(vals)), vals.shape)
        x0 = np.array([g[i], g[j]])
    else:
        raise ConfigError(f"family '{kind.name}': {len(free)} free angles; the grid search takes 1 or 2")
    x, _ = _local(obj, x0, [(_ANG_LO, _ANG_HI)] * len(free), smooth)
    ang = full(x)
    params: dict[str, Any] = {nm: (float(beta_deg) if i in fixed else math.degrees(ang[i]))
                              for i, nm in enumerate(fam.angles)}
    return fam.axes_rad(n, ang), params


def _optimize_free(n: int, criterion: str, J_of, smooth: bool, lam0: float, starts: int, seed: int):
    """The ``free`` family: N axes, each its own azimuth and elevation, from ``starts``
    random starts. Returns (H, params)."""
    rng = np.random.default_rng(seed)
    H_of = lambda x: _free_axes(x, n)  # noqa: E731
    obj = lambda x: J_of(H_of(x))  # noqa: E731
    best_x, best = None, math.inf
    for _ in range(starts):
        # uniform directions on the sphere: azimuth uniform, sin(elevation) uniform
        x0 = np.concatenate([rng.uniform(0, 2 * np.pi, n), np.arcsin(rng.uniform(-1, 1, n))])
        if smooth:
            x, _ = _local(obj, x0, None, True)
        else:
            x = _epigraph(H_of, criterion, x0, lam0)
        val = obj(x)
        if val < best:
            best_x, best = x, val
    H = H_of(best_x)
    H = H * np.where(H[:, 2] < 0, -1.0, 1.0)[:, None]  # an axis and its opposite are equivalent
    az, el = geo.azimuth_elevation(H)
    return H, {"azimuth_deg": np.degrees(az).tolist(), "elevation_deg": np.degrees(el).tolist()}
