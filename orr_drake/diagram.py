"""Factories that wire the navigation diagram: world, robot, sensors, perception, method, monitor.

A *method* is any Drake System whose input ports take names from ``METHOD_INPUTS`` and
that has an output port ``command`` (``[v, w]``). ``build_navigation_diagram`` connects
each input it declares. This module knows no concrete method: it asks the registry
(``orr_drake.methods.registry``) for the factory by name; new methods are added with
``register_method``.
"""

from __future__ import annotations

from dataclasses import dataclass

from pydrake.geometry import Meshcat
from pydrake.systems.framework import Diagram, DiagramBuilder, System
from pydrake.systems.primitives import LogVectorOutput, VectorLogSink

from orr_drake.config import ScenarioConfig, load_scenario
from orr_drake.errors import OrrError
from orr_drake.methods.registry import method_factory
from orr_drake.plants.layout import Layout, generate_layout
from orr_drake.plants.robot import DifferentialDriveRobot
from orr_drake.plants.world import ObstacleWorld
from orr_drake.reasoning import params_for_scenario
from orr_drake.systems.detector import ObjectDetector
from orr_drake.systems.estimator import RobotStateEstimator
from orr_drake.systems.fusion import SensorFusion
from orr_drake.systems.imu import Imu
from orr_drake.systems.lidar import Lidar
from orr_drake.systems.monitor import EpisodeMonitor
from orr_drake.systems.relation_graph import RelationGraph
from orr_drake.systems.tracker import KalmanTracker

#: Input port names a method may declare, and what feeds each of them.
METHOD_INPUTS = {
    "pose_estimate": "the EKF's pose estimate [x, y, theta]",
    "velocity_estimate": "the EKF's velocity estimate [v, w]",
    "pose_covariance": "the EKF's 3x3 pose covariance, row-major",
    "scan": "LiDAR ranges",
    "detections": "detector output (Detections, robot frame)",
    "observations": "fused detections (Observations, robot frame)",
    "tracks": "Kalman tracks (Tracks, world frame)",
    "graph": "the relation graph (RelationGraphState)",
    "yaw_rate": "IMU yaw rate [w]",
    "odometry": "wheel odometry [v, w]",
}

@dataclass
class NavigationDiagram:
    """A built navigation diagram and the episode layout it simulates."""

    diagram: Diagram
    layout: Layout
    method: str
    pose_logger: VectorLogSink

    def system(self, name: str) -> System:
        """The subsystem called ``name`` (world, robot, lidar, detector, imu, monitor,
        estimator, fusion, tracker, relation_graph, method, visualizer)."""
        return self.diagram.GetSubsystemByName(name)


def add_world_and_sensors(builder: DiagramBuilder, layout: Layout) -> dict[str, System]:
    """Add the world, robot, sensors and monitor for ``layout`` to ``builder``.

    Returns the added systems by name. The robot's ``command`` input is left open.
    """
    cfg = layout.scenario
    dt = cfg.control_period_s
    seed = layout.seed
    room = layout.size
    world = builder.AddNamedSystem("world", ObstacleWorld(layout, dt))
    robot = builder.AddNamedSystem(
        "robot", DifferentialDriveRobot(cfg.robot, layout.friction, layout.start, dt, seed, cfg.faults)
    )
    lidar = builder.AddNamedSystem(
        "lidar", Lidar(cfg.sensors.lidar, room, layout.boxes, layout.circles, dt, seed, cfg.faults)
    )
    detector = builder.AddNamedSystem(
        "detector",
        ObjectDetector(cfg.sensors.detector, room, layout.boxes, layout.circles,
                       layout.illumination, dt, seed, cfg.faults),
    )
    imu = builder.AddNamedSystem("imu", Imu(cfg.sensors.imu, dt, seed, cfg.faults))
    monitor = builder.AddNamedSystem(
        "monitor",
        EpisodeMonitor(room, layout.boxes, layout.circles, layout.goal, cfg.robot.radius,
                       cfg.task.goal_tolerance, cfg.task.time_limit_s,
                       world.num_agents + world.num_vehicles, layout.start, dt),
    )
    c = builder.Connect
    c(robot.GetOutputPort("pose"), world.GetInputPort("robot_pose"))
    c(robot.GetOutputPort("velocity"), world.GetInputPort("robot_velocity"))
    for sensor in (lidar, detector):
        c(robot.GetOutputPort("pose"), sensor.GetInputPort("pose"))
        c(world.GetOutputPort("objects"), sensor.GetInputPort("objects"))
    c(robot.GetOutputPort("velocity"), imu.GetInputPort("velocity"))
    c(robot.GetOutputPort("pose"), monitor.GetInputPort("pose"))
    c(world.GetOutputPort("objects"), monitor.GetInputPort("objects"))
    return {"world": world, "robot": robot, "lidar": lidar, "detector": detector,
            "imu": imu, "monitor": monitor}


