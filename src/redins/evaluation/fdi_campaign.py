"""Fault-injection campaign: what fault management detects, isolates and costs, measured on
whole flights through the navigation chain (``redins fdi-campaign``).

One run = one seeded flight of the ``fdi-phases`` scenario (the ``paper`` flight cut to one
circuit: parked, take-off, climb, turns, cruise, glide-path landing) with one fault injected
at one phase, or none, navigated by the chain with its defaults (GNSS + baro + magnetometer,
FDI on) on one of two input paths:
* ``adc``: the simulator's ADC path (the paper's modules: filter, 12-bit ADC, 10 samples
  averaged per epoch), fed as engineering-unit epochs (what ``redins nav`` reads);
* ``bus``: the same ADC samples encoded as 1 kHz sensor-bus packets, decoded, decimated and
  averaged by the chain's own preprocessor (what ``redins serve`` receives).

Fault sizes are in units of the faulty sensor's MDB (the configuration's single-epoch
minimum detectable bias at the chain's pfa/pmd; for the orthogonal triad, which has none,
the pyramid's). Per run: the first alarm of the fault's sensor kind after the onset, the
first exclusion, whether it hit the faulty sensor, exclusions of healthy sensors, and the
attitude and position errors over the observation window after the onset.
"""

from __future__ import annotations

import math
import zlib
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from redins.core.rotations import quat_to_euler_array
from redins.geometry import axes as geo
from redins.io import bus
from redins.nav.chain import ChainConfig, EpochBlock, NavChain, epoch_sigma, initial_from_degrees
from redins.nav.fdi import FaultManager, FdiConfig
from redins.sensors.presets import load_sensor_preset
from redins.sim.run import Simulator
from redins.sim.scenario import load_scenario
from redins.sim.trajectory import TrajectoryGenerator
from redins.core import lazy

matplotlib = lazy.module("matplotlib")
pd = lazy.module("pandas")
plt = lazy.module("matplotlib.pyplot")

__all__ = ["PHASES", "FAULTS", "Case", "run_case", "cases", "run_campaign", "summarise", "theory"]

#: fault onset times (s) of the fdi-phases flight, one per phase (trajectory phases printed
#: by ``TrajectoryGenerator(...).phases``: parked 0-300, take-off roll 300-322, climb
#: 326-365, turn 611-636, leg 636-849, glide path 2947-3137)
PHASES = {"parked": 200.0, "takeoff": 310.0, "climb": 340.0, "turn": 615.0, "cruise": 700.0,
          "landing": 3000.0}

#: (name, simulator fault type, size): size in MDB for steps and spikes, MDB/60 s per s for
#: the ramp (the CUSUM's design rate), relative for the scale jump, a factor for noise
FAULTS = [("step 0.5", "bias_step", 0.5), ("step 1", "bias_step", 1.0), ("step 2", "bias_step", 2.0),
          ("step 5", "bias_step", 5.0), ("ramp", "drift_ramp", 1.0), ("scale +2 %", "scale_jump", 0.02),
          ("noise ×5", "noise", 5.0), ("spikes 5", "spikes", 5.0), ("stuck", "stuck", 0.0),
          ("dead", "dead", 0.0)]

OBSERVE_S = 30.0  # observation window after the onset, s
SCENARIO = "fdi-phases"


@dataclass(frozen=True)
class Case:
    """One run: geometry, input path, phase (or '' for a fault-free run), sensor kind,
    fault name (of :data:`FAULTS`, '' for none), 1-based sensor, seed."""

    config: str
    path: str
    phase: str
    kind: str
    fault: str
    index: int
    seed: int


def _mdb_of(config: str, kind: str, preset) -> np.ndarray:
    """Single-epoch MDB per sensor (u) of a configuration as the chain's fault manager runs
    it in level flight: the epoch σ (white noise + quantisation of 10 samples at 100 Hz)
    with the leakage inflation of the preset's scale-factor and misalignment errors at the
    level-flight input (accelerometers: 1 g along the instrument Z axis; gyros: ≈ 0), the
    χ² test's pfa and pmd (docs/fusion-fdi.md §4.2-4.3). The pyramid's for geometries with
    fewer than 4 sensors (no parity)."""
    h = geo.axes(config)
    if h.shape[0] < 4:
        h = geo.axes("pyramid")
    p = preset.params(kind)
    sig2 = epoch_sigma(p, 0.01, 10) ** 2  # the chain's σ of a 100 Hz epoch of 10 samples
    c = FdiConfig()
    x = np.array([0.0, 0.0, 9.80665]) if kind == "accel" else np.zeros(3)
    hx = h @ x
    perp = np.maximum(x @ x - hx ** 2, 0.0)
    d = sig2 + c.leak_sigmas ** 2 * (p.scale_factor ** 2 * hx ** 2 + p.misalignment ** 2 * perp)
    sd = np.sqrt(d)
    return geo.mdb(h / sd[:, None], 1.0, c.pfa, c.pmd) * sd


