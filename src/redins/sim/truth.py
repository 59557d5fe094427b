"""Truth types of the simulator: samples, ADC-rate samples, one state, plan phases.

SI units; lat/lon in rad, altitude WGS84 ellipsoidal; frames: NED navigation frame, body
frame forward-right-down; q is q_b→n scalar first (``/work/shared/CONVENTIONS.md``).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from redins.core import rotations as rot
from redins.sim.module_model import strictly_increasing
from redins.core import lazy

pd = lazy.module("pandas")


_VECTORS = ("euler", "omega_b", "f_b", "dtheta", "dv")
"""Optional (m, 3) fields of :class:`TruthChunk`."""


@dataclass
class TruthChunk:
    """Truth samples of one chunk, m epochs: the one truth type of the simulator (the
    trajectory generator writes it, the inertial and auxiliary-sensor models and the
    evaluation read it). SI units, angles in rad.

    Attributes
    ----------
    t : ndarray, shape (m,)
        Time, s, strictly increasing.
    lat, lon : ndarray, shape (m,)
        Geodetic latitude and longitude, rad (WGS84).
    alt : ndarray, shape (m,)
        Height above the WGS84 ellipsoid, m.
    vel_ned : ndarray, shape (m, 3)
        Velocity over ground in the NED frame, m/s.
    q : ndarray, shape (m, 4)
        Attitude quaternion q_b→n (body forward-right-down to NED), scalar first, w ≥ 0.
    euler : ndarray, shape (m, 3), optional
        Roll, pitch, heading, rad (heading in (−π, π]).
    omega_b : ndarray, shape (m, 3), optional
        Angular rate ω_ib^b in the body frame at t, rad/s.
    f_b : ndarray, shape (m, 3), optional
        Specific force in the body frame at t, m/s².
    dtheta, dv : ndarray, shape (m, 3), optional
        ∫ω_ib^b dt (rad) and ∫f^b dt (m/s) over (t − 1/rate, t] (NaN where not defined).
    airspeed : ndarray, shape (m,), optional
        True airspeed including gusts, m/s.
    wind_ned : ndarray, shape (m, 3) or (3,), optional
        Total wind (steady + gust) in NED, m/s; a (3,) constant is broadcast to (m, 3).
    temp_c : ndarray, shape (m,), optional
        Housing temperature, °C (the flight truth has none: ``sim.temperature``).

    Fields left ``None`` are not known; a model that needs one says so.

    Raises
    ------
    ValueError
        A field whose shape does not match m epochs, or t not strictly increasing.
    """

    t: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    alt: np.ndarray
    vel_ned: np.ndarray
    q: np.ndarray
    euler: np.ndarray | None = None
    omega_b: np.ndarray | None = None
    f_b: np.ndarray | None = None
    dtheta: np.ndarray | None = None
    dv: np.ndarray | None = None
    airspeed: np.ndarray | None = None
    wind_ned: np.ndarray | None = None
    temp_c: np.ndarray | None = None

    def __post_init__(self):
        # float64 arrays pass through as they are (views, no copies)
        t = np.asarray(self.t, dtype=float).ravel()
        m = t.size
        self.t = t
        for name in ("lat", "lon", "alt", "airspeed", "temp_c"):
            v = getattr(self, name)
            if v is None:
                continue
            a = np.asarray(v, dtype=float).ravel()
            if a.size != m:
                raise ValueError(f"TruthChunk.{name}: {a.size} values for {m} epochs")
            setattr(self, name, a)
        for name, width in (("vel_ned", 3), ("q", 4)) + tuple((n, 3) for n in _VECTORS):
            v = getattr(self, name)
            if v is None:
                continue
            a = np.asarray(v, dtype=float)
            if a.ndim != 2 or a.shape != (m, width):
                if a.size != m * width:
                    raise ValueError(f"TruthChunk.{name}: shape {a.shape}, expected ({m}, {width})")
                a = a.reshape(m, width)
            setattr(self, name, a)
        if self.wind_ned is not None:
            w = np.asarray(self.wind_ned, dtype=float)
            if w.shape != (m, 3):
                if w.size == 3:
                    w = np.broadcast_to(w.reshape(-1, 3), (m, 3))
                elif w.size == 3 * m:
                    w = w.reshape(m, 3)
                else:
                    raise ValueError(f"TruthChunk.wind_ned: shape {w.shape}, expected ({m}, 3) or (3,)")
            self.wind_ned = w
        if m > 1 and not strictly_increasing(t):
            raise ValueError("TruthChunk.t must be strictly increasing")

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def present_fields(self) -> dict[str, np.ndarray]:
        """The fields this chunk has: every field that is not ``None``.

        Returns
        -------
        dict of str to ndarray
            Field name → its array (the attribute itself, not a copy), in the order the
            fields are declared (t, lat, lon, alt, vel_ned, q, then the optional ones that
            are set); units and frames as in the class docstring.
        """
        return {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) is not None}

    @classmethod
    def concatenate(cls, chunks: list["TruthChunk"]) -> "TruthChunk":
        """One chunk of consecutive chunks (a field is kept where every chunk has it)."""
        names = [f.name for f in fields(cls)]
        return cls(**{n: (np.concatenate([getattr(c, n) for c in chunks])
                          if all(getattr(c, n) is not None for c in chunks) else None) for n in names})

    def slice(self, a: int, b: int) -> "TruthChunk":
        """Epochs a … b − 1."""
        return TruthChunk(**{f.name: (None if getattr(self, f.name) is None else getattr(self, f.name)[a:b])
                             for f in fields(self)})

    def to_frame(self):
        """pandas DataFrame with the CONVENTIONS truth columns (degrees at this edge).

        Returns
        -------
        pandas.DataFrame
            t s; lat, lon deg; alt m; vn, ve, vd m/s; roll, pitch deg, heading deg in
            [0, 360); qw … qz (q_b→n); airspeed m/s (where known).
        """

        if self.euler is None:
            raise ValueError("TruthChunk.to_frame: the chunk has no euler angles")
        cols = {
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
        }
        if self.airspeed is not None:
            cols["airspeed"] = self.airspeed
        return pd.DataFrame(cols)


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
