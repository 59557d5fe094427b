"""PX4 ULog (``.ulg``, read with pyulog) → :class:`redins.io.readers.RealLog`.

Units and frames, converted here once (PX4 uORB definitions):
=============================  ===========================  ==============================
topic / field                  PX4 unit, frame               generic log
=============================  ===========================  ==============================
timestamp, timestamp_sample    µs since boot                 s since the log start (×1e-6)
sensor_combined.gyro_rad       rad/s, body FRD, calibrated;  gyro_1..3 (rad/s), interval
                               mean over gyro_integral_dt    samples (mean rate)
sensor_combined.accelerometer  m/s², body FRD, calibrated    accel_1..3 (m/s²)
sensor_gyro / sensor_accel     rad/s, m/s², SENSOR frame     3 axes per instance, rows of
  (multi-instance)             (driver rotation applied),    R_kᵀ (R_k sensor→body); PX4's
                               uncalibrated, point samples   CAL_* offsets/scales applied
vehicle_imu (multi-instance)   delta angle rad, delta        rate = Δθ/Δt, body, calibrated
                               velocity m/s over Δt µs
vehicle_magnetometer,          gauss, body FRD               mag_x/y/z µT (×100)
sensor_combined.magnetometer_ga
sensor_mag (fallback)          gauss, sensor frame           rotated to body, µT
vehicle_air_data.baro_pressure Pa                            baro_p Pa; baro_t °C
sensor_baro.pressure           hPa (older PX4), Pa (newer)   baro_p Pa (hPa if median < 2000)
sensor_combined.baro_alt_meter m (PX4's ISA, QNH 1013.25)    baro_p = ISA pressure of it
vehicle_gps_position /         lat, lon 1e-7 deg (or deg),   gnss_lat/lon deg, gnss_alt m
  sensor_gps                   alt_ellipsoid mm (alt: MSL)   ellipsoidal; gnss_vn/ve/vd m/s
airspeed / airspeed_validated  true_airspeed_m_s             airspeed m/s
vehicle_attitude.q             [w,x,y,z], body FRD → NED     reference roll/pitch/heading, q
vehicle_local_position         NED m, m/s from ref_lat/lon   reference vn/ve/vd (and lat/lon
vehicle_global_position        deg, deg, m AMSL              when valid); alt ellipsoidal
=============================  ===========================  ==============================

PX4's body frame is FRD and its earth frame NED: the same as ours, no sign changes. The
reference quaternion is PX4's q (body→earth, scalar first) = our q_b→n.

Mounting of the raw instances (PX4 ≥ 1.11 ``sensor_calibration``): body = R_k·((raw −
offset)∘scale) with R_k = Euler(SENS_BOARD_X/Y/Z_OFF)·Rot(SENS_BOARD_ROT) for internal
sensors, Euler(SENS_BOARD_X/Y/Z_OFF)·Rot(CAL_<S>n_ROT) for external ones (CAL_<S>n_ROT ≥
0), Rot(e) = the ZYX Euler DCM of PX4's ``rot_lookup`` table (roll, pitch, yaw in deg),
n the calibration slot whose CAL_<S>n_ID equals the instance's device_id.
"""

from __future__ import annotations

import datetime as _dt
import math
from pathlib import Path

import numpy as np

from redins.core import earth
from redins.core.baro import pressure_from_altitude
from redins.core.errors import LogFormatError
from redins.core.magfield import decimal_year
from redins.core.rotations import euler_to_dcm, quat_to_euler_array
from redins.io.readers.base import RealLog, build_log
from redins.io.readers.resample import clean_times, timing_report
from redins.core import lazy

pd = lazy.module("pandas")
pyulog = lazy.module("pyulog", extra="logs")

__all__ = ["read_ulog", "px4_rotation", "PX4_ROTATIONS"]

