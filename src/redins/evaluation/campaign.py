"""Monte Carlo campaigns: the redundant and the orthogonal systems flown side by side.

A *campaign* (``redins compare``) flies one scenario M times. Run ``i`` has the seed
``first_seed + i``; for that seed there is **one** flight (the truth, shared by every
run of the campaign), **one** set of aiding-sensor errors (GNSS, barometer,
magnetometer, airspeed: drawn once and given to every configuration) and, per
configuration, the inertial modules of that geometry with their own error draws from the
seed (``Simulator(..., config=spec)``). Every configuration is processed by the same
chain (:class:`redins.nav.chain.NavChain`) with the same aids, in lock-step block by
block, so nothing of a 5 h flight at 100 Hz is ever held in memory.

What a campaign keeps, per run and configuration (written as the run finishes, Parquet):
* ``runs/run_NNNNN/<config>.series.parquet``: the navigation errors decimated to
  ``series_dt`` (north, east, down, 3-D, horizontal, velocity, ground speed, roll, pitch,
  heading, attitude angle, barometric altitude error, the filter's 1σ);
* ``runs/run_NNNNN/<config>.eval.parquet``: the same errors at the evaluation epochs
  (the 5 h mark, the end of each GNSS outage, ...), the flight-wide maxima, the fault
  bits seen and the run's timings. Written last: its presence marks the run as done,
  which is what ``--resume`` tests.

The campaign's own description is ``campaign.json`` (the resolved spec, the canonical
configurations and their file keys). ``redins report DIR`` re-renders the report from
these files alone.

Named campaigns ship as ``presets/campaigns/<name>.toml``; :class:`CampaignSpec` is their
schema (``docs/evaluation.md``).
"""

from __future__ import annotations

import ctypes.util
import hashlib
import json
import math
import multiprocessing as mp
import os
import re
import shutil
import signal
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Callable, Iterable, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator
from threadpoolctl import threadpool_limits

from redins.core.config import load_toml, preset_names, preset_path, validate
from redins.geometry.spec import geometry_kind
from redins.core.errors import ConfigError
from redins.core.magfield import TrackField, declination_inclination
from redins.evaluation.errors import nav_errors
from redins.geometry import axes as geometry
from redins.io.logio import nav_columns
from redins.nav.align import static_alignment
from redins.nav.chain import CHAIN_AIDS as AIDS, ChainConfig, EpochBlock, InitialState, NavChain
from redins.nav.fusion import ls_fuse
from redins.sim.run import Simulator, truth_columns
from redins.sim.scenario import load_scenario
from redins.sim.trajectory import TrajectoryGenerator, TruthChunk
from redins.core import lazy

distributed = lazy.module("dask.distributed", extra="cluster")
pa = lazy.module("pyarrow")
pq = lazy.module("pyarrow.parquet")

__all__ = [
    "AIDS",
    "CampaignSpec",
    "OutageSpec",
    "EvaluateSpec",
    "load_campaign",
    "campaign_names",
    "canonical_config",
    "config_key",
    "run_seed",
    "run_campaign",
    "CampaignDir",
    "SERIES_COLUMNS",
    "METRICS",
]

MANIFEST = "campaign.json"
FORMAT_VERSION = 1

#: error columns computed at every stored epoch (units: m, m/s, deg)
METRICS = ("north", "east", "down", "pos3d", "horizontal", "vn", "ve", "vd", "ground_speed",
           "roll", "pitch", "heading", "attitude", "alt_baro")
SIGMA_COLUMNS = ("sigma_n", "sigma_e", "sigma_d", "sigma_roll", "sigma_pitch", "sigma_heading")
SERIES_COLUMNS = ("t", "height") + METRICS + SIGMA_COLUMNS

Pos = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNeg = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]


# =====================================================================================
# the campaign schema
# =====================================================================================


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class OutageSpec(_Strict):
    """GNSS outages, s of run time. Either an explicit ``windows = [[t0, t1], ...]`` or a
    periodic pattern: an outage of ``length`` every ``every`` seconds starting at
    ``first``, plus (``last`` > 0) one covering the last ``last`` seconds of the flight.
    Periodic outages that would overlap the final one are dropped.

    Attributes
    ----------
    windows : list of (float, float), optional
        Explicit outages [t_start, t_end], s, each t_end > t_start; not with
        ``every``/``length``.
    every : float, optional
        Period of the periodic outages, s (> 0; with ``length``).
    length : float, optional
        Length of each periodic outage, s (> 0, shorter than ``every``).
    first : float, optional
        Start of the first periodic outage, s; None: ``every``.
    last : float, default 0
        Length of a final outage covering the end of the flight, s; 0: none.
    """

    windows: list[tuple[NonNeg, NonNeg]] | None = None
    every: Pos | None = None
    length: Pos | None = None
    first: NonNeg | None = None
    last: NonNeg = 0.0

    @model_validator(mode="after")
    def _check(self):
        periodic = [self.every, self.length]
        if self.windows is not None and any(v is not None for v in periodic):
            raise ValueError("give either 'windows' or 'every'/'length', not both")
        if (self.every is None) != (self.length is None):
            raise ValueError("'every' and 'length' go together")
        if self.every is not None and self.length >= self.every:
            raise ValueError("'length' must be shorter than 'every'")
        for i, (a, b) in enumerate(self.windows or []):
            if not b > a:
                raise ValueError(f"windows[{i}]: t_end must be > t_start")
        return self

    def resolve(self, duration: float) -> list[tuple[float, float]]:
        """The outage windows [t0, t1] inside (0, duration].

        Parameters
        ----------
        duration : float
            Length of the flight (run time), s.

        Returns
        -------
        list of (float, float)
            Outage windows in s: the explicit windows that start before ``duration``
            (in the order given, cut at it), or the periodic ones that end by it (in time
            order); then the final one (``last`` > 0), the windows that do not end
            before it dropped.
        """
        if self.windows is not None:
            out = [(float(a), min(float(b), duration)) for a, b in self.windows if a < duration]
        else:
            out = []
            if self.every is not None:
                t = float(self.first if self.first is not None else self.every)
                while t + self.length <= duration:
                    out.append((t, t + float(self.length)))
                    t += float(self.every)
        if self.last > 0.0:
            t0 = max(0.0, duration - float(self.last))
            out = [w for w in out if w[1] < t0] + [(t0, duration)]
        return out


class EvaluateSpec(_Strict):
    """Where the Table-1 figures are taken: ``at = "end"`` (the last epoch: the 5 h mark
    of the paper's flight), ``"outage_ends"`` (the last epoch of each GNSS outage) or a
    list of times in seconds (each moved to the nearest epoch).

    Attributes
    ----------
    at : "end", "outage_ends" or list of float, default "end"
        The evaluation epochs (times in s, ≥ 0).
    headline : str, optional
        The evaluation class Table 1 headlines (below).
    """

    at: Literal["end", "outage_ends"] | list[NonNeg] = "end"
    headline: str | None = None
    """The evaluation class Table 1 headlines (``outage:120``, ``mark``, ``t:600``,
    ``flight``); None: the outage class with the most epochs per run, else the last
    epoch (``report.headline_class``)."""


