"""Enough runs: a campaign run in batches until the headline ratios' intervals are narrow
enough (``redins compare --target-ci``).

It sits above both :mod:`redins.evaluation.campaign` (which runs the batches) and
:mod:`redins.evaluation.report` (which aggregates them and gives the half-widths)."""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable

from redins.core.errors import ConfigError
from redins.evaluation.campaign import CampaignSpec, run_campaign
from redins.evaluation.report import INERTIAL_ROWS, aggregate, headline_half_widths

__all__ = ["TargetResult", "next_checkpoint", "run_to_target"]


@dataclass
class TargetResult:
    """Outcome of :func:`run_to_target`: the checkpoints (runs, half-widths), the final
    run count, whether the target was met, and the wall time of the whole loop."""

    root: Path
    runs: int
    met: bool
    checkpoints: list[tuple[int, dict[str, float]]]
    wall_s: float = 0.0
    ran: int = 0


def next_checkpoint(n: int, worst: float, target: float, max_runs: int, min_step: int) -> int:
    """The next run count: the half-width of a t interval falls as 1/√R, so R·(h/target)²
    runs (10 % margin) should reach the target; at least ``min_step`` more, at most three
    times as many (h is itself noisy at small R), never beyond ``max_runs``. A run count
    without an interval yet (h NaN) doubles."""
    if not math.isfinite(worst):
        want = 2 * n
    else:
        want = math.ceil(n * (worst / target) ** 2 * 1.1)
    want = max(n + min_step, min(want, 3 * n))
    return int(min(max_runs, want))


def run_to_target(spec: CampaignSpec, out: str | Path, target: float, *, configs: list[str] | None = None,
                  first_runs: int | None = None, max_runs: int = 400, jobs: int | None = None,
                  scheduler=None, resume: bool = False, overwrite: bool = False,
                  rows: Iterable[str] | None = None, progress: Callable[[int, int], None] | None = None,
                  on_checkpoint: Callable[[int, dict[str, float], int | None], None] | None = None,
                  runner: Callable[..., Any] | None = None) -> TargetResult:
    """Run a campaign in batches until every headline ratio's interval half-width is ≤
    ``target`` (or ``max_runs``).

    The checkpoints are a function of the runs' results only: checkpoint j+1 is
    :func:`next_checkpoint` of the half-widths over the first n_j runs. So a loop killed at
    any point and started again with ``resume=True`` replays the same checkpoints over the
    runs already on disk and ends where an uninterrupted loop ends, with the same runs.

    Parameters
    ----------
    target : float
        Half-width (ratio units) every headline ratio must reach.
    first_runs : int, optional
        Runs of the first batch (default max(8, 2·jobs)).
    rows : iterable of str, optional
        Parameter keys whose headline-class ratios must reach the target (default
        ``report.INERTIAL_ROWS``: position 3-D and horizontal, roll/pitch, ground speed).
    on_checkpoint : callable(n, half_widths, next_n or None), optional
        Called after each checkpoint (the CLI prints it).
    runner : callable, optional
        Replaces :func:`run_campaign` (same keywords; tests use a synthetic campaign).
    """
    if not (target > 0 and math.isfinite(target)):
        raise ConfigError(f"--target-ci {target}: must be a positive half-width")
    t0 = time.perf_counter()
    run = runner or run_campaign
    n_jobs = int(jobs or os.cpu_count() or 1)
    n = int(first_runs or max(8, 2 * n_jobs))
    if max_runs < 3:
        raise ConfigError(f"--max-runs {max_runs}: at least 3 runs are needed for an interval")
    n = min(n, int(max_runs))
    rows = tuple(rows or INERTIAL_ROWS)
    checkpoints: list[tuple[int, dict[str, float]]] = []
    ran = 0
    first = True
    while True:
        res = run(spec, out, configs=configs, runs=n, jobs=jobs, scheduler=scheduler,
                  resume=resume or not first, overwrite=overwrite and first, progress=progress)
        ran += len(getattr(res, "ran", []) or [])
        first = False
        agg = aggregate(out, max_runs=n)
        hw = headline_half_widths(agg, rows)
        checkpoints.append((n, hw))
        worst = max((h if math.isfinite(h) else math.inf) for h in hw.values()) if hw else math.inf
        done = worst <= target
        nxt = None if done or n >= max_runs else next_checkpoint(n, worst, target, max_runs,
                                                                 max(2, min(n_jobs, 8)))
        if on_checkpoint:
            on_checkpoint(n, hw, nxt)
        if nxt is None:
            return TargetResult(Path(out), n, done, checkpoints, time.perf_counter() - t0, ran)
        n = nxt
