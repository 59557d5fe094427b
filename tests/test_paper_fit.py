"""`redins paper-fit`: the knobs fitted on the orthogonal column are recovered from a
synthetic campaign generated with known knobs (tests/synth_campaign.py), and the preset
scaling touches the error figures only."""

from __future__ import annotations


import pytest

from redins.evaluation import paperfit as pf
from redins.evaluation.report import aggregate, table_rows
from redins.sensors.presets import load_sensor_preset

import synth_campaign as sc

# power laws σ = c · s^a · (τ/100 s)^b per base metric; the pyramid 1.2× better on the
# inertial rows. Altitude and barometer: shared sensors, no knob moves them.
LAWS = {"horizontal": (300.0, 1.0, 2.0), "roll": (0.5, 1.0, 0.5), "pitch": (0.5, 1.0, 0.5),
        "ground_speed": (6.0, 1.0, 1.5), "heading": (0.6, 0.3, 0.2), "down": (3.0, 0.0, 0.0),
        "alt_baro": (10.0, 0.0, 0.0)}
S0, TAU0 = 0.4, 200.0


def _model(s):
    def sigma(j, m, t, windows):
        tau = next((t - a for a, b in windows if a < t <= b + 1e-6), 30.0)
        c, a, b = LAWS.get(m, (1.0, 0.0, 0.0))
        g = 1.2 if (j == 1 and m in ("horizontal", "roll", "pitch", "ground_speed")) else 1.0
        return c * s ** a * (max(tau, 1.0) / 100.0) ** b / g
    return sigma


def _runner(spec, out, *, runs=None, **kw):
    """A run_campaign stand-in: the scale s is read back from the scaled preset."""
    from redins.evaluation.campaign import flight_duration

    s = load_sensor_preset(spec.preset).params("gyro").bias_turn_on / load_sensor_preset("paper").params(
        "gyro").bias_turn_on
    windows = spec.outages.resolve(flight_duration(spec))
    law = _model(s)
    return sc.Synth(lambda j, m, t: law(j, m, t, windows)).write_runs(spec, out, runs=runs, **kw)


def test_scaled_preset_scales_every_error_figure_and_nothing_else(tmp_path):
    base = load_sensor_preset("paper")
    half = load_sensor_preset(pf.scaled_preset("paper", 0.5, tmp_path / "h.toml"))
    for kind in ("gyro", "accel"):
        b, h = base.params(kind), half.params(kind)
        for f in ("bias_turn_on", "bias_instability", "white_density", "rate_random_walk", "scale_factor",
                  "nonlinearity", "misalignment", "bias_tempco", "scale_factor_tempco"):
            assert getattr(h, f) == pytest.approx(0.5 * getattr(b, f)), (kind, f)
        for f in ("range", "adc_bits", "adc_rate_hz", "filter_cutoff_hz", "temp_noise_c"):
            assert getattr(h, f) == getattr(b, f), (kind, f)
    assert half.params("gyro").g_sensitivity == pytest.approx(0.5 * base.params("gyro").g_sensitivity)


@pytest.mark.slow  # statistical: Monte Carlo runs / seeds; make test runs it, make test-fast not
def test_fit_recovers_the_knobs_a_campaign_was_generated_with(tmp_path):
    # the "paper" column: a campaign generated at the known knobs (s0, τ0)
    p0 = pf.scaled_preset("paper", S0, tmp_path / "known.toml")
    _runner(pf.fit_spec(p0, taus=(TAU0,), runs=12), tmp_path / "known", runs=12)
    agg = aggregate(tmp_path / "known")
    k0, k1 = (c["key"] for c in agg.configs)
    rows = table_rows(agg, agg.headline, coverage=False)
    targets = {r["param"].key: (pf.row_value(r, k0), pf.row_value(r, k1)) for r in rows}
    # the procedure, on its grid of scales and τ
    res = pf.run_paper_fit(tmp_path / "fit", scales=(0.25, 0.5, 1.0), runs=12, confirm_runs=0, runner=_runner)
    fit = pf.fit_knobs(res["grid"], targets)
    print(f"recovered s = {fit.s:.3f} (true {S0}), τ = {fit.tau:.1f} s (true {TAU0})")
    assert fit.s == pytest.approx(S0, rel=0.10)
    assert fit.tau == pytest.approx(TAU0, rel=0.10)
    assert fit.at_edge == ""  # an interior optimum; one on the grid's edge is flagged
    edge = pf.fit_knobs({**res["grid"], "scales": res["grid"]["scales"], "orth": res["grid"]["orth"]},
                        {k: (v[0] * 50.0, v[1]) for k, v in targets.items()})
    assert edge.at_edge and "edge of the grid" in pf.fit_markdown(edge)
    # the shared-sensor rows are the ones no knob moves; the others are reached
    reach = dict(zip(fit.rows, fit.reachable()))
    assert not reach["altitude"] and not reach["baro"]
    assert all(reach[k] for k in ("geographic", "horizontal", "rollpitch", "ground_speed", "heading"))
    # the pyramid column at the same knobs: the generated 1.2 on the inertial rows
    i = fit.rows.index("horizontal")
    assert fit.orth[i] / fit.red[i] == pytest.approx(1.2, rel=0.1)
    md = pf.fit_markdown(fit)
    assert f"s = {fit.s:.3f}" in md and "**no**" in md


def test_paper_fit_refuses_bad_options(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    exe = str(Path(sys.executable).parent / "redins")
    for args in (["--scales", "1"], ["--scales", "a,b"], ["--runs", "2"]):
        p = subprocess.run([exe, "paper-fit", "--out", str(tmp_path / "f"), *args], capture_output=True, text=True,
                           timeout=120)
        assert p.returncode == 2 and p.stderr.startswith("error:") and "Traceback" not in p.stderr, p.stderr