class CampaignSpec(_Strict):
    """A named aiding scenario: which flight, which sensors, which aids, where errors are
    evaluated. See ``docs/evaluation.md`` for the meaning of every key.

    Attributes
    ----------
    name, description : str, default ""
        Campaign name (a preset's file name when not given) and free text.
    scenario : str, default "paper"
        Flight scenario (name under presets/scenarios or a TOML path).
    preset : str, optional
        Inertial sensor preset; None: the scenario's ``[sensors]`` preset.
    aiding : str, optional
        Aiding-sensor preset; None: the scenario's or ``default``.
    aids : list of str, default ["gnss", "baro", "mag"]
        Aids the navigation chain uses (names of :data:`AIDS`).
    filter : "ekf", "strapdown" or "auto", default "ekf"
        Navigation mode; ``strapdown`` cannot use GNSS.
    baro_tau : float or None, default 30
        Baro-inertial loop time constant in strapdown mode, s.
    duration : float, optional
        Navigate only up to this time, s; None: the whole flight.
    init : "align" or "truth", default "align"
        Initial state: static alignment over ``align_s``, or the true state at t = 0.
    align_s : float, default 60
        Length of the static alignment, s (> 0).
    configs : list of str, default ["orthogonal", "pyramid"]
        Geometry specs (each must have a canonical form); the first is the reference.
    runs : int, default 20
        Monte Carlo runs, 1 … 1 000 000.
    first_seed : int, default 1
        Seed of run 0 (run i has ``first_seed + i``), ≥ 0.
    series_dt : float, optional
        Spacing of the stored error series, s.
    chunk_s : float, default 600
        Block length of the streaming simulation/navigation, s.
    outages : OutageSpec, optional
        GNSS outages; required by ``evaluate.at = "outage_ends"``.
    evaluate : EvaluateSpec
        Where the Table-1 figures are taken.
    faults : list of dict, default []
        Extra sensor faults, applied to every configuration.
    """

    name: str = ""
    description: str = ""
    scenario: str = "paper"
    """Flight scenario (name under presets/scenarios or a TOML path)."""
    preset: str | None = None
    """Inertial sensor preset (name or path); None: the scenario's [sensors] preset."""
    aiding: str | None = None
    """Aiding-sensor preset (presets/aiding); None: the scenario's or ``default``."""
    aids: list[Literal[AIDS]] = Field(default_factory=lambda: ["gnss", "baro", "mag"])
    """Aids the navigation chain uses (the others are simulated but ignored)."""
    filter: Literal["ekf", "strapdown", "auto"] = "ekf"
    """``ekf``: the aided error-state filter; ``strapdown``: free inertial (+ baro loop)."""
    baro_tau: Pos | None = 30.0
    """Baro-inertial loop time constant in strapdown mode, s (None: free vertical)."""
    duration: Pos | None = None
    """Navigate only up to this time (s); None: the whole flight."""
    init: Literal["align", "truth"] = "align"
    """``align``: static alignment (accelerometer levelling + magnetic heading) over the
    first ``align_s`` seconds, the vehicle at rest, navigation from then on; ``truth``: the
    true state at t = 0 (the sensors' own error growth from a perfect start)."""
    align_s: Pos = 60.0
    configs: list[str] = Field(default_factory=lambda: ["orthogonal", "pyramid"])
    """Default configurations (geometry specs); the first is the reference of the ratios."""
    runs: Annotated[int, Field(ge=1, le=1_000_000)] = 20
    first_seed: Annotated[int, Field(ge=0)] = 1
    series_dt: Pos | None = None
    """Spacing of the stored error series, s; None: 1 s up to 1 h of navigation, else 10 s."""
    chunk_s: Pos = 600.0
    """Block length of the streaming simulation/navigation, s."""
    outages: OutageSpec | None = None
    evaluate: EvaluateSpec = Field(default_factory=EvaluateSpec)
    faults: list[dict[str, Any]] = Field(default_factory=list)
    """Extra sensor faults (``redins.sim.faults.Fault`` tables), applied to every configuration."""

    @field_validator("configs")
    @classmethod
    def _configs_ok(cls, v):
        if not v:
            raise ValueError("at least one configuration")
        for c in v:
            canonical_config(c)
        return v

    @model_validator(mode="after")
    def _cross(self):
        if self.evaluate.at == "outage_ends" and self.outages is None:
            raise ValueError("evaluate.at = 'outage_ends' needs an [outages] table")
        if self.filter == "strapdown" and "gnss" in self.aids:
            raise ValueError("filter = 'strapdown' cannot use GNSS (only the baro loop); use 'ekf'")
        return self


def campaign_names() -> list[str]:
    """Names of the campaign presets shipped with the package.

    Returns
    -------
    list of str
        Sorted preset names (file names under ``presets/campaigns`` without ``.toml``).
    """
    return preset_names("campaigns")


def load_campaign(name_or_path: str | Path | CampaignSpec, **overrides) -> CampaignSpec:
    """A shipped campaign (``paper-gnss``, ...) or a TOML file, validated; keyword
    ``overrides`` replace top-level keys (validated again).

    Parameters
    ----------
    name_or_path : str, Path or CampaignSpec
        A preset name, a TOML path, or a spec (then only the overrides are applied).
    **overrides
        Top-level :class:`CampaignSpec` keys; None values are ignored.

    Returns
    -------
    CampaignSpec
        The validated spec (``name`` defaults to the file's stem).

    Raises
    ------
    redins.core.errors.ConfigError
        Unknown preset, missing file, or a spec that does not validate (with or without
        the overrides; the message names the file, the key and the reason).
    """
    if isinstance(name_or_path, CampaignSpec):
        spec = name_or_path
        src = "<campaign>"
    else:
        path = preset_path("campaigns", name_or_path)
        src = str(path)
        data = load_toml(path)
        data.setdefault("name", Path(path).stem)
        spec = validate(CampaignSpec, data, path)
    upd = {k: v for k, v in overrides.items() if v is not None}
    if upd:
        data = spec.model_dump()
        data.update(upd)
        spec = validate(CampaignSpec, data, f"{src} (with command-line options)")
    return spec


# =====================================================================================
# configurations
# =====================================================================================


def canonical_config(spec: str) -> str:
    """A geometry spec with every parameter written out (``cone:4`` → ``cone:4:alpha=35.2644``),
    so that the simulator's shared scenario keys (its ``alpha_deg``) can never change it.
    The canonical form is the geometry kind's (``redins.geometry.spec``).

    Parameters
    ----------
    spec : str
        A geometry spec (``"pyramid"``, ``"cone:5:alpha=30"`` …; angles in deg).

    Returns
    -------
    str
        The canonical spec.

    Raises
    ------
    redins.core.errors.ConfigError
        An invalid spec or unknown geometry, or a kind without a canonical form
        (``matrix``: no axes in a string).
    """
    name, params = geometry.parse_spec(spec)
    out = geometry_kind(name).canonical
    if out is None:
        raise ConfigError(f"configuration '{spec}': '{name}' has no canonical form as a string "
                          "(e.g. 'matrix' needs axes); give a named geometry")
    out = out(params)
    geometry.axes(out)  # validates the values
    return out


