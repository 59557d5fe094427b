"""Sensor geometry as data: the sensitivity axes of N single-axis sensors, and what they
buy in accuracy and fault detection.

Frame: every axis matrix ``H`` (shape (N, 3), unit rows) is expressed in the instrument
frame OXYZ of the paper (origin at the centre of the pyramid base, Z along the pyramid
axis towards the apex). A sensor k measures ``z_k = H[k] · x + ε_k`` where ``x`` is the
angular rate (rad/s) or specific force (m/s²) in the instrument frame. The mounting
rotation ``C`` maps instrument to body FRD: ``v_body = C @ v_instrument``.

Two layers:

* the spec layer (``parse_spec``, ``axes``, ``mounting_matrix``, ``from_sidecar``) reads
  configuration, so its angles are in **degrees** (the sidecar keys ``alpha_deg``, ...);
* the math layer (``pyramid_axes``, ``cone_axes``, ``ls_pinv``, ``parity_matrix``, ``mdb``,
  ``figures``, ...) works in radians and in the units of the measurements.

Estimation (paper eq. 4-7): ``x̂ = (HᵀH)⁻¹Hᵀz``; with independent noise of variance
``var_k`` the weighted (BLUE) estimate is ``x̂ = (HᵀWH)⁻¹HᵀWz``, ``W = diag(1/var)``.
Fault detection uses the parity vector ``p = V z`` with ``V H = 0``, ``V Vᵀ = I``: it is
independent of ``x`` and, under no fault, ``pᵀp/σ² ~ χ²(N−3)``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict

from redins.core.config import validate
from redins.core.errors import ConfigError
from redins.geometry.spec import (  # noqa: F401  (the builders and constants, re-exported)
    CONE_N,
    ISOTROPIC_ALPHA_DEG,
    PARAMS,
    PYRAMID_ALPHA_DEG,
    PYRAMID_BETA_DEG,
    _RANK_TOL,
    _angle,
    _check_rank,
    _matrix_axes,
    cone_axes,
    dodecahedron_axes,
    geometry_kind,
    geometry_names,
    pyramid_axes,
)
from redins.core.chi2 import chi2, ncx2
from redins.core.memo import disk_memo
from redins.core import lazy

optimize = lazy.module("scipy.optimize")

GEOMETRY_NAMES: tuple[str, ...] = geometry_names()
"""the built-in geometry names (the registry, :func:`redins.geometry.spec.geometry_names`,
holds any registered since)"""

_ALIASES = {"alpha": "alpha_deg", "alpha_deg": "alpha_deg", "beta": "beta_deg",
            "beta_deg": "beta_deg", "n": "n", "axes": "axes"}

_PARITY_ZERO = 1e-9  # a parity column shorter than this means "sensor not testable"


# --------------------------------------------------------------------------- spec layer

def _norm_key(key: str, spec: str) -> str:
    k = key.strip().lower()
    if k not in _ALIASES:
        raise ConfigError(
            f"geometry '{spec}': unknown parameter '{key}' "
            f"(known: alpha/alpha_deg, beta/beta_deg, n, axes)"
        )
    return _ALIASES[k]


def _parse_number(text: str, key: str, spec: str) -> float | int:
    try:
        if key == "n":
            return int(text)
        return float(text)
    except ValueError:
        kind = "an integer" if key == "n" else "a number"
        raise ConfigError(f"geometry '{spec}': parameter '{key}' = '{text}' is not {kind}") from None


def parse_spec(spec: str) -> tuple[str, dict[str, Any]]:
    """Split a geometry spec string into its name and parameters.

    Grammar: ``name[:token[:token...]]``; a token is either a bare integer (the number
    of axes, cone only) or comma-separated ``key=value`` pairs. Keys ``alpha``/``beta``
    are accepted as aliases of ``alpha_deg``/``beta_deg`` (degrees). Examples:
    ``"pyramid:alpha=35.26,beta=45"`` → ``("pyramid", {"alpha_deg": 35.26, "beta_deg": 45.0})``,
    ``"cone:5:alpha=30"`` → ``("cone", {"n": 5, "alpha_deg": 30.0})``.

    Parameters
    ----------
    spec : str
        Geometry spec, e.g. ``"cone:5:alpha=30"``.

    Returns
    -------
    name : str
        The geometry name.
    params : dict
        Its parameters (angles in degrees, ``n`` an int).
    """
    if not isinstance(spec, str) or not spec.strip():
        raise ConfigError(f"geometry spec {spec!r}: empty; expected one of {', '.join(geometry_names())}")
    parts = [p.strip() for p in spec.strip().split(":")]
    name = parts[0].lower()
    geometry_kind(parts[0], spec)  # an unknown name: ConfigError naming the known ones
    params: dict[str, Any] = {}

    def put(key: str, value: Any) -> None:
        if key in params:
            raise ConfigError(f"geometry '{spec}': parameter '{key}' given twice")
        params[key] = value

    for token in parts[1:]:
        if not token:
            raise ConfigError(f"geometry '{spec}': empty ':' field")
        if "=" not in token:
            put("n", _parse_number(token, "n", spec))
            continue
        for pair in token.split(","):
            if "=" not in pair:
                raise ConfigError(f"geometry '{spec}': expected key=value, got '{pair}'")
            k, v = pair.split("=", 1)
            key = _norm_key(k, spec)
            if key == "axes":
                raise ConfigError(f"geometry '{spec}': 'axes' cannot be given inside the spec string")
            put(key, _parse_number(v.strip(), key, spec))
    for key in params:
        if key not in PARAMS[name]:
            raise ConfigError(f"geometry '{spec}': parameter '{key}' does not apply to '{name}'")
    return name, params


def axes(spec: str, **params: Any) -> np.ndarray:
    """Unit sensitivity axes of a named geometry, rows in the instrument frame, shape (N, 3).

    ``spec``: ``"orthogonal"`` (identity), ``"pyramid"`` (paper eq. 1-3; ``alpha_deg`` =
    28.7, ``beta_deg`` = 45 by default), ``"cone"``/``"cone:N"`` (N equally spaced azimuths
    from 0 at elevation ``alpha_deg``; N = 4 and the isotropic α = atan(1/√2) = 35.264° by
    default), ``"dodecahedron"`` (6 axes, HᵀH = 2I) or ``"matrix"`` with
    ``axes=[[x, y, z], ...]`` (rows normalised; zero rows, N < 3 and rank < 3 refused).
    Parameters may be inside the spec (see ``parse_spec``) or keyword arguments
    (``alpha_deg``/``alpha``, ``beta_deg``/``beta``, ``n``, ``axes``); angles in degrees.
    A parameter given both ways with different values is refused.

    Parameters
    ----------
    spec : str
        Geometry name or spec (see :func:`parse_spec`).
    **params
        ``alpha_deg``, ``beta_deg`` (deg), ``n``, ``axes`` (rows).

    Returns
    -------
    ndarray, shape (N, 3)
        Unit axes, instrument frame.
    """
    name, inline = parse_spec(spec)
    merged = dict(inline)
    for k, v in params.items():
        key = _norm_key(k, spec)
        if key not in PARAMS[name]:
            raise ConfigError(f"geometry '{spec}': parameter '{key}' does not apply to '{name}'")
        if key in merged and key != "axes" and merged[key] != v:
            raise ConfigError(
                f"geometry '{spec}': parameter '{key}' given as {merged[key]} in the spec and as {v}"
            )
        merged[key] = v
    return geometry_kind(name).build(merged, f"geometry '{spec}'")


_UPRIGHT = np.diag([1.0, -1.0, -1.0])


def mounting_matrix(spec: Any) -> np.ndarray:
    """Rotation C (3×3) from instrument to body FRD, ``v_body = C @ v_instrument``.

    ``"upright"``: block on the airframe floor, instrument X = body x (forward),
    Y = −body y (left), Z = −body z (up): C = diag(1, −1, −1). ``"identity"``: C = I.
    A 3×3 nested list must be a proper rotation (CᵀC = I and det C = +1 within 1e-6);
    it is returned projected onto the nearest rotation so that downstream algebra is exact.

    Parameters
    ----------
    spec : str or array_like, shape (3, 3)
        ``"upright"``, ``"identity"`` or a rotation matrix.

    Returns
    -------
    ndarray, shape (3, 3)
        C, instrument → body FRD (a proper rotation).
    """
    if isinstance(spec, str):
        key = spec.strip().lower()
        if key == "upright":
            return _UPRIGHT.copy()
        if key == "identity":
            return np.eye(3)
        raise ConfigError(f"mounting '{spec}': expected 'upright', 'identity' or a 3×3 rotation matrix")
    try:
        C = np.array(spec, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError("mounting: expected 'upright', 'identity' or a 3×3 matrix of numbers") from None
    if C.shape != (3, 3) or not np.all(np.isfinite(C)):
        raise ConfigError(f"mounting: a matrix must be 3×3 and finite, got shape {C.shape}")
    orth = float(np.max(np.abs(C.T @ C - np.eye(3))))
    det = float(np.linalg.det(C))
    if orth > 1e-6 or abs(det - 1.0) > 1e-6:
        raise ConfigError(
            f"mounting: not a proper rotation (max |CᵀC − I| = {orth:.3g}, det = {det:.6g}; need "
            f"orthonormal with det +1 within 1e-6)"
        )
    U, _, Vt = np.linalg.svd(C)
    return U @ Vt


def to_body(H: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Axes expressed in the body frame: ``z = H x_instr = (H Cᵀ) x_body``.

    Parameters
    ----------
    H : array_like, shape (N, 3)
        Sensor axes, rows in the instrument frame.
    C : ndarray, shape (3, 3)
        Rotation instrument → body FRD.

    Returns
    -------
    ndarray, shape (N, 3)
        H Cᵀ, the axes in the body frame.
    """
    return np.asarray(H) @ np.asarray(C).T


