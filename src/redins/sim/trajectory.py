"""Truth trajectory of the airplane-type UAV: smooth flight profiles and exact IMU increments.

Motion model (``docs/scenarios.md`` has the full description):

* Commands, functions of time only: ground speed V(t) (3-D inertial speed), flight-path
  angle γ(t), track rate r(t) = χ̇ (track angle χ = ∫r) and an "airborne" weight w(t)
  (0 on the wheels, 1 in flight). Each is a sequence of holds joined by septic smooth-step
  transitions S(u) = 35u⁴ − 84u⁵ + 70u⁶ − 20u⁷ (S', S'', S''' vanish at both ends), so
  V, γ, r, w are C³ and velocity, specific force and angular rate are continuous with
  continuous derivatives.
* NED velocity v = V(cosγ cosχ, cosγ sinχ, −sinγ) and its analytic derivative.
* Attitude (ZYX Euler): roll = coordinated bank atan(V cosγ · χ̇ / g₀) (+ turbulence),
  pitch = γ + angle of attack α (α = α_ref·n·(V_ref/V_air)², load factor n = 1/cos bank),
  heading = χ + crab angle (zero sideslip with respect to the steady wind) (+ turbulence).
  On the ground (w = 0) roll/pitch are the resting attitude and heading the track.
* Position: the WGS84 position ODE (``earth.position_rates``) integrated by RK4 on a
  fixed grid of ``GRID_STEP`` with the analytic velocity, read between the nodes by cubic
  Hermite interpolation (values and ODE derivatives at the nodes).
* Body rate ω_ib^b = ω_nb^b + C_n→b(ω_ie^n + ω_en^n), ω_nb^b from the analytic Euler
  rates; specific force f^b = C_n→b(v̇ⁿ + (2ω_ie^n + ω_en^n)×vⁿ − gⁿ), gⁿ = (0, 0,
  ``earth.gravity``).
* Increments of sample k over (t_{k−1}, t_k]: Δθ = ∫ω_ib^b dt, Δv = ∫f^b dt (f in the
  instantaneous body frame, as an accelerometer integrates). Fast path: the exact
  kinematics are evaluated at CHEB_N Chebyshev nodes of short windows (the grid
  intervals split at every command breakpoint, so that everything is analytic inside a
  window); the samples and the increments come from the Chebyshev series and their
  antiderivative series (≈1e-15 relative to direct evaluation). Reference path
  (``method="simpson"``): direct evaluation at every sample and composite Simpson
  quadrature on sub-steps ≤ ``QUAD_MAX_STEP``.

Every value at a time t is a pure function of t, so chunk boundaries do not change the
results (bit for bit) and different sample rates see the same flight.

Modules: ``planner`` (route, manoeuvres → command channels; ``rhumb`` its geometry and
root finder), ``profile`` (the channels and the position grid), ``kinematics`` (the exact
state at one time), ``quadrature`` (the planner's Gauss-Legendre rule, the Simpson
reference path), ``chebyshev`` (the fast path), ``truth`` (the truth types); this module
holds the generator and re-exports the public names.
Units: SI inside (s, m, m/s, rad, rad/s); lat/lon in rad, altitude WGS84 ellipsoidal.
"""

from __future__ import annotations

import math
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Iterator

import numpy as np

from redins.core import rotations as rot
from redins.sim.chebyshev import _CM, _CX, CHEB_N, CHEB_WINDOW, _cheb_kernel  # noqa: F401 (CHEB_N: re-export)
from redins.sim.kinematics import (G_BANK, GRID_STEP, GUST_KNOT_STEP, N_PAR, P_AOA, P_GBANK, P_GRIDH, P_GUST,
                                   P_HS, P_PHIG, P_SGUST, P_SROLL, P_SYAW, P_THG, P_VREF, P_WD, P_WN,
                                   QUAD_MAX_STEP, _ar1, _quat_rows)
from redins.sim.planner import _Planner
from redins.sim.profile import smoothstep
from redins.sim.quadrature import _simpson_kernel, _states_kernel
from redins.sim.rng import normals
from redins.sim.scenario import Scenario, load_scenario
from redins.sim.truth import AdcTruth, Phase, TruthChunk, TruthState

__all__ = [
    "G_BANK",
    "GRID_STEP",
    "QUAD_MAX_STEP",
    "GUST_KNOT_STEP",
    "TruthChunk",
    "AdcTruth",
    "TruthState",
    "Phase",
    "TrajectoryGenerator",
    "generate",
    "smoothstep",
]


