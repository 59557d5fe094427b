"""The flight planner: the scenario's route, take-off and landing as command channels.

Turns a :class:`~redins.sim.scenario.Scenario` into command channels (speed, flight-path
angle, track rate, airborne weight; holds joined by smooth-step transitions) and the
WGS84 position grid, manoeuvre by manoeuvre: speed changes, climbs and descents, fly-by
turns aimed from the predicted end of the turn, the final approach and the flare. SI units
(s, m, m/s, rad).
"""

from __future__ import annotations

import math

import numpy as np

from redins.core.errors import ConfigError
from redins.sim.kinematics import G_BANK, GRID_STEP
from redins.sim.profile import _SMAX, _cmd_many, _grid_fill, _rk4_partial, _track_angles
from redins.sim.quadrature import _gl_climb_with, _gl_dist_climb, _gl_nodes, _gl_speed_int, _gl_turn
from redins.sim.rhumb import _brentq, _offset, _rhumb_direct, _rhumb_inverse, _wrap
from redins.sim.scenario import Scenario, Waypoint
from redins.sim.truth import Phase


class _Channel:
    """Holds joined by smooth-step transitions: rows (t_start, t_end, y_from, y_to)."""

    def __init__(self, y0: float):
        self.init = float(y0)
        self.rows: list[tuple[float, float, float, float]] = []  # appended by add() only
        self._arr: np.ndarray | None = None

    @property
    def end(self) -> float:
        return self.rows[-1][1] if self.rows else -math.inf

    @property
    def final(self) -> float:
        return self.rows[-1][3] if self.rows else self.init

    def add(self, ts: float, duration: float, y1: float) -> float:
        if ts < self.end - 1e-9:
            raise RuntimeError("overlapping transitions")  # planner bug
        if duration <= 0.0:
            raise RuntimeError("empty transition")
        self.rows.append((float(ts), float(ts + duration), self.final, float(y1)))
        self._arr = None
        return ts + duration

    def array(self) -> np.ndarray:
        """The rows as a (k, 4) array (kept until the next add(); do not modify it)."""
        if self._arr is None:
            self._arr = (np.ascontiguousarray(np.array(self.rows, dtype=float)) if self.rows
                         else np.zeros((0, 4)))
        return self._arr


_GLX, _GLW = np.polynomial.legendre.leggauss(8)


