"""``redins nav``: run the navigation chain on a generic sensor log."""

from __future__ import annotations

import math
from pathlib import Path

import click

from redins.cli.options import geometry_options, initial_state_options


MAX_GAP_S = 1.0
"""Default largest step of a log's time column integrated over, s (``redins nav --max-gap``)."""


def time_gaps(t, max_gap_s: float):
    """Row indices k whose step t[k] − t[k−1] exceeds ``max_gap_s`` (and 50 median steps):
    the chain is not integrated across them."""
    import numpy as np

    from redins.core.median import median

    dt = np.diff(t)
    lim = max(float(max_gap_s), 50.0 * float(median(dt))) if dt.size else float(max_gap_s)
    return (np.flatnonzero(dt > lim) + 1).tolist()


class _Discard:
    """A table writer that keeps nothing (the passes before the one written)."""

    def write(self, cols) -> None:
        pass


def run_nav(log_path: Path, out: Path, sidecar: Path | None = None,
            overrides: dict | None = None, aids: tuple[str, ...] | None = None,
            block: int = 60_000, nav_options: dict | None = None, report: dict | None = None,
            mapping: Path | None = None, max_gap_s: float = MAX_GAP_S):
    """Read a log, run the chain block by block, write the output table.

    ``mapping``: column-mapping TOML of a CSV/Parquet of another layout (default:
    ``LOG.mapping.toml`` next to the log when it exists). ``report``: a dict filled with
    what the summary prints (preset, aids with their counts, noise and its source).
    The table is streamed block by block (memory stays flat for long logs). A step of the
    time column beyond ``max_gap_s`` (:func:`time_gaps`) is never integrated over: the
    chain is restarted after it from the last solution (the row after the gap is the new
    initial epoch, no output row), and the SensorLog's ``time_gaps`` says so. Where an
    aid's noise is estimated from the innovations (nobody gave it) the log is navigated
    twice (``ChainConfig.noise_passes``): the second pass, the one written, starts the
    estimator at the first pass's final estimate; where a GNSS axis's mean estimate exceeds
    its median-matched one by ``adapt_median_ratio`` (a lasting state error read as noise,
    :func:`~redins.nav.chain.second_pass_noise`) that axis is median-matched from then on,
    in a second pass written nowhere and a third written. Returns (number of epochs written, the
    last epoch's values by column, the SensorLog)."""
    import numpy as np

    from redins.nav.chain import ChainConfig, EpochBlock, NavChain, initial_from_degrees, second_pass_noise
    from redins.io.logio import TableWriter, initial_from_sidecar, nav_columns, read_log

    mapped = mapping is not None or Path(log_path).with_suffix(".mapping.toml").exists()
    if Path(log_path).suffix.lower() in (".csv", ".parquet") and not mapped:
        log = read_log(log_path, sidecar, overrides)
    else:  # autopilot logs (ULog, DataFlash), mapped layouts: converted by the readers
        from redins.nav.reallog import load_any_log

        extra = {"mapping": Path(mapping)} if mapping is not None else {}
        log, _ref = load_any_log(log_path, sidecar, overrides, **extra)
    ini = initial_from_sidecar(log.sidecar, log.path.with_suffix(".toml") if sidecar is None else sidecar)
    if (nav_options or {}).get("unit_checks", True) is not False:
        from redins.nav.sanity import check_units

        check_units(log, lat0=ini.lat)
    year, year_src = _magnetic_date(log, nav_options)
    start = _initial_attitude(log, ini, year)
    roll, pitch, heading = start["roll"], start["pitch"], start["heading"]
    vel = start.get("vel", [ini.vn, ini.ve, ini.vd])
    init = initial_from_degrees(log.t[0], ini.lat, ini.lon, ini.alt, vel, roll, pitch, heading)
    noise, noise_src = log.sidecar.noise_options()
    given = {k: v for k, v in (nav_options or {}).items() if v is not None and k != "unit_checks"}
    noise_src.update({k: "option --" + k.replace("_", "-") for k in given if k in _NOISE_OPTIONS})
    given.pop("date", None)
    opts = {**_source_resolutions(log.sidecar), **log.sidecar.nav.model_dump(), **noise, **given,
            "noise_source": noise_src, "decimal_year": year}
    latency = _gnss_vel_latency(log, opts, noise_src)
    if latency is not None:
        opts["gnss_vel_latency_s"] = latency["s"]
    if start.get("imu"):
        opts["start_imu"] = _start_imu_option(start["imu"], opts.get("preset"))
    from redins.core.config import validate

    if aids is not None:  # --aid replaces the sidecar's [nav] aids
        opts["aids"] = aids
    cfg = validate(ChainConfig, opts, f"{log.path.with_suffix('.toml')} [nav] / options")
    dt_all = np.diff(log.t)
    gaps = time_gaps(log.t, max_gap_s)
    # segments of rows [s, e]: row s is the segment's initial epoch, rows s+1..e are integrated
    starts = [0] + gaps
    ends = [g - 1 for g in gaps] + [log.t.shape[0] - 1]
    log.time_gaps = [f"time gap of {log.t[g] - log.t[g - 1]:.6g} s at t = {log.t[g - 1]:.6g} s (row {g}): not "
                     f"integrated across; the chain restarted after it from the last solution" for g in gaps]
    def navigate(cfg, writer, probe=False):
        """Every segment through its own chain; (epochs written, last row, chains, whether
        the filter estimates some aid's noise). ``probe``: a possible first pass, decided at
        the first block: when the filter estimates no aid's noise this is the only pass
        (written to ``writer``), else a first pass written nowhere."""
        n_out, chains, last = 0, [], {}
        estimating = False
        init = init0
        for s0, e0 in zip(starts, ends):
            if s0 > 0:
                if not last:  # a segment of one row before: nothing integrated yet
                    last = {"lat": ini.lat, "lon": ini.lon, "alt": ini.alt, "vn": ini.vn, "ve": ini.ve,
                            "vd": ini.vd, "roll": roll, "pitch": pitch, "heading": heading}
                init = initial_from_degrees(log.t[s0], float(last["lat"]), float(last["lon"]), float(last["alt"]),
                                            [float(last["vn"]), float(last["ve"]), float(last["vd"])],
                                            float(last["roll"]), float(last["pitch"]), float(last["heading"]))
            if e0 <= s0:
                continue
            chain = NavChain(log.h_gyro, log.h_accel, log.mount, init, cfg,
                             att_sigma=start.get("sigma") if s0 == 0 else None)
            chains.append(chain)
            for a in range(s0, e0, block):
                b = min(e0, a + block)
                rows = slice(a + 1, b + 1)
                blk = EpochBlock(log.t[rows], dt_all[a:b], log.gyro[rows], log.accel[rows],
                                 {k: v[rows] for k, v in log.aux.items()})
                res = chain.process(blk)
                if probe and len(chains) == 1 and a == s0:
                    est = chain.noise_estimate()
                    estimating = est is not None and bool(est[0])
                    if estimating:
                        writer = _Discard()
                cols = nav_columns(res.t, res.nav, res.extra)
                writer.write(cols)
                n_out += len(cols["t"])
                last = {k: v[-1] for k, v in cols.items()}
        return n_out, last, chains, estimating

    init0 = init
    with TableWriter(out) as writer:  # opened first: an interrupt in either pass leaves `out` as it was
        two = cfg.noise_passes >= 2 and cfg.adapt_start is None
        # noise nobody gave is estimated from the innovations; the estimator starts wide
        # (adapt_prior) and the first minutes, where a heading is found, trust the aids too
        # little: a first pass finds the noise, the second starts from it. Whether there is
        # such an aid is known after the first block; without one the first pass is the only
        n_out, last, chains, estimating = navigate(cfg, writer, probe=two)
        if two and estimating:
            est = [e for e in (c.noise_estimate() for c in chains) if e is not None and e[0]]
            sc0, use_median = second_pass_noise(est[-1][1], est[-1][2], cfg.adapt_median_ratio)
            cfg = cfg.model_copy(update={"adapt_start": sc0, "adapt_median": use_median})
            if any(use_median):
                # the median-matched estimate was found under the first pass's larger R,
                # with the state errors that R let persist: it falls further once applied; a
                # pass written nowhere lets it settle, the third starts from where it ends
                _n, _l, chains, _e = navigate(cfg, _Discard())
                est = [e for e in (c.noise_estimate() for c in chains) if e is not None and e[0]]
                cfg = cfg.model_copy(update={"adapt_start": tuple(float(v) for v in est[-1][1])})
            n_out, last, chains, _e = navigate(cfg, writer)
    if not n_out:
        from redins.core.errors import LogFormatError

        raise LogFormatError(f"{log.path}: no epoch to navigate (each row follows a time gap longer than "
                             f"--max-gap {max_gap_s:g} s)")
    chain = chains[-1]
    if report is not None:
        report.update(gnss_vel_latency=latency, start=start["method"], date=f"{year:.3f} ({year_src})", imu=start.get("imu"),
                      preset=cfg.preset, preset_source=_preset_source(log, sidecar, nav_options), mode=chain.mode,
                      aids=chain.aid_report(), aid_status_any=int(last.get("aid_status", 0) or 0),
                      alarm_s=cfg.reject_alarm_s, imu_noise=chains[0].imu_noise)
    log.fdi_summary = "\n".join(c.fdi_summary() for c in chains)
    return n_out, last, log


