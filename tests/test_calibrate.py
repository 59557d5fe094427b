"""Multi-position calibration of the paper's pyramid (4 accelerometers + 4 gyros) on data
simulated by ModuleBank with known biases, scale factors and misalignments (+ noise).

Independent truths: the bank's drawn per-module constants (``bias_turn_on``,
``scale_factor_error``, actual ``axes``) and the trajectory built here (random but known
orientations, exact 360° turns about the vertical, Earth rate and WGS84 gravity).
The simulated sensor is the ``paper`` preset with the error terms the calibration model
does not contain switched off (bias instability, rate random walk, nonlinearity,
g-sensitivity, temperature coefficients): a calibration assumes constant biases and
linear sensors over the run; turn-on bias, scale factor, misalignment, white noise,
the 12-bit ADC and the filters stay.
"""

import math

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation
from click.testing import CliRunner

from redins.core import earth
from redins.geometry import axes as geometry
from redins.nav.calibrate import CalibrationError, calibrate, calibration_file
from redins.nav.preprocess import load_calibration, save_calibration
from redins.sim.modules import ModuleBank
from redins.sensors.presets import load_sensor_preset

LAT, ALT = 48.0, 150.0
H = geometry.axes("pyramid")  # α = 28.7°, β = 45° (paper eq. 3)


def _positions_up(ups, seed):
    """Instrument → NED DCMs with the given instrument 'up' directions, random headings."""
    rng = np.random.default_rng(seed)
    out = []
    for u in ups:
        R, _ = Rotation.align_vectors([[0.0, 0.0, -1.0]], [u])
        psi = rng.uniform(-math.pi, math.pi)
        out.append(Rotation.from_rotvec([0.0, 0.0, psi]).as_matrix() @ R.as_matrix())
    return np.array(out)


def designed_ups():
    """14 faces: gravity along ±a_k of each sensor and along ±x, ±y, ±z."""
    return [h for k in range(4) for h in (H[k], -H[k])] + [v for e in np.eye(3) for v in (e, -e)]


def simulate(Cs, seed=3, turns=True, static_s=20.0, turn_s=10.0, move_s=4.0, rate=100.0, n=10):
    """Static window, 360° turn about the vertical (optional), static window, move to the
    next orientation; epochs of n ADC samples at 1 kHz."""
    lat = math.radians(LAT)
    g = earth.gravity(lat, ALT)
    pre = load_sensor_preset("paper")
    off = dict(nonlinearity=0.0, bias_instability=0.0, rate_random_walk=0.0, bias_tempco=0.0,
               scale_factor_tempco=0.0)
    gp = pre.params("gyro").replace(g_sensitivity=0.0, **off)
    ap = pre.params("accel").replace(**off)
    wie = np.array([earth.OMEGA_E * math.cos(lat), 0.0, -earth.OMEGA_E * math.sin(lat)])
    fn = np.array([0.0, 0.0, -g])
    dt = 1.0 / rate
    W, F = [], []
    turns = [turns] * len(Cs) if isinstance(turns, bool) else list(turns)

    def static(C, T):
        m = int(round(T / dt))
        W.append(np.tile(C.T @ wie, (m, 1)))
        F.append(np.tile(C.T @ fn, (m, 1)))

    def rotate(C0, rv, T):  # constant-rate rotation about a fixed NED axis
        m = int(round(T / dt))
        for j in range(m):
            C = Rotation.from_rotvec(rv * (j + 0.5) / m).as_matrix() @ C0
            W.append((C.T @ (rv / T) + C.T @ wie)[None, :])
            F.append((C.T @ fn)[None, :])

    for i, C in enumerate(Cs):
        static(C, static_s)
        if turns[i]:
            rotate(C, np.array([0.0, 0.0, 2.0 * math.pi]), turn_s)
            static(C, static_s)
        if i + 1 < len(Cs):
            rotate(C, Rotation.from_matrix(Cs[i + 1] @ C.T).as_rotvec(), move_s)
    W, F = np.vstack(W), np.vstack(F)
    m = W.shape[0]
    t = np.arange(m + 1) * dt
    gb = ModuleBank("gyro", gp, H, seed=seed + 100)
    ab = ModuleBank("accel", ap, H, seed=seed + 200)
    zg = gb.step_averaged(W, temp_c=np.full(m, 25.0), t=t[1:] + 1.0, n=n).value
    za = ab.step_averaged(F, temp_c=np.full(m, 25.0), t=t[1:] + 1.0, n=n).value
    nan = np.full((1, 4), np.nan)
    return t, np.vstack([nan, zg]), np.vstack([nan, za]), gb, ab, g


