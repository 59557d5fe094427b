"""Foreign-data benchmark: redins and pyins on data this project did not generate.

Same inputs, same scoring, side by side (``make bench-foreign``):

* NaveGo's synthetic INS/GNSS set (``bench/data/navego_synth.npz``, see
  ``bench/data/SOURCE.md``): 437 s of a car-like trajectory, the ADIS16405-class and the
  ADIS16488-class IMU at 100 Hz (epoch means of NaveGo's 200 Hz samples), GNSS at 5 Hz
  with σ 5/5/10 m and 0.05 m/s.

Each IMU is run (a) with the GNSS noise given (sidecar ``[gnss]``), (b) with nothing said
about it (redins estimates it; pyins is always given the true figures: it has no
estimator), (c) with a 60 s GNSS gap (200-260 s, noise given). Both filters start from the
reference's first state with the same 1σ (NaveGo's initial alignment error of that IMU)
and use the generator's own IMU figures (turn-on bias, its Gauss-Markov bias as the walk
pyins is given, white noise).
Scores against NaveGo's reference at 10 Hz (t ≥ 5 s): RMS north/east/down, velocity,
roll/pitch/heading; horizontal drift at the end of the gap; wall time of each filter run
(redins: the whole ``run_nav``, reading and writing its files included; pyins:
``run_feedback_filter`` plus its increment computation). Both read a sample as NaveGo makes
it, the mean over the interval that ends at its time (:data:`PYINS_SAMPLES`).

With ``--placements`` the ADIS16488's 60 s gap is also moved over several starts
(:data:`PLACEMENTS`: 80, 140, 200, 260, 320 s) and both filters' drift at each, their means
and the ratio of the means are added: one placement is one sample of a drift whose spread
over placements is larger than the two filters' difference at one.

With ``--realizations N`` both IMUs are also run on N realizations of the GNSS noise
(:func:`realization`: the data's own errors shifted along the fixes; 0 the data as they
are), full and with the default gap, and each filter's mean heading RMS, gap drift and
position RMS over them are added with their standard errors and the paired differences:
the data as they are are one draw of the GNSS noise, and the ADIS16405's heading RMS is
made in a 6-58 s stretch of straight, constant-speed driving where the heading is not
observable (the filter's 1σ there grows from 1.2° to 4.2°; docs/ekf.md), a draw's luck.

Usage: ``python bench/foreign.py [--out BENCHMARKS.md] [--jobs N] [--pyins-cache C.json]
[--placements [S1,S2,...]] [--realizations N]`` (``--jobs``: the pieces in N processes; each
filter's wall time is still measured inside its own process).
"""

from __future__ import annotations

import argparse
import math
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

DATA = Path(__file__).parent / "data" / "navego_synth.npz"
GAP = (200.0, 260.0)
# starts (s) of the 60 s gap for the multi-placement figures (``--placements``): 80-380 s in
# five adjacent windows, the default (200-260 s) among them; GNSS is there before (the car
# accelerates at ≈ 60 s) and ≥ 57 s after each (the run ends at 437 s)
PLACEMENTS = (80.0, 140.0, 200.0, 260.0, 320.0)
T_SCORE = 5.0
D2R = math.pi / 180.0
IMUS = {"imu1": "ADIS16405", "imu2": "ADIS16488"}


def _preset_toml(d, key: str, path: Path) -> Path:
    """A redins sensor preset with the generator's own figures of this IMU. NaveGo's
    ``gyro_gen.m``/``acc_gen.m`` draw white noise, a static bias and a Gauss-Markov bias of
    σ over τ, nothing else: no scale-factor or misalignment error (the chain would widen the
    bias walk for them) and no flicker floor besides the Gauss-Markov one. That bias enters
    as its walk σ·√(2/τ), as pyins is given it: both filters then carry the same bias
    process (their horizontal σ at the end of the 200-260 s gap agree within 0.4 %,
    docs/ekf.md)."""
    import tomli_w

    g0 = 9.80665
    arw, vrw = float(d[f"{key}_arw"][0]), float(d[f"{key}_vrw"][0])
    gb, ab = float(d[f"{key}_gb_sta"][0]), float(d[f"{key}_ab_sta"][0])
    gd, ad = float(d[f"{key}_gb_dyn"][0]), float(d[f"{key}_ab_dyn"][0])
    tau_g, tau_a = float(d[f"{key}_gb_corr"][0]), float(d[f"{key}_ab_corr"][0])
    # a Gauss-Markov bias of σ over τ walks at σ·√(2/τ) per √s on short time scales
    k_g, k_a = gd * math.sqrt(2.0 / tau_g), ad * math.sqrt(2.0 / tau_a)
    common = dict(scale_factor_ppm=0.0, nonlinearity_ppm_fs=0.0, misalignment_mrad=0.0,
                  scale_factor_tempco_ppm_per_k=0.0, t_ref_c=25.0, filter_order=1, filter_cutoff_hz=100.0,
                  adc_bits=16, adc_rate_hz=1000.0, temp_noise_c=0.2, temp_resolution_c=0.1, temp_offset_c=1.0,
                  temp_rate_hz=10.0, bias_instability_model="flicker")
    pre = {"description": f"NaveGo {IMUS[key]} synthetic IMU (the generator's figures)",
           "gyro": {"model": IMUS[key], "source": "NaveGo synthetic-data imu struct", "range_dps": 450.0,
                    "bias_turn_on_dps": math.degrees(gb), "bias_instability_dph": 0.0,
                    "noise_density_dps_rthz": math.degrees(arw),
                    "rate_random_walk_dph_rth": math.degrees(k_g) * 3600.0 * 60.0,
                    "g_sensitivity_dps_per_g": 0.0, "bias_tempco_dps_per_k": 0.0, **common},
           "accel": {"model": IMUS[key], "source": "NaveGo synthetic-data imu struct", "range_g": 18.0,
                     "bias_turn_on_mg": ab / g0 * 1e3, "bias_instability_ug": 0.0,
                     "vrw_ug_rthz": vrw / g0 * 1e6, "accel_random_walk_ug_rth": k_a / g0 * 1e6 * 60.0,
                     "bias_tempco_ug_per_k": 0.0, **common},
           "thermal": {"warmup_rise_k": 0.0, "warmup_tau_s": 300.0, "module_offset_k": 0.0}}
    path.write_bytes(tomli_w.dumps(pre).encode())
    return path