_MIN_PART_SAMPLES = 4096  # a chunk is split over threads in parts of at least this many samples
_POOL: ThreadPoolExecutor | None = None
_POOL_LOCK = threading.Lock()


def default_workers() -> int:
    """Threads for the truth evaluation: the CPUs this process may run on, at most 2."""
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        n = os.cpu_count() or 1
    return max(1, min(2, n))


def _truth_pool() -> ThreadPoolExecutor:
    global _POOL
    with _POOL_LOCK:
        if _POOL is None:
            _POOL = ThreadPoolExecutor(max_workers=3, thread_name_prefix="redins-truth-part")
        return _POOL


class TrajectoryGenerator:
    """Truth of one scenario: ``chunks(rate_hz)`` streams samples with exact increments.

    >>> gen = TrajectoryGenerator(load_scenario("short"))
    >>> for chunk in gen.chunks(1000.0): ...
    """

    def __init__(self, scenario: Scenario | str | Path, workers: int | None = None):
        scn = load_scenario(scenario)
        self.scenario = scn
        self.workers = default_workers() if workers is None else max(1, int(workers))
        """Threads that share the evaluation of each chunk (any number gives the same bits)."""
        pl = _Planner(scn)
        pl.run()
        self.phases: list[Phase] = sorted(pl.phases, key=lambda p: (p.t0, p.t1))
        self.touchdown_time: float | None = pl.touchdown
        self.stop_time: float | None = pl.stop
        self.plan_end: float = pl.t_end_plan
        if scn.duration is not None:
            self.duration = float(scn.duration)
        else:
            self.duration = float(pl.t_end_plan + 60.0)
        if self.stop_time is not None and self.stop_time < self.duration:
            self.phases.append(Phase(self.stop_time, self.duration, "parked", "landing"))
        pl.advance(self.duration + 2.0 * GRID_STEP)
        n = pl.n_done + 1
        self._grid = np.ascontiguousarray(pl.grid[:n])
        self._cmds = pl.packed()
        self._planner = pl

        wind = scn.wind.ned_vector()
        par = np.zeros(N_PAR)
        par[P_GBANK] = G_BANK
        par[P_AOA] = math.radians(scn.airframe.aoa_deg)
        par[P_VREF] = scn.airframe.aoa_ref_speed
        par[P_WN:P_WD + 1] = wind
        if not scn.start.airborne:
            par[P_PHIG] = math.radians(scn.start.roll_deg)
            par[P_THG] = math.radians(scn.start.pitch_deg)
        par[P_HS] = GUST_KNOT_STEP
        par[P_GRIDH] = GRID_STEP
        tb = scn.wind.turbulence
        if tb is not None and (tb.sigma > 0 or any(x > 0 for x in tb.attitude_sigma_deg)):
            par[P_GUST] = 1.0
            par[P_SROLL:P_SYAW + 1] = np.radians(tb.attitude_sigma_deg)
            par[P_SGUST] = tb.sigma
            nk = int(math.ceil(self.duration / GUST_KNOT_STEP)) + 8
            tk = np.maximum(np.arange(nk) - 2.0, 0.0) * GUST_KNOT_STEP  # centre of each basis function
            vk = np.maximum(pl.cmd(tk)[:, 0], 5.0)
            a = np.exp(-GUST_KNOT_STEP * vk / tb.length)
            seed = tb.seed if tb.seed is not None else scn.seed
            rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0x7475726275])
            self._gco = np.ascontiguousarray(_ar1(normals(rng, (nk, 3)), a))
        else:
            self._gco = np.zeros((8, 3))
        self._par = par
        self._wb = self._windows(pl)

    def _windows(self, pl: "_Planner") -> np.ndarray:
        """Window boundaries: every CHEB_WINDOW-th grid node, the last node and every
        command breakpoint (s)."""
        n = self._grid.shape[0]
        t_max = (n - 1) * GRID_STEP
        idx = np.arange(n)
        base = idx[(idx % CHEB_WINDOW == 0) | (idx == n - 1)] * GRID_STEP
        brk = [x for ch in (pl.V, pl.G, pl.R, pl.W) for row in ch.rows for x in row[:2] if 0.0 < x < t_max]
        wb = np.unique(np.concatenate([base, np.array(brk, dtype=float)]))
        keep = np.concatenate([[True], np.diff(wb) > 1e-7])
        return np.ascontiguousarray(wb[keep])

    # ---- public ---------------------------------------------------------------------

    def n_samples(self, rate_hz: float) -> int:
        """Number of samples at rate_hz: k = 1 … floor(duration·rate)."""
        return int(math.floor(self.duration * rate_hz + 1e-9))

    def chunks(self, rate_hz: float, chunk_s: float = 60.0, method: str = "chebyshev") -> Iterator[TruthChunk]:
        """Samples t_k = k/rate, k = 1 … floor(duration·rate), in chunks of chunk_s
        seconds; each carries Δθ, Δv over (t_{k−1}, t_k]. The state at t = 0 is
        :meth:`initial_state`. ``method="simpson"`` is the slower reference path
        (direct evaluation at every sample, composite Simpson increments)."""
        if not rate_hz > 0:
            raise ValueError("rate_hz must be positive")
        if method not in ("chebyshev", "simpson"):
            raise ValueError("method must be 'chebyshev' or 'simpson'")
        n = self.n_samples(rate_hz)
        m = max(1, int(round(chunk_s * rate_hz)))
        k = 1
        while k <= n:
            k1 = min(n + 1, k + m)
            yield self._run(k, k1, float(rate_hz), method)
            k = k1

    def epoch_chunks(self, rate_hz: float, n: int, chunk_s: float = 60.0) -> Iterator[tuple["AdcTruth", TruthChunk]]:
        """The ADC path's truth: per chunk of chunk_s seconds (a whole number of epochs of
        n samples), the samples at rate_hz that the sensor models need (:class:`AdcTruth`)
        and the full truth at the epoch ends (every n-th sample) with the increments over
        each epoch — the same values as :meth:`chunks` at those samples, without
        computing the rest at every sample."""
        if not rate_hz > 0:
            raise ValueError("rate_hz must be positive")
        n = int(n)
        if n < 1:
            raise ValueError("n must be >= 1")
        total = self.n_samples(rate_hz)
        total -= total % n
        m = max(1, int(round(chunk_s * rate_hz / n))) * n
        k = 1
        while k <= total:
            k1 = min(total + 1, k + m)
            yield self._run_epochs(k, k1, float(rate_hz), n)
            k = k1

    def generate(self, rate_hz: float, method: str = "chebyshev") -> TruthChunk:
        """All samples at rate_hz in one chunk (short flights)."""
        return self._run(1, self.n_samples(rate_hz) + 1, float(rate_hz), method)

    def states(self, t) -> TruthChunk:
        """Truth at arbitrary times (no increments: dtheta, dv are NaN)."""
        ts = np.ascontiguousarray(np.atleast_1d(np.asarray(t, dtype=float)))
        m = ts.shape[0]
        o = self._alloc(m)
        _states_kernel(ts, self._flight(), tuple(o[k] for k in self._S_KEYS))
        o["t"][:] = ts
        o["dtheta"][:] = np.nan
        o["dv"][:] = np.nan
        return self._finish(o)

    def initial_state(self) -> TruthState:
        """State at t = 0 (the sidecar's ``[initial]``: the row before the first sample)."""
        s = self.states([0.0])
        return TruthState(t=0.0, lat=float(s.lat[0]), lon=float(s.lon[0]), alt=float(s.alt[0]),
                          vel_ned=s.vel_ned[0].copy(), q=s.q[0].copy(), euler=s.euler[0].copy(),
                          omega_b=s.omega_b[0].copy(), f_b=s.f_b[0].copy())

    def commands(self, t) -> dict[str, np.ndarray]:
        """The command profiles at times t: V, V_dot, gamma, gamma_dot, r, r_dot, chi, w, w_dot."""
        c = self._planner.cmd(t)
        names = ["V", "V_dot", "gamma", "gamma_dot", "r", "r_dot", "chi", "w", "w_dot"]
        return {n: c[:, i] for i, n in enumerate(names)}

    def phase(self, name: str) -> list[Phase]:
        return [p for p in self.phases if p.name == name]

    # ---- internals --------------------------------------------------------------------

    @staticmethod
    def _alloc(m: int) -> dict[str, np.ndarray]:
        o = {k: np.empty(m) for k in ("t", "lat", "lon", "alt", "airspeed")}
        for k in ("vel_ned", "euler", "omega_b", "f_b", "dtheta", "dv", "wind_ned"):
            o[k] = np.empty((m, 3))
        return o

    def _finish(self, o) -> TruthChunk:
        o["euler"][:, 2] = rot.wrap_pi(o["euler"][:, 2])
        if "q" not in o:
            o["q"] = _quat_rows(o["euler"])
        return TruthChunk(**o)

    def _run(self, k0: int, k1: int, rate: float, method: str = "chebyshev") -> TruthChunk:
        m = k1 - k0
        o = self._alloc(m)
        if method == "simpson":
            nsub = max(1, int(math.ceil(1.0 / (rate * QUAD_MAX_STEP) - 1e-9)))
            _simpson_kernel(k0, k1, rate, nsub, self._flight(), tuple(o[k] for k in self._Q_KEYS))
        else:
            o["q"] = np.empty((m, 4))
            e1, e2 = np.empty(0), np.empty((0, 3))
            self._cheb(k0, k1, rate, 1, (e1, e1, e2, e2, e2), o)
        return self._finish(o)

    _O_KEYS = ("t", "lat", "lon", "alt", "vel_ned", "euler", "q", "omega_b", "f_b", "dtheta", "dv", "airspeed",
               "wind_ned")
    """Output arrays of the Chebyshev kernel (``chebyshev._write_epoch``), in order."""
    _Q_KEYS = tuple(k for k in _O_KEYS if k != "q")
    """Output arrays of the Simpson kernel, in order."""
    _S_KEYS = tuple(k for k in _Q_KEYS if k not in ("t", "dtheta", "dv"))
    """Output arrays of the states kernel, in order."""

    def _flight(self) -> tuple:
        """The flight tuple of the kernels (``kinematics``): command channels, track angles,
        initial commands, position grid, parameter vector, turbulence coefficients."""
        segV, segG, segR, chiR, segW, init = self._cmds
        return (segV, segG, segR, chiR, segW, init, self._grid, self._par, self._gco)

    def _cheb(self, k0: int, k1: int, rate: float, n: int, s_arr, o) -> None:
        """_cheb_kernel over samples k0 ≤ k < k1, split into up to ``self.workers``
        contiguous parts run on threads (the kernel releases the GIL). Parts start at an
        epoch start (k ≡ 1 mod n), and every sample is a pure function of its time, so any
        split gives the one-call result bit for bit (see test_chunked_equals_unchunked)."""
        win = (self._wb, _CX, _CM)
        fl = self._flight()
        m = k1 - k0
        parts = max(1, min(int(self.workers), m // _MIN_PART_SAMPLES))
        bounds = [k0]
        for p in range(1, parts):
            kb = k0 + (m * p) // parts
            kb -= (kb - 1) % n
            if bounds[-1] < kb < k1:
                bounds.append(kb)
        bounds.append(k1)

        def part(ka, kb):
            ia, ib = ka - k0, kb - k0
            ja = (ka - 1) // n - (k0 - 1) // n
            jb = (kb - 1) // n - (k0 - 1) // n
            ss = tuple(x[ia:ib] for x in s_arr) if n > 1 else s_arr
            _cheb_kernel(ka, kb, rate, n, win, fl, ss, tuple(o[k][ja:jb] for k in self._O_KEYS))

        futs = [_truth_pool().submit(part, ka, kb) for ka, kb in zip(bounds[1:-1], bounds[2:])]
        part(bounds[0], bounds[1])
        for f in futs:
            f.result()

    def _run_epochs(self, k0: int, k1: int, rate: float, n: int):
        """ADC-rate samples k0 ≤ k < k1 for the sensor models (t, alt, f_b, Δθ, Δv) and
        the truth at the epoch ends among them (k ≡ 0 mod n) with the increments summed
        over each epoch's n samples."""
        m = k1 - k0
        me = (k1 - 1) // n - (k0 - 1) // n
        s = AdcTruth(np.empty(m), np.empty(m), np.empty((m, 3)), np.empty((m, 3)), np.empty((m, 3)))
        o = self._alloc(me)
        o["q"] = np.empty((me, 4))
        self._cheb(k0, k1, rate, n, (s.t, s.alt, s.f_b, s.dtheta, s.dv), o)
        return s, self._finish(o)


def generate(scenario: Scenario | str | Path, rate_hz: float) -> TruthChunk:
    """The whole truth of a (short) scenario at rate_hz, in memory."""
    return TrajectoryGenerator(scenario).generate(rate_hz)