class _GeometrySection(BaseModel):
    """The ``[geometry]`` sidecar section (CONVENTIONS.md)."""

    model_config = ConfigDict(extra="forbid")

    gyro: str | None = None
    accel: str | None = None
    alpha_deg: float | None = None
    beta_deg: float | None = None
    n: int | None = None
    gyro_axes: list[list[float]] | None = None
    accel_axes: list[list[float]] | None = None
    mounting: str | list[list[float]] = "upright"


def from_sidecar(section: dict[str, Any], source: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gyro axes, accelerometer axes (instrument frame, unit rows) and mounting C from a
    ``[geometry]`` table (CONVENTIONS.md).

    Keys: ``gyro``/``accel`` (a geometry spec, see ``axes``), ``alpha_deg``, ``beta_deg``,
    ``n`` (shared by whichever of the two geometries uses them; a parameter written inside a
    spec string, e.g. ``gyro = "pyramid:alpha=30"``, wins over the shared key),
    ``gyro_axes``/``accel_axes`` (rows, with ``"matrix"``; giving them alone implies
    ``"matrix"``), ``mounting`` (default ``"upright"``). If only one of the two channels is
    described, the other uses the same axes (the paper's alignment α_A = α_Q, β_A = β_Q).
    A shared key that neither geometry takes is ignored, so that a command-line override
    such as ``gyro = "orthogonal"`` works over a sidecar written for a pyramid.
    Errors name ``source`` and the key.

    Parameters
    ----------
    section : dict
        The ``[geometry]`` table.
    source : str
        Where it came from (named in errors).

    Returns
    -------
    h_gyro, h_accel : ndarray, shape (N, 3)
        Unit axes, instrument frame.
    C : ndarray, shape (3, 3)
        Mounting rotation instrument → body FRD.
    """
    if not isinstance(section, dict):
        raise ConfigError(f"{source}: [geometry] must be a table")
    sec = validate(_GeometrySection, section, f"{source}: [geometry]")

    given = {
        "gyro": (sec.gyro, sec.gyro_axes),
        "accel": (sec.accel, sec.accel_axes),
    }
    for ch, (spec, rows) in given.items():
        if rows is not None and spec is not None and _spec_name(spec, source, ch) != "matrix":
            raise ConfigError(
                f"{source}: key '{ch}_axes': given but {ch} = '{spec}' (set {ch} = \"matrix\" to use it)"
            )
    if given["gyro"] == (None, None) and given["accel"] == (None, None):
        raise ConfigError(
            f"{source}: key 'gyro': missing; give gyro = \"orthogonal\" | \"pyramid\" | \"cone\" | "
            f"\"dodecahedron\" | \"matrix\" (with gyro_axes)"
        )
    if given["accel"] == (None, None):
        given["accel"] = given["gyro"]
        acc_src = "gyro"
    else:
        acc_src = "accel"
    gyr_src = "gyro"
    if given["gyro"] == (None, None):
        given["gyro"] = given["accel"]
        gyr_src = "accel"

    shared = {"alpha_deg": sec.alpha_deg, "beta_deg": sec.beta_deg, "n": sec.n}
    out = []
    for ch, src in (("gyro", gyr_src), ("accel", acc_src)):
        spec, rows = given[ch]
        if spec is None:
            spec = "matrix"
        name = _spec_name(spec, source, src)
        if name == "matrix":
            if rows is None:
                raise ConfigError(f"{source}: key '{src}_axes': missing ({src} = \"matrix\" needs the rows)")
            out.append(_matrix_axes(rows, f"{source}: key '{src}_axes'"))
            continue
        _, inline = parse_spec(spec)
        extra = {k: v for k, v in shared.items()
                 if v is not None and k in PARAMS[name] and k not in inline}
        for k, v in extra.items():  # check shared keys on their own so the error names them
            try:
                axes(name, **{k: v})
            except ConfigError as exc:
                raise ConfigError(f"{source}: key '{k}': {exc}") from None
        try:
            out.append(axes(spec, **extra))
        except ConfigError as exc:
            raise ConfigError(f"{source}: key '{src}': {exc}") from None
    try:
        C = mounting_matrix(sec.mounting)
    except ConfigError as exc:
        raise ConfigError(f"{source}: key 'mounting': {exc}") from None
    return out[0], out[1], C


def _spec_name(spec: str, source: str, key: str) -> str:
    """The geometry name of ``spec``; a bad spec raises ConfigError naming source and key."""
    try:
        return parse_spec(spec)[0]
    except ConfigError as exc:
        raise ConfigError(f"{source}: key '{key}': {exc}") from None


# --------------------------------------------------------------------------- math layer

def _as_H(H: Any) -> np.ndarray:
    H = np.asarray(H, dtype=float)
    if H.ndim != 2 or H.shape[1] != 3:
        raise ValueError(f"H must have shape (N, 3), got {H.shape}")
    return H


def rank(H: Any) -> int:
    """Numerical rank of H (relative singular-value tolerance 1e-9).

    Parameters
    ----------
    H : array_like, shape (N, 3)
        Sensor axes, rows in the instrument frame.

    Returns
    -------
    int
        The numerical rank.
    """
    H = _as_H(H)
    if H.shape[0] == 0:
        return 0
    s = np.linalg.svd(H, compute_uv=False)
    return int(np.sum(s > _RANK_TOL * s[0])) if s[0] > 0 else 0


def _require_rank3(H: np.ndarray) -> None:
    if rank(H) < 3:
        raise ValueError("H has rank < 3: the 3-vector is not observable from these axes")


def ls_pinv(H: Any) -> np.ndarray:
    """Least-squares estimator matrix (HᵀH)⁻¹Hᵀ, shape (3, N): ``x̂ = ls_pinv(H) @ z``.

    Parameters
    ----------
    H : array_like, shape (N, 3)
        Sensor axes, rows in the instrument frame.

    Returns
    -------
    ndarray, shape (3, N)
        (HᵀH)⁻¹Hᵀ.
    """
    H = _as_H(H)
    _require_rank3(H)
    return np.linalg.pinv(H)  # equals (HᵀH)⁻¹Hᵀ for full column rank, via the stabler SVD


def wls_pinv(H: Any, var: Any) -> np.ndarray:
    """Weighted LS (BLUE for independent noise) matrix (HᵀWH)⁻¹HᵀW, W = diag(1/var),
    shape (3, N). ``var``: per-sensor noise variances (measurement unit squared), > 0.

    Parameters
    ----------
    H : array_like, shape (N, 3)
        Sensor axes, rows in the instrument frame.
    var : array_like, shape (N,)
        Noise variances, measurement unit squared (> 0).

    Returns
    -------
    ndarray, shape (3, N)
        (HᵀWH)⁻¹HᵀW.
    """
    H = _as_H(H)
    var = np.asarray(var, dtype=float)
    if var.shape != (H.shape[0],) or not np.all(np.isfinite(var)) or np.any(var <= 0):
        raise ValueError(f"var must be {H.shape[0]} positive finite variances")
    _require_rank3(H)
    s = 1.0 / np.sqrt(var)
    # whiten, solve by SVD, un-whiten: pinv(S H) S = (HᵀWH)⁻¹HᵀW
    return np.linalg.pinv(H * s[:, None]) * s[None, :]


def wls_covariance(H: Any, var: Any) -> np.ndarray:
    """Covariance (HᵀWH)⁻¹ of the WLS estimate, W = diag(1/var), 3×3.

    Parameters
    ----------
    H : array_like, shape (N, 3)
        Sensor axes, rows in the instrument frame.
    var : array_like, shape (N,)
        Noise variances, measurement unit squared.

    Returns
    -------
    ndarray, shape (3, 3)
        (HᵀWH)⁻¹, measurement unit squared, instrument frame.
    """
    A = wls_pinv(H, var)
    return (A * np.asarray(var, dtype=float)[None, :]) @ A.T


def parity_matrix(H: Any) -> np.ndarray:
    """Parity matrix V, shape (N−3, N): orthonormal rows spanning the left null space of H,
    so V H = 0 and V Vᵀ = I (from the SVD of H). Its rows are defined up to an orthogonal
    transformation (for N = 4: up to sign); the column norms |V[:, k]| are unique. For N = 3
    the result has shape (0, 3).

    Parameters
    ----------
    H : array_like, shape (N, 3)
        Sensor axes, rows in the instrument frame.

    Returns
    -------
    ndarray, shape (N − 3, N)
        V with V H = 0, V Vᵀ = I.
    """
    H = _as_H(H)
    _require_rank3(H)
    U, _, _ = np.linalg.svd(H, full_matrices=True)
    return U[:, 3:].T.copy()


def information(H: Any) -> np.ndarray:
    """HᵀH (3×3) — the information matrix per unit noise variance.

    Parameters
    ----------
    H : array_like, shape (N, 3)
        Sensor axes, rows in the instrument frame.

    Returns
    -------
    ndarray, shape (3, 3)
        HᵀH.
    """
    H = _as_H(H)
    return H.T @ H


def noise_factors(H: Any) -> np.ndarray:
    """sqrt(diag((HᵀH)⁻¹)), shape (3,): 1σ error of x̂ along X, Y, Z per unit sensor σ.

    Parameters
    ----------
    H : array_like, shape (N, 3)
        Sensor axes, rows in the instrument frame.

    Returns
    -------
    ndarray, shape (3,)
        1σ per axis X, Y, Z per unit sensor σ.
    """
    H = _as_H(H)
    _require_rank3(H)
    return np.sqrt(np.diag(np.linalg.inv(H.T @ H)))


def gdop(H: Any) -> float:
    """sqrt(trace((HᵀH)⁻¹)): RMS length of the estimation error per unit sensor σ.

    Parameters
    ----------
    H : array_like, shape (N, 3)
        Sensor axes, rows in the instrument frame.

    Returns
    -------
    float
        √trace((HᵀH)⁻¹).
    """
    H = _as_H(H)
    _require_rank3(H)
    return float(math.sqrt(np.trace(np.linalg.inv(H.T @ H))))


def chi2_threshold(dof: int, pfa: float) -> float:
    """Detection threshold T of the χ² test: P(χ²(dof) > T) = pfa.

    Parameters
    ----------
    dof : int
        Degrees of freedom.
    pfa : float
        False-alarm probability.

    Returns
    -------
    float
        T.
    """

    _check_prob(pfa, "pfa")
    if dof < 1:
        raise ValueError("dof must be >= 1")
    return float(chi2.isf(pfa, dof))


def _check_prob(p: float, name: str) -> None:
    if not (0.0 < p < 1.0):
        raise ValueError(f"{name} = {p} must be strictly between 0 and 1")


@disk_memo("scipy")  # kept between runs: no scipy.optimize at the start of every nav run
def noncentrality(dof: int, pfa: float, pmd: float) -> float:
    """λ0 with P(ncχ²(dof, λ0) > T) = 1 − pmd at the threshold T = chi2_threshold(dof, pfa):
    the smallest noncentrality detected with probability 1 − pmd.

    Parameters
    ----------
    dof : int
        Degrees of freedom.
    pfa, pmd : float
        False-alarm and missed-detection probabilities.

    Returns
    -------
    float
        λ0.
    """

    _check_prob(pmd, "pmd")
    T = chi2_threshold(dof, pfa)
    target = 1.0 - pmd
    if target <= pfa:  # even no bias crosses the threshold that often
        return 0.0

    def f(lam: float) -> float:
        return float(ncx2.sf(T, dof, lam)) - target

    hi = 1.0
    while f(hi) < 0.0:
        hi *= 2.0
    return float(optimize.brentq(f, 1e-12, hi, xtol=1e-12, rtol=1e-12))


def parity_norms(H: Any) -> np.ndarray:
    """|V[:, k]| per sensor, shape (N,). Equal to sqrt(1 − h_kᵀ(HᵀH)⁻¹h_k); zeros for N = 3.

    Parameters
    ----------
    H : array_like, shape (N, 3)
        Sensor axes, rows in the instrument frame.

    Returns
    -------
    ndarray, shape (N,)
        |V[:, k]|.
    """
    return np.linalg.norm(parity_matrix(H), axis=0)


def mdb(H: Any, sigma: float = 1.0, pfa: float = 1e-3, pmd: float = 1e-3) -> np.ndarray:
    """Minimum detectable bias per sensor, shape (N,), in the unit of ``sigma``.

    Test: p = V z, statistic pᵀp/σ² ~ χ²(N−3) without fault, threshold at false-alarm
    probability ``pfa``. A bias b on sensor k makes it noncentral with λ = |V[:, k]|² b²/σ²;
    MDB_k = σ·sqrt(λ0)/|V[:, k]| is the bias detected with probability 1 − ``pmd``.
    inf where |V[:, k]| ≈ 0 (a fault there is invisible) and for N = 3.

    Parameters
    ----------
    H : array_like, shape (N, 3)
        Sensor axes, rows in the instrument frame.
    sigma : float, optional
        Sensor noise 1σ (the unit of the results' biases).
    pfa, pmd : float, optional
        False-alarm and missed-detection probabilities of the χ² parity test.

    Returns
    -------
    ndarray, shape (N,)
        Minimum detectable bias per sensor, unit of ``sigma`` (inf: undetectable).
    """
    H = _as_H(H)
    N = H.shape[0]
    if N <= 3:
        _require_rank3(H)
        return np.full(N, np.inf)
    lam0 = noncentrality(N - 3, float(pfa), float(pmd))
    vn = parity_norms(H)
    out = np.full(N, np.inf)
    ok = vn > _PARITY_ZERO
    out[ok] = sigma * math.sqrt(lam0) / vn[ok]
    return out


def _isolable(V: np.ndarray) -> bool:
    """Single faults are isolable when every parity column is nonzero and no two are
    parallel (a bias on sensor i then moves p along a direction no other sensor shares)."""
    if V.shape[0] < 2:
        return False
    norms = np.linalg.norm(V, axis=0)
    if np.any(norms <= _PARITY_ZERO):
        return False
    U = V / norms
    G = np.abs(U.T @ U)
    np.fill_diagonal(G, 0.0)
    return bool(np.max(G) < 1.0 - 1e-9)


def figures(H: Any, sigma: float = 1.0, pfa: float = 1e-3, pmd: float = 1e-3) -> dict[str, Any]:
    """Figures of merit of one set of axes.

    Keys: ``n``; ``observable`` (rank 3); ``noise`` (3,) and ``noise_x/y/z`` (noise factors,
    per unit σ); ``gdop``; ``trace`` = trace((HᵀH)⁻¹) = gdop²; ``cond`` = condition number
    of HᵀH (1 = isotropic); ``parity_norms`` (N,), ``min_parity_norm``; ``mdb`` (N,) and
    ``max_mdb`` (unit of ``sigma``); ``detectable`` (N ≥ 4 and every |V[:, k]| > 0);
    ``isolable`` (N ≥ 5 and no two parity columns parallel). A rank-deficient H gives
    ``observable=False`` and inf for the accuracy figures.

    Parameters
    ----------
    H : array_like, shape (N, 3)
        Sensor axes, rows in the instrument frame.
    sigma : float, optional
        Sensor noise 1σ (the unit of the results' biases).
    pfa, pmd : float, optional
        False-alarm and missed-detection probabilities of the χ² parity test.

    Returns
    -------
    dict
        The figures named above.
    """
    H = _as_H(H)
    N = H.shape[0]
    if rank(H) < 3:
        inf3 = np.full(3, np.inf)
        return {"n": N, "observable": False, "noise": inf3, "noise_x": np.inf, "noise_y": np.inf,
                "noise_z": np.inf, "gdop": np.inf, "trace": np.inf, "cond": np.inf,
                "parity_norms": np.zeros(N), "min_parity_norm": 0.0, "mdb": np.full(N, np.inf),
                "max_mdb": np.inf, "detectable": False, "isolable": False}
    P = np.linalg.inv(H.T @ H)
    noise = np.sqrt(np.diag(P))
    V = parity_matrix(H)
    vn = np.linalg.norm(V, axis=0) if N > 3 else np.zeros(N)
    m = mdb(H, sigma, pfa, pmd)
    return {
        "n": N,
        "observable": True,
        "noise": noise,
        "noise_x": float(noise[0]),
        "noise_y": float(noise[1]),
        "noise_z": float(noise[2]),
        "gdop": float(math.sqrt(np.trace(P))),
        "trace": float(np.trace(P)),
        "cond": float(np.linalg.cond(H.T @ H)),
        "parity_norms": vn,
        "min_parity_norm": float(vn.min()) if N else 0.0,
        "mdb": m,
        "max_mdb": float(m.max()),
        "detectable": bool(N >= 4 and np.all(vn > _PARITY_ZERO)),
        "isolable": bool(N >= 5 and _isolable(V)),
    }


def figures_without(H: Any, k: int, sigma: float = 1.0, pfa: float = 1e-3,
                    pmd: float = 1e-3) -> dict[str, Any]:
    """``figures`` of the block after sensor ``k`` (0-based row index) has failed and been
    excluded; adds ``failed`` = k.

    Parameters
    ----------
    H : array_like, shape (N, 3)
        Sensor axes, rows in the instrument frame.
    k : int
        Row index of the failed sensor.
    sigma : float, optional
        Sensor noise 1σ (the unit of the results' biases).
    pfa, pmd : float, optional
        False-alarm and missed-detection probabilities of the χ² parity test.

    Returns
    -------
    dict
        :func:`figures` of the remaining axes, plus ``failed``.
    """
    H = _as_H(H)
    if not 0 <= k < H.shape[0]:
        raise IndexError(f"sensor index {k} out of range 0..{H.shape[0] - 1}")
    f = figures(np.delete(H, k, axis=0), sigma, pfa, pmd)
    f["failed"] = k
    return f


def failure_table(H: Any, sigma: float = 1.0, pfa: float = 1e-3, pmd: float = 1e-3) -> list[dict[str, Any]]:
    """``figures_without(H, k)`` for every sensor k = 0..N−1.

    Parameters
    ----------
    H : array_like, shape (N, 3)
        Sensor axes, rows in the instrument frame.
    sigma : float, optional
        Sensor noise 1σ (the unit of the results' biases).
    pfa, pmd : float, optional
        False-alarm and missed-detection probabilities of the χ² parity test.

    Returns
    -------
    list of dict
        One :func:`figures_without` row per sensor.
    """
    H = _as_H(H)
    return [figures_without(H, k, sigma, pfa, pmd) for k in range(H.shape[0])]


def azimuth_elevation(H: Any) -> tuple[np.ndarray, np.ndarray]:
    """Azimuth about Z from X (rad, in [0, 2π)) and elevation above the XY plane (rad) of
    each axis.

    Parameters
    ----------
    H : array_like, shape (N, 3)
        Sensor axes, rows in the instrument frame.

    Returns
    -------
    azimuth : ndarray, shape (N,)
        rad in [0, 2π), about Z from X.
    elevation : ndarray, shape (N,)
        rad above the XY plane.
    """
    H = _as_H(H)
    az = np.mod(np.arctan2(H[:, 1], H[:, 0]), 2.0 * np.pi)
    el = np.arctan2(H[:, 2], np.hypot(H[:, 0], H[:, 1]))
    return az, el