def config_key(spec: str) -> str:
    """A file-name-safe key for a configuration (``pyramid:alpha=35.26,beta=45`` →
    ``pyramid_alpha35.26_beta45``).

    Parameters
    ----------
    spec : str
        A geometry spec.

    Returns
    -------
    str
        The canonical spec with ``:`` and ``,`` as ``_``, ``=`` dropped and any other
        character outside ``[A-Za-z0-9_.+-]`` as ``-``.

    Raises
    ------
    redins.core.errors.ConfigError
        As :func:`canonical_config`.
    """
    s = canonical_config(spec)
    s = s.replace(":", "_").replace(",", "_").replace("=", "")
    return re.sub(r"[^A-Za-z0-9_.+-]", "-", s)


def config_label(spec: str) -> str:
    """Short human label (the geometry kind's): the spec as the user wrote it is kept in
    the manifest; this is the canonical form without default-valued parameters."""
    name, p = geometry.parse_spec(canonical_config(spec))
    return geometry_kind(name).label(p)


def noise_factors_body(spec: str, mounting="upright") -> np.ndarray:
    """sqrt(diag(C (HᵀH)⁻¹ Cᵀ)) of a configuration: the 1σ of the fused body-axis (x, y, z)
    estimate per unit single-sensor σ (equal, independent sensors, LS fusion)."""
    h = geometry.axes(canonical_config(spec))
    c = geometry.mounting_matrix(mounting)
    return np.sqrt(np.diag(c @ np.linalg.inv(h.T @ h) @ c.T))


# =====================================================================================
# the shared truth and field (computed once per process, reused by every run)
# =====================================================================================


class _SharedTruth:
    """The truth of one flight at the navigation rate, generated once and replayed to every
    simulator of the campaign (``Simulator(truth_generator=...)``): same ``duration``,
    ``initial_state()`` and ``chunks(rate, chunk_s)`` as a ``TrajectoryGenerator``. Chunks
    at another rate or length are generated on demand (never happens in a campaign)."""

    def __init__(self, gen, rate: float, chunk_s: float, until: float | None):
        self.gen = gen
        self.rate = float(rate)
        self.chunk_s = float(chunk_s)
        self.duration = float(gen.duration)
        self._init = gen.initial_state()
        self.until = until
        self._chunks = []
        for c in gen.chunks(self.rate, self.chunk_s):
            self._chunks.append(c)
            if until is not None and c.t[-1] >= until:
                break
        self.nbytes = sum(sum(a.nbytes for a in c.present_fields().values()) for c in self._chunks)

    def initial_state(self):
        return self._init

    def chunks(self, rate_hz: float, chunk_s: float = 60.0, method: str = "chebyshev"):
        if abs(rate_hz - self.rate) < 1e-12 and abs(chunk_s - self.chunk_s) < 1e-12 and method == "chebyshev":
            return iter(self._chunks)
        return self.gen.chunks(rate_hz, chunk_s, method)

    def track(self, dt: float) -> dict[str, np.ndarray]:
        """The truth every ``dt`` s (t, lat/lon deg, alt m, heading deg) for the ground track."""
        out = {k: [] for k in ("t", "lat", "lon", "alt")}
        step = max(1, int(round(dt * self.rate)))
        for c in self._chunks:
            k = np.rint(c.t * self.rate).astype(np.int64)
            sel = np.flatnonzero(k % step == 0)
            out["t"].append(c.t[sel])
            out["lat"].append(np.degrees(c.lat[sel]))
            out["lon"].append(np.degrees(c.lon[sel]))
            out["alt"].append(c.alt[sel])
        return {k: np.concatenate(v) for k, v in out.items()}


class _FieldRecorder:
    """Memo of the along-track WMM field of the magnetometer model. The field depends on
    the truth only, which every run of a campaign shares: the first run computes it with a
    real ``TrackField`` (call after call, in order) and records each call's inputs and
    outputs; later runs get the recorded outputs back when their inputs are identical
    (checked). A run whose inputs differ falls back to its own TrackField, replayed from
    the start, so results never depend on the memo."""

    def __init__(self, spacing_m: float):
        self.lock = threading.Lock()  # Dask workers with threads share the recorder
        self.spacing_m = spacing_m
        self.field = TrackField(spacing_m)
        self.inputs: list[tuple[np.ndarray, ...]] = []
        self.outputs: list[np.ndarray] = []


class _MemoField:
    def __init__(self, rec: _FieldRecorder):
        self.rec = rec
        self.i = 0
        self.private = None

    def __call__(self, lat, lon, alt, year):
        args = tuple(np.atleast_1d(np.asarray(a, dtype=float)) for a in (lat, lon, alt, year))
        rec, i = self.rec, self.i
        self.i += 1
        if self.private is None:
            with rec.lock:
                if i < len(rec.inputs):
                    if all(a.shape == b.shape and np.array_equal(a, b) for a, b in zip(args, rec.inputs[i])):
                        return rec.outputs[i].copy()
                elif i == len(rec.inputs):
                    out = rec.field(*args)
                    rec.inputs.append(args)
                    rec.outputs.append(out.copy())
                    return out
                history = list(rec.inputs[:i])
            # diverged: replay this run's own inputs so far (identical to the recorded ones
            # up to here, which were checked) into a private evaluator
            self.private = TrackField(rec.spacing_m)
            for old in history:
                self.private(*old)
        return self.private(*args)


_CACHE: dict[Any, Any] = {}
_USE_FIELD_MEMO = True
_LOCK = threading.RLock()


def _truth_key(spec: CampaignSpec, scenario) -> str:
    h = hashlib.sha1(scenario.model_dump_json(exclude={"gnss", "faults", "aux", "sensors", "geometry"}).encode())
    return f"{h.hexdigest()}|{scenario.rates.nav}|{spec.chunk_s}|{spec.duration}"


def shared_truth(spec: CampaignSpec) -> _SharedTruth:
    """The campaign's truth in this process (generated at the first call)."""
    scn = campaign_scenario(spec)
    key = _truth_key(spec, scn)
    with _LOCK:
        return _shared_truth_locked(spec, scn, key)


def _shared_truth_locked(spec, scn, key):
    hit = _CACHE.get(("truth", key))
    if hit is None:
        nav = float(scn.rates.nav)
        chunk = max(1.0 / nav, round(spec.chunk_s * nav) / nav)
        hit = _SharedTruth(TrajectoryGenerator(scn), nav, chunk, spec.duration)
        _CACHE.clear()  # one campaign per process at a time: never hold two 5 h truths
        _CACHE[("truth", key)] = hit
        _CACHE[("field", key)] = {}
    return hit


