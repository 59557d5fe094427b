"""Table 1 that can be trusted (issue 19): one statistic per evaluation class, a ratio
interval whose measured coverage is its label, reading sentences that say "cannot tell".

All on synthetic samples or synthetic campaign directories (tests/synth_campaign.py) with
known answers: the analytic 1.96σ of normal errors, known ratios, known coverage."""

from __future__ import annotations

import math

import numpy as np
import pytest

from redins.evaluation import stats
from redins.evaluation.campaign import load_campaign
from redins.evaluation.report import PARAMETERS, aggregate, class_tables, render, verdict

import synth_campaign as sc


def test_log_scale_sigma_is_unbiased_for_normal_errors():
    """exp(mean(ln RMS − b(k))) estimates σ of zero-mean normal errors for k = 1 and 14:
    E[ln σ̂] = ln σ, so over 4000 runs σ̂/σ is 1 within 4 standard errors
    (sd of ln RMS ≈ 1/√(2k) for large k; π/√8 ≈ 1.11 for k = 1)."""
    rng = np.random.default_rng(3)
    sigma = 3.7
    for k, sd_ln in ((1, math.pi / math.sqrt(8.0)), (14, None)):
        x = rng.normal(0.0, sigma, (4000, k))
        L, n = stats.log_rms_rows(x)
        sd = float(np.std(L, ddof=1)) if sd_ln is None else sd_ln
        got = stats.sigma_log(x)
        assert abs(math.log(got / sigma)) < 4 * sd / math.sqrt(4000), (k, got)
        assert stats.two_sigma_log(x) == pytest.approx(stats.Z2S * got)
    # the bias term is the analytic mean of ln RMS of k unit normals (Monte Carlo check)
    z = rng.standard_normal((200_000, 3))
    assert np.mean(0.5 * np.log(np.mean(z * z, axis=1))) == pytest.approx(float(stats.normal_log_rms_bias(3)),
                                                                         abs=0.005)


def _run_level_outliers(rng, n_exp, runs, k, ratio):
    """A heavy-tailed paired model unlike the label's: Laplace values, a shared log-normal
    run scale (σ_ln 0.8) and, per configuration independently, 10 % of runs 3× worse.
    (ref/ratio, other) are exchangeable, so exp(E ln RMS_ref − E ln RMS_other) = ratio."""
    s = rng.normal(0.0, 0.8, (n_exp, runs, 1))
    oa = np.where(rng.random((n_exp, runs, 1)) < 0.1, 3.0, 1.0)
    ob = np.where(rng.random((n_exp, runs, 1)) < 0.1, 3.0, 1.0)
    c = rng.laplace(0.0, 1.0, (n_exp, runs, k))
    a = ratio * np.exp(s) * oa * (0.7 * c + 0.71 * rng.laplace(0.0, 1.0, (n_exp, runs, k)))
    b = np.exp(s) * ob * (0.7 * c + 0.71 * rng.laplace(0.0, 1.0, (n_exp, runs, k)))
    return a, b


@pytest.mark.parametrize("k", [14, 1])
def test_ratio_interval_coverage_is_its_label_on_heavy_tailed_pairs(k):
    """At the default run count of the default campaign and the values per run of its
    headline class (14 two-minute outage ends) and of its 5 h mark (1), the interval's
    coverage on heavy-tailed paired samples with a known ratio is within 2 points of the
    coverage it is labelled with (4000 experiments: binomial s.e. 0.35 points)."""
    runs = load_campaign("paper-outage").runs
    n_exp = 4000
    a, b = _run_level_outliers(np.random.default_rng([19, k]), n_exp, runs, k, 1.3)
    measured = stats.coverage_of(a, b, 1.3)
    # the label the report prints for this run count, from one synthetic campaign
    r = stats.paired_log_ratio(a[0], b[0])
    label = r.coverage
    print(f"R = {runs}, k = {k}: coverage {100 * measured:.1f} % on run-level outliers, label {100 * label:.1f} %")
    assert r.n_runs == runs and math.isfinite(label)
    assert abs(measured - label) <= 0.02, (measured, label)
    # and the old pooled-P95 percentile bootstrap is what this replaces: it misses the label
    hits = 0
    for e in range(300):
        rb = stats.bootstrap_ratio(a[e], b[e], n_boot=400, seed=e)
        hits += rb.contains(1.3)
    print(f"pooled P95 bootstrap: {100 * hits / 300:.1f} % on the same samples")