def kabsch(A, B):
    """Rotation R minimising Σ|R a_k − b_k|² (the gauge of the calibration: no net rotation
    of the calibrated axes from the nominal ones)."""
    U, _, Vt = np.linalg.svd(B.T @ A)
    return U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt


def angles_deg(a, b):
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=1), -1.0, 1.0)))


@pytest.fixture(scope="module")
def run():
    Cs = _positions_up(designed_ups(), seed=3)
    t, gyro, accel, gb, ab, g = simulate(Cs)
    res = calibrate(t, gyro, accel, H, H, lat=math.radians(LAT), alt=ALT)
    return t, gyro, accel, gb, ab, g, res


def test_accelerometers_recovered(run):
    t, gyro, accel, gb, ab, g, res = run
    a = res.accel
    assert a.residuals.shape == (28, 4)  # 14 faces × (before, after the turn)
    # the block attitude is unobservable: express the truth in the calibration's gauge
    R = kabsch(ab.axes, H)
    err_ax = angles_deg(a.axes, ab.axes @ R.T)
    err_sf = (a.scale - ab.scale_factor_error) * 1e6
    z = (a.bias - ab.bias_turn_on) / a.sigma_bias
    print(f"\naccel: misalignment of the truth {angles_deg(ab.axes, H).round(4)}°, axis error {err_ax.round(4)}°"
          f" (1σ {np.degrees(a.sigma_axis).round(4)}°), scale error {err_sf.round(1)} ppm "
          f"(1σ {(a.sigma_scale * 1e6).round(1)}), bias error/σ {z.round(2)}, χ²/dof {a.chi2_dof:.2f}")
    assert np.all(err_ax < 0.05)
    assert np.all(np.abs(err_sf) < 200.0)
    assert np.all(np.abs(z) < 3.0)
    # the truth's misalignments are much larger than the errors: the axes were really estimated
    assert np.all(angles_deg(ab.axes, H) > 5 * err_ax)
    # residuals at the noise level: VRW 150 µg/√Hz over 19 s windows ≈ 34 µg
    assert 1e-6 * 9.80665 * 10 < np.sqrt(np.mean(a.residuals**2)) < 1e-6 * 9.80665 * 80
    assert abs(np.linalg.norm(a.f, axis=1) - g).max() < 1e-9


def test_gyros_recovered(run):
    t, gyro, accel, gb, ab, g, res = run
    gs = res.gyro
    assert gs is not None and gs.residual_rotation.shape == (14, 4)
    R = kabsch(ab.axes, H)  # the gyro axes are estimated in the accelerometers' gauge frame
    err_ax = angles_deg(gs.axes, gb.axes @ R.T)
    err_sf = (gs.scale - gb.scale_factor_error) * 1e6
    z = (gs.bias - gb.bias_turn_on) / gs.sigma_bias
    print(f"\ngyro: axis error {err_ax.round(4)}° (1σ {np.degrees(gs.sigma_axis).round(4)}°), scale error "
          f"{err_sf.round(1)} ppm (1σ {(gs.sigma_scale * 1e6).round(1)}), bias error "
          f"{np.degrees(gs.bias - gb.bias_turn_on).round(6) * 3600} °/h, /σ {z.round(2)}")
    assert np.all(err_ax < 0.05)
    assert np.all(np.abs(err_sf) < 200.0)
    assert np.all(np.abs(z) < 3.0)
    assert np.all(angles_deg(gb.axes, H) > 5 * err_ax)


