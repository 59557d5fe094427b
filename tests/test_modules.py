"""Inertial sensor modules (sim/modules.py, faults.py, temperature.py, presets.py), checked
against independent truths: closed-form Allan variances of white noise, Gauss-Markov
processes and random walk, the IEEE flicker floor 0.664·B, LSB/√12 quantisation noise,
end-code saturation, exact epoch-mean statistics of a filtered white noise computed here
from the filter's impulse response, chi-square bounds on per-module draws, Poisson bounds
on spike counts, ISA lapse rate and exponential warm-up in closed form."""

from __future__ import annotations

import math

import allantools
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy import signal
from scipy.stats import chi2

from redins.core.errors import ConfigError
from redins.sim.faults import Fault
from redins.sim.modules import STATUS_DEAD, STATUS_SATURATED, ModuleBank, make_imu, status_word
from redins.sensors.presets import FLICKER_ADEV_FACTOR, G0, load_sensor_preset, sensor_preset_names
from redins.sim.temperature import TemperatureProfile, isa_ambient_c

D2R = math.pi / 180.0
PAPER = load_sensor_preset("paper")
GYRO = PAPER.params("gyro")
ACC = PAPER.params("accel")
TACT = load_sensor_preset("tactical")


def _unit(a):
    a = np.asarray(a, float)
    return a / np.linalg.norm(a, axis=1)[:, None]


PYR = _unit([[0.8, 0.4, 0.45], [-0.8, 0.4, 0.45], [-0.8, -0.4, 0.45], [0.8, -0.4, 0.45]])


def _clean(p, **kw):
    """The same sensor type with every error switched off (only the ADC remains)."""
    base = dict(bias_turn_on=0.0, bias_instability=0.0, white_density=0.0, rate_random_walk=0.0,
                scale_factor=0.0, nonlinearity=0.0, misalignment=0.0, g_sensitivity=0.0,
                bias_tempco=0.0, scale_factor_tempco=0.0, filter_order=0, temp_noise_c=0.0,
                temp_offset_c=0.0, temp_resolution_c=0.0)
    base.update(kw)
    return p.replace(**base)


def _times(m, rate=1000.0, start=0):
    return (np.arange(m) + 1 + start) / rate


def _chi2_ok(stat, dof, p=1e-4):
    return chi2.ppf(p / 2, dof) < stat < chi2.ppf(1 - p / 2, dof)


# ---------------------------------------------------------------- closed-form Allan variances

def avar_gm(tau, sigma, T):
    """Allan variance of a first-order Gauss-Markov process (variance σ², correlation T)."""
    x = tau / T
    return sigma**2 * (2 * x - 3 + 4 * np.exp(-x) - np.exp(-2 * x)) / x**2


def avar_theory(p, tau):
    """White (ARW + quantisation at the ADC rate) + bias-instability GM bank (as documented
    in docs/sensors.md: T_i log-spaced, σ_i² = B²·ln r/π) + random walk K²τ/3."""
    lsb = 2 * p.range / 2**p.adc_bits
    white = p.white_density**2 + lsb**2 / (12 * p.adc_rate_hz)
    m = int(round(math.log10(p.flicker_tau_max / p.flicker_tau_min) * p.flicker_per_decade)) + 1
    Ts = np.geomspace(p.flicker_tau_min, p.flicker_tau_max, m)
    s2 = p.bias_instability**2 * math.log(Ts[1] / Ts[0]) / math.pi
    av = white / tau + p.rate_random_walk**2 * tau / 3
    for T in Ts:
        av = av + avar_gm(tau, math.sqrt(s2), T)
    return av


def mean_avar(values, rate, taus):
    av = []
    for k in range(values.shape[1]):
        t_used, ad, _, _ = allantools.oadev(values[:, k], rate=rate, data_type="freq", taus=taus)
        av.append(ad**2)
    return t_used, np.mean(av, axis=0)


# ------------------------------------------------------------------------------ presets

def test_shipped_presets_and_unit_conversion():
    names = sensor_preset_names()
    for n in ("paper", "tactical", "consumer", "ma20-tg100", "ma20-like", "tg100-like"):
        assert n in names
        p = load_sensor_preset(n)
        for kind in ("gyro", "accel"):
            q = p.params(kind)
            assert q.kind == kind and q.range > 0 and q.white_density > 0
    assert load_sensor_preset("ma20-tg100") == PAPER
    # datasheet units → SI, converted by hand
    assert GYRO.range == pytest.approx(300 * D2R)
    assert GYRO.white_density == pytest.approx(0.3 * D2R / 60)  # °/√h → rad/√s
    assert GYRO.bias_instability == pytest.approx(10 * D2R / 3600)
    assert GYRO.rate_random_walk == pytest.approx(3 * D2R / 3600 / 60)
    assert GYRO.g_sensitivity == pytest.approx(0.01 * D2R / G0)
    assert GYRO.misalignment == pytest.approx(1e-3)
    assert ACC.white_density == pytest.approx(150e-6 * G0)  # µg/√Hz → m/s²/√Hz
    assert ACC.bias_turn_on == pytest.approx(2e-3 * G0)
    assert TACT.params("accel").white_density == pytest.approx(0.029 / 60)  # m/s/√h
    assert TACT.params("gyro").bias_turn_on == pytest.approx(0.2 * D2R)  # °/s
    cons = load_sensor_preset("consumer").params("gyro")
    assert cons.white_density == pytest.approx(0.007 * D2R)  # °/s/√Hz
    mixed = load_sensor_preset("paper", gyro="tactical")
    assert mixed.gyro == TACT.gyro and mixed.accel == PAPER.accel