def test_every_class_is_its_own_row_and_matches_its_analytic_value(tmp_path):
    """Four 1-min outages and one 2-min outage ending at the end of the flight: short-outage
    errors σ = 100 (orthogonal) and 80 (pyramid) — ratio 1.25 — the long one 1000 and 500 —
    ratio 2. A pooled P95 over the five ends is set by the long outage (1/5 of the pool):
    about 1.96·1000 for the orthogonal, ratio 2 — the wrong answer for the 1-min question.
    Each class must report its own 1.96σ and ratio."""
    spec = sc.outage_spec([(100, 160), (200, 260), (300, 360), (400, 460), (480, 600)])
    sig = {(0, "short"): 100.0, (1, "short"): 80.0, (0, "long"): 1000.0, (1, "long"): 500.0}

    def sigma(j, m, t):
        return sig[(j, "short" if t < 470 else "long")]

    out = tmp_path / "c"
    runs = 60
    sc.write_synthetic_campaign(out, spec, sc.Synth(sigma), runs)
    agg = aggregate(out)
    keys = [c.key for c in agg.classes]
    assert keys == ["outage:60", "mark", "flight"], keys
    assert agg.headline.key == "outage:60" and agg.headline.per_run == 4
    tables = dict((c.key, rows) for c, rows in class_tables(agg))
    k0, k1 = (c["key"] for c in agg.configs)
    for ckey, s0, s1 in (("outage:60", 100.0, 80.0), ("mark", 1000.0, 500.0)):
        for row in tables[ckey]:
            p = row["param"]
            per_run = len(p.metrics) * (4 if ckey == "outage:60" else 1)
            # σ̂ on the log scale: s.e. of mean ln RMS ≤ 1.11/√(R) (k = 1), 1/√(2kR) for k ≥ 4
            se = (math.pi / math.sqrt(8.0) if per_run == 1 else 1.0 / math.sqrt(2 * per_run)) / math.sqrt(runs)
            for key, s in ((k0, s0), (k1, s1)):
                got = row["eval"][key]
                assert abs(math.log(got / (stats.Z2S * s))) < 4 * se, (ckey, p.key, key, got)
            r = row["ratio"][k1]
            assert abs(math.log(r.value / (s0 / s1))) < 4 * r.sd_log / math.sqrt(r.n_runs), (ckey, p.key, r)
    # what a pooled P95 over the five outage ends would have said for the orthogonal triad
    ev = agg.evals[k0]["horizontal"]
    pooled = stats.two_sigma(ev)
    assert pooled > 5 * stats.Z2S * 100.0  # set by the long outage
    md_path = render(out)["paths"]["table1"]
    md = md_path.read_text()
    assert "end of the 1-min outages, 4 per run" in md and "the 10 min mark (end of the 2-min outage)" in md
    assert "whole flight" in md


def test_a_heavy_tail_artefact_is_never_called_a_gain():
    """Equal systems (ratio 1), except one run in which the orthogonal triad's error is
    1000× larger (a divergence, say): the pooled P95 ratio makes that a gain of 7; the
    class statistic's reading says it cannot tell / no difference."""
    rng = np.random.default_rng(8)
    runs, k = 20, 14
    shared = rng.normal(0, 1, (runs, k))
    a = 10.0 * (0.7 * shared + 0.71 * rng.normal(0, 1, (runs, k)))
    b = 10.0 * (0.7 * shared + 0.71 * rng.normal(0, 1, (runs, k)))
    a[3] *= 1000.0
    old = stats.bootstrap_ratio(a, b, n_boot=500)
    assert old.value > 5.0  # the old table's ratio: a "gain" of 7 from one run
    r = stats.paired_log_ratio(a, b)
    p = next(p for p in PARAMETERS if p.key == "horizontal")
    text = verdict({"param": p, "ratio": {"x": r}, "pred": {"x": 1.24}}, "x")
    print(r.fmt(), "→", text)
    assert text.startswith("cannot tell"), text
    assert "a gain" not in text