def _fault(case: Case, preset, t0: float) -> dict | None:
    if not case.fault:
        return None
    known = [f for f in FAULTS if f[0] == case.fault]
    if known:
        _, ftype, size = known[0]
    elif case.fault.startswith("step "):  # any step size in MDB, e.g. "step 3"
        ftype, size = "bias_step", float(case.fault.split()[1])
    else:
        raise ValueError(f"unknown fault {case.fault!r}")
    mdb = float(_mdb_of(case.config, case.kind, preset)[min(case.index, 4) - 1])
    d = dict(kind=case.kind, index=case.index, type=ftype, t_start=t0)
    if ftype in ("bias_step",):
        d["magnitude"] = size * mdb
    elif ftype == "drift_ramp":
        d["magnitude"] = size * mdb / 60.0
    elif ftype == "spikes":
        d["magnitude"] = size * mdb
        d["rate_hz"] = 5.0
    elif ftype in ("scale_jump", "noise"):
        d["magnitude"] = size
    return d


def _chain_for(sim):
    ini = sim.initial()
    init = initial_from_degrees(0.0, ini["lat"], ini["lon"], ini["alt"], [ini["vn"], ini["ve"], ini["vd"]],
                                ini["roll"], ini["pitch"], ini["heading"])
    cfg = ChainConfig(resolution_gyro=float(sim.gyros.adc_scale) / sim.n_avg,
                      resolution_accel=float(sim.accels.adc_scale) / sim.n_avg)
    return NavChain(sim.h_gyro, sim.h_accel, sim.mount, init, cfg)


def run_case(case: Case, truth=None, scenario: str = SCENARIO, t0: float | None = None,
             observe: float = OBSERVE_S) -> dict:
    """Simulate and navigate one case; returns its row of measured figures.

    ``case.path`` "fast" uses the simulator's averaged fast path (statistically equivalent
    epochs, no ADC: cheap statistics for the tests); ``scenario``/``t0``/``observe``
    replace the campaign's flight, the phase's onset time and the observation window."""
    preset = load_sensor_preset("paper")
    if t0 is None:
        t0 = PHASES.get(case.phase, PHASES["cruise"])
    fault = _fault(case, preset, t0)
    until = t0 + observe
    sim = Simulator(scenario, seed=case.seed, config=case.config, faults=[fault] if fault else None,
                    threads=False, truth_generator=truth, fast=case.path == "fast")
    ch = _chain_for(sim)
    ch.watch_from = t0
    dec = bus.BusDecoder() if case.path == "bus" else None
    ng, na = sim.h_gyro.shape[0], sim.h_accel.shape[0]
    t_prev, seq = 0.0, 0
    att_err = []
    pos_err = []
    for b in sim.blocks(30.0, with_adc=case.path == "bus", until=until):
        t = b.log["t"]
        aux = {k: v for k, v in b.log.items() if not k.startswith(("gyro_", "accel_")) and k != "t"}
        if dec is None:
            dt = np.diff(np.concatenate([[t_prev], t]))
            g = np.column_stack([b.log[f"gyro_{k + 1}"] for k in range(ng)])
            a = np.column_stack([b.log[f"accel_{k + 1}"] for k in range(na)])
            nb = ch.process(EpochBlock(t, dt, g, a, aux))
        else:
            data, seq = bus.encode_adc_chunk(b.adc, seq)
            out = dec.feed(data)
            aux = {k: v for k, v in aux.items() if not k.startswith("temp_")}
            nb = ch.process_packets(out.imu, aux)
        t_prev = float(t[-1])
        if len(nb.t) and nb.t[-1] >= t0:
            sel = nb.t >= t0
            tr = b.truth
            tt = np.asarray(tr.t)
            eul_t = np.unwrap(np.asarray(tr.euler), axis=0)
            eul = quat_to_euler_array(nb.nav[sel, 6:10])
            ref = np.column_stack([np.interp(nb.t[sel], tt, eul_t[:, j]) for j in range(3)])
            e = (eul - ref + math.pi) % (2 * math.pi) - math.pi
            att_err.append(np.degrees(np.abs(e)))
            r_n = 6378137.0
            dn = (nb.nav[sel, 0] - np.interp(nb.t[sel], tt, np.asarray(tr.lat))) * r_n
            de = (nb.nav[sel, 1] - np.interp(nb.t[sel], tt, np.asarray(tr.lon))) * r_n * np.cos(nb.nav[sel, 0])
            pos_err.append(np.hypot(dn, de))
    ev = [(k, e) for k, e in ch.events]
    excl_kind = [(k, e) for k, e in ev if k == case.kind and e.t >= t0 - 1e-9]
    first = excl_kind[0][1] if excl_kind else None
    healthy = [(k, e) for k, e in ev if not (fault and k == case.kind and e.sensor_number == case.index)]
    att = np.concatenate(att_err) if att_err else np.full((1, 3), np.nan)
    pos = np.concatenate(pos_err) if pos_err else np.full(1, np.nan)
    t_alarm = ch.first_alarm_t[case.kind] if case.kind else min(ch.first_alarm_t.values())
    det_t = min(t_alarm, first.t) if first is not None else t_alarm
    n_sens = (sim.h_gyro if case.kind != "accel" else sim.h_accel).shape[0]
    row = asdict(case)
    row.update(
        n_sensors=int(n_sens),
        detected=bool(math.isfinite(det_t)), delay_s=det_t - t0 if math.isfinite(det_t) else math.nan,
        excluded=first is not None, excluded_sensor=first.sensor_number if first else 0,
        correct=bool(first is not None and fault is not None and first.sensor_number == case.index),
        exclusion_delay_s=(first.t - t0) if first else math.nan,
        reason=first.reason if first else "",
        wrong_exclusions=len(healthy),
        unisolated_epochs=int(ch.unisolated_epochs),
        chi2_alarm_epochs=int(ch.chi2_alarms),
        att_err_max_deg=float(np.nanmax(att[:, :2])), heading_err_max_deg=float(np.nanmax(att[:, 2])),
        pos_err_end_m=float(pos[-1]),
    )
    return row