def _write(tmp_path, text):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    return f


BASE_TOML = """
[gyro]
range_dps = {rng}
arw_dpsh = 0.3
{gx}
[accel]
range_g = 10
vrw_ug_rthz = 100
"""


@pytest.mark.parametrize(
    "rng, gx, key, reason",
    [
        ("-5", "", "gyro.range_dps", "greater than 0"),
        ("300", "rnage_dps = 3", "gyro.rnage_dps", "Extra inputs are not permitted"),
        ("300", "noise_density_dps_rthz = 0.005", "gyro", "give only one of arw_dpsh, noise_density_dps_rthz"),
        ("300", "filter_cutoff_hz = 600", "gyro", "Nyquist"),
        ("300", "adc_bits = 24", "gyro.adc_bits", "less than or equal to 16"),
        ("300", 'bias_instability_model = "gauss_markov"', "gyro", "needs bias_corr_time_s"),
    ],
)
def test_invalid_preset_is_refused_naming_file_key_reason(tmp_path, rng, gx, key, reason):
    f = _write(tmp_path, BASE_TOML.format(rng=rng, gx=gx))
    with pytest.raises(ConfigError) as ei:
        load_sensor_preset(f)
    msg = str(ei.value)
    assert str(f) in msg and f"key '{key}'" in msg and reason in msg


def test_missing_table_and_unknown_name(tmp_path):
    f = _write(tmp_path, "[gyro]\nrange_dps = 300\narw_dpsh = 0.3\n")
    with pytest.raises(ConfigError, match=r"bad.toml: key 'accel': Field required"):
        load_sensor_preset(f)
    with pytest.raises(ConfigError, match="unknown sensors preset 'nope'"):
        load_sensor_preset("nope")


# ------------------------------------------------------------------------ Allan deviation

def test_allan_arw_adc_path():
    """ADC path, 4 static paper gyros, 30 min at 1 kHz: the slope −1/2 fit and ADEV(1 s)
    give the preset's ARW within 10 %; every τ matches the closed-form AVAR within 5 %."""
    bank = ModuleBank("gyro", PAPER, PYR, seed=11)
    m = 1_800_000
    vals = np.empty((m, 4))
    for a in range(0, m, 300_000):
        vals[a:a + 300_000] = bank.step(np.zeros((300_000, 3)), 25.0, _times(300_000, start=a)).value
    taus = np.array([0.05, 0.1, 0.2, 0.5, 1.0, 2.0])
    t_used, av = mean_avar(vals, 1000.0, taus)
    N = GYRO.white_density
    sel = t_used <= 1.0
    n_fit = math.exp(np.mean(0.5 * np.log(av[sel]) + 0.5 * np.log(t_used[sel])))
    assert n_fit == pytest.approx(N, rel=0.10)
    assert math.sqrt(av[t_used == 1.0][0]) == pytest.approx(N, rel=0.10)
    np.testing.assert_allclose(np.sqrt(av), np.sqrt(avar_theory(GYRO, t_used)), rtol=0.05)


def test_allan_bias_instability_fast_path():
    """Fast path, 16 static paper gyros, 24 h at 10 Hz (n = 100): the ADEV curve follows
    the closed form within 10 %, its flat minimum / 0.664 gives B within 10 %, the short-τ
    slope gives the ARW within 10 %."""
    N = 16
    bank = ModuleBank("gyro", PAPER, np.tile([[0.0, 0.0, 1.0]], (N, 1)), seed=12)
    m, c = 864_000, 108_000
    vals = np.empty((m, N))
    for a in range(0, m, c):
        vals[a:a + c] = bank.step_averaged(np.zeros((c, 3)), 25.0, _times(c, rate=10.0, start=a), n=100).value
    taus = np.array([0.2, 0.5, 1, 2, 5, 10, 20, 50, 100, 200, 500, 1000])
    t_used, av = mean_avar(vals, 10.0, taus)
    adev = np.sqrt(av)
    np.testing.assert_allclose(adev, np.sqrt(avar_theory(GYRO, t_used)), rtol=0.10)
    floor = adev[(t_used >= 20) & (t_used <= 1000)].min()
    assert floor / FLICKER_ADEV_FACTOR == pytest.approx(GYRO.bias_instability, rel=0.10)
    sel = t_used <= 1.0
    n_fit = math.exp(np.mean(0.5 * np.log(av[sel]) + 0.5 * np.log(t_used[sel])))
    assert n_fit == pytest.approx(GYRO.white_density, rel=0.10)


def test_gauss_markov_bias_model_allan_peak():
    """bias_instability_model = gauss_markov: the ADEV of the bias alone (white noise off)
    peaks at 0.664·B near τ = 1.89·T (closed form of a first-order GM process)."""
    T = 20.0
    p = _clean(GYRO, bias_instability=GYRO.bias_instability, bias_instability_model="gauss_markov",
               bias_corr_time=T, adc_bits=16, range=0.05)
    bank = ModuleBank("gyro", p, np.tile([[0.0, 0.0, 1.0]], (16, 1)), seed=13)
    m = 400_000  # 40 000 s at 10 Hz
    out = bank.step_averaged(np.zeros((m, 3)), None, _times(m, rate=10.0), n=100)
    taus = np.array([10.0, 20.0, 37.8, 60.0, 100.0, 200.0])
    t_used, av = mean_avar(out.value, 10.0, taus)
    peak = np.sqrt(avar_gm(np.linspace(0.5, 5, 100001), 1.0, 1.0)).max()  # ≈ 0.6174 at 1.89 T
    sigma = FLICKER_ADEV_FACTOR * p.bias_instability / peak
    lsb = 2 * p.range / 2**16
    theory = avar_gm(t_used, sigma, T) + lsb**2 / 12 / 1000.0 / t_used
    np.testing.assert_allclose(np.sqrt(av), np.sqrt(theory), rtol=0.10)
    assert np.sqrt(av[t_used == 37.8][0]) == pytest.approx(FLICKER_ADEV_FACTOR * p.bias_instability, rel=0.10)


