"""The simulator: a scenario's truth through the sensor block, streamed in blocks.

``Simulator`` ties together the truth trajectory (``sim.trajectory``), the inertial
modules (``sim.modules``: N single-axis gyros and N accelerometers with their filters
and 12-bit ADCs), the module temperatures (``sim.temperature``) and the aiding sensors
(``sim.aiding``: magnetometer, barometer, GNSS, airspeed). It yields one
:class:`SimBlock` per chunk of flight: the truth at the navigation epochs, the sensor
log columns of ``shared/CONVENTIONS.md`` at those epochs and, on the ADC path, the raw
ADC samples. Nothing of a 5 h flight at 1 kHz is held in memory at once.

Two paths produce the epoch values:

* ADC path (default): truth increments at the ADC rate → modules (axis, errors,
  filter, ADC) → counts → engineering units → mean over the n samples of each epoch
  (the navigation computer's averaging, ``redins.nav.preprocess``);
* fast path (``fast=True``): the modules' statistically equivalent epoch means
  (``ModuleBank.step_averaged``) straight from the epoch increments — for campaigns.

Used from Python by the Monte Carlo (no files) and by ``redins simulate`` (files).
"""

from __future__ import annotations

import math
import queue
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from redins.core.errors import ConfigError
from redins.core.rotations import quat_to_euler
from redins.geometry import axes as geometry
from redins.io.logio import TableWriter, nav_columns, write_sidecar
from redins.sensors.presets import load_sensor_preset
from redins.sim.aiding import AuxSensors, load_aux_config, to_log_columns
from redins.sim.faults import Fault
from redins.sim.modules import make_imu
from redins.sim.scenario import load_scenario
from redins.sim.temperature import TemperatureProfile
from redins.sim.trajectory import TrajectoryGenerator
from redins.sim.truth import TruthChunk


@dataclass
class SimBlock:
    """One chunk of simulated flight.

    truth: TruthChunk at the navigation epochs (increments over each epoch);
    log: generic-log columns at those epochs (t, gyro_k rad/s, accel_k m/s², temps °C,
    mag µT, baro Pa/°C, gnss deg/m/m·s⁻¹, airspeed m/s; NaN where no sample);
    adc: raw samples at the ADC rate (t, counter, gyro_counts, accel_counts, status,
    temps) on the ADC path, else None;
    imu: (gyros (m, N_g), accels (m, N_a)), the arrays the log's gyro_k / accel_k columns
    are views of (for a consumer that wants the matrix, without stacking the columns).

    Attributes
    ----------
    truth : TruthChunk
        Truth at the navigation epochs.
    log : dict of str to ndarray
        Generic-log columns (units above).
    adc : dict of str to ndarray or None
        Raw ADC-rate samples (ADC path only).
    imu : tuple of ndarray or None
        (gyros (m, N_g) rad/s, accels (m, N_a) m/s²).
    """

    truth: Any
    log: dict[str, np.ndarray]
    adc: dict[str, np.ndarray] | None = None
    imu: tuple[np.ndarray, np.ndarray] | None = None


def _geometry_section(scenario, config: str | None) -> dict[str, Any]:
    """The scenario's [geometry] table, with ``config`` (a geometry spec) replacing both
    the gyro and accelerometer axes when given."""
    sec = dict(scenario.geometry.model_dump())
    if config:
        sec["gyro"] = config
        sec["accel"] = config
        # the scenario's angles belong to its own geometry: a named --config takes its
        # defaults (cone:4 is the isotropic cone) unless the spec carries its parameters
        for k in ("gyro_axes", "accel_axes", "alpha_deg", "beta_deg", "n"):
            sec.pop(k, None)
    return sec


def _faults(scenario, extra):
    out = []
    for i, f in enumerate(list(scenario.faults) + list(extra or [])):
        if isinstance(f, Fault):
            out.append(f)
            continue
        try:
            out.append(Fault.model_validate(f))
        except Exception as exc:  # pydantic's message, with the scenario key in front
            raise ConfigError(f"{scenario.source}: key 'faults[{i}]': {exc}") from None
    return out