def cases(configs=("pyramid", "orthogonal", "cone:5", "cone:6"), paths=("adc",),
          phases=tuple(PHASES), kinds=("gyro", "accel"), faults=tuple(f[0] for f in FAULTS),
          seeds=(1,), clean_seeds=(1, 2, 3), every_phase: bool = True) -> list[Case]:
    """Every combination, the faulty sensor drawn per case from the seed (a sensor that
    exists in every geometry: 1..3), plus fault-free runs (phase '') per configuration,
    path and clean seed. ``every_phase=False`` injects each (kind, fault) at every other
    phase, alternating between gyros and accelerometers and between consecutive faults,
    so that every phase still sees every fault type of one kind or the other (half the
    runs)."""
    out = []
    for cfg in configs:
        for path in paths:
            for s in clean_seeds:
                out.append(Case(cfg, path, "", "", "", 0, 100 + s))
            for ip, ph in enumerate(phases):
                for ik, kind in enumerate(kinds):
                    for jf, f in enumerate(faults):
                        if not every_phase and (ip + ik + jf) % 2:
                            continue
                        for s in seeds:
                            k = 1 + zlib.crc32(f'{ph}/{kind}/{f}/{s}'.encode()) % 3  # reproducible
                            out.append(Case(cfg, path, ph, kind, f, int(k), int(s)))
    return out


def _run_many(chunk: list[Case]) -> list[dict]:
    truth = TrajectoryGenerator(load_scenario(SCENARIO), workers=1)
    return [run_case(c, truth) for c in chunk]


def run_campaign(case_list: list[Case], jobs: int = 2, progress=None) -> list[dict]:
    """Run the cases on ``jobs`` processes (each process builds the flight's truth once)."""
    if jobs <= 1:
        rows = []
        for i in range(0, len(case_list), 8):
            rows += _run_many(case_list[i:i + 8])
            if progress:
                progress(len(rows))
        return rows
    chunks = [case_list[i:i + 8] for i in range(0, len(case_list), 8)]
    rows: list[dict] = []
    with ProcessPoolExecutor(max_workers=jobs) as ex:
        for res in ex.map(_run_many, chunks):
            rows += res
            if progress:
                progress(len(rows))
    return rows


def theory(config: str, kind: str) -> dict:
    """Design figures of a configuration's fault manager with the chain's settings: MDB of
    sensor 1 (u), χ² false alarms per hour, designed CUSUM delay (s)."""
    preset = load_sensor_preset("paper")
    p = preset.params(kind)
    sig = epoch_sigma(p, 0.01, 10)
    h = geo.axes(config)
    fm = FaultManager(h, kind, sig, 0.01, FdiConfig(), resolution=p.lsb / 10)
    f = fm.figures()
    return {"mdb": float(f["mdb"][0]), "fa_per_hour": float(f["fa_per_hour_chi2"]),
            "cusum_delay_s": float(np.nanmin(f["drift_delay_s"])) if np.isfinite(f["drift_delay_s"]).any()
            else math.nan}