def first_seconds(data: dict, t_end: float) -> dict:
    """The data set cut to its first ``t_end`` s: IMU rows, GNSS fixes and reference."""
    cut = dict(data)
    n = int(np.searchsorted(data["imu_t"], t_end + 1e-6))
    for k in list(cut):
        if k.startswith(("imu1_wb", "imu1_fb", "imu2_wb", "imu2_fb")) or k == "imu_t":
            cut[k] = data[k][:n]
    g = data["gnss_t"] <= t_end
    for k in ("gnss_t", "gnss_lat", "gnss_lon", "gnss_h", "gnss_vel"):
        cut[k] = data[k][g]
    r = data["ref_t"] <= t_end
    for k in ("ref_t", "ref_lat", "ref_lon", "ref_h", "ref_roll", "ref_pitch", "ref_yaw", "ref_vel"):
        cut[k] = data[k][r]
    return cut


def realization(d: dict, r: int, n: int) -> dict:
    """The data set with its GNSS noise re-drawn: realization ``r`` of ``n`` (0: the data as
    they are). NaveGo's GNSS errors (fix − reference at the fix times, position in lat/lon
    radians and metres, velocity in m/s) are white (lag-1..20 correlations within ±0.07);
    realization r adds to the reference the same errors shifted circularly by r·m/n of the m
    fixes: the data's own noise, met by other parts of the trajectory. The IMU's errors stay
    as they are (the set has no error-free IMU to draw them anew)."""
    if r == 0:
        return d
    out = dict(d)
    tg, tr = d["gnss_t"], d["ref_t"]
    shift = int(round(r * tg.size / n))
    for k, ref in (("gnss_lat", "ref_lat"), ("gnss_lon", "ref_lon"), ("gnss_h", "ref_h")):
        base = np.interp(tg, tr, d[ref])
        out[k] = base + np.roll(d[k] - base, shift)
    base = np.column_stack([np.interp(tg, tr, d["ref_vel"][:, j]) for j in range(3)])
    out["gnss_vel"] = base + np.roll(d["gnss_vel"] - base, shift, axis=0)
    return out


def _gap(gap) -> tuple[float, float] | None:
    """The GNSS gap (start, end) s of ``gap``: False → none, True → :data:`GAP`, or a
    (start, end) pair as given."""
    if gap is True:
        return GAP
    if gap is False or gap is None:
        return None
    a, b = gap
    return float(a), float(b)


def _gnss_rows(d, t_imu, gap):
    """Indices of the epochs of the GNSS fixes (fix time = epoch end time) and the fixes;
    ``gap`` as :func:`_gap` takes it (the fixes in it are left out)."""
    tg = d["gnss_t"]
    g = _gap(gap)
    keep = ~((tg >= g[0]) & (tg < g[1])) if g else np.ones(tg.size, bool)
    keep &= (tg > 0.0) & (tg <= t_imu[-1] + 1e-6)
    k = np.searchsorted(t_imu, tg[keep] - 1e-6)
    return k, keep


