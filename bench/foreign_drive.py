"""Foreign real data: redins and pyins on a car's low-cost IMU + RTK log made by others.

The second set of ``make bench-foreign`` (``bench/data/rtklib_drive.npz``, see
``bench/data/SOURCE.md``): rtklibexplorer's GNSS_IMU ``drive_0708`` -- 9 min of a roof-mounted
low-cost IMU at 100 Hz on a car (residential streets on a hill, then tight turns in a parking
lot) and the RTKLIB RTK solution at 4 Hz (position σ ≈ 1 cm). There is no attitude reference,
so attitude and heading are not scored; the RTK positions and velocities are the reference.

Same inputs for both filters:

* the IMU rotated into the car's body frame (forward-right-down) with the author's own
  mounting (``drive_config.py``: ``imu_misalign`` = (180, 0, 180) + (0, -6.79, 5.35)° roll,
  pitch, yaw, applied as the author's ``C_imu_misalign`` does), rad/s and m/s²;
* the author's IMU figures (``drive_config.py``): gyro noise 0.0038 °/s/√Hz, accelerometer
  70 µg/√Hz, bias walks 3.8e-5 °/s/√s and 7 µg/√s, turn-on bias 1σ 0.2 °/s and 0.2 m/s²;
* every RTK epoch as a GNSS fix (position and velocity, with the solution's own σ) except in
  the simulated outages: the author's pattern (15 s of outage, then 30 s of GNSS), started at
  100 s instead of the author's 40 s so that both filters have had a minute of motion to
  align heading (the car starts moving at ≈ 40 s); in the generic log each epoch is on
  the first IMU row at or after its time (0-10 ms later), its position moved along its
  velocity to that row's time (pyins takes the epochs at their own times);
* each IMU sample read the same way: as the generic log defines it and redins reads it, the
  mean over the 10 ms that end at its time (pyins is given it as that interval's increment,
  its ``"increment"`` type; the IMU's own convention is not documented);
* the same start: at rest at the first IMU epoch, position and velocity of the first RTK
  epoch, roll/pitch levelled from the mean specific force of the first 10 s (both filters
  are given the same numbers), heading = the RTK course over the first 2 s above 2 m/s, 1σ
  roll/pitch 2°, heading 20°.

Scores against the RTK solution (fixed epochs, Q = 1): horizontal error at the end of each
outage (mean and max), RMS horizontal / vertical position error and RMS velocity error over
all outage epochs, RMS horizontal error with GNSS, wall time of each filter run.

With ``--placements`` the outage pattern is also started at several times
(:data:`PLACEMENTS`: 100, 110, 120, 135 s, over one 45 s period of the pattern) and both
filters' drift at each, the means over the placements and the ratio of the means are
added.

Usage: ``python bench/foreign_drive.py [--out BENCHMARKS.md] [--pyins-cache C.json]
[--placements [S1,S2,...]]``.
"""

from __future__ import annotations

import argparse
import functools
import math
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

DATA = Path(__file__).parent / "data" / "rtklib_drive.npz"
D2R = math.pi / 180.0
G0 = 9.80665
OUTAGE_START, OUTAGE_LEN, OUTAGE_EVERY, END_MARGIN = 100.0, 15.0, 45.0, 30.0
GYRO_ARW = 0.0038 * D2R  # rad/s/√Hz
ACC_VRW = 70e-6 * G0  # m/s²/√Hz
GYRO_WALK = 3.8e-5 * D2R  # rad/s/√s
ACC_WALK = 7e-6 * G0  # m/s²/√s
GYRO_B0, ACC_B0 = 0.2 * D2R, 0.2  # rad/s, m/s²
# starts (s) of the outage pattern for the multi-placement figures (``--placements``): the
# default and the 120-s one among them, spread over one period of the pattern (45 s)
PLACEMENTS = (100.0, 110.0, 120.0, 135.0)
MISALIGN_DEG = (180.0, -6.79, 185.35)  # the author's imu_misalign, roll/pitch/yaw


