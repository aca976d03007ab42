"""Run one episode of a navigation diagram and collect its outcome and metrics."""

from __future__ import annotations

import hashlib
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus

from orr_drake.config import ScenarioConfig, load_scenario
from orr_drake.diagram import FleetDiagram, NavigationDiagram, build_fleet_diagram, build_navigation_diagram
from orr_drake.fileio import atomic_write_text
from orr_drake.plants.layout import Layout
from orr_drake.systems.faults import fault_counts
from orr_drake.systems.monitor import COLLISION, RUNNING, STATUS_NAMES, SUCCESS, TIMEOUT, EpisodeMonitor
from orr_drake.systems.motion_meter import MOTION_FIELDS


@dataclass
class EpisodeResult:
    """Outcome and metrics of one episode. ``wall_s`` is the only wall-clock figure."""

    scenario: str
    method: str
    seed: int
    outcome: str
    success: bool
    collision: bool
    timeout: bool
    path_length: float
    nav_time: float
    steps: int
    min_clearance: float
    collided_with: str
    #: Policy→fallback switches of the method's Arbiter (the paper's "number of policy
    #: adaptive adjustments"); None for methods without an arbiter.
    fallback_switches: int | None
    trajectory_hash: str
    wall_s: float
    trajectory: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 3)))
    #: Faults the episode met, per kind (``systems.faults.fault_counts``); empty without faults.
    faults: dict[str, int] = field(default_factory=dict)
    #: Times a speed governor of the method cut a moving reference to a hold.
    safety_stops: int = 0
    #: Share of the episode's ticks at whose end a pedestrian's disc was within 0.2 m of the
    #: robot's (CrowdNav's discomfort frequency; ``systems.monitor.DISCOMFORT_DIST``).
    discomfort_frequency: float = 0.0
    #: Smallest disc-to-disc gap to a pedestrian over the episode (m; None without any).
    min_pedestrian_gap: float | None = None
    #: Times the method's path selector changed the route it follows (global path or D*
    #: Lite's detour); None for methods without one.
    route_switches: int | None = None
    #: Recoveries (back up, rotate, replan) the method started (``navigation.recovery``);
    #: None for methods without a ``RecoveryBehavior``.
    recoveries: int | None = None
    #: Ticks at which an ``EvasionGuard`` evaded a predicted collision
    #: (``navigation.evasion``); None for methods without one.
    evasion_ticks: int | None = None
    #: Root-mean-square gap between the velocity the method asked its PID for at one tick
    #: and the body's velocity at the next (m/s, rad/s), and between the driven wheels' and
    #: the body's velocity (slip; ``systems.motion_meter``); None where the method has no
    #: velocity reference or the episode had no tick.
    tracking_v_rms: float | None = None
    tracking_w_rms: float | None = None
    slip_v_rms: float | None = None
    slip_w_rms: float | None = None

    def to_json_dict(self) -> dict:
        """The JSON-ready metrics (trajectory itself left out; its hash is kept)."""
        d = asdict(self)
        d.pop("trajectory")
        d["path_length"] = round(d["path_length"], 9)
        d["nav_time"] = round(d["nav_time"], 9)
        d["min_clearance"] = round(d["min_clearance"], 9)
        return d


def trajectory_hash(traj: np.ndarray) -> str:
    """SHA-256 of the exact float64 bytes of a trajectory (bit-identical ⇔ same hash)."""
    return hashlib.sha256(np.ascontiguousarray(traj, dtype=np.float64).tobytes()).hexdigest()


def _method_systems(method) -> list:
    out, stack = [], [method]
    while stack:  # the method and every system inside it, sub-diagrams included
        system = stack.pop()
        out.append(system)
        if hasattr(system, "GetSystems"):
            stack.extend(system.GetSystems())
    return out


def _safety_stops(method, root_context) -> int:
    """Holds of the speed governor on the command path: ``orr``'s policy shield where there
    is one (the planner's own governor runs every tick as the fallback, in command or not),
    else the method's governor (``classical``). 0 for a method without one."""
    from orr_drake.controllers.safety import SpeedGovernor

    governors = [s for s in _method_systems(method) if isinstance(s, SpeedGovernor)]
    shield = [s for s in governors if s.get_name() == "policy_shield"]
    chosen = shield or governors[:1]
    return sum(s.holds(s.GetMyContextFromRoot(root_context)) for s in chosen)