def _gnss_vel_latency(log, opts, noise_src) -> dict | None:
    """The GNSS velocity's latency for the chain: given (``--gnss-vel-latency``, the sidecar's
    ``[gnss] vel_latency_s``) or measured from the log's fixes (:mod:`redins.nav.latency`:
    the velocity against the central difference of the positions; applied where
    significant). None when the log has no GNSS velocity with positions (a given figure
    still reaches the chain through ``opts``). Returns {"s":
    latency applied (0: none), "source": words} and records the words in ``noise_source``."""
    import numpy as np

    cols = ("gnss_lat", "gnss_lon", "gnss_alt", "gnss_vn", "gnss_ve", "gnss_vd")
    if not all(c in log.aux for c in cols):
        return None  # nothing to apply it to (a given figure still reaches the chain)
    if opts.get("gnss_vel_latency_s") is not None:
        src = noise_src.get("gnss_vel_latency_s", "given")
        return {"s": float(opts["gnss_vel_latency_s"]), "source": src}
    from redins.nav.latency import gnss_velocity_latency

    v = np.column_stack([log.aux[c] for c in cols])
    k = np.flatnonzero(np.isfinite(v).all(axis=1))
    if k.size == 0:
        return None
    est = gnss_velocity_latency(log.t[k], np.radians(v[k, 0]), np.radians(v[k, 1]), v[k, 2], v[k, 3:6])  # deg → rad
    src = "measured from the fixes: " + est.why
    noise_src["gnss_vel_latency_s"] = src
    return {"s": est.latency_s if est.applied else 0.0, "source": src}