def test_calibration_file_roundtrip_and_use(run, tmp_path):
    """The written TOML is the chain's calibration schema; applied to the raw static
    windows it gives |f| = local gravity with the calibrated axes."""
    t, gyro, accel, gb, ab, g, res = run
    p = tmp_path / "cal.toml"
    save_calibration(p, calibration_file(res, {"source": "test"}))
    cal = load_calibration(p)
    ca = cal.for_kind("accel", 4, H)
    cg = cal.for_kind("gyro", 4, H)
    np.testing.assert_allclose(ca.bias, res.accel.bias)
    np.testing.assert_allclose(cg.scale_factor, res.gyro.scale)
    np.testing.assert_allclose(ca.axes, res.accel.axes, atol=1e-12)
    from redins.geometry.axes import ls_pinv

    err_nominal, err_cal = [], []
    for s in [s for s in res.segments if s.kind == "static"]:
        zbar = np.nanmean(accel[s.i0:s.i1], axis=0)
        f_nom = ls_pinv(H) @ zbar
        f_cal = ls_pinv(ca.axes) @ ca.apply(zbar[None, :], np.full((1, 4), 25.0))[0]
        err_nominal.append(np.linalg.norm(f_nom) - g)
        err_cal.append(np.linalg.norm(f_cal) - g)
    print(f"\n|f| − g over the static windows: nominal rms {1e3 * np.sqrt(np.mean(np.square(err_nominal))):.2f} mm/s², "
          f"calibrated rms {1e3 * np.sqrt(np.mean(np.square(err_cal))):.3f} mm/s²")
    assert np.sqrt(np.mean(np.square(err_cal))) < 1e-3  # < 0.1 mg
    assert np.sqrt(np.mean(np.square(err_cal))) < 0.1 * np.sqrt(np.mean(np.square(err_nominal)))


def test_degenerate_orientations_refused():
    # every orientation a rotation about the instrument x axis: gravity stays in the y-z plane
    ups = [np.array([0.0, math.cos(a), math.sin(a)]) for a in np.radians(np.arange(0, 360, 30))]
    t, gyro, accel, *_ = simulate(_positions_up(ups, seed=1), turns=False)
    with pytest.raises(CalibrationError) as exc:
        calibrate(t, gyro, accel, H, H, lat=math.radians(LAT))
    msg = str(exc.value)
    print("\n" + msg)
    assert "degenerate" in msg and "cannot resolve" in msg
    assert "axis" in msg and "scale factor" in msg


def test_too_few_orientations_refused():
    t, gyro, accel, *_ = simulate(_positions_up(designed_ups()[:5], seed=1), turns=False)
    with pytest.raises(CalibrationError, match="5 static orientations; at least 6"):
        calibrate(t, gyro, accel, H, H, lat=math.radians(LAT))


def test_gyro_turns_about_one_direction_refused():
    """Turns only with the block resting with ±x or ±z up: the rotation axes span only the
    x-z plane, the gyros' axis components along y (and so their scale factors) are not
    separable."""
    ups = designed_ups()
    turns = [abs(u[1]) < 1e-12 and np.max(np.abs(u)) > 0.99 for u in ups]
    assert sum(turns) == 4
    t, gyro, accel, *_ = simulate(_positions_up(ups, seed=2), turns=turns)
    with pytest.raises(CalibrationError) as exc:
        calibrate(t, gyro, accel, H, H, lat=math.radians(LAT))
    msg = str(exc.value)
    print("\n" + msg)
    assert msg.startswith("gyros") and "cannot resolve" in msg and "gyro 1 scale factor / axis" in msg


def test_cli_calibrate_generic_log(run, tmp_path):
    from redins.cli.app import app
    from redins.io.logio import write_sidecar

    t, gyro, accel, gb, ab, g, res = run
    cols = {"t": t}
    for k in range(4):
        cols[f"gyro_{k + 1}"] = gyro[:, k]
        cols[f"accel_{k + 1}"] = accel[:, k]
    log = tmp_path / "cal_run.parquet"
    pd.DataFrame(cols).to_parquet(log)
    write_sidecar(log, {"geometry": {"gyro": "pyramid", "accel": "pyramid", "mounting": "identity"},
                        "initial": {"lat": LAT, "lon": 10.0, "alt": ALT}})
    out = tmp_path / "cal.toml"
    r = CliRunner().invoke(app, ["calibrate", str(log), "-o", str(out)])
    assert r.exit_code == 0, r.output
    cal = load_calibration(out)
    np.testing.assert_allclose(cal.for_kind("accel", 4, H).bias, res.accel.bias, rtol=1e-9)
    assert "gyro 4" in r.output
