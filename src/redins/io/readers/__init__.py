"""Real data in: autopilot logs and other layouts → the generic sensor log.

Readers (units and frames converted once, at this edge; see ``docs/real-data.md``):

* :func:`redins.io.readers.ulog.read_ulog` — PX4 ULog (``.ulg``, pyulog);
* :func:`redins.io.readers.dataflash.read_dataflash` — ArduPilot DataFlash (``.bin``, pymavlink);
* :func:`redins.io.readers.mapping.read_mapped` — CSV/Parquet of any layout described by a
  column-mapping TOML (names, units, frame).

Each returns a :class:`RealLog`: the IMU streams resampled onto one fixed epoch grid
(mean rate over each epoch, :mod:`redins.io.readers.resample`), every IMU instance as 3
single-axis sensors whose axes are the rows of R_kᵀ (R_k: the instance's sensor → body
rotation), so that K instances form one redundant block of 3·K axes ("matrix" geometry,
mounting identity: the instrument frame IS the body frame FRD); aiding samples placed at
their epochs; the log's own navigation solution as a reference table; an initial state.

:func:`load_any_log` is the entry point of ``redins nav`` for non-CSV/Parquet logs: it
returns a :class:`redins.io.logio.SensorLog` (geometry, initial state and ``[nav]`` options
in its sidecar) and the reference table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from redins.core.errors import ConfigError, LogFormatError
from redins.io.readers.resample import (
    TimingReport,
    clean_times,
    epoch_grid,
    mean_over_epochs,
    place_samples,
    timing_report,
)

__all__ = [
    "Instance",
    "RealLog",
    "build_log",
    "read_any",
    "load_any_log",
    "compare_with_reference",
    "error_stats",
    "READER_SUFFIXES",
    "RESAMPLING",
]

READER_SUFFIXES = {".ulg": "ulog", ".bin": "dataflash", ".log": "dataflash"}

RESAMPLING = ("mean over each epoch of the integral of the sample stream (interval samples: "
              "piecewise-constant rate over each sample interval; point samples: linear "
              "interpolant), normalised by the covered part of the epoch; epochs less than half "
              "covered are NaN; aiding samples placed in the epoch containing their time")


@dataclass
class Instance:
    """One 3-axis IMU instance of the log as it enters the block.

    kind "gyro"/"accel"; name: topic/message; index: instance number in the log;
    device_id (if the format has one); rotation: sensor → body DCM R_k (its three axes
    are the rows of R_kᵀ); columns: the block columns (0-based) of its x, y, z axes;
    calibration: what the reader applied (offsets/scales of the autopilot) or None;
    timing: the raw stream's :class:`TimingReport`; sample_kind "interval"/"point"."""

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

    t (m+1,) s: row 0 is the initial epoch T_0, row j ≥ 1 covers (t[j−1], t[j]];
    gyro (m+1, Ng) rad/s, accel (m+1, Na) m/s² (row 0 NaN); h_gyro (Ng,3), h_accel (Na,3);
    aux: generic-log aiding columns (NaN between samples); extra: temperature columns;
    reference: the log's own solution (columns t, roll, pitch, heading [deg], qw..qz, lat,
    lon [deg], alt [m ellipsoidal], vn, ve, vd [m/s]; NaN where the log has none) or None;
    initial: lat/lon (deg), alt, vn/ve/vd, roll/pitch/heading (deg) at t[0];
    meta: provenance (format, sources, timing, initial-state method, notes)."""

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
        identity, the initial state, ``[nav]`` options."""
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
        :func:`redins.io.logio.read_log`) replace the derived values key by key."""
        from redins.geometry import axes as geometry
        from redins.core.config import load_toml, validate
        from redins.io.logio import SensorLog, Sidecar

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
        """The generic-log columns (CONVENTIONS.md)."""
        cols: dict[str, np.ndarray] = {"t": self.t}
        for k in range(self.gyro.shape[1]):
            cols[f"gyro_{k + 1}"] = self.gyro[:, k]
        for k in range(self.accel.shape[1]):
            cols[f"accel_{k + 1}"] = self.accel[:, k]
        cols.update(self.extra)
        cols.update(self.aux)
        return cols

    def write_generic(self, path: str | Path) -> tuple[Path, Path]:
        """Write the generic log (``.csv``/``.parquet``) and its sidecar next to it."""
        from redins.io.logio import write_columns, write_sidecar

        p = write_columns(path, self.columns())
        s = write_sidecar(p, self.sidecar_dict())
        return p, s

    def summary(self) -> str:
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
        lines.append(f"  initial: lat {ini['lat']:.6f}°, lon {ini['lon']:.6f}°, alt {ini['alt']:.1f} m, roll "
                     f"{ini['roll']:.2f}°, pitch {ini['pitch']:.2f}°, heading {ini['heading']:.2f}° "
                     f"({self.meta.get('initial_method', '')})")
        for n in self.meta.get("notes", []):
            lines.append(f"  note: {n}")
        return "\n".join(lines)


# --------------------------------------------------------------------------------------
# assembling a block from sample streams
# --------------------------------------------------------------------------------------

def _fused_body(gyro, accel, h_g, h_a):
    from redins.nav.fusion import ls_fuse

    w, _ = ls_fuse(np.ascontiguousarray(gyro), np.ascontiguousarray(h_g))
    f, _ = ls_fuse(np.ascontiguousarray(accel), np.ascontiguousarray(h_a))
    return w, f


def still_window(w_body, f_body, dt, *, max_rate=0.02, max_dg=0.5, g=9.81, max_s=10.0, min_s=0.2,
                 smooth_s=0.25) -> int:
    """Number of epochs from the start (rows 1..n) during which the block is at rest:
    the fused rate and specific force, averaged over ``smooth_s`` (a boxcar, so that
    sensor noise and vibration do not break the window), have ‖ω‖ < ``max_rate`` rad/s and
    |‖f‖ − g| < ``max_dg`` m/s²; at most ``max_s`` s; 0 when shorter than ``min_s``."""
    nmax = max(1, int(round(max_s / dt)))
    w = np.asarray(w_body[1:nmax + 1], float)
    f = np.asarray(f_body[1:nmax + 1], float)
    k = max(1, int(round(smooth_s / dt)))

    def box(x):
        ok = np.isfinite(x).all(axis=1)
        x0 = np.where(ok[:, None], x, 0.0)
        c = np.cumsum(np.vstack([np.zeros((1, 3)), x0]), axis=0)
        n = np.cumsum(np.concatenate(([0], ok.astype(int))))
        lo = np.maximum(np.arange(x.shape[0]) + 1 - k, 0)
        hi = np.arange(x.shape[0]) + 1
        cnt = n[hi] - n[lo]
        with np.errstate(invalid="ignore", divide="ignore"):
            return (c[hi] - c[lo]) / cnt[:, None]

    ws, fs = box(w), box(f)
    wn = np.linalg.norm(ws, axis=1)
    fn = np.abs(np.linalg.norm(fs, axis=1) - g)
    still = ((wn < max_rate) & (fn < max_dg)) | np.isnan(wn)  # an epoch without data does not break it
    n = int(np.argmin(still)) if not still.all() else still.size
    return n if n * dt >= min_s else 0


def _initial_state(t, gyro, accel, h_g, h_a, aux, ref, meta, *, initial_attitude, lat, lon, alt, still_rate,
                   notes):
    """Initial position (first GNSS fix, else the reference, else the options / 0) and
    attitude (static levelling + magnetic heading over the initial rest, or the
    reference's first sample)."""
    from redins.core import earth
    from redins.nav.align import static_alignment

    ini: dict[str, float] = {"vn": 0.0, "ve": 0.0, "vd": 0.0}
    pos_src = None
    if "gnss_lat" in aux and np.isfinite(aux["gnss_lat"]).any():
        k = int(np.flatnonzero(np.isfinite(aux["gnss_lat"]))[0])
        ini.update(lat=float(aux["gnss_lat"][k]), lon=float(aux["gnss_lon"][k]), alt=float(aux["gnss_alt"][k]))
        pos_src = f"first GNSS fix (t = {t[k]:.2f} s)"
        for c, v in (("gnss_vn", "vn"), ("gnss_ve", "ve"), ("gnss_vd", "vd")):
            if c in aux and np.isfinite(aux[c][k]):
                ini[v] = float(aux[c][k])
    elif ref is not None and np.isfinite(np.asarray(ref["lat"], float)).any():
        r = ref[np.isfinite(np.asarray(ref["lat"], float))].iloc[0]
        ini.update(lat=float(r["lat"]), lon=float(r["lon"]), alt=float(r["alt"]) if np.isfinite(r["alt"]) else 0.0)
        pos_src = "reference solution's first position"
    if lat is not None:
        ini["lat"] = float(lat)
        pos_src = "given"
    if lon is not None:
        ini["lon"] = float(lon)
    if alt is not None:
        ini["alt"] = float(alt)
    if pos_src is None:
        ini.setdefault("lat", 0.0)
        ini.setdefault("lon", 0.0)
        ini.setdefault("alt", 0.0)
        pos_src = "unknown (no GNSS, no reference position): lat = lon = 0, alt = 0 assumed; give --lat/--lon"
        notes.append("position unknown: lat = lon = 0 assumed (normal gravity, Earth rate and the WMM "
                     "declination are evaluated there)")
    ini.setdefault("alt", 0.0)
    meta["initial_position"] = pos_src

    dt = float(np.median(np.diff(t)))
    w_b, f_b = _fused_body(gyro, accel, h_g, h_a)
    g = earth.gravity(math.radians(ini["lat"]), ini["alt"])
    from redins.nav.align import rest_epochs

    speed = None
    if "gnss_vn" in aux and "gnss_ve" in aux:
        speed = np.hypot(aux["gnss_vn"][1:], aux["gnss_ve"][1:])
    rest = rest_epochs(w_b[1:], f_b[1:], dt, gnss_speed=speed, g=g, max_rate=max(still_rate, 0.1))
    n = rest.n
    meta["rest"] = (f"{n * dt:.2f} s at rest from the start (until {rest.reason}); noise floor per epoch "
                    f"{np.array2string(rest.noise_w, precision=5)} rad/s, "
                    f"{np.array2string(rest.noise_f, precision=4)} m/s²")
    mag = None
    if all(c in aux for c in ("mag_x", "mag_y", "mag_z")):
        mag = np.column_stack([aux[c] for c in ("mag_x", "mag_y", "mag_z")])
    ref_att = None
    if ref is not None and len(ref):
        tr = np.asarray(ref["t"], float)
        k = int(np.clip(np.searchsorted(tr, t[0]), 0, tr.size - 1))
        ref_att = (float(ref["roll"].iloc[k]), float(ref["pitch"].iloc[k]), float(ref["heading"].iloc[k]), tr[k])
    method = initial_attitude
    if method == "level" and n == 0:
        if ref_att is not None:
            method = "reference"
            notes.append("the log does not start at rest: initial attitude from the reference's first sample")
        else:
            n = max(1, int(round(1.0 / dt)))
            notes.append("the log does not start at rest: levelling over the first second anyway")
    if method == "reference":
        if ref_att is None:
            raise LogFormatError(f"{meta.get('path')}: initial attitude 'reference' but the log has no reference")
        ini.update(roll=ref_att[0], pitch=ref_att[1], heading=ref_att[2])
        meta["initial_method"] = f"attitude = the reference's sample at t = {ref_att[3]:.3f} s"
        meta["still_epochs"] = int(n)
        return ini
    rows = slice(1, n + 1)
    decl = 0.0
    if mag is not None and np.isfinite(mag[rows]).all(axis=1).any():
        from redins.core.magfield import declination_inclination

        year = meta.get("decimal_year", 2026.0)
        try:
            decl = float(declination_inclination(ini["lat"], ini["lon"], ini["alt"], year,
                                                 allow_outside_lifespan=True)[0])
        except TypeError:
            decl = float(declination_inclination(ini["lat"], ini["lon"], ini["alt"], year)[0])
        al = static_alignment(f_b[rows], mag[rows], dt=dt, declination=decl)
        hsrc = f"magnetic heading + WMM declination {math.degrees(decl):.2f}°"
    else:
        h0 = math.radians(ref_att[2]) if ref_att is not None else 0.0
        # no magnetometer and no reference: nothing observes the heading — a large σ
        al = static_alignment(f_b[rows], None, dt=dt, heading=h0,
                              heading_sigma=math.radians(10.0 if ref_att is not None else 90.0))
        hsrc = ("heading from the reference's first sample" if ref_att is not None
                else "heading unobservable (no magnetometer, no reference): 0° with σ 90°")
    ini.update(roll=math.degrees(al.roll), pitch=math.degrees(al.pitch), heading=math.degrees(al.heading) % 360.0)
    meta["initial_method"] = (f"static levelling over the first {n * dt:.2f} s at rest ({n} epochs), {hsrc}")
    meta["initial_sigma_deg"] = [float(math.degrees(s)) for s in al.sigma]
    meta["still_epochs"] = int(n)
    return ini


def build_log(path: Path, streams: list[dict], aux_streams: dict, reference, meta: dict, notes: list[str], *,
              rate_hz: float | None = None, initial_attitude: str = "level", lat: float | None = None,
              lon: float | None = None, alt: float | None = None, still_rate: float = 0.02,
              stationary_aid: bool | str = False, stationary_rate_hz: float = 5.0,
              t_start: float | None = None, t_end: float | None = None, preset: str | None = None,
              min_coverage: float = 0.5) -> RealLog:
    """Assemble a :class:`RealLog` from reader streams.

    ``streams``: dicts with kind ("gyro"/"accel"), name, index, device_id, t (n,) s,
    v (n,3) in the sensor frame, sample_kind, dt_first, R (3,3) sensor → body,
    calibration, temp (n,) °C or None, note. ``aux_streams``: name → (t, values) with
    names "mag" (n,3 µT body), "baro_p", "baro_t", "gnss_lat", …, "airspeed".

    Grid: from the latest stream start to the earliest stream end (optionally cut to
    [t_start, t_end]) at ``rate_hz`` (default: the slowest IMU stream's median rate,
    rounded to 0.1 Hz). With no GNSS in the log the chain runs as an attitude and heading
    reference: ``[nav] aids`` = the aids present plus ``level`` (accelerometer levelling),
    position dead-reckoned. ``stationary_aid`` (True, or "auto": only when there is no
    GNSS) instead takes the vehicle as staying at its initial position — pseudo-position
    fixes at ``stationary_rate_hz`` in the gnss_* columns (PX4's and ArduPilot's EKFs do
    the same without aiding: "fake position"), for logs known to be static; it is
    reported in ``meta``. ``preset``: the sensor preset the chain's filter is tuned with
    (``[nav] preset``)."""
    if initial_attitude not in ("level", "reference"):
        raise ConfigError(f"initial attitude must be 'level' or 'reference', not '{initial_attitude}'")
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
    m = edges.size - 1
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
    ini = _initial_state(edges, gyro, accel, h_g, h_a, aux, reference, meta, initial_attitude=initial_attitude,
                         lat=lat, lon=lon, alt=alt, still_rate=still_rate, notes=notes)
    has_gnss = "gnss_lat" in aux and bool(np.isfinite(aux["gnss_lat"]).any())
    use_fake = (stationary_aid == "auto" and not has_gnss) or stationary_aid is True
    if use_fake:
        step = max(1, int(round(rate_hz / stationary_rate_hz)))
        k = np.arange(step, m + 1, step)
        for c, v in (("gnss_lat", ini["lat"]), ("gnss_lon", ini["lon"]), ("gnss_alt", ini["alt"])):
            col = np.full(m + 1, np.nan)
            col[k] = v
            aux[c] = col
        for c in ("gnss_vn", "gnss_ve", "gnss_vd"):
            aux.pop(c, None)
        meta["stationary_aid"] = (f"no GNSS in the log: pseudo-position fixes at the initial position every "
                                  f"{step / rate_hz:.2f} s in the gnss_* columns (vehicle assumed to stay in place, "
                                  f"as PX4/ArduPilot 'fake position' fusion)")
        notes.append(meta["stationary_aid"])
    from redins.io.logio import DEFAULT_PRESET

    nav = {"preset": preset or DEFAULT_PRESET}
    if "decimal_year" in meta:  # the log's UTC date: the magnetic model's epoch
        nav["decimal_year"] = float(meta["decimal_year"])
    if not has_gnss and not use_fake:
        from redins.nav.chain import AID_COLUMNS

        present = [a for a, c in AID_COLUMNS.items() if c in aux and a != "gnss"]
        nav["aids"] = present + ["level"]
        meta["ahrs"] = ("no GNSS in the log: attitude and heading reference — accelerometer levelling"
                        + ", magnetic heading" * ("mag" in present) + ", baro altitude" * ("baro" in present)
                        + "; position dead-reckoned")
        notes.append(meta["ahrs"])
    meta["notes"] = notes
    return RealLog(Path(path), edges, gyro, accel, h_g, h_a, aux, extra, instances, reference, ini, meta, nav)


# --------------------------------------------------------------------------------------
# entry points
# --------------------------------------------------------------------------------------

def read_any(path: str | Path, **opts) -> RealLog:
    """Read a ULog, a DataFlash log or a mapped CSV/Parquet (``mapping=`` TOML, or
    ``LOG.mapping.toml`` next to the log) into a :class:`RealLog`."""
    p = Path(path)
    if not p.exists():
        raise LogFormatError(f"{p}: file not found")
    suffix = p.suffix.lower()
    if suffix == ".ulg":
        from redins.io.readers.ulog import read_ulog

        return read_ulog(p, **opts)
    if suffix in (".bin", ".log"):
        from redins.io.readers.dataflash import read_dataflash

        return read_dataflash(p, **opts)
    mapping = opts.pop("mapping", None)
    if mapping is None and p.with_suffix(".mapping.toml").exists():
        mapping = p.with_suffix(".mapping.toml")
    if mapping is not None:
        from redins.io.readers.mapping import read_mapped

        return read_mapped(p, mapping, **opts)
    raise LogFormatError(f"{p}: unknown log format '{suffix}' (.ulg, .bin, or a CSV/Parquet with a mapping TOML)")


def load_any_log(path: str | Path, sidecar: str | Path | None = None, overrides: dict | None = None, **opts):
    """(SensorLog, reference table or None) of any supported log.

    The SensorLog carries the derived sidecar (matrix geometry of the instances, mounting
    identity, initial state, ``[nav] preset``), overridden by ``sidecar``/``overrides``
    exactly as :func:`redins.io.logio.read_log` does. A generic CSV/Parquet log without a
    mapping TOML is read by :func:`redins.io.logio.read_log` (reference None)."""
    p = Path(path)
    if p.suffix.lower() in (".csv", ".parquet") and opts.get("mapping") is None \
            and not p.with_suffix(".mapping.toml").exists():
        from redins.io.logio import read_log

        return read_log(p, sidecar, overrides), None
    # a position given by the user (sidecar file or overrides) must reach the reader: the
    # derived initial attitude (WMM declination), gravity and the stationary pseudo-fixes
    # depend on it
    user: dict = {}
    sc_path = Path(sidecar) if sidecar else p.with_suffix(".toml")
    if sc_path.exists():
        from redins.core.config import load_toml

        user.update(load_toml(sc_path).get("initial", {}) or {})
    user.update({k: v for k, v in ((overrides or {}).get("initial") or {}).items() if v is not None})
    for k in ("lat", "lon", "alt"):
        if k in user and k not in opts:
            opts[k] = float(user[k])
    real = read_any(p, **opts)
    sl = real.to_sensor_log(sidecar, overrides)
    sl.position_source = real.meta.get("initial_position")  # said out loud by `redins nav`
    return sl, real.reference


# --------------------------------------------------------------------------------------
# comparison against the log's own solution
# --------------------------------------------------------------------------------------

def _interp_reference(ref, t):
    """The reference table at the times t: linear in each column, quaternions by
    normalised linear interpolation (sign-aligned), NaN outside the reference's span."""
    from redins.core.rotations import quat_to_euler_array

    tr = np.asarray(ref["t"], float)
    out = {"t": np.asarray(t, float)}
    inside = (t >= tr[0]) & (t <= tr[-1])
    for c in ("lat", "lon", "alt", "vn", "ve", "vd"):
        v = np.asarray(ref[c], float) if c in ref else np.full(tr.size, np.nan)
        ok = np.isfinite(v)
        col = np.full(t.size, np.nan)
        if ok.sum() >= 2:
            col = np.interp(t, tr[ok], v[ok])
            col[(t < tr[ok][0]) | (t > tr[ok][-1])] = np.nan
        out[c] = col
    q = np.column_stack([np.asarray(ref[c], float) for c in ("qw", "qx", "qy", "qz")])
    s = np.sign(np.einsum("ij,ij->i", q[1:], q[:-1]))
    s = np.concatenate(([1.0], np.cumprod(np.where(s == 0, 1.0, s))))
    q = q * s[:, None]
    k = np.clip(np.searchsorted(tr, t) - 1, 0, tr.size - 2)
    w = np.clip((t - tr[k]) / np.maximum(tr[k + 1] - tr[k], 1e-12), 0.0, 1.0)
    qi = (1.0 - w)[:, None] * q[k] + w[:, None] * q[k + 1]
    qi /= np.linalg.norm(qi, axis=1)[:, None]
    qi[~inside] = np.nan
    e = quat_to_euler_array(np.ascontiguousarray(np.nan_to_num(qi, nan=1.0)))
    out["roll"] = np.where(inside, np.degrees(e[:, 0]), np.nan)
    out["pitch"] = np.where(inside, np.degrees(e[:, 1]), np.nan)
    out["heading"] = np.where(inside, np.mod(np.degrees(e[:, 2]), 360.0), np.nan)
    for j, c in enumerate(("qw", "qx", "qy", "qz")):
        out[c] = qi[:, j]
    return out


def compare_with_reference(nav, ref, t_from: float | None = None) -> dict[str, np.ndarray]:
    """Errors of a navigation table (``redins nav`` output columns) against the log's
    reference at the navigation epochs (estimate − reference: roll, pitch, heading deg,
    heading wrapped to ±180°; north, east, down m; vn, ve, vd m/s; attitude deg = total
    angle). ``t_from``: ignore epochs before this time (s)."""
    from redins.evaluation.errors import nav_errors

    t = np.asarray(nav["t"], float)
    keep = np.ones(t.size, bool) if t_from is None else t >= t_from
    est = {c: np.asarray(nav[c], float)[keep] for c in ("t", "lat", "lon", "alt", "vn", "ve", "vd", "roll", "pitch",
                                                         "heading", "qw", "qx", "qy", "qz")}
    truth = _interp_reference(ref, est["t"])
    ok = np.isfinite(truth["qw"])
    est = {k: v[ok] for k, v in est.items()}
    truth = {k: v[ok] for k, v in truth.items()}
    with np.errstate(invalid="ignore"):
        return nav_errors(est, truth)


def error_stats(err: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """RMS, 95th percentile of |e|, mean and max |e| of each error column with data."""
    out = {}
    for k in ("roll", "pitch", "heading", "attitude", "north", "east", "down", "horizontal", "vn", "ve", "vd"):
        v = np.asarray(err.get(k, []), float)
        v = v[np.isfinite(v)]
        if v.size == 0:
            continue
        out[k] = {"rms": float(np.sqrt(np.mean(v**2))), "p95": float(np.percentile(np.abs(v), 95)),
                  "mean": float(np.mean(v)), "max": float(np.max(np.abs(v))), "n": int(v.size)}
    return out
