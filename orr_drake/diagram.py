"""Factories that wire the navigation diagram: world, robot, sensors, perception, method, monitor.

A *method* is any Drake System whose input ports take names from ``METHOD_INPUTS`` and
that has an output port ``command`` (``[v, w]``). ``build_navigation_diagram`` connects
each input it declares. This module knows no concrete method: it asks the registry
(``orr_drake.methods.registry``) for the factory by name; new methods are added with
``register_method``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from pydrake.geometry import Meshcat
from pydrake.systems.framework import Diagram, DiagramBuilder, System
from pydrake.systems.primitives import LogVectorOutput, Multiplexer, VectorLogSink

from orr_drake.config import ScenarioConfig, load_scenario
from orr_drake.controllers.separation import SeparationGuard
from orr_drake.errors import OrrError
from orr_drake.methods.registry import method_factory
from orr_drake.plants.fleet import FleetTasks, fleet_scenario, fleet_tasks, robot_layout
from orr_drake.plants.layout import Layout, generate_layout
from orr_drake.plants.robot import DifferentialDriveRobot
from orr_drake.plants.world import ObstacleWorld
from orr_drake.reasoning import params_for_scenario
from orr_drake.seeding import MAX_SEED, STREAM_FLEET, episode_rng
from orr_drake.systems.detector import ObjectDetector
from orr_drake.systems.estimator import RobotStateEstimator
from orr_drake.systems.fleet import STATUS_SIZE, FleetMonitor, FleetView, HaltWhenDone
from orr_drake.systems.fusion import SensorFusion
from orr_drake.systems.imu import Imu
from orr_drake.systems.lidar import Lidar
from orr_drake.systems.monitor import EpisodeMonitor
from orr_drake.systems.motion_meter import MotionMeter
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
        estimator, fusion, tracker, relation_graph, method, motion_meter, visualizer)."""
        return self.diagram.GetSubsystemByName(name)


def add_robot_and_sensors(builder: DiagramBuilder, layout: Layout, num_dynamic: int) -> dict[str, System]:
    """Add the robot, its LiDAR, detector, IMU and episode monitor for ``layout`` (its start,
    goal and seed) to ``builder``; ``num_dynamic`` moving obstacles reach the monitor.

    Returns the added systems by name. The robot's ``command`` input and the ``objects``
    inputs of the sensors and the monitor are left open.
    """
    cfg = layout.scenario
    dt = cfg.control_period_s
    seed = layout.seed
    room = layout.size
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
                       cfg.task.goal_tolerance, cfg.task.time_limit_s, num_dynamic, layout.start, dt),
    )
    c = builder.Connect
    for sensor in (lidar, detector):
        c(robot.GetOutputPort("pose"), sensor.GetInputPort("pose"))
    c(robot.GetOutputPort("velocity"), imu.GetInputPort("velocity"))
    c(robot.GetOutputPort("pose"), monitor.GetInputPort("pose"))
    return {"robot": robot, "lidar": lidar, "detector": detector, "imu": imu, "monitor": monitor}


#: The systems of a robot's stack that read the world's objects.
OBJECT_READERS = ("lidar", "detector", "monitor")


def add_world_and_sensors(builder: DiagramBuilder, layout: Layout) -> dict[str, System]:
    """Add the world, robot, sensors and monitor for ``layout`` to ``builder``.

    Returns the added systems by name. The robot's ``command`` input is left open.
    """
    world = builder.AddNamedSystem("world", ObstacleWorld(layout, layout.scenario.control_period_s))
    num_dynamic = world.num_agents + world.num_vehicles
    systems = {"world": world, **add_robot_and_sensors(builder, layout, num_dynamic)}
    robot = systems["robot"]
    c = builder.Connect
    c(robot.GetOutputPort("pose"), world.GetInputPort("robot_pose"))
    c(robot.GetOutputPort("velocity"), world.GetInputPort("robot_velocity"))
    for name in OBJECT_READERS:
        c(world.GetOutputPort("objects"), systems[name].GetInputPort("objects"))
    return systems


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


