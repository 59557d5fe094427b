"""Zero-velocity and zero-angular-rate updates (aids ``zupt``, ``zaru``, nav/ekf/rest.py)
against independent truths:

* a block at rest (closed-form increments of the Earth rate seen by a level block, specific
  force −g) with an injected constant gyro bias and the filter's own white-noise model: with
  ZUPT/ZARU the estimated gyro bias must reach the injected value within 3 of the filter's
  own σ on every axis, the velocity stay at the truth (0) within 3σ with σ at the ZUPT's
  figure, and the free-inertial run (no aids) drift far beyond it;
* the ``short`` scenario (analytic kinematics of the trajectory generator, GNSS from the
  truth plus white noise): the rest detector must fire on the 60 s hold and never in a
  window in which the truth moved.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from redins.core import earth
from redins.core import rotations as rot
from redins.nav.chain import InitialState
from redins.nav.ekf import AIDS, EKFConfig, NavFilter

D2R = math.pi / 180.0
RATE = 100.0
DT = 1.0 / RATE
LAT0, LON0, ALT0 = math.radians(47.975), math.radians(47.9), 120.0
I_ZUPT, I_ZARU = AIDS.index("zupt"), AIDS.index("zaru")


def _at_rest(rng, cfg, duration, bias_g, heading=20.0 * D2R):
    """Increments (m,3) of a level block at rest at heading ``heading``: the Earth rate in
    body axes plus a constant gyro bias (rad/s) and white noise of the filter's figures;
    specific force −g plus white noise."""
    m = int(duration * RATE)
    q = rot.euler_to_quat(0.0, 0.0, heading)
    c_bn = rot.quat_to_dcm(q)
    w_b = c_bn.T @ earth.earth_rate_ned(LAT0)
    f_b = c_bn.T @ np.array([0.0, 0.0, -earth.gravity(LAT0, ALT0)])
    dth = (w_b + bias_g) * DT + np.asarray(cfg.gyro_arw) * math.sqrt(DT) * rng.standard_normal((m, 3))
    dv = f_b * DT + np.asarray(cfg.accel_vrw) * math.sqrt(DT) * rng.standard_normal((m, 3))
    return dth, dv, q


def _run_blocks(nf, dth, dv, nb, aids=None):
    """Process in blocks of nb epochs; return the last block and the per-block counts."""
    m = dth.shape[0]
    upd = []
    last = None
    for j in range(0, m, nb):
        sl = slice(j, min(m, j + nb))
        n = sl.stop - sl.start
        last = nf.process(np.full(n, DT), dth[sl], dv[sl], {k: v[sl] for k, v in (aids or {}).items()})
        upd.append(last.n_updates.copy())
    return last, np.array(upd)


def test_zupt_zaru_static_bias_and_velocity_converge_to_truth():
    cfg = EKFConfig(aids=("zupt", "zaru"))
    rng = np.random.default_rng(7)
    bias = np.array([40.0, -25.0, 60.0]) * D2R / 3600.0  # rad/s, well inside σ0 = 100 °/h
    duration = 600.0
    dth, dv, q = _at_rest(rng, cfg, duration, bias)
    init = InitialState(0.0, LAT0, LON0, ALT0, np.zeros(3), q)
    nf = NavFilter(init, cfg)
    b, upd = _run_blocks(nf, dth, dv, int(RATE))
    windows = duration / cfg.rest_window
    # the detector, judged against the filter's own noise figures, finds the rest
    assert upd[:, I_ZUPT].sum() >= 0.95 * windows
    assert upd[:, I_ZARU].sum() >= 0.95 * windows
    assert b.at_rest[-1]
    # gyro bias: the estimate reaches the injected truth within 3 of the filter's own σ,
    # and the σ has converged from 100 °/h to a few °/h
    err_b = b.bias[-1, :3] - bias
    sig_b = b.bias_sigma[-1, :3]
    assert np.all(np.abs(err_b) <= 3.0 * sig_b), (err_b / sig_b)
    assert np.all(sig_b < 5.0 * D2R / 3600.0), sig_b * 3600.0 / D2R
    # velocity: the truth is 0; error within 3σ, σ at the ZUPT's own figure
    v = b.nav[-1, 3:6]
    sig_v = b.sigma[-1, 3:6]
    assert np.all(np.abs(v) <= 3.0 * sig_v), (v, sig_v)
    assert np.all(sig_v <= 2.0 * cfg.zupt_sigma)
    # without them (free inertial from the same data) the velocity runs away
    nf0 = NavFilter(init, EKFConfig(aids=()))
    b0, _ = _run_blocks(nf0, dth, dv, int(RATE))
    assert np.linalg.norm(b0.nav[-1, 3:6]) > 100.0 * np.linalg.norm(v)


def test_zaru_alone_observes_the_heading_gyro_bias():
    """The vertical gyro bias is not observable at rest from the velocity (ZUPT): ZARU
    measures it directly."""
    rng = np.random.default_rng(11)
    bias = np.array([0.0, 0.0, 80.0]) * D2R / 3600.0
    for aids, converges in ((("zupt",), False), (("zupt", "zaru"), True)):
        cfg = EKFConfig(aids=aids)
        dth, dv, q = _at_rest(rng, cfg, 300.0, bias)
        nf = NavFilter(InitialState(0.0, LAT0, LON0, ALT0, np.zeros(3), q), cfg)
        b, _ = _run_blocks(nf, dth, dv, int(RATE))
        sig_z = b.bias_sigma[-1, 2] * 3600.0 / D2R
        assert (sig_z < 10.0) == converges, sig_z


def test_unknown_aid_refused_with_the_known_ones():
    with pytest.raises(ValueError, match="known: .*zupt.*zaru"):
        EKFConfig(aids=("zupt", "zero-velocity"))


@pytest.fixture(scope="module")
def short_truth():
    from redins.sim.scenario import load_scenario
    from redins.sim.trajectory import TrajectoryGenerator, TruthChunk

    gen = TrajectoryGenerator(load_scenario("short"))
    tr = TruthChunk.concatenate(list(gen.chunks(RATE, 600.0)))
    return gen.initial_state(), tr


def test_rest_detector_fires_at_rest_and_never_in_motion_of_short(short_truth):
    s0, tr = short_truth
    m = len(tr)
    cfg = EKFConfig(aids=("gnss_pos", "gnss_vel", "zupt", "zaru"))
    rng = np.random.default_rng(3)
    dth = tr.dtheta + np.asarray(cfg.gyro_arw) * math.sqrt(DT) * rng.standard_normal((m, 3))
    dv = tr.dv + np.asarray(cfg.accel_vrw) * math.sqrt(DT) * rng.standard_normal((m, 3))
    # GNSS at 5 Hz: the truth plus white noise of the filter's figures
    k = np.arange(int(RATE / 5) - 1, m, int(RATE / 5))
    rm, rn = earth.radii(float(tr.lat[0]))
    gp = np.full((m, 3), np.nan)
    gv = np.full((m, 3), np.nan)
    e = rng.standard_normal((k.size, 3)) * np.asarray(cfg.gnss_pos_white)
    gp[k, 0] = tr.lat[k] + e[:, 0] / (rm + tr.alt[k])
    gp[k, 1] = tr.lon[k] + e[:, 1] / ((rn + tr.alt[k]) * np.cos(tr.lat[k]))
    gp[k, 2] = tr.alt[k] - e[:, 2]
    gv[k] = tr.vel_ned[k] + rng.standard_normal((k.size, 3)) * np.asarray(cfg.gnss_vel_white)
    init = InitialState(0.0, s0.lat, s0.lon, s0.alt, np.asarray(s0.vel_ned), np.asarray(s0.q))
    nf = NavFilter(init, cfg)
    nb = int(RATE / cfg.cov_rate_hz)  # one block per filter epoch: a decision is in one block
    _, upd = _run_blocks(nf, dth, dv, nb, {"gnss_pos": gp, "gnss_vel": gv})
    speed = np.linalg.norm(tr.vel_ned, axis=1)
    hold_end = int(np.argmax(speed > 1e-3))  # first epoch the truth moves
    assert 50.0 <= hold_end * DT <= 61.0, hold_end * DT
    fired = np.flatnonzero(upd[:, I_ZUPT] > 0)
    assert fired.size >= 0.9 * hold_end * DT / cfg.rest_window  # fires on the hold
    # a false detection is one whose window violates the ZUPT's own measurement model
    # (v = 0 within zupt_sigma): the jerk-limited start of the take-off roll moves the truth
    # by millimetres per second before any IMU can see it, which the model covers
    w = int(round(cfg.rest_window * RATE)) + nb  # the window judged ends in this block
    for j in fired:
        end = (j + 1) * nb
        vmax = speed[max(0, end - w):end].max()
        assert vmax <= cfg.zupt_sigma, (j * nb * DT, vmax)
    moving = np.flatnonzero(speed > cfg.zupt_sigma)[0]
    assert fired.max() * nb < moving  # nothing once the truth moves
    # both updates are applied at the same decisions
    assert np.array_equal(upd[:, I_ZUPT] > 0, upd[:, I_ZARU] > 0)


_STATIC_LOG = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "px4-vtol-static.ulg"


def test_real_static_log_zupt_reduces_velocity_error(tmp_path):
    """px4-vtol-static.ulg: 6.5 s of a VTOL on the ground (truth: velocity 0)."""
    log = _STATIC_LOG.resolve()
    if not log.exists():
        pytest.skip(f"real sample log {log} absent (shared/data not mounted)")
    import pandas as pd

    from redins.cli.app import app
    from click.testing import CliRunner

    runner = CliRunner()
    speeds = {}
    for name, aid in (("without", "baro,mag,gnss"), ("with", "baro,mag,gnss,zupt,zaru")):
        out = tmp_path / f"{name}.csv"
        r = runner.invoke(app, ["nav", str(log), "--out", str(out), "--align", "--aid", aid])
        assert r.exit_code == 0, r.output
        df = pd.read_csv(out)
        v = df[["vn", "ve", "vd"]].to_numpy()
        speeds[name] = float(np.sqrt(np.mean(np.sum(v[len(v) // 2:] ** 2, axis=1))))
    assert speeds["with"] < speeds["without"], speeds