def run_redins(d, key: str, work: Path, *, given: bool, gap):
    """redins nav on the generic log of this IMU; returns (nav DataFrame, wall s, report)."""
    import tomli_w

    from redins.cli.nav import run_nav

    t = d["imu_t"]
    m = t.size
    cols = {"t": np.concatenate(([0.0], t))}
    for j in range(3):
        cols[f"gyro_{j + 1}"] = np.concatenate(([np.nan], d[f"{key}_wb"][:, j].astype(float)))
        cols[f"accel_{j + 1}"] = np.concatenate(([np.nan], d[f"{key}_fb"][:, j].astype(float)))
    k, keep = _gnss_rows(d, t, gap)
    for c, v in (("gnss_lat", np.degrees(d["gnss_lat"])), ("gnss_lon", np.degrees(d["gnss_lon"])),
                 ("gnss_alt", d["gnss_h"]), ("gnss_vn", d["gnss_vel"][:, 0]), ("gnss_ve", d["gnss_vel"][:, 1]),
                 ("gnss_vd", d["gnss_vel"][:, 2])):
        col = np.full(m + 1, np.nan)
        col[k + 1] = v[keep]
        cols[c] = col
    log = work / f"{key}.parquet"
    pd.DataFrame(cols).to_parquet(log)
    r0 = d["ref0"]
    err = np.degrees(d[f"{key}_ini_align_err"])
    side = {"initial": {"lat": math.degrees(r0[1]), "lon": math.degrees(r0[2]), "alt": float(r0[3]),
                        "vn": float(r0[4]), "ve": float(r0[5]), "vd": float(r0[6]),
                        "roll": math.degrees(r0[7]), "pitch": math.degrees(r0[8]), "heading": math.degrees(r0[9]),
                        "sigma_roll": float(err[0]), "sigma_pitch": float(err[1]), "sigma_heading": float(err[2])},
            "nav": {"preset": str(_preset_toml(d, key, work / f"{key}-preset.toml")), "fdi": False}}
    if given:
        s = d["gnss_stdm"]
        side["gnss"] = {"sigma_h_m": float(s[0]), "sigma_v_m": float(s[2]), "sigma_vel_mps": float(d["gnss_stdv"][0])}
    (work / f"{key}.toml").write_bytes(tomli_w.dumps(side).encode())
    out = work / f"{key}.nav.parquet"
    rep: dict = {}
    t0, c0 = time.perf_counter(), time.process_time()
    run_nav(log, out, report=rep)
    wall = time.perf_counter() - t0
    rep["cpu_s"] = time.process_time() - c0
    nav = pd.read_parquet(out)
    return nav.set_index("t"), wall, rep


PYINS_SAMPLES = "increments"
"""How pyins is given the IMU (part of its cache key). NaveGo's samples are the mean rate and
specific force over the interval that ends at their time tag: ``gyro_gen_delta.m`` differences
the reference's DCMs backwards (sample k from k−1 to k) and ``acc_gen.m`` its velocities
(``diff(ref.vel)`` with a leading zero row). redins's chain takes a sample that way. pyins's
``"rate"`` type takes samples as instantaneous values, linear in between: on these data that
is half a sample (5 ms) late, which in the car's turns costs pyins heading and drift
(docs/ekf.md, "How the samples are meant"). So pyins gets them as its ``"increment"`` type:
sample × interval."""


def increment_frame(t, w, f) -> pd.DataFrame:
    """IMU samples at times ``t`` (s), rates ``w`` (rad/s) and specific forces ``f`` (m/s²),
    each the mean over the interval that ends at its time, as pyins ``"increment"`` readings
    (rad, m/s): row k ≥ 1 is sample k × (t_k − t_{k−1}). Row 0 is the "before" sample pyins
    asks of increment sensors (it enters only the first coning and sculling terms): sample 0
    × the first interval."""
    dt = np.diff(t)
    dt = np.concatenate((dt[:1], dt))[:, None]
    cols = {}
    for name, x in (("gyro", w), ("accel", f)):
        x = np.asarray(x, float) * dt
        cols.update({f"{name}_{a}": x[:, i] for i, a in enumerate("xyz")})
    return pd.DataFrame(cols, index=np.asarray(t, float))


def pyins_increments(d, key: str) -> pd.DataFrame:
    """The IMU of ``key`` as pyins ``"increment"`` readings (:func:`increment_frame`): row k
    (time ``imu_t[k]``) is sample k × its 10 ms epoch (:data:`PYINS_SAMPLES`), after a first
    row at t = 0, the initial epoch, repeating the first."""
    t = np.concatenate(([0.0], d["imu_t"]))
    w = np.vstack([d[f"{key}_wb"][:1], d[f"{key}_wb"]])
    f = np.vstack([d[f"{key}_fb"][:1], d[f"{key}_fb"]])
    return increment_frame(t, w, f)