def method_sources(systems: dict[str, System], perception: dict[str, System]) -> dict:
    """The output port behind each of ``METHOD_INPUTS`` in one robot's stack."""
    estimator = perception["estimator"]
    return {
        "pose_estimate": estimator.GetOutputPort("pose_estimate"),
        "velocity_estimate": estimator.GetOutputPort("velocity_estimate"),
        "pose_covariance": estimator.GetOutputPort("pose_covariance"),
        "observations": perception["fusion"].GetOutputPort("observations"),
        "tracks": perception["tracker"].GetOutputPort("tracks"),
        "graph": perception["relation_graph"].GetOutputPort("graph"),
        "scan": systems["lidar"].GetOutputPort("scan"),
        "detections": systems["detector"].GetOutputPort("detections"),
        "yaw_rate": systems["imu"].GetOutputPort("yaw_rate"),
        "odometry": systems["robot"].GetOutputPort("odometry"),
    }


def add_method(builder: DiagramBuilder, layout: Layout, method: str, sources: dict,
               method_kwargs: dict | None = None) -> System:
    """Add the registered ``method`` (as system "method") and connect every input it declares
    from ``sources`` (``method_sources``); its ``command`` output is left open.

    Raises:
        OrrError: unknown method, or a method declaring an unknown input port.
    """
    factory = method_factory(method)
    controller = builder.AddNamedSystem("method", factory(layout, **(method_kwargs or {})))
    for i in range(controller.num_input_ports()):
        port = controller.get_input_port(i)
        if port.get_name() not in sources:
            raise OrrError(
                f"method '{method}': input port '{port.get_name()}' is not one of: "
                + ", ".join(sources)
            )
        builder.Connect(sources[port.get_name()], port)
    return controller


def release_diagram(diagram: Diagram) -> None:
    """Free what the Python-implemented systems of ``diagram`` hold (numpy buffers, D* Lite's
    planner pools and grids, layouts, pyrvo worlds), recursively through its subdiagrams.

    pydrake keeps a Python ``LeafSystem`` alive after its diagram is dropped: the bound
    methods it declares as port and event callbacks form a reference cycle through C++ that
    Python's garbage collector cannot see (drake#22515, still so in 1.51), so a loop that
    builds a diagram per episode keeps every earlier episode's systems: outdoors ~30 MB an
    episode (D* Lite's 300 × 400 grids and planners; ``benchmarks/episode_memory.py``), so
    training env processes reached ~6 GB after 150k steps. Emptying the systems' instance
    dictionaries drops all of it; only the empty Python shells stay. Call it only on a
    diagram that nothing will run or read again (its systems no longer work)."""
    stack: list[System] = [diagram]
    while stack:
        system = stack.pop()
        children = getattr(system, "GetSystems", None)  # a subdiagram may come back typed System
        if children is not None:
            stack.extend(children())
        state = getattr(system, "__dict__", None)
        if state:
            state.clear()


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
    method_factory(method)  # an unknown name fails here, before any work
    layout = layout if layout is not None else generate_layout(cfg, seed)
    builder = DiagramBuilder()
    systems = add_world_and_sensors(builder, layout)
    robot = systems["robot"]
    perception = add_perception(builder, layout, systems)
    estimator = perception["estimator"]
    controller = add_method(builder, layout, method, method_sources(systems, perception), method_kwargs)
    builder.Connect(controller.GetOutputPort("command"), robot.GetInputPort("command"))
    if controller.HasOutputPort("velocity_reference"):  # the PID's reference: Fig 6's tracking
        meter = builder.AddNamedSystem("motion_meter", MotionMeter(cfg.control_period_s))
        builder.Connect(controller.GetOutputPort("velocity_reference"),
                        meter.GetInputPort("velocity_reference"))
        builder.Connect(robot.GetOutputPort("state"), meter.GetInputPort("robot_state"))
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


# --------------------------------------------------------------------------------------
# A fleet: several robots, each with its whole stack, in one diagram
# --------------------------------------------------------------------------------------


@dataclass
class FleetDiagram:
    """A built fleet diagram: N robot stacks (sub-diagrams ``robot_<i>``) around one world.

    ``layout`` is the scene (robot 0's start and goal); ``robot_layouts[i]`` is robot i's
    copy with its own start, goal and seed (``plants.fleet.robot_layout``).
    """

    diagram: Diagram
    layout: Layout
    tasks: FleetTasks
    robot_layouts: list[Layout]
    methods: list[str]
    stacks: list[Diagram]
    pose_loggers: list[VectorLogSink]

    def __len__(self) -> int:
        return len(self.stacks)

    def system(self, index: int, name: str) -> System:
        """Robot ``index``'s subsystem ``name`` (robot, lidar, detector, imu, monitor,
        estimator, fusion, tracker, relation_graph, method, separation_guard, halt)."""
        return self.stacks[index].GetSubsystemByName(name)


