"""Sensor geometry, LS/WLS, parity, MDB and axis design, checked against analytic truths
(closed forms, invariants, Monte Carlo within binomial bounds)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import norm

from redins.geometry import design, axes as geo
from redins.core.errors import ConfigError

ISO = math.degrees(math.atan(1.0 / math.sqrt(2.0)))  # tan²α = 1/2 → 35.2644°
NAMED = ["orthogonal", "pyramid", "pyramid:alpha=35.26,beta=45", "pyramid:alpha=20,beta=30",
         "cone", "cone:3", "cone:5", "cone:7:alpha=50", "dodecahedron"]


def _random_H(rng, n):
    H = rng.normal(size=(n, 3))
    return H / np.linalg.norm(H, axis=1)[:, None]


# ------------------------------------------------------------------ named geometries

@pytest.mark.parametrize("spec", NAMED)
def test_parity_matrix_invariants(spec):
    H = geo.axes(spec)
    N = H.shape[0]
    assert np.allclose(np.linalg.norm(H, axis=1), 1.0, atol=1e-14)
    V = geo.parity_matrix(H)
    assert V.shape == (N - 3, N)
    assert np.allclose(V @ H, 0.0, atol=1e-12)
    assert np.allclose(V @ V.T, np.eye(N - 3), atol=1e-12)
    # VᵀV is the projector onto the left null space: I − H(HᵀH)⁻¹Hᵀ
    assert np.allclose(V.T @ V, np.eye(N) - H @ np.linalg.inv(H.T @ H) @ H.T, atol=1e-12)


def test_parity_random_matrices():
    rng = np.random.default_rng(1)
    for n in range(3, 11):
        V = geo.parity_matrix(_random_H(rng, n))
        assert V.shape == (n - 3, n)
    H = _random_H(rng, 9)
    V = geo.parity_matrix(H)
    assert np.allclose(V @ H, 0, atol=1e-12) and np.allclose(V @ V.T, np.eye(6), atol=1e-12)


def test_orthogonal_is_identity():
    assert np.array_equal(geo.axes("orthogonal"), np.eye(3))
    assert geo.parity_matrix(np.eye(3)).shape == (0, 3)


def test_cone4_isotropic_at_35_264():
    H = geo.axes("cone:4:alpha=35.26438968")
    assert np.allclose(H.T @ H, (4 / 3) * np.eye(3), atol=1e-9)
    assert np.allclose(geo.axes("cone"), H, atol=1e-9)  # default α is the isotropic one
    assert geo.ISOTROPIC_ALPHA_DEG == pytest.approx(math.degrees(math.asin(1 / math.sqrt(3))), abs=1e-12)


@pytest.mark.parametrize("n", range(3, 10))
def test_cone_isotropic_for_any_n(n):
    H = geo.axes(f"cone:{n}")
    assert np.allclose(H.T @ H, (n / 3) * np.eye(3), atol=1e-12)
    assert geo.gdop(H) == pytest.approx(3 / math.sqrt(n), rel=1e-12)  # sqrt(trace (3/N) I)


def test_cone3_isotropic_is_an_orthonormal_triad():
    H = geo.axes("cone:3")
    assert np.allclose(H @ H.T, np.eye(3), atol=1e-12)


def test_paper_pyramid_noise_factors():
    H = geo.axes("pyramid")  # α = 28.7°, β = 45° (paper section 3)
    f = geo.noise_factors(H)
    assert np.round(f, 3).tolist() == [0.806, 0.806, 1.041]
    a = math.radians(28.7)
    # HᵀH = diag(2cos²α, 2cos²α, 4sin²α) for β = 45°
    assert f == pytest.approx([1 / (math.sqrt(2) * math.cos(a))] * 2 + [1 / (2 * math.sin(a))], rel=1e-12)
    # the rows are the paper's eq. 3 in order: azimuths β, 180−β, 180+β, 360−β
    az, el = geo.azimuth_elevation(H)
    assert np.degrees(az) == pytest.approx([45, 135, 225, 315], abs=1e-12)
    assert np.degrees(el) == pytest.approx([28.7] * 4, abs=1e-12)


def test_dodecahedron():
    H = geo.axes("dodecahedron")
    assert H.shape == (6, 3)
    assert np.allclose(H.T @ H, 2 * np.eye(3), atol=1e-12)
    # the 6 icosahedron diagonals are equiangular: |cos| = 1/√5 for every pair
    G = np.abs(H @ H.T)[~np.eye(6, dtype=bool)]
    assert np.allclose(G, 1 / math.sqrt(5), atol=1e-12)


@pytest.mark.parametrize("spec", ["pyramid", "pyramid:alpha=10,beta=20", "pyramid:alpha=60,beta=80",
                                  "cone", "cone:alpha=15", "cone:alpha=70"])
def test_n4_parity_columns_are_half(spec):
    V = geo.parity_matrix(geo.axes(spec))
    assert np.allclose(np.abs(V), 0.5, atol=1e-12)  # V = ±(1, −1, 1, −1)/2


def test_parse_spec():
    assert geo.parse_spec("pyramid:alpha=35.26,beta=45") == ("pyramid", {"alpha_deg": 35.26, "beta_deg": 45.0})
    assert geo.parse_spec("cone:5") == ("cone", {"n": 5})
    assert geo.parse_spec("Cone:5:alpha_deg=30") == ("cone", {"n": 5, "alpha_deg": 30.0})
    assert geo.parse_spec("dodecahedron") == ("dodecahedron", {})
    assert set(geo.GEOMETRY_NAMES) == {"orthogonal", "pyramid", "cone", "dodecahedron", "matrix"}
    H = geo.axes("cone:5:alpha=30")
    assert np.degrees(geo.azimuth_elevation(H)[1]) == pytest.approx([30] * 5, abs=1e-12)
    assert np.allclose(geo.axes("pyramid", alpha_deg=35.0, beta=40), geo.axes("pyramid:alpha=35,beta=40"))


def test_matrix_rows_normalised():
    H = geo.axes("matrix", axes=[[2, 0, 0], [0, 0.5, 0], [0, 0, 3], [1, 1, 1]])
    assert np.allclose(H[3], np.ones(3) / math.sqrt(3))
    assert np.allclose(np.linalg.norm(H, axis=1), 1)


# ------------------------------------------------------------------ LS / WLS

def test_ls_recovers_truth_exactly():
    rng = np.random.default_rng(2)
    for n in range(3, 11):
        for _ in range(5):
            H = _random_H(rng, n)
            x = rng.normal(size=3) * 10
            assert np.allclose(geo.ls_pinv(H) @ (H @ x), x, rtol=0, atol=1e-10)
            assert np.allclose(geo.wls_pinv(H, rng.uniform(0.1, 5, n)) @ (H @ x), x, atol=1e-10)


def test_ls_is_paper_formula():
    H = geo.axes("pyramid")
    assert np.allclose(geo.ls_pinv(H), np.linalg.inv(H.T @ H) @ H.T, atol=1e-14)


def test_wls_equal_variances_is_ls():
    rng = np.random.default_rng(3)
    H = _random_H(rng, 7)
    assert np.allclose(geo.wls_pinv(H, np.full(7, 2.5)), geo.ls_pinv(H), atol=1e-13)


def test_wls_is_blue():
    rng = np.random.default_rng(4)
    for n in (4, 6, 9):
        H = _random_H(rng, n)
        var = rng.uniform(0.05, 4.0, n)
        A_ls = geo.ls_pinv(H)
        P_ls = A_ls @ np.diag(var) @ A_ls.T
        P_wls = geo.wls_covariance(H, var)
        W = np.diag(1 / var)
        assert np.allclose(P_wls, np.linalg.inv(H.T @ W @ H), rtol=1e-10)
        # Loewner order P_ls ⪰ P_wls, strictly somewhere for unequal variances
        eig = np.linalg.eigvalsh(P_ls - P_wls)
        assert eig.min() > -1e-12 and eig.max() > 1e-6


def test_rank_deficient_refused_by_estimators():
    H = np.array([[1, 0, 0], [0, 1, 0], [1, 1, 0], [1, -1, 0.0]]) / np.array([[1], [1], [2**.5], [2**.5]])
    with pytest.raises(ValueError):
        geo.ls_pinv(H)
    assert geo.figures(H)["observable"] is False


# ------------------------------------------------------------------ MDB

@pytest.mark.parametrize("dof", [1, 2, 5])
def test_noncentrality_definition(dof):
    from scipy.stats import chi2, ncx2

    lam = geo.noncentrality(dof, 1e-3, 1e-2)
    assert geo.chi2_threshold(dof, 1e-3) == pytest.approx(chi2.isf(1e-3, dof), rel=1e-12)
    assert ncx2.sf(chi2.isf(1e-3, dof), dof, lam) == pytest.approx(0.99, abs=1e-9)


def test_noncentrality_one_dof_against_normal():
    # dof = 1: p ~ N(δ, 1) and the test is |p| > c, c = Φ⁻¹(1 − pfa/2);
    # P(detect) = Φ(δ − c) + Φ(−δ − c) must equal 1 − pmd at δ = sqrt(λ0)
    pfa, pmd = 1e-3, 1e-3
    d = math.sqrt(geo.noncentrality(1, pfa, pmd))
    c = norm.isf(pfa / 2)
    assert norm.cdf(d - c) + norm.cdf(-d - c) == pytest.approx(1 - pmd, abs=1e-9)
    assert d == pytest.approx(c + norm.isf(pmd), abs=1e-6)  # the other tail is negligible


def test_mdb_symmetric_n4_and_scaling():
    H = geo.axes("pyramid")
    lam0 = geo.noncentrality(1, 1e-3, 1e-3)
    assert np.allclose(geo.mdb(H), math.sqrt(lam0) / 0.5, rtol=1e-12)
    assert np.allclose(geo.mdb(H, sigma=3.0), 3 * geo.mdb(H), rtol=1e-12)
    assert np.all(np.isinf(geo.mdb(np.eye(3))))


@pytest.mark.parametrize("spec_or_seed", ["pyramid", "cone:5", 7])
def test_mdb_monte_carlo(spec_or_seed):
    """A bias equal to MDB_k on sensor k is detected with probability 1 − pmd, and no bias
    gives false alarms at pfa (20000 draws, 4.5σ binomial bounds)."""
    rng = np.random.default_rng(11)
    if isinstance(spec_or_seed, str):
        H = geo.axes(spec_or_seed)
    else:
        H = _random_H(np.random.default_rng(spec_or_seed), 7)
    N, sigma, pfa, pmd, draws = H.shape[0], 0.3, 0.01, 0.1, 20000
    V = geo.parity_matrix(H)
    T = geo.chi2_threshold(N - 3, pfa)
    m = geo.mdb(H, sigma, pfa, pmd)
    x = rng.normal(size=3)  # the true rate must not matter: V H = 0
    k = int(np.argmax(m))  # the hardest sensor to test
    eps = rng.normal(scale=sigma, size=(draws, N))
    z = x @ H.T + eps
    z[:, k] += m[k]
    stat = np.sum((z @ V.T) ** 2, axis=1) / sigma**2
    p_det = np.mean(stat > T)
    assert abs(p_det - (1 - pmd)) < 4.5 * math.sqrt(pmd * (1 - pmd) / draws)
    stat0 = np.sum(((x @ H.T + eps) @ V.T) ** 2, axis=1) / sigma**2
    assert abs(np.mean(stat0 > T) - pfa) < 4.5 * math.sqrt(pfa * (1 - pfa) / draws)


# ------------------------------------------------------------------ figures

def test_figures_detect_isolate():
    f3, f4, f5, f6 = (geo.figures(geo.axes(s)) for s in ("orthogonal", "pyramid", "cone:5", "dodecahedron"))
    assert (f3["detectable"], f3["isolable"]) == (False, False) and math.isinf(f3["max_mdb"])
    assert (f4["detectable"], f4["isolable"]) == (True, False)
    assert (f5["detectable"], f5["isolable"]) == (True, True)
    assert (f6["detectable"], f6["isolable"]) == (True, True)
    assert f6["gdop"] == pytest.approx(math.sqrt(1.5), rel=1e-12) and f6["cond"] == pytest.approx(1.0)
    assert f4["trace"] == pytest.approx(f4["gdop"] ** 2)


def test_figures_parallel_parity_columns_not_isolable():
    # two z sensors and no other sensor sees z: a bias on one looks like −bias on the other
    s = 1 / math.sqrt(2)
    H = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 1], [s, s, 0]])
    V = geo.parity_matrix(H)
    assert np.allclose(V[:, 2], -V[:, 3], atol=1e-12)
    f = geo.figures(H)
    assert f["detectable"] and not f["isolable"]


def test_figures_sensor_without_redundancy_undetectable():
    s = 1 / math.sqrt(2)
    H = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [s, s, 0]])  # only sensor 3 sees z
    f = geo.figures(H)
    assert f["parity_norms"][2] == pytest.approx(0.0, abs=1e-12)
    assert math.isinf(f["mdb"][2]) and not f["detectable"]


@pytest.mark.parametrize("n", range(4, 9))
def test_failure_gdop_of_isotropic_cone(n):
    # Sherman-Morrison on HᵀH = (N/3)I minus h hᵀ (|h| = 1): trace = 6/N + 3/(N − 3)
    table = geo.failure_table(geo.axes(f"cone:{n}"))
    assert len(table) == n and [t["failed"] for t in table] == list(range(n))
    for t in table:
        assert t["n"] == n - 1
        assert t["gdop"] == pytest.approx(math.sqrt(6 / n + 3 / (n - 3)), rel=1e-12)
        assert t["detectable"] == (n - 1 >= 4)


def test_failure_of_orthogonal_is_unobservable():
    assert all(not t["observable"] and math.isinf(t["gdop"]) for t in geo.failure_table(np.eye(3)))


# ------------------------------------------------------------------ design

@pytest.mark.parametrize("n", [4, 5, 7])
def test_optimize_cone_isotropy(n):
    r = design.optimize("cone", n, "isotropy")
    assert r.params["alpha_deg"] == pytest.approx(ISO, abs=1e-4)
    assert r.value == pytest.approx(9 / n, rel=1e-8)
    assert np.allclose(r.H.T @ r.H, n / 3 * np.eye(3), atol=1e-6)


def test_optimize_pyramid_isotropy_and_horizontal():
    r = design.optimize("pyramid", 4, "isotropy")
    assert r.params["alpha_deg"] == pytest.approx(ISO, abs=1e-3)
    assert r.params["beta_deg"] == pytest.approx(45.0, abs=1e-3)
    # horizontal: minimise w_x/cos²β + w_y/sin²β → tan⁴β = w_y/w_x; then tan⁴α = w_z/(√w_x+√w_y)²
    r = design.optimize("pyramid", 4, "horizontal", weights=(1, 4, 1))
    assert r.params["beta_deg"] == pytest.approx(math.degrees(math.atan(math.sqrt(2))), abs=1e-3)
    assert r.params["alpha_deg"] == pytest.approx(30.0, abs=1e-3)
    r = design.optimize("pyramid", 4, "horizontal", weights=(1, 1, 1), beta_deg=30.0)
    assert r.params["beta_deg"] == 30.0
    K = 1 / math.cos(math.radians(30)) ** 2 + 1 / math.sin(math.radians(30)) ** 2  # = 16/3
    assert r.params["alpha_deg"] == pytest.approx(math.degrees(math.atan((1 / K) ** 0.25)), abs=1e-3)


@pytest.mark.parametrize("w", [(1, 1, 0.25), (1, 1, 1), (2, 1, 0.3)])
def test_optimize_cone_horizontal(w):
    r = design.optimize("cone", 6, "horizontal", weights=w)
    expect = math.degrees(math.atan((w[2] / (2 * (w[0] + w[1]))) ** 0.25))
    assert r.params["alpha_deg"] == pytest.approx(expect, abs=1e-3)


def test_optimize_free_reaches_bounds():
    r = design.optimize("free", 5, "isotropy", starts=3)
    assert r.value == pytest.approx(9 / 5, rel=1e-6)  # trace P ≥ 9/N for unit axes
    assert np.allclose(r.H.T @ r.H, 5 / 3 * np.eye(3), atol=1e-4)
    w = (1, 1, 0.25)
    r = design.optimize("free", 5, "horizontal", weights=w, starts=3)
    assert r.value == pytest.approx(sum(math.sqrt(v) for v in w) ** 2 / 5, rel=1e-6)


def test_optimize_detectability_bound():
    # Σ_k |V_k|² = N − 3 → max MDB ≥ sqrt(λ0)/sqrt(1 − 3/N); the equal-leverage bound
    lam0 = geo.noncentrality(3, 1e-3, 1e-3)
    r = design.optimize("free", 6, "detectability", starts=2)
    assert r.value == pytest.approx(math.sqrt(lam0 / 0.5), rel=1e-4)
    r = design.optimize("cone", 5, "detectability")  # flat in α; tie-break → isotropic
    assert r.value == pytest.approx(math.sqrt(geo.noncentrality(2, 1e-3, 1e-3) / 0.4), rel=1e-9)
    assert r.params["alpha_deg"] == pytest.approx(ISO, abs=1e-2)


def test_failsafe_value_and_optimum():
    H = geo.axes("cone:6")
    assert design.criterion_value(H, "failsafe") == pytest.approx(math.sqrt(6 / 6 + 3 / 3), rel=1e-12)
    r = design.optimize("cone", 6, "failsafe")
    assert r.value <= math.sqrt(2.0) + 1e-9


def test_design_errors():
    with pytest.raises(ConfigError, match="family"):
        design.optimize("sphere")
    with pytest.raises(ConfigError, match="criterion"):
        design.optimize("cone", 4, "beauty")
    with pytest.raises(ConfigError, match="exactly 4"):
        design.optimize("pyramid", 5)
    with pytest.raises(ConfigError, match="n >= 4"):
        design.optimize("cone", 3, "detectability")
    with pytest.raises(ConfigError, match="weights"):
        design.optimize("cone", 4, "horizontal", weights=(1, 1, 0))


# ------------------------------------------------------------------ bad specs

@pytest.mark.parametrize("spec, params, needle", [
    ("tetrahedron", {}, "unknown geometry"),
    ("", {}, "empty"),
    ("pyramid:gamma=3", {}, "unknown parameter 'gamma'"),
    ("pyramid:alpha=abc", {}, "alpha_deg"),
    ("pyramid:alpha=0", {}, "alpha_deg"),
    ("pyramid:alpha=90", {}, "alpha_deg"),
    ("pyramid:beta=0", {}, "beta_deg"),
    ("pyramid:5", {}, "'n' does not apply"),
    ("orthogonal", {"alpha_deg": 30}, "does not apply"),
    ("cone:2", {}, "n = 2"),
    ("cone:4.5", {}, "not an integer"),
    ("pyramid:alpha=30", {"alpha_deg": 31}, "given as"),
    ("matrix", {}, "needs the axes"),
    ("matrix", {"axes": [[1, 0, 0], [0, 1, 0]]}, "at least 3"),
    ("matrix", {"axes": [[1, 0, 0], [0, 0, 0], [0, 0, 1]]}, "row(s) 2 are zero"),
    ("matrix", {"axes": [[1, 0, 0], [0, 1, 0], [1, 1, 0], [1, -1, 0]]}, "rank 2"),
    ("matrix", {"axes": [[1, 0], [0, 1], [1, 1]]}, "shape"),
])
def test_bad_specs(spec, params, needle):
    with pytest.raises(ConfigError) as e:
        geo.axes(spec, **params)
    assert needle in str(e.value)


def test_mounting():
    C = geo.mounting_matrix("upright")
    assert np.array_equal(C, np.diag([1.0, -1.0, -1.0]))
    assert C @ np.array([0, 0, 1.0]) == pytest.approx([0, 0, -1])  # apex up = −body z (FRD)
    assert np.array_equal(geo.mounting_matrix("identity"), np.eye(3))
    R = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    assert np.allclose(geo.mounting_matrix(R), R)
    with pytest.raises(ConfigError, match="proper rotation"):
        geo.mounting_matrix([[1, 0, 0], [0, 1, 0], [0, 0, -1]])  # reflection
    with pytest.raises(ConfigError, match="proper rotation"):
        geo.mounting_matrix([[1.001, 0, 0], [0, 1, 0], [0, 0, 1]])
    with pytest.raises(ConfigError, match="3×3"):
        geo.mounting_matrix([[1, 0], [0, 1]])
    with pytest.raises(ConfigError, match="upright"):
        geo.mounting_matrix("sideways")
    # axes in body frame: a rate about body x seen by the instrument-frame sensors
    H = geo.axes("pyramid")
    w_body = np.array([0.1, -0.2, 0.3])
    assert np.allclose(geo.to_body(H, C) @ w_body, H @ (C.T @ w_body))


# ------------------------------------------------------------------ sidecar

def test_sidecar_good():
    Hg, Ha, C = geo.from_sidecar({"gyro": "pyramid", "accel": "pyramid", "alpha_deg": 28.7,
                                  "beta_deg": 45.0, "mounting": "upright"}, "LOG.toml")
    assert np.allclose(Hg, geo.axes("pyramid")) and np.allclose(Ha, Hg)
    assert np.array_equal(C, np.diag([1.0, -1, -1]))
    Hg, Ha, _ = geo.from_sidecar({"gyro": "pyramid:alpha=20", "accel": "cone:5", "alpha_deg": 30}, "s")
    assert np.degrees(geo.azimuth_elevation(Hg)[1]) == pytest.approx([20] * 4)  # inline wins
    assert Ha.shape == (5, 3) and np.degrees(geo.azimuth_elevation(Ha)[1]) == pytest.approx([30] * 5)
    Hg, Ha, C = geo.from_sidecar({"gyro": "cone", "n": 6, "mounting": "identity"}, "s")
    assert Hg.shape == (6, 3) and np.array_equal(Ha, Hg) and np.array_equal(C, np.eye(3))
    Hg, Ha, _ = geo.from_sidecar({"gyro": "orthogonal", "accel_axes": [[0, 0, 2], [0, 1, 0], [1, 0, 0], [1, 1, 1]]}, "s")
    assert np.array_equal(Hg, np.eye(3)) and Ha.shape == (4, 3) and np.allclose(Ha[0], [0, 0, 1])
    # shared keys no geometry takes are ignored (command-line override over a pyramid sidecar)
    Hg, Ha, _ = geo.from_sidecar({"gyro": "orthogonal", "alpha_deg": 28.7, "beta_deg": 45.0, "n": 5}, "s")
    assert np.array_equal(Hg, np.eye(3)) and np.array_equal(Ha, np.eye(3))


@pytest.mark.parametrize("section, key", [
    ({"gyro": "pyramid", "alpha": 28.7}, "alpha"),                          # typo of alpha_deg
    ({"accel": "pyramid", "gyro": "pyramid", "alpha_deg": "steep"}, "alpha_deg"),
    ({"gyro": "pyramid", "alpha_deg": 95.0}, "alpha_deg"),
    ({"mounting": "upright"}, "gyro"),                                       # no geometry at all
    ({"gyro": "hexapod"}, "gyro"),
    ({"gyro": "pyramid", "accel": "matrix"}, "accel_axes"),
    ({"gyro": "pyramid", "gyro_axes": [[1, 0, 0]] * 4}, "gyro_axes"),
    ({"gyro": "matrix", "gyro_axes": [[1, 0, 0], [0, 1, 0], [0, 0, 0]]}, "gyro_axes"),
    ({"gyro": "matrix", "gyro_axes": [[1, 0, 0], [0, 1, 0]]}, "gyro_axes"),
    ({"gyro": "pyramid", "mounting": [[1, 0, 0], [0, 1, 0], [0, 0, -1]]}, "mounting"),
    ({"gyro": "pyramid", "mounting": "upside"}, "mounting"),
    ({"gyro": "cone:2"}, "gyro"),
    ({"gyro": "cone", "n": 2}, "n"),
])
def test_sidecar_bad(section, key):
    with pytest.raises(ConfigError) as e:
        geo.from_sidecar(section, "flight7.toml")
    msg = str(e.value)
    assert "flight7.toml" in msg and f"key '{key}'" in msg, msg


# ------------------------------------------------------------------ CLI

@pytest.fixture(scope="module")
def cli():
    from click.testing import CliRunner

    from redins.cli.app import app

    runner = CliRunner()

    def run(*args):
        return runner.invoke(app, ["geometry", *args], env={"COLUMNS": "200"})

    return run


def test_cli_show_pyramid(cli):
    r = cli("pyramid", "--alpha", "28.7", "--beta", "45")
    assert r.exit_code == 0, r.output
    assert "0.806" in r.output and "1.041" in r.output
    assert "after one sensor failed" in r.output
    assert "1.140" in r.output  # noise x after losing one pyramid sensor (see below)
    H3 = np.delete(geo.axes("pyramid"), 0, axis=0)
    assert f"{geo.noise_factors(H3)[0]:.3f}" == "1.140"
    r2 = cli("show", "pyramid:alpha=35.2644,beta=45")
    assert r2.exit_code == 0 and "0.866" in r2.output


def test_cli_compare(cli):
    r = cli("--compare", "orthogonal", "pyramid", "cone:5", "dodecahedron")
    assert r.exit_code == 0, r.output
    rows = {line.split("│")[1].strip(): line for line in r.output.splitlines() if line.count("│") > 5}
    assert set(rows) >= {"orthogonal", "pyramid", "cone:5", "dodecahedron"}
    assert "1.732" in rows["orthogonal"] and "1.225" in rows["dodecahedron"]
    assert f"{3 / math.sqrt(5):.3f}" in rows["cone:5"]
    assert "yes" in rows["dodecahedron"] and "no" in rows["orthogonal"]


def test_cli_optimize(cli):
    r = cli("optimize", "--n", "4", "--criterion", "isotropy", "--family", "cone")
    assert r.exit_code == 0, r.output
    assert "35.264" in r.output
    r = cli("optimize", "--family", "pyramid", "--criterion", "horizontal", "--weights", "1,4,1")
    assert r.exit_code == 0 and "alpha = 30.000" in r.output and "beta = 54.736" in r.output


def test_cli_sidecar(cli, tmp_path):
    p = tmp_path / "LOG.toml"
    p.write_text('[geometry]\ngyro = "pyramid"\naccel = "cone:5"\nalpha_deg = 28.7\n')
    r = cli("show", "--sidecar", str(p), "--no-failures")
    assert r.exit_code == 0, r.output
    assert "LOG.toml gyros" in r.output and "LOG.toml accelerometers" in r.output and "0.806" in r.output


def test_cli_errors(cli):
    r = cli("tetrahedron")
    assert isinstance(r.exception, ConfigError) and "unknown geometry" in str(r.exception)
    r = cli("orthogonal", "--alpha", "30")
    assert isinstance(r.exception, ConfigError) and "--alpha" in str(r.exception)
    r = cli("optimize", "--family", "pyramid", "--n", "6")
    assert isinstance(r.exception, ConfigError)
    r = cli("pyramid", "--pfa", "2")
    assert isinstance(r.exception, ConfigError) and "--pfa" in str(r.exception)


# --------------------------------------------------------------------------- the geometry registry

def _register(monkeypatch, kind):
    """Register a geometry kind for one test (undone afterwards)."""
    from redins.geometry import spec

    monkeypatch.setitem(spec.GEOMETRIES, kind.name, kind)
    monkeypatch.setitem(spec.PARAMS, kind.name, tuple(kind.params))


def _tetra(p, what):
    """The regular tetrahedron's 4 axes (vertices of a cube's alternate corners)."""
    return np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float) / math.sqrt(3.0)


def test_a_registered_geometry_is_read_by_axes_campaign_and_report(monkeypatch):
    """A kind registered once (a regular tetrahedron, no parameters) is a geometry for
    every layer: ``axes`` builds it (HᵀH = (4/3)·I, the isotropy of any regular
    polyhedron's axes: trace N = 4 spread over 3 equal eigenvalues), the campaign
    canonicalises, keys and labels it with the kind's own form, and the report's figure
    draws every axis through the kind's drawing."""
    from redins.evaluation.campaign import canonical_config, config_key, config_label
    from redins.geometry import spec

    drawn = []
    _register(monkeypatch, spec.GeometryKind("tetra", (), _tetra, lambda p: "tetra", lambda p: "tetrahedron",
                                             lambda ax, h, p, colors: drawn.append(h.shape)))
    h = geo.axes("tetra")
    assert np.allclose(h.T @ h, 4.0 / 3.0 * np.eye(3), atol=1e-14)
    assert canonical_config("tetra") == "tetra" and config_key("TETRA") == "tetra"
    assert config_label("tetra") == "tetrahedron"
    with pytest.raises(ConfigError, match="does not apply to 'tetra'"):
        geo.axes("tetra:alpha=30")
    spec.geometry_kind("tetra").draw(None, h, {}, ["k"])
    assert drawn == [(4, 3)]


def test_unknown_geometries_and_kinds_without_canonical_form_are_refused(monkeypatch):
    """An unknown name is refused by every layer, naming the known geometries (never read
    as a cone, as ``canonical_config``'s last branch once did); a registered kind without
    a canonical form is refused as a campaign configuration, also never as a cone."""
    from redins.evaluation.campaign import canonical_config, config_label
    from redins.geometry import design, spec

    known = "orthogonal, pyramid, cone, dodecahedron, matrix"
    for fn in (geo.parse_spec, geo.axes, canonical_config, config_label):
        with pytest.raises(ConfigError, match=f"unknown geometry 'prism'; expected one of {known}"):
            fn("prism:5")
    _register(monkeypatch, spec.GeometryKind("tetra", (), _tetra, None, lambda p: "tetrahedron"))
    assert geo.axes("tetra").shape == (4, 3)
    with pytest.raises(ConfigError, match="'tetra' has no canonical form"):
        canonical_config("tetra")
    with pytest.raises(ConfigError, match="'matrix' has no canonical form"):
        canonical_config("matrix")
    with pytest.raises(ConfigError, match="family 'tetra': expected one of cone, pyramid, free"):
        design.optimize("tetra")
    with pytest.raises(ValueError, match="already registered"):
        spec.register_geometry(spec.GeometryKind("cone", (), _tetra, None, str))


def test_builtin_kinds_draw_every_axis_and_keep_their_canonical_forms():
    """Each built-in kind's drawing puts one arrow per sensor axis (a recording stand-in
    for the matplotlib 3-D axes); the canonical forms write every parameter out
    (defaults: the paper's pyramid α = 28.7°, β = 45°; the isotropic cone α = atan(1/√2))."""
    from redins.evaluation.campaign import canonical_config, config_label
    from redins.geometry import spec

    class Rec:
        def __init__(self):
            self.quivers = 0

        def quiver(self, *a, **k):
            self.quivers += 1

        def plot(self, *a, **k):
            pass

        def text(self, *a, **k):
            pass

    for s in ("orthogonal", "pyramid", "cone:5", "dodecahedron", "pyramid:alpha=35,beta=40"):
        name, p = geo.parse_spec(canonical_config(s))
        h = geo.axes(s)
        ax = Rec()
        (spec.geometry_kind(name).draw or spec.draw_arrows)(ax, h, p, ["k"])
        assert ax.quivers == h.shape[0]
    assert canonical_config("pyramid") == "pyramid:alpha=28.7,beta=45"
    alpha = math.degrees(math.atan(1 / math.sqrt(2)))
    assert canonical_config("cone:4") == f"cone:4:alpha={alpha:.12g}"
    assert config_label("pyramid:beta=40") == "pyramid α=28.7° β=40°"
    assert config_label("cone:6") == "cone N=6 α=35.26°"