def run_pyins(d, key: str, *, gap):
    """pyins run_feedback_filter on the same IMU epochs and fixes; (trajectory, wall s)."""
    from pyins import filters, inertial_sensor, measurements, strapdown

    imu = pyins_increments(d, key)
    k, keep = _gnss_rows(d, d["imu_t"], gap)
    tg = d["gnss_t"][keep]
    pos = pd.DataFrame({"lat": np.degrees(d["gnss_lat"][keep]), "lon": np.degrees(d["gnss_lon"][keep]),
                        "alt": d["gnss_h"][keep]}, index=tg)
    vel = pd.DataFrame({"VN": d["gnss_vel"][keep, 0], "VE": d["gnss_vel"][keep, 1], "VD": d["gnss_vel"][keep, 2]},
                       index=tg)
    r0 = d["ref0"]
    init = pd.Series({"lat": math.degrees(r0[1]), "lon": math.degrees(r0[2]), "alt": r0[3], "VN": r0[4],
                      "VE": r0[5], "VD": r0[6], "roll": math.degrees(r0[7]), "pitch": math.degrees(r0[8]),
                      "heading": math.degrees(r0[9]) % 360.0}, name=0.0)
    tau_g, tau_a = float(d[f"{key}_gb_corr"][0]), float(d[f"{key}_ab_corr"][0])
    gyro = inertial_sensor.EstimationModel(bias_sd=d[f"{key}_gb_sta"], noise=d[f"{key}_arw"],
                                           bias_walk=d[f"{key}_gb_dyn"] * math.sqrt(2.0 / tau_g))
    accel = inertial_sensor.EstimationModel(bias_sd=d[f"{key}_ab_sta"], noise=d[f"{key}_vrw"],
                                            bias_walk=d[f"{key}_ab_dyn"] * math.sqrt(2.0 / tau_a))
    err = np.degrees(d[f"{key}_ini_align_err"])
    t0, c0 = time.perf_counter(), time.process_time()
    inc = strapdown.compute_increments_from_imu(imu, "increment")
    res = filters.run_feedback_filter(
        init, 5.0, 0.1, float(err[0]), float(err[2]), inc, gyro, accel,
        measurements=[measurements.Position(pos, d["gnss_stdm"].astype(float)),
                      measurements.NedVelocity(vel, float(d["gnss_stdv"][0]))])
    wall = time.perf_counter() - t0
    run_pyins.cpu_s = time.process_time() - c0
    return res.trajectory, wall


def score(traj: pd.DataFrame, d, *, vel_cols, gap) -> dict:
    """Errors against the reference at its 10 Hz times (t ≥ T_SCORE); with a gap
    (:func:`_gap`), ``gap_drift``: the horizontal error (m) at the reference time nearest
    its end -- the epoch of the first fix back, after that fix's update (what one fix leaves
    of the drift) -- and ``gap_drift_before_fix``: at the last reference time before the
    end, before any fix back (the drift itself; docs/ekf.md)."""
    from redins.core import earth

    tr = d["ref_t"]
    sel = tr >= T_SCORE
    tr = tr[sel]
    idx = traj.index.to_numpy()
    j = np.clip(np.searchsorted(idx, tr - 1e-6), 0, idx.size - 1)
    row = traj.iloc[j]
    lat_r, lon_r, h_r = d["ref_lat"][sel], d["ref_lon"][sel], d["ref_h"][sel]
    rm, rn = earth.radii_array(lat_r)
    e_n = (np.radians(row["lat"].to_numpy()) - lat_r) * (rm + h_r)
    e_e = (np.radians(row["lon"].to_numpy()) - lon_r) * (rn + h_r) * np.cos(lat_r)
    e_d = -(row["alt"].to_numpy() - h_r)
    ev = row[list(vel_cols)].to_numpy() - d["ref_vel"][sel]
    att = np.column_stack([row["roll"], row["pitch"], row["heading"]]) - np.degrees(
        np.column_stack([d["ref_roll"][sel], d["ref_pitch"][sel], d["ref_yaw"][sel]]))
    att = (att + 180.0) % 360.0 - 180.0
    rms = lambda x: float(np.sqrt(np.mean(np.square(x))))  # noqa: E731
    out = {"pos": [rms(e_n), rms(e_e), rms(e_d)], "vel": [rms(ev[:, i]) for i in range(3)],
           "att": [rms(att[:, i]) for i in range(3)]}
    if _gap(gap):
        k = int(np.argmin(np.abs(tr - _gap(gap)[1])))
        out["gap_drift"] = float(math.hypot(e_n[k], e_e[k]))
        k = int(np.flatnonzero(tr < _gap(gap)[1] - 1e-6)[-1])
        out["gap_drift_before_fix"] = float(math.hypot(e_n[k], e_e[k]))
    return out