def summarise(rows: list[dict]):
    """Aggregate over phases and seeds per (config, path, kind, fault): detection
    probability, median delay, exclusion and correct-isolation probability, wrong
    exclusions, worst attitude error; plus one line per (config, path) of fault-free runs."""

    df = pd.DataFrame(rows)
    faulty = df[df["fault"] != ""]
    g = faulty.groupby(["config", "path", "kind", "fault"], sort=False)
    tab = g.agg(runs=("detected", "size"), p_detect=("detected", "mean"), delay_s=("delay_s", "median"),
                p_exclude=("excluded", "mean"), p_correct=("correct", "mean"),
                wrong=("wrong_exclusions", "sum"), att_err_max=("att_err_max_deg", "max"),
                heading_err_max=("heading_err_max_deg", "max")).reset_index()
    clean = df[df["fault"] == ""].groupby(["config", "path"], sort=False).agg(
        runs=("seed", "size"), wrong=("wrong_exclusions", "sum"), chi2_alarm_epochs=("chi2_alarm_epochs", "sum"),
        att_err_max=("att_err_max_deg", "max")).reset_index()
    return tab, clean


def markdown(tab, clean, command: str) -> str:
    """The campaign's tables as Markdown (the numbers as measured, with the command)."""
    order = [f[0] for f in FAULTS]
    lines = [f"Measured with `{command}` (fdi-phases flight; faults injected at "
             f"{', '.join(f'{k} {v:.0f} s' for k, v in PHASES.items())}; observed {OBSERVE_S:.0f} s). "
             "Step sizes in the faulty sensor's level-flight MDB (leakage included); P(correct): "
             "the first exclusion after the onset hit the faulty sensor; errors: the worst over the "
             "observation window.", ""]
    for (cfg, path), sub in tab.groupby(["config", "path"], sort=False):
        th_g, th_a = theory(cfg, "gyro"), theory(cfg, "accel")
        if math.isfinite(th_g["mdb"]):
            lines.append(f"**{cfg}, {path} path** — design: static MDB gyro {th_g['mdb']:.2e} rad/s, accel "
                         f"{th_a['mdb']:.2e} m/s²; χ² false alarms {th_g['fa_per_hour']:.3f}/h per kind; "
                         f"CUSUM designed delay {th_g['cusum_delay_s']:.1f} s")
        else:
            lines.append(f"**{cfg}, {path} path** — design: no parity (N = 3): signal checks only, step "
                         "sizes in the pyramid's MDB")
        lines.append("")
        lines.append("| kind | fault | runs | P(detect) | median delay s | P(exclude) | P(correct) | wrong excl. | max roll/pitch err ° | max heading err ° |")
        lines.append("|---|---|---|---|---|---|---|---|---|---|")
        sub = sub.assign(_o=sub["fault"].map(order.index)).sort_values(["kind", "_o"])
        for _, r in sub.iterrows():
            lines.append(f"| {r['kind']} | {r['fault']} | {r['runs']} | {r['p_detect']:.2f} | "
                         f"{r['delay_s']:.2f} | {r['p_exclude']:.2f} | {r['p_correct']:.2f} | {int(r['wrong'])} | "
                         f"{r['att_err_max']:.2f} | {r['heading_err_max']:.2f} |")
        lines.append("")
    lines.append("Fault-free runs (whole fdi-phases flight up to the cruise observation window):")
    lines.append("")
    lines.append("| config | path | runs | wrong exclusions | χ² alarm epochs | max roll/pitch err ° |")
    lines.append("|---|---|---|---|---|---|")
    for _, r in clean.iterrows():
        lines.append(f"| {r['config']} | {r['path']} | {r['runs']} | {int(r['wrong'])} | "
                     f"{int(r['chi2_alarm_epochs'])} | {r['att_err_max']:.2f} |")
    return "\n".join(lines) + "\n"


def figure(tab, path: Path) -> Path:
    """Detection and correct-isolation probability per fault, one panel per configuration
    and path (PNG)."""

    matplotlib.use("Agg")

    groups = list(tab.groupby(["config", "path"], sort=False))
    fig, axes = plt.subplots(len(groups), 1, figsize=(9, 2.2 * len(groups)), squeeze=False)
    order = [f[0] for f in FAULTS]
    for ax, ((cfg, pth), sub) in zip(axes[:, 0], groups):
        sub = sub.groupby("fault")[["p_detect", "p_correct"]].mean().reindex(order)
        x = np.arange(len(order))
        ax.bar(x - 0.2, sub["p_detect"], 0.4, label="detected")
        ax.bar(x + 0.2, sub["p_correct"], 0.4, label="correctly excluded")
        ax.set_xticks(x, order, fontsize=7)
        ax.set_ylim(0, 1.05)
        ax.set_title(f"{cfg}, {pth} path", fontsize=9)
    axes[0, 0].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
