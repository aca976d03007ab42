"""Typed scenario configuration, loaded from YAML with strict validation.

A scenario is a tree of dataclasses. The YAML schema is exactly the field names below
(documented in ``docs/scenarios.md``). Unknown keys, wrong types and out-of-range values
are errors that name the file and the dotted field.

We validate ourselves instead of using ``pydrake.common.yaml.yaml_load_typed`` because its
messages describe YAML nodes, not our fields, and cannot say what range was expected.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from orr_drake.errors import ScenarioError

# A [lo, hi] range drawn uniformly per episode; a scalar in YAML means lo == hi.
Range = tuple[float, float]
IntRange = tuple[int, int]
Vec2 = tuple[float, float]


@dataclass
class Box:
    """Axis-aligned box given by its centre and full size (m)."""

    center: Vec2 = (0.0, 0.0)
    size: Vec2 = (1.0, 1.0)


@dataclass
class Circle:
    """Circle given by its centre and radius (m)."""

    center: Vec2 = (0.0, 0.0)
    radius: float = 0.3


@dataclass
class FurnitureKind:
    """One kind of randomly placed static obstacle.

    ``shape`` is ``box`` (each side drawn from ``size``) or ``circle`` (radius drawn from
    ``size``); ``weight`` is its relative frequency among the kinds.
    """

    name: str = "chair"
    shape: str = "circle"
    size: Range = (0.2, 0.3)
    weight: float = 1.0


@dataclass
class StaticConfig:
    """Static obstacles: fixed structure plus furniture scattered at a density.

    ``density`` is obstacles per m² of the ``regions`` (the whole room if empty).
    """

    density: Range = (0.0, 0.0)
    regions: list[Box] = field(default_factory=list)
    kinds: list[FurnitureKind] = field(default_factory=list)
    fixed_boxes: list[Box] = field(default_factory=list)
    fixed_circles: list[Circle] = field(default_factory=list)
    min_gap: float = 0.1
    #: A ROS map_server map (``map.yaml`` next to its PGM/PNG): its occupied cells become
    #: fixed boxes and its extent the room (``occupancy_map``). Relative paths: from the
    #: scenario file's folder, else from the working directory.
    map: str = ""


#: What an agent does at its goal (``at_goal``): walk to another random free point ("next"),
#: stand still there ("stop"), or walk back to where it started, and so on ("return").
AT_GOAL = ("next", "stop", "return")
#: How a group's ``count`` agents are drawn (``pattern``): "random" free points with random
#: goals, or CrowdNav's test patterns (docs/scenarios.md, "Crossing patterns").
PATTERNS = ("random", "circle_crossing", "square_crossing")


@dataclass
class ScriptedAgent:
    """One agent with a fixed start and goal (``pedestrians.agents`` / ``robots.agents``);
    its radius is the group's."""

    start: Vec2 = (0.0, 0.0)
    goal: Vec2 = (0.0, 0.0)
    speed: float = 1.0
    at_goal: str = "stop"


@dataclass
class AgentGroup:
    """Agents moved by ORCA (pedestrians, other robots): ``count`` drawn by ``pattern``,
    plus the scripted ``agents``.

    ``see_robot``: whether ORCA lets these agents see (and avoid) our robot.
    ``pattern``: "random" (free points in ``regions``, random goals), "circle_crossing"
    (on a circle of ``circle_radius`` around ``pattern_center``, each walking to the
    antipode of its start) or "square_crossing" (start on one side of a square of
    ``square_width``, goal on the other); starts jittered by up to ``pattern_jitter`` m.
    ``pattern_center``: ``[x, y]``, empty for the room's centre.
    ``at_goal``: what the ``count`` agents do at their goals (``AT_GOAL``).
    """

    count: IntRange = (0, 0)
    speed: Range = (0.5, 1.2)
    radius: float = 0.3
    regions: list[Box] = field(default_factory=list)
    see_robot: bool = True
    pattern: str = "random"
    circle_radius: float = 4.0
    square_width: float = 10.0
    pattern_center: list[float] = field(default_factory=list)
    pattern_jitter: float = 0.5
    at_goal: str = "next"
    agents: list[ScriptedAgent] = field(default_factory=list)


@dataclass
class VehicleConfig:
    """Vehicles driving along preset closed routes (polylines).

    Each keeps its drawn speed but brakes behind the vehicle ahead on its route and,
    when ``yield_to_robot``, for the robot standing in its lane ahead.
    """

    count: IntRange = (0, 0)
    speed: Range = (1.5, 3.0)
    radius: float = 0.9
    routes: list[list[Vec2]] = field(default_factory=list)
    yield_to_robot: bool = True


@dataclass
class LidarConfig:
    """2D LiDAR: beams over ``fov_deg`` centred on the heading, Gaussian range noise."""

    beams: int = 360
    fov_deg: float = 360.0
    range_max: float = 10.0
    range_min: float = 0.05
    sigma: float = 0.02


@dataclass
class DetectorConfig:
    """RGB-D-like object detector standing in for YOLO + PointPillars."""

    fov_deg: float = 87.0
    range_max: float = 8.0
    position_sigma: float = 0.05
    velocity_sigma: float = 0.1
    miss_rate: float = 0.05
    glare_lux: float = 2000.0
    glare_miss_per_klux: float = 0.3


@dataclass
class ImuConfig:
    """IMU yaw-rate gyro: constant drift (°/s, sign drawn per episode) plus white noise."""

    drift_deg_s: float = 0.0
    noise_deg_s: float = 0.1


