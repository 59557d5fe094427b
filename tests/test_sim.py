"""The simulator end to end: truth consistency through `redins nav`, reproducibility,
faults in the log, files and sidecar."""

import math

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from redins.cli.app import app
from redins.evaluation.errors import nav_errors
from redins.io.logio import read_table
from redins.sim.run import Simulator, write_simulation

runner = CliRunner()


@pytest.mark.slow
def test_perfect_sensors_reproduce_first_hour_of_paper(tmp_path):
    """Perfect sensors (no errors, no quantisation) through `redins nav`, free inertial
    (no aiding at all, vertical channel free): the truth increments are exact enough
    that an hour of the paper flight is reproduced to < 5 m and < 0.01°."""
    sim = Simulator("paper", seed=0, ideal=True, fast=True)
    paths = write_simulation(sim, tmp_path, until=3600.0)
    out = tmp_path / "nav.parquet"
    res = runner.invoke(app, ["nav", str(paths["sensors"]), "--out", str(out), "--aid", "none"])
    assert res.exit_code == 0, res.output
    nav, truth = read_table(out), read_table(paths["truth"])
    err = nav_errors(nav, truth)
    assert err["t"][-1] >= 3599.0 and len(err["t"]) >= 3600
    print(f"paper, 1 h, perfect sensors: max horizontal {err['horizontal'].max():.3f} m, "
          f"max vertical {np.abs(err['down']).max():.3f} m, max attitude {err['attitude'].max():.2e} deg")
    assert err["horizontal"].max() < 5.0
    assert err["attitude"].max() < 0.01


def test_adc_path_perfect_sensors_match_truth(tmp_path):
    """The 1 kHz ADC path with ideal modules, averaged by the navigation computer's
    decimation, gives the same epochs as the truth: 10 min of `short` < 0.5 m."""
    sim = Simulator("short", seed=3, ideal=True)
    paths = write_simulation(sim, tmp_path, until=600.0)
    out = tmp_path / "nav.parquet"
    res = runner.invoke(app, ["nav", str(paths["sensors"]), "--out", str(out), "--aid", "none"])
    assert res.exit_code == 0, res.output
    err = nav_errors(read_table(out), read_table(paths["truth"]))
    print(f"short, ADC path, perfect: horizontal {err['horizontal'].max():.3f} m, attitude {err['attitude'].max():.2e} deg")
    assert err["horizontal"].max() < 0.5
    assert err["attitude"].max() < 1e-3
    adc = read_table(paths["adc"])
    assert len(adc) == 600_000  # 1 kHz for 600 s
    assert {"gyro_1", "accel_4", "status_gyro", "temp_gyro_1"} <= set(adc.columns)


def test_adc_epochs_are_the_decimators_means():
    """The ADC path's epoch values are, bit for bit, what the navigation computer's
    decimation (nav.preprocess.Decimator) makes of the raw ADC samples; the epoch truth
    is the ADC-rate truth at every n-th sample with the increments summed over the epoch."""
    from redins.nav.preprocess import Decimator
    from redins.sim.run import _epoch_truth
    from redins.sim.truth import TruthChunk

    sim = Simulator("short", seed=5)
    n, ng, na = sim.n_avg, sim.h_gyro.shape[0], sim.h_accel.shape[0]
    dec = Decimator(n, sim.imu_rate, 2 * (ng + na))
    blocks = list(sim.blocks(7.0, until=20.0))
    assert sum(len(b.log["t"]) for b in blocks) == 20 * int(sim.nav_rate)
    for blk in blocks:
        a = blk.adc
        raw = np.column_stack([a["gyro_counts"] * sim.gyros.adc_scale, a["accel_counts"] * sim.accels.adc_scale,
                               a["temp_gyro"], a["temp_accel"]])
        ep = dec.push(raw, a["t"])
        np.testing.assert_array_equal(ep.t, blk.log["t"])
        cols = ([f"gyro_{k + 1}" for k in range(ng)] + [f"accel_{k + 1}" for k in range(na)]
                + [f"temp_gyro_{k + 1}" for k in range(ng)] + [f"temp_accel_{k + 1}" for k in range(na)])
        np.testing.assert_array_equal(ep.mean, np.column_stack([blk.log[c] for c in cols]))
    # the epoch truth of the ADC path = the full 1 kHz truth decimated
    full = TruthChunk.concatenate(list(sim.traj.chunks(sim.imu_rate, 7.0)))
    ref = _epoch_truth(full.slice(0, 20_000), n, TruthChunk)
    got = TruthChunk.concatenate([b.truth for b in blocks])
    for f in ("t", "lat", "lon", "alt", "vel_ned", "q", "euler", "omega_b", "f_b", "dtheta", "dv", "airspeed",
              "wind_ned"):
        x, y = getattr(got, f), getattr(ref, f)
        assert np.abs(x - y).max() <= 1e-15 * max(1.0, np.abs(y).max()), f