def _say_assumptions(lg) -> None:
    """Print (stderr) what the run assumed rather than read: a position the log did not hold,
    time gaps the chain was restarted across."""
    import sys

    src = getattr(lg, "position_source", None) or ""
    if src.startswith("unknown"):
        ini = lg.sidecar.initial
        sys.stderr.write(f"note: {lg.path}: the log holds no position; navigated from the assumed lat "
                         f"{ini.lat:g}°, lon {ini.lon:g}°, alt {ini.alt:g} m (gravity, Earth rate and the magnetic "
                         "declination are evaluated there): give --lat/--lon/--alt\n")
    for g in getattr(lg, "time_gaps", []):
        sys.stderr.write(f"note: {lg.path}: {g}\n")


def _magnetic_date(log, nav_options) -> tuple[float, str]:
    """Decimal year of the log for the magnetic model: ``--date`` (ISO date or decimal
    year), else the log's own UTC time (GNSS, written by the readers as ``[nav]
    decimal_year``), else 2026.0 with a note saying so."""
    d = (nav_options or {}).get("date")
    if d is not None:
        return _parse_date(d), "--date"
    extra = log.sidecar.nav.model_extra or {}
    if extra.get("decimal_year") is not None:
        return float(extra["decimal_year"]), "the log's UTC time"
    return 2026.0, "not known from the log: 2026.0 assumed; give --date"