@dataclass
class SensorConfig:
    """All sensor settings of a scenario."""

    lidar: LidarConfig = field(default_factory=LidarConfig)
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    imu: ImuConfig = field(default_factory=ImuConfig)


@dataclass
class RobotConfig:
    """Differential-drive robot limits (SI units)."""

    radius: float = 0.25
    track_width: float = 0.4
    v_max: float = 1.0
    v_min: float = -0.3
    w_max: float = 1.5
    a_motor: float = 2.0
    alpha_motor: float = 4.0
    odometry_sigma: float = 0.01
    #: The velocity PID's proportional gain: 0 adapts it to the ground friction (§4.3: 1.2 at
    #: μ 0.28 to 1.8 at μ 0.45); a positive value fixes it (the fixed-gain baseline).
    pid_kp: float = 0.0
    #: A reference of exactly 0 in a channel (the speed governor's hold, a turn in place)
    #: drops the PID's integral there, so a held robot stops instead of creeping on the
    #: integral (``controllers.pid.PidGains.stop_at_zero``). Off by default (the recorded
    #: results).
    pid_stop: bool = False


@dataclass
class WorldConfig:
    """Room size, ground and light.

    ``illumination_lux`` is drawn per episode as the mean; when ``illumination_period_s``
    is positive the light varies sinusoidally over the whole range with that period.
    """

    size: Vec2 = (10.0, 15.0)
    friction: Range = (0.6, 0.6)
    illumination_lux: Range = (800.0, 800.0)
    illumination_period_s: float = 0.0


@dataclass
class TaskConfig:
    """Where the robot starts and where its goal lies, and when the episode ends."""

    start_regions: list[Box] = field(default_factory=list)
    goal_regions: list[Box] = field(default_factory=list)
    #: A fixed start ``[x, y]`` or ``[x, y, heading]`` (rad; empty: drawn in start_regions,
    #: heading drawn when not given) and goal ``[x, y]`` (empty: drawn in goal_regions).
    start: list[float] = field(default_factory=list)
    goal: list[float] = field(default_factory=list)
    min_distance: float = 5.0
    goal_tolerance: float = 0.3
    time_limit_s: float = 60.0
    clearance: float = 0.8


@dataclass
class FaultConfig:
    """Sensor faults injected into an episode, drawn from the episode seed (so a faulty
    episode is as reproducible as any other). Windows are ``[t0, t1]`` in seconds of
    simulated time, the fault active for ``t0 <= t < t1``. Invalid readings are NaN (the
    detector's are simply absent); docs/scenarios.md says how each consumer treats them.

    ``lidar_dropout``: probability that a beam returns nothing at a tick.
    ``detector_false_positive_rate``: mean number of phantom detections per tick (Poisson).
    """

    lidar_dropout: float = 0.0
    lidar_blackout: list[Vec2] = field(default_factory=list)
    detector_false_positive_rate: float = 0.0
    detector_blackout: list[Vec2] = field(default_factory=list)
    imu_blackout: list[Vec2] = field(default_factory=list)
    odometry_blackout: list[Vec2] = field(default_factory=list)

    def active(self, window_field: str, time_s: float) -> bool:
        """Whether ``time_s`` lies in one of the ``[t0, t1)`` windows of ``window_field``
        (``lidar_blackout``, ``detector_blackout``, ``imu_blackout``, ``odometry_blackout``)."""
        return any(t0 <= time_s < t1 for t0, t1 in getattr(self, window_field))

    def any(self) -> bool:
        """Whether any fault is configured."""
        return bool(self.lidar_dropout > 0 or self.detector_false_positive_rate > 0 or self.lidar_blackout
                    or self.detector_blackout or self.imu_blackout or self.odometry_blackout)


#: How eq 5's historical weight ω follows the relation graph's update period
#: (``reasoning.omega_for_period``): "time_constant" keeps the paper's 10 Hz memory per
#: second, ω = 0.3^(Δt / 0.1 s); "linear" is the line through the paper's 8/10/12 Hz values.
OMEGA_RULES = ("time_constant", "linear")


@dataclass
class RelationConfig:
    """Choices of the relation graph a scenario may make (``relation:``)."""

    omega_rule: str = "time_constant"


#: How the fleet's starts and goals are drawn (``plants.fleet.fleet_tasks``): "antipodal"
#: puts the robots evenly on a circle, each driving to the point opposite its start, so
#: every pair of straight routes crosses at the centre.
FLEET_PATTERNS = ("antipodal",)
#: Most robots of ours one diagram may hold (each is a whole stack: ~15 systems).
MAX_FLEET = 16


@dataclass
class FleetConfig:
    """Robots that each run our whole stack in one diagram (``fleet:``; the paper's
    multi-robot cooperative scene, section 4.1.2). ``size: 1`` is the single-robot diagram.

    * ``pattern``, ``circle_radius``, ``center`` (default: the room's centre), ``jitter``:
      where the starts and goals lie (``FLEET_PATTERNS``; drawn from the episode seed).
    * ``min_separation``: the inter-robot distance constraint, centre to centre (m). Each
      robot enforces it from its own tracks (``controllers.separation``); the fleet monitor
      measures it from ground truth.
    * ``guard_horizon_s``, ``guard_margin``: how far ahead the separation guard looks (at
      least its rollout step, 0.1 s) and the extra distance it keeps for tracking error.
    * ``deadlock_window_s``: a deadlock is this long without any unfinished robot getting
      closer to its goal.
    * ``replace_orca_robots``: with ``size`` N > 1, N − 1 of the scene's ORCA robots are left
      out (ours take their places), so a scene with ``robots.count: 3`` and ``size: 4``
      holds four robots, all ours.
    """

    size: int = 1
    pattern: str = "antipodal"
    circle_radius: float = 6.0
    center: list[float] = field(default_factory=list)
    jitter: float = 0.3
    min_separation: float = 0.8
    guard_horizon_s: float = 1.0
    guard_margin: float = 0.1
    deadlock_window_s: float = 5.0
    replace_orca_robots: bool = False