def _field_recorder(spec: CampaignSpec, spacing: float) -> _FieldRecorder:
    scn = campaign_scenario(spec)
    with _LOCK:
        recs = _CACHE.setdefault(("field", _truth_key(spec, scn)), {})
        if spacing not in recs:
            recs[spacing] = _FieldRecorder(spacing)
        return recs[spacing]


def campaign_scenario(spec: CampaignSpec):
    """The flight scenario with the campaign's GNSS outages written into its [gnss] table."""
    key = ("scenario", spec.scenario, spec.outages.model_dump_json() if spec.outages else "", spec.duration)
    with _LOCK:
        hit = _CACHE.get(key)
    if hit is not None:
        return hit
    scn = load_scenario(spec.scenario)
    if spec.outages is not None:
        dur = flight_duration(spec, scn)
        gnss = dict(scn.gnss)
        gnss["outages"] = [list(w) for w in spec.outages.resolve(dur)]
        src = scn.source
        scn = scn.model_copy(update={"gnss": gnss}).with_source(src)
    with _LOCK:
        _CACHE[key] = scn
    return scn


def flight_duration(spec: CampaignSpec, scn=None) -> float:
    """Navigated duration, s: the campaign's ``duration`` or the scenario's."""
    if spec.duration is not None:
        return float(spec.duration)
    if scn is None:
        scn = load_scenario(spec.scenario)
    if scn.duration is not None:
        return float(scn.duration)

    return float(TrajectoryGenerator(scn).duration)


def series_dt(spec: CampaignSpec, duration: float) -> float:
    if spec.series_dt is not None:
        return float(spec.series_dt)
    return 1.0 if duration <= 3600.0 else 10.0


def evaluation_times(spec: CampaignSpec, duration: float, nav_rate: float) -> np.ndarray:
    """Evaluation epochs (s), on the epoch grid, after the start of navigation."""
    at = spec.evaluate.at
    t0 = nav_start(spec)
    if at == "end":
        ts = [duration]
    elif at == "outage_ends":
        ts = [b for _, b in spec.outages.resolve(duration)]
    else:
        ts = list(at)
    ts = np.round(np.asarray(ts, dtype=float) * nav_rate) / nav_rate
    ts = np.clip(ts, 0.0, math.floor(duration * nav_rate + 1e-9) / nav_rate)
    return np.unique(ts[ts > t0])


def nav_start(spec: CampaignSpec) -> float:
    return float(spec.align_s) if spec.init == "align" else 0.0


# =====================================================================================
# one run: every configuration of one seed
# =====================================================================================


def _make_sims(spec: CampaignSpec, seed: int, configs: list[str]):
    class _InertialOnly(Simulator):
        """A follower: its aiding columns come from the leader (same seed, same draws)."""

        def _aiding_columns(self, ep):
            return {}

    truth = shared_truth(spec)
    scn = campaign_scenario(spec)
    sims = []
    # threads=False: the simulators' helper threads cost a campaign more than they give. The
    # truth is shared (nothing left to compute ahead), the workers fill the cores, and each
    # hand-off idles a core, which a virtual machine's host gives away: the run comes back to
    # cold caches (13 Dec, 5 h runs of both configurations: 3.1 CPU-s and 3.1 s wall per run
    # in one process against 4.3-4.4 CPU-s and 3.7-3.8 s with the threads; the paper-size
    # campaign on 2 workers 164 s against 185 s)
    for j, c in enumerate(configs):
        cls = Simulator if j == 0 else _InertialOnly
        s = cls(scn, seed=seed, config=c, preset=spec.preset, fast=True, aiding=spec.aiding,
                faults=spec.faults or None, truth_generator=truth, threads=False)
        h = geometry.axes(c)
        if s.h_gyro.shape != h.shape or not np.allclose(s.h_gyro, h) or not np.allclose(s.h_accel, h):
            raise ConfigError(f"configuration '{c}': the simulator built different axes")
        sims.append(s)
    if _USE_FIELD_MEMO:
        mag = sims[0].aiding.sensors.get("magnetometer")
        if mag is not None and hasattr(mag, "_field"):
            mag._field = _MemoField(_field_recorder(spec, float(mag._field.spacing_m)))
    return sims


def _fused_factor(h, mount):
    return np.sqrt(np.diag(mount @ np.linalg.inv(h.T @ h) @ mount.T))


def _initial(spec, sim, leader_cols, first_block, i_start):
    """(InitialState, att_sigma) of one configuration."""
    tr = first_block.truth
    if spec.init == "truth":
        s0 = sim.traj.initial_state()
        init = InitialState(0.0, float(s0.lat), float(s0.lon), float(s0.alt), np.asarray(s0.vel_ned, float),
                            np.asarray(s0.q, float))
        return init, np.radians([0.05, 0.05, 0.2])
    k = i_start  # index of the last alignment epoch inside the first block
    lg = first_block.log
    na = sim.h_accel.shape[0]
    acc = np.column_stack([lg[f"accel_{j + 1}"][:k + 1] for j in range(na)])
    f_i, _ = ls_fuse(acc, sim.h_accel)
    f_b = f_i @ sim.mount.T
    mag = None
    if "mag" in spec.aids and "mag_x" in leader_cols:
        mag = np.column_stack([leader_cols[c][:k + 1] for c in ("mag_x", "mag_y", "mag_z")])
    lat, lon, alt = float(tr.lat[k]), float(tr.lon[k]), float(tr.alt[k])
    pre = sim.preset.params("accel")
    fa = _fused_factor(sim.h_accel, sim.mount)
    kw = dict(dt=1.0 / sim.nav_rate, accel_bias_sigma=fa * pre.bias_turn_on, accel_vrw=fa * pre.white_density)
    if mag is not None and np.isfinite(mag).all(axis=1).any():
        decl, _ = declination_inclination(math.degrees(lat), math.degrees(lon), alt, 2026.0)
        mc = sim.aiding_cfg.magnetometer
        al = static_alignment(f_b, mag, declination=float(decl), mag_noise=float(np.mean(mc.noise_ut)),
                              mag_bias_sigma=max(float(mc.hard_iron_sigma_ut), 0.05), **kw)
    else:
        al = static_alignment(f_b, None, heading=float(tr.euler[k, 2]), heading_sigma=math.radians(2.0), **kw)
    init = al.initial_state(float(tr.t[k]), lat, lon, alt, tr.vel_ned[k])
    return init, al.sigma


def _chain_for(spec, sim, init, att_sigma):
    # the simulator's aid models are the filter's aiding defaults: known, not estimated
    cfg = ChainConfig(filter=spec.filter, aids=tuple(spec.aids), preset=str(sim.preset_name),
                      baro_tau=spec.baro_tau, adapt_noise=False)
    return NavChain(sim.h_gyro, sim.h_accel, sim.mount, init, cfg, att_sigma=att_sigma)


