"""Scenario files (TOML) -> frozen dataclasses. Errors name the file and the key.

The format is documented in hal/sim/README.md; every field here has its default in code.
World frame: x east, y north, metres, angles counter-clockwise from +x (REP 103 on the floor).
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

from hal.errors import ConfigError
from hal.schema import from_dict, required, setting

SCENARIOS_DIR = Path(__file__).resolve().parent / "scenarios"

Texture = Literal["carpet", "tiles", "wood", "paint", "posters", "brick", "ceiling", "cardboard", "metal",
                  "cloth", "asphalt", "concrete", "grass", "sand", "gravel", "mixed", "sky"]

FAULT_KINDS = ("camera-freeze", "camera-stall", "camera-disconnect", "camera-garbage",
               "encoder-stuck", "encoder-glitch", "drive-disconnect",
               "gyro-stuck", "gyro-noise", "gyro-disconnect",
               "grip-release", "cane-disconnect", "slip", "battery-low", "loop-stall",
               "i2c-error", "serial-garbage", "servo-timeout", "heartbeat-loss", "asr-crash", "tts-fail")
FaultKind = Literal[FAULT_KINDS]  # type: ignore[valid-type]

MAX_COORD_M = 1000.0     # every coordinate of a scenario lies within this of the origin


def _check_points(points, what: str, min_len: int = 2) -> None:
    if len(points) < min_len:
        raise ValueError(f"{what}: expected at least {min_len} points, got {len(points)}")


@dataclass(frozen=True)
class FloorRegion:
    min_xy: tuple[float, float] = required(ge=-MAX_COORD_M, le=MAX_COORD_M, doc="south-west corner, m")
    max_xy: tuple[float, float] = required(ge=-MAX_COORD_M, le=MAX_COORD_M, doc="north-east corner, m")
    texture: Texture = setting("tiles")

    def __post_init__(self):
        if not (self.max_xy[0] > self.min_xy[0] and self.max_xy[1] > self.min_xy[1]):
            raise ValueError("max_xy must be north-east of min_xy")


@dataclass(frozen=True)
class Floor:
    texture: Texture = setting("carpet")
    regions: tuple[FloorRegion, ...] = setting((), doc="rectangles of another floor; later ones win")


@dataclass(frozen=True)
class Ceiling:
    height_m: float = setting(2.6, gt=0.5, lt=20)
    texture: Texture = setting("ceiling")


@dataclass(frozen=True)
class Light:
    azimuth_deg: float = setting(30.0, doc="direction the light comes from (walls facing it are brighter)")
    ambient: float = setting(0.6, ge=0, le=1, doc="share of light that does not depend on orientation")
    exposure: float = setting(1.0, gt=0, le=3, doc="overall brightness factor")


@dataclass(frozen=True)
class Wall:
    points: tuple[tuple[float, float], ...] = required(ge=-MAX_COORD_M, le=MAX_COORD_M, doc="polyline, m")
    height_m: float = setting(2.5, gt=0, lt=50)
    texture: Texture = setting("paint")
    closed: bool = setting(False, doc="join the last point to the first")
    name: str = setting("")

    def __post_init__(self):
        _check_points(self.points, "points")
        pts = list(self.points) + ([self.points[0]] if self.closed else [])
        for i, (a, b) in enumerate(zip(pts, pts[1:])):
            if math.hypot(b[0] - a[0], b[1] - a[1]) < 0.01:
                raise ValueError(f"points[{i + 1}]: expected a point at least 1 cm from the one before")


@dataclass(frozen=True)
class Doorway:
    at: tuple[float, float] = required(doc="centre of the opening; must lie on a wall")
    width_m: float = setting(0.9, gt=0.3, lt=6)
    height_m: float = setting(2.05, gt=0.5, lt=10, doc="wall above this is the lintel")
    frame_texture: Texture = setting("wood")


@dataclass(frozen=True)
class Box:
    center: tuple[float, float] = required(ge=-MAX_COORD_M, le=MAX_COORD_M)
    size: tuple[float, float] = required(ge=0.01, le=MAX_COORD_M, doc="length along yaw, width, m (at least 1 cm)")
    yaw_deg: float = setting(0.0)
    height_m: float = setting(0.8, gt=0, lt=50)
    texture: Texture = setting("cardboard")
    name: str = setting("")


@dataclass(frozen=True)
class Cylinder:
    center: tuple[float, float] = required(ge=-MAX_COORD_M, le=MAX_COORD_M)
    radius_m: float = setting(0.2, gt=0.01, lt=10)
    height_m: float = setting(0.9, gt=0, lt=50)
    texture: Texture = setting("metal")
    name: str = setting("")


@dataclass(frozen=True)
class Person:
    waypoints: tuple[tuple[float, ...], ...] = required(ge=-MAX_COORD_M, le=MAX_COORD_M, doc="[x, y] or [x, y, pause_s] each")
    speed_mps: float = setting(1.2, gt=0, lt=5)
    start_s: float = setting(0.0, ge=0)
    radius_m: float = setting(0.22, gt=0.05, lt=1)
    height_m: float = setting(1.75, gt=0.3, lt=2.5)
    # asked "pull me back a step", the user steps back pull_m, holding the handle out (the
    # upper switch) until the robot has followed that far, or gives up after pull_max_s
    pull_m: float = setting(0.3, ge=0, lt=2, doc="how far the user pulls the robot back when asked (0: never)")
    pull_speed_mps: float = setting(0.2, gt=0, lt=1)
    pull_max_s: float = setting(5.0, gt=0)
    texture: Texture = setting("cloth")
    loop: bool = setting(False, doc="walk the waypoints again and again")
    hidden_outside: bool = setting(False, doc="exist only while walking (appear at start, vanish at the end)")
    gives_way: bool = setting(False, doc="stop while the robot or the user stands in the way just ahead (a person "
                              "who looks where they walk; one driven into from the side is still hit)")
    name: str = setting("")

    def __post_init__(self):
        _check_points(self.waypoints, "waypoints", 1)
        for i, w in enumerate(self.waypoints):
            if len(w) not in (2, 3):
                raise ValueError(f"waypoints[{i}]: expected [x, y] or [x, y, pause_s], got {list(w)}")
            if len(w) == 3 and w[2] < 0:
                raise ValueError(f"waypoints[{i}]: pause_s must be >= 0")


@dataclass(frozen=True)
class Intruders:
    """People who step in front of the robot at random (seeded) times."""
    first_s: float = setting(4.0, ge=0)
    every_s: tuple[float, float] = setting((6.0, 12.0), gt=0, doc="random interval between appearances")
    ahead_m: tuple[float, float] = setting((1.5, 2.5), gt=0.3, doc="distance ahead of the robot they stop at")
    side_m: float = setting(2.0, gt=0.3, doc="how far to the side they come from")
    speed_mps: float = setting(1.0, gt=0, lt=5)
    stand_s: tuple[float, float] = setting((1.0, 3.0), ge=0, doc="time they stand in front")
    radius_m: float = setting(0.22, gt=0.05, lt=1)
    height_m: float = setting(1.75, gt=0.3, lt=2.5)
    # asked "pull me back a step", the user steps back pull_m, holding the handle out (the
    # upper switch) until the robot has followed that far, or gives up after pull_max_s
    pull_m: float = setting(0.3, ge=0, lt=2, doc="how far the user pulls the robot back when asked (0: never)")
    pull_speed_mps: float = setting(0.2, gt=0, lt=1)
    pull_max_s: float = setting(5.0, gt=0)
    texture: Texture = setting("cloth")


@dataclass(frozen=True)
class RobotStart:
    start: tuple[float, float] = setting((0.0, 0.0), ge=-MAX_COORD_M, le=MAX_COORD_M)
    yaw_deg: float = setting(0.0)


@dataclass(frozen=True)
class User:
    speed_schedule: tuple[tuple[float, float], ...] = setting(((0.0, 1.0),), ge=0,
                                                              doc="[t_s, preferred speed m/s], linear between")
    cane_length_m: float = setting(0.9, gt=0.2, lt=3, doc="robot's handle mount to the user's body centre")
    extension_min_m: float = setting(0.0)
    extension_max_m: float = setting(0.12)
    start_extension_m: float = setting(0.06)
    response_s: float = setting(0.7, gt=0, doc="time constant of the user's speed")
    radius_m: float = setting(0.22, gt=0.05, lt=1)
    height_m: float = setting(1.75, gt=0.3, lt=2.5)
    # asked "pull me back a step", the user steps back pull_m, holding the handle out (the
    # upper switch) until the robot has followed that far, or gives up after pull_max_s
    pull_m: float = setting(0.3, ge=0, lt=2, doc="how far the user pulls the robot back when asked (0: never)")
    pull_speed_mps: float = setting(0.2, gt=0, lt=1)
    pull_max_s: float = setting(5.0, gt=0)

    def __post_init__(self):
        if not self.extension_min_m < self.extension_max_m:
            raise ValueError("extension_min_m must be below extension_max_m")
        if not self.extension_min_m <= self.start_extension_m <= self.extension_max_m:
            raise ValueError("start_extension_m must lie between extension_min_m and extension_max_m")
        times = [t for t, _ in self.speed_schedule]
        if not times or times != sorted(times):
            raise ValueError("speed_schedule: expected at least one [t_s, speed] pair, times rising")


@dataclass(frozen=True)
class Speech:
    at_s: float = required(ge=0, doc="when the user starts speaking")
    text: str = required()
    confidence: float = setting(0.95, ge=0, le=1)


@dataclass(frozen=True)
class GripRelease:
    at_s: float = required(ge=0)
    duration_s: float = setting(2.0, gt=0)


@dataclass(frozen=True)
class Fault:
    kind: FaultKind = required()
    at_s: float = required(ge=0)
    duration_s: float = setting(2.0, gt=0)
    slip_fraction: float = setting(0.5, gt=0, lt=1, doc="kind slip only: share of the wheel speed the ground loses")


@dataclass(frozen=True)
class Rig:
    """The robot on a test carriage, as on seed 003's rig: the world moves it straight along
    its heading at the scripted speed and ignores the drive's commands; the wheels roll on
    the ground (faster than it while a slip is injected), so the encoders, the gyro and the
    cameras see a motion known exactly. For measuring sensors and estimators at set speeds."""
    speed_schedule: tuple[tuple[float, float], ...] = required(ge=0, doc="[t_s, forward m/s], linear between, held after")

    def __post_init__(self):
        times = [t for t, _ in self.speed_schedule]
        if not times or times != sorted(times):
            raise ValueError("speed_schedule: expected at least one [t_s, speed] pair, times rising")
        if any(v > 3.0 for _, v in self.speed_schedule):
            raise ValueError("speed_schedule: expected speeds of at most 3 m/s")

    def speed_mps(self, t_s: float) -> float:
        ts = [t for t, _ in self.speed_schedule]
        vs = [v for _, v in self.speed_schedule]
        if t_s <= ts[0]:
            return vs[0]
        for i in range(1, len(ts)):
            if t_s < ts[i]:
                return vs[i - 1] + (vs[i] - vs[i - 1]) * (t_s - ts[i - 1]) / (ts[i] - ts[i - 1])
        return vs[-1]


@dataclass(frozen=True)
class Success:
    center: tuple[float, float] | None = setting(None)
    radius_m: float | None = setting(None, gt=0)
    min_xy: tuple[float, float] | None = setting(None)
    max_xy: tuple[float, float] | None = setting(None)

    def __post_init__(self):
        circle = self.center is not None and self.radius_m is not None
        rect = self.min_xy is not None and self.max_xy is not None
        if circle == rect:
            raise ValueError("give either center and radius_m, or min_xy and max_xy")

    def contains(self, x: float, y: float) -> bool:
        if self.center is not None:
            return math.hypot(x - self.center[0], y - self.center[1]) <= self.radius_m
        return self.min_xy[0] <= x <= self.max_xy[0] and self.min_xy[1] <= y <= self.max_xy[1]


@dataclass(frozen=True)
class GpsSpec:
    origin_deg: tuple[float, float] = setting((51.5007, -0.1246), doc="lat, lon of the world origin")
    noise_m: float = setting(1.5, ge=0, doc="horizontal error (random walk plus white)")
    hdop: float = setting(0.9, gt=0)
    satellites: int = setting(9, ge=0)


@dataclass(frozen=True)
class Scenario:
    name: str = setting("")
    description: str = setting("")
    seed: int = setting(0, ge=0)
    duration_s: float = setting(30.0, gt=0)
    outdoor: bool = setting(False, doc="sky above instead of a ceiling (when no [ceiling] is given)")
    battery_fraction: float = setting(0.95, ge=0, le=1, doc="state of charge at start")
    floor: Floor = setting(Floor())
    ceiling: Ceiling | None = setting(None)
    light: Light = setting(Light())
    robot: RobotStart = setting(RobotStart())
    rig: Rig | None = setting(None, doc="present: the robot rides a test carriage at scripted speeds")
    user: User = setting(User())
    walls: tuple[Wall, ...] = setting(())
    doorways: tuple[Doorway, ...] = setting(())
    boxes: tuple[Box, ...] = setting(())
    cylinders: tuple[Cylinder, ...] = setting(())
    people: tuple[Person, ...] = setting(())
    intruders: Intruders | None = setting(None)
    speech: tuple[Speech, ...] = setting(())
    grip_releases: tuple[GripRelease, ...] = setting(())
    faults: tuple[Fault, ...] = setting(())
    success: Success | None = setting(None)
    gps: GpsSpec | None = setting(None, doc="present: the GPS has fixes (outdoors)")
    path: str = setting("", doc="(set by the loader)")

    def textures(self) -> set[str]:
        """Every texture the scenario uses (only these are generated)."""
        names = {self.floor.texture, "cloth"} | {r.texture for r in self.floor.regions}
        names.add(self.ceiling.texture if self.ceiling else ("sky" if self.outdoor else "ceiling"))
        for group in (self.walls, self.boxes, self.cylinders, self.people):
            names |= {item.texture for item in group}
        names |= {d.frame_texture for d in self.doorways}
        if self.intruders:
            names.add(self.intruders.texture)
        return names


def shipped() -> list[str]:
    return sorted(p.stem for p in SCENARIOS_DIR.glob("*.toml"))


def resolve(name_or_path: str) -> Path:
    p = Path(name_or_path)
    if p.suffix == ".toml" or "/" in name_or_path or p.exists():
        return p
    return SCENARIOS_DIR / f"{name_or_path}.toml"


def parse_scenario(data: dict, file: str = "<scenario>") -> Scenario:
    sc = from_dict(Scenario, data, file)
    if not sc.name:
        sc = replace(sc, name=Path(file).stem)
    return replace(sc, path=file)


def load_scenario(name_or_path: str) -> Scenario:
    path = resolve(str(name_or_path))
    file = str(path)
    if not path.exists() and path.parent == SCENARIOS_DIR:
        raise ConfigError("<scenario>", "scenario", f"unknown scenario {name_or_path!r}; shipped: {', '.join(shipped())}")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(file, "(file)", f"cannot read the scenario file: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(file, "(file)", f"expected UTF-8 text: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(file, "(syntax)", f"expected valid TOML: {exc}") from None
    return parse_scenario(data, file)


def parse_fault_arg(text: str) -> Fault:
    """`KIND@T[:DURATION]` (seconds) -> Fault; ConfigError naming --fault when malformed."""
    kind, sep, rest = text.partition("@")
    if not sep:
        raise ConfigError("--fault", text, "expected KIND@T[:DURATION], e.g. camera-freeze@5:2")
    at, _, dur = rest.partition(":")
    try:
        at_s = float(at)
        duration_s = float(dur) if dur else 2.0
    except ValueError:
        raise ConfigError("--fault", text, "expected numbers for T and DURATION (seconds)") from None
    return from_dict(Fault, {"kind": kind, "at_s": at_s, "duration_s": duration_s}, "--fault", text)
