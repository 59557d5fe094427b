"""Pre-processing (nav/preprocess.py): decimation/averaging against numpy means,
statefulness across arbitrary block splits, lost and NaN samples, counter wrap,
counts → units against the simulated modules, the calibration file (schema, errors
naming file/key/reason, round trip) and the calibration model against its inverse."""

from __future__ import annotations

import math

import numpy as np
import pytest

from redins.geometry import axes as geo
from redins.nav.fusion import ls_fuse
from redins.nav.preprocess import (
    EP_EMPTY,
    EP_FLUSHED,
    EP_PARTIAL,
    EP_RESTART,
    S_SAT,
    S_ZERO,
    Calibration,
    CalibrationFile,
    Decimator,
    Preprocessor,
    counts_to_units,
    load_calibration,
    save_calibration,
)
from redins.core.errors import ConfigError

ADC = 1000.0


def _stream(rng, m, C=3):
    return rng.normal(size=(m, C)), (np.arange(m) + 1) / ADC


def _concat(blocks):
    keys = ("t", "dt", "mean", "count", "n_sat", "n_status", "n_zero", "flags")
    return {k: np.concatenate([getattr(b, k) for b in blocks]) for k in keys}


# ------------------------------------------------------------------ decimation

def test_epochs_are_means_of_n_samples_whatever_the_block_split():
    """Complete epochs equal the numpy means of n consecutive samples, end time = the
    time of the epoch's last sample, dt = n/f; pushing the stream in random pieces gives
    exactly the same epochs as one push (state carried across blocks)."""
    rng = np.random.default_rng(1)
    n, m = 10, 10_007
    v, t = _stream(rng, m)
    one = Decimator(n, ADC, 3).push(v, t)
    assert len(one) == m // n  # the 7 trailing samples wait for the next block
    assert np.allclose(one.mean, v[: (m // n) * n].reshape(-1, n, 3).mean(axis=1), atol=1e-15)
    assert np.allclose(one.t, t[n - 1:(m // n) * n:n], atol=1e-12)
    assert np.allclose(one.dt, n / ADC) and np.all(one.flags == 0) and np.all(one.count == n)
    for seed in range(5):
        cuts = np.sort(np.random.default_rng(seed).integers(0, m, 12))
        d = Decimator(n, ADC, 3)
        parts = [d.push(v[a:b], t[a:b]) for a, b in zip(np.r_[0, cuts], np.r_[cuts, m])]
        got = _concat(parts)
        for k in ("t", "mean", "count", "flags"):
            assert np.array_equal(got[k], getattr(one, k))
        fl = d.flush()
        assert len(fl) == 1 and fl.flags[0] & EP_FLUSHED and fl.flags[0] & EP_PARTIAL
        assert fl.count[0, 0] == 7 and fl.dt[0] == pytest.approx(7 / ADC) and fl.t[0] == pytest.approx(t[-1])
        assert np.allclose(fl.mean[0], v[-7:].mean(axis=0))


def test_lost_and_nan_samples_are_left_out_and_flagged():
    """Samples lost on the bus (counter gaps) and NaN samples are left out of the mean; the
    epoch is flagged partial with its sample count; a whole missing epoch is emitted as NaN
    (flag EMPTY) on the regular time grid."""
    rng = np.random.default_rng(2)
    n = 10
    c = np.arange(100)
    v, t = _stream(rng, 100, 2)
    keep = np.ones(100, bool)
    keep[[5, 6]] = False  # lost in epoch 0
    keep[30:40] = False  # epoch 3 lost entirely
    keep[49] = False  # last sample of epoch 4 lost: its time is extrapolated
    v[71, 1] = np.nan  # a NaN in one channel of epoch 7
    d = Decimator(n, ADC, 2)
    b = d.push(v[keep], t[keep], counter=c[keep])
    assert len(b) == 10  # the last epoch is emitted as soon as its last sample arrives
    assert np.allclose(b.t, (np.arange(10) + 1) * n / ADC, atol=1e-12)
    assert list(b.count[:, 0]) == [8, 10, 10, 0, 9, 10, 10, 10, 10, 10]
    assert list(b.count[:, 1]) == [8, 10, 10, 0, 9, 10, 10, 9, 10, 10]
    assert b.flags[0] & EP_PARTIAL and b.flags[3] & EP_EMPTY and b.flags[4] & EP_PARTIAL
    assert b.flags[7] & EP_PARTIAL and b.flags[1] == 0
    assert np.allclose(b.mean[0], v[[0, 1, 2, 3, 4, 7, 8, 9]].mean(axis=0))
    assert np.all(np.isnan(b.mean[3]))
    assert b.mean[7, 1] == pytest.approx(np.nanmean(v[70:80, 1]))


def test_counter_wrap_and_restart():
    """The uint32 ADC counter wraps without a glitch; a big step back is a sender restart
    (the epoch in progress is closed, partial; the next ones are re-anchored and flagged)."""
    rng = np.random.default_rng(3)
    n = 4
    c = (np.arange(40, dtype=np.int64) + 2**32 - 20) % 2**32
    v, t = _stream(rng, 40, 1)
    b = Decimator(n, ADC, 1).push(v, t, counter=c.astype(np.uint32))
    assert len(b) == 10 and np.all(b.count == n) and np.all(b.flags == 0)
    assert np.allclose(b.mean[:, 0], v[:, 0].reshape(10, n).mean(axis=1))
    d = Decimator(n, ADC, 1)
    b1 = d.push(v[:38], t[:38], counter=np.arange(5000, 5038))
    assert len(b1) == 9
    v2, _ = _stream(rng, 12, 1)
    b2 = d.push(v2, t[37] + (np.arange(12) + 1) / ADC, counter=np.arange(12))
    assert b2.count[0, 0] == 2 and b2.flags[0] & EP_PARTIAL and b2.mean[0, 0] == pytest.approx(v[36:38, 0].mean())
    assert len(b2) == 4 and b2.flags[1] & EP_RESTART and not b2.flags[2] & EP_RESTART
    assert np.allclose(b2.mean[1:, 0], v2[:, 0].reshape(3, n).mean(axis=1))


def test_duplicates_are_dropped():
    v, t = _stream(np.random.default_rng(4), 20, 1)
    c = np.arange(20)
    idx = np.r_[np.arange(10), 7, 8, np.arange(10, 20)]
    d = Decimator(5, ADC, 1)
    b = d.push(v[idx], t[idx], counter=c[idx])
    assert d.dropped == 2 and np.allclose(b.mean[:, 0], v[:20, 0].reshape(4, 5).mean(axis=1))


# ------------------------------------------------------------------ counts → units

def test_counts_to_units_match_the_modules_and_flag_rails():
    """The preset's ADC scale (2·range/2^bits, offset 0) turns ModuleBank codes into exactly
    the bank's values; end codes are flagged saturated, code 0 dead-code."""
    from redins.sim.faults import Fault
    from redins.sim.modules import ModuleBank
    from redins.sensors.presets import load_sensor_preset

    P = load_sensor_preset("paper")
    H = geo.axes("pyramid")
    bank = ModuleBank("gyro", P, H, seed=5, faults=[Fault(kind="gyro", index=4, type="bias_step",
                                                            t_start=0.05, magnitude=100.0)])
    t = (np.arange(100) + 1) / ADC
    o = bank.step(np.tile([0.2, -0.1, 0.05], (100, 1)), t=t)
    p = P.params("gyro")
    v, f = counts_to_units(o.counts, 2 * p.range / 2 ** p.adc_bits, 0.0, p.adc_bits)
    assert np.array_equal(v, o.value)
    assert np.array_equal((f & S_SAT) != 0, (o.status & 1) != 0) and (f[60:, 3] & S_SAT).all()
    assert np.array_equal((f & S_ZERO) != 0, o.counts == 0)


# ------------------------------------------------------------------ calibration file

CAL_TOML = """
version = 1
[meta]
source = "unit test"

[[gyro]]
index = 2
bias = 1.0e-3
scale_factor = 2.0e-3
axis = [0.5, 0.3, 0.8]
temp_ref_c = 20.0
bias_tc = [1.0e-5, -2.0e-7]
sf_tc = 5.0e-5

[[accel]]
index = 1
bias = 0.02
adc_scale = 0.05
adc_offset = 1.5
"""


def test_calibration_load_apply_and_round_trip(tmp_path):
    p = tmp_path / "cal.toml"
    p.write_text(CAL_TOML)
    cal = load_calibration(p)
    H = geo.axes("pyramid")
    H[1] = np.array([0.5, 0.3, 0.8]) / np.linalg.norm([0.5, 0.3, 0.8]) * 0.999 + 0.001 * H[1]
    cg = cal.for_kind("gyro", 4, H)
    assert np.allclose(cg.axes[1], np.array([0.5, 0.3, 0.8]) / np.linalg.norm([0.5, 0.3, 0.8]))
    assert np.allclose(cg.axes[[0, 2, 3]], H[[0, 2, 3]] / np.linalg.norm(H[[0, 2, 3]], axis=1)[:, None])
    # inverse of the model: z = (1 + s(T))·true + b(T)
    rng = np.random.default_rng(6)
    T = 20.0 + rng.uniform(-30, 40, (50, 4))
    true = rng.normal(size=(50, 4))
    dT = T[:, 1] - 20.0
    b = 1e-3 + 1e-5 * dT - 2e-7 * dT ** 2
    s = 2e-3 + 5e-5 * dT
    z = true.copy()
    z[:, 1] = (1 + s) * true[:, 1] + b
    out = cg.apply(z, T)
    assert np.allclose(out, true, atol=1e-14)
    q = tmp_path / "back.toml"
    save_calibration(q, cal)
    again = load_calibration(q)
    assert again.data == cal.data
    ca = again.for_kind("accel", 4, H)
    assert ca.adc_scale[0] == 0.05 and ca.adc_offset[0] == 1.5 and np.isnan(ca.adc_scale[1])


@pytest.mark.parametrize("text, key, reason", [
    ("[[gyro]]\nindex = 1\nbais = 0.1\n", "gyro.0.bais", "Extra inputs"),
    ("[[gyro]]\nindex = 1\n[[gyro]]\nindex = 1\n", "(top level)", "given twice"),
    ("[[gyro]]\nindex = 0\n", "gyro.0.index", "greater than or equal to 1"),
    ("[[gyro]]\nindex = 1\nscale_factor = 0.7\n", "gyro.0.scale_factor", "less than 0.5"),
    ("[[gyro]]\nindex = 1\naxis = [0, 0]\n", "gyro.0.axis", "axis must be"),
    ("[[gyro]]\nindex = 1\naxis = [0, 0, 0]\n", "gyro.0.axis", "non-zero"),
    ("[[accel]]\nindex = 1\nbias = 'x'\n", "accel.0.bias", "valid number"),
    ("[[gyro]]\nindex = 1\nbias_tc = [1, 2, 3, 4, 5]\n", "gyro.0.bias_tc", "coefficients"),
    ("version = 2\n", "version", "unsupported"),
    ("[[gyro]]\nindex = 1\nbias = \n", None, "not valid TOML"),
])
def test_calibration_errors_name_file_key_reason(tmp_path, text, key, reason):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as ei:
        load_calibration(p)
    msg = str(ei.value)
    assert str(p) in msg and reason in msg
    if key is not None:
        assert f"key '{key}'" in msg


def test_calibration_errors_against_the_block(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[[gyro]]\nindex = 5\n")
    with pytest.raises(ConfigError, match=r"c.toml: key 'gyro.0.index': module 5 but the block has only 4"):
        load_calibration(p).for_kind("gyro", 4, geo.axes("pyramid"))
    p.write_text("[[gyro]]\nindex = 1\naxis = [-0.8, 0.4, 0.5]\n")
    with pytest.raises(ConfigError, match=r"key 'gyro.0.axis': .* from the nominal axis"):
        load_calibration(p).for_kind("gyro", 4, geo.axes("pyramid"))
    with pytest.raises(ConfigError, match="file not found"):
        load_calibration(tmp_path / "missing.toml")


# ------------------------------------------------------------------ end to end

def test_preprocessor_calibrates_module_errors_and_returns_actual_axes():
    """Modules with turn-on bias, scale-factor error, misalignment and temperature
    coefficients (no noise, no filter): counts → epochs → calibration with the bank's own
    constants recovers the true projections on the actual axes to within the quantisation
    (LSB/2 per sample, hence per epoch mean), and LS with the calibrated axes recovers the
    rate to that level, while the nominal axes leave the misalignment error."""
    from redins.sim.modules import ModuleBank
    from redins.sensors.presets import load_sensor_preset

    P = load_sensor_preset("paper")
    pg = P.params("gyro").replace(white_density=0.0, bias_instability=0.0, rate_random_walk=0.0, filter_order=0,
                                  nonlinearity=0.0, g_sensitivity=0.0, misalignment=5e-3, temp_noise_c=0.0,
                                  temp_resolution_c=0.0, temp_offset_c=0.0)
    pa = P.params("accel")
    H = geo.axes("cone:5")
    bank = ModuleBank("gyro", pg, H, seed=7)
    n, m = 10, 2000
    t = (np.arange(m) + 1) / ADC
    rng = np.random.default_rng(8)
    x = np.repeat(rng.normal(size=(m // 100, 3)) * 0.5, 100, axis=0)  # piecewise-constant rates
    temp = 25.0 + np.linspace(-15, 20, m)[:, None] * np.ones((1, 5))
    o = bank.step(x, temp_c=temp, t=t)
    cal = CalibrationFile(gyro=[dict(index=k + 1, bias=float(bank.bias_turn_on[k]),
                                     scale_factor=float(bank.scale_factor_error[k]),
                                     axis=[float(a) for a in bank.axes[k]], temp_ref_c=pg.t_ref_c,
                                     bias_tc=float(bank.bias_tempco[k]), sf_tc=float(bank.scale_factor_tempco[k]))
                               for k in range(5)])
    pp = Preprocessor(n, pg, pa, H, geo.axes("pyramid"), calibration=Calibration(cal))
    acc = np.zeros((m, 4), np.int16)
    e = pp.push(t, o.counts, acc, temp_gyro=o.temp_meas, temp_accel=np.full((m, 4), 25.0))
    assert len(e) == m // n and np.allclose(pp.h_gyro, bank.axes)
    xm = x.reshape(-1, n, 3).mean(axis=1)
    proj = xm @ bank.axes.T
    err = np.abs(e.gyro - proj).max()
    lsb = bank.lsb
    print(f"calibrated epoch error {err:.3g} rad/s (LSB/2 = {lsb / 2:.3g}); misalignment 5 mrad")
    # piecewise-constant input: every sample of an epoch rounds alike, so the epoch error is
    # one rounding error ≤ LSB/2, divided by 1 + s(T) (|s| < 0.5 %) plus the bias change of
    # the temperature ramp within an epoch (< 1e-5 rad/s): 1 % margin
    assert err <= 0.5 * lsb * 1.01
    x_cal = ls_fuse(e.gyro, pp.h_gyro)[0]
    x_nom = ls_fuse(e.gyro, H)[0]
    bound = 0.5 * lsb * geo.gdop(H) * math.sqrt(5)  # |A e| ≤ ‖A‖_F·|e|_∞·√N
    print(f"LS error with calibrated axes {np.abs(x_cal - xm).max():.3g}, nominal axes {np.abs(x_nom - xm).max():.3g}")
    assert np.abs(x_cal - xm).max() <= bound
    assert np.abs(x_nom - xm).max() > 2 * np.abs(x_cal - xm).max()
    # flags: no saturation, accel codes all zero → dead-code flag on every accel epoch
    assert not e.sat_gyro.any() and e.dead_accel.all() and not e.dead_gyro.any()


def test_preprocessor_holds_missing_temperatures_and_reads_packets():
    from redins.io.bus import BusDecoder, encode_imu_block
    from redins.sensors.presets import load_sensor_preset

    P = load_sensor_preset("paper")
    pg, pa = P.params("gyro"), P.params("accel")
    H = geo.axes("pyramid")
    cal = CalibrationFile(gyro=[dict(index=1, bias_tc=1e-3, temp_ref_c=25.0)])
    pp = Preprocessor(4, pg, pa, H, H, calibration=Calibration(cal))
    m = 16
    g = np.full((m, 4), 100, np.int16)
    a = np.full((m, 4), -5, np.int16)
    tg = np.full((m, 4), 35.0)
    tg[8:, 0] = np.nan  # the temperature of gyro 1 stops: held at 35 °C
    t_us = (np.arange(m) + 1) * 1000
    st = np.zeros(m, np.uint16)
    st[5] = 0b0100  # gyro 3 status bit in one sample
    frames = encode_imu_block(0, t_us, g, a, tg, np.full((m, 4), 30.0), status_gyro=st)
    dec = BusDecoder()
    blk = dec.feed(frames)
    e = pp.push_packets(blk.imu)
    lsb = 2 * pg.range / 2 ** pg.adc_bits
    assert len(e) == 4
    assert np.allclose(e.gyro[:, 0], 100 * lsb - 1e-3 * 10.0)
    assert np.allclose(e.gyro[:, 1], 100 * lsb)
    assert e.temp_held_gyro[2:, 0].all() and not e.temp_held_gyro[:2].any()
    assert list(e.status_gyro[:, 2]) == [False, True, False, False]
    assert np.allclose(e.accel, -5 * 2 * pa.range / 2 ** pa.adc_bits)