def robot_seed(seed: int, index: int) -> int:
    """Robot ``index``'s seed for its own noise draws (sensors, odometry, method): the
    episode seed for robot 0, a draw from it for the others, so no two robots' sensors
    share noise."""
    if index == 0:
        return int(seed)
    return int(episode_rng(seed, STREAM_FLEET, index).integers(0, MAX_SEED))


def build_robot_stack(layout: Layout, method: str, num_dynamic: int, method_kwargs: dict | None = None,
                      name: str = "robot_0") -> Diagram:
    """One fleet robot's whole stack as a diagram: robot, sensors, monitor, perception,
    method, the separation guard (``controllers.separation``) and ``HaltWhenDone``.

    Input ports:
        objects: what the robot's sensors and monitor see (``systems.fleet.FleetView``).
    Output ports:
        pose, velocity (ground truth, for the world and the fleet view), status, comfort
        (its monitor), pose_estimate, graph, scan, command (what reaches the wheels),
        separation_cuts.
    """
    cfg = layout.scenario
    f = cfg.fleet
    builder = DiagramBuilder()
    systems = add_robot_and_sensors(builder, layout, num_dynamic)
    perception = add_perception(builder, layout, systems)
    controller = add_method(builder, layout, method, method_sources(systems, perception), method_kwargs)
    guard = builder.AddNamedSystem("separation_guard", SeparationGuard(
        layout, f.min_separation, f.guard_margin, f.guard_horizon_s, cfg.control_period_s))
    halt = builder.AddNamedSystem("halt", HaltWhenDone())
    c = builder.Connect
    c(controller.GetOutputPort("command"), guard.GetInputPort("command"))
    c(perception["estimator"].GetOutputPort("pose_estimate"), guard.GetInputPort("pose_estimate"))
    c(perception["tracker"].GetOutputPort("tracks"), guard.GetInputPort("tracks"))
    c(systems["lidar"].GetOutputPort("scan"), guard.GetInputPort("scan"))
    c(systems["monitor"].GetOutputPort("status"), guard.GetInputPort("status"))
    c(guard.GetOutputPort("command"), halt.GetInputPort("command"))
    c(systems["monitor"].GetOutputPort("status"), halt.GetInputPort("status"))
    c(halt.GetOutputPort("command"), systems["robot"].GetInputPort("command"))
    first, *rest = OBJECT_READERS
    builder.ExportInput(systems[first].GetInputPort("objects"), "objects")
    for reader in rest:
        builder.ConnectInput("objects", systems[reader].GetInputPort("objects"))
    logger = LogVectorOutput(systems["robot"].GetOutputPort("pose"), builder, cfg.control_period_s)
    logger.set_name("pose_logger")
    named = {**systems, **perception, "halt": halt}
    for port_name, system in (("pose", "robot"), ("velocity", "robot"), ("status", "monitor"),
                              ("comfort", "monitor"), ("pose_estimate", "estimator"),
                              ("graph", "relation_graph"), ("scan", "lidar"), ("command", "halt")):
        builder.ExportOutput(named[system].GetOutputPort(port_name), port_name)
    builder.ExportOutput(guard.GetOutputPort("cuts"), "separation_cuts")
    stack = builder.Build()
    stack.set_name(name)
    return stack