class _Planner:
    """Turns the scenario's flight plan into command channels and the position grid."""

    def __init__(self, scn: Scenario):
        self.scn = scn
        self.src = scn.source
        st = scn.start
        self.af = scn.airframe
        self.lat0 = math.radians(st.lat)
        self.lon0 = math.radians(st.lon)
        self.h0 = st.alt
        self.chi0 = math.radians(st.heading_deg)
        air = st.airborne
        self.V = _Channel(st.speed)
        self.G = _Channel(math.radians(st.flight_path_deg) if air else 0.0)
        self.R = _Channel(math.radians(st.turn_rate_dps) if air else 0.0)
        self.W = _Channel(1.0 if air else 0.0)
        self.phases: list[Phase] = []
        self.t_end_plan = 0.0
        self.touchdown = None
        self.stop = None
        self._packed = None
        self._brk = None
        self.duration = scn.duration
        # position grid, filled progressively (node i at t = i·GRID_STEP)
        self.H = GRID_STEP
        n0 = 4096 if scn.duration is None else int(math.ceil(scn.duration / GRID_STEP)) + 8
        self.grid = np.zeros((n0, 6))
        self.grid[0, :3] = (self.lat0, self.lon0, self.h0)
        self.n_done = 0  # nodes 0..n_done have positions

    # ---- channels -------------------------------------------------------------------

    def packed(self):
        if self._packed is None:
            R = self.R.array()
            chis = _track_angles(R, self.chi0, self.R.init)
            init = np.array([self.V.init, self.G.init, self.R.init, self.chi0, self.W.init])
            self._packed = (self.V.array(), self.G.array(), R, chis, self.W.array(), init)
        return self._packed

    def _add(self, ch: _Channel, ts: float, T: float, y1: float) -> float:
        self._packed = None
        self._brk = None
        return ch.add(ts, T, y1)

    def _brk_array(self) -> np.ndarray:
        """Sorted start and end times of the V and γ transitions (quadrature breakpoints)."""
        if self._brk is None:
            self._brk = np.sort(np.array([x for ch in (self.V, self.G) for row in ch.rows for x in row[:2]],
                                         dtype=float))
        return self._brk

    def cmd(self, t) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        segV, segG, segR, chiR, segW, init = self.packed()
        return _cmd_many(t, segV, segG, segR, chiR, segW, init)

    def _nodes(self, t0: float, t1: float, extra=()):
        """Composite Gauss-Legendre nodes/weights on [t0, t1], split at the transitions
        (and at ``extra``), ⌈length/5 s⌉ panels of 8 nodes per piece."""
        if not t1 > t0:
            return np.zeros(0), np.zeros(0)
        return _gl_nodes(float(t0), float(t1), self._brk_array(), np.asarray(extra, dtype=float), _GLX, _GLW)

    def _dist_climb(self, t0: float, t1: float) -> tuple[float, float]:
        if t1 <= t0:
            return 0.0, 0.0
        segV, segG, segR, chiR, segW, init = self.packed()
        return _gl_dist_climb(float(t0), float(t1), self._brk_array(), _GLX, _GLW, segV, segG, init[0], init[1])

    def dist(self, t0: float, t1: float) -> float:
        """Horizontal distance flown in [t0, t1] (∫V cosγ dt)."""
        return self._dist_climb(t0, t1)[0]

    def climb(self, t0: float, t1: float) -> float:
        """Altitude gained in [t0, t1] (∫V sinγ dt, exact: ḣ = V sinγ)."""
        return self._dist_climb(t0, t1)[1]

    def time_for_distance(self, t0: float, s: float) -> float:
        if s <= 0.0:
            return t0
        c0 = self.cmd(t0)[0]
        vh = max(float(c0[0] * math.cos(c0[2])), 1.0)
        hi = t0 + 1.2 * s / vh + 10.0
        while self.dist(t0, hi) < s:
            hi = t0 + 2.0 * (hi - t0)
        return _brentq(lambda t: self.dist(t0, t) - s, t0, hi, xtol=1e-7, rtol=1e-14)

    # ---- position grid -----------------------------------------------------------------

    def _ensure(self, n: int):
        if n >= self.grid.shape[0]:
            new = np.zeros((max(n + 1, 2 * self.grid.shape[0]), 6))
            new[: self.grid.shape[0]] = self.grid
            self.grid = new

    def advance(self, t: float):
        """Integrate the grid up to the last node ≤ t (the channels are final up to t)."""
        i1 = int(math.floor(t / self.H + 1e-9))
        if i1 <= self.n_done:
            return
        self._ensure(i1 + 1)
        segV, segG, segR, chiR, segW, init = self.packed()
        _grid_fill(self.grid, self.n_done, i1, self.H, segV, segG, segR, chiR, init)
        self.n_done = i1

    def position(self, t: float):
        """(lat, lon, alt) at t (channels final up to t)."""
        self.advance(t)
        i = int(math.floor(t / self.H + 1e-9))
        i = min(i, self.n_done)
        segV, segG, segR, chiR, segW, init = self.packed()
        return _rk4_partial(self.grid, i, t - i * self.H, self.H, segV, segG, segR, chiR, init)

    # ---- manoeuvres -------------------------------------------------------------------

    def plan_speed(self, t0: float, v_target: float, a_max: float) -> None:
        t0 = max(t0, self.V.end)
        dv = v_target - self.V.final
        if abs(dv) > 1e-9:
            self._add(self.V, t0, abs(dv) * _SMAX / a_max, v_target)

    def _gamma_prof(self, t0, g_cur, g_pk, th, tp):
        """Tentative γ transitions [(ts, T, from, to)]: g_cur → g_pk, hold th, → 0."""
        rows = []
        t = t0
        if abs(g_pk - g_cur) > 1e-12:
            rows.append((t, tp, g_cur, g_pk))
            t += tp
        t += th
        rows.append((t, tp, g_pk, 0.0))
        return rows, t + tp

    def _climb_with(self, t0, rows, t_end):
        """Altitude change over [t0, t_end] with γ given by tentative rows (γ before the
        first row = its 'from' value)."""
        if not t_end > t0:
            return 0.0
        segV, segG, segR, chiR, segW, init = self.packed()
        return _gl_climb_with(float(t0), float(t_end), self._brk_array(), _GLX, _GLW, segV, init[0],
                              np.array(rows, dtype=float).reshape(-1, 4))

    def plan_altitude(self, t_ref: float, h_ref: float, h_target: float) -> float:
        """Schedule γ so that the altitude (h_ref at t_ref) reaches h_target; returns the
        time the level-off ends (or the start time if nothing is to be done)."""
        t0 = max(t_ref, self.G.end)
        h0 = h_ref + self.climb(t_ref, t0)
        dh = h_target - h0
        g_cur = self.G.final
        tp = self.af.pitch_time
        if abs(dh) < 0.01 and g_cur == 0.0:
            return t0
        gc = math.radians(self.af.climb_angle_deg) if dh > 0 else -math.radians(self.af.descent_angle_deg)
        if g_cur != 0.0 and math.copysign(1.0, g_cur) == math.copysign(1.0, dh) and \
                abs(g_cur) > abs(gc):
            gc = g_cur  # keep the steeper current climb/descent angle

        def f(th, gpk):
            rows, te = self._gamma_prof(t0, g_cur, gpk, th, tp)
            return self._climb_with(t0, rows, te) - dh

        f0 = f(0.0, gc)
        if (f0 > 0) == (dh > 0) or abs(f0) < 1e-9:
            # even the shortest manoeuvre at gc overshoots: lower the peak angle
            if g_cur == 0.0:
                gpk = _brentq(lambda g: f(0.0, g), 1e-9 * math.copysign(1, gc), gc, xtol=1e-13)
                th = 0.0
            else:
                gpk, th = g_cur, 0.0  # level off now (accept the small overshoot)
        else:
            gpk = gc
            th_hi = abs(dh) / (max(self.cmd(t0)[0, 0], 1.0) * abs(math.sin(gc))) + 10.0
            for _ in range(60):
                if (f(th_hi, gc) > 0) == (dh > 0):
                    break
                th_hi *= 2.0
            else:
                raise RuntimeError("altitude plan: no bracket")
            th = _brentq(lambda x: f(x, gc), 0.0, th_hi, xtol=1e-8)
        rows, te = self._gamma_prof(t0, g_cur, gpk, th, tp)
        for ts, T, _, y1 in rows:
            self._add(self.G, ts, T, y1)
        return te

    def turn_profile(self, vh: float, dchi: float):
        tr = self.af.roll_time
        rmax = min(math.radians(self.af.max_turn_rate_dps),
                   G_BANK * math.tan(math.radians(self.af.max_bank_deg)) / max(vh, 1.0))
        a = abs(dchi)
        if a >= rmax * tr:
            rc, th = rmax, a / rmax - tr
        else:
            rc, th = a / tr, 0.0
        return math.copysign(rc, dchi), tr, th

    def turn_displacement(self, ts: float, rc: float, tr: float, th: float):
        """(along, right) displacement (m) of a turn starting at ts, in its inbound frame."""
        segV, segG, segR, chiR, segW, init = self.packed()
        return _gl_turn(float(ts), float(rc), float(tr), float(th), self._brk_array(), _GLX, _GLW,
                        segV, segG, init[0], init[1])

    def plan_turn(self, tL: float, PL, chi_in: float, W, N, key: str, key_next: str) -> float:
        """Turn from the leg (start tL at PL, track chi_in) onto the rhumb line towards N:
        a fly-by turn at W (fly-over for turns above 120°), or with W None a turn now
        ("direct to"). The outbound track is aimed from the predicted end of the turn, so
        errors of the prediction never accumulate. Returns the time the turn ends."""
        lat_n, lon_n = N
        if W is None:
            D = 0.0
            dchi = _wrap(_rhumb_inverse(PL[0], PL[1], lat_n, lon_n, PL[2])[0] - chi_in)
        else:
            brg, d0 = _rhumb_inverse(PL[0], PL[1], W[0], W[1], PL[2])
            D = d0 * math.cos(_wrap(brg - chi_in))
            dchi = _wrap(_rhumb_inverse(W[0], W[1], lat_n, lon_n, PL[2])[0] - chi_in)
        ts = self.time_for_distance(tL, D)
        converged = False
        d_next = math.inf
        for _ in range(20):
            if abs(dchi) < 1e-9:
                converged = True
                break
            c = self.cmd(ts)[0]
            rc, tr, th = self.turn_profile(c[0] * math.cos(c[2]), dchi)
            x, y = self.turn_displacement(ts, rc, tr, th)
            lead = 0.0
            if W is not None and abs(dchi) <= math.radians(120.0):
                lead = math.hypot(x, y) / (2.0 * math.cos(0.5 * dchi))
            ts_new = self.time_for_distance(tL, max(D - lead, 0.0))
            if abs(ts_new - ts) > 1e-6:
                ts = ts_new
                c = self.cmd(ts)[0]
                rc, tr, th = self.turn_profile(c[0] * math.cos(c[2]), dchi)
                x, y = self.turn_displacement(ts, rc, tr, th)
            h_s = PL[2] + self.climb(tL, ts)
            s_lat, s_lon = _rhumb_direct(PL[0], PL[1], chi_in, self.dist(tL, ts), h_s)
            e_lat, e_lon = _offset(s_lat, s_lon, h_s, chi_in, x, y)
            brg_n, d_next = _rhumb_inverse(e_lat, e_lon, lat_n, lon_n, h_s)
            new = _wrap(brg_n - chi_in)
            if new * dchi < 0.0 and abs(new - dchi) > math.pi:
                new += math.copysign(2.0 * math.pi, dchi)  # keep turning the same way past 180°
            if abs(new - dchi) < 1e-10:
                dchi = new
                converged = True
                break
            dchi = new
        if abs(dchi) < 1e-9:
            return ts
        c = self.cmd(ts)[0]
        vh = c[0] * math.cos(c[2])
        rc, tr, th = self.turn_profile(vh, dchi)
        radius = vh / abs(rc)
        if not converged or d_next < 2.0 * radius or abs(dchi) > 1.5 * math.pi:
            raise ConfigError(
                f"{self.src}: key '{key_next}': the point cannot be reached from the turn at "
                f"'{key}' (turn radius {radius:.0f} m, {math.degrees(abs(dchi)):.0f}° turn); "
                "move it further away or add a waypoint in between")
        self._add(self.R, ts, tr, rc)
        te = self._add(self.R, ts + tr + th, tr, 0.0)
        self.phases.append(Phase(ts, te, "turn", key))
        return te

    # ---- the plan ---------------------------------------------------------------------

    def run(self) -> None:
        scn = self.scn
        st = scn.start
        t = st.hold
        if st.hold > 0:
            self.phases.append(Phase(0.0, st.hold, "parked" if not st.airborne else "steady", "start"))
        h_gnd = st.alt
        if scn.takeoff is not None:
            to = scn.takeoff
            t_rot = self._add(self.V, t, to.rotate_speed * _SMAX / to.accel, to.rotate_speed)
            self.phases.append(Phase(t, t_rot, "takeoff roll", "takeoff"))
            self._add(self.W, t_rot, to.rotation_time, 1.0)
            t_air = self._add(self.G, t_rot, to.rotation_time, math.radians(to.climb_angle_deg))
            self.phases.append(Phase(t_rot, t_air, "rotation", "takeoff"))
            gained = self.climb(t_rot, t_air)
            if to.turn_height > gained:
                v = to.rotate_speed * math.sin(math.radians(to.climb_angle_deg))
                t_top = t_air + (to.turn_height - gained) / v
            else:
                t_top = t_air
            self.phases.append(Phase(t_air, t_top, "initial climb", "takeoff"))
            t = t_top
        elif not st.airborne:
            self.t_end_plan = st.hold
            return

        if not scn.route.waypoints and scn.landing is None:
            if scn.takeoff is not None:
                lat, lon, alt = self.position(t)
                self.t_end_plan = self.plan_altitude(t, alt, h_gnd + scn.takeoff.turn_height)
            else:
                self.t_end_plan = t
            return
        self._fly(t, self._targets())

    def _targets(self):
        """Iterator over (Waypoint, key, kind) with kind 'route'/'arrival'/'if'/'final'."""
        scn = self.scn
        wps = scn.route.waypoints
        land = scn.landing

        def gen():
            if wps:
                n_pass = 0
                while True:
                    for i, w in enumerate(wps):
                        yield w, f"route.waypoints.{i}", "route", i
                    n_pass += 1
                    if scn.route.repeat == "fill":
                        if not self._another_pass():
                            break
                    elif n_pass >= scn.route.repeat:
                        break
            if land is not None:
                for i, w in enumerate(land.arrival):
                    yield w, f"landing.arrival.{i}", "arrival", i
                yield self._if_point(), "landing", "if", 0
                yield self._threshold(), "landing", "final", 0

        return gen()

    def _threshold(self) -> Waypoint:
        land = self.scn.landing
        st = self.scn.start
        return Waypoint(lat=land.lat if land.lat is not None else st.lat,
                        lon=land.lon if land.lon is not None else st.lon,
                        alt=land.alt if land.alt is not None else st.alt,
                        speed=land.approach_speed)

    def _landing_heading(self) -> float:
        land = self.scn.landing
        return math.radians(land.heading_deg if land.heading_deg is not None else self.scn.start.heading_deg)

    def _if_point(self) -> Waypoint:
        land = self.scn.landing
        thr = self._threshold()
        s_gs = land.approach_height / math.tan(math.radians(land.glide_slope_deg))
        s_if = s_gs + 0.5 * land.approach_speed * self.af.pitch_time + land.intercept_distance
        lat, lon = _rhumb_direct(math.radians(thr.lat), math.radians(thr.lon),
                                 self._landing_heading() + math.pi, s_if, thr.alt)
        return Waypoint(lat=math.degrees(lat), lon=math.degrees(lon),
                        alt=thr.alt + land.approach_height, speed=land.approach_speed)

    def _another_pass(self) -> bool:
        """'fill': is there time for one more pass of the route and the landing?"""
        scn = self.scn
        wps = scn.route.waypoints
        t_now = self._fill_clock
        pts = [(math.radians(w.lat), math.radians(w.lon), w.speed) for w in wps]
        t_pass = 0.0
        for a, b in zip(pts, pts[1:] + pts[:1]):
            t_pass += _rhumb_inverse(a[0], a[1], b[0], b[1], 0.0)[1] / b[2]
        t_pass = 1.1 * t_pass + 30.0 * len(pts)
        land = scn.landing
        home = [(math.radians(w.lat), math.radians(w.lon), w.speed) for w in land.arrival]
        ifp, thr = self._if_point(), self._threshold()
        home += [(math.radians(ifp.lat), math.radians(ifp.lon), ifp.speed),
                 (math.radians(thr.lat), math.radians(thr.lon), thr.speed)]
        t_home = 0.0
        for a, b in zip([pts[-1]] + home[:-1], home):
            t_home += _rhumb_inverse(a[0], a[1], b[0], b[1], 0.0)[1] / b[2]
        t_home = 1.2 * t_home + 60.0 * len(home) + land.derotation_time \
            + land.approach_speed * _SMAX / land.decel + 300.0
        if self._last_pass_time is not None:
            t_pass = max(t_pass, self._last_pass_time)
        return t_now + t_pass + t_home < self.duration

    def _fly(self, t: float, targets) -> None:
        scn = self.scn
        af = self.af
        self._fill_clock = t
        self._last_pass_time = None
        pass_start = None
        it = iter(targets)
        cur = next(it, None)
        tL = t
        lat, lon, alt = self.position(tL)
        # first: turn towards the first target, now
        if cur is not None and cur[2] != "final":
            w, key, kind, _ = cur
            self.plan_speed(tL, w.speed, af.max_accel)
            self.plan_altitude(tL, alt, w.alt)
            te = self.plan_turn(tL, (lat, lon, alt), self._chi(tL), None,
                                (math.radians(w.lat), math.radians(w.lon)),
                                "takeoff" if scn.takeoff is not None else "start", key)
            tL = te
        while cur is not None:
            w, key, kind, index = cur
            if self.duration is not None and tL > self.duration:
                if scn.landing is not None:
                    raise ConfigError(
                        f"{self.src}: key 'duration': the landing ends after the duration "
                        f"{self.duration:.0f} s (the plan reaches '{key}' only at {tL:.0f} s)")
                break
            lat, lon, alt = self.position(tL)
            if kind == "final":
                self._final_approach(tL, (lat, lon, alt))
                return
            if kind == "route" and index == 0:
                if pass_start is not None:
                    self._last_pass_time = tL - pass_start
                pass_start = tL
            self.plan_speed(tL, w.speed, af.max_accel)
            self.plan_altitude(tL, alt, w.alt)
            self._fill_clock = tL
            nxt = next(it, None)
            if nxt is None:
                self.phases.append(Phase(tL, tL, "leg", key))
                self.t_end_plan = max(tL, self.G.end, self.V.end)
                return
            wn = nxt[0]
            t0 = tL
            te = self.plan_turn(tL, (lat, lon, alt), self._chi(tL),
                                (math.radians(w.lat), math.radians(w.lon)),
                                (math.radians(wn.lat), math.radians(wn.lon)), key, nxt[1])
            self.phases.append(Phase(t0, te, "leg", key))
            tL = te
            cur = nxt
        self.t_end_plan = max(tL, self.G.end, self.V.end)

    def _chi(self, t: float) -> float:
        return float(self.cmd(t)[0, 6])

    def _final_approach(self, tL: float, PL) -> None:
        land = self.scn.landing
        thr = self._threshold()
        lat_t, lon_t, h_thr = math.radians(thr.lat), math.radians(thr.lon), thr.alt
        gs = math.radians(land.glide_slope_deg)
        tp = self.af.pitch_time
        chi = self._chi(tL)
        brg, d0 = _rhumb_inverse(PL[0], PL[1], lat_t, lon_t, PL[2])
        D = d0 * math.cos(_wrap(brg - chi))
        t0 = max(tL, self.G.end)
        h0 = PL[2] + self.climb(tL, t0)
        c0 = self.cmd(t0)[0]
        s_need = (h0 - h_thr) / math.tan(gs) + 0.5 * c0[0] * tp
        s_flown = self.dist(tL, t0)
        t_gs = t0 if D - s_need <= s_flown else self.time_for_distance(tL, D - s_need)
        t_hold = self._add(self.G, t_gs, tp, -gs)
        self.phases.append(Phase(tL, t_gs, "final", "landing"))
        h_gs = h0 + self.climb(t0, t_gs)
        vapp = float(self.cmd(t_hold)[0, 0])
        tf = max(2.0 * land.flare_height / (vapp * math.sin(gs)), 1.0)
        h_hold = h_gs + self.climb(t_gs, t_hold)

        def miss(t_f):
            rows = [(t_f, tf, -gs, 0.0)]
            segV, init = self.packed()[0], self.packed()[5]
            loss = _gl_speed_int(t_hold, t_f, self._brk_array(), _GLX, _GLW, segV, init[0]) * math.sin(-gs) \
                if t_f > t_hold else 0.0
            return h_hold + loss + self._climb_with(t_f, rows, t_f + tf) - h_thr

        hi = t_hold + 2.0 * (h_hold - h_thr) / (vapp * math.sin(gs)) + 60.0
        if miss(t_hold) < 0:
            raise ConfigError(f"{self.src}: key 'landing': the glide path starts too low for "
                              "the flare; raise approach_height or lower flare_height")
        t_f = _brentq(miss, t_hold, hi, xtol=1e-9)
        t_td = self._add(self.G, t_f, tf, 0.0)
        self.phases.append(Phase(t_gs, t_f, "glide path", "landing"))
        self.phases.append(Phase(t_f, t_td, "flare", "landing"))
        t_dr = self._add(self.W, t_td, land.derotation_time, 0.0)
        self.phases.append(Phase(t_td, t_dr, "derotation", "landing"))
        t_stop = self._add(self.V, max(t_dr, self.V.end), vapp * _SMAX / land.decel, 0.0)
        self.phases.append(Phase(t_dr, t_stop, "rollout", "landing"))
        self.touchdown = t_td
        self.stop = t_stop
        self.t_end_plan = t_stop
        if self.duration is not None and t_stop > self.duration:
            raise ConfigError(f"{self.src}: key 'duration': the landing ends at {t_stop:.0f} s, "
                              f"after the duration {self.duration:.0f} s")


# =====================================================================================
# the generator
# =====================================================================================