def test_reading_sentences_follow_the_interval():
    p = next(p for p in PARAMETERS if p.key == "rollpitch")

    def say(v, lo, hi, pred=1.24):
        r = stats.LogRatio(v, lo, hi, 30, 0)
        return verdict({"param": p, "ratio": {"x": r}, "pred": {"x": pred}}, "x")

    assert say(1.1, 0.95, 1.3).startswith("cannot tell")          # holds 1 and 1.24
    assert say(1.2, 1.1, 1.3).startswith("a gain") and "consistent with the geometric 1.24" in say(1.2, 1.1, 1.3)
    assert "smaller than the geometric" in say(1.1, 1.05, 1.15)
    assert "larger than the geometric" in say(2.0, 1.6, 2.4)
    assert say(0.8, 0.7, 0.9).startswith("a loss")
    assert say(1.2, 1.1, 1.3).endswith("the paper's 1.7 is outside the interval.")


def test_summary_fragment_is_the_table_and_is_spliced_between_markers(tmp_path):
    """`redins report DIR --summary F --into DOC`: the fragment carries the headline
    class's numbers as the table has them, and replaces only the text between the markers."""
    import subprocess
    import sys
    from pathlib import Path

    from redins.evaluation.report import SUMMARY_BEGIN, SUMMARY_END, ratio_text

    spec = sc.outage_spec([(100, 160), (200, 260), (300, 360), (400, 460), (480, 600)])
    out = tmp_path / "c"
    sc.write_synthetic_campaign(out, spec, sc.Synth(lambda j, m, t: 10.0 if j == 0 else 8.0), 12)
    doc = tmp_path / "doc.md"
    doc.write_text(f"intro\n{SUMMARY_BEGIN}\nold text\n{SUMMARY_END}\noutro\n")
    exe = str(Path(sys.executable).parent / "redins")
    frag = tmp_path / "summary.md"
    p = subprocess.run([exe, "report", str(out), "--summary", str(frag), "--into", str(doc)], capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    text = frag.read_text()
    agg = aggregate(out)
    k1 = agg.configs[1]["key"]
    for row in class_tables(agg)[0][1]:
        assert ratio_text(row["ratio"][k1]) in text
    d = doc.read_text()
    assert d.startswith(f"intro\n{SUMMARY_BEGIN}\n") and d.endswith(f"{SUMMARY_END}\noutro\n")
    assert "old text" not in d and text in d
    bad = tmp_path / "bad.md"
    bad.write_text("no markers\n")
    p = subprocess.run([exe, "report", str(out), "--summary", str(frag), "--into", str(bad)], capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 2 and "markers" in p.stderr and "Traceback" not in p.stderr


def test_readme_and_evaluation_doc_quote_the_generated_fragment():
    """README.md and docs/evaluation.md hold, between their markers, exactly the fragment
    `redins report --summary` wrote to docs/table1-summary.md (no hand edits, no drift)."""
    from pathlib import Path

    from redins.evaluation.report import SUMMARY_BEGIN, SUMMARY_END

    root = Path(__file__).resolve().parents[1]
    frag = (root / "docs" / "table1-summary.md").read_text()
    assert frag.startswith("<!-- generated by `redins report ")
    for doc in ("README.md", "docs/evaluation.md"):
        text = (root / doc).read_text()
        a, b = text.index(SUMMARY_BEGIN) + len(SUMMARY_BEGIN), text.index(SUMMARY_END)
        assert text[a:b] == "\n" + frag, doc
