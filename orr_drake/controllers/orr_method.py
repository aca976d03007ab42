"""The full method ``orr``: the relation-aware policy with the planner fallback (§3.4).

Wiring (every stage direct feedthrough, so a reading reaches the wheels in the same tick)::

    planner (classical) ─ path ─► ObservationBuilder ─► PolicySystem ─► SpeedGovernor ─┐
    planner (classical) ─ velocity_reference ────────────────── fallback_command ─┤
    RelationGraph ─ graph (Conf(t)) ──────────────────────────────────────────► Arbiter
                                                                 Arbiter ─► PidTracker ─► command

The arbiter passes the policy's (v, w) while Conf(t) ≥ τc = 0.2 and the command is valid,
else the classical planner's (the OMPL path, with D* Lite replanning around tracked objects
that block it). By default the policy's command first passes a LiDAR speed governor (the
classical stack's safety layer: it slows or bends an arc that would run into the scan's
returns), and a policy that has not moved the robot 0.25 m in 3 s yields to the planner
for 4 s (``StallGate``); method ``orr_raw`` leaves both out, so the policy's own collisions count.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, Diagram, DiagramBuilder, LeafSystem, ValueProducer

from orr_drake.errors import OrrError
from orr_drake.objects import Tracks
from orr_drake.plants.layout import Layout
from orr_drake.reasoning.pipeline import empty_graph
from orr_drake.timing import timed

#: Where shipped policies live: models/orr_<scenario>/policy.pt at the repository root.
MODELS_DIR = Path(__file__).resolve().parents[2] / "models"


def resolve_policy(layout: Layout, policy: str | Path | None = None, method: str = "orr") -> Path:
    """The checkpoint of ``method`` for ``layout``'s scenario: ``policy`` if given, else
    ``$ORR_POLICY`` (``orr`` only), else the shipped ``models/<method>_<scenario>/policy.pt``.

    Raises:
        OrrError: no such file (one line saying how to get one).
    """
    chosen = policy or (os.environ.get("ORR_POLICY") if method == "orr" else None)
    path = Path(chosen) if chosen else MODELS_DIR / f"{method}_{layout.scenario.name}" / "policy.pt"
    if not path.is_file():
        raise OrrError(
            f"--policy: no policy checkpoint at '{path}'; expected a policy.pt from "
            f"`orr-nav train --method {method} --scenario {layout.scenario.name} --out DIR` "
            "(pass --policy DIR/policy.pt)"
        )
    return path


class ObservationBuilder(LeafSystem):
    """The policy's observation from the estimates, as the env builds it (``build_observation``).

    Input ports: ``pose_estimate`` (3), ``velocity_estimate`` (2), ``scan`` (beams),
    ``graph`` (RelationGraphState), ``tracks`` (Tracks), ``global_path`` ((K, 2) array).
    Output ports: ``robot`` (8), ``scan_obs`` (scan_beams), ``graph_obs`` (dict of nodes,
    adjacency, mask).
    """

    def __init__(self, layout: Layout, scan_beams: int, max_nodes: int,
                 relation_features: bool = True) -> None:
        super().__init__()
        from orr_drake.learning.env import ObservationParams

        cfg = layout.scenario
        beams = cfg.sensors.lidar.beams
        self._params = ObservationParams(
            goal=np.asarray(layout.goal, dtype=float), time_limit=cfg.task.time_limit_s,
            beam_index=(np.arange(scan_beams) * beams) // scan_beams, range_max=cfg.sensors.lidar.range_max,
            max_nodes=max_nodes, robot_radius=cfg.robot.radius, goal_tolerance=cfg.task.goal_tolerance,
            relation_features=relation_features,
        )
        self._pose = self.DeclareVectorInputPort("pose_estimate", 3)
        self._vel = self.DeclareVectorInputPort("velocity_estimate", 2)
        self._scan = self.DeclareVectorInputPort("scan", beams)
        self._graph = self.DeclareAbstractInputPort("graph", AbstractValue.Make(empty_graph()))
        self._tracks = self.DeclareAbstractInputPort("tracks", AbstractValue.Make(Tracks.empty()))
        self._path = self.DeclareAbstractInputPort("global_path", AbstractValue.Make(np.zeros((0, 2))))
        self._obs = self.DeclareCacheEntry(
            "observation",
            ValueProducer(allocate=lambda: AbstractValue.Make({}), calc=self._calc_obs),
            {self.all_input_ports_ticket(), self.time_ticket()},
        )
        self.DeclareVectorOutputPort("robot", 8, lambda c, o: o.SetFromVector(self._get(c)["robot"]),
                                     {self._obs.ticket()})
        self.DeclareVectorOutputPort("scan_obs", scan_beams,
                                     lambda c, o: o.SetFromVector(self._get(c)["scan"]), {self._obs.ticket()})
        self.DeclareAbstractOutputPort(
            "graph_obs", lambda: AbstractValue.Make({}),
            lambda c, o: o.set_value({k: self._get(c)[k] for k in ("nodes", "adjacency", "mask")}),
            {self._obs.ticket()})

    def _get(self, context: Context) -> dict:
        return self._obs.Eval(context)

    @timed("observation")
    def _calc_obs(self, context: Context, value: AbstractValue) -> None:
        from orr_drake.learning.env import build_observation

        value.set_value(build_observation(
            self._params, np.asarray(self._pose.Eval(context)), np.asarray(self._vel.Eval(context)),
            np.asarray(self._scan.Eval(context)), self._graph.Eval(context), self._tracks.Eval(context),
            self._path.Eval(context), context.get_time()))


def _add_planner_and_policy(b: DiagramBuilder, layout: Layout, policy: str | Path | None, method: str
                            ) -> tuple[LeafSystem, LeafSystem, Diagram]:
    """Add the classical planner (the policy's guide, and the fallback), the observation
    builder and the policy to ``b``; export the method inputs. Returns (policy, obs, planner)."""
    from orr_drake.controllers.classical import make_classical
    from orr_drake.systems.policy_system import PolicySystem

    robot = layout.scenario.robot
    pol = b.AddNamedSystem("policy", PolicySystem(resolve_policy(layout, policy, method), robot.v_min,
                                                  robot.v_max, robot.w_max))
    sizes = pol.config["sizes"]
    obs = b.AddNamedSystem("observation", ObservationBuilder(
        layout, int(sizes["scan_beams"]), int(sizes["max_nodes"]), relation_features=pol.needs_graph))
    planner = b.AddNamedSystem("planner", make_classical(layout))
    b.Connect(planner.GetOutputPort("path"), obs.GetInputPort("global_path"))
    b.Connect(obs.GetOutputPort("robot"), pol.GetInputPort("robot"))
    b.Connect(obs.GetOutputPort("scan_obs"), pol.GetInputPort("scan"))
    b.Connect(obs.GetOutputPort("graph_obs"), pol.GetInputPort("graph_obs"))
    for name in ("pose_estimate", "velocity_estimate", "scan", "tracks"):
        b.ExportInput(obs.GetInputPort(name), name)
        b.ConnectInput(name, planner.GetInputPort(name))
    b.ExportInput(obs.GetInputPort("graph"), "graph")
    return pol, obs, planner


def make_orr(layout: Layout, policy: str | Path | None = None, shield: bool = True) -> Diagram:
    """The ``orr`` method for ``layout`` (see the module docstring).

    Exported inputs: ``pose_estimate``, ``velocity_estimate``, ``scan``, ``graph``,
    ``tracks``; outputs ``command`` and ``arbiter_stats``. ``policy`` selects the
    checkpoint (``resolve_policy``). The classical planner (OMPL path, D* Lite around
    tracked objects that block it, pure pursuit, speed governor) runs every tick: its
    path is the policy's guide (the observed waypoint) and its command the fallback.
    ``shield`` passes the policy's command through a LiDAR ``SpeedGovernor`` (the same
    safety layer as the classical stack's) before the arbiter, and hands over to the
    fallback for 4 s when the robot has not moved 0.25 m in 3 s (``StallGate``);
    ``shield=False`` (method ``orr_raw``) lets the raw policy drive, as the paper's method
    is described.
    """
    from orr_drake.controllers.arbiter import Arbiter, StallGate
    from orr_drake.controllers.pid import PidTracker
    from orr_drake.controllers.safety import SpeedGovernor

    cfg = layout.scenario
    dt = cfg.control_period_s
    robot = cfg.robot
    b = DiagramBuilder()
    pol, _, planner = _add_planner_and_policy(b, layout, policy, "orr")
    arbiter = b.AddNamedSystem("arbiter", Arbiter(v_limits=(robot.v_min, robot.v_max),
                                                  w_limits=(-robot.w_max, robot.w_max), dt=dt))
    pid = b.AddNamedSystem("pid", PidTracker(robot, layout.friction, dt))
    if shield:
        guard = b.AddNamedSystem("policy_shield", SpeedGovernor(cfg.sensors.lidar, robot.radius, dt=dt))
        b.Connect(pol.GetOutputPort("policy_command"), guard.GetInputPort("velocity_reference"))
        b.Connect(guard.GetOutputPort("velocity_reference"), arbiter.GetInputPort("policy_command"))
        b.ConnectInput("scan", guard.GetInputPort("scan"))
        gate = b.AddNamedSystem("stall_gate", StallGate(dt=dt))
        b.ConnectInput("pose_estimate", gate.GetInputPort("pose_estimate"))
        b.Connect(gate.GetOutputPort("policy_available"), arbiter.GetInputPort("policy_available"))
    else:
        b.Connect(pol.GetOutputPort("policy_command"), arbiter.GetInputPort("policy_command"))
    b.Connect(planner.GetOutputPort("velocity_reference"), arbiter.GetInputPort("fallback_command"))
    b.Connect(arbiter.GetOutputPort("command"), pid.GetInputPort("velocity_reference"))
    b.ConnectInput("velocity_estimate", pid.GetInputPort("velocity_estimate"))
    b.ConnectInput("graph", arbiter.GetInputPort("graph"))
    b.ExportOutput(pid.GetOutputPort("command"), "command")
    b.ExportOutput(arbiter.GetOutputPort("arbiter_stats"), "arbiter_stats")
    diagram = b.Build()
    diagram.set_name("orr" if shield else "orr_raw")
    return diagram


def make_learned(layout: Layout, policy: str | Path | None = None, method: str = "no_orr") -> Diagram:
    """A learned baseline (``no_orr`` or ``ppo``): the policy drives through the PID alone.

    No relation module means no Conf(t), so there is no arbiter and no fallback: the
    baselines of §4.1 are plain RL navigation. They see the same guide waypoint as ``orr``
    (the classical planner's path). Exported inputs: ``pose_estimate``,
    ``velocity_estimate``, ``scan``, ``graph``, ``tracks``; output ``command``.
    """
    from orr_drake.controllers.pid import PidTracker

    cfg = layout.scenario
    b = DiagramBuilder()
    pol, _, _ = _add_planner_and_policy(b, layout, policy, method)
    pid = b.AddNamedSystem("pid", PidTracker(cfg.robot, layout.friction, cfg.control_period_s))
    b.Connect(pol.GetOutputPort("policy_command"), pid.GetInputPort("velocity_reference"))
    b.ConnectInput("velocity_estimate", pid.GetInputPort("velocity_estimate"))
    b.ExportOutput(pid.GetOutputPort("command"), "command")
    diagram = b.Build()
    diagram.set_name(method)
    return diagram


__all__ = ["MODELS_DIR", "ObservationBuilder", "make_learned", "make_orr", "resolve_policy"]