class _Evaluator:
    """Accumulates one configuration's errors at the stored epochs.

    Per block (:meth:`add`) only the stored epochs are picked out — every ``series_step``
    and the evaluation epochs — with the barometric altitude forward-filled to them, plus
    the fdi counts over every epoch; the errors against the truth are computed once, over
    all the picked epochs of the run, in :meth:`result` (the same element-wise formulas
    as block by block, without their per-block overhead)."""

    def __init__(self, series_step: int, eval_k: np.ndarray, alt0: float, nav_rate: float):
        self.step = series_step
        self.eval_k = np.asarray(eval_k, dtype=np.int64)
        self._eval_sorted = np.unique(self.eval_k)
        self.alt0 = alt0
        self.rate = nav_rate
        self.parts: list[dict[str, Any]] = []
        self.maxabs = {m: 0.0 for m in METRICS}
        self.bits_or = 0
        self.flagged = 0
        self.bit_counts = np.zeros(32, dtype=np.int64)
        self.epochs = 0
        self._baro_last = math.nan

    def _selected(self, k: np.ndarray) -> np.ndarray:
        """Indices of the stored epochs of a block: on the series grid or evaluation epochs."""
        on = k % self.step == 0
        ev = self._eval_sorted
        if ev.size and k.size and ev[-1] >= k[0] and ev[0] <= k[-1]:
            if k.size > 1 and np.all(k[1:] > k[:-1]):
                j = np.searchsorted(k, ev)
                j = j[j < k.size]
                j = j[np.isin(k[j], ev)]
                on[j] = True
            else:
                on |= np.isin(k, ev)
        return np.flatnonzero(on)

    def _baro_at(self, hb: np.ndarray, sel: np.ndarray) -> np.ndarray:
        """hb forward-filled (last finite sample, carried across blocks) at the indices sel."""
        fin = np.flatnonzero(np.isfinite(hb))
        j = np.searchsorted(fin, sel, side="right") - 1
        out = np.where(j >= 0, hb[fin[np.maximum(j, 0)]] if fin.size else self._baro_last, self._baro_last)
        if fin.size:
            self._baro_last = float(hb[fin[-1]])
        return out

    def add(self, tr, nb):
        t = nb.t
        k = np.rint(t * self.rate).astype(np.int64)
        sel = self._selected(k)
        fdi = nb.extra.get("fdi")
        self.epochs += t.size
        if fdi is not None:
            fdi = np.asarray(fdi, dtype=np.int64)
            nz = fdi[fdi != 0]
            if nz.size:
                self.flagged += nz.size
                self.bits_or |= int(np.bitwise_or.reduce(nz))
                self.bit_counts += ((nz[:, None] >> np.arange(32)[None, :]) & 1).sum(axis=0)
        hb = nb.extra.get("alt_baro")
        hb_sel = None
        if hb is not None:
            hb_sel = self._baro_at(np.asarray(hb, float), sel)
        if sel.size == 0:
            return
        self.parts.append({
            "k": k[sel], "t": t[sel], "nav": nb.nav[sel],
            "sigma": {kk: np.asarray(v)[sel] for kk, v in nb.extra.items() if kk.startswith("sigma_")},
            "truth": {f: a[sel] for f, a in tr.present_fields().items()},
            "alt_baro": hb_sel,
        })

    def _rows(self) -> tuple[dict[str, np.ndarray], np.ndarray] | None:
        parts = self.parts
        if not parts:
            return None
        cat = np.concatenate
        n_sel = sum(p["t"].size for p in parts)
        ks = cat([p["k"] for p in parts])
        t = cat([p["t"] for p in parts])
        nav = cat([p["nav"] for p in parts])
        names = [kk for kk in parts[0]["sigma"] if all(kk in p["sigma"] for p in parts)]
        extra = {kk: cat([p["sigma"][kk] for p in parts]) for kk in names}
        sig = {s: cat([p["sigma"][s] if s in p["sigma"] else np.full(p["t"].size, np.nan) for p in parts])
               for s in SIGMA_COLUMNS}
        sub = TruthChunk(**{f: cat([p["truth"][f] for p in parts]) for f in parts[0]["truth"]})
        est = nav_columns(t, nav, extra)
        tru = truth_columns(sub)
        e = nav_errors(est, tru)
        if e["t"].size != n_sel:
            raise RuntimeError("navigation and truth epochs do not match")
        row = {"t": e["t"], "height": sub.alt - self.alt0}
        for m in METRICS:
            if m in e:
                row[m] = e[m]
        row["pos3d"] = np.sqrt(e["horizontal"] ** 2 + e["down"] ** 2)
        hb = [p["alt_baro"] if p["alt_baro"] is not None else np.full(p["t"].size, np.nan) for p in parts]
        row["alt_baro"] = cat(hb) - sub.alt
        row.update(sig)
        return row, ks

    def result(self) -> dict[str, Any]:
        def empty():
            return {c: np.zeros(0) for c in SERIES_COLUMNS}

        series, evals = empty(), empty()
        got = self._rows()
        if got is not None:
            row, ks = got
            on_grid = ks % self.step == 0
            ev = np.isin(ks, self.eval_k)
            for m in METRICS:
                v = np.abs(row[m][on_grid])
                v = v[np.isfinite(v)]
                if v.size:
                    self.maxabs[m] = max(self.maxabs[m], float(v.max()))
            series = {c: np.asarray(row[c])[on_grid] for c in SERIES_COLUMNS}
            evals = {c: np.asarray(row[c])[ev] for c in SERIES_COLUMNS}
        return {"series": series, "eval": evals, "maxabs": dict(self.maxabs),
                "fdi": {"bits_or": int(self.bits_or), "epochs_flagged": int(self.flagged),
                        "epochs": int(self.epochs), "bit_counts": self.bit_counts.tolist()}}


def run_seed(spec_json: str, run_index: int, configs: list[str]) -> dict[str, Any]:
    """One Monte Carlo run: the seed ``first_seed + run_index``, every configuration.

    Takes the spec as JSON (it is what travels to a process pool or a Dask worker) and
    returns plain arrays and numbers: ``{"run", "seed", "timing", "configs": {spec: result}}``
    with, per configuration, the decimated ``series``, the ``eval`` rows, the flight-wide
    ``maxabs`` and the ``fdi`` summary. Nothing is written here.

    The run holds BLAS to one thread, on every back end (in process, local workers, Dask):
    its matrices are 3×3 to a few dozen states, where BLAS threads only spin against the
    other workers (2 warm runs in one process on the loaded 2-core VM, 24 Dec: 17.2-17.4
    CPU-s with OpenBLAS's default threads, 10.9 CPU-s with one; ``bench/run.py
    campaign_blas_threads``).

    Parameters
    ----------
    spec_json : str
        The :class:`CampaignSpec` as JSON (``model_dump_json``).
    run_index : int
        Index i of the run (seed ``first_seed + i``).
    configs : list of str
        Canonical geometry specs to fly.

    Returns
    -------
    dict
        ``{"run", "seed", "timing", "configs": {spec: result}}`` as above; errors in m,
        m/s and deg (:data:`METRICS`).
    """
    with threadpool_limits(limits=1, user_api="blas"):
        return _run_seed(spec_json, run_index, configs)


