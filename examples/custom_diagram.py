"""Build a navigation diagram by hand from the individual systems.

Instead of ``build_navigation_diagram``, this wires the world, the robot, a LiDAR and the
monitor itself, and drives the robot with a small reactive controller of its own that
turns away from the nearest LiDAR return. Any System with named ports fits in.

    python examples/custom_diagram.py
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem

from orr_drake import generate_layout, load_scenario
from orr_drake.plants import DifferentialDriveRobot, ObstacleWorld
from orr_drake.systems import EpisodeMonitor, Lidar
from orr_drake.systems.lidar import beam_angles


class Wander(LeafSystem):
    """Drive forward; steer away from the closest obstacle in the front half of the scan."""

    def __init__(self, angles: np.ndarray) -> None:
        super().__init__()
        self._angles = angles
        self._scan = self.DeclareVectorInputPort("scan", len(angles))
        self.DeclareVectorOutputPort("command", 2, self._calc)

    def _calc(self, context, output: BasicVector) -> None:
        scan = self._scan.Eval(context)
        front = np.abs(self._angles) < np.pi / 2
        k = np.argmin(np.where(front, scan, np.inf))
        turn = -np.sign(self._angles[k]) if scan[k] < 1.5 else 0.0
        output.SetFromVector([0.5 * min(1.0, scan[k] / 1.5), 1.2 * turn])


cfg = load_scenario("office")
layout = generate_layout(cfg, seed=2)
dt = cfg.control_period_s
builder = DiagramBuilder()
world = builder.AddNamedSystem("world", ObstacleWorld(layout, dt))
robot = builder.AddNamedSystem(
    "robot", DifferentialDriveRobot(cfg.robot, layout.friction, layout.start, dt))
lidar = builder.AddNamedSystem(
    "lidar", Lidar(cfg.sensors.lidar, layout.size, layout.boxes, layout.circles, dt))
monitor = builder.AddNamedSystem("monitor", EpisodeMonitor(
    layout.size, layout.boxes, layout.circles, layout.goal, cfg.robot.radius, cfg.task.goal_tolerance,
    20.0, world.num_agents + world.num_vehicles, layout.start, dt))
wander = builder.AddNamedSystem("wander", Wander(beam_angles(cfg.sensors.lidar)))
builder.Connect(robot.GetOutputPort("pose"), world.GetInputPort("robot_pose"))
builder.Connect(robot.GetOutputPort("velocity"), world.GetInputPort("robot_velocity"))
for system in (lidar, monitor):
    builder.Connect(robot.GetOutputPort("pose"), system.GetInputPort("pose"))
    builder.Connect(world.GetOutputPort("objects"), system.GetInputPort("objects"))
builder.Connect(lidar.GetOutputPort("scan"), wander.GetInputPort("scan"))
builder.Connect(wander.GetOutputPort("command"), robot.GetInputPort("command"))
diagram = builder.Build()

simulator = Simulator(diagram)
simulator.AdvanceTo(20.0)
status = monitor.GetOutputPort("status").Eval(monitor.GetMyContextFromRoot(simulator.get_context()))
print(f"status {['running', 'success', 'collision', 'timeout'][int(status[0])]}, "
      f"path {status[2]:.2f} m, closest approach {status[3]:.2f} m")