def _parse_date(d) -> float:
    from redins.core.errors import ConfigError

    try:
        return float(d)
    except (TypeError, ValueError):
        pass
    from datetime import date

    from redins.core.magfield import decimal_year

    try:
        return float(decimal_year(date.fromisoformat(str(d))))
    except ValueError:
        raise ConfigError(f"--date: '{d}' is neither an ISO date (2024-05-17) nor a decimal year") from None


def _user_gave(ini, *keys) -> bool:
    return all(k in ini.model_fields_set for k in keys)


_UNKNOWN_HEADING = math.radians(90.0)  # 1σ of a heading nothing observes: honest, not a guess
_UNKNOWN_TILT = math.radians(10.0)


def _initial_attitude(log, ini, year: float) -> dict:
    """Initial attitude (deg), its 1σ (rad) for the filter and the words saying how.

    Without ``align`` the attitude is the sidecar's; an angle nobody gave carries a large
    σ (heading 90°, roll/pitch 10°) unless the sidecar gives its sigma. With ``align``:
    rest detected from the data's own statistics (``align.rest_epochs``) → static
    levelling + magnetic heading (WMM declination at the log's date); a start in motion
    with GNSS velocity → in-motion alignment from it; motion without GNSS is refused."""
    import numpy as np

    from redins.nav.align import motion_alignment, rest_epochs, static_alignment
    from redins.nav.fusion import ls_fuse
    from redins.core.median import median
    from redins.core.errors import ConfigError

    has_mag = all(c in log.aux for c in ("mag_x", "mag_y", "mag_z"))
    sig_given = [getattr(ini, f"sigma_{a}", None) for a in ("roll", "pitch", "heading")]
    if not ini.align:
        sig = [_UNKNOWN_TILT if not _user_gave(ini, "roll") else math.radians(1.0),
               _UNKNOWN_TILT if not _user_gave(ini, "pitch") else math.radians(1.0),
               _UNKNOWN_HEADING if not _user_gave(ini, "heading") else math.radians(5.0)]
        sig = [math.radians(g) if g is not None else s for g, s in zip(sig_given, sig)]
        unknown = [a for a in ("roll", "pitch", "heading") if not _user_gave(ini, a) and
                   getattr(ini, f"sigma_{a}", None) is None]
        how = "attitude from [initial]" + (f"; {', '.join(unknown)} not given: 0° with a large σ" if unknown else "")
        return {"roll": ini.roll, "pitch": ini.pitch, "heading": ini.heading, "sigma": np.array(sig), "method": how}
    dt = float(median(np.diff(log.t)))
    w_i, _ = ls_fuse(log.gyro[1:], log.h_gyro)
    f_i, _ = ls_fuse(log.accel[1:], log.h_accel)
    w_b, f_b = w_i @ log.mount.T, f_i @ log.mount.T
    speed = None
    if all(c in log.aux for c in ("gnss_vn", "gnss_ve")):
        speed = np.hypot(log.aux["gnss_vn"][1:], log.aux["gnss_ve"][1:])
    from redins.core import earth

    g = earth.gravity(math.radians(ini.lat), ini.alt)
    rest = rest_epochs(w_b, f_b, dt, gnss_speed=speed, g=g, max_s=ini.align_s)
    if rest.n > 0:
        rows = slice(0, rest.n)
        mag = None
        if has_mag:
            mag = np.column_stack([log.aux[c][1:rest.n + 1] for c in ("mag_x", "mag_y", "mag_z")])
            if not np.isfinite(mag).all(axis=1).any():
                mag = None
        if mag is not None:
            from redins.core.magfield import declination_inclination

            decl = float(declination_inclination(ini.lat, ini.lon, ini.alt, year, allow_outside_lifespan=True)[0])
            al = static_alignment(f_b[rows], mag, dt=dt, declination=decl)
            hs = f"magnetic heading + WMM declination {math.degrees(decl):.2f}° ({year:.2f})"
        else:
            given = _user_gave(ini, "heading")
            al = static_alignment(f_b[rows], None, dt=dt, heading=math.radians(ini.heading),
                                  heading_sigma=math.radians(5.0) if given else _UNKNOWN_HEADING)
            hs = ("heading from [initial]" if given else
                  "heading unobservable (no magnetometer, none given): 0° with σ 90°")
        imu = _static_imu_figures(w_b[rows], f_b[rows], dt, rest, al, ini, g)
        return {"roll": math.degrees(al.roll), "pitch": math.degrees(al.pitch), "heading": math.degrees(al.heading),
                "sigma": al.sigma, "imu": imu,
                "method": f"static alignment over {rest.n * dt:.2f} s at rest (until {rest.reason}); {hs}"}
    vel = None
    if all(c in log.aux for c in ("gnss_vn", "gnss_ve", "gnss_vd")):
        vel = np.column_stack([log.aux[c] for c in ("gnss_vn", "gnss_ve", "gnss_vd")])
    if vel is None or not np.isfinite(vel).all(axis=1).any():
        raise ConfigError(f"{log.path}: --align: the log does not start at rest ({rest.reason}) and has no GNSS "
                          "velocity to align in motion; give roll, pitch and heading ([initial] or options)")
    dth = w_b * np.diff(log.t)[:, None]
    dvb = f_b * np.diff(log.t)[:, None]
    try:
        al = motion_alignment(log.t, np.nan_to_num(dth), np.nan_to_num(dvb), vel, gravity=g)
    except ValueError as exc:
        raise ConfigError(f"{log.path}: --align: the log does not start at rest ({rest.reason}) and {exc}") from None
    k = int(np.flatnonzero(np.isfinite(vel).all(axis=1))[0])
    return {"roll": math.degrees(al.roll), "pitch": math.degrees(al.pitch), "heading": math.degrees(al.heading),
            "sigma": al.sigma, "vel": [float(v) for v in vel[k]],
            "method": f"in-motion alignment from GNSS velocity (the log does not start at rest: {rest.reason}); "
                      "heading = track, σ 10° for crab/sideslip"}