def pyins_scores(d, key: str, gap, cache: Path | None = None, real: tuple[int, int] = (0, 1)) -> dict:
    """pyins's scores on this IMU (with or without a gap, :func:`_gap`): {score, wall, cpu,
    when, load, version}, from ``cache`` (JSON) when it holds them for this pyins version,
    this data file and this gap, else run (and stored there). pyins does not change between
    redins commits, so its minutes need not be spent on every run of the benchmark; the
    table says when its figures were measured. The key of the default gap is ``gap`` (as
    before the placements), of another ``gap@START-END``; ``real`` = (r, n): the data are
    :func:`realization` r of n (key suffix ``~r/n`` where r > 0)."""
    import hashlib
    import json
    import os
    from importlib.metadata import version

    g = _gap(gap)
    tag = "full" if g is None else "gap" if g == GAP else f"gap@{g[0]:g}-{g[1]:g}"
    if real[0] > 0:
        tag += f"~{real[0]}/{real[1]}"
    ident = f"{key}:{tag}:python-ins {version('python-ins')}:{PYINS_SAMPLES}:" \
            f"{hashlib.sha256(DATA.read_bytes()).hexdigest()[:16]}"
    store = json.loads(cache.read_text()) if cache is not None and cache.exists() else {}
    if ident in store:
        return store[ident]
    load0 = os.getloadavg()[0]
    tr, wall = run_pyins(d, key, gap=gap)
    res = {"score": score(tr, d, vel_cols=("VN", "VE", "VD"), gap=gap), "wall": wall, "cpu": run_pyins.cpu_s,
           "when": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "load": [load0, os.getloadavg()[0]],
           "version": version("python-ins")}
    if cache is not None:
        import fcntl

        with open(cache.with_suffix(".lock"), "w") as lock:  # the pieces may run in parallel
            fcntl.flock(lock, fcntl.LOCK_EX)
            store = json.loads(cache.read_text()) if cache.exists() else {}
            store[ident] = res
            cache.write_text(json.dumps(store, indent=1))
    return res


def _cache_note(cache: Path | None) -> str:
    """A sentence saying when the pyins figures of ``cache`` were measured."""
    import json

    if cache is None or not cache.exists():
        return ""
    runs = json.loads(cache.read_text()).values()
    when = sorted({r["when"] for r in runs})
    loads = [x for r in runs for x in r["load"]]
    return (f"\npyins's figures (scores, wall and CPU time) are from its runs of {', '.join(when)} (`--pyins-cache`, "
            f"load average {min(loads):.1f}-{max(loads):.1f} then); redins was run now.\n")


def run_part(part: str, key: str, cache: Path | None = None) -> dict:
    """One piece of the benchmark (for running the pieces in parallel processes):
    ``pyins`` / ``pyins-gap`` (scores, wall s) or ``redins`` (both cases, with and without
    the gap)."""
    d = dict(np.load(DATA))
    if part.startswith("pyins"):
        return pyins_scores(d, key, part.endswith("gap"), cache)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        run_redins(d, key, work, given=True, gap=False)  # warm-up (compilation, imports)
        for case, given in (("noise given", True), ("nothing given", False)):
            nav, w_r, rep = run_redins(d, key, work, given=given, gap=False)
            navg, _, _ = run_redins(d, key, work, given=given, gap=True)
            out[case] = {"score": score(nav, d, vel_cols=("vn", "ve", "vd"), gap=False),
                         "gap": score(navg, d, vel_cols=("vn", "ve", "vd"), gap=True), "wall": w_r,
                         "cpu": rep["cpu_s"],
                         "aid": dict({r["aid"]: r for r in rep["aids"]}["gnss_pos"],
                                     latency=rep.get("gnss_vel_latency"))}
    return out


def combine(parts: dict) -> list:
    """Report rows from the pieces: parts[(part, key)] as returned by :func:`run_part`."""
    rows = []
    for key in IMUS:
        py, pyg, rd = parts[("pyins", key)], parts[("pyins-gap", key)], parts[("redins", key)]
        for case in ("noise given", "nothing given"):
            r = rd[case]
            rows.append((IMUS[key], case, r["score"], r["gap"], r["wall"], py["score"], pyg["score"], py["wall"],
                         r["aid"], r.get("cpu"), py.get("cpu")))
    return rows