# ---------------------------------------------------------------------- ADC closed forms

def test_quantisation_noise_is_lsb_over_sqrt12():
    p = _clean(GYRO)
    bank = ModuleBank("gyro", p, [[0.0, 0.0, 1.0]], seed=1)
    m = 200_000
    u = np.random.default_rng(2).uniform(-0.9 * p.range, 0.9 * p.range, m)
    x = np.zeros((m, 3))
    x[:, 2] = u
    out = bank.step(x, None, _times(m))
    err = out.value[:, 0] - u
    q = bank.lsb
    assert q == pytest.approx(2 * 300 * D2R / 4096)
    assert np.all(np.abs(err) <= q / 2 * (1 + 1e-9))
    # var of a uniform quantisation error: q²/12; its estimator's rel. sd is sqrt(0.8/m)
    assert err.var() / (q**2 / 12) == pytest.approx(1.0, abs=5 * math.sqrt(0.8 / m))
    assert abs(err.mean()) < 5 * q / math.sqrt(12 * m)
    np.testing.assert_array_equal(out.value[:, 0], out.counts[:, 0] * q)
    assert bank.adc_scale == q and bank.adc_offset == 0.0


def test_saturation_clips_exactly_at_end_codes():
    p = _clean(ACC)
    bank = ModuleBank("accel", p, [[1.0, 0.0, 0.0]], seed=1)
    q = bank.lsb
    hi, lo = 2**11 - 1, -(2**11)
    assert (bank.code_max, bank.code_min) == (hi, lo)
    u = np.array([(hi + 0.4) * q, (hi + 0.6) * q, 3 * p.range, (lo - 0.4) * q, (lo - 0.6) * q,
                  -3 * p.range, 0.49 * q, -0.51 * q])
    x = np.zeros((u.size, 3))
    x[:, 0] = u
    out = bank.step(x, None, _times(u.size))
    np.testing.assert_array_equal(out.counts[:, 0], [hi, hi, hi, lo, lo, lo, 0, -1])
    np.testing.assert_array_equal(out.status[:, 0] & STATUS_SATURATED, [0, 1, 1, 0, 1, 1, 0, 0])
    np.testing.assert_array_equal(out.value[:, 0], out.counts[:, 0] * q)
    assert out.counts.dtype == np.int16
    np.testing.assert_array_equal(status_word(out.status), [0, 1, 1, 0, 1, 1, 0, 0])


def test_ideal_modules_are_exact_projections():
    axes = _unit([[1, 0, 0], [0.3, 0.4, 0.5], [-0.2, 0.9, 0.1], [0.0, -0.6, 0.8]])
    rng = np.random.default_rng(3)
    x = rng.normal(size=(5000, 3))
    for kind, p in (("gyro", PAPER), ("accel", TACT)):
        bank = ModuleBank(kind, p, axes, seed=4, ideal=True)
        out = bank.step(x, 40.0, _times(5000), aux_f=rng.normal(size=(5000, 3)))
        np.testing.assert_array_equal(out.value, x @ axes.T)
        assert not out.status.any() and np.all(out.temp_meas == 40.0)
        out2 = bank.step_averaged(x, 40.0, _times(5000, rate=100.0), n=10)
        np.testing.assert_array_equal(out2.value, x @ axes.T)


# ------------------------------------------------------------- fast path vs the ADC path

def epoch_noise_gammas(p, n, adc_rate=1000.0, lags=3):
    """Autocovariances γ_0..γ_lags of the mean of n consecutive ADC samples of a white noise
    (σ = N/√Δt) through the preset's Butterworth filter (impulse response from scipy here),
    plus the white quantisation error LSB²/12 per sample."""
    if p.filter_order:
        b, a = signal.butter(p.filter_order, p.filter_cutoff_hz, fs=adc_rate)
    else:
        b, a = [1.0], [1.0]
    h = signal.lfilter(b, a, np.r_[1.0, np.zeros(4000)])
    c = np.convolve(h, np.ones(n)) / n
    s2 = p.white_density**2 * adc_rate
    g = np.array([s2 * np.dot(c[: c.size - k * n], c[k * n:]) for k in range(lags + 1)])
    g[0] += (2 * p.range / 2**p.adc_bits) ** 2 / (12 * n)
    return g


CASES = [("gyro", "paper", 10), ("accel", "paper", 10), ("accel", "tactical", 4), ("gyro", "tactical", 2),
         ("gyro", "consumer", 1)]