#: PX4 ``rot_lookup`` (src/lib/conversion/rotation.h): enum → (roll, pitch, yaw) in degrees
PX4_ROTATIONS = {
    0: (0, 0, 0), 1: (0, 0, 45), 2: (0, 0, 90), 3: (0, 0, 135), 4: (0, 0, 180), 5: (0, 0, 225),
    6: (0, 0, 270), 7: (0, 0, 315), 8: (180, 0, 0), 9: (180, 0, 45), 10: (180, 0, 90), 11: (180, 0, 135),
    12: (0, 180, 0), 13: (180, 0, 225), 14: (180, 0, 270), 15: (180, 0, 315), 16: (90, 0, 0),
    17: (90, 0, 45), 18: (90, 0, 90), 19: (90, 0, 135), 20: (270, 0, 0), 21: (270, 0, 45),
    22: (270, 0, 90), 23: (270, 0, 135), 24: (0, 90, 0), 25: (0, 270, 0), 26: (0, 180, 90),
    27: (0, 180, 270), 28: (90, 90, 0), 29: (180, 90, 0), 30: (270, 90, 0), 31: (90, 180, 0),
    32: (270, 180, 0), 33: (90, 270, 0), 34: (180, 270, 0), 35: (270, 270, 0), 36: (90, 180, 90),
    37: (90, 0, 270), 38: (90, 68, 293), 39: (0, 315, 0), 40: (90, 315, 0), 41: (270, 0, 180),
    42: (270, 0, 270), 43: (0, 90, 180), 44: (0, 9, 180), 45: (0, 45, 0), 46: (270, 0, 225),
    47: (270, 0, 315),
}

_INVALID_REL = 2147483647  # PX4 *_timestamp_relative: "no sample"

_TOPICS = [
    "sensor_combined", "sensor_gyro", "sensor_accel", "vehicle_imu", "sensor_mag", "vehicle_magnetometer",
    "sensor_baro", "vehicle_air_data", "vehicle_gps_position", "sensor_gps", "airspeed", "airspeed_validated",
    "vehicle_attitude", "vehicle_local_position", "vehicle_global_position", "estimator_sensor_bias",
    "estimator_status",
]


def _euler_dcm(roll_deg, pitch_deg, yaw_deg) -> np.ndarray:
    return np.asarray(euler_to_dcm(math.radians(roll_deg), math.radians(pitch_deg), math.radians(yaw_deg)))