def placement_rows(d, key: str, starts, cache: Path | None, gap_len: float = GAP[1] - GAP[0]) -> list:
    """The gap's drift (m) of both filters with the gap at each start of ``starts`` (s):
    [(start, redins noise given, redins nothing given, pyins)], each a pair (at the gap's
    end after the first fix back, before it: ``gap_drift``, ``gap_drift_before_fix`` of
    :func:`score`; pyins's second NaN where its cached score predates it), same inputs and
    scoring as the default rows (pyins through ``cache``: one run of minutes per placement
    not in it)."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for a in starts:
            g = (float(a), float(a) + gap_len)
            r = [score(run_redins(d, key, work, given=given, gap=g)[0], d, vel_cols=("vn", "ve", "vd"), gap=g)
                 for given in (True, False)]
            p = pyins_scores(d, key, g, cache)["score"]
            rows.append((g[0], *((x["gap_drift"], x.get("gap_drift_before_fix", math.nan)) for x in (*r, p))))
    return rows


def _placement_report(key: str, rows, gap_len: float = GAP[1] - GAP[0]) -> str:
    """The per-placement table of :func:`placement_rows` with the means and their ratio."""
    v = np.array([[x for pair in r[1:] for x in pair] for r in rows])  # (n, 6): given, nothing, pyins × 2
    m = v.mean(axis=0)
    sd = v.std(axis=0, ddof=1) if len(rows) > 1 else np.zeros(6)

    def f(x):
        return "-" if math.isnan(x) else f"{x:.2f}"

    lines = ["", f"{IMUS[key]}: the {gap_len:.0f} s gap at {len(rows)} placements (`--placements`; noise given "
             "to pyins always, to redins or not as above), horizontal error, m, at the gap's end after the first "
             "fix back (the default rows' \"gap drift\") and, in brackets, at the last reference time before it "
             "(the drift before any fix; '-': pyins's cached score predates it):", "",
             "| gap s | redins noise given | redins nothing given | pyins | redins / pyins after the fix (given / "
             "nothing given) |", "|---|---|---|---|---|"]
    for a, *pairs in rows:
        py = pairs[2][0]
        lines.append(f"| {a:.0f}-{a + gap_len:.0f} | " + " | ".join(f"{f(x)} ({f(y)})" for x, y in pairs)
                     + f" | {pairs[0][0] / py:.2f}× / {pairs[1][0] / py:.2f}× |")
    lines.append(f"| mean over the {len(rows)} placements (before the fix); sd after | "
                 + " | ".join(f"{f(m[i])} ({f(m[i + 1])}); sd {f(sd[i])}" for i in (0, 2, 4))
                 + f" | ratio of means {m[0] / m[4]:.2f}× / {m[2] / m[4]:.2f}× |")
    return "\n".join(lines) + "\n"


def realization_rows(d0, n: int, cache: Path | None, keys=tuple(IMUS)) -> dict:
    """Both filters on ``n`` GNSS-noise realizations (:func:`realization`; 0 = the data as
    they are): {key: [(heading RMS °, gap drift m after the first fix back and before it,
    max-axis position RMS m) of redins noise given, redins nothing given, pyins] per
    realization}, full runs and the default gap, scored as the default rows (pyins through
    ``cache``: two runs of minutes per realization not in it)."""
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for key in keys:
            out[key] = []
            for r in range(n):
                d = realization(d0, r, n)
                row = []
                for given in (True, False):
                    s = score(run_redins(d, key, work, given=given, gap=False)[0], d, vel_cols=("vn", "ve", "vd"),
                              gap=False)
                    sg = score(run_redins(d, key, work, given=given, gap=True)[0], d, vel_cols=("vn", "ve", "vd"),
                               gap=True)
                    row.append((s["att"][2], sg["gap_drift"], sg["gap_drift_before_fix"], max(s["pos"])))
                p = pyins_scores(d, key, False, cache, (r, n))["score"]
                pg = pyins_scores(d, key, True, cache, (r, n))["score"]
                row.append((p["att"][2], pg["gap_drift"], pg.get("gap_drift_before_fix", math.nan), max(p["pos"])))
                out[key].append(row)
    return out


def _realization_report(rows: dict) -> str:
    """The realizations' table of :func:`realization_rows`: per IMU and figure each filter's
    mean (standard error) and median over the realizations, the ratios of the means and of
    the medians, the mean of the paired differences redins − pyins (standard error) and in
    how many realizations redins's figure is the smaller or equal one."""
    lines = []
    for key, rs in rows.items():
        v = np.array(rs)  # (n, 3 filters, 4 figures)
        n = v.shape[0]
        lines += ["", f"{IMUS[key]}: {n} GNSS-noise realizations (`--realizations {n}`: the data's own GNSS "
                  "errors shifted circularly along the fixes, realization 0 the data as they are; the IMU's "
                  "errors as they are). Mean (standard error) and median over them; redins given / nothing given "
                  "against pyins:", "",
                  "| figure | redins noise given | redins nothing given | pyins | ratio of means | ratio of medians "
                  "| paired difference redins − pyins, mean (s.e.) | redins ≤ pyins in |", "|---|---|---|---|---|---|---|---|"]
        for j, (name, unit) in enumerate((("heading RMS", "°"), ("gap drift after the first fix back", "m"),
                                          ("gap drift before it", "m"), ("position RMS, max axis", "m"))):
            x = v[:, :, j]
            if np.isnan(x).any():
                continue
            m, med = x.mean(axis=0), np.median(x, axis=0)
            se = x.std(axis=0, ddof=1) / math.sqrt(n)
            dif = x[:, :2] - x[:, 2:3]
            dm, dse = dif.mean(axis=0), dif.std(axis=0, ddof=1) / math.sqrt(n)
            wins = (dif <= 0.0).sum(axis=0)
            lines.append(f"| {name}, {unit} | " + " | ".join(f"{m[i]:.3f} ({se[i]:.3f}); median {med[i]:.3f}"
                                                               for i in range(3))
                         + f" | {m[0] / m[2]:.3f}× / {m[1] / m[2]:.3f}× | {med[0] / med[2]:.3f}× / {med[1] / med[2]:.3f}× | "
                         + " / ".join(f"{dm[i]:+.3f} ({dse[i]:.3f})" for i in range(2))
                         + f" | {wins[0]} / {wins[1]} of {n} |")
        lines.append("")
        lines.append("Per realization (heading ° / gap drift after the fix m; redins given, nothing given, pyins): "
                     + "; ".join(f"{r}: " + ", ".join(f"{x[0]:.3f}/{x[1]:.2f}" for x in rs[r]) for r in range(n)) + ".")
    return "\n".join(lines) + "\n"