def _start_imu_option(imu: dict, preset_name) -> dict:
    """ChainConfig.start_imu from the measured figures: the accelerometer bias covariance
    is the preset's turn-on σ² across gravity and the measured σ² along it."""
    import numpy as np

    from redins.io.logio import DEFAULT_PRESET
    from redins.sensors.presets import load_sensor_preset

    sa = float(load_sensor_preset(preset_name or DEFAULT_PRESET).params("accel").bias_turn_on)
    u = np.asarray(imu["u"])
    cov = sa**2 * (np.eye(3) - np.outer(u, u)) + imu["accel_bias_vertical_sigma"] ** 2 * np.outer(u, u)
    return {k: imu[k] for k in ("gyro_bias", "gyro_bias_sigma", "accel_bias", "gyro_arw", "accel_vrw")} | {
        "accel_bias_cov": cov.tolist()}


def _static_imu_figures(w, f, dt, rest, al, ini, g) -> dict:
    """Turn-on biases and white-noise levels measured over the static start (body axes).

    Gyro bias = mean rate − the Earth rate in body axes (attitude of the alignment; its
    heading σ times the horizontal Earth rate is part of the bias σ); accelerometer bias
    only along gravity (|f̄| − g: the horizontal part is inseparable from the tilt and keeps
    the preset's σ); white noise from the log's noise floor per epoch (σ·√dt)."""
    import numpy as np

    from redins.core import earth
    from redins.core.rotations import euler_to_dcm

    n = w.shape[0]
    c_bn = np.asarray(euler_to_dcm(al.roll, al.pitch, al.heading))
    lat = math.radians(ini.lat)
    w_ie = c_bn.T @ earth.earth_rate_ned(lat)
    bg = np.nanmean(w, axis=0) - w_ie
    s_h = earth.OMEGA_E * math.cos(lat) * min(float(al.sigma[2]), 1.0)
    sg = np.sqrt((rest.noise_w / math.sqrt(n)) ** 2 + s_h**2)
    fm = np.nanmean(f, axis=0)
    u = fm / np.linalg.norm(fm)
    d = float(np.linalg.norm(fm) - g)
    ba = d * u
    s_v = float(np.linalg.norm(rest.noise_f)) / math.sqrt(3.0 * n)
    return {"gyro_bias": bg.tolist(), "gyro_bias_sigma": sg.tolist(), "accel_bias": ba.tolist(),
            "accel_bias_vertical_sigma": s_v, "u": u.tolist(),
            "gyro_arw": (rest.noise_w * math.sqrt(dt)).tolist(), "accel_vrw": (rest.noise_f * math.sqrt(dt)).tolist()}


