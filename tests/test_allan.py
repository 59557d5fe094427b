"""Allan characterisation on simulated static data with known noise parameters.

The data come from ``ModuleBank.step_averaged`` on a static input; the truth is the
SensorParams the bank was built with. Each parameter set makes the three regimes visible
within the record: white noise N meets the bias-instability floor 0.664·B at τ₁ and the
rate random walk K meets it at τ₂ (N = F·√τ₁, K = F·√(3/τ₂), F = 0.664·B). The flicker
band of the simulator (Gauss-Markov components from ``flicker_tau_min`` to
``flicker_tau_max``) is set wider than the fitted τ range, so that its Allan deviation is
flat there as the noise model assumes.
"""

import math

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from redins.sensors.allan import FLICKER, characterise, to_preset, write_preset
from redins.sim.modules import ModuleBank
from redins.sensors.presets import SensorParams, load_sensor_preset

G0 = 9.80665


def _params(kind, B, tau1, tau2, rng):
    F = math.sqrt(FLICKER) * B
    return SensorParams(kind=kind, range=rng, white_density=F * math.sqrt(tau1), bias_instability=B,
                        rate_random_walk=F * math.sqrt(3.0 / tau2), filter_order=0, adc_bits=16, adc_rate_hz=100.0,
                        flicker_tau_min=0.01, flicker_tau_max=1e5)


def _static(kind, P, m, seed, n_mod=2, rate=10.0):
    bank = ModuleBank(kind, P, np.eye(3)[:n_mod], seed=seed, adc_rate=100.0)
    t = (np.arange(m) + 1) / rate
    x = np.zeros((m, 3)) if kind == "gyro" else np.tile([0.0, 0.0, -G0], (m, 1))
    return bank.step_averaged(x, temp_c=np.full(m, 25.0), t=t, n=int(round(100.0 / rate))).value


def _white_with_quantisation(P):
    """The simulator's white noise density including the ADC quantisation it adds
    (LSB²/12 per ADC sample, docs/sensors.md): N_eff² = N² + LSB²/(12·f_adc)."""
    return math.sqrt(P.white_density**2 + P.lsb**2 / 12.0 / P.adc_rate_hz)


@pytest.mark.parametrize("kind,B,rng,seed", [("gyro", math.radians(10.0 / 3600.0), math.radians(300.0), 11),
                                             ("accel", 50e-6 * G0, 10 * G0, 12)])
def test_noise_terms_recovered(kind, B, rng, seed):
    P = _params(kind, B, tau1=1.0, tau2=100.0, rng=rng)
    z = _static(kind, P, m=1_000_000, seed=seed)  # 1e5 s at 10 Hz
    n_true = _white_with_quantisation(P)
    print(f"\n{kind}: quantisation adds {100 * (n_true / P.white_density - 1):.1f} % to the white noise")
    for j in range(z.shape[1]):
        r = characterise(z[:, j], 10.0, kind, f"{kind}_{j + 1}")
        e = {"white": r.white / n_true - 1, "bias_instability": r.bias_instability / P.bias_instability - 1,
             "rate_random_walk": r.rate_random_walk / P.rate_random_walk - 1}
        print(f"\n{r.line()}\n  relative errors: " + ", ".join(f"{k} {100 * v:+.1f} %" for k, v in e.items())
              + f"; fit τ {r.fit_range[0]:.2g}-{r.fit_range[1]:.3g} s, log-rms {r.log_residual_rms:.3f}")
        for k, v in e.items():
            assert abs(v) < 0.10, (k, v)
        # the quoted 1σ is not wildly off the achieved error (within 4σ)
        for k, v in e.items():
            assert abs(v) < 4 * r.sigma[f"{k}_rel"] + 0.01, (k, v, r.sigma)


def test_white_only_has_no_spurious_terms():
    """White noise alone: N recovered; whatever B and K the fit returns are not
    significant (below 3 of their own 1σ) — the fit does not invent an instability or a
    random walk that is not in the data."""
    N = math.radians(0.3) / 60.0
    P = SensorParams(kind="gyro", range=math.radians(300.0), white_density=N, filter_order=0, adc_bits=16,
                     adc_rate_hz=100.0)
    z = _static("gyro", P, m=200_000, seed=5, n_mod=1)
    r = characterise(z[:, 0], 10.0, "gyro")
    print(f"\n{r.line()}")
    assert abs(r.white / _white_with_quantisation(P) - 1) < 0.03
    assert r.sigma["bias_instability_rel"] > 1.0 / 3.0
    assert r.sigma["rate_random_walk_rel"] > 1.0 / 3.0


