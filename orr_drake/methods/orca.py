"""The ``orca`` reference method: the global path → ``OrcaController`` → PID.

The robot is driven as an ORCA agent (pyrvo) among its tracked objects, along the OMPL
global path that brings it around furniture (see ``controllers.orca``).
"""

from __future__ import annotations

from pydrake.systems.framework import Diagram, DiagramBuilder

from orr_drake.controllers.global_planner import GlobalPlanner
from orr_drake.controllers.orca import OrcaController
from orr_drake.controllers.pid import PidTracker
from orr_drake.plants.layout import Layout


def make_orca(layout: Layout) -> Diagram:
    """The ``orca`` method: global path → OrcaController → PID.

    Exported inputs: ``pose_estimate``, ``velocity_estimate``, ``tracks``; outputs ``command`` and
    ``velocity_reference`` (ORCA's, the PID's reference).
    """
    cfg = layout.scenario
    b = DiagramBuilder()
    glob = b.AddNamedSystem("global_planner", GlobalPlanner(layout, layout.seed))
    orca = b.AddNamedSystem("orca", OrcaController(layout))
    pid = b.AddNamedSystem("pid", PidTracker(cfg.robot, layout.friction, cfg.control_period_s))
    b.Connect(glob.GetOutputPort("waypoints"), orca.GetInputPort("global_path"))
    b.Connect(orca.GetOutputPort("velocity_reference"), pid.GetInputPort("velocity_reference"))
    b.ExportInput(orca.GetInputPort("pose_estimate"), "pose_estimate")
    b.ExportInput(orca.GetInputPort("velocity_estimate"), "velocity_estimate")
    b.ConnectInput("velocity_estimate", pid.GetInputPort("velocity_estimate"))
    b.ExportInput(orca.GetInputPort("tracks"), "tracks")
    b.ExportOutput(pid.GetOutputPort("command"), "command")
    b.ExportOutput(orca.GetOutputPort("velocity_reference"), "velocity_reference")
    diagram = b.Build()
    diagram.set_name("orca")
    return diagram


__all__ = ["make_orca"]