@dataclass
class NavigationConfig:
    """Local-navigation behaviours of ``classical`` and ``orr`` (``navigation:``; the
    robust-navigation issue). ``reverse_guard``, ``recovery`` and a 2 s
    ``route_commitment_s`` are on by default (on Table 1's seeds they lift both methods
    and leave no figure worse: docs/results/robust_navigation/); ``evasion`` is off by
    default, because where people yield to the robot (every built-in scene) it costs
    navigation time for nothing: switch it on where they do not (``blind_crowd.yaml``).

    * ``reverse_guard``: the speed governor checks reversing arcs against the scan as it
      checks forward ones (``controllers.safety.safe_velocity``), not only when the scan is
      partly blind.
    * ``route_commitment_s``: the path selector keeps the route it follows (the global path
      or D* Lite's detour) until the other has been preferred this long, unless the detour is
      shorter by ``route_switch_margin`` m or the governor holds the robot; 0 switches at
      once (``controllers.path_selector.PathSelector``).
    * ``recovery``: stall detection and recovery behaviours — back up along a checked free
      arc, rotate toward open space, hand back to the planner (``controllers.recovery``), in
      ``classical`` after its speed governor and in ``orr`` after its arbiter.
    * ``recovery_escalation``: a recovery that starts within 0.5 m of where the last one
      started backs up longer, turns to the most open direction all round and drives on
      toward it before handing back, longer with each repeat (``controllers.recovery``);
      false repeats the same recovery.
    * ``evasion``: evasive action against tracked moving objects predicted to come within
      ``evasion_margin`` m of the robot in the next ``evasion_horizon_s`` s, even when they
      do not yield (``controllers.evasion``); in ``orr`` a threat also hands over to the
      fallback. ``evasion_uncertainty``: each prediction's disc widens by that many σ of
      the object's tracked velocity per second ahead. ``evasion_restart``: it also widens
      by this many m/s per m/s that the object moves slower than a walking pace (1 m/s,
      ``controllers.evasion.WALK_SPEED``): a person who slows down at a goal or stands may
      set off in any direction, which a constant-velocity prediction cannot see; 0 (the
      default) is off. ``evasion_turn_deg``: each moving object is also predicted walking
      at its tracked speed turned by ± this many degrees (a person may change course for a
      new goal or someone else in the way; ``controllers.evasion.turned_predictions``); 0
      (the default) is the constant-velocity prediction alone. ``evasion_turn_within``: only
      the objects whose disc is within this many metres of the robot's are predicted turned
      (a turn from further off leaves time to react; ``controllers.evasion.near_objects``);
      0 (the default) turns every one. ``evasion_interaction``: the moving objects are
      predicted walking on as ORCA agents among each other and the static map
      (``controllers.evasion.CrowdPredictor``: two people about to meet step round each
      other, the way the simulated crowd walks), not straight through; excludes
      ``evasion_turn_deg``. Off by default.
    * ``blocked_memory_s``: where the speed governor has held the robot for a second, the
      spot just ahead of it stays blocked in D* Lite's grid this long, so that the detour
      goes another way instead of back into a gap the governor will not pass
      (``controllers.local_planner.DStarLitePlanner``); 0 (the default) is off: at 4 s it
      changed nothing significant on Table 1's seeds (docs/results/robust_navigation/).
    * ``track_memory_s``: D* Lite keeps a moving track slower than 1.5 m/s (a person,
      not a vehicle) that has left the tracks (the detector sees 87° ahead; a moving
      track unseen for 1 s is deleted) blocked where it was last seen for this long, so
      that turning away from a person does not open the way through them and turn the
      robot back (``controllers.local_planner.remember_tracks``); 0 (the default) is off.
    * ``track_window_m``: D* Lite stamps only the moving tracks within this distance (m) of
      the robot into its grid, a rolling window like Nav2's local costmap: a person farther
      off will have moved before the robot gets there, and every stamped track that moves
      makes the incremental search repair its cells (the decision's cost among many people;
      ``orr-nav bench``); 0 (the default) stamps every track
      (``controllers.local_planner.dynamic_cost_update``'s ``window``).
    * ``evasion_scan``: the evasion also predicts the moving objects only the LiDAR sees
      (returns the map does not explain, segmented and tracked all round:
      ``systems.scan_segments``), not only the detector's tracks (87° ahead).
    * ``dstar_on_demand``: D* Lite searches only on the ticks whose decision reads its path
      (the global path blocked ahead, the robot held, a detour or a committed local route
      running: ``PathSelector``'s ``local_demand``); false searches every tick
      (``controllers.local_planner.DStarLitePlanner``). On by default: on Table 1's seeds it
      changed no trajectory (docs/results/dstar_on_demand/).
    * ``scan_median``: the speed governor (``classical``'s, and ``orr``'s shield) checks its
      arcs against the scan median-filtered over this many neighbouring beams (odd; 1, the
      default, is the raw scan; ``controllers.safety.median_scan``). Range noise makes the raw
      scan's nearest returns come closer than the furniture is, so a noisy LiDAR holds the
      robot beside what it passes (docs/results/figures/, Fig 5). Off by default: under mixed
      noise `orr` once touched furniture with it (see ``keep_footprint``).
    * ``keep_footprint``: with ``reverse_guard``, a robot already inside the governor's margin
      may move along or away as long as it gets no closer to any return than the nearest
      one is now; with range noise the nearest return reads short (by 2–3σ of what the
      governor sees), so that allowance shrinks the footprint by the noise, and under mixed
      noise the robot drove into a table with it. ``keep_footprint`` bounds the allowance
      below by the footprint's radius: the margin may be eaten into, the footprint never
      (``controllers.safety.safe_velocity``), in every check that uses the allowance: the
      speed governors, the recovery's back-up and drive, the evasion's candidates. Off by
      default (the recorded results).
    """

    reverse_guard: bool = True
    recovery: bool = True
    recovery_escalation: bool = True
    evasion: bool = False
    evasion_scan: bool = True
    evasion_horizon_s: float = 2.0
    evasion_margin: float = 0.15
    evasion_uncertainty: float = 1.0
    evasion_restart: float = 0.0
    evasion_turn_deg: float = 0.0
    evasion_turn_within: float = 0.0
    evasion_interaction: bool = False
    route_commitment_s: float = 2.0
    route_switch_margin: float = 1.0
    blocked_memory_s: float = 0.0
    track_memory_s: float = 0.0
    track_window_m: float = 0.0
    dstar_on_demand: bool = True
    scan_median: int = 1
    keep_footprint: bool = False