def test_preset_export_drives_the_simulator(tmp_path):
    """Measured figures → preset TOML (presets.py schema) → load_sensor_preset gives the
    same SI numbers; a bank built from it reproduces the measured Allan deviation."""
    Pg = _params("gyro", math.radians(10.0 / 3600.0), 1.0, 100.0, math.radians(300.0))
    Pa = _params("accel", 50e-6 * G0, 1.0, 100.0, 10 * G0)
    m = 300_000
    rg = [characterise(z, 10.0, "gyro", "g") for z in _static("gyro", Pg, m, seed=3).T]
    ra = [characterise(z, 10.0, "accel", "a") for z in _static("accel", Pa, m, seed=4).T]
    pre = to_preset(rg, ra, base="consumer", source="test")
    path = write_preset(tmp_path / "measured.toml", pre)
    loaded = load_sensor_preset(path)
    g, a = loaded.params("gyro"), loaded.params("accel")
    med = lambda rs, attr: float(np.median([getattr(r, attr) for r in rs]))  # noqa: E731
    np.testing.assert_allclose(g.white_density, med(rg, "white"), rtol=1e-5)
    np.testing.assert_allclose(g.bias_instability, med(rg, "bias_instability"), rtol=1e-5)
    np.testing.assert_allclose(g.rate_random_walk, med(rg, "rate_random_walk"), rtol=1e-5)
    np.testing.assert_allclose(a.white_density, med(ra, "white"), rtol=1e-5)
    np.testing.assert_allclose(a.rate_random_walk, med(ra, "rate_random_walk"), rtol=1e-5)
    # fields the Allan fit does not measure come from the base preset
    assert g.range == load_sensor_preset("consumer").params("gyro").range
    # a bank from the exported preset: its white noise is the measured one
    z2 = _static("gyro", g.replace(filter_order=0, adc_bits=16, adc_rate_hz=100.0), 100_000, seed=9, n_mod=1)
    r2 = characterise(z2[:, 0], 10.0, "gyro")
    print(f"\nexported preset: {loaded.gyro.arw_dpsh:.4f} °/√h; re-measured {r2.datasheet()['arw_dpsh']:.4f} °/√h")
    assert abs(r2.white / _white_with_quantisation(g.replace(adc_bits=16, adc_rate_hz=100.0)) - 1) < 0.05


def test_cli_allan(tmp_path):
    from redins.cli.app import app
    from redins.io.logio import write_sidecar

    P = _params("gyro", math.radians(10.0 / 3600.0), 1.0, 100.0, math.radians(300.0))
    Pa = _params("accel", 50e-6 * G0, 1.0, 100.0, 10 * G0)
    m = 100_000
    zg = _static("gyro", P, m, seed=1, n_mod=3)
    za = _static("accel", Pa, m, seed=2, n_mod=3)
    t = np.arange(m) / 10.0
    cols = {"t": t, **{f"gyro_{k + 1}": zg[:, k] for k in range(3)}, **{f"accel_{k + 1}": za[:, k] for k in range(3)}}
    log = tmp_path / "static.parquet"
    pd.DataFrame(cols).to_parquet(log)
    write_sidecar(log, {"geometry": {"gyro": "orthogonal", "mounting": "identity"}})
    out = tmp_path / "allan"
    r = CliRunner().invoke(app, ["allan", str(log), "-o", str(out), "--preset-out", str(tmp_path / "p.toml")])
    assert r.exit_code == 0, r.output
    assert (out / "static.allan.png").stat().st_size > 10_000
    rows = pd.read_json(out / "static.allan.json")
    assert len(rows) == 6
    arw = rows[rows.kind == "gyro"]["arw_dpsh"].to_numpy()
    true_arw = _white_with_quantisation(P) / math.radians(1.0) * 60.0
    assert np.all(np.abs(arw / true_arw - 1) < 0.10)
    load_sensor_preset(tmp_path / "p.toml")