def _starts(text: str | None, default) -> tuple | None:
    """``--placements`` as given: None (not given), the default list, or a comma list (s)."""
    if text is None:
        return None
    if text == "default":
        return tuple(default)
    try:
        return tuple(float(x) for x in text.split(","))
    except ValueError:
        raise SystemExit(f"error: --placements takes comma-separated start times in s, not {text!r}") from None


def main(argv=None) -> str:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="BENCHMARKS.md to update (section replaced)")
    ap.add_argument("--jobs", type=int, default=1, help="run the pieces in this many processes")
    ap.add_argument("--pyins-cache", type=Path, default=None,
                    help="JSON file of pyins's scores (per IMU, pyins version and data file): reused when "
                         "present, written after a run (pyins takes minutes; redins is always re-run)")
    ap.add_argument("--placements", nargs="?", const="default", default=None,
                    help="also move the 60 s gap over these starts (s, comma-separated; alone: "
                         f"{', '.join(f'{x:g}' for x in PLACEMENTS)}) for the ADIS16488 and add the per-placement "
                         "drift of both filters (a pyins run of minutes per placement not in --pyins-cache)")
    ap.add_argument("--realizations", type=int, default=0,
                    help="also run both IMUs, both filters, full and with the default gap, on this many GNSS-noise "
                         "realizations (the data's own errors shifted along the fixes; 0 = the data as they are) "
                         "and add their means (two pyins runs of minutes per realization not in --pyins-cache)")
    args = ap.parse_args(argv)
    starts = _starts(args.placements, PLACEMENTS)
    if args.realizations < 0 or args.realizations == 1:
        raise SystemExit(f"error: --realizations takes 0 (none) or at least 2, not {args.realizations}")
    if args.jobs > 1:
        from concurrent.futures import ProcessPoolExecutor

        jobs = [(p, k) for k in IMUS for p in ("pyins", "pyins-gap", "redins")]
        with ProcessPoolExecutor(args.jobs) as ex:
            res = dict(zip(jobs, ex.map(run_part, *zip(*jobs), [args.pyins_cache] * len(jobs))))
        text = (_report(combine(res)) + _placements_text(starts, args.pyins_cache)
                + _realizations_text(args.realizations, args.pyins_cache) + _cache_note(args.pyins_cache))
        print(text)
        if args.out is not None:
            _write_section(args.out, text)
        return text
    d = dict(np.load(DATA))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        # one warm-up of both (numba compilation and imports are not the filters' time)
        run_redins(d, "imu2", work, given=True, gap=False)
        import sys

        def note(msg):
            print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)

        for key in IMUS:
            note(f"{IMUS[key]}: pyins")
            py = pyins_scores(d, key, False, args.pyins_cache)
            s_py, w_py, c_py = py["score"], py["wall"], py["cpu"]
            note(f"{IMUS[key]}: pyins took {w_py:.1f} s ({py['when']}); with the gap")
            s_pyg = pyins_scores(d, key, True, args.pyins_cache)["score"]
            for case, given in (("noise given", True), ("nothing given", False)):
                note(f"{IMUS[key]}: redins, {case}")
                nav, w_r, rep = run_redins(d, key, work, given=given, gap=False)
                note(f"{IMUS[key]}: redins took {w_r:.2f} s")
                s_r = score(nav, d, vel_cols=("vn", "ve", "vd"), gap=False)
                navg, _, _ = run_redins(d, key, work, given=given, gap=True)
                s_rg = score(navg, d, vel_cols=("vn", "ve", "vd"), gap=True)
                aid = dict({r["aid"]: r for r in rep["aids"]}["gnss_pos"], latency=rep.get("gnss_vel_latency"))
                rows.append((IMUS[key], case, s_r, s_rg, w_r, s_py, s_pyg, w_py, aid, rep.get("cpu_s"), c_py))
    text = (_report(rows) + _placements_text(starts, args.pyins_cache)
            + _realizations_text(args.realizations, args.pyins_cache) + _cache_note(args.pyins_cache))
    print(text)
    if args.out is not None:
        _write_section(args.out, text)
    return text