def _preset_source(log, sidecar, nav_options) -> str:
    """Where the preset came from: the option, the user's sidecar file, or the default."""
    if (nav_options or {}).get("preset"):
        return "option --preset"
    p = Path(sidecar) if sidecar else log.path.with_suffix(".toml")
    if p.exists():
        from redins.core.config import load_toml

        if "preset" in (load_toml(p).get("nav") or {}):
            return f"{p} [nav] preset"
    return "the default of every path: no [nav] preset or --preset given"


_NOISE_OPTIONS = ("gnss_sigma_h_m", "gnss_sigma_v_m", "gnss_sigma_vel_mps", "baro_sigma_m", "mag_sigma_ut",
                  "airspeed_sigma_mps", "gnss_vel_latency_s")


def summary_lines(report: dict) -> list[str]:
    """The summary's lines about the filter: the preset, per aid the updates, rejects,
    widenings, noise in use and its source."""
    lines = [f"  start: {report.get('start')}; magnetic model date {report.get('date')}"]
    imu = report.get("imu")
    if imu:
        d = math.degrees
        lines.append("  IMU over the static start: gyro bias " + "/".join(f"{d(v) * 3600:.0f}" for v in imu["gyro_bias"])
                     + " °/h, accelerometer bias along gravity " + f"{1e3 * math.hypot(*imu['accel_bias']) / 9.80665:.2f}"
                     + " mg, ARW " + "/".join(f"{d(v) * 60:.3f}" for v in imu["gyro_arw"]) + " °/√h, VRW "
                     + "/".join(f"{v / 9.80665e-6:.0f}" for v in imu["accel_vrw"])
                     + " µg/√Hz (the filter starts from them)")
    noise = report.get("imu_noise")
    if noise and "gyro_arw_data" in noise:
        d = math.degrees
        arw = "/".join(f"{d(v) * 60:.3f}" for v in noise["gyro_arw_data"])
        vrw = "/".join(f"{v / 9.80665e-6:.0f}" for v in noise["accel_vrw_data"])
        arw_p = "/".join(f"{d(v) * 60:.3f}" for v in noise["gyro_arw_preset"])
        vrw_p = "/".join(f"{v / 9.80665e-6:.0f}" for v in noise["accel_vrw_preset"])
        what = ("the filter takes it on the axes where it exceeds the preset's by the noise ratio"
                if noise["used"] else "within the noise ratio of the preset's: the preset's kept")
        lines.append(f"  IMU noise floor of the data (first block): ARW {arw} °/√h, VRW {vrw} µg/√Hz "
                     f"against the preset's {arw_p} °/√h, {vrw_p} µg/√Hz; {what}")
    lines += [
             f"  preset '{report.get('preset')}' ({report.get('preset_source', '')}): the sensor figures "
             f"tuning the filter and FDI; mode {report.get('mode')}"]
    lat = report.get("gnss_vel_latency")
    if lat is not None:
        lines.append(f"  GNSS velocity latency: {lat['s']:.4g} s ({lat['source']})")
    for r in report.get("aids", []):
        tot = r["updates"] + r["rejects"]
        pct = f" ({100.0 * r['rejects'] / tot:.1f} %)" if tot else ""
        sig = f"; noise {r['sigma']}" if "sigma" in r else ""
        src = f" ({r['source']})" if r.get("source") else ""
        rst = f", {r['resets']} widening(s) after runs of rejects" if r["resets"] else ""
        lines.append(f"  {r['aid']}: {r['updates']} updates, {r['rejects']} rejected{pct}{rst}{sig}{src}")
    return lines