def _log(sim, until):
    cols = {}
    for blk in sim.blocks(30.0, with_adc=False, until=until):
        for k, v in blk.log.items():
            cols.setdefault(k, []).append(v)
    return {k: np.concatenate(v) for k, v in cols.items()}


@pytest.mark.parametrize("fast", [True, False])
def test_seeded_runs_reproducible(fast):
    a = _log(Simulator("short", seed=11, fast=fast), 40.0)
    b = _log(Simulator("short", seed=11, fast=fast), 40.0)
    c = _log(Simulator("short", seed=12, fast=fast), 40.0)
    for k in a:
        assert np.array_equal(a[k], b[k], equal_nan=True), k
    assert not np.allclose(a["gyro_1"], c["gyro_1"])
    assert not np.allclose(a["baro_p"][np.isfinite(a["baro_p"])], c["baro_p"][np.isfinite(c["baro_p"])])


@pytest.mark.parametrize("fast", [True, False])
def test_without_threads_the_same_log(fast):
    """Simulator(threads=False) runs the banks, the aiding and the truth in the calling
    thread (a campaign's workers): each stage draws from its own stream, so the log is the
    same bits as with the helper threads, ADC samples included."""
    a = _log(Simulator("short", seed=7, fast=fast), 40.0)
    b = _log(Simulator("short", seed=7, fast=fast, threads=False), 40.0)
    assert a.keys() == b.keys() and len(a["t"]) == 4000  # 0.01 … 40 s at 100 Hz
    for k in a:
        assert np.array_equal(a[k], b[k], equal_nan=True), k
    if not fast:
        ra = [blk.adc for blk in Simulator("short", seed=7).blocks(30.0, until=20.0)]
        rb = [blk.adc for blk in Simulator("short", seed=7, threads=False).blocks(30.0, until=20.0)]
        assert len(ra) == len(rb) > 0
        for x, y in zip(ra, rb):
            assert x.keys() == y.keys()
            for k in x:
                assert np.array_equal(x[k], y[k], equal_nan=True), k


@pytest.mark.parametrize("fast", [True, False])
def test_fault_in_log_at_scheduled_time_and_size(fast):
    """A bias step of 0.5 °/s on gyro 2 at t = 20 s: the log of the same seed with and
    without the fault differs by exactly that step in gyro 2 after 20 s, nowhere else."""
    step = math.radians(0.5)
    fault = {"kind": "gyro", "index": 2, "type": "bias_step", "t_start": 20.0, "magnitude_dps": 0.5}
    base = _log(Simulator("short", seed=5, fast=fast), 40.0)
    flt = _log(Simulator("short", seed=5, fast=fast, faults=[fault]), 40.0)
    d = flt["gyro_2"] - base["gyro_2"]
    t = base["t"]
    before, after = t <= 19.9, t >= 20.1  # the module filter smooths ~ms around the step
    assert np.abs(d[before]).max() < 1e-12
    lsb = 0.0026  # rad/s per count of the paper gyro (preset range / 12 bits), averaged over n
    assert abs(np.mean(d[after]) - step) < 0.05 * step
    assert np.abs(d[after] - step).max() < lsb
    for k in ("gyro_1", "gyro_3", "gyro_4", "accel_1", "accel_2"):
        assert np.array_equal(flt[k], base[k]), k


def test_simulate_cli_files_and_sidecar_drive_nav(tmp_path):
    out = tmp_path / "run"
    res = runner.invoke(app, ["simulate", "short", "--out", str(out), "--seed", "2", "--duration", "30",
                              "--config", "orthogonal"])
    assert res.exit_code == 0, res.output
    for name in ("truth.parquet", "sensors.parquet", "sensors.toml", "adc.parquet"):
        assert (out / name).exists(), name
    log = read_table(out / "sensors.parquet")
    assert [c for c in log.columns if c.startswith("gyro_")] == ["gyro_1", "gyro_2", "gyro_3"]
    assert abs(log["t"].iloc[-1] - 30.0) < 1e-9 and log["t"].iloc[0] == 0.0
    for col in ("mag_x", "baro_p", "gnss_lat", "temp_gyro_1"):
        assert col in log.columns
    # the sidecar is enough for `redins nav`
    res = runner.invoke(app, ["nav", str(out / "sensors.parquet"), "--out", str(out / "nav.csv")])
    assert res.exit_code == 0, res.output
    nav = pd.read_csv(out / "nav.csv")
    assert len(nav) == len(log) - 1
    res = runner.invoke(app, ["plot", "track", str(out)])
    assert res.exit_code == 0 and (out / "track.png").stat().st_size > 10_000


def test_simulate_refuses_bad_scenario(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[start]\nlat = 123.0\nlon = 47.9\n')
    from redins.core.errors import ConfigError

    with pytest.raises(ConfigError) as exc:
        Simulator(str(bad))
    assert "bad.toml" in str(exc.value) and "start.lat" in str(exc.value)
    with pytest.raises(ConfigError) as exc:
        Simulator("short", faults=[{"kind": "gyro", "index": 2, "type": "melt", "t_start": 1.0}])
    assert "faults" in str(exc.value) and "type" in str(exc.value)