def _ctm(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """The coordinate transformation matrix of roll/pitch/yaw (rad) as in Groves (2.22)."""
    sr, cr, sp, cp, sy, cy = math.sin(roll), math.cos(roll), math.sin(pitch), math.cos(pitch), math.sin(yaw), math.cos(yaw)
    return np.array([[cp * cy, cp * sy, -sp],
                     [-cr * sy + sr * sp * cy, cr * cy + sr * sp * sy, sr * cp],
                     [sr * sy + cr * sp * cy, -sr * cy + cr * sp * sy, cr * cp]])


def load(path: Path = DATA) -> dict:
    """The data set with the IMU in the body frame (rad/s, m/s²) and NED GNSS velocity."""
    d = dict(np.load(path))
    c = _ctm(*(v * D2R for v in MISALIGN_DEG))
    d["w_b"] = (d["imu_gyro_dps"].astype(float) * D2R) @ c.T
    d["f_b"] = (d["imu_acc_g"].astype(float) * G0) @ c.T
    v = d["gnss_vel_neu"].copy()
    v[:, 2] *= -1.0  # RTKLIB's up → down
    d["gnss_vel_ned"] = v
    return d


def outages(d, start: float = OUTAGE_START) -> list[tuple[float, float]]:
    """(start, end) of the simulated GNSS outages, s: the pattern from ``start`` s on."""
    out, s = [], float(start)
    while s + OUTAGE_LEN <= d["gnss_t"][-1] - END_MARGIN:
        out.append((s, s + OUTAGE_LEN))
        s += OUTAGE_EVERY
    return out


def _in_outage(t, gaps) -> np.ndarray:
    m = np.zeros(np.shape(t), bool)
    for a, b in gaps:
        m |= (t >= a) & (t < b)
    return m


def initial(d) -> dict:
    """The common start: RTK position/velocity, levelled roll/pitch, the course as heading."""
    t = d["imu_t"]
    f = d["f_b"][t < t[0] + 10.0].mean(axis=0)
    roll = math.degrees(math.atan2(-f[1], -f[2]))
    pitch = math.degrees(math.atan2(f[0], math.hypot(f[1], f[2])))
    v = d["gnss_vel_ned"]
    sp = np.hypot(v[:, 0], v[:, 1])
    k = int(np.argmax(sp > 2.0))
    sel = slice(k, k + 8)  # 2 s at 4 Hz
    heading = math.degrees(math.atan2(v[sel, 1].mean(), v[sel, 0].mean())) % 360.0
    j = int(np.searchsorted(d["gnss_t"], t[0]))
    return {"t": float(t[0]), "lat": float(d["gnss_lat"][j]), "lon": float(d["gnss_lon"][j]),
            "alt": float(d["gnss_h"][j]), "vel": [0.0, 0.0, 0.0], "roll": roll, "pitch": pitch,
            "heading": heading, "sigma_level": 2.0, "sigma_heading": 20.0}


def _fixes(d, gaps):
    """Boolean mask of the RTK epochs fed to the filters (all but those in the outages)."""
    t = d["gnss_t"]
    return (~_in_outage(t, gaps)) & (t > d["imu_t"][0]) & (t <= d["imu_t"][-1])


def _preset_toml(path: Path) -> Path:
    import tomli_w

    common = dict(scale_factor_ppm=1000.0, nonlinearity_ppm_fs=0.0, misalignment_mrad=1.0,
                  scale_factor_tempco_ppm_per_k=0.0, t_ref_c=25.0, filter_order=1, filter_cutoff_hz=50.0,
                  adc_bits=16, adc_rate_hz=1000.0, temp_noise_c=0.2, temp_resolution_c=0.1, temp_offset_c=1.0,
                  temp_rate_hz=10.0, bias_instability_model="flicker")
    pre = {"description": "rtklibexplorer drive_0708 IMU (the author's figures, drive_config.py)",
           "gyro": {"model": "drive_0708", "source": "GNSS_IMU drive_config.py", "range_dps": 500.0,
                    "bias_turn_on_dps": math.degrees(GYRO_B0), "bias_instability_dph": 1e-3,
                    "noise_density_dps_rthz": math.degrees(GYRO_ARW),
                    "rate_random_walk_dph_rth": math.degrees(GYRO_WALK) * 3600.0 * 60.0,
                    "g_sensitivity_dps_per_g": 0.0, "bias_tempco_dps_per_k": 0.0, **common},
           "accel": {"model": "drive_0708", "source": "GNSS_IMU drive_config.py", "range_g": 8.0,
                     "bias_turn_on_mg": ACC_B0 / G0 * 1e3, "bias_instability_ug": 1e-3,
                     "vrw_ug_rthz": ACC_VRW / G0 * 1e6, "accel_random_walk_ug_rth": ACC_WALK / G0 * 1e6 * 60.0,
                     "bias_tempco_ug_per_k": 0.0, **common},
           "thermal": {"warmup_rise_k": 0.0, "warmup_tau_s": 300.0, "module_offset_k": 0.0}}
    path.write_bytes(tomli_w.dumps(pre).encode())
    return path


def _at_rows(d, keep, t_row):
    """The kept fixes' positions (lat, lon deg, h m) moved along their own velocity to the
    time of the log row they are put on (the first IMU sample at or after the fix, 0-10 ms
    later): a row's fix is the position at that row's time, and 10 ms at 14 m/s is 14 σ of
    these 1 cm fixes (pyins takes each fix at its own time). The velocity is RTKLIB's,
    0.125 s late (docs/ekf.md): ≤ 5 mm of error at 4 m/s²."""
    from redins.core import earth

    dt = t_row - d["gnss_t"][keep]
    lat, h, v = np.radians(d["gnss_lat"][keep]), d["gnss_h"][keep], d["gnss_vel_ned"][keep]
    rm, rn = earth.radii_array(lat)
    return (d["gnss_lat"][keep] + np.degrees(v[:, 0] * dt / (rm + h)),
            d["gnss_lon"][keep] + np.degrees(v[:, 1] * dt / ((rn + h) * np.cos(lat))), h - v[:, 2] * dt)


def run_redins(d, work: Path, gaps, *, given: bool = True):
    """redins nav on the generic log; (nav indexed by t, wall s, report)."""
    import tomli_w

    from redins.cli.nav import run_nav

    t = d["imu_t"]
    cols = {"t": t}
    for j in range(3):
        cols[f"gyro_{j + 1}"] = d["w_b"][:, j]
        cols[f"accel_{j + 1}"] = d["f_b"][:, j]
    keep = _fixes(d, gaps)
    k = np.searchsorted(t, d["gnss_t"][keep] - 1e-6)
    sd, sdv = d["gnss_sd_neu"][keep], d["gnss_sdv_neu"][keep]
    lat, lon, alt = _at_rows(d, keep, t[k])
    per_fix = {"gnss_lat": lat, "gnss_lon": lon, "gnss_alt": alt,
               "gnss_vn": d["gnss_vel_ned"][keep, 0], "gnss_ve": d["gnss_vel_ned"][keep, 1],
               "gnss_vd": d["gnss_vel_ned"][keep, 2]}
    if given:  # the solution's own per-fix accuracies (CONVENTIONS: hacc/vacc/sacc, 1σ)
        per_fix.update(gnss_hacc=np.hypot(sd[:, 0], sd[:, 1]) / math.sqrt(2.0), gnss_vacc=sd[:, 2],
                       gnss_sacc=sdv[:, 0])
    for c, v in per_fix.items():
        col = np.full(t.size, np.nan)
        col[k] = v
        cols[c] = col
    log = work / "drive.parquet"
    pd.DataFrame(cols).to_parquet(log)
    i0 = initial(d)
    side = {"initial": {"lat": i0["lat"], "lon": i0["lon"], "alt": i0["alt"], "vn": 0.0, "ve": 0.0, "vd": 0.0,
                        "roll": i0["roll"], "pitch": i0["pitch"], "heading": i0["heading"],
                        "sigma_roll": i0["sigma_level"], "sigma_pitch": i0["sigma_level"],
                        "sigma_heading": i0["sigma_heading"]},
            "nav": {"preset": str(_preset_toml(work / "drive-preset.toml")), "fdi": False}}
    (work / "drive.toml").write_bytes(tomli_w.dumps(side).encode())
    out = work / "drive.nav.parquet"
    rep: dict = {}
    t0 = time.perf_counter()
    out.unlink(missing_ok=True)
    run_nav(log, out, report=rep)
    wall = time.perf_counter() - t0
    nav = pd.read_parquet(out)
    return nav.set_index("t"), wall, rep


@functools.cache
def _foreign():
    """bench/foreign.py (its pyins input helpers), loaded once from beside this file."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("bench_foreign", Path(__file__).with_name("foreign.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def run_pyins(d, gaps):
    """pyins run_feedback_filter on the same IMU samples and fixes; (trajectory, wall s)."""
    from pyins import filters, inertial_sensor, measurements, strapdown

    t = d["imu_t"]
    # each sample read as redins reads the generic log (CONVENTIONS: the mean over the epoch
    # that ends at t), given to pyins as that epoch's increment; the IMU's own convention is
    # not documented, and read the same way the two filters see the same motion
    imu = _foreign().increment_frame(t, d["w_b"], d["f_b"])
    keep = _fixes(d, gaps)
    tg = d["gnss_t"][keep]
    pos = pd.DataFrame({"lat": d["gnss_lat"][keep], "lon": d["gnss_lon"][keep], "alt": d["gnss_h"][keep]}, index=tg)
    vel = pd.DataFrame({"VN": d["gnss_vel_ned"][keep, 0], "VE": d["gnss_vel_ned"][keep, 1],
                        "VD": d["gnss_vel_ned"][keep, 2]}, index=tg)
    sd = np.median(d["gnss_sd_neu"][keep], axis=0)  # pyins takes one σ per axis
    sdv = float(np.median(d["gnss_sdv_neu"][keep]))
    i0 = initial(d)
    init = pd.Series({"lat": i0["lat"], "lon": i0["lon"], "alt": i0["alt"], "VN": 0.0, "VE": 0.0, "VD": 0.0,
                      "roll": i0["roll"], "pitch": i0["pitch"], "heading": i0["heading"]}, name=float(t[0]))
    gyro = inertial_sensor.EstimationModel(bias_sd=GYRO_B0, noise=GYRO_ARW, bias_walk=GYRO_WALK)
    accel = inertial_sensor.EstimationModel(bias_sd=ACC_B0, noise=ACC_VRW, bias_walk=ACC_WALK)
    t0 = time.perf_counter()
    inc = strapdown.compute_increments_from_imu(imu, "increment")
    res = filters.run_feedback_filter(
        init, 0.1, 0.1, i0["sigma_level"], i0["sigma_heading"], inc, gyro, accel,
        measurements=[measurements.Position(pos, sd.astype(float)), measurements.NedVelocity(vel, sdv)])
    return res.trajectory, time.perf_counter() - t0


def score(traj: pd.DataFrame, d, gaps, *, vel_cols) -> dict:
    """Errors against the RTK solution at its fixed epochs (Q = 1)."""
    from redins.core import earth

    tr = d["gnss_t"]
    sel = (d["gnss_q"] == 1) & (tr >= traj.index[0]) & (tr <= traj.index[-1])
    tr = tr[sel]
    idx = traj.index.to_numpy()
    j = np.clip(np.searchsorted(idx, tr - 1e-6), 0, idx.size - 1)
    row = traj.iloc[j]
    lat_r, h_r = np.radians(d["gnss_lat"][sel]), d["gnss_h"][sel]
    rm, rn = earth.radii_array(lat_r)
    e_n = np.radians(row["lat"].to_numpy() - d["gnss_lat"][sel]) * (rm + h_r)
    e_e = np.radians(row["lon"].to_numpy() - d["gnss_lon"][sel]) * (rn + h_r) * np.cos(lat_r)
    e_h = np.hypot(e_n, e_e)
    e_d = -(row["alt"].to_numpy() - h_r)
    ev = row[list(vel_cols)].to_numpy() - d["gnss_vel_ned"][sel]
    out_m = _in_outage(tr, gaps)
    rms = lambda x: float(np.sqrt(np.mean(np.square(x))))  # noqa: E731
    ends = []
    for a, b in gaps:
        k = np.flatnonzero((tr >= a) & (tr < b))
        if k.size:
            ends.append(float(e_h[k[-1]]))
    return {"end_mean": float(np.mean(ends)), "end_max": float(np.max(ends)), "n_outages": len(ends),
            "h_rms_out": rms(e_h[out_m]), "d_rms_out": rms(e_d[out_m]),
            "v_rms_out": rms(np.linalg.norm(ev[out_m], axis=1)), "h_rms_aided": rms(e_h[~out_m])}


def main(argv=None) -> str:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="BENCHMARKS.md to update (section replaced)")
    ap.add_argument("--pyins-cache", type=Path, default=None,
                    help="JSON file of pyins's scores on this log (pyins version, data file): reused when "
                         "present, written after a run (as bench/foreign.py's)")
    ap.add_argument("--placements", nargs="?", const="default", default=None,
                    help="also start the outage pattern at these times (s, comma-separated; alone: "
                         f"{', '.join(f'{x:g}' for x in PLACEMENTS)}) and add both filters' drift at each "
                         "(a pyins run of minutes per placement not in --pyins-cache)")
    args = ap.parse_args(argv)
    from foreign import _starts

    starts = _starts(args.placements, PLACEMENTS)
    d = load()
    gaps = outages(d)
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        run_redins(d, work, gaps)  # warm-up: numba cache load and imports are not the filter's time
        for case, given in (("per-fix σ given", True), ("nothing given", False)):
            nav, wall, rep = run_redins(d, work, gaps, given=given)
            rows[case] = (score(nav, d, gaps, vel_cols=("vn", "ve", "vd")), wall,
                          {r["aid"]: r for r in rep["aids"]}.get("gnss_pos"), rep.get("gnss_vel_latency"))
    s_py, w_py, note = _pyins_scores(d, gaps, args.pyins_cache)
    text = _report(rows, s_py, w_py, len(gaps))
    if starts:
        text += _placement_report(placement_rows(d, starts, args.pyins_cache))
        note += _placements_note(args.pyins_cache, starts)
    text += note
    print(text)
    if args.out is not None:
        from foreign import _write_section_named

        _write_section_named(args.out, "## Foreign real data: redins against pyins on a car", text)
    return text


def _pyins_scores(d, gaps, cache: Path | None, start: float = OUTAGE_START):
    """pyins's (scores, wall s, a note saying when they were measured) on this log with the
    outages ``gaps`` (the pattern from ``start`` s): from ``cache`` when it holds them for
    this pyins version, data file and start, else run (and stored there). The key of the
    default start is ``drive`` (as before the placements), of another ``drive@START``."""
    import hashlib
    import json
    from importlib.metadata import version

    tag = "drive" if float(start) == OUTAGE_START else f"drive@{float(start):g}"
    ident = (f"{tag}:python-ins {version('python-ins')}:{_foreign().PYINS_SAMPLES}:"
             f"{hashlib.sha256(DATA.read_bytes()).hexdigest()[:16]}")
    store = json.loads(cache.read_text()) if cache is not None and cache.exists() else {}
    if ident not in store:
        py, wall = run_pyins(d, gaps)
        store[ident] = {"score": score(py, d, gaps, vel_cols=("VN", "VE", "VD")), "wall": wall,
                        "when": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
        if cache is not None:  # re-read: another run may have stored a placement meanwhile
            fresh = json.loads(cache.read_text()) if cache.exists() else {}
            fresh[ident] = store[ident]
            cache.write_text(json.dumps(fresh, indent=1))
        return store[ident]["score"], wall, ""
    r = store[ident]
    return r["score"], r["wall"], (f"\npyins's figures are from its run of {r['when']} (`--pyins-cache`); redins was "
                                   "run now.\n")


def placement_rows(d, starts, cache: Path | None) -> list:
    """Both filters' outage-end drift (mean over the outages, m) and RMS with GNSS (m) with
    the outage pattern started at each of ``starts`` (s): [(start, number of outages,
    {case: (drift mean, RMS with GNSS)})], cases "per-fix σ given", "nothing given",
    "pyins"; same inputs and scoring as the default rows (pyins through ``cache``)."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for a in starts:
            gaps = outages(d, a)
            res = {}
            for case, given in (("per-fix σ given", True), ("nothing given", False)):
                s = score(run_redins(d, work, gaps, given=given)[0], d, gaps, vel_cols=("vn", "ve", "vd"))
                res[case] = (s["end_mean"], s["h_rms_aided"])
            s = _pyins_scores(d, gaps, cache, a)[0]
            res["pyins"] = (s["end_mean"], s["h_rms_aided"])
            rows.append((float(a), len(gaps), res))
    return rows


def _placements_note(cache: Path | None, starts) -> str:
    """When pyins's figures of the other placements were measured (from ``cache``)."""
    import json

    if cache is None or not cache.exists():
        return ""
    store = json.loads(cache.read_text())
    when = sorted({v["when"] for k, v in store.items()
                   if any(k.startswith(f"drive@{float(a):g}:") for a in starts if float(a) != OUTAGE_START)})
    return f"pyins's figures of the other placements: its runs of {', '.join(when)} (`--pyins-cache`).\n" if when else ""


def _placement_report(rows) -> str:
    """The per-placement table of :func:`placement_rows`, the means over the placements and
    the ratio of the means."""
    cases = ("per-fix σ given", "nothing given", "pyins")
    lines = ["", f"The outage pattern at {len(rows)} placements (`--placements`): outage-end horizontal error "
             "(mean over the placement's outages) / RMS horizontal error with GNSS, m:", "",
             "| outages from | outages | redins per-fix σ given | redins nothing given | pyins (median σ) "
             "| drift redins / pyins (per-fix / nothing given) |", "|---|---|---|---|---|---|"]
    for a, n, res in rows:
        py = res["pyins"][0]
        lines.append(f"| {a:.0f} s | {n} | " + " | ".join(f"{res[c][0]:.2f} / {res[c][1]:.3f}" for c in cases)
                     + f" | {res[cases[0]][0] / py:.2f}× / {res[cases[1]][0] / py:.2f}× |")
    m = {c: np.mean([r[2][c] for r in rows], axis=0) for c in cases}
    sd = {c: np.std([r[2][c][0] for r in rows], ddof=1) if len(rows) > 1 else 0.0 for c in cases}
    lines.append(f"| mean over the {len(rows)} placements (drift sd) | {sum(r[1] for r in rows)} | "
                 + " | ".join(f"{m[c][0]:.2f} ({sd[c]:.2f}) / {m[c][1]:.3f}" for c in cases)
                 + f" | ratio of means {m[cases[0]][0] / m['pyins'][0]:.2f}× / "
                   f"{m[cases[1]][0] / m['pyins'][0]:.2f}× |")
    lines += ["", f"Ratios of the means over the {len(rows)} placements, redins / pyins (goals of issue 18: "
              "position RMS ≤ 1.1× with the noise given, ≤ 1.5× without; gap drift ≤ 1×):", "",
              f"* per-fix σ given: RMS horizontal with GNSS {m[cases[0]][1] / m['pyins'][1]:.2f}×, outage-end "
              f"drift {m[cases[0]][0] / m['pyins'][0]:.2f}×",
              f"* nothing given: RMS horizontal with GNSS {m[cases[1]][1] / m['pyins'][1]:.2f}×, outage-end "
              f"drift {m[cases[1]][0] / m['pyins'][0]:.2f}×"]
    return "\n".join(lines) + "\n"


def _report(rows, s_py, w_py, n_gaps) -> str:
    lines = [
        "## Foreign real data: redins against pyins on a car (`make bench-foreign`)",
        "",
        f"`python bench/foreign_drive.py --out BENCHMARKS.md`, {time.strftime('%d %b %Y %H:%M UTC', time.gmtime())}. "
        "Data: rtklibexplorer GNSS_IMU `drive_0708` (`bench/data/SOURCE.md`): a low-cost IMU at 100 Hz on a car, "
        f"RTK at 4 Hz as the reference; {n_gaps} simulated GNSS outages of {OUTAGE_LEN:.0f} s (every "
        f"{OUTAGE_EVERY:.0f} s from {OUTAGE_START:.0f} s). Both filters: the same IMU samples, each read as the mean "
        "over the 10 ms that end at its time (pyins: as that interval's increment), the author's IMU "
        "figures, the same start. pyins (`run_feedback_filter`) takes one σ per axis: the median of the "
        "solution's σ. No attitude reference: attitude is not scored.",
        "",
        "| filter | case | outage-end horizontal error mean / max, m | RMS over outages: horizontal / down, m "
        "| RMS velocity over outages, m/s | RMS horizontal with GNSS, m | wall s | GNSS noise and velocity latency used |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for case, (s, wall, aid, lat) in rows.items():
        used = f"{aid['sigma']} ({aid['source']})" if aid else "-"
        if lat is not None:  # the velocity's latency: the summary's words, cut at the first parenthesis
            how = lat["source"].split(" (")[0]
            used += f"; velocity latency {lat['s']:.3g} s ({how})"
        lines.append(f"| redins | {case} | {s['end_mean']:.2f} / {s['end_max']:.2f} | {s['h_rms_out']:.2f} / "
                     f"{s['d_rms_out']:.2f} | {s['v_rms_out']:.3f} | {s['h_rms_aided']:.3f} | {wall:.2f} | {used} |")
    lines.append(f"| pyins | median σ given | {s_py['end_mean']:.2f} / {s_py['end_max']:.2f} | "
                 f"{s_py['h_rms_out']:.2f} / {s_py['d_rms_out']:.2f} | {s_py['v_rms_out']:.3f} | "
                 f"{s_py['h_rms_aided']:.3f} | {w_py:.2f} | - |")
    lines += ["", "Ratios redins / pyins (goal of issue 18: gap drift ≤ pyins's, ≥ 10× faster):", ""]
    for case, (s, wall, _a, _l) in rows.items():
        lines.append(f"* {case}: outage-end drift mean {s['end_mean'] / s_py['end_mean']:.2f}×, max "
                     f"{s['end_max'] / s_py['end_max']:.2f}×; speed {w_py / wall:.1f}× faster (wall)")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