def px4_rotation(enum: int, level_offsets_deg=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Sensor → body DCM of a PX4 rotation enum (SENS_BOARD_ROT, CAL_*_ROT), with the
    board level offsets SENS_BOARD_X/Y/Z_OFF (deg) applied after it.

    Parameters
    ----------
    enum : int
        PX4 rotation enum.
    level_offsets_deg : tuple of float, optional
        SENS_BOARD_X/Y/Z_OFF, deg.

    Returns
    -------
    ndarray, shape (3, 3)
        DCM sensor → body FRD.
    """
    if int(enum) not in PX4_ROTATIONS:
        raise LogFormatError(f"unknown PX4 rotation enum {enum} (known 0..{max(PX4_ROTATIONS)})")
    r = _euler_dcm(*PX4_ROTATIONS[int(enum)])
    off = _euler_dcm(*level_offsets_deg)
    return off @ r


class _U:
    """Thin access layer over a pyulog ULog: datasets by (name, multi_id), times in s."""

    def __init__(self, path: Path):
        try:
            ULog = pyulog.ULog
        except ImportError as exc:  # pragma: no cover
            raise LogFormatError(f"{path}: reading ULog needs pyulog ({exc})") from None
        try:
            self.u = ULog(str(path), _TOPICS, disable_str_exceptions=True)
        except Exception as exc:  # pyulog raises assorted types on corrupt files
            raise LogFormatError(f"{path}: cannot be read as a PX4 ULog: {exc}") from None
        self.path = path
        self.t0 = int(self.u.start_timestamp)
        self.params = dict(self.u.initial_parameters)
        self.ds: dict[tuple[str, int], object] = {(d.name, d.multi_id): d for d in self.u.data_list}

    def has(self, name, mid=0) -> bool:
        return (name, mid) in self.ds and len(self.ds[(name, mid)].data["timestamp"]) > 0

    def instances(self, name) -> list[int]:
        return sorted(mid for (n, mid) in self.ds if n == name and self.has(n, mid))

    def data(self, name, mid=0) -> dict:
        return self.ds[(name, mid)].data

    def types(self, name, mid=0) -> dict:
        return {f.field_name: f.type_str for f in self.ds[(name, mid)].field_data}

    def sec(self, us) -> np.ndarray:
        return (np.asarray(us, dtype=np.int64) - self.t0) * 1e-6

    def time(self, name, mid=0, field="timestamp_sample") -> np.ndarray:
        d = self.data(name, mid)
        return self.sec(d[field] if field in d else d["timestamp"])

    def vec(self, name, mid, fields) -> np.ndarray:
        d = self.data(name, mid)
        return np.column_stack([np.asarray(d[f], dtype=float) for f in fields])

    def param(self, key, default=None):
        return self.params.get(key, default)


def _cal_slot(U: _U, sensor: str, device_id: int) -> int | None:
    for n in range(8):
        v = U.param(f"CAL_{sensor}{n}_ID")
        if v is None:
            continue
        if int(v) == int(device_id) and int(v) != 0:
            return n
    return None


def _calibration(U: _U, sensor: str, device_id: int | None) -> tuple[dict | None, np.ndarray]:
    """PX4 calibration of a raw instance: (dict with slot, offset (3,), scale (3,), rotation
    enum; None when no slot matches) and its sensor → body rotation."""
    lvl = (float(U.param("SENS_BOARD_X_OFF", 0.0)), float(U.param("SENS_BOARD_Y_OFF", 0.0)),
           float(U.param("SENS_BOARD_Z_OFF", 0.0)))
    board = int(U.param("SENS_BOARD_ROT", 0))
    slot = _cal_slot(U, sensor, device_id) if device_id is not None else None
    if slot is None:
        return None, px4_rotation(board, lvl)
    off = np.array([float(U.param(f"CAL_{sensor}{slot}_{a}OFF", 0.0)) for a in "XYZ"])
    sc = np.array([float(U.param(f"CAL_{sensor}{slot}_{a}SCALE", 1.0)) for a in "XYZ"])
    rot_e = int(U.param(f"CAL_{sensor}{slot}_ROT", -1))
    R = px4_rotation(rot_e if rot_e >= 0 else board, lvl)
    return {"slot": slot, "offset": off, "scale": sc, "rotation_enum": rot_e if rot_e >= 0 else board,
            "external": rot_e >= 0}, R


def _imu_sources(U: _U, source: str, px4_calibration: bool, min_rate_hz: float):
    """The IMU streams to resample: list of (gyro Instance-spec, accel Instance-spec) dicts
    and the source name used."""
    def rate(t):
        return timing_report(t).rate_hz if len(t) > 1 else 0.0

    cands = {}
    gi, ai = U.instances("sensor_gyro"), U.instances("sensor_accel")
    if gi and ai:
        cands["instances"] = min(min(rate(U.time("sensor_gyro", k)) for k in gi),
                                 min(rate(U.time("sensor_accel", k)) for k in ai))
    vi = U.instances("vehicle_imu")
    if vi:
        r = min(rate(U.time("vehicle_imu", k)) for k in vi)
        # vehicle_imu integrates over delta_angle_dt; usable only when the integrals tile time
        d = U.data("vehicle_imu", vi[0])
        span = (d["timestamp_sample"][-1] - d["timestamp_sample"][0]) * 1e-6
        covered = np.sum(d["delta_angle_dt"][1:]) * 1e-6
        cands["imu"] = r if span > 0 and covered > 0.9 * span else 0.0
    if U.has("sensor_combined"):
        cands["combined"] = rate(U.time("sensor_combined", 0, "timestamp"))
    if source == "auto":
        multi = [s for s in ("imu", "instances")
                 if s in cands and cands[s] >= min_rate_hz
                 and len(vi if s == "imu" else gi) >= 2]
        if multi:
            source = max(multi, key=lambda s: cands[s])
        elif "combined" in cands:
            source = "combined"
        elif cands:
            source = max(cands, key=cands.get)
        else:
            raise LogFormatError(f"{U.path}: no IMU topic (sensor_combined, sensor_gyro/sensor_accel, vehicle_imu)")
    if source not in cands:
        raise LogFormatError(f"{U.path}: IMU source '{source}' not in the log (available: {', '.join(cands) or 'none'})")

    streams = []
    if source == "combined":
        d = U.data("sensor_combined")
        ty = U.types("sensor_combined")
        t_g = U.sec(d["timestamp"])
        rel = np.asarray(d.get("accelerometer_timestamp_relative", np.zeros_like(d["timestamp"])), dtype=np.int64)
        t_a = U.sec(np.asarray(d["timestamp"], dtype=np.int64) + np.where(rel == _INVALID_REL, 0, rel))
        # integral_dt: float seconds in old logs (≤ 1.7), integer µs later
        idt = np.asarray(d["gyro_integral_dt"], dtype=float)
        idt = idt if ty.get("gyro_integral_dt", "").startswith("float") else idt * 1e-6
        g = U.vec("sensor_combined", 0, [f"gyro_rad[{i}]" for i in range(3)])
        a = U.vec("sensor_combined", 0, [f"accelerometer_m_s2[{i}]" for i in range(3)])
        streams.append(dict(kind="gyro", name="sensor_combined.gyro_rad", index=0, device_id=None, t=t_g, v=g,
                            sample_kind="interval", dt_first=float(idt[0]), R=np.eye(3), calibration=None,
                            temp=None, note="PX4-calibrated, body frame"))
        streams.append(dict(kind="accel", name="sensor_combined.accelerometer_m_s2", index=0, device_id=None, t=t_a,
                            v=a, sample_kind="interval", dt_first=float(idt[0]), R=np.eye(3), calibration=None,
                            temp=None, note="PX4-calibrated, body frame"))
    elif source == "instances":
        for kind, topic, sname in (("gyro", "sensor_gyro", "GYRO"), ("accel", "sensor_accel", "ACC")):
            for k in (gi if kind == "gyro" else ai):
                d = U.data(topic, k)
                dev = int(d["device_id"][0]) if "device_id" in d else None
                cal, R = _calibration(U, sname, dev)
                v = U.vec(topic, k, ["x", "y", "z"])
                if px4_calibration and cal is not None:
                    v = (v - cal["offset"]) * cal["scale"]
                streams.append(dict(kind=kind, name=f"{topic}[{k}]", index=k, device_id=dev, t=U.time(topic, k), v=v,
                                    sample_kind="point", dt_first=None, R=R,
                                    calibration=cal if px4_calibration else None,
                                    temp=np.asarray(d["temperature"], float) if "temperature" in d else None,
                                    note="raw driver output" + (", PX4 CAL_* applied" if px4_calibration and cal
                                                                else ", uncalibrated")))
    else:  # vehicle_imu
        for k in vi:
            d = U.data("vehicle_imu", k)
            t = U.time("vehicle_imu", k)
            dta = np.asarray(d["delta_angle_dt"], float) * 1e-6
            dtv = np.asarray(d["delta_velocity_dt"], float) * 1e-6
            g = U.vec("vehicle_imu", k, [f"delta_angle[{i}]" for i in range(3)]) / dta[:, None]
            a = U.vec("vehicle_imu", k, [f"delta_velocity[{i}]" for i in range(3)]) / dtv[:, None]
            streams.append(dict(kind="gyro", name=f"vehicle_imu[{k}].delta_angle", index=k,
                                device_id=int(d["gyro_device_id"][0]), t=t, v=g, sample_kind="interval",
                                dt_first=float(dta[0]), R=np.eye(3), calibration=None, temp=None,
                                note="PX4-calibrated, body frame"))
            streams.append(dict(kind="accel", name=f"vehicle_imu[{k}].delta_velocity", index=k,
                                device_id=int(d["accel_device_id"][0]), t=t, v=a, sample_kind="interval",
                                dt_first=float(dtv[0]), R=np.eye(3), calibration=None, temp=None,
                                note="PX4-calibrated, body frame"))
    return streams, source, cands


def _aux(U: _U) -> tuple[dict, dict, list[str]]:
    """Aiding sample streams: name → (t, values (n,) or (n,3)); notes."""
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    notes: list[str] = []
    info: dict = {}
    # magnetometer → µT, body
    if U.has("vehicle_magnetometer"):
        m = U.vec("vehicle_magnetometer", 0, [f"magnetometer_ga[{i}]" for i in range(3)]) * 100.0
        out["mag"] = (U.time("vehicle_magnetometer", 0, "timestamp"), m)
        info["mag"] = "vehicle_magnetometer (gauss ×100 → µT, body)"
    elif U.has("sensor_combined") and "magnetometer_ga[0]" in U.data("sensor_combined"):
        d = U.data("sensor_combined")
        rel = np.asarray(d["magnetometer_timestamp_relative"], dtype=np.int64)
        ok = rel != _INVALID_REL
        m = U.vec("sensor_combined", 0, [f"magnetometer_ga[{i}]" for i in range(3)])[ok] * 100.0
        t = U.sec(np.asarray(d["timestamp"], np.int64)[ok] + rel[ok])
        # sensor_combined repeats the last magnetometer sample: keep the new ones only
        t, m = clean_times(t, m)
        if t.size:
            out["mag"] = (t, m)
            info["mag"] = "sensor_combined.magnetometer_ga (gauss ×100 → µT, body)"
    elif U.instances("sensor_mag"):
        k = U.instances("sensor_mag")[0]
        d = U.data("sensor_mag", k)
        dev = int(d["device_id"][0])
        cal, R = _calibration(U, "MAG", dev)
        m = U.vec("sensor_mag", k, ["x", "y", "z"])
        if cal is not None:
            m = (m - cal["offset"]) * cal["scale"]
        out["mag"] = (U.time("sensor_mag", k), (m @ R.T) * 100.0)
        info["mag"] = f"sensor_mag[{k}] rotated to body (gauss ×100 → µT)"
    # barometer → Pa
    if U.has("vehicle_air_data") and "baro_pressure_pa" in U.data("vehicle_air_data"):
        d = U.data("vehicle_air_data")
        t = U.time("vehicle_air_data")
        out["baro_p"] = (t, np.asarray(d["baro_pressure_pa"], float))
        if "baro_temp_celcius" in d:
            out["baro_t"] = (t, np.asarray(d["baro_temp_celcius"], float))
        info["baro"] = "vehicle_air_data.baro_pressure_pa (Pa)"
    elif U.instances("sensor_baro"):
        k = U.instances("sensor_baro")[0]
        d = U.data("sensor_baro", k)
        p = np.asarray(d["pressure"], float)
        hpa = np.nanmedian(p) < 2000.0
        out["baro_p"] = (U.time("sensor_baro", k), p * (100.0 if hpa else 1.0))
        out["baro_t"] = (U.time("sensor_baro", k), np.asarray(d["temperature"], float))
        info["baro"] = f"sensor_baro[{k}].pressure ({'hPa ×100' if hpa else 'Pa'})"
    elif U.has("sensor_combined") and "baro_alt_meter" in U.data("sensor_combined"):
        d = U.data("sensor_combined")
        rel = np.asarray(d["baro_timestamp_relative"], dtype=np.int64)
        ok = rel != _INVALID_REL
        if ok.any():
            t = U.sec(np.asarray(d["timestamp"], np.int64)[ok] + rel[ok])
            h = np.asarray(d["baro_alt_meter"], float)[ok]
            t, h, tc = clean_times(t, h, np.asarray(d["baro_temp_celcius"], float)[ok])
            out["baro_p"] = (t, np.asarray(pressure_from_altitude(h), float))
            out["baro_t"] = (t, tc)
            info["baro"] = "sensor_combined.baro_alt_meter → ISA pressure (PX4 used ISA with QNH 1013.25)"
            notes.append("barometer: pressure recomputed from PX4's ISA baro altitude")
    # GNSS
    gname = "vehicle_gps_position" if U.has("vehicle_gps_position") else ("sensor_gps" if U.has("sensor_gps") else None)
    if gname is not None:
        d = U.data(gname)
        t = U.time(gname, 0, "timestamp")
        fix = np.asarray(d.get("fix_type", np.full(t.size, 3)), float)
        if "latitude_deg" in d:
            lat, lon = np.asarray(d["latitude_deg"], float), np.asarray(d["longitude_deg"], float)
        else:
            lat, lon = np.asarray(d["lat"], float) * 1e-7, np.asarray(d["lon"], float) * 1e-7
        if "altitude_ellipsoid_m" in d:
            alt = np.asarray(d["altitude_ellipsoid_m"], float)
            msl = np.asarray(d["altitude_msl_m"], float)
        else:
            msl = np.asarray(d["alt"], float) * 1e-3
            alt = np.asarray(d["alt_ellipsoid"], float) * 1e-3 if "alt_ellipsoid" in d else msl.copy()
            if "alt_ellipsoid" not in d or not np.any(d["alt_ellipsoid"]):
                alt = msl.copy()
                notes.append("GNSS: no ellipsoidal altitude in the log; gnss_alt = MSL altitude (undulation 0)")
        ok = fix >= 3
        vel_ok = ok & (np.asarray(d.get("vel_ned_valid", np.ones(t.size)), float) > 0)
        nan = np.full(t.size, np.nan)
        out["gnss_lat"] = (t, np.where(ok, lat, nan))
        out["gnss_lon"] = (t, np.where(ok, lon, nan))
        out["gnss_alt"] = (t, np.where(ok, alt, nan))
        for c, f in (("gnss_vn", "vel_n_m_s"), ("gnss_ve", "vel_e_m_s"), ("gnss_vd", "vel_d_m_s")):
            out[c] = (t, np.where(vel_ok, np.asarray(d[f], float), nan))
        # the receiver's own 1σ per fix (CONVENTIONS: gnss_hacc/vacc m, gnss_sacc m/s)
        for c, f in (("gnss_hacc", "eph"), ("gnss_vacc", "epv"), ("gnss_sacc", "s_variance_m_s")):
            if f in d:
                v = np.asarray(d[f], float)
                out[c] = (t, np.where(ok & np.isfinite(v) & (v > 0), v, nan))
        info["gnss"] = f"{gname} (fix_type ≥ 3; 1e-7 deg → deg, mm → m; eph/epv/s_variance_m_s → gnss_hacc/vacc/sacc)"
        if ok.any():
            info["undulation_m"] = float(np.nanmedian((alt - msl)[ok]))
        if "time_utc_usec" in d and np.any(d["time_utc_usec"]):
            tu = np.asarray(d["time_utc_usec"], np.int64)
            tu = tu[tu > 0]
            if tu.size:
                when = _dt.datetime.fromtimestamp(int(tu[0]) * 1e-6, tz=_dt.timezone.utc)
                info["utc_start"] = when.isoformat()

                info["decimal_year"] = float(decimal_year(when))
    # airspeed (true)
    cands = [n for n in ("airspeed", "airspeed_validated") if U.has(n) and "true_airspeed_m_s" in U.data(n)]
    if cands:  # the one with more samples (the raw topic is usually logged faster)
        name = max(cands, key=lambda n: len(U.data(n)["timestamp"]))
        out["airspeed"] = (U.time(name, 0, "timestamp"), np.asarray(U.data(name)["true_airspeed_m_s"], float))
        info["airspeed"] = f"{name}.true_airspeed_m_s (m/s)"
    return out, info, notes


def _estimator_accel_bias(U: _U) -> dict:
    """PX4's own estimate of the accelerometer bias (body frame, m/s², corrected = measured −
    bias), mean over the log: ``estimator_sensor_bias`` (PX4 ≥ 1.11, EKF2, per device) or
    the LPE estimator's states 6-8 (``estimator_status`` with n_states = 10)."""
    out = {}
    if U.has("estimator_sensor_bias"):
        d = U.data("estimator_sensor_bias")
        b = U.vec("estimator_sensor_bias", 0, [f"accel_bias[{i}]" for i in range(3)])
        out["device " + str(int(d["accel_device_id"][0]))] = {
            "device_id": int(d["accel_device_id"][0]), "bias_body": [float(x) for x in b.mean(axis=0)],
            "source": "estimator_sensor_bias.accel_bias (EKF2)", "components": "xyz"}
    elif U.has("estimator_status") and "n_states" in U.data("estimator_status"):
        d = U.data("estimator_status")
        if int(np.median(d["n_states"])) == 10 and "states[8]" in d:  # LPE: x y z vx vy vz bx by bz tz
            b = U.vec("estimator_status", 0, [f"states[{i}]" for i in (6, 7, 8)])
            out["sensor_combined"] = {"bias_body": [float(x) for x in b.mean(axis=0)],
                                      "source": "estimator_status.states[6..8] (LPE accelerometer bias)",
                                      "components": "xyz"}
    return out


