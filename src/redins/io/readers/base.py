"""The reader-independent part of real-data input: the :class:`RealLog` type and
:func:`build_log`, which puts a reader's sample streams onto one epoch grid (pure I/O: no
navigation; the initial state of a real log is computed by :mod:`redins.nav.reallog`,
passed in as ``start``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from redins.core.config import load_toml, validate
from redins.core.errors import ConfigError, LogFormatError
from redins.geometry import axes as geometry
from redins.io.logio import SensorLog, Sidecar, write_columns, write_sidecar
from redins.io.readers.resample import (
    TimingReport,
    clean_times,
    epoch_grid,
    mean_over_epochs,
    place_samples,
    timing_report,
)

__all__ = ["Instance", "RealLog", "build_log", "READER_SUFFIXES", "RESAMPLING"]

READER_SUFFIXES = {".ulg": "ulog", ".bin": "dataflash", ".log": "dataflash"}

RESAMPLING = ("mean over each epoch of the integral of the sample stream (interval samples: "
              "piecewise-constant rate over each sample interval; point samples: linear "
              "interpolant), normalised by the covered part of the epoch; epochs less than half "
              "covered are NaN; aiding samples placed in the epoch containing their time")


@dataclass
class Instance:
    """One 3-axis IMU instance of the log as it enters the block.

    Attributes
    ----------
    kind : str
        ``"gyro"`` or ``"accel"``.
    name : str
        Topic or message of the stream in the log.
    index : int
        Instance number in the log.
    device_id : int or None
        The sensor's device id, if the format has one.
    rotation : ndarray, shape (3, 3)
        Sensor → body DCM R_k (its three axes are the rows of R_kᵀ).
    columns : list of int
        The block columns (0-based) of its x, y, z axes.
    calibration : dict or None
        What the reader applied (offsets/scales of the autopilot), or None.
    timing : TimingReport
        Timing of the raw stream.
    sample_kind : str
        ``"interval"`` (a sample integrates over its interval) or ``"point"``.
    note : str, default ""
        Free remark of the reader.
    """

    kind: str
    name: str
    index: int
    device_id: int | None
    rotation: np.ndarray
    columns: list[int]
    calibration: dict | None
    timing: TimingReport
    sample_kind: str
    note: str = ""


@dataclass
class RealLog:
    """A real log on the epoch grid (SI units, body frame FRD = instrument frame).

    Attributes
    ----------
    path : Path
        The log file.
    t : ndarray, shape (m + 1,)
        Epoch times, s: row 0 is the initial epoch T_0, row j ≥ 1 covers (t[j−1], t[j]].
    gyro : ndarray, shape (m + 1, Ng)
        Mean angular rate over each epoch, rad/s, per block column (row 0 NaN).
    accel : ndarray, shape (m + 1, Na)
        Mean specific force over each epoch, m/s² (row 0 NaN).
    h_gyro, h_accel : ndarray, shape (Ng, 3), (Na, 3)
        Sensing axes of the block columns in the body (= instrument) frame.
    aux : dict of str to ndarray
        Generic-log aiding columns (``shared/CONVENTIONS.md`` units), NaN between
        samples.
    extra : dict of str to ndarray
        Temperature columns ``temp_gyro_k`` / ``temp_accel_k``, °C.
    instances : list of Instance
        The IMU instances, in the order of the reader's streams (each one's ``columns``
        are its block columns).
    reference : dict of str to ndarray, pandas.DataFrame, or None
        The log's own solution as the reader gives it (columns t, roll, pitch, heading
        [deg], qw..qz, lat, lon [deg], alt [m ellipsoidal], vn, ve, vd [m/s]; NaN where
        the log has none).
    initial : dict of str to float
        lat/lon (deg), alt (m), vn/ve/vd (m/s), roll/pitch/heading (deg) at t[0]; empty
        until the navigation start fills it.
    meta : dict
        Provenance: format, sources, timing, resampling, initial-state method, notes.
    nav : dict
        ``[nav]`` options of the sidecar this log writes.
    """

    path: Path
    t: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    h_gyro: np.ndarray
    h_accel: np.ndarray
    aux: dict[str, np.ndarray]
    extra: dict[str, np.ndarray]
    instances: list[Instance]
    reference: Any
    initial: dict[str, float]
    meta: dict[str, Any] = field(default_factory=dict)
    nav: dict[str, Any] = field(default_factory=dict)

    @property
    def rate_hz(self) -> float:
        return 1.0 / float(np.median(np.diff(self.t)))

    @property
    def has_gnss(self) -> bool:
        return "gnss_lat" in self.aux and bool(np.isfinite(self.aux["gnss_lat"]).any()) \
            and not self.meta.get("stationary_aid")

    def sidecar_dict(self) -> dict[str, Any]:
        """The sidecar of this log (CONVENTIONS.md keys): matrix geometry, mounting
        identity, the initial state, ``[nav]`` options.

        Returns
        -------
        dict
            ``{"geometry": …, "initial": …, "nav": …}``; ``initial`` holds lat, lon (deg),
            alt (m), vn, ve, vd (m/s), roll, pitch, heading (deg) where known, and the
            alignment's 1σ (``sigma_roll`` … deg) when ``meta["initial_sigma_deg"]`` is set.
        """
        geo = {"gyro": "matrix", "accel": "matrix",
               "gyro_axes": [[float(x) for x in r] for r in self.h_gyro],
               "accel_axes": [[float(x) for x in r] for r in self.h_accel],
               "mounting": "identity"}
        ini = {k: float(v) for k, v in self.initial.items()
               if k in ("lat", "lon", "alt", "vn", "ve", "vd", "roll", "pitch", "heading")}
        sig = self.meta.get("initial_sigma_deg")
        if sig is not None:  # the alignment's own 1σ: the filter starts from it
            ini.update(sigma_roll=float(sig[0]), sigma_pitch=float(sig[1]), sigma_heading=float(sig[2]))
        return {"geometry": geo, "initial": ini, "nav": dict(self.nav)}

    def to_sensor_log(self, sidecar: str | Path | None = None, overrides: dict | None = None):
        """A :class:`redins.io.logio.SensorLog` of this log. A sidecar file (``sidecar``, or
        ``LOG.toml`` next to the log when it exists) and ``overrides`` (same form as
        :func:`redins.io.logio.read_log`) replace the derived values key by key.

        A non-empty ``[geometry]`` of the file replaces the derived one as a whole; an
        initial angle it gives drops the derived 1σ of that angle unless it gives its own.

        Parameters
        ----------
        sidecar : str or Path, optional
            Sidecar file; None: ``LOG.toml`` next to the log, used where it exists.
        overrides : dict, optional
            Section → key → value given on the command line (None values ignored).

        Returns
        -------
        redins.io.logio.SensorLog
            The same arrays with the validated sidecar and its axes and mounting.

        Raises
        ------
        redins.core.errors.ConfigError
            The merged sidecar does not validate, or its axes do not match the log's
            gyro / accelerometer columns.
        """
        raw = self.sidecar_dict()
        sc_path = Path(sidecar) if sidecar else self.path.with_suffix(".toml")
        if sc_path.exists():
            for section, values in load_toml(sc_path).items():
                if isinstance(values, dict):
                    if section == "geometry" and values:
                        raw["geometry"] = dict(values)  # a user geometry replaces the derived one
                    elif section == "initial":
                        # an angle the user gives replaces the derived one, and so its 1σ
                        for ang in ("roll", "pitch", "heading"):
                            if ang in values and f"sigma_{ang}" not in values:
                                raw.get("initial", {}).pop(f"sigma_{ang}", None)
                        raw.setdefault(section, {}).update(values)
                    else:
                        raw.setdefault(section, {}).update(values)
                else:
                    raw[section] = values
        for section, values in (overrides or {}).items():
            values = {k: v for k, v in (values or {}).items() if v is not None}
            if values:
                raw.setdefault(section, {}).update(values)
        src = str(sc_path if sc_path.exists() else f"{self.path} (derived sidecar)")
        sc = validate(Sidecar, raw, src)
        h_g, h_a, mount = geometry.from_sidecar(dict(sc.geometry), src)
        if h_g.shape[0] != self.gyro.shape[1] or h_a.shape[0] != self.accel.shape[1]:
            raise ConfigError(f"{src}: key 'geometry': {h_g.shape[0]} gyro / {h_a.shape[0]} accelerometer axes but "
                              f"the log has {self.gyro.shape[1]} / {self.accel.shape[1]}")
        return SensorLog(self.path, self.t, self.gyro, self.accel, dict(self.aux), h_g, h_a, mount, sc,
                         dict(self.extra))

    def columns(self) -> dict[str, np.ndarray]:
        """The generic-log columns (CONVENTIONS.md).

        Returns
        -------
        dict of str to ndarray (m + 1,)
            ``t``, ``gyro_1..Ng``, ``accel_1..Na``, then the temperature columns and the
            aiding columns (the arrays themselves, no copies).
        """
        cols: dict[str, np.ndarray] = {"t": self.t}
        for k in range(self.gyro.shape[1]):
            cols[f"gyro_{k + 1}"] = self.gyro[:, k]
        for k in range(self.accel.shape[1]):
            cols[f"accel_{k + 1}"] = self.accel[:, k]
        cols.update(self.extra)
        cols.update(self.aux)
        return cols

    def write_generic(self, path: str | Path) -> tuple[Path, Path]:
        """Write the generic log (``.csv``/``.parquet``) and its sidecar next to it.

        Parameters
        ----------
        path : str or Path
            The log file to write (``.csv`` or ``.parquet``).

        Returns
        -------
        (log, sidecar) : tuple of Path
            The files written.

        Raises
        ------
        redins.core.errors.ConfigError
            ``path`` has another suffix.
        """
        p = write_columns(path, self.columns())
        s = write_sidecar(p, self.sidecar_dict())
        return p, s

    def summary(self) -> str:
        """A human-readable account of the log: source, instances, epochs, timing of each
        stream, resampling, initial state and notes.

        Returns
        -------
        str
            Several lines, no trailing newline.
        """
        m = self.t.size - 1
        lines = [f"{self.path}: {self.meta.get('format')} log, IMU source '{self.meta.get('imu_source')}', "
                 f"{len(self.instances) // 2} instance(s) → {self.gyro.shape[1]} gyro + {self.accel.shape[1]} accel "
                 f"axes, {m} epochs at {self.rate_hz:.2f} Hz ({self.t[-1] - self.t[0]:.2f} s)"]
        for ins in self.instances:
            lines.append(f"  {ins.kind:5s} {ins.timing.line()}; {ins.note}")
        for name, rep in self.meta.get("aux_timing", {}).items():
            lines.append(f"  aid   {rep}")
        lines.append(f"  resampling: {RESAMPLING}")
        ini = self.initial
        if ini:
            lines.append(f"  initial: lat {ini['lat']:.6f}°, lon {ini['lon']:.6f}°, alt {ini['alt']:.1f} m, roll "
                         f"{ini['roll']:.2f}°, pitch {ini['pitch']:.2f}°, heading {ini['heading']:.2f}° "
                         f"({self.meta.get('initial_method', '')})")
        for n in self.meta.get("notes", []):
            lines.append(f"  note: {n}")
        return "\n".join(lines)


def build_log(path: Path, streams: list[dict], aux_streams: dict, reference, meta: dict, notes: list[str], *,
              rate_hz: float | None = None, t_start: float | None = None, t_end: float | None = None,
              min_coverage: float = 0.5, start: Callable[..., Any] | None = None, **start_opts) -> RealLog:
    """Assemble a :class:`RealLog` from reader streams.

    ``streams``: dicts with kind ("gyro"/"accel"), name, index, device_id, t (n,) s,
    v (n,3) in the sensor frame, sample_kind, dt_first, R (3,3) sensor → body,
    calibration, temp (n,) °C or None, note. ``aux_streams``: name → (t, values) with
    names "mag" (n,3 µT body), "baro_p", "baro_t", "gnss_lat", …, "airspeed".

    Grid: from the latest stream start to the earliest stream end (optionally cut to
    [t_start, t_end]) at ``rate_hz`` (default: the slowest IMU stream's median rate,
    rounded to 0.1 Hz).

    ``start``: the navigation start, called as ``start(log, **start_opts)`` on the assembled
    log before the reader's last touches (the initial state, ``[nav]`` options and the
    stationary pseudo-fixes: :func:`redins.nav.reallog.start_real_log`, whose keywords
    ``start_opts`` are). Without it the log has no initial state and ``start_opts`` are kept
    in ``meta["start_options"]``.

    Parameters
    ----------
    path : Path
        The log file read.
    streams : list of dict
        The IMU streams (keys above).
    aux_streams : dict of str to (ndarray, ndarray)
        Aid name → (times s, values); rows without a finite value are dropped, each
        sample goes to the epoch containing its time (the last one wins).
    reference : dict of str to ndarray, pandas.DataFrame, or None
        The log's own solution (:class:`RealLog`), stored as given.
    meta : dict
        Provenance of the reader (copied, then completed).
    notes : list of str
        Remarks of the reader (``meta["notes"]``).
    rate_hz : float, optional
        Epoch rate, Hz.
    t_start, t_end : float, optional
        Cut of the grid, s (log time).
    min_coverage : float, default 0.5
        Fraction of an epoch the samples must cover; less covered epochs are NaN.
    start : callable, optional
        The navigation start (above).
    **start_opts
        Keywords of ``start``.

    Returns
    -------
    RealLog
        The log on the epoch grid.

    Raises
    ------
    redins.core.errors.LogFormatError
        No IMU stream, a stream with fewer than 2 samples, or no gyro or no
        accelerometer stream.
    """
    meta = dict(meta)
    meta["path"] = str(path)
    cleaned = []
    for s in streams:
        arrays = [s["v"]] + ([s["temp"]] if s.get("temp") is not None else [])
        tt, *rest = clean_times(s["t"], *arrays)
        rep = timing_report(s["t"], s["name"])
        cleaned.append((s, tt, rest[0], rest[1] if len(rest) > 1 else None, rep))
    if not cleaned:
        raise LogFormatError(f"{path}: no IMU stream")
    for s, tt, v, _, rep in cleaned:
        if tt.size < 2:
            raise LogFormatError(f"{path}: IMU stream {s['name']} has {tt.size} sample(s); need at least 2")
    starts = [tt[0] - (s["dt_first"] or rep.dt_median_s) if s["sample_kind"] == "interval" else tt[0]
              for s, tt, _, _, rep in cleaned]
    ends = [tt[-1] for _, tt, _, _, _ in cleaned]
    lo, hi = max(starts), min(ends)
    if t_start is not None:
        lo = max(lo, float(t_start))
    if t_end is not None:
        hi = min(hi, float(t_end))
    if rate_hz is None:
        rate_hz = round(min(rep.rate_hz for *_, rep in cleaned), 1)
    edges = epoch_grid(lo, hi, rate_hz)
    cols = {"gyro": [], "accel": []}
    axes = {"gyro": [], "accel": []}
    temps = {"gyro": [], "accel": []}
    instances = []
    for s, tt, v, temp, rep in cleaned:
        mean, cov = mean_over_epochs(tt, v, edges, kind=s["sample_kind"], dt_first=s["dt_first"],
                                     min_coverage=min_coverage)
        kind = s["kind"]
        c0 = sum(a.shape[1] for a in cols[kind])
        cols[kind].append(np.vstack([np.full((1, 3), np.nan), mean]))
        axes[kind].append(np.asarray(s["R"], float).T)
        if temp is not None:
            tm, _ = mean_over_epochs(tt, temp, edges, kind="point" if s["sample_kind"] == "point" else "interval",
                                     dt_first=s["dt_first"], min_coverage=min_coverage)
            temps[kind].append((c0, np.concatenate(([np.nan], tm))))
        instances.append(Instance(kind, s["name"], int(s["index"]), s.get("device_id"), np.asarray(s["R"], float),
                                  [c0, c0 + 1, c0 + 2], s.get("calibration"), rep, s["sample_kind"],
                                  s.get("note", "")))
    if not cols["gyro"] or not cols["accel"]:
        raise LogFormatError(f"{path}: needs gyro and accelerometer streams")
    gyro = np.hstack(cols["gyro"])
    accel = np.hstack(cols["accel"])
    h_g = np.vstack(axes["gyro"])
    h_a = np.vstack(axes["accel"])
    extra = {}
    for kind in ("gyro", "accel"):
        for c0, tm in temps[kind]:
            for j in range(3):
                extra[f"temp_{kind}_{c0 + j + 1}"] = tm
    aux: dict[str, np.ndarray] = {}
    aux_timing = {}
    for name, (ta, va) in aux_streams.items():
        # rows without a sample (a CSV's NaN between fixes) are no samples: they must not
        # count in the stream's rate nor overwrite a sample of the same epoch
        va = np.asarray(va, float)
        has = np.isfinite(va) if va.ndim == 1 else np.isfinite(va).any(axis=1)
        ta, va = clean_times(np.asarray(ta, float)[has], va[has])
        if ta.size == 0:
            continue
        placed = place_samples(ta, va, edges, how="last")
        if name == "mag":
            for j, c in enumerate(("mag_x", "mag_y", "mag_z")):
                aux[c] = placed[:, j]
        else:
            aux[name] = placed
        if name in ("mag", "baro_p", "gnss_lat", "airspeed"):
            aux_timing[name] = timing_report(ta, name).line()
    meta["aux_timing"] = aux_timing
    meta["resampling"] = RESAMPLING
    meta["epoch_rate_hz"] = float(rate_hz)
    meta["coverage"] = "epochs less than half covered by data are NaN"
    meta["notes"] = notes
    log = RealLog(Path(path), edges, gyro, accel, h_g, h_a, aux, extra, instances, reference, {}, meta, {})
    if start is not None:
        start(log, **start_opts)
    elif start_opts:
        meta["start_options"] = dict(start_opts)
    return log
