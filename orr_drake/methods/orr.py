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

from pathlib import Path

from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem

from orr_drake.controllers.arbiter import Arbiter, StallGate
from orr_drake.controllers.pid import PidTracker
from orr_drake.controllers.safety import SpeedGovernor
from orr_drake.errors import OrrError
from orr_drake.methods.classical import add_local_behaviours, make_classical
from orr_drake.plants.layout import Layout
from orr_drake.policy.blocks import ObservationBuilder
from orr_drake.policy.checkpoint import resolve_policy
from orr_drake.policy.system import PolicySystem


def _add_planner_and_policy(b: DiagramBuilder, layout: Layout, policy: str | Path | None, method: str
                            ) -> tuple[LeafSystem, LeafSystem, Diagram]:
    """Add the classical planner (the policy's guide, and the fallback), the observation
    builder and the policy to ``b``; export the method inputs. Returns (policy, obs, planner)."""
    robot = layout.scenario.robot
    pol = b.AddNamedSystem("policy", PolicySystem(resolve_policy(layout, policy, method), robot.v_min,
                                                  robot.v_max, robot.w_max))
    trained = pol.config.get("method")
    if trained is not None and trained != method:
        raise OrrError(f"--policy: {pol.path} was trained as '{trained}', not '{method}'; pass "
                       f"--method {trained} or a {method} checkpoint")
    sizes = pol.config["sizes"]
    # The graph entries as the policy trained on them (the stock MLP of ppo reads them with
    # the relation features off: only the robot and goal rows).
    obs = b.AddNamedSystem("observation", ObservationBuilder(
        layout, int(sizes["scan_beams"]), int(sizes["max_nodes"]), relation_features=pol.relation_features,
        scan_near_scale=pol.scan_near_scale))
    # The learned methods use the planner's path and governed command, never its PID.
    # orr's own evasion and recovery (after the arbiter) cover the planner's command too.
    planner = b.AddNamedSystem("planner", make_classical(layout, with_pid=False, local_behaviours=False))
    b.Connect(planner.GetOutputPort("path"), obs.GetInputPort("global_path"))
    b.Connect(obs.GetOutputPort("robot"), pol.GetInputPort("robot"))
    b.Connect(obs.GetOutputPort("scan_obs"), pol.GetInputPort("scan"))
    b.Connect(obs.GetOutputPort("graph_obs"), pol.GetInputPort("graph_obs"))
    for name in ("pose_estimate", "velocity_estimate", "scan", "tracks"):
        b.ExportInput(obs.GetInputPort(name), name)
        if name != "velocity_estimate":  # only the planner's PID read it, and it has none here
            b.ConnectInput(name, planner.GetInputPort(name))
    b.ExportInput(obs.GetInputPort("graph"), "graph")
    return pol, obs, planner


