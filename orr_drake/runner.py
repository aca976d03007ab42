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
from orr_drake.diagram import NavigationDiagram, build_navigation_diagram
from orr_drake.fileio import atomic_write_text
from orr_drake.plants.layout import Layout
from orr_drake.systems.faults import fault_counts
from orr_drake.systems.monitor import COLLISION, RUNNING, STATUS_NAMES, SUCCESS, TIMEOUT, EpisodeMonitor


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


def _method_systems(nav: NavigationDiagram) -> list:
    method = nav.system("method")
    out, stack = [], [method]
    while stack:  # the method and every system inside it, sub-diagrams included
        system = stack.pop()
        out.append(system)
        if hasattr(system, "GetSystems"):
            stack.extend(system.GetSystems())
    return out


def _safety_stops(nav: NavigationDiagram, root_context) -> int:
    """Holds of the speed governor on the command path: ``orr``'s policy shield where there
    is one (the planner's own governor runs every tick as the fallback, in command or not),
    else the method's governor (``classical``). 0 for a method without one."""
    from orr_drake.controllers.safety import SpeedGovernor

    governors = [s for s in _method_systems(nav) if isinstance(s, SpeedGovernor)]
    shield = [s for s in governors if s.get_name() == "policy_shield"]
    chosen = shield or governors[:1]
    return sum(s.holds(s.GetMyContextFromRoot(root_context)) for s in chosen)


def _arbiter_switches(nav: NavigationDiagram, root_context) -> int | None:
    """Switch count of the first Arbiter inside the method (None when it has none)."""
    from orr_drake.controllers.arbiter import Arbiter

    method = nav.system("method")
    systems = [method] + (list(method.GetSystems()) if hasattr(method, "GetSystems") else [])
    for system in systems:
        if isinstance(system, Arbiter):
            stats = system.GetOutputPort("arbiter_stats").Eval(system.GetMyContextFromRoot(root_context))
            return int(stats[1])
    return None


def simulate(nav: NavigationDiagram, realtime_rate: float = 0.0) -> EpisodeResult:
    """Simulate ``nav`` until the monitor ends the episode; return its result."""
    t0 = time.perf_counter()
    diagram = nav.diagram
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    status_port = diagram.GetOutputPort("status")

    def monitor(ctx):
        if status_port.Eval(ctx)[0] != RUNNING:
            return EventStatus.ReachedTermination(diagram, "episode over")
        return EventStatus.DidNothing()

    simulator.set_monitor(monitor)
    simulator.set_target_realtime_rate(realtime_rate)
    simulator.Initialize()
    cfg = nav.layout.scenario
    dt = cfg.control_period_s
    # One tick beyond the limit lets the monitor register the timeout.
    simulator.AdvanceTo(cfg.task.time_limit_s + 2 * dt)
    status = status_port.Eval(context)
    code = int(status[0])
    if code == RUNNING:
        code = TIMEOUT
    log = nav.pose_logger.FindLog(context)
    steps = int(status[1])
    traj = log.data().T[:steps].copy()
    return EpisodeResult(
        scenario=cfg.name,
        method=nav.method,
        seed=nav.layout.seed,
        outcome=STATUS_NAMES[code],
        success=code == SUCCESS,
        collision=code == COLLISION,
        timeout=code == TIMEOUT,
        path_length=float(status[2]),
        nav_time=float(status[5]),
        steps=steps,
        min_clearance=float(status[3]),
        collided_with=EpisodeMonitor.HIT_KINDS[int(status[4])],
        fallback_switches=_arbiter_switches(nav, context),
        trajectory_hash=trajectory_hash(traj),
        wall_s=round(time.perf_counter() - t0, 3),
        trajectory=traj,
        faults=(fault_counts(cfg.faults, nav.layout.seed, steps, dt, cfg.sensors.lidar.beams)
                if cfg.faults.any() else {}),
        safety_stops=_safety_stops(nav, context),
        **_comfort(nav, context, steps),
    )


def _comfort(nav: NavigationDiagram, root_context, steps: int) -> dict:
    monitor = nav.system("monitor")
    ticks, gap = monitor.GetOutputPort("comfort").Eval(monitor.GetMyContextFromRoot(root_context))
    return {"discomfort_frequency": round(float(ticks) / steps, 9) if steps else 0.0,
            "min_pedestrian_gap": round(float(gap), 9) if math.isfinite(gap) else None}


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
    # Frames only at the visualizer's publish times keep the replay small.
    meshcat.StartRecording(frames_per_second=1.0 / vis.publish_period,
                           set_visualizations_while_recording=False)
    result = simulate(nav)
    meshcat.StopRecording()
    meshcat.PublishRecording()
    vis.finish(result.trajectory)
    html = meshcat.StaticHtml()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, html)
    return result