def _run_seed(spec_json: str, run_index: int, configs: list[str]) -> dict[str, Any]:
    t_all = time.perf_counter()
    c_all = time.process_time()
    spec = CampaignSpec.model_validate_json(spec_json)
    seed = spec.first_seed + int(run_index)
    # wall time per stage, and the process CPU time per stage (cpu_*: robust to other load
    # on the machine; includes the simulator's helper threads)
    timing = {"truth": 0.0, "sim": 0.0, "chain": 0.0, "eval": 0.0,
              "cpu_sim": 0.0, "cpu_chain": 0.0, "cpu_eval": 0.0}
    tq = time.perf_counter()
    truth = shared_truth(spec)
    timing["truth"] = time.perf_counter() - tq
    sims = _make_sims(spec, seed, configs)
    lead = sims[0]
    rate = lead.nav_rate
    duration = flight_duration(spec, lead.scenario)
    until = spec.duration
    t_start = nav_start(spec)
    if spec.init == "align":
        hold = float(lead.scenario.start.hold) if not lead.scenario.start.airborne else 0.0
        if t_start > hold + 1e-9:
            raise ConfigError(f"campaign '{spec.name}': align_s = {t_start:g} s but the vehicle rests only "
                              f"{hold:g} s at the start of scenario '{spec.scenario}'")
    k_start = int(round(t_start * rate))
    step = max(1, int(round(series_dt(spec, duration) * rate)))
    eval_k = np.rint(evaluation_times(spec, duration, rate) * rate).astype(np.int64)
    alt0 = float(truth.initial_state().alt)
    evals = [_Evaluator(step, eval_k, alt0, rate) for _ in configs]
    chains = [None] * len(configs)
    prev_t = [0.0] * len(configs)
    gens = [s.blocks(spec.chunk_s, with_adc=False, until=until) for s in sims]
    while True:
        ts, cs = time.perf_counter(), time.process_time()
        blocks = []
        for g in gens:
            b = next(g, None)
            blocks.append(b)
        timing["sim"] += time.perf_counter() - ts
        timing["cpu_sim"] += time.process_time() - cs
        if blocks[0] is None:
            break
        aid_cols = {c: v for c, v in blocks[0].log.items()
                    if c.startswith(("mag_", "baro_", "gnss_")) or c == "airspeed"}
        for j, (sim, blk) in enumerate(zip(sims, blocks)):
            lg = blk.log
            t = lg["t"]
            a = 0
            if chains[j] is None:
                k = np.rint(t * rate).astype(np.int64)
                if k[-1] <= k_start:
                    continue
                i0 = int(np.searchsorted(k, k_start))
                if spec.init == "align" and (i0 >= k.size or k[i0] != k_start):
                    raise ConfigError(f"campaign '{spec.name}': the alignment window must end inside the "
                                      f"first block (chunk_s ≥ align_s)")
                tc, cc = time.perf_counter(), time.process_time()
                init, sig = _initial(spec, sim, aid_cols, blk, i0)
                chains[j] = _chain_for(spec, sim, init, sig)
                prev_t[j] = float(init.t)
                a = i0 + 1 if spec.init == "align" else 0
                timing["chain"] += time.perf_counter() - tc
                timing["cpu_chain"] += time.process_time() - cc
            if a >= t.size:
                continue
            sl = slice(a, None)
            tt = t[sl]
            dt = np.diff(np.concatenate([[prev_t[j]], tt]))
            prev_t[j] = float(tt[-1])
            g, acc = blk.imu[0][sl], blk.imu[1][sl]  # the simulator's module matrices (the log's columns are views)
            aux = {c: v[sl] for c, v in aid_cols.items()}
            tc, cc = time.perf_counter(), time.process_time()
            nb = chains[j].process(EpochBlock(tt, dt, g, acc, aux))
            te, ce = time.perf_counter(), time.process_time()
            timing["chain"] += te - tc
            timing["cpu_chain"] += ce - cc
            trs = blk.truth if a == 0 else blk.truth.slice(a, len(blk.truth))
            evals[j].add(trs, nb)
            timing["eval"] += time.perf_counter() - te
            timing["cpu_eval"] += time.process_time() - ce
    te, ce = time.perf_counter(), time.process_time()
    results = [ev.result() for ev in evals]
    timing["eval"] += time.perf_counter() - te
    timing["cpu_eval"] += time.process_time() - ce
    timing["total"] = time.perf_counter() - t_all
    timing["cpu_total"] = time.process_time() - c_all
    out = {"run": int(run_index), "seed": int(seed), "timing": timing, "configs": {}}
    for c, r, ch in zip(configs, results, chains):
        r["mode"] = ch.mode if ch is not None else None
        # per aid: updates, rejects, widenings after runs of rejects, the noise in use
        r["aids"] = ch.aid_report() if ch is not None else []
        out["configs"][c] = r
    return out


# =====================================================================================
# storage
# =====================================================================================


