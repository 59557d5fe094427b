"""Flight scenarios of the airplane-type UAV simulator: the TOML schema as pydantic models.

A scenario is a TOML file ``redins/presets/scenarios/<name>.toml`` (shipped presets
``paper``, ``short``, ``static``) or any path; :func:`load_scenario` reads and validates it
with :func:`redins.core.config.validate`, so an invalid file is refused with a message naming
the file, the key and the reason. Unknown keys are refused in the sections defined here
(a typo never falls back silently to a default); the sections owned by the rest of the
simulator (``[sensors]``, ``[geometry]``, ``[aux]``, ``[faults]``, ``[gnss]``,
``[temperature]``, ``[output]``) are passed through permissively.

Units in the file: latitude/longitude in degrees, every other angle in degrees with a
``_deg`` (or ``_dps`` = °/s) suffix in its key, lengths in m (altitudes WGS84
ellipsoidal), speeds in m/s (ground speed), times in s, rates in Hz. The model keeps these
file units; :mod:`redins.sim.trajectory` converts them to SI once. The schema, the
defaults and the motion model are documented in ``docs/scenarios.md``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationInfo, field_validator

from redins.core.config import load_model, preset_names, preset_path

__all__ = [
    "Start",
    "Airframe",
    "Takeoff",
    "Waypoint",
    "Route",
    "Landing",
    "Turbulence",
    "Wind",
    "Rates",
    "SensorsSection",
    "GeometrySection",
    "Scenario",
    "load_scenario",
    "scenario_names",
]

Finite = Annotated[float, Field(allow_inf_nan=False)]
Pos = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNeg = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Lat = Annotated[float, Field(ge=-85.0, le=85.0, allow_inf_nan=False)]
Lon = Annotated[float, Field(ge=-180.0, le=360.0, allow_inf_nan=False)]
Alt = Annotated[float, Field(ge=-1000.0, le=20000.0, allow_inf_nan=False)]
Speed = Annotated[float, Field(gt=0.0, le=150.0, allow_inf_nan=False)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Start(_Strict):
    """Initial state. On the ground (``speed = 0``) the vehicle rests at ``alt`` with the
    ground attitude ``roll_deg``/``pitch_deg``; with ``speed > 0`` it starts airborne in
    steady flight (flight-path angle, turn rate) at ``alt``.

    Attributes
    ----------
    lat, lon : float
        Start point, deg (the runway threshold for a take-off); lat in [−85, 85], lon in
        [−180, 360].
    alt : float, default 0
        Ellipsoidal (WGS84) height of the ground or of the airborne start, m.
    heading_deg : float, default 0
        Runway direction, deg; for an airborne start the initial track.
    hold : float, default 60
        Time at rest (or in steady flight) before the plan starts, s: the alignment window.
    speed : float, default 0
        Ground speed, m/s, in [0, 150]; > 0 starts airborne in steady flight.
    flight_path_deg : float, default 0
        Steady flight-path angle, deg, in [−30, 30]; airborne start only.
    turn_rate_dps : float, default 0
        Steady turn rate, °/s, in [−20, 20]; airborne start only, and refused where the
        coordinated turn would need a bank over 60°.
    roll_deg, pitch_deg : float, default 0
        Attitude at rest on the gear, deg (roll in [−90, 90], pitch in [−80, 80]).
    """

    lat: Lat
    lon: Lon
    alt: Alt = 0.0
    heading_deg: Finite = 0.0
    hold: NonNeg = 60.0
    speed: Annotated[float, Field(ge=0.0, le=150.0, allow_inf_nan=False)] = 0.0
    flight_path_deg: Annotated[float, Field(ge=-30.0, le=30.0, allow_inf_nan=False)] = 0.0
    turn_rate_dps: Annotated[float, Field(ge=-20.0, le=20.0, allow_inf_nan=False)] = 0.0
    roll_deg: Annotated[float, Field(ge=-90.0, le=90.0, allow_inf_nan=False)] = 0.0
    pitch_deg: Annotated[float, Field(ge=-80.0, le=80.0, allow_inf_nan=False)] = 0.0

    @property
    def airborne(self) -> bool:
        return self.speed > 0.0

    @field_validator("flight_path_deg", "turn_rate_dps")
    @classmethod
    def _only_airborne(cls, v: float, info: ValidationInfo) -> float:
        if v != 0.0 and info.data.get("speed", 1.0) == 0.0:
            raise ValueError("only meaningful for an airborne start (speed > 0)")
        return v

    @field_validator("turn_rate_dps")
    @classmethod
    def _bank_ok(cls, v: float, info: ValidationInfo) -> float:
        spd = info.data.get("speed", 0.0)
        if v != 0.0 and spd > 0.0:
            bank = math.degrees(math.atan(spd * math.cos(math.radians(info.data.get("flight_path_deg", 0.0)))
                                          * math.radians(abs(v)) / 9.80665))
            if bank > 60.0:
                raise ValueError(f"the steady turn needs a bank of {bank:.1f}° (more than 60°)")
        return v


class Airframe(_Strict):
    """Manoeuvre limits and the angle-of-attack model of the airframe.

    Attributes
    ----------
    aoa_deg : float, default 3
        Trim angle of attack at ``aoa_ref_speed`` and 1 g, deg, in [0, 15].
    aoa_ref_speed : float, default 35
        Airspeed of ``aoa_deg``, m/s.
    max_bank_deg : float, default 30
        Bank limit of the turns, deg, in (0, 60].
    max_turn_rate_dps : float, default 3
        Turn-rate limit, °/s, in (0, 20].
    roll_time : float, default 4
        Duration of roll-in and roll-out, s, in [0.5, 60].
    max_accel : float, default 0.5
        Peak longitudinal acceleration of in-flight speed changes, m/s², in (0, 5].
    climb_angle_deg : float, default 5
        Flight-path angle of climbs, deg, in (0, 20].
    descent_angle_deg : float, default 4
        Flight-path angle of en-route descents, deg, in (0, 20].
    pitch_time : float, default 5
        Duration of each flight-path-angle transition, s, in [0.5, 120].
    """

    aoa_deg: Annotated[float, Field(ge=0.0, le=15.0, allow_inf_nan=False)] = 3.0
    aoa_ref_speed: Speed = 35.0
    max_bank_deg: Annotated[float, Field(gt=0.0, le=60.0, allow_inf_nan=False)] = 30.0
    max_turn_rate_dps: Annotated[float, Field(gt=0.0, le=20.0, allow_inf_nan=False)] = 3.0
    roll_time: Annotated[float, Field(ge=0.5, le=60.0, allow_inf_nan=False)] = 4.0
    max_accel: Annotated[float, Field(gt=0.0, le=5.0, allow_inf_nan=False)] = 0.5
    climb_angle_deg: Annotated[float, Field(gt=0.0, le=20.0, allow_inf_nan=False)] = 5.0
    descent_angle_deg: Annotated[float, Field(gt=0.0, le=20.0, allow_inf_nan=False)] = 4.0
    pitch_time: Annotated[float, Field(ge=0.5, le=120.0, allow_inf_nan=False)] = 5.0


class Takeoff(_Strict):
    """Take-off roll along the start heading, rotation, straight initial climb.

    Attributes
    ----------
    rotate_speed : float, default 20
        Lift-off speed, m/s.
    accel : float, default 2
        Peak acceleration of the take-off roll, m/s², in (0, 10].
    rotation_time : float, default 4
        Duration of the rotation (airborne weight 0 → 1, flight-path angle 0 →
        ``climb_angle_deg``), s, in [0.5, 30].
    climb_angle_deg : float, default 6
        Flight-path angle of the initial climb, deg, in (0, 20].
    turn_height : float, default 100
        Height above the runway of the first turn, m.
    """

    rotate_speed: Speed = 20.0
    accel: Annotated[float, Field(gt=0.0, le=10.0, allow_inf_nan=False)] = 2.0
    rotation_time: Annotated[float, Field(ge=0.5, le=30.0, allow_inf_nan=False)] = 4.0
    climb_angle_deg: Annotated[float, Field(gt=0.0, le=20.0, allow_inf_nan=False)] = 6.0
    turn_height: NonNeg = 100.0


class Waypoint(_Strict):
    """A point of the route: the leg *to* it is flown at ``speed``; the altitude change
    towards ``alt`` starts at the beginning of that leg.

    Attributes
    ----------
    lat, lon : float
        Position, deg.
    alt : float
        Ellipsoidal height, m, in [−1000, 20000].
    speed : float
        Ground speed of the leg to this point, m/s, in (0, 150].
    """

    lat: Lat
    lon: Lon
    alt: Alt
    speed: Speed


class Route(_Strict):
    """The waypoints flown in order; ``repeat`` times, or ``"fill"``: repeated as long as
    the landing can still be completed within ``duration``.

    Attributes
    ----------
    waypoints : list of Waypoint, default []
        The points, flown in order.
    repeat : int or "fill", default 1
        Number of passes (1 … 10000), or ``"fill"`` (needs ``[landing]`` and
        ``duration``).
    """

    waypoints: list[Waypoint] = Field(default_factory=list)
    repeat: Annotated[int, Field(ge=1, le=10000)] | Literal["fill"] = 1


class Landing(_Strict):
    """Approach and landing: arrival waypoints, a level intercept on the extended
    centre-line, the glide path, flare, touchdown, de-rotation and roll-out to a stop.
    The threshold defaults to the start point and heading.

    Attributes
    ----------
    lat, lon : float, optional
        Runway threshold (the glide path's aiming point), deg; None: the start point.
    alt : float, optional
        Ellipsoidal height of the threshold, m; None: the start's.
    heading_deg : float, optional
        Landing direction, deg; None: the start heading.
    arrival : list of Waypoint, default []
        Waypoints flown once after the route (descent, downwind, base …).
    glide_slope_deg : float, default 3
        Glide-path angle, deg, in [1, 10].
    approach_speed : float, default 25
        Speed from the intercept fix to touchdown, m/s.
    approach_height : float, default 300
        Height above the threshold of the glide-path intercept, m, in [20, 3000].
    intercept_distance : float, default 3000
        Level flight on the centre-line before the intercept, m.
    flare_height : float, default 5
        Height of the flare, m, in (0, 50].
    derotation_time : float, default 3
        After touchdown: airborne weight 1 → 0, s, in [0.5, 30].
    decel : float, default 1.5
        Peak deceleration of the roll-out to a stop, m/s², in (0, 10].
    """

    lat: Lat | None = None
    lon: Lon | None = None
    alt: Alt | None = None
    heading_deg: Finite | None = None
    arrival: list[Waypoint] = Field(default_factory=list)
    glide_slope_deg: Annotated[float, Field(ge=1.0, le=10.0, allow_inf_nan=False)] = 3.0
    approach_speed: Speed = 25.0
    approach_height: Annotated[float, Field(ge=20.0, le=3000.0, allow_inf_nan=False)] = 300.0
    intercept_distance: NonNeg = 3000.0
    flare_height: Annotated[float, Field(gt=0.0, le=50.0, allow_inf_nan=False)] = 5.0
    derotation_time: Annotated[float, Field(ge=0.5, le=30.0, allow_inf_nan=False)] = 3.0
    decel: Annotated[float, Field(gt=0.0, le=10.0, allow_inf_nan=False)] = 1.5


class Turbulence(_Strict):
    """Dryden-type turbulence: gust velocity (first-order Markov, correlation length
    ``length``) felt in the air data, and smooth attitude perturbations it drives.

    Attributes
    ----------
    sigma : float, default 1
        RMS gust velocity per axis, m/s.
    length : float, default 533
        Dryden scale length, m (> 0).
    attitude_sigma_deg : list of 3 float, default [1.0, 0.5, 0.5]
        RMS roll, pitch, yaw perturbation it drives, deg.
    seed : int, optional
        Seed of the gusts; None: the scenario's top-level ``seed``.
    """

    sigma: NonNeg = 1.0
    length: Pos = 533.0
    attitude_sigma_deg: Annotated[list[NonNeg], Field(min_length=3, max_length=3)] = Field(
        default_factory=lambda: [1.0, 0.5, 0.5])
    seed: int | None = None


class Wind(_Strict):
    """Constant wind: either ``ned`` (velocity of the air mass, m/s, NED) or ``speed``
    with ``from_deg`` (meteorological: the direction it blows from). Optional turbulence.

    Attributes
    ----------
    ned : list of 3 float, optional
        Air-mass velocity in NED, m/s.
    speed : float, optional
        Wind speed, m/s (with ``from_deg``; not with ``ned``).
    from_deg : float, optional
        Direction the wind blows from, deg clockwise from north (with ``speed``).
    turbulence : Turbulence, optional
        Gusts on top of the constant wind; None: none.
    """

    ned: Annotated[list[Finite], Field(min_length=3, max_length=3)] | None = None
    speed: NonNeg | None = None
    from_deg: Finite | None = None
    turbulence: Turbulence | None = None

    @field_validator("from_deg")
    @classmethod
    def _one_form(cls, v: float | None, info: ValidationInfo) -> float | None:
        has_speed = info.data.get("speed") is not None
        if info.data.get("ned") is not None and (has_speed or v is not None):
            raise ValueError("give either 'ned' or 'speed' with 'from_deg', not both")
        if has_speed != (v is not None):
            raise ValueError("'speed' and 'from_deg' go together")
        return v

    def ned_vector(self) -> np.ndarray:
        """Wind (air-mass velocity) in NED, m/s.

        Returns
        -------
        ndarray, shape (3,)
            ``ned`` as given, or −speed·(cos from, sin from, 0) from ``speed`` and
            ``from_deg``, or zeros without either, m/s NED.
        """
        if self.ned is not None:
            return np.array(self.ned, dtype=float)
        if self.speed is not None:
            a = math.radians(self.from_deg)
            return np.array([-self.speed * math.cos(a), -self.speed * math.sin(a), 0.0])
        return np.zeros(3)


class Rates(_Strict):
    """Epoch rates (Hz): the IMU/ADC sample rate of the truth increments, the navigation
    epoch rate (the paper's averaging n = imu/nav) and the rate of truth files.

    Attributes
    ----------
    imu : float, default 1000
        Sample rate of the truth increments fed to the sensor models (ADC rate), Hz.
    nav : float, default 100
        Navigation epoch rate, Hz; ``imu/nav`` must be a positive integer.
    truth : float, default 10
        Rate of the truth written to files, Hz.
    """

    imu: Annotated[float, Field(gt=0.0, le=100000.0, allow_inf_nan=False)] = 1000.0
    nav: Annotated[float, Field(gt=0.0, le=100000.0, allow_inf_nan=False)] = 100.0
    truth: Annotated[float, Field(gt=0.0, le=100000.0, allow_inf_nan=False)] = 10.0

    @field_validator("nav")
    @classmethod
    def _integer_ratio(cls, v: float, info: ValidationInfo) -> float:
        imu = info.data.get("imu")
        if imu is not None:
            n = imu / v
            if n < 1.0 - 1e-9 or abs(n - round(n)) > 1e-6:
                raise ValueError(f"imu/nav = {n:g} must be a positive integer (samples averaged per epoch)")
        return v


class SensorsSection(BaseModel):
    """Pass-through for the sensor models: ``preset`` (a name under presets/sensors).

    Attributes
    ----------
    preset : str, default "paper"
        Sensor preset name; other keys are kept as given for the sensor models.
    """

    model_config = ConfigDict(extra="allow", frozen=True)
    preset: str = "paper"


class GeometrySection(BaseModel):
    """Pass-through: sensor axes as in the log sidecar (``shared/CONVENTIONS.md``).

    Attributes
    ----------
    gyro, accel : str, default "pyramid"
        Geometry spec of the gyro and of the accelerometer axes (``"orthogonal"``,
        ``"pyramid"``, ``"cone"``, ``"dodecahedron"``, ``"matrix"``, with parameters).
    alpha_deg : float, default 28.7
        Elevation α of the pyramid / cone axes above the base plane, deg.
    beta_deg : float, default 45
        Azimuth β of the pyramid axes about Z, deg.
    mounting : str or list of list of float, default "upright"
        Instrument-to-body mounting: ``"upright"``, ``"identity"`` or a 3×3 matrix C with
        v_body = C · v_instrument; other keys (``gyro_axes``, ``accel_axes`` …) are
        kept as given.
    """

    model_config = ConfigDict(extra="allow", frozen=True)
    gyro: str = "pyramid"
    accel: str = "pyramid"
    alpha_deg: Finite = 28.7
    beta_deg: Finite = 45.0
    mounting: str | list[list[float]] = "upright"


class Scenario(_Strict):
    """One flight scenario (see ``docs/scenarios.md``). Field order matters: the
    cross-checks of a field see the fields validated before it.

    Attributes
    ----------
    name, description : str, default ""
        Scenario name and free text.
    seed : int, default 0
        Master seed (turbulence uses it unless ``wind.turbulence.seed`` is set).
    start : Start
        Initial state.
    airframe : Airframe
        Manoeuvre limits.
    takeoff : Takeoff, optional
        Take-off (refused with an airborne start); None: the vehicle stays on the
        ground unless it starts airborne.
    landing : Landing, optional
        Landing (needs a flight and start.turn_rate_dps = 0); None: the truth ends in
        flight.
    route : Route
        Waypoints (need a flight and start.turn_rate_dps = 0).
    wind : Wind
        Constant wind and turbulence; its horizontal speed must stay below half the
        lowest flight speed of the scenario.
    rates : Rates
        IMU, navigation and truth rates.
    duration : float, optional
        Length of the truth, s, in (0, 1e6]; required without a flight plan and with
        ``route.repeat = "fill"``.
    sensors : SensorsSection
        Sensor preset (pass-through).
    geometry : GeometrySection
        Sensor axes (pass-through).
    aux, gnss, temperature, output : dict
        Free tables for the rest of the simulator.
    faults : list of dict
        Free fault tables.
    """

    name: str = ""
    description: str = ""
    seed: int = 0
    start: Start
    airframe: Airframe = Field(default_factory=Airframe)
    takeoff: Takeoff | None = None
    landing: Landing | None = None
    route: Route = Field(default_factory=Route)
    wind: Wind = Field(default_factory=Wind)
    rates: Rates = Field(default_factory=Rates)
    duration: Annotated[float, Field(gt=0.0, le=1.0e6, allow_inf_nan=False)] | None = Field(
        default=None, validate_default=True)
    sensors: SensorsSection = Field(default_factory=SensorsSection)
    geometry: GeometrySection = Field(default_factory=GeometrySection)
    aux: dict[str, Any] = Field(default_factory=dict)
    faults: list[dict[str, Any]] = Field(default_factory=list)
    gnss: dict[str, Any] = Field(default_factory=dict)
    temperature: dict[str, Any] = Field(default_factory=dict)
    output: dict[str, Any] = Field(default_factory=dict)

    _source: str = PrivateAttr(default="<scenario>")

    # ---- cross-checks (each error carries the key it is attached to) ----------------

    @field_validator("takeoff")
    @classmethod
    def _takeoff_from_ground(cls, v: Takeoff | None, info: ValidationInfo):
        start = info.data.get("start")
        if v is not None and start is not None and start.airborne:
            raise ValueError("the start is airborne (start.speed > 0): no take-off")
        return v

    @field_validator("landing")
    @classmethod
    def _landing_needs_flight(cls, v: Landing | None, info: ValidationInfo):
        start = info.data.get("start")
        if v is not None and start is not None and not start.airborne and info.data.get("takeoff") is None:
            raise ValueError("a landing needs a flight: add [takeoff] or an airborne start")
        if v is not None and start is not None and start.turn_rate_dps != 0.0:
            raise ValueError("a landing needs start.turn_rate_dps = 0 (the plan flies straight legs)")
        return v

    @field_validator("route")
    @classmethod
    def _route_needs_flight(cls, v: Route, info: ValidationInfo):
        start = info.data.get("start")
        if start is None:
            return v
        if v.waypoints and not start.airborne and info.data.get("takeoff") is None:
            raise ValueError("waypoints need a flight: add [takeoff] or an airborne start")
        if v.waypoints and start.turn_rate_dps != 0.0:
            raise ValueError("waypoints need start.turn_rate_dps = 0 (the plan flies straight legs)")
        if v.repeat == "fill" and info.data.get("landing") is None:
            raise ValueError("repeat = \"fill\" needs a [landing] section")
        if v.repeat == "fill" and not v.waypoints:
            raise ValueError("repeat = \"fill\" needs waypoints")
        return v

    @field_validator("wind")
    @classmethod
    def _wind_below_airspeed(cls, v: Wind, info: ValidationInfo):
        speeds = []
        start = info.data.get("start")
        if start is not None and start.airborne:
            speeds.append(start.speed)
        if info.data.get("takeoff") is not None:
            speeds.append(info.data["takeoff"].rotate_speed)
        if info.data.get("landing") is not None:
            speeds.append(info.data["landing"].approach_speed)
            speeds += [w.speed for w in info.data["landing"].arrival]
        if info.data.get("route") is not None:
            speeds += [w.speed for w in info.data["route"].waypoints]
        w = v.ned_vector()
        wh = math.hypot(w[0], w[1])
        if speeds and wh > 0.5 * min(speeds):
            raise ValueError(f"horizontal wind {wh:.1f} m/s exceeds half the lowest flight speed "
                             f"{min(speeds):.1f} m/s")
        return v

    @field_validator("duration")
    @classmethod
    def _duration_needed(cls, v: float | None, info: ValidationInfo):
        start = info.data.get("start")
        route = info.data.get("route")
        if v is None and start is not None:
            if info.data.get("takeoff") is None and info.data.get("landing") is None and \
                    (route is None or not route.waypoints):
                raise ValueError("a scenario without a flight plan needs a duration")
            if route is not None and route.repeat == "fill":
                raise ValueError("repeat = \"fill\" needs a duration")
        return v

    # ---- helpers ----------------------------------------------------------------------

    @property
    def source(self) -> str:
        """The file this scenario was read from (for error messages)."""
        return self._source

    def with_source(self, source: str | Path) -> "Scenario":
        """Record the file this scenario was read from (in place).

        Parameters
        ----------
        source : str or Path
            The file (kept as a string, for error messages).

        Returns
        -------
        Scenario
            This scenario itself.
        """
        self._source = str(source)
        return self


def scenario_names() -> list[str]:
    """Names of the scenario presets shipped with the package.

    Returns
    -------
    list of str
        Sorted preset names (file names without ``.toml``).
    """
    return preset_names("scenarios")


def load_scenario(name_or_path: str | Path | Scenario) -> Scenario:
    """Load and validate a shipped scenario preset (``"paper"``, ``"short"``,
    ``"static"``) or a TOML file; a :class:`Scenario` is returned unchanged.

    Parameters
    ----------
    name_or_path : str, Path or Scenario
        A preset name, a path to a TOML file, or a scenario.

    Returns
    -------
    Scenario
        The validated scenario, its ``source`` set to the file read.

    Raises
    ------
    redins.core.errors.ConfigError
        Unknown preset, missing file, or a file that does not validate (the message names
        the file, the key and the reason).
    """
    if isinstance(name_or_path, Scenario):
        return name_or_path
    path = preset_path("scenarios", name_or_path)
    return load_model(Scenario, "scenarios", path).with_source(path)
