"""Figures (matplotlib, Agg backend): the paper's Figure 6 ground track and friends."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from redins.core.errors import LogFormatError
from redins.io.logio import atomic_output, read_table
from redins.core import lazy

matplotlib = lazy.module("matplotlib")
plt = lazy.module("matplotlib.pyplot")


def _truth_table(run_dir: Path):
    for name in ("truth.parquet", "truth.csv"):
        p = run_dir / name
        if p.exists():
            return read_table(p)
    raise LogFormatError(f"{run_dir}: no truth.parquet or truth.csv (run `redins simulate` first)")


def ground_track_png(run_dir: str | Path, out: str | Path | None = None, nav: str | Path | None = None) -> Path:
    """Ground track (longitude, latitude in degrees) of a simulated flight, optionally
    with a navigation solution over it. Returns the PNG path."""

    matplotlib.use("Agg")

    run_dir = Path(run_dir)
    df = _truth_table(run_dir)
    fig, ax = plt.subplots(figsize=(7, 6), dpi=110)
    ax.plot(df["lon"], df["lat"], lw=1.0, color="tab:blue", label="truth")
    ax.plot(df["lon"].iloc[0], df["lat"].iloc[0], "o", color="tab:green", label="start")
    ax.plot(df["lon"].iloc[-1], df["lat"].iloc[-1], "s", color="tab:red", label="end")
    if nav is not None:
        nv = read_table(nav)
        ax.plot(nv["lon"], nv["lat"], lw=0.8, color="tab:orange", label="navigation")
    lat0 = float(np.radians(df["lat"].mean()))
    ax.set_aspect(1.0 / np.cos(lat0))
    ax.set_xlabel("longitude, °")
    ax.set_ylabel("latitude, °")
    ax.set_title("Ground track (cf. the paper's Figure 6)")
    ax.grid(True, lw=0.3)
    ax.legend(loc="best", fontsize=8)
    png = Path(out) if out else run_dir / "track.png"
    fig.tight_layout()

    with atomic_output(png) as tmp:
        fig.savefig(tmp)
    plt.close(fig)
    return png
