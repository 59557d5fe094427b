"""Synthetic campaign directories for the statistics tests: the file layout of a real
`redins compare` directory (campaign.json, runs/run_NNNNN/<key>.{series,eval}.parquet)
filled with errors of a known distribution, in milliseconds instead of minutes.

Run i of configuration j at evaluation epoch t gets, per metric, a zero-mean normal error
of standard deviation ``sigma(j, metric, t)``; a fraction ``shared`` of its variance is
common to all configurations of the run (as a shared flight and shared aids make it), so
the comparison is paired. ``write_runs`` is also a drop-in ``runner`` for
``campaign.run_to_target`` (same keywords as ``run_campaign``)."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from redins.evaluation.campaign import (
    SERIES_COLUMNS,
    CampaignDir,
    CampaignResult,
    build_manifest,
    load_campaign,
)

METRIC_MAP = {"pos3d": "horizontal", "north": "horizontal", "east": "horizontal", "vn": "ground_speed",
              "ve": "ground_speed", "attitude": "roll"}


def outage_spec(windows, headline=None):
    """The `short` flight (600 s) with the given GNSS outage windows, evaluated at their ends."""
    ev = {"at": "outage_ends"}
    if headline:
        ev["headline"] = headline
    return load_campaign("short-outage", outages={"windows": [list(w) for w in windows]}, evaluate=ev)


class Synth:
    """A synthetic error model: ``sigma(j, metric, t)`` (units of the metric), the shared
    fraction of variance, and an optional delay per run (to be killed in the middle)."""

    def __init__(self, sigma, shared: float = 0.5, delay: float = 0.0):
        self.sigma = sigma
        self.shared = shared
        self.delay = delay

    def run(self, man, run: int) -> dict:
        seed = man["spec"]["first_seed"] + run
        rng = np.random.default_rng([seed, 777])
        et = np.asarray(man["eval_times"], float)
        ts = np.arange(man["series_dt"], man["duration"] + 1e-9, man["series_dt"])
        out = {"run": run, "seed": seed, "timing": {"sim": 0.0, "chain": 0.0, "eval": 0.0, "total": 0.0},
               "configs": {}}
        common = {m: (rng.standard_normal(et.size), rng.standard_normal(ts.size)) for m in SERIES_COLUMNS}
        for j, c in enumerate(man["configs"]):
            ev, se = {"t": et, "height": np.full(et.size, 500.0)}, {"t": ts, "height": np.full(ts.size, 500.0)}
            for m in SERIES_COLUMNS[2:]:
                base = METRIC_MAP.get(m, m)
                for t_arr, dst, ci in ((et, ev, 0), (ts, se, 1)):
                    s = np.array([self.sigma(j, base, float(t)) for t in t_arr])
                    z = math.sqrt(self.shared) * common[m][ci] + math.sqrt(1 - self.shared) * \
                        rng.standard_normal(t_arr.size)
                    dst[m] = s * z
            out["configs"][c["spec"]] = {"mode": "ekf", "maxabs": {m: 1.0 for m in SERIES_COLUMNS[2:]},
                                         "fdi": {"bits_or": 0, "epochs_flagged": 0, "epochs": 1,
                                                 "bit_counts": [0] * 32},
                                         "series": se, "eval": ev}
        return out

    def write_runs(self, spec, out, *, configs=None, runs=None, jobs=None, scheduler=None, resume=False,
                   overwrite=False, progress=None, **_):
        """``run_campaign``'s contract on synthetic runs (resume, overwrite, refusal)."""
        cfgs = list(configs or spec.configs)
        spec = load_campaign(spec, configs=cfgs, runs=runs)
        cd = CampaignDir(out)
        man = build_manifest(spec, cfgs, runs)
        if overwrite and cd.manifest_path.exists():
            import shutil

            shutil.rmtree(cd.root / "runs", ignore_errors=True)
            cd.manifest_path.unlink()
        if cd.manifest_path.exists() and not resume and cd.completed_runs(cd.manifest()):
            raise RuntimeError(f"{out}: holds a campaign already; use --resume")
        cd.write_manifest(man)
        keys = {c["spec"]: c["key"] for c in man["configs"]}
        res = CampaignResult(cd.root, man)
        for r in range(runs):
            if resume and cd.done(r, keys.values()):
                res.skipped.append(r)
                continue
            if self.delay:
                time.sleep(self.delay)
            cd.write_run(self.run(man, r), keys)
            res.ran.append(r)
        return res


def write_synthetic_campaign(out: Path, spec, synth: Synth, runs: int, configs=None):
    return synth.write_runs(spec, out, configs=configs, runs=runs)
