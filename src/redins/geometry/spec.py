"""The geometry kinds as one registry: what every layer needs to know about a named
sensor geometry (orthogonal, pyramid, cone, dodecahedron, matrix, …) in one
:class:`GeometryKind` — its parameters, how its axes are built, its canonical form (the
campaign's configuration key), its label and how its block is drawn — read by
:mod:`redins.geometry.axes` (``parse_spec``, ``axes``), :mod:`redins.geometry.design`,
``redins.evaluation.campaign`` (``canonical_config``, ``config_key``, ``config_label``)
and ``redins.evaluation.report`` (the geometry figure). A new geometry is one
:func:`register_geometry` call; an unknown name is refused (:func:`geometry_kind`), and a
kind without a canonical form is refused as a campaign configuration, never read as
another kind.

Angles of the spec layer are in degrees (``alpha_deg``, ``beta_deg``); the builders
(``pyramid_axes``, ``cone_axes``, ...) work in radians. Axes: unit rows (N, 3) in the
instrument frame OXYZ (``redins.geometry.axes``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from redins.core.errors import ConfigError

__all__ = ["GeometryKind", "DesignFamily", "GEOMETRIES", "PARAMS", "register_geometry", "geometry_kind",
           "geometry_names", "draw_arrows", "pyramid_axes", "cone_axes", "dodecahedron_axes", "PYRAMID_ALPHA_DEG",
           "PYRAMID_BETA_DEG", "ISOTROPIC_ALPHA_DEG", "CONE_N"]

PYRAMID_ALPHA_DEG = 28.7  # the paper's pyramid (section 3)
PYRAMID_BETA_DEG = 45.0  # uniform azimuth distribution
#: elevation that makes any equally spaced cone of N >= 3 axes isotropic: tan²α = 1/2
ISOTROPIC_ALPHA_DEG = math.degrees(math.atan(1.0 / math.sqrt(2.0)))  # 35.2644°
CONE_N = 4

_RANK_TOL = 1e-9  # relative singular-value tolerance for "rank 3"
_ZERO_ROW = 1e-12


@dataclass(frozen=True)
class DesignFamily:
    """How :func:`redins.geometry.design.optimize` searches a kind: its angles (spec-layer
    names, degrees), the axes from those angles in radians (``axes_rad(n, angles)``), and
    the number of axes it is fixed to (None: any N ≥ 3)."""

    angles: tuple[str, ...]
    axes_rad: Callable[[int, tuple[float, ...]], np.ndarray]
    n_fixed: int | None = None


@dataclass(frozen=True)
class GeometryKind:
    """One named geometry.

    Attributes:
        name: the spec name (``"pyramid"`` in ``"pyramid:alpha=30"``).
        params: the parameters it takes (spec-layer names: ``alpha_deg``, ``beta_deg``,
            ``n``, ``axes``).
        build: ``(params, what) → H`` (N, 3) unit rows; ``params`` as given (defaults are
            the builder's), ``what`` names the spec in errors (ConfigError).
        canonical: ``params → spec string`` with every parameter written out (the
            campaign's configuration; its key and file names derive from it), or None:
            not expressible as a string (refused as a campaign configuration).
        label: ``params of the canonical form → short human label``.
        draw: ``(ax, H, params, colors)`` draws the block and its axes on a matplotlib
            3-D axes (the report's geometry figure); None: the axes as arrows only.
        design: the kind as a family of :func:`redins.geometry.design.optimize`, or None.
    """

    name: str
    params: tuple[str, ...]
    build: Callable[[dict[str, Any], str], np.ndarray]
    canonical: Callable[[dict[str, Any]], str] | None
    label: Callable[[dict[str, Any]], str]
    draw: Callable[..., None] | None = None
    design: DesignFamily | None = None


GEOMETRIES: dict[str, GeometryKind] = {}
"""name → kind, in registration order (the built-ins first)"""
PARAMS: dict[str, tuple[str, ...]] = {}
"""name → the parameters it takes (kept with :data:`GEOMETRIES`)"""


def register_geometry(kind: GeometryKind) -> GeometryKind:
    """Register a geometry kind; a name already taken is refused."""
    if not kind.name or kind.name != kind.name.lower() or ":" in kind.name:
        raise ValueError(f"geometry name {kind.name!r}: a non-empty lower-case name without ':'")
    if kind.name in GEOMETRIES:
        raise ValueError(f"geometry {kind.name!r} is already registered")
    GEOMETRIES[kind.name] = kind
    PARAMS[kind.name] = tuple(kind.params)
    return kind


def geometry_names() -> tuple[str, ...]:
    """The registered geometry names, built-ins first."""
    return tuple(GEOMETRIES)


def geometry_kind(name: str, spec: str | None = None) -> GeometryKind:
    """The kind registered as ``name``; ConfigError naming the known ones otherwise."""
    kind = GEOMETRIES.get(str(name).strip().lower())
    if kind is None:
        raise ConfigError(f"geometry '{spec if spec is not None else name}': unknown geometry '{name}'; "
                          f"expected one of {', '.join(GEOMETRIES)}")
    return kind


# --------------------------------------------------------------------------- builders (radians)

def pyramid_axes(alpha: float, beta: float) -> np.ndarray:
    """Paper eq. 1-3: 4 axes at elevation ``alpha`` (rad) above the base plane, azimuths
    β, π−β, π+β, 2π−β (rad) about Z. Rows in the paper's order 1..4. Shape (4, 3)."""
    ca, sa, cb, sb = math.cos(alpha), math.sin(alpha), math.cos(beta), math.sin(beta)
    return np.array([
        [ca * cb, ca * sb, sa],
        [-ca * cb, ca * sb, sa],
        [-ca * cb, -ca * sb, sa],
        [ca * cb, -ca * sb, sa],
    ])


def cone_axes(n: int, alpha: float) -> np.ndarray:
    """``n`` axes at elevation ``alpha`` (rad), azimuths 2πk/n (k = 0..n−1) about Z. Shape (n, 3)."""
    az = 2.0 * np.pi * np.arange(n) / n
    return np.column_stack([math.cos(alpha) * np.cos(az), math.cos(alpha) * np.sin(az),
                            np.full(n, math.sin(alpha))])


def dodecahedron_axes() -> np.ndarray:
    """The 6 axes normal to the faces of a regular dodecahedron (one per pair of opposite
    faces) = the 6 diagonals of the icosahedron: cyclic permutations of (0, ±1, φ)/√(1+φ²),
    φ the golden ratio. Every pair of axes makes the same angle, acos(1/√5) = 63.43°;
    each coordinate plane holds one pair. HᵀH = 2·I."""
    phi = (1.0 + math.sqrt(5.0)) / 2.0
    rows = np.array([
        [0.0, 1.0, phi], [0.0, -1.0, phi],
        [phi, 0.0, 1.0], [phi, 0.0, -1.0],
        [1.0, phi, 0.0], [-1.0, phi, 0.0],
    ])
    return rows / math.sqrt(1.0 + phi * phi)


def _check_rank(H: np.ndarray, what: str) -> None:
    s = np.linalg.svd(H, compute_uv=False)
    rank = int(np.sum(s > _RANK_TOL * s[0])) if s.size and s[0] > 0 else 0
    if rank < 3:
        raise ConfigError(f"{what}: the axes span only {rank} dimension(s), need 3 (rank {rank} < 3)")


def _matrix_axes(rows: Any, what: str) -> np.ndarray:
    try:
        H = np.array(rows, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{what}: axes must be a list of [x, y, z] rows of numbers") from None
    if H.ndim != 2 or H.shape[1] != 3:
        raise ConfigError(f"{what}: axes must be a list of [x, y, z] rows, got shape {H.shape}")
    if H.shape[0] < 3:
        raise ConfigError(f"{what}: need at least 3 axes, got {H.shape[0]}")
    if not np.all(np.isfinite(H)):
        raise ConfigError(f"{what}: axes contain non-finite values")
    norms = np.linalg.norm(H, axis=1)
    bad = np.flatnonzero(norms < _ZERO_ROW)
    if bad.size:
        raise ConfigError(f"{what}: axis row(s) {', '.join(str(i + 1) for i in bad)} are zero")
    H = H / norms[:, None]
    _check_rank(H, what)
    return H


def _angle(value: Any, key: str, what: str) -> float:
    """Degrees in (0, 90) exclusive → radians. α = 0 or 90° and β = 0 or 90° make the
    pyramid/cone axes coplanar or coincident (rank < 3)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{what}: {key} = {value!r} is not a number") from None
    if not (0.0 < v < 90.0):
        raise ConfigError(f"{what}: {key} = {v} must be strictly between 0 and 90 degrees")
    return math.radians(v)


def _pyramid(p: dict[str, Any], what: str) -> np.ndarray:
    alpha = _angle(p.get("alpha_deg", PYRAMID_ALPHA_DEG), "alpha_deg", what)
    beta = _angle(p.get("beta_deg", PYRAMID_BETA_DEG), "beta_deg", what)
    return pyramid_axes(alpha, beta)


def _cone(p: dict[str, Any], what: str) -> np.ndarray:
    alpha = _angle(p.get("alpha_deg", ISOTROPIC_ALPHA_DEG), "alpha_deg", what)
    n = p.get("n", CONE_N)
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 3:
        raise ConfigError(f"{what}: n = {n!r} must be an integer >= 3")
    return cone_axes(int(n), alpha)


def _matrix(p: dict[str, Any], what: str) -> np.ndarray:
    if p.get("axes") is None:
        raise ConfigError(f"{what}: 'matrix' needs the axes (a list of [x, y, z] rows)")
    return _matrix_axes(p["axes"], what)


# --------------------------------------------------------------------------- canonical forms, labels

def _pyramid_canonical(p: dict[str, Any]) -> str:
    a = p.get("alpha_deg", PYRAMID_ALPHA_DEG)
    b = p.get("beta_deg", PYRAMID_BETA_DEG)
    return f"pyramid:alpha={a:g},beta={b:g}"


def _cone_canonical(p: dict[str, Any]) -> str:
    n = p.get("n", CONE_N)
    a = p.get("alpha_deg", ISOTROPIC_ALPHA_DEG)
    return f"cone:{n}:alpha={a:.12g}"


def _pyramid_label(p: dict[str, Any]) -> str:
    a, b = p["alpha_deg"], p["beta_deg"]
    s = f"pyramid α={a:g}°"
    return s if b == PYRAMID_BETA_DEG else s + f" β={b:g}°"


def _cone_label(p: dict[str, Any]) -> str:
    return f"cone N={p['n']} α={p['alpha_deg']:.4g}°"


# --------------------------------------------------------------------------- drawings

def _arrows(ax, h: np.ndarray, origin: np.ndarray, colors, scale: float = 0.9, text_at: float = 1.0) -> None:
    for k, row in enumerate(h):
        ax.quiver(*origin, *(scale * row), color=colors[k % len(colors)], lw=2, arrow_length_ratio=0.2)
        ax.text(*(origin + text_at * row), str(k + 1), fontsize=9)


def draw_arrows(ax, h: np.ndarray, p: dict[str, Any], colors) -> None:
    """The axes as arrows from the block's centre."""
    _arrows(ax, h, np.array([0.0, 0.0, 0.5]), colors)


def _draw_cube(ax, h: np.ndarray, p: dict[str, Any], colors) -> None:
    """A unit cube and the axes from its centre (the orthogonal triad)."""
    r = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 0]], float) - [0.5, 0.5, 0]
    for z in (0.0, 1.0):
        ax.plot(r[:, 0], r[:, 1], np.full(5, z), color="0.4", lw=1)
    for x0, y0 in r[:4, :2]:
        ax.plot([x0, x0], [y0, y0], [0, 1], color="0.4", lw=1)
    draw_arrows(ax, h, p, colors)


def _ring(az_sorted: np.ndarray, r: float, z: float) -> np.ndarray:
    """Corners of a regular polygon whose sides face the azimuths ``az_sorted`` (rad) at
    apothem ``r``, height ``z``."""
    pts = []
    for k in range(len(az_sorted)):
        a0, a1 = az_sorted[k], az_sorted[(k + 1) % len(az_sorted)]
        if a1 < a0:
            a1 += 2 * math.pi
        am = 0.5 * (a0 + a1)
        half = 0.5 * (a1 - a0)
        rr = r / math.cos(half)
        pts.append((rr * math.cos(am), rr * math.sin(am), z))
    return np.array(pts)


def _draw_frustum(ax, h: np.ndarray, az_faces: np.ndarray, alpha: float, colors) -> None:
    """A regular frustum whose side faces have the sensor axes as outward normals (face
    inclination to the base = 90° − α, rad), the axes drawn from the face centres."""
    az_sorted = az_faces[np.argsort(az_faces)]
    rb, rt = 1.0, 0.45
    hgt = (rb - rt) / math.tan(alpha) if alpha > 1e-3 else 1.0
    hgt = min(hgt, 2.0)
    rt = rb - hgt * math.tan(alpha)
    base, top = _ring(az_sorted, rb, 0.0), _ring(az_sorted, max(rt, 0.05), hgt)
    for ring_pts in (base, top):
        cyc = np.vstack([ring_pts, ring_pts[:1]])
        ax.plot(cyc[:, 0], cyc[:, 1], cyc[:, 2], color="0.4", lw=1)
    for pb, pt in zip(base, top):
        ax.plot([pb[0], pt[0]], [pb[1], pt[1]], [pb[2], pt[2]], color="0.4", lw=1)
    rc = 0.5 * (rb + max(rt, 0.05))  # face centre: midway up the face at the axis' azimuth
    for k, row in enumerate(h):
        az = math.atan2(row[1], row[0])
        o = np.array([rc * math.cos(az), rc * math.sin(az), 0.5 * hgt])
        ax.quiver(*o, *(0.9 * row), color=colors[k % len(colors)], lw=2, arrow_length_ratio=0.2)
        ax.text(*(o + 1.0 * row), str(k + 1), fontsize=9)


def _draw_pyramid(ax, h: np.ndarray, p: dict[str, Any], colors) -> None:
    b = math.radians(p.get("beta_deg", PYRAMID_BETA_DEG))
    az = np.array([b, math.pi - b, math.pi + b, 2 * math.pi - b])
    _draw_frustum(ax, h, az, math.radians(p.get("alpha_deg", PYRAMID_ALPHA_DEG)), colors)


def _draw_cone(ax, h: np.ndarray, p: dict[str, Any], colors) -> None:
    n = p.get("n", CONE_N)
    _draw_frustum(ax, h, 2 * math.pi * np.arange(n) / n, math.radians(p.get("alpha_deg", ISOTROPIC_ALPHA_DEG)),
                  colors)


# --------------------------------------------------------------------------- the built-in kinds

def _named(name: str) -> Callable[[dict[str, Any]], str]:
    return lambda p: name


register_geometry(GeometryKind("orthogonal", (), lambda p, what: np.eye(3), _named("orthogonal"),
                               _named("orthogonal"), _draw_cube))
register_geometry(GeometryKind(
    "pyramid", ("alpha_deg", "beta_deg"), _pyramid, _pyramid_canonical, _pyramid_label, _draw_pyramid,
    DesignFamily(("alpha_deg", "beta_deg"), lambda n, x: pyramid_axes(x[0], x[1]), n_fixed=4)))
register_geometry(GeometryKind(
    "cone", ("n", "alpha_deg"), _cone, _cone_canonical, _cone_label, _draw_cone,
    DesignFamily(("alpha_deg",), lambda n, x: cone_axes(n, x[0]))))
register_geometry(GeometryKind("dodecahedron", (), lambda p, what: dodecahedron_axes(), _named("dodecahedron"),
                               _named("dodecahedron"), draw_arrows))
register_geometry(GeometryKind("matrix", ("axes",), _matrix, None, _named("matrix"), draw_arrows))