def _arbiter_switches(method, root_context) -> int | None:
    """Switch count of the first Arbiter inside the method (None when it has none)."""
    from orr_drake.controllers.arbiter import Arbiter

    systems = [method] + (list(method.GetSystems()) if hasattr(method, "GetSystems") else [])
    for system in systems:
        if isinstance(system, Arbiter):
            stats = system.GetOutputPort("arbiter_stats").Eval(system.GetMyContextFromRoot(root_context))
            return int(stats[1])
    return None


def _route_switches(method, root_context) -> int | None:
    """Route switches of the method's path selector (None when it has none)."""
    from orr_drake.controllers.path_selector import PathSelector

    for system in _method_systems(method):
        if isinstance(system, PathSelector):
            ctx = system.GetMyContextFromRoot(root_context)
            return int(system.GetOutputPort("route_switches").Eval(ctx)[0])
    return None


def _recoveries(method, root_context) -> int | None:
    """Recoveries started by the method's ``RecoveryBehavior`` (None when it has none)."""
    from orr_drake.controllers.recovery import RecoveryBehavior

    found = [s for s in _method_systems(method) if isinstance(s, RecoveryBehavior)]
    if not found:
        return None
    return sum(s.recoveries(s.GetMyContextFromRoot(root_context)) for s in found)


def _evasion_ticks(method, root_context) -> int | None:
    """Threat ticks of the method's ``EvasionGuard`` (None when it has none)."""
    from orr_drake.controllers.evasion import EvasionGuard

    found = [s for s in _method_systems(method) if isinstance(s, EvasionGuard)]
    if not found:
        return None
    return sum(s.threat_ticks(s.GetMyContextFromRoot(root_context)) for s in found)


def _run_until_over(diagram, done, cfg: ScenarioConfig, realtime_rate: float = 0.0):
    """Simulate ``diagram`` until ``done(context)`` or one tick past the time limit."""
    simulator = Simulator(diagram)

    def monitor(ctx):
        if done(ctx):
            return EventStatus.ReachedTermination(diagram, "episode over")
        return EventStatus.DidNothing()

    simulator.set_monitor(monitor)
    simulator.set_target_realtime_rate(realtime_rate)
    simulator.Initialize()
    # One tick beyond the limit lets the monitor register the timeout.
    simulator.AdvanceTo(cfg.task.time_limit_s + 2 * cfg.control_period_s)
    return simulator.get_mutable_context()


def _episode_result(layout: Layout, method_name: str, status, log, method, monitor, context,
                    wall_s: float, meter=None) -> EpisodeResult:
    """One robot's ``EpisodeResult`` from its monitor ``status``, pose ``log`` and systems."""
    cfg = layout.scenario
    code = int(status[0])
    if code == RUNNING:
        code = TIMEOUT
    steps = int(status[1])
    traj = log.data().T[:steps].copy()
    return EpisodeResult(
        scenario=cfg.name,
        method=method_name,
        seed=layout.seed,
        outcome=STATUS_NAMES[code],
        success=code == SUCCESS,
        collision=code == COLLISION,
        timeout=code == TIMEOUT,
        path_length=float(status[2]),
        nav_time=float(status[5]),
        steps=steps,
        min_clearance=float(status[3]),
        collided_with=EpisodeMonitor.HIT_KINDS[int(status[4])],
        fallback_switches=_arbiter_switches(method, context),
        trajectory_hash=trajectory_hash(traj),
        wall_s=round(wall_s, 3),
        trajectory=traj,
        faults=(fault_counts(cfg.faults, layout.seed, steps, cfg.control_period_s, cfg.sensors.lidar.beams)
                if cfg.faults.any() else {}),
        safety_stops=_safety_stops(method, context),
        route_switches=_route_switches(method, context),
        recoveries=_recoveries(method, context),
        evasion_ticks=_evasion_ticks(method, context),
        **_comfort(monitor, context, steps),
        **_motion(meter, context),
    )