@dataclass
class ScenarioConfig:
    """A complete scenario: world, obstacles, agents, robot, sensors and task."""

    name: str = "custom"
    description: str = ""
    control_period_s: float = 0.05
    world: WorldConfig = field(default_factory=WorldConfig)
    static: StaticConfig = field(default_factory=StaticConfig)
    pedestrians: AgentGroup = field(default_factory=AgentGroup)
    robots: AgentGroup = field(default_factory=lambda: AgentGroup(radius=0.25, speed=(0.4, 0.8)))
    vehicles: VehicleConfig = field(default_factory=VehicleConfig)
    robot: RobotConfig = field(default_factory=RobotConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    task: TaskConfig = field(default_factory=TaskConfig)
    faults: FaultConfig = field(default_factory=FaultConfig)
    relation: RelationConfig = field(default_factory=RelationConfig)
    fleet: FleetConfig = field(default_factory=FleetConfig)
    navigation: NavigationConfig = field(default_factory=NavigationConfig)
    #: Where this scenario came from (file path or built-in name); not a YAML key.
    source: str = ""


# Fields that must be > 0 or >= 0, checked after parsing (dotted suffix match).
_POSITIVE = {
    "control_period_s", "size", "radius", "track_width", "v_max", "w_max", "a_motor",
    "alpha_motor", "beams", "range_max", "fov_deg", "time_limit_s", "goal_tolerance",
    "glare_lux", "circle_radius", "square_width", "min_separation", "guard_horizon_s",
    "deadlock_window_s", "evasion_horizon_s", "scan_median",
}
_NON_NEGATIVE = {
    "density", "count", "speed", "friction", "illumination_lux", "illumination_period_s",
    "sigma", "position_sigma", "velocity_sigma", "miss_rate", "drift_deg_s", "noise_deg_s",
    "min_distance", "clearance", "min_gap", "weight", "odometry_sigma", "range_min", "pid_kp",
    "glare_miss_per_klux", "lidar_dropout", "detector_false_positive_rate", "lidar_blackout",
    "detector_blackout", "imu_blackout", "odometry_blackout", "pattern_jitter",
    "jitter", "guard_margin", "route_commitment_s", "route_switch_margin", "evasion_margin",
    "evasion_uncertainty", "evasion_restart", "evasion_turn_deg", "evasion_turn_within",
    "blocked_memory_s", "track_memory_s", "track_window_m",
}
_UNIT_INTERVAL = {"miss_rate", "lidar_dropout"}


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is str:
        return "a string"
    if origin is tuple:
        args = typing.get_args(tp)
        return f"a list of {len(args)} {_type_name(args[0]).removeprefix('a ').removeprefix('an ')}s"
    if origin is list:
        return "a list"
    if dataclasses.is_dataclass(tp):
        return "a mapping"
    return str(tp)


def _parse(value: Any, tp: Any, path: str, source: str) -> Any:
    """Convert a YAML value to ``tp``, raising ScenarioError naming ``path``."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ScenarioError(source, path, f"expected a mapping, got {brief(value)}")
        hints = typing.get_type_hints(tp)
        names = {f.name for f in dataclasses.fields(tp)} - {"source"}
        kwargs = {}
        for key, sub in value.items():
            sub_path = f"{path}.{key}" if path else str(key)
            if key not in names:
                raise ScenarioError(
                    source, sub_path, f"unknown key; expected one of: {', '.join(sorted(names))}"
                )
            kwargs[key] = _parse(sub, hints[key], sub_path, source)
        return tp(**kwargs)
    if tp is bool:
        if not isinstance(value, bool):
            raise ScenarioError(source, path, f"expected true or false, got {brief(value)}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ScenarioError(source, path, f"expected a number, got {brief(value)}")
        try:
            number = float(value)
        except OverflowError:  # an integer of hundreds of digits
            raise ScenarioError(source, path, f"expected a finite number, got {brief(value)}") from None
        if not math.isfinite(number):
            raise ScenarioError(source, path, f"expected a finite number, got {brief(value)}")
        return number
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(source, path, f"expected an integer, got {brief(value)}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ScenarioError(source, path, f"expected a string, got {brief(value)}")
        return value
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list) and _is_range_field(path):
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ScenarioError(source, path, f"expected a number or [lo, hi], got {brief(value)}")
            value = [value, value]
        if not isinstance(value, list) or len(value) != len(args):
            raise ScenarioError(source, path, f"expected {_type_name(tp)}, got {brief(value)}")
        out = tuple(
            _parse(v, a, f"{path}[{i}]", source)
            for i, (v, a) in enumerate(zip(value, args, strict=True))
        )
        if _is_range_field(path) and out[0] > out[1]:
            raise ScenarioError(source, path, f"expected [lo, hi] with lo <= hi, got {brief(value)}")
        return out
    if origin is list:
        (arg,) = typing.get_args(tp)
        if not isinstance(value, list):
            raise ScenarioError(source, path, f"expected a list, got {brief(value)}")
        return [_parse(v, arg, f"{path}[{i}]", source) for i, v in enumerate(value)]
    if isinstance(tp, types.UnionType):  # pragma: no cover - not used in the schema
        raise TypeError(tp)
    raise TypeError(f"unsupported field type {tp} at {path}")


_RANGE_FIELDS = {"density", "count", "speed", "friction", "illumination_lux", "size"}


def _is_range_field(path: str) -> bool:
    last = path.rsplit(".", 1)[-1]
    # `size` is a range only for furniture kinds; elsewhere it is a 2-vector.
    if last == "size":
        return ".kinds[" in path
    return last in _RANGE_FIELDS


def _check_values(obj: Any, path: str, source: str) -> None:
    """Check signs and intervals of numeric fields, recursively."""
    if dataclasses.is_dataclass(obj):
        for f in dataclasses.fields(obj):
            _check_values(getattr(obj, f.name), f"{path}.{f.name}" if path else f.name, source)
        return
    if isinstance(obj, list):
        for i, v in enumerate(obj):
            _check_values(v, f"{path}[{i}]", source)
        return
    last = path.rsplit(".", 1)[-1]
    values = obj if isinstance(obj, tuple) else (obj,)
    if not all(isinstance(v, int | float) for v in values):
        return
    if last in _POSITIVE and ".center" not in path and not all(v > 0 for v in values):
        raise ScenarioError(source, path, f"expected a value > 0, got {_show(obj)}")
    if last in _NON_NEGATIVE and not all(v >= 0 for v in values):
        raise ScenarioError(source, path, f"expected a value >= 0, got {_show(obj)}")
    if last in _UNIT_INTERVAL and not all(v <= 1 for v in values):
        raise ScenarioError(source, path, f"expected a value in [0, 1], got {_show(obj)}")


def _show(obj: Any) -> str:
    return brief(list(obj) if isinstance(obj, tuple) else obj)


def brief(value: Any, limit: int = 60) -> str:
    """``repr(value)`` cut to ``limit`` characters, so no message echoes a huge value."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


#: Upper limits (inclusive) of numeric fields, by dotted path: what one layout may allocate
#: and what one episode may cost stays bounded (a 100 km room would ask for ~1 TB of
#: occupancy grid, ten million beams or a nanosecond period would never finish).
LIMITS: dict[str, float] = {
    "control_period_s": 1.0,
    "world.size": 200.0, "world.friction": 2.0, "world.illumination_lux": 200_000.0,
    "world.illumination_period_s": 86_400.0,
    "static.density": 100.0, "static.min_gap": 10.0,
    "pedestrians.count": 500, "pedestrians.speed": 10.0, "pedestrians.radius": 5.0,
    "pedestrians.circle_radius": 200.0, "pedestrians.square_width": 200.0,
    "pedestrians.pattern_jitter": 10.0,
    "robots.count": 100, "robots.speed": 10.0, "robots.radius": 5.0,
    "robots.circle_radius": 200.0, "robots.square_width": 200.0, "robots.pattern_jitter": 10.0,
    "vehicles.count": 100, "vehicles.speed": 40.0, "vehicles.radius": 10.0,
    "robot.radius": 5.0, "robot.track_width": 5.0, "robot.v_max": 10.0, "robot.w_max": 20.0,
    "robot.a_motor": 50.0, "robot.alpha_motor": 200.0, "robot.odometry_sigma": 10.0,
    "robot.pid_kp": 20.0,
    "sensors.lidar.beams": 4096, "sensors.lidar.range_max": 200.0, "sensors.lidar.sigma": 10.0,
    "sensors.detector.range_max": 200.0, "sensors.detector.fov_deg": 360.0,
    "sensors.detector.position_sigma": 10.0, "sensors.detector.velocity_sigma": 10.0,
    "sensors.detector.glare_lux": 200_000.0, "sensors.detector.glare_miss_per_klux": 1000.0,
    "sensors.imu.drift_deg_s": 100.0, "sensors.imu.noise_deg_s": 100.0,
    "task.min_distance": 1000.0, "task.goal_tolerance": 10.0, "task.time_limit_s": 3600.0,
    "task.clearance": 10.0,
    "faults.detector_false_positive_rate": 50.0,
    "fleet.size": MAX_FLEET, "fleet.circle_radius": 200.0, "fleet.jitter": 10.0,
    "fleet.min_separation": 10.0, "fleet.guard_horizon_s": 10.0, "fleet.guard_margin": 5.0,
    "fleet.deadlock_window_s": 600.0,
    "navigation.route_commitment_s": 600.0, "navigation.route_switch_margin": 100.0,
    "navigation.evasion_horizon_s": 10.0, "navigation.evasion_margin": 5.0,
    "navigation.evasion_uncertainty": 10.0, "navigation.evasion_restart": 10.0,
    "navigation.evasion_turn_deg": 180.0, "navigation.evasion_turn_within": 100.0,
    "navigation.blocked_memory_s": 600.0, "navigation.track_memory_s": 600.0, "navigation.scan_median": 31,
    "navigation.track_window_m": 1000.0,
}
#: Lower limits above the sign checks: a control period below 5 ms is 200 Hz and beyond.
MINIMA: dict[str, float] = {"control_period_s": 0.005, "fleet.guard_horizon_s": 0.1,
                            "navigation.evasion_horizon_s": 0.1}
#: Most control ticks one episode may take (time limit / control period).
MAX_TICKS = 200_000
#: Most pieces of furniture one layout may be asked to place (density x area).
MAX_FURNITURE = 10_000


def _check_fleet(cfg: ScenarioConfig, source: str) -> None:
    f = cfg.fleet
    if not (isinstance(f.size, int) and f.size >= 1):
        raise ScenarioError(source, "fleet.size", f"expected a whole number of robots >= 1, "
                            f"got {brief(f.size)}")
    if f.pattern not in FLEET_PATTERNS:
        raise ScenarioError(source, "fleet.pattern", f"expected one of {', '.join(FLEET_PATTERNS)}, "
                            f"got {brief(f.pattern)}")
    if f.center and (len(f.center) != 2 or not (0 <= f.center[0] <= cfg.world.size[0]
                                                and 0 <= f.center[1] <= cfg.world.size[1])):
        raise ScenarioError(source, "fleet.center", f"expected [] or a point [x, y] inside the room [0, "
                            f"{cfg.world.size[0]:g}] x [0, {cfg.world.size[1]:g}], got {brief(f.center)}")
    if f.size > 1 and cfg.vehicles.count[1] > 0:
        raise ScenarioError(source, "fleet.size", "a fleet of more than one robot cannot share a scene with "
                            "vehicles (they yield to one robot only); set vehicles.count to 0")
    if f.size > 1 and (cfg.task.start or cfg.task.goal):
        raise ScenarioError(source, "fleet.size", "a fleet draws every robot's start and goal from "
                            "fleet.pattern; leave task.start and task.goal empty")


def _check_limits(cfg: Any, source: str) -> None:
    for key, hi in LIMITS.items():
        obj = cfg
        for part in key.split("."):
            obj = getattr(obj, part)
        values = obj if isinstance(obj, tuple) else (obj,)
        if any(v > hi for v in values):
            raise ScenarioError(source, key, f"expected a value <= {hi:g}, got {_show(obj)}")
    for key, lo in MINIMA.items():
        obj = cfg
        for part in key.split("."):
            obj = getattr(obj, part)
        if obj < lo:
            raise ScenarioError(source, key, f"expected a value >= {lo:g}, got {_show(obj)}")
    ticks = cfg.task.time_limit_s / cfg.control_period_s
    if ticks > MAX_TICKS:
        raise ScenarioError(source, "task.time_limit_s", f"expected at most {MAX_TICKS} control ticks "
                            f"(time_limit_s / control_period_s), got {ticks:.0f}")


def _check_semantics(cfg: ScenarioConfig, source: str) -> None:
    for i, kind in enumerate(cfg.static.kinds):
        if kind.shape not in ("box", "circle"):
            raise ScenarioError(
                source, f"static.kinds[{i}].shape", f"expected 'box' or 'circle', got {kind.shape!r}"
            )
    if cfg.static.density[1] > 0 and not cfg.static.kinds:
        raise ScenarioError(source, "static.kinds", "expected at least one kind when density > 0")
    if cfg.vehicles.count[1] > 0 and not cfg.vehicles.routes:
        raise ScenarioError(source, "vehicles.routes", "expected at least one route when count > 0")
    for i, route in enumerate(cfg.vehicles.routes):
        if len(route) < 2:
            raise ScenarioError(source, f"vehicles.routes[{i}]", "expected at least 2 points")
    if cfg.navigation.evasion_interaction and cfg.navigation.evasion_turn_deg > 0:
        raise ScenarioError(source, "navigation.evasion_interaction", "expected evasion_turn_deg 0 with the "
                            "interaction-aware prediction, got evasion_turn_deg "
                            f"{cfg.navigation.evasion_turn_deg:g}")
    if not -cfg.robot.v_max <= cfg.robot.v_min <= 0:
        raise ScenarioError(source, "robot.v_min", f"expected a value in [-v_max, 0], got {cfg.robot.v_min}")
    for i, kind in enumerate(cfg.static.kinds):
        if kind.weight > 1e6:
            raise ScenarioError(source, f"static.kinds[{i}].weight", f"expected a value <= 1e+06, got "
                                f"{brief(kind.weight)}")
    regions = cfg.static.regions
    area = sum(b.size[0] * b.size[1] for b in regions) if regions else cfg.world.size[0] * cfg.world.size[1]
    if cfg.static.density[1] * area > MAX_FURNITURE:
        raise ScenarioError(source, "static.density", f"expected at most {MAX_FURNITURE} obstacles "
                            f"(density x area of the regions), got {cfg.static.density[1] * area:.0f}")
    if cfg.static.density[1] > 0 and not any(k.weight > 0 for k in cfg.static.kinds):
        raise ScenarioError(source, "static.kinds", "expected at least one kind with weight > 0 when "
                            "density > 0 (all weights 0 would place no furniture)")
    for name in ("lidar_blackout", "detector_blackout", "imu_blackout", "odometry_blackout"):
        for i, (t0, t1) in enumerate(getattr(cfg.faults, name)):
            if not 0 <= t0 <= t1:
                raise ScenarioError(source, f"faults.{name}[{i}]", f"expected [t0, t1] with 0 <= t0 <= t1, "
                                    f"got [{t0:g}, {t1:g}]")
    for group in ("pedestrians", "robots"):
        g = getattr(cfg, group)
        if g.pattern not in PATTERNS:
            raise ScenarioError(source, f"{group}.pattern", f"expected one of {', '.join(PATTERNS)}, "
                                f"got {brief(g.pattern)}")
        if g.at_goal not in AT_GOAL:
            raise ScenarioError(source, f"{group}.at_goal", f"expected one of {', '.join(AT_GOAL)}, "
                                f"got {brief(g.at_goal)}")
        if g.pattern_center and len(g.pattern_center) != 2:
            raise ScenarioError(source, f"{group}.pattern_center", f"expected [x, y] or [], got "
                                f"{brief(g.pattern_center)}")
        if len(g.agents) > LIMITS[f"{group}.count"]:
            raise ScenarioError(source, f"{group}.agents", f"expected at most {LIMITS[f'{group}.count']:g} "
                                f"agents, got {len(g.agents)}")
        for i, a in enumerate(g.agents):
            where = f"{group}.agents[{i}]"
            if a.at_goal not in AT_GOAL:
                raise ScenarioError(source, f"{where}.at_goal", f"expected one of {', '.join(AT_GOAL)}, "
                                    f"got {brief(a.at_goal)}")
            if not 0 < a.speed <= LIMITS[f"{group}.speed"]:
                raise ScenarioError(source, f"{where}.speed", f"expected a value in (0, "
                                    f"{LIMITS[f'{group}.speed']:g}], got {brief(a.speed)}")
            for name in ("start", "goal"):
                x, y = getattr(a, name)
                if not (0 <= x <= cfg.world.size[0] and 0 <= y <= cfg.world.size[1]):
                    raise ScenarioError(source, f"{where}.{name}", f"expected a point inside the room "
                                        f"[0, {cfg.world.size[0]:g}] x [0, {cfg.world.size[1]:g}], "
                                        f"got [{x:g}, {y:g}]")
    for name, sizes in (("start", (2, 3)), ("goal", (2,))):
        value = getattr(cfg.task, name)
        if value and len(value) not in sizes:
            shape = "[x, y] or [x, y, heading]" if name == "start" else "[x, y]"
            raise ScenarioError(source, f"task.{name}", f"expected {shape} or [], got {brief(value)}")
        if value and not (0 <= value[0] <= cfg.world.size[0] and 0 <= value[1] <= cfg.world.size[1]):
            raise ScenarioError(source, f"task.{name}", f"expected a point inside the room [0, "
                                f"{cfg.world.size[0]:g}] x [0, {cfg.world.size[1]:g}], got {brief(value)}")
    _check_fleet(cfg, source)
    if cfg.relation.omega_rule not in OMEGA_RULES:
        raise ScenarioError(source, "relation.omega_rule", f"expected one of {', '.join(OMEGA_RULES)}, "
                            f"got {brief(cfg.relation.omega_rule)}")
    if not 0 < cfg.sensors.lidar.fov_deg <= 360:
        raise ScenarioError(source, "sensors.lidar.fov_deg", "expected a value in (0, 360]")
    if cfg.navigation.scan_median % 2 == 0:
        raise ScenarioError(source, "navigation.scan_median",
                            "expected an odd number of beams (1: the raw scan), "
                            f"got {cfg.navigation.scan_median}")
    if cfg.sensors.lidar.range_min >= cfg.sensors.lidar.range_max:
        raise ScenarioError(source, "sensors.lidar.range_min", "expected a value < range_max")


def _apply_map(cfg: ScenarioConfig, source: str, base_dir: Path | None) -> None:
    """Load ``static.map``: the room becomes the map's extent, its occupied cells fixed boxes."""
    from orr_drake.occupancy_map import load_occupancy_map

    given = Path(cfg.static.map)
    candidates = [given] if given.is_absolute() else [*([base_dir / given] if base_dir else []), given]
    path = next((c for c in candidates if c.is_file()), None)
    if path is None:
        tried = " or ".join(f"'{c}'" for c in candidates)
        tried = tried if len(tried) <= 200 else tried[:197] + "..."
        raise ScenarioError(source, "static.map", f"no map file at {tried}")
    occ = load_occupancy_map(path)
    cfg.world.size = occ.size
    cfg.static.fixed_boxes = cfg.static.fixed_boxes + [
        Box(center=((b[0] + b[2]) / 2, (b[1] + b[3]) / 2), size=(b[2] - b[0], b[3] - b[1]))
        for b in occ.boxes]


def scenario_from_dict(data: Any, source: str = "<dict>",
                       base_dir: str | Path | None = None) -> ScenarioConfig:
    """Build and validate a ScenarioConfig from a plain mapping (parsed YAML); ``base_dir``
    is where a relative ``static.map`` is looked up first (the scenario file's folder)."""
    if data is None:
        data = {}
    cfg = _parse(data, ScenarioConfig, "", source)
    cfg.source = source
    if cfg.static.map:
        _apply_map(cfg, source, Path(base_dir) if base_dir is not None else None)
    _check_values(cfg, "", source)
    _check_limits(cfg, source)
    _check_semantics(cfg, source)
    return cfg


def builtin_scenario_names() -> list[str]:
    """Names of the scenarios shipped with the package, sorted."""
    files = resources.files("orr_drake").joinpath("scenarios").iterdir()
    return sorted(p.name[: -len(".yaml")] for p in files if p.name.endswith(".yaml"))


def _apply_override(data: dict, key: str, value: Any, source: str) -> None:
    parts = key.split(".")
    node = data
    for part in parts[:-1]:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ScenarioError(source, key, "cannot set a field inside a non-mapping value")
    node[parts[-1]] = value


class _StrictLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses a key given twice in one mapping (plain YAML keeps
    the last one silently)."""


def _construct_mapping(loader: _StrictLoader, node: yaml.MappingNode, deep: bool = False) -> dict:
    # Duplicates among the mapping's own keys only: keys a merge (``<<: *base``) brings in
    # may be overridden, as YAML intends.
    seen: dict[Any, int] = {}
    for key_node, _ in node.value:
        if key_node.tag == "tag:yaml.org,2002:merge":
            continue
        key = loader.construct_object(key_node, deep=deep)
        try:
            hash(key)
        except TypeError:
            raise yaml.constructor.ConstructorError(None, None, "a mapping key is not a plain value",
                                                    key_node.start_mark) from None
        if key in seen:
            raise yaml.constructor.ConstructorError(
                None, None, f"key {brief(key, 40)} given twice (first on line {seen[key] + 1})",
                key_node.start_mark)
        seen[key] = key_node.start_mark.line
    loader.flatten_mapping(node)
    return loader.construct_mapping(node, deep=deep)


_StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)

#: Most values a scenario file may hold once its aliases are expanded (a "billion laughs"
#: file of a few hundred bytes would otherwise expand to 10^9 values while it is checked).
MAX_YAML_VALUES = 100_000


def _count_values(data: Any, limit: int) -> int:
    count, stack = 0, [data]
    while stack and count <= limit:
        item = stack.pop()
        count += 1
        if isinstance(item, dict):
            stack.extend(item.keys())
            stack.extend(item.values())
        elif isinstance(item, list):
            stack.extend(item)
    return count


def parse_scenario_yaml(text: str, source: str) -> dict:
    """The mapping of a scenario file's text; one-line ``ScenarioError`` for invalid YAML,
    a key given twice, a file too large once aliases are expanded, or a non-mapping."""
    try:
        data = yaml.load(text, Loader=_StrictLoader)  # noqa: S506 - a SafeLoader subclass
    except ValueError:  # e.g. an integer beyond Python's 4300-digit conversion limit
        raise ScenarioError(source, "", "invalid YAML: a value is too large to read") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or ""
        detail = f": {problem}" if "given twice" in problem or "not a plain value" in problem else ""
        raise ScenarioError(source, "", f"invalid YAML{at}{detail}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ScenarioError(source, "", f"expected a mapping at the top level, got {type(data).__name__}")
    if _count_values(data, MAX_YAML_VALUES) > MAX_YAML_VALUES:
        raise ScenarioError(source, "", f"too large: more than {MAX_YAML_VALUES} values once its aliases "
                            "are expanded")
    return data


def load_scenario(name_or_path: str | Path, overrides: dict[str, Any] | None = None) -> ScenarioConfig:
    """Load a built-in scenario by name, or a user's YAML file by path.

    Args:
        name_or_path: a built-in name (see ``orr-nav scenarios``) or a path to a YAML file.
        overrides: dotted field paths to values applied before validation, e.g.
            ``{"sensors.lidar.sigma": 0.1, "pedestrians.count": [8, 8]}``.

    Raises:
        ScenarioError: unknown name, unreadable file, unknown key, wrong type or value.
    """
    if not isinstance(name_or_path, str | Path) or not str(name_or_path):
        raise ScenarioError(brief(name_or_path, 40), "", "expected a built-in scenario name or a path to a "
                            f".yaml file, got {type(name_or_path).__name__}")
    if overrides is not None:
        if not isinstance(overrides, dict):
            raise ScenarioError(str(name_or_path), "", "overrides: expected a mapping of dotted field names "
                                f"to values, got {type(overrides).__name__}")
        bad = [k for k in overrides if not isinstance(k, str) or not k]
        if bad:
            raise ScenarioError(str(name_or_path), "", f"overrides: expected dotted field names (strings), "
                                f"got {brief(bad[0], 40)}")
    text_source = str(name_or_path)
    if len(text_source) > 1024:
        raise ScenarioError(brief(text_source, 60), "", "expected a scenario name or a path of at most 1024 "
                            f"characters, got {len(text_source)}")
    path = Path(name_or_path)
    try:
        exists = path.exists()
    except OSError:  # a name the file system cannot even look up
        exists = False
    base_dir: Path | None = None
    if text_source in builtin_scenario_names():
        text = resources.files("orr_drake").joinpath("scenarios", f"{text_source}.yaml").read_text()
        source = text_source
        base_dir = Path(str(resources.files("orr_drake").joinpath("scenarios")))
    elif path.suffix in (".yaml", ".yml") or exists:
        source = str(path)
        base_dir = path.parent
        try:
            raw = path.read_bytes()
        except OSError as exc:
            raise ScenarioError(source, "", f"cannot read file ({exc.strerror})") from None
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise ScenarioError(source, "", f"not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset "
                                f"{exc.start})") from None
    else:
        raise ScenarioError(
            text_source,
            "",
            "unknown scenario; expected a built-in name ("
            + ", ".join(builtin_scenario_names())
            + ") or a path to a .yaml file",
        )
    data = parse_scenario_yaml(text, source)
    for key, value in (overrides or {}).items():
        _apply_override(data, key, value, source)
    return scenario_from_dict(data, source, base_dir)
