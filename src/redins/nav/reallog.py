"""A real log (ULog, DataFlash, mapped CSV/Parquet) made ready to navigate: the initial
state from the data (rest detection, static levelling, magnetic heading), the ``[nav]``
options (the aids present, attitude-and-heading mode without GNSS, stationary
pseudo-fixes), and the entry points of ``redins nav`` / ``redins convert`` for such logs.

The readers themselves (:mod:`redins.io.readers`) are pure I/O: they put the sample
streams onto one epoch grid; this module is the navigation stage they hand over to.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from redins.core import earth
from redins.core.config import load_toml
from redins.core.errors import ConfigError, LogFormatError
from redins.core.magfield import declination_inclination
from redins.io.logio import DEFAULT_PRESET, read_log
from redins.io.readers import RealLog, read_raw
from redins.nav.align import rest_epochs, static_alignment
from redins.nav.chain import AID_COLUMNS
from redins.nav.fusion import ls_fuse

__all__ = ["fused_body", "still_window", "initial_state", "start_real_log", "read_any", "load_any_log"]


def fused_body(gyro, accel, h_g, h_a):
    """LS-fused rate (rad/s) and specific force (m/s²) of the block, body axes (the
    instrument frame of a real log), per epoch row."""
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


def initial_state(t, gyro, accel, h_g, h_a, aux, ref, meta, *, initial_attitude, lat, lon, alt, still_rate,
                   notes):
    """Initial position (first GNSS fix, else the reference, else the options / 0) and
    attitude (static levelling + magnetic heading over the initial rest, or the
    reference's first sample)."""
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
    w_b, f_b = fused_body(gyro, accel, h_g, h_a)
    g = earth.gravity(math.radians(ini["lat"]), ini["alt"])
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


def start_real_log(log: RealLog, *, initial_attitude: str = "level", lat: float | None = None,
                   lon: float | None = None, alt: float | None = None, still_rate: float = 0.02,
                   stationary_aid: bool | str = False, stationary_rate_hz: float = 5.0,
                   preset: str | None = None) -> RealLog:
    """Make a real log ready to navigate (in place): its initial state (:func:`initial_state`),
    its ``[nav]`` options and, when asked for, stationary pseudo-fixes.

    With no GNSS in the log the chain runs as an attitude and heading reference: ``[nav]
    aids`` = the aids present plus ``level`` (accelerometer levelling), position
    dead-reckoned. ``stationary_aid`` (True, or "auto": only when there is no GNSS) instead
    takes the vehicle as staying at its initial position — pseudo-position fixes at
    ``stationary_rate_hz`` in the gnss_* columns (PX4's and ArduPilot's EKFs do the same
    without aiding: "fake position"), for logs known to be static; it is reported in
    ``meta``. ``preset``: the sensor preset the chain's filter is tuned with (``[nav]
    preset``). Called by :func:`redins.io.readers.build_log` as its ``start``."""
    if initial_attitude not in ("level", "reference"):
        raise ConfigError(f"initial attitude must be 'level' or 'reference', not '{initial_attitude}'")
    meta, aux, notes = log.meta, log.aux, log.meta["notes"]
    m = log.t.size - 1
    rate_hz = meta["epoch_rate_hz"]
    ini = initial_state(log.t, log.gyro, log.accel, log.h_gyro, log.h_accel, aux, log.reference, meta,
                        initial_attitude=initial_attitude, lat=lat, lon=lon, alt=alt, still_rate=still_rate,
                        notes=notes)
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
    nav = {"preset": preset or DEFAULT_PRESET}
    if "decimal_year" in meta:  # the log's UTC date: the magnetic model's epoch
        nav["decimal_year"] = float(meta["decimal_year"])
    if not has_gnss and not use_fake:
        present = [a for a, c in AID_COLUMNS.items() if c in aux and a != "gnss"]
        nav["aids"] = present + ["level"]
        meta["ahrs"] = ("no GNSS in the log: attitude and heading reference — accelerometer levelling"
                        + ", magnetic heading" * ("mag" in present) + ", baro altitude" * ("baro" in present)
                        + "; position dead-reckoned")
        notes.append(meta["ahrs"])
    log.initial = ini
    log.nav = nav
    return log


def read_any(path: str | Path, **opts) -> RealLog:
    """Read a ULog, a DataFlash log or a mapped CSV/Parquet (``mapping=`` TOML, or
    ``LOG.mapping.toml`` next to the log) into a :class:`RealLog` ready to navigate
    (:func:`start_real_log`; its keywords are among ``opts``)."""
    return read_raw(path, start=start_real_log, **opts)


def load_any_log(path: str | Path, sidecar: str | Path | None = None, overrides: dict | None = None, **opts):
    """(SensorLog, reference table or None) of any supported log.

    The SensorLog carries the derived sidecar (matrix geometry of the instances, mounting
    identity, initial state, ``[nav] preset``), overridden by ``sidecar``/``overrides``
    exactly as :func:`redins.io.logio.read_log` does. A generic CSV/Parquet log without a
    mapping TOML is read by :func:`redins.io.logio.read_log` (reference None)."""
    p = Path(path)
    if p.suffix.lower() in (".csv", ".parquet") and opts.get("mapping") is None \
            and not p.with_suffix(".mapping.toml").exists():
        return read_log(p, sidecar, overrides), None
    # a position given by the user (sidecar file or overrides) must reach the reader: the
    # derived initial attitude (WMM declination), gravity and the stationary pseudo-fixes
    # depend on it
    user: dict = {}
    sc_path = Path(sidecar) if sidecar else p.with_suffix(".toml")
    if sc_path.exists():
        user.update(load_toml(sc_path).get("initial", {}) or {})
    user.update({k: v for k, v in ((overrides or {}).get("initial") or {}).items() if v is not None})
    for k in ("lat", "lon", "alt"):
        if k in user and k not in opts:
            opts[k] = float(user[k])
    real = read_any(p, **opts)
    sl = real.to_sensor_log(sidecar, overrides)
    sl.position_source = real.meta.get("initial_position")  # said out loud by `redins nav`
    return sl, real.reference