def simulate(nav: NavigationDiagram, realtime_rate: float = 0.0) -> EpisodeResult:
    """Simulate ``nav`` until the monitor ends the episode; return its result."""
    t0 = time.perf_counter()
    status_port = nav.diagram.GetOutputPort("status")
    context = _run_until_over(nav.diagram, lambda ctx: status_port.Eval(ctx)[0] != RUNNING,
                              nav.layout.scenario, realtime_rate)
    log = nav.pose_logger.FindLog(context)
    meter = nav.system("motion_meter") if nav.diagram.HasSubsystemNamed("motion_meter") else None
    return _episode_result(nav.layout, nav.method, status_port.Eval(context), log, nav.system("method"),
                           nav.system("monitor"), context, time.perf_counter() - t0, meter)


def _motion(meter, root_context) -> dict:
    """The ``MotionMeter``'s RMS figures (``EpisodeResult``'s ``tracking_*`` and ``slip_*``;
    empty without a meter, None before its first measured tick)."""
    if meter is None:
        return {}
    stats = meter.GetOutputPort("motion_stats").Eval(meter.GetMyContextFromRoot(root_context))
    return {name: round(float(v), 9) if math.isfinite(v) else None
            for name, v in zip(MOTION_FIELDS, stats[1:], strict=True)}


def _comfort(monitor, root_context, steps: int) -> dict:
    ticks, gap = monitor.GetOutputPort("comfort").Eval(monitor.GetMyContextFromRoot(root_context))
    return {"discomfort_frequency": round(float(ticks) / steps, 9) if steps else 0.0,
            "min_pedestrian_gap": round(float(gap), 9) if math.isfinite(gap) else None}


@dataclass
class FleetResult:
    """Outcome and metrics of one fleet episode (``diagram.build_fleet_diagram``).

    ``robots`` holds each robot's own ``EpisodeResult`` (its seed is the robot's noise seed,
    ``diagram.robot_seed``); the rest is the fleet's, from ground truth: every robot reached
    its goal without contact (``all_success``), the last arrival (``makespan``, s; None
    unless all succeeded), the summed path lengths, the smallest centre distance between two
    robots, the time any pair spent below ``fleet.min_separation``, robot–robot contacts
    (first ticks of contact, per pair), deadlocks (``fleet.deadlock_window_s`` without any
    unfinished robot progressing) and, per robot, the ticks its separation guard changed
    the command. ``wall_s`` is the only wall-clock figure.
    """

    scenario: str
    methods: list[str]
    seed: int
    robots: list[EpisodeResult]
    all_success: bool
    makespan: float | None
    total_path_length: float
    min_robot_distance: float
    time_below_separation: float
    robot_collisions: int
    deadlocks: int
    separation_cuts: list[int]
    steps: int
    wall_s: float

    def to_json_dict(self) -> dict:
        """The JSON-ready metrics (each robot's as ``EpisodeResult.to_json_dict``)."""
        d = {k: v for k, v in asdict(self).items() if k != "robots"}
        d["robots"] = [r.to_json_dict() for r in self.robots]
        for k in ("total_path_length", "min_robot_distance", "time_below_separation"):
            d[k] = round(d[k], 9)
        return d


def simulate_fleet(fleet: FleetDiagram, realtime_rate: float = 0.0) -> FleetResult:
    """Simulate a fleet diagram until every robot's episode is over (or the time limit)."""
    t0 = time.perf_counter()
    port = fleet.diagram.GetOutputPort("fleet_status")
    cfg = fleet.layout.scenario
    context = _run_until_over(fleet.diagram, lambda ctx: port.Eval(ctx)[0] == 0, cfg, realtime_rate)
    wall = time.perf_counter() - t0
    robots = []
    for i, stack in enumerate(fleet.stacks):
        sub = stack.GetMyContextFromRoot(context)
        robots.append(_episode_result(
            fleet.robot_layouts[i], fleet.methods[i], stack.GetOutputPort("status").Eval(sub),
            fleet.pose_loggers[i].FindLog(context), fleet.system(i, "method"), fleet.system(i, "monitor"),
            context, wall))
    fs = port.Eval(context)
    all_success = all(r.success for r in robots)
    cuts = [int(st.GetOutputPort("separation_cuts").Eval(st.GetMyContextFromRoot(context))[0])
            for st in fleet.stacks]
    return FleetResult(
        scenario=cfg.name, methods=list(fleet.methods), seed=fleet.layout.seed, robots=robots,
        all_success=all_success, makespan=max(r.nav_time for r in robots) if all_success else None,
        total_path_length=float(sum(r.path_length for r in robots)), min_robot_distance=float(fs[1]),
        time_below_separation=float(fs[2]), robot_collisions=int(fs[3]), deadlocks=int(fs[4]),
        separation_cuts=cuts, steps=max(r.steps for r in robots), wall_s=round(wall, 3))