def _source_resolutions(sidecar) -> dict:
    """Epoch lattice steps from the simulator's ``[source]`` table (ADC scale per count
    over the samples averaged per epoch), for fault management; {} where not given."""
    src = (sidecar.model_extra or {}).get("source") or {}
    try:
        n = float(src["imu_rate_hz"]) / float(src["nav_rate_hz"])
        return {"resolution_gyro": float(src["adc_scale_gyro"]) / n,
                "resolution_accel": float(src["adc_scale_accel"]) / n}
    except (KeyError, TypeError, ValueError, ZeroDivisionError):
        return {}


def _parse_aids(aid: str | None) -> tuple[str, ...] | None:
    if aid is None:
        return None
    items = tuple(a.strip().lower() for a in aid.split(",") if a.strip())
    if items == ("none",):
        return ()
    from redins.nav.chain import CHAIN_AIDS

    known = set(CHAIN_AIDS)
    unknown = [a for a in items if a not in known]
    if unknown:
        from redins.core.errors import ConfigError

        raise ConfigError(f"--aid: unknown aid(s) {', '.join(unknown)}; use a comma list of "
                          f"{', '.join(sorted(known))} or 'none'")
    return items


def register(app: click.Group) -> None:
    @app.command("nav")
    @click.argument('log', type=click.Path(path_type=Path))
    @click.option('--out', '-o', 'out', type=click.Path(path_type=Path), required=True,
                  help="output table (.csv or .parquet)")
    @click.option('--sidecar', type=click.Path(path_type=Path), default=None, help="sidecar TOML (default: LOG.toml)")
    @geometry_options
    @click.option('--gyro-geometry', default=None, help="gyro geometry (overrides --geometry)")
    @click.option('--accel-geometry', default=None, help="accelerometer geometry")
    @initial_state_options
    @click.option('--align/--no-align', 'align', default=False, help="align attitude from the first seconds of data")
    @click.option('--aid', default=None,
                  help="aids to use: comma list of baro,mag,gnss,airspeed,level (accelerometer levelling) "
                       "or 'none' (default: all present; levelling when there is no GNSS)")
    @click.option('--fdi/--no-fdi', 'fdi', default=None,
                  help="fault detection, isolation and "
                       "reconfiguration (default: on, or the sidecar's [nav] fdi)")
    @click.option('--fusion', default=None, help="Block 1 fusion: ls, wls or kalman")
    @click.option('--preset', default=None, help="sensor preset whose figures tune the filter and FDI")
    @click.option('--filter', 'filter', default=None, help="auto, ekf or strapdown")
    @click.option('--mapping', type=click.Path(path_type=Path), default=None,
                  help="column-mapping TOML of a CSV/Parquet of another "
                       "layout (default: LOG.mapping.toml next to the log)")
    @click.option('--gnss-sigma-h', type=float, default=None,
                  help="GNSS horizontal position noise 1σ, m "
                       "(default: the gnss_hacc column, the sidecar's [gnss], "
                       "else estimated from the data)")
    @click.option('--gnss-sigma-v', type=float, default=None, help="GNSS vertical position noise 1σ, m")
    @click.option('--gnss-sigma-vel', type=float, default=None, help="GNSS velocity noise 1σ per axis, m/s")
    @click.option('--gnss-vel-latency', type=float, default=None,
                  help="latency of the GNSS velocity, s: each fix is the velocity this long before its "
                       "time tag (default: the sidecar's [gnss] vel_latency_s, else measured from the fixes)")
    @click.option('--baro-sigma', type=float, default=None, help="barometric altitude noise 1σ, m")
    @click.option('--mag-sigma', type=float, default=None, help="magnetometer noise 1σ per axis, µT")
    @click.option('--airspeed-sigma', type=float, default=None, help="airspeed noise 1σ, m/s")
    @click.option('--date', default=None, help="date of the log for the magnetic model (ISO date or "
                                               "decimal year; default: the log's UTC time where it has one)")
    @click.option('--unit-checks/--no-unit-checks', 'unit_checks', default=True,
                  help="refuse numbers that look like a wrong unit (ms/µs time, deg/s, "
                       "g, lat/lon in radians, gauss, hPa)")
    @click.option('--overwrite', 'overwrite', is_flag=True, default=False, help="replace an existing --out file")
    @click.option('--max-gap', 'max_gap', type=float, default=MAX_GAP_S, show_default=True,
                  help="largest time step integrated over, s "
                       "(longer gaps: the chain restarts after them, with a note)")
    def nav(
        log, out, sidecar, geometry, gyro_geometry, accel_geometry, alpha, beta, mounting, lat, lon,
        alt, roll, pitch, heading, align, aid, fdi, fusion, preset, filter, mapping, gnss_sigma_h,
        gnss_sigma_v, gnss_sigma_vel, gnss_vel_latency, baro_sigma, mag_sigma, airspeed_sigma, date,
        unit_checks, overwrite, max_gap,
    ) -> None:
        """Navigate a generic sensor log: fuse the N readings, integrate, write the table.

        LOG: generic sensor log (.csv or .parquet), PX4 ULog (.ulg) or ArduPilot DataFlash (.bin)"""
        from redins.io import prefetch

        if log.suffix.lower() == ".parquet" and mapping is None and not log.with_suffix(".mapping.toml").exists():
            prefetch.start(log)  # read on the second core while the imports below run
        from redins.io.logio import check_output, sidecar_path

        # refused before any work: an output that is an input, or one that exists
        check_output(out, overwrite, inputs=[log, sidecar or sidecar_path(log)])

        geo = {"gyro": gyro_geometry or geometry, "accel": accel_geometry or geometry,
               "alpha_deg": alpha, "beta_deg": beta, "mounting": mounting}
        init = {"lat": lat, "lon": lon, "alt": alt, "roll": roll, "pitch": pitch, "heading": heading,
                "align": True if align else None}
        overrides = {"geometry": {k: v for k, v in geo.items() if v is not None},
                     "initial": {k: v for k, v in init.items() if v is not None}}
        if not (math.isfinite(max_gap) and max_gap > 0):
            from redins.core.errors import ConfigError

            raise ConfigError(f"--max-gap {max_gap}: must be a positive number of seconds")
        report: dict = {}
        n, last, lg = run_nav(log, out, sidecar, overrides, _parse_aids(aid),
                              nav_options={"fdi": fdi, "fusion": fusion, "preset": preset, "filter": filter,
                                           "gnss_sigma_h_m": gnss_sigma_h, "gnss_sigma_v_m": gnss_sigma_v,
                                           "gnss_sigma_vel_mps": gnss_sigma_vel,
                                           "gnss_vel_latency_s": gnss_vel_latency, "baro_sigma_m": baro_sigma,
                                           "mag_sigma_ut": mag_sigma, "airspeed_sigma_mps": airspeed_sigma,
                                           "unit_checks": unit_checks, "date": date},
                              report=report, mapping=mapping, max_gap_s=max_gap)
        _say_assumptions(lg)
        # plain lines (no rich console: ≈ 30 ms of start-up, and a summary line stays one line)
        click.echo(f"{lg.path}: {n} epochs, {lg.gyro.shape[1]} gyros + {lg.accel.shape[1]} "
                   f"accels → {out}  (final lat {last['lat']:.6f}°, lon {last['lon']:.6f}°, "
                   f"alt {last['alt']:.1f} m)")
        for line in summary_lines(report):
            click.echo(line)
        click.echo(lg.fdi_summary)