def _reference(U: _U, undulation: float | None):
    """PX4's own solution as reference columns (deg, m, m/s) at the vehicle_attitude times."""

    if not U.has("vehicle_attitude"):
        return None
    t = U.time("vehicle_attitude", 0, "timestamp")
    q = U.vec("vehicle_attitude", 0, [f"q[{i}]" for i in range(4)])
    t, q = clean_times(t, q)
    q = q / np.linalg.norm(q, axis=1)[:, None]
    e = quat_to_euler_array(np.ascontiguousarray(q))
    ref = {"t": t, "roll": np.degrees(e[:, 0]), "pitch": np.degrees(e[:, 1]),
           "heading": np.mod(np.degrees(e[:, 2]), 360.0),
           "qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2], "qz": q[:, 3]}
    nan = np.full(t.size, np.nan)

    def interp(tt, v):
        tt, v = clean_times(tt, v)
        ok = np.isfinite(v)
        if ok.sum() < 2:
            return nan.copy()
        out = np.interp(t, tt[ok], v[ok])
        out[(t < tt[ok][0]) | (t > tt[ok][-1])] = np.nan
        return out

    for c in ("lat", "lon", "alt", "vn", "ve", "vd"):
        ref[c] = nan.copy()
    if U.has("vehicle_local_position"):
        d = U.data("vehicle_local_position")
        tl = U.time("vehicle_local_position", 0, "timestamp")
        vxy = np.asarray(d["v_xy_valid"], bool)
        vz = np.asarray(d["v_z_valid"], bool)
        ref["vn"] = interp(tl, np.where(vxy, d["vx"], np.nan))
        ref["ve"] = interp(tl, np.where(vxy, d["vy"], np.nan))
        ref["vd"] = interp(tl, np.where(vz, d["vz"], np.nan))
        if "xy_global" in d and np.any(d["xy_global"]) and np.any(d["xy_valid"]):
            ok = np.asarray(d["xy_valid"], bool) & np.asarray(d["xy_global"], bool)
            lat0 = np.radians(np.asarray(d["ref_lat"], float))
            rm, rn = earth.radii_array(lat0)
            lat = np.degrees(lat0 + np.asarray(d["x"], float) / rm)
            lon = np.asarray(d["ref_lon"], float) + np.degrees(np.asarray(d["y"], float) / (rn * np.cos(lat0)))
            ref["lat"] = interp(tl, np.where(ok, lat, np.nan))
            ref["lon"] = interp(tl, np.where(ok, lon, np.nan))
            if "z_global" in d and np.any(d["z_global"]):
                okz = np.asarray(d["z_valid"], bool) & np.asarray(d["z_global"], bool)
                ref["alt"] = interp(tl, np.where(okz, np.asarray(d["ref_alt"], float) - np.asarray(d["z"], float),
                                                 np.nan)) + (undulation or 0.0)
    if U.has("vehicle_global_position"):
        d = U.data("vehicle_global_position")
        tg = U.time("vehicle_global_position", 0, "timestamp")
        ref["lat"] = interp(tg, np.asarray(d["lat"], float))
        ref["lon"] = interp(tg, np.asarray(d["lon"], float))
        ref["alt"] = interp(tg, np.asarray(d["alt"], float)) + (undulation or 0.0)
    return pd.DataFrame(ref)


def read_ulog(path, *, source: str = "auto", rate_hz: float | None = None, px4_calibration: bool = True,
              min_instance_rate_hz: float = 20.0, **build_opts) -> RealLog:
    """Read a PX4 ULog into a :class:`RealLog` (one epoch grid, all IMU axes as one block).

    ``source``: "auto" (the multi-instance topics when ≥ 2 instances are logged at
    ``min_instance_rate_hz`` or more, else ``sensor_combined``), "combined",
    "instances" (raw ``sensor_gyro``/``sensor_accel``, each instance's mounting as its
    axes; ``px4_calibration`` applies the log's CAL_* offsets and scales to them) or
    "imu" (``vehicle_imu`` integrals). ``rate_hz``: epoch rate (default: the median rate of
    the slowest IMU stream). Other options go to :func:`redins.io.readers.build_log`.

    Parameters
    ----------
    path : str or Path
        The ``.ulg`` file.
    source : str, optional
        ``"auto"``, ``"combined"``, ``"instances"`` or ``"imu"``.
    rate_hz : float, optional
        Epoch rate, Hz.
    px4_calibration : bool, optional
        Apply CAL_* offsets and scales to raw instances.
    min_instance_rate_hz : float, optional
        Slowest instance rate ``"auto"`` accepts, Hz.
    **build_opts
        Passed to :func:`redins.io.readers.build_log`.

    Returns
    -------
    RealLog
        The log on one epoch grid: gyro rad/s and accel m/s² in the instrument frame of the
        IMU axes, aiding columns, the autopilot's reference solution.
    """
    p = Path(path)
    if not p.exists():
        raise LogFormatError(f"{p}: file not found")
    U = _U(p)
    streams, used, cands = _imu_sources(U, source, px4_calibration, min_instance_rate_hz)
    aux, info, notes = _aux(U)
    ref = _reference(U, info.get("undulation_m"))
    meta = {
        "format": "ulog",
        "t0_us": U.t0,
        "vehicle": U.u.msg_info_dict.get("ver_hw", ""),
        "firmware": U.u.msg_info_dict.get("ver_sw", ""),
        "imu_source": used,
        "imu_source_rates_hz": {k: round(float(v), 2) for k, v in cands.items()},
        "aux_sources": info,
        "board_rotation": int(U.param("SENS_BOARD_ROT", 0)),
        "board_level_offsets_deg": [float(U.param(f"SENS_BOARD_{a}_OFF", 0.0)) for a in "XYZ"],
    }
    if "decimal_year" in info:
        meta["decimal_year"] = info["decimal_year"]
    bias = _estimator_accel_bias(U)
    if bias:
        meta["autopilot_accel_bias"] = bias
    return build_log(p, streams, aux, ref, meta, notes, rate_hz=rate_hz, **build_opts)