def make_orr(layout: Layout, policy: str | Path | None = None, shield: bool = True) -> Diagram:
    """The ``orr`` method for ``layout`` (see the module docstring).

    Exported inputs: ``pose_estimate``, ``velocity_estimate``, ``scan``, ``graph``,
    ``tracks``; outputs ``command``, ``velocity_reference`` (what the PID is asked to
    reach) and ``arbiter_stats``. ``policy`` selects the
    checkpoint (``resolve_policy``). The classical planner (OMPL path, D* Lite around
    tracked objects that block it, pure pursuit, speed governor) runs every tick: its
    path is the policy's guide (the observed waypoint) and its command the fallback.
    ``shield`` passes the policy's command through a LiDAR ``SpeedGovernor`` (the same
    safety layer as the classical stack's) before the arbiter, and hands over to the
    fallback for 4 s when the robot has not moved 0.25 m in 3 s (``StallGate``);
    ``shield=False`` (method ``orr_raw``) lets the raw policy drive, as the paper's method
    is described.
    """
    cfg = layout.scenario
    dt = cfg.control_period_s
    robot = cfg.robot
    b = DiagramBuilder()
    pol, _, planner = _add_planner_and_policy(b, layout, policy, "orr")
    arbiter = b.AddNamedSystem("arbiter", Arbiter(v_limits=(robot.v_min, robot.v_max),
                                                  w_limits=(-robot.w_max, robot.w_max), dt=dt))
    pid = b.AddNamedSystem("pid", PidTracker(robot, layout.friction, dt))
    if shield:
        guard = b.AddNamedSystem("policy_shield", SpeedGovernor(
            cfg.sensors.lidar, robot.radius, dt=dt, guard_reverse=cfg.navigation.reverse_guard,
            scan_median=cfg.navigation.scan_median,
            keep_footprint=cfg.navigation.keep_footprint))
        b.Connect(pol.GetOutputPort("policy_command"), guard.GetInputPort("velocity_reference"))
        b.Connect(guard.GetOutputPort("velocity_reference"), arbiter.GetInputPort("policy_command"))
        b.ConnectInput("scan", guard.GetInputPort("scan"))
        gate = b.AddNamedSystem("stall_gate", StallGate(dt=dt))
        b.ConnectInput("pose_estimate", gate.GetInputPort("pose_estimate"))
        b.Connect(gate.GetOutputPort("policy_available"), arbiter.GetInputPort("policy_available"))
    else:
        b.Connect(pol.GetOutputPort("policy_command"), arbiter.GetInputPort("policy_command"))
    b.Connect(planner.GetOutputPort("velocity_reference"), arbiter.GetInputPort("fallback_command"))
    reference = arbiter.GetOutputPort("command")
    reference, added = add_local_behaviours(b, layout, reference, velocity_estimate=True)
    if shield:  # a predicted collision or a recovery hands over to the fallback, as a stall does
        for name, port in (("evasion", "threat"), ("recovery", "recovery")):
            if name in added:
                b.Connect(added[name].GetOutputPort(port), gate.GetInputPort(port))
    b.Connect(reference, pid.GetInputPort("velocity_reference"))
    b.ConnectInput("velocity_estimate", pid.GetInputPort("velocity_estimate"))
    b.ConnectInput("graph", arbiter.GetInputPort("graph"))
    b.ExportOutput(pid.GetOutputPort("command"), "command")
    b.ExportOutput(reference, "velocity_reference")
    b.ExportOutput(arbiter.GetOutputPort("arbiter_stats"), "arbiter_stats")
    diagram = b.Build()
    diagram.set_name("orr" if shield else "orr_raw")
    return diagram


def make_learned(layout: Layout, policy: str | Path | None = None, method: str = "no_orr") -> Diagram:
    """A learned baseline (``no_orr`` or ``ppo``): the policy drives through the PID alone.

    No relation module means no Conf(t), so there is no arbiter and no fallback: the
    baselines of §4.1 are plain RL navigation. They see the same guide waypoint as ``orr``
    (the classical planner's path). Exported inputs: ``pose_estimate``,
    ``velocity_estimate``, ``scan``, ``graph``, ``tracks``; outputs ``command`` and
    ``velocity_reference`` (the policy's command, the PID's reference).
    """
    cfg = layout.scenario
    b = DiagramBuilder()
    pol, _, _ = _add_planner_and_policy(b, layout, policy, method)
    pid = b.AddNamedSystem("pid", PidTracker(cfg.robot, layout.friction, cfg.control_period_s))
    b.Connect(pol.GetOutputPort("policy_command"), pid.GetInputPort("velocity_reference"))
    b.ConnectInput("velocity_estimate", pid.GetInputPort("velocity_estimate"))
    b.ExportOutput(pid.GetOutputPort("command"), "command")
    b.ExportOutput(pol.GetOutputPort("policy_command"), "velocity_reference")
    diagram = b.Build()
    diagram.set_name(method)
    return diagram


def make_orr_raw(layout: Layout, policy: str | Path | None = None) -> Diagram:
    """``orr`` without the speed governor and stall gate on the policy's command (the
    paper's wiring): ``make_orr(layout, policy, shield=False)``."""
    return make_orr(layout, policy, shield=False)


def make_no_orr(layout: Layout, policy: str | Path | None = None) -> Diagram:
    """RL navigation without ORR: ``make_learned(layout, policy, "no_orr")``."""
    return make_learned(layout, policy, "no_orr")


def make_ppo(layout: Layout, policy: str | Path | None = None) -> Diagram:
    """Traditional PPO (an MLP over scan and goal): ``make_learned(layout, policy, "ppo")``."""
    return make_learned(layout, policy, "ppo")


__all__ = ["make_learned", "make_no_orr", "make_orr", "make_orr_raw", "make_ppo"]