class CampaignDir:
    """The files of one campaign directory (see the module docstring).

    Parameters
    ----------
    root : str or Path
        The campaign directory (``--out`` of ``redins compare``).
    """

    def __init__(self, root: str | Path):
        self.root = Path(root)

    @property
    def manifest_path(self) -> Path:
        return self.root / MANIFEST

    def run_dir(self, run: int) -> Path:
        """The directory of one run.

        Parameters
        ----------
        run : int
            Run index (0-based).

        Returns
        -------
        Path
            ``ROOT/runs/run_NNNNN``.
        """
        return self.root / "runs" / f"run_{run:05d}"

    def series_path(self, run: int, key: str) -> Path:
        """The error-series file of one run and configuration.

        Parameters
        ----------
        run : int
            Run index.
        key : str
            The configuration's :func:`config_key`.

        Returns
        -------
        Path
            ``run_dir(run)/KEY.series.parquet``.
        """
        return self.run_dir(run) / f"{key}.series.parquet"

    def eval_path(self, run: int, key: str) -> Path:
        """The evaluation file of one run and configuration (its presence marks the run
        as done).

        Parameters
        ----------
        run, key : int, str
            As :meth:`series_path`.

        Returns
        -------
        Path
            ``run_dir(run)/KEY.eval.parquet``.
        """
        return self.run_dir(run) / f"{key}.eval.parquet"

    def manifest(self) -> dict[str, Any]:
        """The campaign's description, ``campaign.json``.

        Returns
        -------
        dict
            The manifest as written by :meth:`write_manifest`.

        Raises
        ------
        redins.core.errors.ConfigError
            The directory holds no ``campaign.json``.
        """
        if not self.manifest_path.exists():
            raise ConfigError(f"{self.root}: no {MANIFEST} (not a campaign directory; run `redins compare`)")
        return json.loads(self.manifest_path.read_text())

    def write_manifest(self, man: dict[str, Any]) -> None:
        """Write ``campaign.json`` (temporary name, then rename), creating the directory.

        Parameters
        ----------
        man : dict
            The manifest (JSON-serialisable).
        """
        self.root.mkdir(parents=True, exist_ok=True)
        tmp = self.manifest_path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(man, indent=1, sort_keys=True))
        os.replace(tmp, self.manifest_path)

    def done(self, run: int, keys: Iterable[str]) -> bool:
        """Whether a run's files exist for every configuration.

        Parameters
        ----------
        run : int
            Run index.
        keys : iterable of str
            Configuration keys.

        Returns
        -------
        bool
            True when both the series and the eval file of every key exist.
        """
        return all(self.eval_path(run, k).exists() and self.series_path(run, k).exists() for k in keys)

    def completed_runs(self, man: dict[str, Any] | None = None) -> list[int]:
        """The runs of the campaign whose files are complete.

        Parameters
        ----------
        man : dict, optional
            The manifest; None: read from the directory.

        Returns
        -------
        list of int
            Indices r < ``man["runs"]`` for which :meth:`done` holds, ascending.

        Raises
        ------
        redins.core.errors.ConfigError
            ``man`` is None and the directory holds no manifest.
        """
        man = man or self.manifest()
        keys = [c["key"] for c in man["configs"]]
        return [r for r in range(man["runs"]) if self.done(r, keys)]

    def write_run(self, res: dict[str, Any], keys: dict[str, str]) -> None:
        """Write one run's files atomically (temporary name, then rename); the eval files,
        which mark the run as done, go last.

        Series columns are stored as float32 (``t`` and ``height`` float64), eval columns
        as float64; the run's metadata (seed, mode, maxima, FDI summary, timing) goes in
        the Parquet schema metadata under ``redins``.

        Parameters
        ----------
        res : dict
            A :func:`run_seed` result.
        keys : dict of str to str
            Canonical spec → configuration key.
        """

        run = res["run"]
        d = self.run_dir(run)
        d.mkdir(parents=True, exist_ok=True)
        staged = []
        for spec, r in res["configs"].items():
            key = keys[spec]
            meta = {"run": run, "seed": res["seed"], "config": spec, "mode": r["mode"],
                    "maxabs": r["maxabs"], "fdi": r["fdi"], "timing": res["timing"]}
            md = {b"redins": json.dumps(meta).encode()}
            for kind, path in (("series", self.series_path(run, key)), ("eval", self.eval_path(run, key))):
                cols = r[kind]
                arrays = {c: (np.asarray(cols[c], np.float64) if c in ("t", "height") or kind == "eval"
                              else np.asarray(cols[c], np.float32)) for c in SERIES_COLUMNS}
                tab = pa.table(arrays).replace_schema_metadata(md)
                tmp = path.with_name(path.name + ".tmp")
                pq.write_table(tab, tmp, compression="zstd")
                staged.append((kind, tmp, path))
        for kind in ("series", "eval"):
            for k, tmp, path in staged:
                if k == kind:
                    os.replace(tmp, path)

    def read_eval(self, run: int, key: str) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """The evaluation rows of one run and configuration, with the run's metadata.

        Parameters
        ----------
        run : int
            Run index.
        key : str
            Configuration key.

        Returns
        -------
        columns : dict of str to ndarray
            :data:`SERIES_COLUMNS` at the evaluation epochs (m, m/s, deg, s).
        meta : dict
            run, seed, config, mode, maxabs, fdi, timing.
        """

        tab = pq.read_table(self.eval_path(run, key))
        meta = json.loads(tab.schema.metadata[b"redins"])
        return {c: tab.column(c).to_numpy() for c in tab.column_names}, meta

    def read_series(self, run: int, key: str, columns=None) -> dict[str, np.ndarray]:
        """The stored error series of one run and configuration.

        Parameters
        ----------
        run, key : int, str
            As :meth:`read_eval`.
        columns : iterable of str, optional
            Columns to read; None: all of :data:`SERIES_COLUMNS`.

        Returns
        -------
        dict of str to ndarray
            The columns as float64 (m, m/s, deg, s).
        """

        tab = pq.read_table(self.series_path(run, key), columns=list(columns) if columns else None)
        return {c: tab.column(c).to_numpy().astype(np.float64) for c in tab.column_names}


def build_manifest(spec: CampaignSpec, configs: list[str], runs: int) -> dict[str, Any]:
    scn = load_scenario(spec.scenario)
    canon = [canonical_config(c) for c in configs]
    if len(set(canon)) != len(canon):
        raise ConfigError(f"configurations {configs}: the same geometry is named twice")
    keys = [config_key(c) for c in canon]
    dur = flight_duration(spec, scn)
    rate = float(scn.rates.nav)
    return {
        "format": FORMAT_VERSION,
        "spec": json.loads(spec.model_dump_json()),
        "configs": [{"spec": c, "key": k, "label": config_label(c), "given": g}
                    for c, k, g in zip(canon, keys, configs)],
        "runs": int(runs),
        "duration": dur,
        "nav_rate": rate,
        "series_dt": series_dt(spec, dur),
        "eval_times": evaluation_times(spec, dur, rate).tolist(),
        "outages": [list(w) for w in spec.outages.resolve(dur)] if spec.outages else [],
        "start_lat_deg": float(scn.start.lat),
        "preset": spec.preset or scn.sensors.preset,
    }


