"""Golden master of the restructuring: three end-to-end outputs that must not move.

``python bench/golden.py record`` writes ``bench/golden/golden.json``; ``python bench/golden.py
check`` recomputes the three cases and compares them with it, case by case:

- ``campaign``: a short ``paper-outage`` Monte Carlo (2 runs × orthogonal/pyramid, the first
  1800 s) through ``redins compare`` -- every metric of every run;
- ``nav_adc``: ``redins simulate short`` on the 12-bit ADC path, then ``redins nav`` on its
  log (FDI on, EKF, the sidecar's aids) -- every column of the navigation table;
- ``serve``: the emulated sensor block's datagrams fed in process to the real-time server at
  their scheduled arrival times -- the bytes of every binary, MAVLink and NMEA datagram out.

Each case is stored as SHA-256 digests (bit-identity) plus, for the numeric ones, the
arrays sampled at a fixed stride, so that a case that is no longer bit-identical reports how
far it moved (largest absolute and relative difference per column) against the stated
tolerance ``--rtol`` (default 0: bit-identical). It is a regression guard for refactoring
only -- the correctness of the numbers is what the test suite checks against independent
truths. Runs through the CLI and the server's public API only, so it does not depend on the
module layout it guards.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
GOLDEN = HERE / "golden" / "golden.json"
STRIDE = 97  # sample stride of the stored arrays (prime: no alignment with rates)
BASE_NS = 1_700_000_000 * 10**9


def _redins(*args: str, cwd: Path) -> None:
    exe = Path(sys.executable).with_name("redins")
    cmd = [str(exe) if exe.exists() else "redins", *args]
    r = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    if r.returncode:
        raise SystemExit(f"error: {' '.join(cmd)} failed (rc {r.returncode}):\n{r.stderr[-2000:]}")


def _table_case(df) -> dict:
    """Digest and stride samples of every numeric column of a table."""
    cols = {}
    for c in df.columns:
        a = np.ascontiguousarray(df[c].to_numpy())
        if a.dtype.kind not in "fiub":
            continue
        cols[c] = {"sha256": hashlib.sha256(a.tobytes()).hexdigest(), "n": int(a.size),
                   "sample": a[::STRIDE].astype(float).tolist()}
    return cols


def case_campaign(tmp: Path) -> dict:
    import pandas as pd

    out = tmp / "campaign"
    _redins("compare", "paper-outage", "--runs", "2", "--duration", "1800", "--jobs", "1",
            "--no-report", "--out", str(out), "--overwrite", cwd=tmp)
    tables = sorted(out.rglob("*.parquet"))
    if not tables:
        raise SystemExit(f"error: the campaign wrote no Parquet table under {out}")
    res = {}
    for p in tables:
        res[str(p.relative_to(out))] = _table_case(pd.read_parquet(p))
    return res


def case_nav_adc(tmp: Path) -> dict:
    import pandas as pd

    sim = tmp / "sim"
    _redins("simulate", "short", "--out", str(sim), "--seed", "7", "--overwrite", cwd=tmp)
    logs = sorted(p for p in sim.glob("*.parquet") if "truth" not in p.name and "adc" not in p.name)
    if not logs:
        raise SystemExit(f"error: redins simulate wrote no sensor log under {sim}")
    nav = tmp / "nav.parquet"
    _redins("nav", str(logs[0]), "--out", str(nav), "--overwrite", cwd=tmp)
    return {"nav": _table_case(pd.read_parquet(nav))}


def case_serve(tmp: Path) -> dict:
    from importlib import resources

    import tomllib

    import tomli_w

    from redins.realtime.emulator import SensorUnitEmulator
    from redins.outputs.mavlink import DEFAULT_RATES as MAV_RATES
    from redins.outputs.nmea import DEFAULT_RATES as NMEA_RATES
    from redins.realtime.server import DestinationConfig, NavServer, load_serve_config

    data = tomllib.loads((resources.files("redins") / "presets" / "scenarios" / "short.toml").read_text())
    data["name"], data["start"]["hold"] = "golden", 5.0
    scen = tmp / "golden.toml"
    scen.write_bytes(tomli_w.dumps(data).encode())
    emu = SensorUnitEmulator(scen, seed=21, until=30.0, speed=0)
    cfg = emu.server_config()
    cfg.setdefault("server", {})["utc"] = 1.7e9  # NMEA/MAVLink UTC from flight time, not the clock
    outs: dict[str, list[bytes]] = {"nav": [], "mavlink": [], "nmea": []}
    now = {"ns": BASE_NS}
    srv = NavServer(load_serve_config(None, cfg), clock_ns=lambda: now["ns"], sinks=[
        ("nav", outs["nav"].append),
        (DestinationConfig(kind="mavlink", to="udp:127.0.0.1:0", rates=dict(MAV_RATES)), outs["mavlink"].append),
        (DestinationConfig(kind="nmea", to="udp:127.0.0.1:0", rates=dict(NMEA_RATES)), outs["nmea"].append)])
    for t_due, dg in emu.datagrams():
        now["ns"] = BASE_NS + int(round(t_due * 1e9))
        srv.handle_datagram(dg, arrival_ns=now["ns"])
    srv.step()
    res = {}
    for k, v in outs.items():
        res[k] = {"sha256": hashlib.sha256(b"".join(v)).hexdigest(), "datagrams": len(v),
                  "bytes": sum(map(len, v))}
    return res


CASES = {"campaign": case_campaign, "nav_adc": case_nav_adc, "serve": case_serve}


def _compare(name: str, old, new, rtol: float, path: str = "") -> list[str]:
    """Differences between two stored cases (empty: equal within rtol)."""
    msgs = []
    if isinstance(old, dict) and "sha256" in old:
        if old["sha256"] == new.get("sha256"):
            return []
        if "sample" not in old:
            return [f"{name}{path}: bytes differ ({old.get('datagrams')} -> {new.get('datagrams')} datagrams, "
                    f"{old.get('bytes')} -> {new.get('bytes')} bytes)"]
        a, b = np.asarray(old["sample"]), np.asarray(new["sample"])
        if a.shape != b.shape or old["n"] != new["n"]:
            return [f"{name}{path}: length {old['n']} -> {new['n']}"]
        d = np.abs(a - b)
        both_nan = np.isnan(a) & np.isnan(b)
        d[both_nan] = 0.0
        scale = np.maximum(np.abs(a), 1e-300)
        rel = float(np.nanmax(d / scale)) if d.size else 0.0
        msg = f"{name}{path}: not bit-identical; max |Δ| {float(np.nanmax(d)):.3g}, max rel {rel:.3g}"
        if rel > rtol or np.isnan(d).any():
            msgs.append(msg + f" > rtol {rtol:g}")
        else:
            print("  within tolerance:", msg)
        return msgs
    if isinstance(old, dict):
        for k in sorted(set(old) | set(new)):
            if k not in new or k not in old:
                msgs.append(f"{name}{path}/{k}: only in the {'golden' if k in old else 'new'} output")
                continue
            msgs += _compare(name, old[k], new[k], rtol, f"{path}/{k}")
    return msgs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("mode", choices=["record", "check"])
    ap.add_argument("--cases", default=",".join(CASES), help="comma list of " + ", ".join(CASES))
    ap.add_argument("--rtol", type=float, default=0.0, help="relative tolerance of a case that moved")
    a = ap.parse_args(argv)
    names = [c.strip() for c in a.cases.split(",") if c.strip()]
    bad = [c for c in names if c not in CASES]
    if bad:
        ap.error(f"unknown case(s) {bad}; known: {list(CASES)}")
    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        os.environ.setdefault("REDINS_NO_PROGRESS", "1")
        got = {c: CASES[c](tmp) for c in names}
    if a.mode == "record":
        old = json.loads(GOLDEN.read_text()) if GOLDEN.exists() else {}
        old.update(got)
        GOLDEN.parent.mkdir(parents=True, exist_ok=True)
        GOLDEN.write_text(json.dumps(old, indent=1, sort_keys=True))
        print(f"recorded {names} in {GOLDEN}")
        return 0
    ref = json.loads(GOLDEN.read_text())
    msgs = []
    for c in names:
        if c not in ref:
            msgs.append(f"{c}: no golden output recorded")
            continue
        m = _compare(c, ref[c], got[c], a.rtol)
        print(f"{c}: {'holds' if not m else 'MOVED'}")
        msgs += m
    for m in msgs:
        print("  " + m)
    return 1 if msgs else 0


if __name__ == "__main__":
    sys.exit(main())
