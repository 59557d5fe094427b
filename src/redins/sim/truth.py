"""Truth types of the simulator: samples, ADC-rate samples, one state, plan phases.

SI units; lat/lon in rad, altitude WGS84 ellipsoidal; frames: NED navigation frame, body
frame forward-right-down; q is q_b→n scalar first (``/work/shared/CONVENTIONS.md``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from redins.core import rotations as rot


@dataclass
class TruthChunk:
    """Truth samples (SI). t (m,) s; lat, lon (m,) rad; alt (m,) m WGS84 ellipsoidal;
    vel_ned (m,3) m/s; q (m,4) q_b→n scalar first (w ≥ 0); euler (m,3) roll, pitch,
    heading rad (heading in (−π, π]); omega_b (m,3) ω_ib^b rad/s and f_b (m,3) specific
    force m/s² at t; dtheta (m,3) rad and dv (m,3) m/s: ∫ω_ib^b dt and ∫f^b dt over
    (t − 1/rate, t] (NaN where not defined); airspeed (m,) m/s true airspeed incl. gusts;
    wind_ned (m,3) m/s total wind (steady + gust)."""

    t: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    alt: np.ndarray
    vel_ned: np.ndarray
    q: np.ndarray
    euler: np.ndarray
    omega_b: np.ndarray
    f_b: np.ndarray
    dtheta: np.ndarray
    dv: np.ndarray
    airspeed: np.ndarray
    wind_ned: np.ndarray

    def __len__(self) -> int:
        return int(self.t.shape[0])

    # aliases used by the auxiliary-sensor models (redins.sim.aiding.TruthChunk fields)
    @property
    def v_ned(self) -> np.ndarray:
        return self.vel_ned

    @property
    def q_bn(self) -> np.ndarray:
        return self.q

    @property
    def f_body(self) -> np.ndarray:
        return self.f_b

    @property
    def temp_c(self):
        """No housing temperature in the flight truth (see sim.temperature)."""
        return None

    @classmethod
    def concatenate(cls, chunks: list["TruthChunk"]) -> "TruthChunk":
        names = [f.name for f in cls.__dataclass_fields__.values()]
        return cls(**{n: np.concatenate([getattr(c, n) for c in chunks]) for n in names})

    def slice(self, a: int, b: int) -> "TruthChunk":
        names = [f.name for f in self.__dataclass_fields__.values()]
        return TruthChunk(**{n: getattr(self, n)[a:b] for n in names})

    def to_frame(self):
        """pandas DataFrame with the CONVENTIONS truth columns (degrees at this edge)."""
        import pandas as pd

        return pd.DataFrame({
            "t": self.t,
            "lat": np.degrees(self.lat),
            "lon": np.degrees(self.lon),
            "alt": self.alt,
            "vn": self.vel_ned[:, 0],
            "ve": self.vel_ned[:, 1],
            "vd": self.vel_ned[:, 2],
            "roll": np.degrees(self.euler[:, 0]),
            "pitch": np.degrees(self.euler[:, 1]),
            "heading": rot.heading_deg_0_360(self.euler[:, 2]),
            "qw": self.q[:, 0],
            "qx": self.q[:, 1],
            "qy": self.q[:, 2],
            "qz": self.q[:, 3],
            "airspeed": self.airspeed,
        })


@dataclass
class AdcTruth:
    """What the inertial modules need at every ADC sample: t (m,) s, alt (m,) m, f_b
    (m,3) m/s² at t, dtheta (m,3) rad and dv (m,3) m/s over (t − 1/rate, t]."""

    t: np.ndarray
    alt: np.ndarray
    f_b: np.ndarray
    dtheta: np.ndarray
    dv: np.ndarray

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def slice(self, a: int, b: int) -> "AdcTruth":
        return AdcTruth(self.t[a:b], self.alt[a:b], self.f_b[a:b], self.dtheta[a:b], self.dv[a:b])


@dataclass(frozen=True)
class TruthState:
    """The state at one time (the CONVENTIONS sidecar's ``[initial]`` at t = 0)."""

    t: float
    lat: float
    lon: float
    alt: float
    vel_ned: np.ndarray
    q: np.ndarray
    euler: np.ndarray
    omega_b: np.ndarray
    f_b: np.ndarray


@dataclass(frozen=True)
class Phase:
    """A named part of the flight plan, [t0, t1] s (``key`` names the scenario item)."""

    t0: float
    t1: float
    name: str
    key: str = ""


# =====================================================================================
# planner
# =====================================================================================