def add_perception(
    builder: DiagramBuilder, layout: Layout, systems: dict[str, System]
) -> dict[str, System]:
    """Add fusion, the robot's EKF, the object tracker and the relation graph.

    Reads the sensors added by ``add_world_and_sensors`` (``systems``) and returns the new
    systems by name. Every stage is direct feedthrough (its output at tick k uses the
    inputs of tick k), so sensor readings reach the method in the same tick.
    """
    cfg = layout.scenario
    dt = cfg.control_period_s
    estimator = builder.AddNamedSystem("estimator", RobotStateEstimator(layout, dt))
    fusion = builder.AddNamedSystem("fusion", SensorFusion(cfg.sensors.lidar, cfg.sensors.detector))
    tracker = builder.AddNamedSystem("tracker", KalmanTracker(dt))
    graph = builder.AddNamedSystem(
        "relation_graph", RelationGraph(layout.goal, dt, params_for_scenario(cfg))
    )
    c = builder.Connect
    c(systems["robot"].GetOutputPort("odometry"), estimator.GetInputPort("odometry"))
    c(systems["imu"].GetOutputPort("yaw_rate"), estimator.GetInputPort("yaw_rate"))
    c(systems["lidar"].GetOutputPort("scan"), estimator.GetInputPort("scan"))
    c(systems["detector"].GetOutputPort("detections"), fusion.GetInputPort("detections"))
    c(systems["lidar"].GetOutputPort("scan"), fusion.GetInputPort("scan"))
    c(fusion.GetOutputPort("observations"), tracker.GetInputPort("observations"))
    c(estimator.GetOutputPort("pose_estimate"), tracker.GetInputPort("pose_estimate"))
    c(tracker.GetOutputPort("tracks"), graph.GetInputPort("tracks"))
    c(estimator.GetOutputPort("pose_estimate"), graph.GetInputPort("pose_estimate"))
    c(estimator.GetOutputPort("velocity_estimate"), graph.GetInputPort("velocity_estimate"))
    return {"estimator": estimator, "fusion": fusion, "tracker": tracker, "relation_graph": graph}


def build_navigation_diagram(
    scenario: ScenarioConfig | str,
    method: str = "goal_seeker",
    seed: int = 0,
    meshcat: Meshcat | None = None,
    layout: Layout | None = None,
    method_kwargs: dict | None = None,
) -> NavigationDiagram:
    """Build the closed-loop navigation diagram for one episode.

    Args:
        scenario: a ScenarioConfig, or a built-in name / YAML path for ``load_scenario``.
        method: a registered method name (see ``method_names()``).
        seed: episode seed; fixes the layout and every noise draw.
        meshcat: when given, a visualizer draws the scene in it.
        layout: use this layout instead of generating one from ``seed``.
        method_kwargs: passed to the method's factory (e.g. ``{"policy": path}`` for ``orr``).

    Raises:
        OrrError: unknown method, or a method declaring an unknown input port.
    """
    cfg = load_scenario(scenario) if isinstance(scenario, str) else scenario
    factory = method_factory(method)  # an unknown name fails here, before any work
    layout = layout if layout is not None else generate_layout(cfg, seed)
    builder = DiagramBuilder()
    systems = add_world_and_sensors(builder, layout)
    robot = systems["robot"]
    perception = add_perception(builder, layout, systems)
    estimator = perception["estimator"]
    sources = {
        "pose_estimate": estimator.GetOutputPort("pose_estimate"),
        "velocity_estimate": estimator.GetOutputPort("velocity_estimate"),
        "pose_covariance": estimator.GetOutputPort("pose_covariance"),
        "observations": perception["fusion"].GetOutputPort("observations"),
        "tracks": perception["tracker"].GetOutputPort("tracks"),
        "graph": perception["relation_graph"].GetOutputPort("graph"),
        "scan": systems["lidar"].GetOutputPort("scan"),
        "detections": systems["detector"].GetOutputPort("detections"),
        "yaw_rate": systems["imu"].GetOutputPort("yaw_rate"),
        "odometry": robot.GetOutputPort("odometry"),
    }
    controller = builder.AddNamedSystem("method", factory(layout, **(method_kwargs or {})))
    for i in range(controller.num_input_ports()):
        port = controller.get_input_port(i)
        if port.get_name() not in sources:
            raise OrrError(
                f"method '{method}': input port '{port.get_name()}' is not one of: "
                + ", ".join(sources)
            )
        builder.Connect(sources[port.get_name()], port)
    builder.Connect(controller.GetOutputPort("command"), robot.GetInputPort("command"))
    if meshcat is not None:
        from orr_drake.systems.visualizer import NavigationVisualizer

        vis = builder.AddNamedSystem("visualizer", NavigationVisualizer(meshcat, layout))
        builder.Connect(robot.GetOutputPort("pose"), vis.GetInputPort("pose"))
        builder.Connect(systems["world"].GetOutputPort("objects"), vis.GetInputPort("objects"))
        builder.Connect(systems["lidar"].GetOutputPort("scan"), vis.GetInputPort("scan"))
        builder.Connect(perception["relation_graph"].GetOutputPort("graph"), vis.GetInputPort("graph"))
    logger = LogVectorOutput(robot.GetOutputPort("pose"), builder, layout.scenario.control_period_s)
    logger.set_name("pose_logger")
    builder.ExportOutput(systems["monitor"].GetOutputPort("status"), "status")
    builder.ExportOutput(robot.GetOutputPort("pose"), "pose")
    builder.ExportOutput(estimator.GetOutputPort("pose_estimate"), "pose_estimate")
    builder.ExportOutput(perception["relation_graph"].GetOutputPort("graph"), "graph")
    diagram = builder.Build()
    diagram.set_name(f"navigation[{cfg.name}, {method}, seed {seed}]")
    return NavigationDiagram(diagram, layout, method, logger)