@pytest.mark.parametrize("kind, preset, n", CASES)
def test_fast_path_matches_adc_path_statistics(kind, preset, n):
    """Static modules, same seed in both paths: each path's epoch means have the closed-form
    variance and lag-1 correlation of their first differences, and their means agree."""
    p = load_sensor_preset(preset).params(kind)
    m_ep = 30_000
    m = m_ep * n
    axes = PYR
    f = np.zeros((m, 3))
    f[:, 2] = -G0
    x = f if kind == "accel" else np.zeros((m, 3))
    ba = ModuleBank(kind, p, axes, seed=21)
    bf = ModuleBank(kind, p, axes, seed=21)
    va = ba.step(x, 30.0, _times(m), aux_f=f).value.reshape(m_ep, n, 4).mean(axis=1)
    vf = bf.step_averaged(x[::n], 30.0, _times(m, start=0)[n - 1::n], aux_f=f[::n], n=n).value
    g = epoch_noise_gammas(p, n)
    var_d = 2 * (g[0] - g[1])
    rho_d = (2 * g[1] - g[0] - g[2]) / var_d
    M = 4 * (m_ep - 1)
    se = math.sqrt(2.0 * (1 + 2 * rho_d**2) / M)  # rel. sd of a variance of an MA-like series
    for v in (va, vf):
        dv = np.diff(v, axis=0)
        assert dv.var(axis=0).mean() / var_d == pytest.approx(1.0, abs=5 * se)
        dc = dv - dv.mean(axis=0)
        rho = np.mean((dc[1:] * dc[:-1]).mean(axis=0) / (dc * dc).mean(axis=0))
        assert rho == pytest.approx(rho_d, abs=5 / math.sqrt(M))
    # the slow processes are the same realisation: the difference is noise only
    d = vf - va
    batches = d[: (m_ep // 100) * 100].reshape(100, -1, 4).mean(axis=1)
    ci = 5 * batches.std(axis=0, ddof=1) / 10.0
    assert np.all(np.abs(d.mean(axis=0)) < ci)
    assert np.var(d, axis=0).mean() / (2 * g[0]) == pytest.approx(1.0, abs=0.05)


def test_fast_path_follows_dynamics_and_temperature():
    """A 0.5 Hz rate oscillation, a temperature ramp and g-sensitivity: fast − ADC epoch
    means is pure noise of variance 2γ0 (the filter delay is compensated)."""
    p = GYRO
    n, m_ep = 10, 40_000
    m = n * m_ep
    t = _times(m)
    x = np.zeros((m, 3))
    x[:, 0] = 0.3 * np.sin(2 * np.pi * 0.5 * (t - 0.0005))
    x[:, 2] = 0.1 * np.cos(2 * np.pi * 0.2 * (t - 0.0005))
    f = np.zeros((m, 3))
    f[:, 2] = -G0
    f[:, 0] = 2.0 * np.sin(2 * np.pi * 0.1 * t)
    temp = 20.0 + 10.0 * t / t[-1]
    ba = ModuleBank("gyro", p, PYR, seed=31)
    bf = ModuleBank("gyro", p, PYR, seed=31)
    va = ba.step(x, temp, t, aux_f=f).value.reshape(m_ep, n, 4).mean(axis=1)
    xm = x.reshape(m_ep, n, 3).mean(axis=1)
    fm = f.reshape(m_ep, n, 3).mean(axis=1)
    tm = temp.reshape(m_ep, n).mean(axis=1)
    vf = bf.step_averaged(xm, tm, t[n - 1::n], aux_f=fm, n=n).value
    g = epoch_noise_gammas(p, n)
    d = vf - va
    assert np.var(d, axis=0).mean() / (2 * g[0]) == pytest.approx(1.0, abs=0.05)
    batches = d.reshape(100, -1, 4).mean(axis=1)
    assert np.all(np.abs(d.mean(axis=0)) < 5 * batches.std(axis=0, ddof=1) / 10.0)


# ------------------------------------------------------------------- per-module draws

def test_module_draws_have_configured_sigma():
    """Measured from outputs of noise-free modules with a 16-bit ADC: ±inputs along x, y, z
    give (1+s)·a (axis and scale factor) and the turn-on bias; two temperatures give the
    bias tempco; ±g along x gives a g-sensitivity component. Sums of squares / σ² are
    chi-square with N (2N for the two tilt components) degrees of freedom."""
    N = 2000
    rng = np.random.default_rng(41)
    nominal = _unit(rng.normal(size=(N, 3)))
    p = GYRO.replace(white_density=0.0, bias_instability=0.0, rate_random_walk=0.0, nonlinearity=0.0,
                     filter_order=0, adc_bits=16, scale_factor_tempco=0.0, temp_noise_c=0.0)
    bank = ModuleBank("gyro", p, nominal, seed=42)
    w = 4.0
    x = np.array([[w, 0, 0], [-w, 0, 0], [0, w, 0], [0, -w, 0], [0, 0, w], [0, 0, -w], [0, 0, 0], [0, 0, 0],
                  [0, 0, 0]])
    temp = np.array([25.0] * 7 + [35.0, 25.0])
    f = np.zeros((9, 3))
    f[8] = [10 * G0, 0, 0]
    out = bank.step(x, temp, _times(9), aux_f=f).value
    r = np.stack([(out[0] - out[1]), (out[2] - out[3]), (out[4] - out[5])], axis=1) / (2 * w)
    s = np.linalg.norm(r, axis=1) - 1.0
    a = r / np.linalg.norm(r, axis=1)[:, None]
    theta = np.arccos(np.clip(np.sum(a * nominal, axis=1), -1, 1))
    b0 = out[6]
    btc = (out[7] - out[6]) / 10.0
    gx = (out[8] - out[6]) / (10 * G0)
    assert _chi2_ok(np.sum(s**2) / p.scale_factor**2, N)
    assert _chi2_ok(np.sum(theta**2) / p.misalignment**2, 2 * N)
    assert _chi2_ok(np.sum(b0**2) / p.bias_turn_on**2, N)
    assert _chi2_ok(np.sum(btc**2) / p.bias_tempco**2, N)
    assert _chi2_ok(np.sum(gx**2) / p.g_sensitivity**2, N)
    # and a wrong σ would be refused by the same bounds
    assert not _chi2_ok(np.sum(s**2) / (1.1 * p.scale_factor) ** 2, N)
    # the bank reports the same draws
    np.testing.assert_allclose(s, bank.scale_factor_error, atol=5e-5)
    np.testing.assert_allclose(theta, bank.misalignment_rad, atol=5e-5)


def test_same_constants_in_both_paths():
    """The fast path sees the same per-module constants: with noise off, a static input
    gives the same epoch means (up to the ADC rounding the fast path does not do)."""
    p = ACC.replace(white_density=0.0, bias_instability=0.0, rate_random_walk=0.0, adc_bits=16)
    ba = ModuleBank("accel", p, PYR, seed=5)
    bf = ModuleBank("accel", p, PYR, seed=5)
    m, n = 2000, 10
    f = np.tile([[1.0, -2.0, -G0]], (m, 1))
    va = ba.step(f, 30.0, _times(m)).value.reshape(-1, n, 4).mean(axis=1)
    vf = bf.step_averaged(f[::n], 30.0, _times(m)[n - 1::n], n=n).value
    lsb = ba.lsb
    assert np.all(np.abs(vf - va)[5:] < 6 * lsb / math.sqrt(12 * n) + lsb / 2)


# ------------------------------------------------------------------------------- faults

def _fault_bank(faults, p=None, kind="gyro", n_mod=4, seed=7):
    p = _clean(GYRO) if p is None else p
    return ModuleBank(kind, p, np.tile([[0.0, 0.0, 1.0]], (n_mod, 1)), seed=seed, faults=faults)


def test_faults_appear_at_scheduled_time_with_scheduled_size_adc_path():
    q = _clean(GYRO).lsb
    faults = [
        Fault(kind="gyro", index=1, type="bias_step", t_start=5.0, t_end=15.0, magnitude_dps=2.0),
        Fault(kind="gyro", index=2, type="drift_ramp", t_start=5.0, t_end=15.0, magnitude=0.01),
        Fault(kind="gyro", index=3, type="scale_jump", t_start=5.0, magnitude_ppm=20000.0),
        Fault(kind="gyro", index=4, type="spikes", t_start=5.0, t_end=15.0, magnitude=0.5, rate_hz=20.0),
        Fault(kind="accel", index=1, type="dead", t_start=0.0),  # other kind: ignored
    ]
    bank = _fault_bank(faults)
    m = 20_000
    t = _times(m)
    x = np.zeros((m, 3))
    x[:, 2] = 1.0
    out = bank.step(x, None, t)
    v = out.value
    win = (t >= 5.0 - 1e-9) & (t < 15.0 - 1e-9)
    base = np.rint(1.0 / q) * q
    np.testing.assert_array_equal(v[~win, 0], base)
    np.testing.assert_array_equal(v[win, 0], np.rint((1.0 + 2 * D2R) / q) * q)
    ramp = np.where(win, 0.01 * (t - 5.0), 0.0)
    assert np.all(np.abs(v[:, 1] - (1.0 + ramp)) <= q / 2 + 1e-12)
    after = t >= 5.0 - 1e-9
    np.testing.assert_array_equal(v[after, 2], np.rint(1.02 / q) * q)
    np.testing.assert_array_equal(v[~after, 2], base)
    amp = np.rint(0.5 / q) * q
    k = (v[:, 3] - base) / amp  # spikes in each sample, with their signs
    spikes = np.nonzero(k)[0]
    assert np.all((t[spikes] >= 5.0) & (t[spikes] < 15.0 + 1e-3))
    np.testing.assert_allclose(k[spikes], np.rint(k[spikes]), atol=1e-9)  # whole spikes of ±amp
    lam = 20.0 * 10.0
    assert abs(np.abs(np.rint(k)).sum() - lam) < 4.5 * math.sqrt(lam)
    assert not out.status.any()


def test_stuck_dead_noise_faults_adc_path():
    faults = [
        Fault(kind="gyro", index=1, type="stuck", t_start=2.0, t_end=8.0),
        Fault(kind="gyro", index=2, type="dead", t_start=2.0, t_end=8.0),
        Fault(kind="gyro", index=3, type="noise", t_start=2.0, t_end=8.0, magnitude=5.0),
    ]
    p = TACT.params("gyro")
    bank = _fault_bank(faults, p=p)
    m = 10_000
    t = _times(m)
    out = bank.step(np.zeros((m, 3)), 25.0, t)
    c = out.counts
    win = (t >= 2.0 - 1e-9) & (t < 8.0 - 1e-9)
    i0 = np.argmax(win)
    assert np.all(c[win, 0] == c[i0 - 1, 0])
    assert np.unique(c[~win, 0]).size > 10
    assert np.all(c[win, 1] == 0) and np.all(out.status[win, 1] == STATUS_DEAD)
    assert not out.status[~win, 1].any() and not out.status[:, 0].any()
    assert np.unique(c[~win, 1]).size > 10
    # white noise × 5: the std of first differences (filtered noise, 16-bit LSB negligible)
    d = np.diff(out.value[:, 2])
    sd_in = d[win[1:] & win[:-1]][20:].std()
    sd_out = d[~win[1:] & ~win[:-1]].std()
    assert sd_in / sd_out == pytest.approx(5.0, rel=0.05)


def test_faults_in_fast_path():
    q = _clean(GYRO).lsb
    n = 10
    faults = [
        Fault(kind="gyro", index=1, type="bias_step", t_start=5.0065, t_end=15.0, magnitude_dps=2.0),
        Fault(kind="gyro", index=2, type="dead", t_start=5.0, t_end=15.0, magnitude=0.0),
        Fault(kind="gyro", index=3, type="stuck", t_start=5.0),
        Fault(kind="gyro", index=4, type="spikes", t_start=5.0, t_end=15.0, magnitude=0.5, rate_hz=20.0),
    ]
    bank = _fault_bank(faults, seed=17)
    m = 2000
    t = _times(m, rate=100.0)  # epoch end times; the samples of an epoch: t − 9 ms … t
    x = np.zeros((m, 3))
    x[:, 2] = 1.0
    out = bank.step_averaged(x, None, t, n=n)
    v = out.value
    sq = q / math.sqrt(12 * n)  # the fast path's quantisation noise per epoch
    inside = lambda t0: (t - 0.009 >= t0 - 1e-9) & (t < 15.0 - 1e-9)  # epochs wholly inside
    mag = 2 * D2R
    assert np.mean(v[inside(5.0065), 0]) - np.mean(v[t < 5.0, 0]) == pytest.approx(mag, abs=6 * sq)
    i_part = np.argmin(np.abs(t - 5.01))  # samples 5.001 … 5.010, active from 5.007: 4 of 10
    assert v[i_part, 0] - 1.0 == pytest.approx(0.4 * mag, abs=6 * sq)
    win = inside(5.0)
    assert np.all(v[win, 1] == 0.0) and np.all(out.status[win, 1] == STATUS_DEAD)
    assert not out.status[t < 5.0, 1].any()
    st = t - 0.009 >= 5.0 - 1e-9
    assert np.unique(v[st, 2]).size == 1 and np.unique(v[~st, 2]).size > 10
    # spikes: the same events (same seed) as the ADC path, averaged into their epochs
    adc = _fault_bank(faults, seed=17)
    ta = _times(m * n)
    xa = np.zeros((m * n, 3))
    xa[:, 2] = 1.0
    va = adc.step(xa, None, ta).value[:, 3].reshape(m, n).mean(axis=1) - np.rint(1.0 / q) * q
    np.testing.assert_allclose(v[:, 3] - 1.0, va, atol=6 * sq)
    amp = np.rint(0.5 / q) * q
    assert np.abs(va).max() >= amp / n * (1 - 1e-9)
    assert np.all(va[(t < 5.0) | (t > 15.01)] == 0.0)


def test_fault_validation():
    with pytest.raises(ValueError, match="accelerometer unit"):
        Fault(kind="gyro", index=1, type="bias_step", t_start=0.0, magnitude_mg=1.0)
    with pytest.raises(ValueError, match="t_end"):
        Fault(kind="gyro", index=1, type="stuck", t_start=5.0, t_end=4.0)
    with pytest.raises(ValueError, match="needs a magnitude"):
        Fault(kind="accel", index=1, type="bias_step", t_start=0.0)
    with pytest.raises(ConfigError, match="only 4 modules"):
        _fault_bank([Fault(kind="gyro", index=5, type="stuck", t_start=0.0)])
    f = Fault(kind="gyro", index=1, type="drift_ramp", t_start=0.0, magnitude_dph=36.0)
    assert f.si_magnitude() == pytest.approx(36 * D2R / 3600)
    assert Fault(kind="accel", index=2, type="bias_step", t_start=0, magnitude_mg=5).si_magnitude() == \
        pytest.approx(5e-3 * G0)


# -------------------------------------------------------- reproducibility and chunking

FAULTS = [
    Fault(kind="gyro", index=1, type="spikes", t_start=10.0, t_end=50.0, magnitude=0.3, rate_hz=5.0),
    Fault(kind="gyro", index=2, type="stuck", t_start=20.0, t_end=40.0),
    Fault(kind="gyro", index=3, type="drift_ramp", t_start=15.0, magnitude=1e-3),
    Fault(kind="gyro", index=4, type="noise", t_start=30.0, t_end=60.0, magnitude=3.0),
]


def _run_adc(seed, chunks, preset=PAPER):
    bank = ModuleBank("gyro", preset, PYR, seed=seed, faults=FAULTS)
    m = sum(chunks)
    t = _times(m)
    rng = np.random.default_rng(0)
    x = 0.05 * rng.normal(size=(m, 3))
    f = np.tile([[0.0, 0.0, -G0]], (m, 1))
    temp = 20 + 5 * np.sin(t / 10)[:, None] + np.arange(4)[None, :]
    outs, a = [], 0
    for c in chunks:
        outs.append(bank.step(x[a:a + c], temp[a:a + c], t[a:a + c], aux_f=f[a:a + c]))
        a += c
    return (np.concatenate([o.counts for o in outs]), np.concatenate([o.value for o in outs]),
            np.concatenate([o.temp_meas for o in outs]), np.concatenate([o.status for o in outs]))


def _run_avg(seed, chunks, n=10):
    bank = ModuleBank("gyro", PAPER, PYR, seed=seed, faults=FAULTS)
    m = sum(chunks)
    t = _times(m, rate=100.0)
    x = 0.05 * np.random.default_rng(0).normal(size=(m, 3))
    outs, a = [], 0
    for c in chunks:
        outs.append(bank.step_averaged(x[a:a + c], 25.0 + t[a:a + c] / 100, t[a:a + c], n=n))
        a += c
    return np.concatenate([o.value for o in outs]), np.concatenate([o.temp_meas for o in outs])


def test_seeded_runs_are_bit_reproducible_and_seeds_differ():
    a = _run_adc(5, [70_000])
    b = _run_adc(5, [70_000])
    c = _run_adc(6, [70_000])
    for u, v in zip(a, b):
        np.testing.assert_array_equal(u, v)
    assert not np.array_equal(a[1], c[1]) and not np.array_equal(a[2], c[2])
    fa, fb, fc = _run_avg(5, [7000]), _run_avg(5, [7000]), _run_avg(6, [7000])
    np.testing.assert_array_equal(fa[0], fb[0])
    assert not np.array_equal(fa[0], fc[0])
    # a Generator as seed works and is reproducible too
    g1 = ModuleBank("accel", PAPER, PYR, np.random.default_rng(9))
    g2 = ModuleBank("accel", PAPER, PYR, np.random.default_rng(9))
    np.testing.assert_array_equal(g1.bias_turn_on, g2.bias_turn_on)


def test_chunked_stepping_equals_one_big_step():
    one = _run_adc(8, [70_000])  # internally split at 32768
    many = _run_adc(8, [7000, 1, 12_999, 33_000, 17_000])
    for u, v in zip(one, many):
        np.testing.assert_array_equal(u, v)
    f1 = _run_avg(8, [7000])
    f2 = _run_avg(8, [1, 2999, 1000, 3000])
    np.testing.assert_array_equal(f1[0], f2[0])
    np.testing.assert_array_equal(f1[1], f2[1])


@settings(max_examples=12, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(cuts=st.lists(st.integers(1, 9999), min_size=1, max_size=6, unique=True))
def test_any_chunking_is_bit_identical(cuts):
    m = 10_000
    edges = [0] + sorted(cuts) + [m]
    chunks = [b - a for a, b in zip(edges[:-1], edges[1:]) if b > a]
    ref_adc = _REF.setdefault("adc", _run_adc(3, [m]))
    for u, v in zip(ref_adc, _run_adc(3, chunks)):
        np.testing.assert_array_equal(u, v)
    ref_avg = _REF.setdefault("avg", _run_avg(3, [m]))
    for u, v in zip(ref_avg, _run_avg(3, chunks)):
        np.testing.assert_array_equal(u, v)


_REF: dict = {}


def test_make_imu_reproducible_independent_banks():
    g1, a1 = make_imu("paper", PYR, PYR, 77)
    g2, a2 = make_imu("paper", PYR, PYR, 77)
    np.testing.assert_array_equal(g1.bias_turn_on, g2.bias_turn_on)
    np.testing.assert_array_equal(a1.axes, a2.axes)
    assert g1.kind == "gyro" and a1.kind == "accel"
    # the two banks draw from different streams
    assert not np.allclose(g1.scale_factor_error / GYRO.scale_factor, a1.scale_factor_error / ACC.scale_factor)


def test_time_must_move_on():
    bank = ModuleBank("gyro", PAPER, PYR, seed=1)
    bank.step(np.zeros((10, 3)), None, _times(10))
    with pytest.raises(ValueError, match="continue"):
        bank.step(np.zeros((10, 3)), None, _times(10))
    bank.reset()
    bank.step(np.zeros((10, 3)), None, _times(10))
    with pytest.raises(ValueError):
        ModuleBank("gyro", PAPER, PYR, seed=None)


# --------------------------------------------------------------------------- temperature

def test_temperature_profile_closed_forms():
    prof = TemperatureProfile(2000, ground_temp_c=20.0, ground_alt_m=100.0, warmup_rise_k=8.0,
                              warmup_tau_s=600.0, module_offset_k=0.5, rng=3)
    assert isa_ambient_c(1100.0, 20.0, 100.0) == pytest.approx(20.0 - 6.5)
    assert isa_ambient_c(15000.0, 15.0) == pytest.approx(15.0 - 6.5 * 11.0)
    t = np.array([0.0, 600.0, 1e6])
    T = prof(t, np.array([100.0, 1100.0, 100.0]))
    assert T.shape == (3, 2000)
    o = prof.offsets_k
    np.testing.assert_allclose(T[0] - o, 20.0)
    np.testing.assert_allclose(T[1] - o, 20.0 - 6.5 + 8.0 * (1 - math.exp(-1)))
    np.testing.assert_allclose(T[2] - o, 28.0)
    assert _chi2_ok(np.sum(o**2) / 0.5**2, 2000)
    # the housing lag: exact first-order response to a ramp, chunk-invariant
    lag = TemperatureProfile(1, warmup_rise_k=0.0, offsets_k=[0.0], lag_tau_s=100.0)
    tt = np.linspace(0.0, 1000.0, 1001)
    h = 10.0 * tt  # climb at 10 m/s → the ambient ramps at −0.065 K/s
    y = lag(tt, h)[:, 0]
    slope = -0.065
    exact = 15.0 + slope * (tt - 100.0 * (1 - np.exp(-tt / 100.0)))
    np.testing.assert_allclose(y, exact, atol=1e-9)
    lag.reset()
    y2 = np.concatenate([lag(tt[:300], h[:300])[:, 0], lag(tt[300:], h[300:])[:, 0]])
    np.testing.assert_allclose(y2, y, atol=1e-12)
    # one base for two profiles that differ only by their offsets (the simulator's gyro and
    # accelerometer banks): the values of each profile's own call, bit for bit
    a = TemperatureProfile(4, ground_temp_c=20.0, ground_alt_m=100.0, module_offset_k=0.5, rng=1)
    b = TemperatureProfile(3, ground_temp_c=20.0, ground_alt_m=100.0, module_offset_k=0.5, rng=2)
    hh = 100.0 + 3.0 * tt
    assert a.shares_base_with(b) and b.shares_base_with(a)
    base = a.base(tt, hh)
    np.testing.assert_array_equal(a.from_base(base), a(tt, hh))
    np.testing.assert_array_equal(b.from_base(base), b(tt, hh))
    np.testing.assert_allclose(base, isa_ambient_c(hh, 20.0, 100.0) + 8.0 * (1 - np.exp(-tt / 600.0)), atol=1e-12)
    assert not a.shares_base_with(TemperatureProfile(4, ground_temp_c=21.0, ground_alt_m=100.0, rng=1))
    assert not a.shares_base_with(lag) and not lag.shares_base_with(lag)
    with pytest.raises(ValueError, match="housing lag"):
        lag.base(tt, hh)
    with pytest.raises(ValueError, match="do not match"):
        a.base(tt, hh[:5])


def test_temperature_sensor_output():
    p = _clean(GYRO, temp_noise_c=0.1, temp_offset_c=0.5, temp_resolution_c=0.0625)
    N = 400
    bank = ModuleBank("gyro", p, np.tile([[0.0, 0.0, 1.0]], (N, 1)), seed=3)
    m = 10_000  # 10 s at 1 kHz → 100 temperature samples held 100 ms each
    out = bank.step(np.zeros((m, 3)), 30.0, _times(m))
    tm = out.temp_meas
    assert np.allclose(np.rint(tm / 0.0625) * 0.0625, tm)
    off = tm.mean(axis=0) - 30.0
    assert _chi2_ok(np.sum(off**2) / (0.5**2 + 0.1**2 / 100), N)
    noise = tm - tm.mean(axis=0)
    var_expected = 0.1**2 + 0.0625**2 / 12
    assert noise[::100].var() * 100 / 99 == pytest.approx(var_expected, rel=0.05)


@pytest.mark.parametrize("kind", ["gyro", "accel"])
def test_fault_free_averaged_kernel_equals_the_general_one(kind):
    """The fast path's kernel for fault-free MA(1) banks (``_avg_kernel_ma1``) gives the
    bits of the general kernel: the same bank with a fault scheduled after the data (the
    general kernel runs, the fault never acts) produces identical epoch means, flags and
    temperatures, through dynamics, a temperature ramp and g-sensitivity, in two calls."""
    p = PAPER.params(kind)
    n, m = 10, 6000
    t = _times(m * n, start=0)[n - 1::n]
    x = np.zeros((m, 3))
    x[:, 0] = 0.3 * np.sin(2 * np.pi * 0.5 * t)
    x[:, 2] = -G0 if kind == "accel" else 0.1 * np.cos(2 * np.pi * 0.2 * t)
    f = np.zeros((m, 3))
    f[:, 2] = -G0
    temp = 20.0 + 0.01 * t
    late = [Fault(kind=kind, index=2, type="bias_step", t_start=1e6, magnitude=1.0)]
    plain = ModuleBank(kind, p, PYR, seed=41)
    faulted = ModuleBank(kind, p, PYR, seed=41, faults=late)
    assert faulted.faults.ftype.shape[0] == 1 and plain.faults.ftype.shape[0] == 0  # the two kernels
    for a, b in ((0, m // 3), (m // 3, m)):
        o1 = plain.step_averaged(x[a:b], temp[a:b], t[a:b], aux_f=f[a:b], n=n)
        o2 = faulted.step_averaged(x[a:b], temp[a:b], t[a:b], aux_f=f[a:b], n=n)
        np.testing.assert_array_equal(o1.value, o2.value)
        np.testing.assert_array_equal(o1.status, o2.status)
        np.testing.assert_array_equal(o1.temp_meas, o2.temp_meas)


def test_numba_normals_are_the_generators_own_stream():
    """sim.rng draws inside numba: the numbers of Generator.standard_normal bit for bit,
    interleaved with numpy's own draws in any order and for spawned generators, and it
    refuses arrays it cannot fill in place."""
    from redins.sim.rng import fill_normals, normals

    a, b = np.random.default_rng(3), np.random.default_rng(3)
    got = np.concatenate([normals(a, 5), a.standard_normal(7), normals(a, (3, 4)).ravel(), a.standard_normal(2),
                          normals(a, 0), normals(a, 100_001)])
    np.testing.assert_array_equal(got, b.standard_normal(got.size))
    (s1,), (s2,) = np.random.default_rng(9).spawn(1), np.random.default_rng(9).spawn(1)
    out = np.empty((4, 5, 2))
    np.testing.assert_array_equal(fill_normals(s1, out), s2.standard_normal((4, 5, 2)))
    # standard normal statistics (independent check of the ziggurat: mean, variance, tails)
    z = normals(np.random.default_rng(1), 400_000)
    assert abs(z.mean()) < 5 / np.sqrt(z.size) and abs(z.var() - 1.0) < 5 * np.sqrt(2 / z.size)
    assert abs(np.mean(np.abs(z) > 1.959964) - 0.05) < 5 * np.sqrt(0.05 * 0.95 / z.size)
    with pytest.raises(ValueError, match="C-contiguous float64"):
        fill_normals(np.random.default_rng(0), np.empty((4, 4))[:, ::2])
    with pytest.raises(ValueError, match="C-contiguous float64"):
        fill_normals(np.random.default_rng(0), np.empty(4, np.float32))