def _same_campaign(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    """Keys in which two manifests differ (ignoring the number of runs)."""
    diff = []
    for k in set(a) | set(b):
        if k in ("runs", "truth_s"):
            continue
        if k == "spec":
            sa = {kk: v for kk, v in a[k].items() if kk != "runs"}
            sb = {kk: v for kk, v in b.get(k, {}).items() if kk != "runs"}
            diff += [f"spec.{kk}" for kk in set(sa) | set(sb) if sa.get(kk) != sb.get(kk)]
        elif a.get(k) != b.get(k):
            diff.append(k)
    return sorted(diff)


# =====================================================================================
# the runner: in process, process pool or Dask
# =====================================================================================


@dataclass
class CampaignResult:
    root: Path
    manifest: dict[str, Any]
    ran: list[int] = field(default_factory=list)
    skipped: list[int] = field(default_factory=list)
    wall_s: float = 0.0


def _die_with_parent(parent: int | None = None) -> None:
    """Worker start-up: ask the kernel to SIGKILL this worker when its parent dies (Linux
    prctl PR_SET_PDEATHSIG), so a killed ``redins compare`` leaves no idle workers holding
    hundreds of MB. Elsewhere a daemon thread polls the parent id instead."""
    parent = os.getppid() if parent is None else parent
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        pr_set_pdeathsig = 1
        if libc.prctl(pr_set_pdeathsig, int(signal.SIGKILL), 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl")
    except (OSError, AttributeError):
        def watch():
            while os.getppid() == parent:
                time.sleep(1.0)
            os._exit(1)

        threading.Thread(target=watch, daemon=True, name="redins-parent-watch").start()
    if os.getppid() != parent:  # the parent died before the request took effect
        os._exit(1)


def _worker_init(parent: int | None = None) -> None:
    """Initializer of the local worker processes (``parent``: the pid that started them)."""
    _die_with_parent(parent)
    _keep_heap()


def _keep_heap() -> None:
    """Worker start-up: let glibc serve large arrays from the heap and keep freed memory
    for reuse instead of mapping fresh pages for every block (the 100 Hz blocks are tens
    of MB: each fresh mapping costs page faults, ~10 % of a run's CPU). No-op elsewhere."""

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        m_trim_threshold, m_mmap_threshold = -1, -3
        libc.mallopt(m_mmap_threshold, 1 << 30)
        libc.mallopt(m_trim_threshold, (1 << 31) - 1)
    except (OSError, AttributeError):
        pass


def _pool_context():
    try:
        return mp.get_context("fork")  # workers inherit the truth generated in the parent
    except ValueError:
        return mp.get_context("spawn")


def run_campaign(spec: CampaignSpec, out: str | Path, *, configs: list[str] | None = None,
                 runs: int | None = None, jobs: int | None = None, scheduler: str | None = None,
                 resume: bool = False, overwrite: bool = False,
                 progress: Callable[[int, int], None] | None = None,
                 precompute_truth: bool = True) -> CampaignResult:
    """Run (or resume) a campaign into ``out``.

    ``jobs``: worker processes (default: every local core; 1 = in this process);
    ``scheduler``: the address of a Dask scheduler (``tcp://HOST:PORT``) or a
    ``dask.distributed.Client``; ``resume``: keep the runs whose files exist (the campaign
    description must match, apart from the number of runs); ``progress(done, total)`` is
    called after every finished run; ``overwrite``: delete a previous campaign in ``out``
    (its ``runs/`` and ``campaign.json``) first. Each run's files are written as soon as
    it finishes.

    Parameters
    ----------
    spec : CampaignSpec
        The campaign.
    out : str or Path
        The campaign directory.
    configs : list of str, optional
        Geometry specs; None: ``spec.configs``.
    runs : int, optional
        Number of runs; None: ``spec.runs``.
    jobs, scheduler, resume, overwrite, progress
        As above.
    precompute_truth : bool, default True
        With local workers started by fork: generate the shared truth in this process
        first, so every worker inherits it.

    Returns
    -------
    CampaignResult
        The directory, the manifest, the runs made and skipped, and the wall time (s).

    Raises
    ------
    redins.core.errors.ConfigError
        ``overwrite`` with ``resume``; a campaign in ``out`` that differs (with
        ``resume``) or holds finished runs (without it); the same geometry named twice;
        a spec that does not validate with ``configs``/``runs``.
    """
    t0 = time.perf_counter()
    configs = list(configs or spec.configs)
    runs = int(runs or spec.runs)
    spec = load_campaign(spec, configs=configs, runs=runs)
    cd = CampaignDir(out)
    man = build_manifest(spec, configs, runs)
    if overwrite and resume:
        raise ConfigError("--overwrite and --resume exclude each other")
    if overwrite and cd.manifest_path.exists():
        shutil.rmtree(cd.root / "runs", ignore_errors=True)
        cd.manifest_path.unlink()
    if cd.manifest_path.exists():
        old = cd.manifest()
        diff = _same_campaign(old, man)
        if diff and resume:
            raise ConfigError(f"{cd.root}: --resume: the campaign there differs in {', '.join(diff)}")
        if not resume and cd.completed_runs(old):
            raise ConfigError(f"{cd.root}: holds a campaign already; use --resume to continue it, "
                              f"--overwrite to replace it, or another --out")
    cd.write_manifest(man)
    keys = {c["spec"]: c["key"] for c in man["configs"]}
    canon = [c["spec"] for c in man["configs"]]
    todo = [r for r in range(runs) if not (resume and cd.done(r, keys.values()))]
    skipped = [r for r in range(runs) if r not in set(todo)]
    res = CampaignResult(cd.root, man, skipped=skipped)
    total = runs
    done = len(skipped)
    if progress:
        progress(done, total)
    spec_json = spec.model_dump_json()

    def finished(r):
        nonlocal done
        cd.write_run(r, keys)
        res.ran.append(r["run"])
        done += 1
        if progress:
            progress(done, total)

    if todo:
        if scheduler is not None:
            _run_dask(scheduler, spec_json, canon, todo, finished)
        else:
            n_jobs = int(jobs or os.cpu_count() or 1)
            n_jobs = max(1, min(n_jobs, len(todo)))
            if n_jobs == 1:
                for r in todo:
                    finished(run_seed(spec_json, r, canon))
            else:
                ctx = _pool_context()
                if precompute_truth and ctx.get_start_method() == "fork":
                    tq = time.perf_counter()
                    shared_truth(spec)  # generated once here, inherited by every worker
                    man["truth_s"] = time.perf_counter() - tq
                    cd.write_manifest(man)
                with ProcessPoolExecutor(max_workers=n_jobs, mp_context=ctx, initializer=_worker_init,
                                         initargs=(os.getpid(),)) as ex:
                    _windowed(lambda r: ex.submit(run_seed, spec_json, r, canon), todo, 2 * n_jobs, finished)
    res.wall_s = time.perf_counter() - t0
    return res


def _windowed(submit, todo, window, finished):
    """Keep at most ``window`` runs in flight; hand each result to ``finished`` as it
    arrives and forget it (memory does not grow with the number of runs)."""
    queue = list(todo)[::-1]
    pending = set()
    try:
        while queue or pending:
            while queue and len(pending) < window:
                pending.add(submit(queue.pop()))
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                finished(f.result())
    except BaseException:
        for f in pending:
            f.cancel()
        raise


def _run_dask(scheduler, spec_json, canon, todo, finished):
    try:
        Client, as_completed = distributed.Client, distributed.as_completed
    except ImportError as exc:  # pragma: no cover - dask is a declared extra
        raise ConfigError(f"--scheduler needs dask.distributed ({exc})") from None
    own = not hasattr(scheduler, "submit")
    client = Client(scheduler) if own else scheduler
    try:
        n_workers = max(1, sum(w.get("nthreads", 1) for w in client.scheduler_info().get("workers", {}).values()))
        queue = list(todo)[::-1]

        def submit(r):
            return client.submit(run_seed, spec_json, r, canon, pure=False,
                                 key=f"redins-run-{r}-{os.getpid()}-{time.time_ns()}")

        ac = as_completed([submit(queue.pop()) for _ in range(min(len(queue), 2 * n_workers))])
        for f in ac:
            res = f.result()
            f.release()
            del f
            if queue:
                ac.add(submit(queue.pop()))
            finished(res)
    finally:
        if own:
            client.close()
