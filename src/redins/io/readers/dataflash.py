"""ArduPilot DataFlash (``.bin``, pymavlink ``DFReader``) → :class:`redins.io.readers.RealLog`.

Units and frames (ArduPilot log definitions), converted here once:
==================  ==========================================  ================================
message.field       ArduPilot unit, frame                       generic log
==================  ==========================================  ================================
TimeUS (TimeMS)     µs (ms) since boot                          s since the first message
IMU/IMU2/IMU3       GyrX..Z rad/s, AccX..Z m/s²: calibrated      3 axes per instance, point
  (or IMU with I)   (INS_*OFFS/SCAL), board frame after          samples; axes = rows of R_kᵀ,
                    AHRS_ORIENTATION; T °C                       R_k = Euler(AHRS_TRIM_X/Y/Z)
MAG/MAG2/MAG3       MagX..Z milligauss, body, offsets applied   mag_x/y/z µT (×0.1), first one
BARO (BARO with I)  Press Pa, Temp °C                           baro_p Pa, baro_t °C
GPS (GPS with I)    Lat/Lng deg, Alt m MSL, Spd m/s, GCrs deg,  gnss_lat/lon deg, gnss_alt m
                    VZ m/s (down positive), Status ≥ 3 = 3D fix (MSL + undulation option),
                                                                vn = Spd·cos GCrs, ve = Spd·sin
ARSP                Airspeed m/s (equivalent airspeed)          airspeed m/s (EAS ≈ TAS noted)
ATT                 Roll, Pitch, Yaw deg (vehicle frame)        reference roll/pitch/heading
XKF1 (C=0) / NKF1   VN, VE, VD m/s                              reference vn/ve/vd
POS                 Lat, Lng deg, Alt m MSL                     reference lat/lon/alt
NKF2 / XKF2         AZbias (cm/s²: ×0.01 m/s²), z accel bias    meta autopilot_accel_bias
==================  ==========================================  ================================

ArduPilot's body frame is FRD and its earth frame NED, as ours. The IMU messages are in
the autopilot-board frame (AHRS_ORIENTATION already applied by ArduPilot); the vehicle
frame of ATT differs from it by the AHRS trim: v_vehicle = R_trim·v_board with R_trim the
ZYX Euler DCM of (AHRS_TRIM_X, AHRS_TRIM_Y, AHRS_TRIM_Z) (rad), so R_k = R_trim for every
instance and the block's body frame is the vehicle frame of the reference.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from redins.core.errors import LogFormatError
from redins.core.magfield import decimal_year
from redins.core.rotations import euler_to_dcm, euler_to_quat_array
from redins.io.readers.base import RealLog, build_log
from redins.core import lazy

DFReader = lazy.module("pymavlink.DFReader", extra="logs")
pd = lazy.module("pandas")

__all__ = ["read_dataflash"]

_WANT = {"IMU", "IMU2", "IMU3", "MAG", "MAG2", "MAG3", "BARO", "GPS", "ARSP", "ATT", "NKF1", "XKF1", "POS",
         "PARM", "NKF2", "NKF7", "XKF2", "ORGN", "MSG", "GPA"}


class _CappedStderr:
    """Stands in for stderr while pymavlink parses: its per-record complaints ("bad header
    …", tens of thousands on a damaged file) are counted, the first one kept for a single
    summary line."""

    def __init__(self):
        self.lines = 0
        self.first = ""

    def write(self, text: str) -> int:
        for line in text.splitlines():
            if line.strip():
                self.lines += 1
                self.first = self.first or line.strip()
        return len(text)

    def flush(self) -> None:
        pass


def _collect(path: Path):
    cap = _CappedStderr()
    # pymavlink complains with print() (stdout and stderr) and, in its compiled indexer,
    # straight to file descriptor 2: both are caught for the time of the parse
    with tempfile.TemporaryFile() as fd2:
        saved = None
        try:
            sys.stderr.flush()
            saved = os.dup(2)
            os.dup2(fd2.fileno(), 2)
        except OSError:  # no descriptor 2 to redirect (embedded use): Python level only
            saved = None
        try:
            with contextlib.redirect_stderr(cap), contextlib.redirect_stdout(cap):
                return _collect_records(path)
        finally:
            if saved is not None:
                os.dup2(saved, 2)
                os.close(saved)
            fd2.seek(0)
            cap.write(fd2.read().decode(errors="replace"))
            if cap.lines:
                sys.stderr.write(f"note: {path}: pymavlink reported {cap.lines} damaged record(s), skipped "
                                 f"(first: {cap.first})\n")


def _collect_records(path: Path):
    try:
        reader = DFReader.DFReader_binary
    except ImportError as exc:  # pragma: no cover
        raise LogFormatError(f"{path}: reading DataFlash needs pymavlink ({exc})") from None
    try:
        f = reader(str(path), zero_time_base=False)
    except Exception as exc:
        raise LogFormatError(f"{path}: cannot be read as an ArduPilot DataFlash log: {exc}") from None
    rows: dict[str, list[dict]] = {}
    params: dict[str, float] = {}
    t_first = None
    while True:
        try:
            m = f.recv_msg()
        except Exception as exc:  # a truncated last record
            rows.setdefault("_errors", []).append({"error": str(exc)})
            break
        if m is None:
            break
        typ = m.get_type()
        d = m.to_dict()
        tus = d.get("TimeUS")
        if tus is None and "TimeMS" in d:
            tus = int(d["TimeMS"]) * 1000
        if tus is not None and typ not in ("PARM", "FMT", "FMTU", "UNIT", "MULT"):
            t_first = tus if t_first is None else min(t_first, tus)
        if typ == "PARM":
            params[d["Name"]] = float(d["Value"])
            continue
        if typ not in _WANT:
            continue
        d["_tus"] = tus
        # newer logs: one message name with an instance field (I or C)
        key = typ
        if typ in ("IMU", "MAG", "BARO", "GPS", "GPA") and "I" in d:
            key = f"{typ}{'' if int(d['I']) == 0 else int(d['I']) + 1}"
        if typ in ("XKF1", "XKF2") and "C" in d and int(d["C"]) != 0:
            continue
        rows.setdefault(key, []).append(d)
    if t_first is None:
        raise LogFormatError(f"{path}: no time-stamped message (not a DataFlash log?)")
    return rows, params, t_first


def _arr(rows, key, fields, t0):
    r = rows.get(key, [])
    t = np.array([(d["_tus"] - t0) * 1e-6 for d in r], float)
    v = np.array([[float(d[f]) for f in fields] for d in r], float).reshape(len(r), len(fields))
    return t, v


def _gps_decimal_year(rows) -> float | None:
    """UTC date of the first 3D fix from GPS week/ms (GWk, GMS; GPS time = UTC + 18 s
    since 2017), as a decimal year for the magnetic model; None without them."""
    for d in rows.get("GPS", []):
        if int(d.get("Status", 0)) >= 3 and d.get("GWk") and d.get("GMS") is not None:
            when = (_dt.datetime(1980, 1, 6) + _dt.timedelta(weeks=int(d["GWk"]), milliseconds=int(d["GMS"]))
                    - _dt.timedelta(seconds=18))
            return float(decimal_year(when))
    return None


def read_dataflash(path, *, rate_hz: float | None = None, undulation_m: float = 0.0, **build_opts) -> RealLog:
    """Read an ArduPilot DataFlash log. ``undulation_m``: geoid height N (m) to turn the
    GPS's MSL altitude into the ellipsoidal one (ArduPilot ≤ 4.0 logs carry no
    undulation; 0 = MSL used as ellipsoidal, noted). Other options go to
    :func:`redins.io.readers.build_log`.

    Parameters
    ----------
    path : str or Path
        The ``.bin`` log.
    rate_hz : float, optional
        Epoch rate, Hz.
    undulation_m : float, optional
        Geoid height N, m.
    **build_opts
        Passed to :func:`redins.io.readers.build_log`.

    Returns
    -------
    RealLog
        The log in SI units on one epoch grid (gyro rad/s, accel m/s², body FRD axes),
        aiding columns and the autopilot's reference solution.
    """
    p = Path(path)
    if not p.exists():
        raise LogFormatError(f"{p}: file not found")
    rows, params, t0 = _collect(p)
    trim = (params.get("AHRS_TRIM_X", 0.0), params.get("AHRS_TRIM_Y", 0.0), params.get("AHRS_TRIM_Z", 0.0))
    R = np.asarray(euler_to_dcm(*trim))
    notes: list[str] = []
    streams = []
    imu_keys = [k for k in ("IMU", "IMU2", "IMU3", "IMU4") if len(rows.get(k, [])) >= 2]
    if not imu_keys:
        raise LogFormatError(f"{p}: no IMU messages")
    for i, key in enumerate(imu_keys):
        t, g = _arr(rows, key, ["GyrX", "GyrY", "GyrZ"], t0)
        _, a = _arr(rows, key, ["AccX", "AccY", "AccZ"], t0)
        temp = _arr(rows, key, ["T"], t0)[1][:, 0] if "T" in rows[key][0] else None
        note = "ArduPilot-calibrated, board frame, AHRS trim as mounting"
        for kind, v in (("gyro", g), ("accel", a)):
            streams.append(dict(kind=kind, name=key, index=i, device_id=None, t=t, v=v, sample_kind="point",
                                dt_first=None, R=R, calibration=None, temp=temp, note=note))
    aux: dict = {}
    info: dict = {}
    mk = next((k for k in ("MAG", "MAG2", "MAG3") if rows.get(k)), None)
    if mk:
        t, m = _arr(rows, mk, ["MagX", "MagY", "MagZ"], t0)
        aux["mag"] = (t, m * 0.1)
        info["mag"] = f"{mk} (milligauss ×0.1 → µT, body)"
    if rows.get("BARO"):
        t, b = _arr(rows, "BARO", ["Press", "Temp"], t0)
        aux["baro_p"] = (t, b[:, 0])
        aux["baro_t"] = (t, b[:, 1])
        info["baro"] = "BARO.Press (Pa)"
    if rows.get("GPS"):
        t, g = _arr(rows, "GPS", ["Status", "Lat", "Lng", "Alt", "Spd", "GCrs", "VZ"], t0)
        ok = g[:, 0] >= 3
        nan = np.full(t.size, np.nan)
        crs = np.radians(g[:, 5])
        aux["gnss_lat"] = (t, np.where(ok, g[:, 1], nan))
        aux["gnss_lon"] = (t, np.where(ok, g[:, 2], nan))
        aux["gnss_alt"] = (t, np.where(ok, g[:, 3] + undulation_m, nan))
        aux["gnss_vn"] = (t, np.where(ok, g[:, 4] * np.cos(crs), nan))
        aux["gnss_ve"] = (t, np.where(ok, g[:, 4] * np.sin(crs), nan))
        aux["gnss_vd"] = (t, np.where(ok, g[:, 6], nan))
        info["gnss"] = "GPS (Status ≥ 3; Alt MSL + undulation)"
        if rows.get("GPA") and all(f in rows["GPA"][0] for f in ("HAcc", "VAcc", "SAcc")):
            # the receiver's own 1σ (m, m, m/s) of the same fixes; 0 = not reported
            ta, acc = _arr(rows, "GPA", ["HAcc", "VAcc", "SAcc"], t0)
            for j, c in enumerate(("gnss_hacc", "gnss_vacc", "gnss_sacc")):
                aux[c] = (ta, np.where(acc[:, j] > 0, acc[:, j], np.nan))
            info["gnss"] += "; GPA.HAcc/VAcc/SAcc → gnss_hacc/vacc/sacc"
        if undulation_m == 0.0:
            notes.append("GNSS: the log gives MSL altitude only; gnss_alt = MSL (undulation 0 assumed, "
                         "option undulation_m)")
    if rows.get("ARSP"):
        t, v = _arr(rows, "ARSP", ["Airspeed"], t0)
        aux["airspeed"] = (t, v[:, 0])
        info["airspeed"] = "ARSP.Airspeed (equivalent airspeed, taken as true airspeed)"
    ref = _reference(rows, t0, undulation_m)
    year = _gps_decimal_year(rows)
    if year is not None:
        info["decimal_year"] = year
    meta = {"format": "dataflash", "t0_us": int(t0), "imu_source": "+".join(imu_keys),
            "aux_sources": info, "ahrs_orientation": params.get("AHRS_ORIENTATION"),
            "ahrs_trim_rad": list(trim), "firmware": next((d.get("Message") for d in rows.get("MSG", [])), "")}
    if year is not None:
        meta["decimal_year"] = year
    bias = {}
    for key, imu in (("NKF2", 0), ("NKF7", 1), ("XKF2", 0)):
        if rows.get(key) and "AZbias" in rows[key][0]:
            _, b = _arr(rows, key, ["AZbias"], t0)
            bias[imu_keys[imu] if imu < len(imu_keys) else f"imu{imu}"] = {
                "bias_body": [0.0, 0.0, float(np.mean(b[:, 0])) * 0.01], "source": f"{key}.AZbias ×0.01 m/s²",
                "components": "z only"}
    if bias:
        meta["autopilot_accel_bias"] = bias
    if "_errors" in rows:
        notes.append(f"the log ends in a truncated record ({rows['_errors'][0]['error']})")
    return build_log(p, streams, aux, ref, meta, notes, rate_hz=rate_hz, **build_opts)


def _reference(rows, t0, undulation_m):
    if not rows.get("ATT"):
        return None
    t, a = _arr(rows, "ATT", ["Roll", "Pitch", "Yaw"], t0)
    order = np.argsort(t, kind="stable")
    t, a = t[order], a[order]
    keep = np.concatenate(([True], np.diff(t) > 0))
    t, a = t[keep], a[keep]
    yaw = (a[:, 2] + 180.0) % 360.0 - 180.0  # (−180, 180]: scalar part of q ≥ 0 near level
    q = euler_to_quat_array(np.radians(a[:, 0]), np.radians(a[:, 1]), np.radians(yaw))
    ref = {"t": t, "roll": a[:, 0], "pitch": a[:, 1], "heading": np.mod(a[:, 2], 360.0),
           "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2], "qz": q[:, 3]}

    def interp(tt, v):
        out = np.full(t.size, np.nan)
        if tt.size >= 2:
            o = np.argsort(tt)
            out = np.interp(t, tt[o], v[o])
            out[(t < tt.min()) | (t > tt.max())] = np.nan
        return out

    vk = "XKF1" if rows.get("XKF1") else ("NKF1" if rows.get("NKF1") else None)
    for c in ("vn", "ve", "vd", "lat", "lon", "alt"):
        ref[c] = np.full(t.size, np.nan)
    if vk:
        tv, v = _arr(rows, vk, ["VN", "VE", "VD"], t0)
        ref["vn"], ref["ve"], ref["vd"] = (interp(tv, v[:, j]) for j in range(3))
    if rows.get("POS"):
        tp, pp = _arr(rows, "POS", ["Lat", "Lng", "Alt"], t0)
        ref["lat"] = interp(tp, pp[:, 0])
        ref["lon"] = interp(tp, pp[:, 1])
        ref["alt"] = interp(tp, pp[:, 2]) + undulation_m
    return pd.DataFrame(ref)