def _outages(scenario) -> list[tuple[float, float]]:
    raw = scenario.gnss.get("outages", []) if isinstance(scenario.gnss, dict) else []
    out = []
    for i, w in enumerate(raw):
        if not (isinstance(w, (list, tuple)) and len(w) == 2 and float(w[1]) > float(w[0])):
            raise ConfigError(f"{scenario.source}: key 'gnss.outages[{i}]': must be [t_start, t_end] "
                              "with t_end > t_start (s)")
        out.append((float(w[0]), float(w[1])))
    return out


class Simulator:
    """One simulated flight of one sensor block.

    scenario: a Scenario or a name/path; seed: every random draw derives from it;
    config: geometry spec for both gyros and accels (e.g. "pyramid", "orthogonal",
    "cone:5", "pyramid:alpha=35.26"); None keeps the scenario's [geometry];
    preset: sensor preset name/path (None: the scenario's); fast: the averaged fast
    path; ideal: perfect inertial sensors (no errors, no quantisation); faults: extra
    Fault objects or dicts on top of the scenario's [faults]; aiding: aiding-sensor
    preset name/path (None: the scenario's ``aux.preset`` or "default"); truth_generator:
    a shared truth to replay instead of generating it; threads: run the truth ahead, the
    two banks and the aiding on helper threads (False: all in the caller's thread, the
    same bits).

    Parameters
    ----------
    scenario : Scenario, str or Path
        The flight (a name or a TOML path).
    seed : int, optional
        Seed of every random draw.
    config : str, optional
        Geometry spec of both gyros and accelerometers.
    preset : str, optional
        Sensor preset name or path.
    fast : bool, optional
        The averaged fast path (100 Hz) instead of the ADC path.
    ideal : bool, optional
        Perfect inertial sensors.
    faults : list, optional
        Extra faults (``Fault`` or dicts).
    aiding : str, optional
        Aiding-sensor preset name or path.
    truth_generator : TrajectoryGenerator or TruthCache, optional
        A shared truth to replay.
    threads : bool, optional
        Pipeline the truth, banks and aiding on helper threads (same bits either way).
    """

    def __init__(self, scenario, seed: int = 0, config: str | None = None, preset: str | None = None,
                 fast: bool = False, ideal: bool = False, faults=None, aiding: str | None = None,
                 truth_generator=None, threads: bool = True):
        self.scenario = load_scenario(scenario)
        sc = self.scenario
        self.seed = int(seed)
        self.fast = bool(fast)
        self.ideal = bool(ideal)
        self.geometry_section = _geometry_section(sc, config)
        self.h_gyro, self.h_accel, self.mount = geometry.from_sidecar(self.geometry_section, sc.source)
        self.preset_name = preset or sc.sensors.preset
        self.preset = load_sensor_preset(self.preset_name)
        self.imu_rate = float(sc.rates.imu)
        self.nav_rate = float(sc.rates.nav)
        self.n_avg = int(round(self.imu_rate / self.nav_rate))
        # one truth thread: the banks and the aiding run beside it on threads of their own,
        # and splitting the chunks too only oversubscribed the 2 cores (measured: best of
        # 4-5 alternating runs of the 5 h fast path 1.05-1.07 s against 1.14-1.18 s)
        self.traj = truth_generator or TrajectoryGenerator(sc, workers=1)
        self.faults = _faults(sc, faults)

        # independent streams: gyros+accels, temperature, aiding (fixed order: adding a
        # sensor never changes another one's draws)
        ss = np.random.SeedSequence([self.seed, 0x5EED])
        s_imu, s_temp, s_aid = ss.spawn(3)
        self.gyros, self.accels = make_imu(self.preset, self.h_gyro, self.h_accel, s_imu,
                                           adc_rate=self.imu_rate, faults=self.faults, ideal=self.ideal)
        r_tg, r_ta = np.random.default_rng(s_temp).spawn(2)
        ground = float(sc.temperature.get("ground_c", 15.0)) if isinstance(sc.temperature, dict) else 15.0
        alt0 = float(self.traj.initial_state().alt)
        self.temp_gyro = TemperatureProfile.from_preset(self.preset.thermal, self.h_gyro.shape[0],
                                                        ground_temp_c=ground, ground_alt_m=alt0, rng=r_tg)
        self.temp_accel = TemperatureProfile.from_preset(self.preset.thermal, self.h_accel.shape[0],
                                                         ground_temp_c=ground, ground_alt_m=alt0, rng=r_ta)
        self._shared_temp = self.temp_gyro.shares_base_with(self.temp_accel)
        # threads = False: every stage in the calling thread, in the same order of draws (the
        # same bits). For callers whose processes already keep every core busy (a campaign's
        # worker pool): there the helper threads only hand work back and forth, and each
        # wait lets the core idle — on a virtual machine it then comes back to cold caches
        self.threads = bool(threads)
        if self.threads:
            self._pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="redins-sim")
            self._aid_pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="redins-sim-aid")
        else:
            self._pool = self._aid_pool = _InlinePool()
        # instrument = body frame: the frame change is skipped (x @ I is x, bit for bit)
        self._mount_identity = bool(np.array_equal(self.mount, np.eye(3)))
        aid_name = aiding or (sc.aux.get("preset", "default") if isinstance(sc.aux, dict) else "default")
        self.aiding_cfg = load_aux_config(aid_name)
        self.aiding = AuxSensors(self.aiding_cfg, np.random.default_rng(s_aid),
                                 gnss_outages=_outages(sc), t0=0.0)

    # ---- description of the log --------------------------------------------------------

    @property
    def duration(self) -> float:
        return float(self.traj.duration)

    def initial(self) -> dict[str, float]:
        """The sidecar's [initial] table: the truth at t = 0 (degrees, m, m/s).

        Returns
        -------
        dict of str to float
            lat, lon deg; alt m; vn, ve, vd m/s; roll, pitch, heading deg.
        """
        s = self.traj.initial_state()
        return {"lat": math.degrees(s.lat), "lon": math.degrees(s.lon), "alt": float(s.alt),
                "vn": float(s.vel_ned[0]), "ve": float(s.vel_ned[1]), "vd": float(s.vel_ned[2]),
                "roll": math.degrees(s.euler[0]), "pitch": math.degrees(s.euler[1]),
                "heading": math.degrees(s.euler[2]) % 360.0}

    def sidecar(self) -> dict[str, Any]:
        """The log's TOML sidecar: geometry (the nominal axes), initial state, provenance.

        Returns
        -------
        dict
            The sidecar tables (``geometry``, ``initial``, ``nav``, provenance).
        """
        geo = {k: v for k, v in self.geometry_section.items() if v is not None}
        return {
            "geometry": geo,
            "initial": self.initial(),
            # perfect sensors never move by a noise quantum: the stuck-sensor check would
            # (rightly) exclude them, so their logs navigate without fault management
            "nav": {"earth": "wgs84", "preset": self.preset_name, **({"fdi": False} if self.ideal else {})},
            "source": {"scenario": self.scenario.name or self.scenario.source, "seed": self.seed,
                       "preset": self.preset_name, "path": "fast" if self.fast else "adc",
                       "imu_rate_hz": self.imu_rate, "nav_rate_hz": self.nav_rate,
                       "adc_scale_gyro": float(self.gyros.adc_scale),
                       "adc_offset_gyro": float(self.gyros.adc_offset),
                       "adc_scale_accel": float(self.accels.adc_scale),
                       "adc_offset_accel": float(self.accels.adc_offset)},
        }

    # ---- streaming -------------------------------------------------------------------

    def _to_instrument(self, x):
        return x if self._mount_identity else x @ self.mount

    def _bank_adc(self, bank, x, temp, t, aux_f=None):
        """One bank on the ADC path: its ADC samples, then the navigation computer's
        averaging of each epoch of n consecutive samples (``redins.nav.preprocess.Decimator``
        on a gap-free stream: the plain sum of the n values over n, in sample order)."""
        o = bank.step(x, temp, t, aux_f=aux_f)
        n = self.n_avg
        me = o.value.shape[0] // n
        val = o.value.reshape(me, n, -1).sum(axis=1) / n
        tmp = o.temp_meas.reshape(me, n, -1).sum(axis=1) / n
        return o, val, tmp, o.status_word()

    def _temp_base(self, tr):
        """The banks' common temperature part (ambient + self-heating, computed once) when
        their profiles differ only by the module offsets, else None (see _module_temps)."""
        return self.temp_gyro.base(tr.t, tr.alt) if self._shared_temp else None

    @staticmethod
    def _module_temps(profile, tr, base):
        """(m, N) temperatures of one bank: from the common part, or the profile's own."""
        return profile(tr.t, tr.alt) if base is None else profile.from_base(base)

    def _inertial_adc(self, tr):
        """ADC-rate truth (t, alt, f_b, dtheta, dv) → (epoch means of gyros, accels,
        temps; raw ADC dict)."""
        dt = 1.0 / self.imu_rate
        w_i = self._to_instrument(tr.dtheta / dt)
        f_i = self._to_instrument(tr.dv / dt)
        f_inst_now = self._to_instrument(tr.f_b)
        base = self._temp_base(tr)
        tg, ta = self._module_temps(self.temp_gyro, tr, base), self._module_temps(self.temp_accel, tr, base)
        # the two banks are independent: their (nogil) kernels run on two threads
        fg = self._pool.submit(self._bank_adc, self.gyros, w_i, tg, tr.t, f_inst_now)
        oa, a, ta_m, sa = self._bank_adc(self.accels, f_i, ta, tr.t)
        og, g, tg_m, sg = fg.result()
        adc = {"t": tr.t, "gyro_counts": og.counts, "accel_counts": oa.counts,
               "status_gyro": sg, "status_accel": sa,
               "temp_gyro": og.temp_meas, "temp_accel": oa.temp_meas}
        return g, a, tg_m, ta_m, adc

    def _gyros_fast(self, tr, base):
        w_i = self._to_instrument(tr.dtheta / (1.0 / self.nav_rate))
        tg = self._module_temps(self.temp_gyro, tr, base)
        return self.gyros.step_averaged(w_i, tg, tr.t, aux_f=self._to_instrument(tr.f_b), n=self.n_avg)

    def _inertial_fast(self, tr):
        # the two banks are independent: each on its own thread, inputs included (the
        # kernels release the GIL); the temperatures' common part computed once
        base = self._temp_base(tr)
        fg = self._pool.submit(self._gyros_fast, tr, base)
        f_i = self._to_instrument(tr.dv / (1.0 / self.nav_rate))
        ta = self._module_temps(self.temp_accel, tr, base)
        oa = self.accels.step_averaged(f_i, ta, tr.t, n=self.n_avg)
        og = fg.result()
        return og.value, oa.value, og.temp_meas, oa.temp_meas

    def _adc_truth(self, chunk_s: float):
        """(ADC-rate truth, epoch truth) per chunk; each chunk a whole number of epochs."""
        n = self.n_avg
        if hasattr(self.traj, "epoch_chunks"):
            yield from self.traj.epoch_chunks(self.imu_rate, n, chunk_s)
            return
        for tr in self.traj.chunks(self.imu_rate, chunk_s):
            m = (len(tr) // n) * n
            if m == 0:
                continue
            tr = tr.slice(0, m) if m != len(tr) else tr
            yield tr, _epoch_truth(tr, n, TruthChunk)

    def blocks(self, chunk_s: float = 60.0, with_adc: bool = True, until: float | None = None) -> Iterator[SimBlock]:
        """Stream the flight in chunks of ``chunk_s`` seconds (a multiple of the epoch),
        up to the end of the flight or to ``until`` seconds.

        Pipelined on threads: the truth of the next chunks is computed ahead
        (:func:`_prefetch`); the aiding sensors of chunk k + 1 start once the inertial
        modules have finished chunk k (on their own thread, in chunk order: they are
        stateful) and run while block k is consumed and the modules process chunk k + 1.

        Parameters
        ----------
        chunk_s : float, optional
            Chunk length, s.
        with_adc : bool, optional
            Also return the raw ADC samples (ADC path).
        until : float, optional
            Stop at this time, s.

        Yields
        ------
        SimBlock
            One chunk of truth, log columns and (optionally) ADC samples.
        """
        items = self._truth_items(chunk_s, until)
        cur = next(items, None)
        aid = None if cur is None else self._aid_pool.submit(self._aiding_columns, cur[1])
        while cur is not None:
            tr, ep = cur
            if self.fast:
                g, a, tg, ta = self._inertial_fast(tr)
                adc = None
            else:
                g, a, tg, ta, adc = self._inertial_adc(tr)
                if not with_adc:
                    adc = None
            nxt = next(items, None)
            aid_next = None if nxt is None else self._aid_pool.submit(self._aiding_columns, nxt[1])
            log = {"t": ep.t}
            for k in range(g.shape[1]):
                log[f"gyro_{k + 1}"] = g[:, k]
            for k in range(a.shape[1]):
                log[f"accel_{k + 1}"] = a[:, k]
            for k in range(tg.shape[1]):
                log[f"temp_gyro_{k + 1}"] = tg[:, k]
            for k in range(ta.shape[1]):
                log[f"temp_accel_{k + 1}"] = ta[:, k]
            log.update(aid.result())
            yield SimBlock(ep, log, adc, (g, a))
            cur, aid = nxt, aid_next

    def _truth_items(self, chunk_s: float, until: float | None):
        """(ADC-rate or epoch truth, epoch truth) per chunk, computed ahead on a thread,
        cut at ``until``."""
        n = self.n_avg
        chunk_s = max(1.0 / self.nav_rate, round(chunk_s * self.nav_rate) / self.nav_rate)
        ahead = _prefetch if self.threads else _in_turn
        if self.fast:
            src = ahead(self.traj.chunks(self.nav_rate, chunk_s), stop_after=until)
        else:
            src = ahead(self._adc_truth(chunk_s), stop_after=until, time_of=lambda c: c[0].t[-1])
        for item in src:
            tr, ep = (item, item) if self.fast else item
            if until is not None:
                if tr.t[0] > until:
                    break
                keep = int(np.searchsorted(tr.t, until, side="right"))
                if keep < len(tr):
                    if self.fast:
                        tr = ep = tr.slice(0, keep)
                    else:
                        m = (keep // n) * n
                        if m == 0:
                            continue
                        tr, ep = tr.slice(0, m), ep.slice(0, m // n)
            yield tr, ep

    def _aiding_columns(self, ep) -> dict[str, np.ndarray]:
        cols: dict[str, np.ndarray] = {}
        for samples in self.aiding.step(ep).values():
            cols.update(to_log_columns(ep.t, samples))
        return cols


class TruthCache:
    """A trajectory whose chunks are computed once and replayed: the truth of one flight
    shared by every seed and configuration of a campaign (pass it as
    ``Simulator(..., truth_generator=cache)``). Memory: ~240 B per sample (5 h at 100 Hz:
    ~430 MB), so cache epoch-rate truth, not ADC-rate truth.

    Parameters
    ----------
    generator : TrajectoryGenerator
        The trajectory whose chunks are cached.
    """

    def __init__(self, generator):
        self.gen = generator
        self.duration = generator.duration
        self._store: dict[tuple[float, float], list] = {}
        self._init = generator.initial_state()

    def initial_state(self):
        """The truth at t = 0 of the cached trajectory.

        Returns
        -------
        TruthState
            The truth at t = 0.
        """
        return self._init

    def chunks(self, rate_hz: float, chunk_s: float = 60.0):
        """The trajectory's chunks, computed once per (rate, length).

        Parameters
        ----------
        rate_hz : float
            Truth rate, Hz.
        chunk_s : float, optional
            Chunk length, s.

        Returns
        -------
        iterator of TruthChunk
            The cached chunks (computed on the first call for this rate and length).
        """
        key = (float(rate_hz), float(chunk_s))
        if key not in self._store:
            self._store[key] = list(self.gen.chunks(rate_hz, chunk_s))
        return iter(self._store[key])


class _InlinePool:
    """``submit`` runs the call at once in the caller's thread (Simulator(threads=False))."""

    class _Done:
        def __init__(self, fn, args, kwargs):
            self._v = fn(*args, **kwargs)

        def result(self):
            return self._v

    def submit(self, fn, *args, **kwargs):
        return self._Done(fn, args, kwargs)


def _in_turn(chunks, stop_after: float | None = None, time_of=lambda c: c.t[-1]):
    """:func:`_prefetch` without the thread: the chunks computed when asked for."""
    for c in chunks:
        yield c
        if stop_after is not None and time_of(c) >= stop_after:
            return


def _prefetch(chunks, depth: int = 2, stop_after: float | None = None, time_of=lambda c: c.t[-1]):
    """Iterate ``chunks`` with the next ones computed on a background thread.

    The truth kernels release the GIL (numba ``nogil``), so on a multi-core machine the
    trajectory of chunk k+1 is computed while the sensor models process chunk k. The
    producer stops once a chunk passes ``stop_after`` seconds."""
    q: queue.Queue = queue.Queue(maxsize=depth)
    done = object()
    stop = threading.Event()

    def produce():
        try:
            for c in chunks:
                if stop.is_set():
                    break
                q.put(c)
                if stop_after is not None and time_of(c) >= stop_after:
                    break
            q.put(done)
        except BaseException as exc:  # handed to the consumer, re-raised there
            q.put(exc)

    th = threading.Thread(target=produce, name="redins-truth", daemon=True)
    th.start()
    try:
        while True:
            item = q.get()
            if item is done:
                return
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        while th.is_alive():
            try:
                q.get_nowait()
            except queue.Empty:
                th.join(timeout=0.05)


def _epoch_truth(tr, n, cls):
    """ADC-rate truth → truth at every n-th sample, increments summed over each epoch."""
    sl = slice(n - 1, None, n)
    m = len(tr) // n
    return cls(t=tr.t[sl], lat=tr.lat[sl], lon=tr.lon[sl], alt=tr.alt[sl], vel_ned=tr.vel_ned[sl],
               q=tr.q[sl], euler=tr.euler[sl], omega_b=tr.omega_b[sl], f_b=tr.f_b[sl],
               dtheta=tr.dtheta.reshape(m, n, 3).sum(axis=1), dv=tr.dv.reshape(m, n, 3).sum(axis=1),
               airspeed=tr.airspeed[sl], wind_ned=tr.wind_ned[sl])


def truth_columns(tr) -> dict[str, np.ndarray]:
    """Truth in the navigation-output columns of CONVENTIONS (degrees at this edge).

    Parameters
    ----------
    tr : TruthChunk
        Truth samples.

    Returns
    -------
    dict of str to ndarray
        t s; lat, lon deg; alt m; vn, ve, vd m/s; roll, pitch, heading deg; q; airspeed m/s.
    """
    nav = np.column_stack([tr.lat, tr.lon, tr.alt, tr.vel_ned, tr.q])
    cols = nav_columns(tr.t, nav)
    cols["airspeed"] = tr.airspeed
    return cols


def write_simulation(sim: Simulator, out_dir: str | Path, fmt: str = "parquet", chunk_s: float = 60.0,
                     write_adc: bool = True, progress=None, until: float | None = None) -> dict[str, Path]:
    """Run a simulation and write truth, sensor log (+ sidecar) and raw ADC samples.

    Files: ``truth.<fmt>`` (truth at the scenario's truth rate, the navigation-output
    columns), ``sensors.<fmt>`` (generic sensor log at the navigation epochs),
    ``sensors.toml`` (sidecar), ``adc.<fmt>`` (raw counts at the ADC rate; ADC path only).
    Streamed block by block: memory stays flat whatever the duration.

    Parameters
    ----------
    sim : Simulator
        The flight to run.
    out_dir : str or Path
        Output directory.
    fmt : str, optional
        ``"parquet"`` or ``"csv"``.
    chunk_s : float, optional
        Chunk length, s.
    write_adc : bool, optional
        Also write the raw ADC samples.
    progress : callable, optional
        Called with the simulated time, s.
    until : float, optional
        Stop at this time, s.

    Returns
    -------
    dict of str to Path
        The files written, by kind (truth, sensors, sidecar, adc).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if fmt not in ("parquet", "csv"):
        raise ConfigError(f"output format must be 'parquet' or 'csv', not '{fmt}'")
    paths = {"truth": out / f"truth.{fmt}", "sensors": out / f"sensors.{fmt}"}
    if write_adc and not sim.fast:
        paths["adc"] = out / f"adc.{fmt}"
    truth_every = max(1, int(round(sim.nav_rate / float(sim.scenario.rates.truth))))
    writers = {k: TableWriter(p) for k, p in paths.items()}
    # the initial row: the state at t = 0 (CONVENTIONS: integration uses the rows after it)
    s0 = sim.traj.initial_state()
    init_truth = _initial_truth_row(s0)
    first = True
    n_done = 0  # epochs written so far: the truth file keeps every truth_every-th
    try:
        for blk in sim.blocks(chunk_s, with_adc=write_adc, until=until):
            m = len(blk.truth)
            sel = np.flatnonzero((np.arange(n_done, n_done + m) + 1) % truth_every == 0)
            n_done += m
            tc = {k: v[sel] for k, v in truth_columns(blk.truth).items()}
            if first:
                writers["truth"].write({k: np.concatenate([[init_truth.get(k, np.nan)], v]) for k, v in tc.items()})
                log0 = {k: np.concatenate([[0.0 if k == "t" else np.nan], v]) for k, v in blk.log.items()}
                writers["sensors"].write(log0)
                first = False
            else:
                writers["truth"].write(tc)
                writers["sensors"].write(blk.log)
            if "adc" in writers and blk.adc is not None:
                writers["adc"].write(_adc_columns(blk.adc))
            if progress is not None:
                progress(float(blk.truth.t[-1]))
    except BaseException:
        # interrupted or failed: no partial file; the previous ones stay as they were
        for w in writers.values():
            w.abort()
        raise
    for w in writers.values():
        w.close()
    paths["sidecar"] = write_sidecar(paths["sensors"], sim.sidecar())
    return paths


def _initial_truth_row(s0) -> dict[str, float]:
    r, p, h = quat_to_euler(np.asarray(s0.q, dtype=float))
    return {"t": 0.0, "lat": math.degrees(s0.lat), "lon": math.degrees(s0.lon), "alt": float(s0.alt),
            "vn": float(s0.vel_ned[0]), "ve": float(s0.vel_ned[1]), "vd": float(s0.vel_ned[2]),
            "roll": math.degrees(r), "pitch": math.degrees(p), "heading": math.degrees(h) % 360.0,
            "qw": float(s0.q[0]), "qx": float(s0.q[1]), "qy": float(s0.q[2]), "qz": float(s0.q[3])}


def _adc_columns(adc: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    cols = {"t": adc["t"]}
    for name in ("gyro_counts", "accel_counts"):
        arr = adc[name]
        base = name.split("_")[0]
        for k in range(arr.shape[1]):
            cols[f"{base}_{k + 1}"] = arr[:, k]
    cols["status_gyro"] = adc["status_gyro"]
    cols["status_accel"] = adc["status_accel"]
    for name in ("temp_gyro", "temp_accel"):
        arr = adc[name]
        for k in range(arr.shape[1]):
            cols[f"{name}_{k + 1}"] = arr[:, k].astype(np.float32)
    return cols