def build_fleet_diagram(
    scenario: ScenarioConfig | str,
    methods: str | list[str] = "classical",
    seed: int = 0,
    meshcat: Meshcat | None = None,
    method_kwargs: dict | list[dict | None] | None = None,
) -> FleetDiagram:
    """Build the multi-robot diagram: ``fleet.size`` robots, each with its whole stack
    (``build_robot_stack``), in one world, on the same tick.

    Each robot's sensors and monitor see the world plus the other robots (``FleetView``:
    class ``robot``, tracked like any moving obstacle), each keeps ``fleet.min_separation``
    from the robots it tracks (``SeparationGuard``) and stands still once its own episode
    is over. A ``FleetMonitor`` measures the fleet from ground truth.

    Args:
        scenario: a ScenarioConfig, or a built-in name / YAML path (its ``fleet.size`` is N;
            with ``fleet.replace_orca_robots`` the scene's ORCA robots make room).
        methods: one registered method for every robot, or a list of N (mixed allowed).
        seed: episode seed: the scene, the starts and goals (``plants.fleet.fleet_tasks``)
            and, through ``robot_seed``, every robot's noise.
        meshcat: when given, every robot is drawn in its own colour (``FLEET_COLORS``).
        method_kwargs: one dict for every robot, or a list of N.

    Raises:
        OrrError: an unknown method, a list of the wrong length; LayoutError: no layout.
    """
    cfg = load_scenario(scenario) if isinstance(scenario, str) else scenario
    n = cfg.fleet.size
    names = [methods] * n if isinstance(methods, str) else list(methods)
    kwargs = method_kwargs if isinstance(method_kwargs, list) else [method_kwargs] * n
    if len(names) != n or len(kwargs) != n:
        raise OrrError(f"build_fleet_diagram: fleet.size is {n}; expected one method (and method_kwargs) "
                       f"or a list of {n}, got {len(names)} methods and {len(kwargs)} method_kwargs")
    for name in names:
        method_factory(name)  # an unknown name fails here, before any work
    cfg = fleet_scenario(cfg)
    layout = generate_layout(cfg, seed)
    tasks = fleet_tasks(layout)
    layout = robot_layout(layout, tasks, 0)
    layouts = [dataclasses.replace(robot_layout(layout, tasks, i), seed=robot_seed(seed, i))
               for i in range(n)]
    dt = cfg.control_period_s
    builder = DiagramBuilder()
    world = builder.AddNamedSystem("world", ObstacleWorld(layout, dt, robot_starts=tasks.starts))
    num_dynamic = world.num_agents + world.num_vehicles + n - 1
    id_base = world.num_object_ids  # the other robots' ids come after every id of the world
    poses = builder.AddNamedSystem("poses", Multiplexer([3] * n))
    velocities = builder.AddNamedSystem("velocities", Multiplexer([2] * n))
    statuses = builder.AddNamedSystem("statuses", Multiplexer([STATUS_SIZE] * n))
    c = builder.Connect
    c(poses.get_output_port(0), world.GetInputPort("robot_pose"))
    c(velocities.get_output_port(0), world.GetInputPort("robot_velocity"))
    stacks, loggers = [], []
    for i in range(n):
        stack = builder.AddSystem(
            build_robot_stack(layouts[i], names[i], num_dynamic, kwargs[i], f"robot_{i}"))
        view = builder.AddNamedSystem(f"view_{i}", FleetView(i, n, cfg.robot.radius, tasks.goals[i], id_base))
        c(world.GetOutputPort("objects"), view.GetInputPort("objects"))
        c(poses.get_output_port(0), view.GetInputPort("poses"))
        c(velocities.get_output_port(0), view.GetInputPort("velocities"))
        c(view.GetOutputPort("objects"), stack.GetInputPort("objects"))
        c(stack.GetOutputPort("pose"), poses.get_input_port(i))
        c(stack.GetOutputPort("velocity"), velocities.get_input_port(i))
        c(stack.GetOutputPort("status"), statuses.get_input_port(i))
        stacks.append(stack)
        loggers.append(stack.GetSubsystemByName("pose_logger"))
    fleet_monitor = builder.AddNamedSystem("fleet_monitor", FleetMonitor(
        tasks.goals, cfg.robot.radius, cfg.fleet.min_separation, cfg.fleet.deadlock_window_s, dt))
    c(poses.get_output_port(0), fleet_monitor.GetInputPort("poses"))
    c(statuses.get_output_port(0), fleet_monitor.GetInputPort("statuses"))
    builder.ExportOutput(fleet_monitor.GetOutputPort("fleet_status"), "fleet_status")
    if meshcat is not None:
        from orr_drake.systems.visualizer import FLEET_COLORS, FLEET_ROOT, NavigationVisualizer

        for i in range(n):
            first = i == 0
            vis = builder.AddNamedSystem(f"visualizer_{i}", NavigationVisualizer(
                meshcat, layouts[i], **({} if first else {
                    "root": f"{FLEET_ROOT}/robot_{i}", "scene": False,
                    "color": FLEET_COLORS[i % len(FLEET_COLORS)], "num_rays": 24})))
            c(stacks[i].GetOutputPort("pose"), vis.GetInputPort("pose"))
            c(stacks[i].GetOutputPort("scan"), vis.GetInputPort("scan"))
            if first:
                c(world.GetOutputPort("objects"), vis.GetInputPort("objects"))
                c(stacks[i].GetOutputPort("graph"), vis.GetInputPort("graph"))
    diagram = builder.Build()
    diagram.set_name(f"fleet[{cfg.name}, {n} robots, seed {seed}]")
    return FleetDiagram(diagram, layout, tasks, layouts, names, stacks, loggers)