def run_fleet_episode(scenario: ScenarioConfig | str | Path, methods: str | list[str] = "classical",
                      seed: int = 0, meshcat: Meshcat | None = None, realtime_rate: float = 0.0,
                      method_kwargs: dict | list[dict | None] | None = None) -> FleetResult:
    """Build the fleet diagram for ``(scenario, methods, seed)`` and simulate one episode."""
    cfg = scenario if isinstance(scenario, ScenarioConfig) else load_scenario(scenario)
    fleet = build_fleet_diagram(cfg, methods, seed=seed, meshcat=meshcat, method_kwargs=method_kwargs)
    return simulate_fleet(fleet, realtime_rate)


def run_episode(
    scenario: ScenarioConfig | str | Path,
    method: str = "goal_seeker",
    seed: int = 0,
    meshcat: Meshcat | None = None,
    realtime_rate: float = 0.0,
    method_kwargs: dict | None = None,
) -> EpisodeResult:
    """Build the diagram for ``(scenario, method, seed)`` and simulate one episode."""
    cfg = scenario if isinstance(scenario, ScenarioConfig) else load_scenario(scenario)
    nav = build_navigation_diagram(cfg, method=method, seed=seed, meshcat=meshcat,
                                   method_kwargs=method_kwargs)
    return simulate(nav, realtime_rate)


def write_html_replay(
    scenario: ScenarioConfig | str | Path,
    method: str = "goal_seeker",
    seed: int = 0,
    path: str | Path = "replay.html",
    layout: Layout | None = None,
    method_kwargs: dict | None = None,
) -> EpisodeResult:
    """Simulate one episode while recording it in Meshcat; write a self-contained HTML replay.

    The file (``meshcat.StaticHtml()``, scripts inlined) is written to a temporary file
    next to ``path`` and moved into place, so a reader never sees a partial replay.
    ``layout`` replaces the layout generated from ``seed`` (e.g. a smaller test scene).
    """
    from pydrake.geometry import MeshcatParams

    cfg = scenario if isinstance(scenario, ScenarioConfig) else load_scenario(scenario)
    # Meshcat's default host is every interface; a replay needs no outside connection.
    meshcat = Meshcat(MeshcatParams(host="localhost"))
    nav = build_navigation_diagram(cfg, method=method, seed=seed, meshcat=meshcat, layout=layout,
                                   method_kwargs=method_kwargs)
    vis = nav.system("visualizer")
    result = _record(meshcat, [vis], lambda: simulate(nav), lambda r: [r.trajectory], path)
    return result


def write_fleet_html_replay(
    scenario: ScenarioConfig | str | Path,
    methods: str | list[str] = "classical",
    seed: int = 0,
    path: str | Path = "replay.html",
    method_kwargs: dict | list[dict | None] | None = None,
) -> FleetResult:
    """``write_html_replay`` for a fleet: every robot in its own colour, with its own goal,
    trail and path (``diagram.build_fleet_diagram``)."""
    from pydrake.geometry import MeshcatParams

    cfg = scenario if isinstance(scenario, ScenarioConfig) else load_scenario(scenario)
    meshcat = Meshcat(MeshcatParams(host="localhost"))
    fleet = build_fleet_diagram(cfg, methods, seed=seed, meshcat=meshcat, method_kwargs=method_kwargs)
    visualizers = [fleet.diagram.GetSubsystemByName(f"visualizer_{i}") for i in range(len(fleet))]
    return _record(meshcat, visualizers, lambda: simulate_fleet(fleet),
                   lambda r: [robot.trajectory for robot in r.robots], path)


def _record(meshcat: Meshcat, visualizers: list, run, trajectories, path: str | Path):
    # Frames only at the visualizers' publish times keep the replay small.
    meshcat.StartRecording(frames_per_second=1.0 / visualizers[0].publish_period,
                           set_visualizations_while_recording=False)
    result = run()
    meshcat.StopRecording()
    meshcat.PublishRecording()
    for vis, traj in zip(visualizers, trajectories(result), strict=True):
        vis.finish(traj)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, meshcat.StaticHtml())
    return result