def _placements_text(starts, cache: Path | None, key: str = "imu2") -> str:
    """The placements' table (empty without ``--placements``)."""
    if not starts:
        return ""
    return _placement_report(key, placement_rows(dict(np.load(DATA)), key, starts, cache))


def _realizations_text(n: int, cache: Path | None) -> str:
    """The realizations' table (empty without ``--realizations``)."""
    if n < 2:
        return ""
    return _realization_report(realization_rows(dict(np.load(DATA)), n, cache))


def _fmt(v, n=2):
    return "/".join(f"{x:.{n}f}" for x in v)


def _report(rows) -> str:
    cpu = platform.processor() or platform.machine()
    try:
        cpu = next(l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name"))
    except (OSError, StopIteration):
        pass
    lines = [
        "## Foreign data: redins against pyins (`make bench-foreign`)",
        "",
        f"`python bench/foreign.py --out BENCHMARKS.md`, {time.strftime('%d %b %Y %H:%M UTC', time.gmtime())}, "
        f"{cpu}, {platform.python_version()}. Data: NaveGo's synthetic set (`bench/data/SOURCE.md`), "
        "scored against NaveGo's reference at 10 Hz from 5 s on; gap = GNSS removed 200-260 s, horizontal "
        "error at its end (the epoch of the first fix back, after its update). pyins (python-ins 1.0.1, `run_feedback_filter`, default 0.1 s covariance step; each IMU sample given as "
        "its increment over the interval that ends at its time, as NaveGo makes it and redins reads it) is "
        "always given the true GNSS noise; redins is given it (sidecar `[gnss]`) or not (estimated from the "
        "innovations). Both use the generator's IMU figures and start from the reference with the same 1σ.",
        "",
        "| IMU | redins case | pos RMS N/E/D m (redins / pyins) | vel RMS N/E/D m/s (redins / pyins) | "
        "roll/pitch/heading RMS ° (redins / pyins) | gap drift m (redins / pyins) | wall (CPU) s (redins / pyins) | "
        "redins GNSS noise (and velocity latency) used |",
        "|---|---|---|---|---|---|---|---|",
    ]
    def t(w, c):
        return f"{w:.2f}" + (f" ({c:.2f})" if c is not None else "")

    for imu, case, s_r, s_rg, w_r, s_py, s_pyg, w_py, aid, c_r, c_py in rows:
        lines.append(f"| {imu} | {case} | {_fmt(s_r['pos'])} / {_fmt(s_py['pos'])} | {_fmt(s_r['vel'], 3)} / "
                     f"{_fmt(s_py['vel'], 3)} | {_fmt(s_r['att'])} / {_fmt(s_py['att'])} | "
                     f"{s_rg['gap_drift']:.1f} / {s_pyg['gap_drift']:.1f} | {t(w_r, c_r)} / {t(w_py, c_py)} | "
                     f"{aid['sigma']} ({aid['source']}; {aid['rejects']} of {aid['updates'] + aid['rejects']} "
                     f"rejected){_latency_words(aid.get('latency'))} |")
    lines += ["", "Goals (issue 18): position RMS ≤ 1.1× pyins's with the noise given, ≤ 1.5× without; heading "
              "RMS and gap drift ≤ pyins's; ≥ 10× faster. Ratios (redins / pyins, per axis max):", ""]
    for imu, case, s_r, s_rg, w_r, s_py, s_pyg, w_py, _, c_r, c_py in rows:
        pr = max(a / b for a, b in zip(s_r["pos"], s_py["pos"]))
        lines.append(f"* {imu}, {case}: position {pr:.2f}×, heading {s_r['att'][2] / s_py['att'][2]:.2f}×, "
                     f"gap drift {s_rg['gap_drift'] / s_pyg['gap_drift']:.2f}×, speed {w_py / w_r:.1f}× faster (wall)"
                     + (f", {c_py / c_r:.1f}× (CPU)" if c_r and c_py else ""))
    return "\n".join(lines) + "\n"


def _latency_words(lat) -> str:
    """``redins nav``'s GNSS velocity latency for the noise column ('' without one)."""
    if not lat:
        return ""
    return f"; velocity latency {lat['s']:.3g} s ({lat['source']})"


def _write_section(path: Path, text: str) -> None:
    _write_section_named(path, "## Foreign data: redins against pyins", text)


def _write_section_named(path: Path, head: str, text: str) -> None:
    """Replace the section of BENCHMARKS.md that starts with ``head`` (or append it)."""
    old = path.read_text() if path.exists() else ""
    if head in old:
        a = old.index(head)
        b = old.find("\n## ", a + len(head))
        old = old[:a] + old[b + 1:] if b >= 0 else old[:a]
    path.write_text(old.rstrip("\n") + "\n\n" + text)


if __name__ == "__main__":
    main()
