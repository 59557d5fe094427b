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
    steady flight (flight-path angle, turn rate) at ``alt``."""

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
    """Manoeuvre limits and the angle-of-attack model of the airframe."""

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
    """Take-off roll along the start heading, rotation, straight initial climb."""

    rotate_speed: Speed = 20.0
    accel: Annotated[float, Field(gt=0.0, le=10.0, allow_inf_nan=False)] = 2.0
    rotation_time: Annotated[float, Field(ge=0.5, le=30.0, allow_inf_nan=False)] = 4.0
    climb_angle_deg: Annotated[float, Field(gt=0.0, le=20.0, allow_inf_nan=False)] = 6.0
    turn_height: NonNeg = 100.0


class Waypoint(_Strict):
    """A point of the route: the leg *to* it is flown at ``speed``; the altitude change
    towards ``alt`` starts at the beginning of that leg."""

    lat: Lat
    lon: Lon
    alt: Alt
    speed: Speed


class Route(_Strict):
    """The waypoints flown in order; ``repeat`` times, or ``"fill"``: repeated as long as
    the landing can still be completed within ``duration``."""

    waypoints: list[Waypoint] = Field(default_factory=list)
    repeat: Annotated[int, Field(ge=1, le=10000)] | Literal["fill"] = 1


class Landing(_Strict):
    """Approach and landing: arrival waypoints, a level intercept on the extended
    centre-line, the glide path, flare, touchdown, de-rotation and roll-out to a stop.
    The threshold defaults to the start point and heading."""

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
    ``length``) felt in the air data, and smooth attitude perturbations it drives."""

    sigma: NonNeg = 1.0
    length: Pos = 533.0
    attitude_sigma_deg: Annotated[list[NonNeg], Field(min_length=3, max_length=3)] = Field(
        default_factory=lambda: [1.0, 0.5, 0.5])
    seed: int | None = None


class Wind(_Strict):
    """Constant wind: either ``ned`` (velocity of the air mass, m/s, NED) or ``speed``
    with ``from_deg`` (meteorological: the direction it blows from). Optional turbulence."""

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
        """Wind (air-mass velocity) in NED, m/s."""
        if self.ned is not None:
            return np.array(self.ned, dtype=float)
        if self.speed is not None:
            a = math.radians(self.from_deg)
            return np.array([-self.speed * math.cos(a), -self.speed * math.sin(a), 0.0])
        return np.zeros(3)


class Rates(_Strict):
    """Epoch rates (Hz): the IMU/ADC sample rate of the truth increments, the navigation
    epoch rate (the paper's averaging n = imu/nav) and the rate of truth files."""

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
    """Pass-through for the sensor models: ``preset`` (a name under presets/sensors)."""

    model_config = ConfigDict(extra="allow", frozen=True)
    preset: str = "paper"


class GeometrySection(BaseModel):
    """Pass-through: sensor axes as in the log sidecar (``shared/CONVENTIONS.md``)."""

    model_config = ConfigDict(extra="allow", frozen=True)
    gyro: str = "pyramid"
    accel: str = "pyramid"
    alpha_deg: Finite = 28.7
    beta_deg: Finite = 45.0
    mounting: str | list[list[float]] = "upright"


class Scenario(_Strict):
    """One flight scenario (see ``docs/scenarios.md``). Field order matters: the
    cross-checks of a field see the fields validated before it."""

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
        self._source = str(source)
        return self


def scenario_names() -> list[str]:
    """Names of the scenario presets shipped with the package."""
    return preset_names("scenarios")


def load_scenario(name_or_path: str | Path | Scenario) -> Scenario:
    """Load and validate a shipped scenario preset (``"paper"``, ``"short"``,
    ``"static"``) or a TOML file; a :class:`Scenario` is returned unchanged."""
    if isinstance(name_or_path, Scenario):
        return name_or_path
    path = preset_path("scenarios", name_or_path)
    return load_model(Scenario, "scenarios", path).with_source(path)
