"""Gymnasium environment over the Drake navigation diagram (``OrrNav-v0``).

Why our own wrapper around a ``Simulator`` rather than ``pydrake.gym.DrakeGymEnv``:

- every episode has a different *diagram* (the layout fixes the number of obstacles,
  agents and port sizes), whereas DrakeGymEnv holds one simulator and only resets its
  context; rebuilding it per reset means fighting its constructor;
- its traps (DESIGN §4): ``info_handler`` dropped by the constructor, ``Initialize()``
  running before the reset handler, and SB3's ``seed=None`` on later resets; here the
  diagram is built with its initial state in place, then initialised, and episode seeds
  come from the env's own sequence;
- the monitor's ``status`` output lags the robot by one tick (its update checks the
  previous tick's pose), so the env evaluates the monitor's *pending* update to terminate
  in the step that caused the outcome; that needs the subsystem contexts at hand.

Timing: ``step`` fixes the ``actions`` input and advances exactly one control period; the
periodic updates at ``t_k`` read the action, and the observation is read at ``t_{k+1}``
from the state they produced. Observation and action share a tick: every perception stage
and the PID are direct feedthrough, so a scan at ``t_k`` reaches the wheels at ``t_k``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, Context, Diagram, DiagramBuilder, LeafSystem

from orr_drake.config import RobotConfig, ScenarioConfig, load_scenario
from orr_drake.controllers.global_planner import plan_global_path
from orr_drake.diagram import add_perception, add_world_and_sensors
from orr_drake.learning.rewards import REWARD_KINDS, Reward, RewardParams, default_l_max
from orr_drake.objects import DYNAMIC, STATIC, TARGET, RelationGraphState, Tracks, finite
from orr_drake.plants.layout import Layout, generate_layout
from orr_drake.systems.monitor import COLLISION, RUNNING, STATUS_NAMES, SUCCESS, TIMEOUT

try:  # the PID belongs to another work package; fall back to a pass-through until it lands
    from orr_drake.controllers.pid import PidTracker
except ImportError:  # pragma: no cover - only while controllers/pid.py is missing
    PidTracker = None  # TODO: drop once orr_drake.controllers.pid is always present

#: Observation scales (DESIGN / policy contract): distances / 10 m, node velocities / 2 m/s.
DIST_SCALE = 10.0
VEL_SCALE = 2.0
NODE_FEATURES = 9
ROBOT_FEATURES = 8
#: Episode seeds after the first: base_seed + SEED_STRIDE * episode_index.
SEED_STRIDE = 1000


class ActionToVelocity(LeafSystem):
    """Maps a normalised action ``a ∈ [-1, 1]²`` to a velocity reference
    ``[clip(a0 v_max, v_min, v_max), a1 w_max]``. Non-finite entries count as 0.

    Input ports:
        actions: ``[a0, a1]``.
    Output ports:
        velocity_reference: ``[v, w]``.
    """

    def __init__(self, robot: RobotConfig) -> None:
        super().__init__()
        self._v = (float(robot.v_min), float(robot.v_max))
        self._w = float(robot.w_max)
        self._in = self.DeclareVectorInputPort("actions", 2)
        self.DeclareVectorOutputPort("velocity_reference", 2, self._calc)

    def _calc(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(action_to_velocity(self._in.Eval(context), self._v[0], self._v[1], self._w))


def action_to_velocity(action: np.ndarray, v_min: float, v_max: float, w_max: float) -> np.ndarray:
    """``[clip(a0 · v_max, v_min, v_max), clip(a1, -1, 1) · w_max]`` (non-finite → 0)."""
    a = np.clip(np.nan_to_num(np.asarray(action, dtype=float).reshape(2), nan=0.0), -1.0, 1.0)
    return np.array([np.clip(a[0] * v_max, v_min, v_max), a[1] * w_max])


class _PassThrough(LeafSystem):
    """Velocity reference straight to the wheels (used only without the PID module)."""

    def __init__(self) -> None:
        super().__init__()
        self._ref = self.DeclareVectorInputPort("velocity_reference", 2)
        self.DeclareVectorInputPort("velocity_estimate", 2)
        self.DeclareVectorOutputPort("command", 2, lambda c, o: o.SetFromVector(self._ref.Eval(c)))


def lookahead_point(path: np.ndarray, point: np.ndarray, ahead: float) -> np.ndarray:
    """The point ``ahead`` metres along ``path (K, 2)`` beyond the projection of ``point``
    (clamped to the path's end)."""
    path = np.asarray(path, dtype=float).reshape(-1, 2)
    if len(path) == 1:
        return path[0].copy()
    seg = np.diff(path, axis=0)
    lengths = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(lengths)])
    rel = point - path[:-1]
    t = np.clip(np.einsum("ij,ij->i", rel, seg) / np.maximum(lengths**2, 1e-12), 0.0, 1.0)
    k = int(np.argmin(np.linalg.norm(rel - t[:, None] * seg, axis=1)))
    s = min(cum[k] + t[k] * lengths[k] + ahead, cum[-1])
    j = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1))
    u = 0.0 if lengths[j] <= 0 else (s - cum[j]) / lengths[j]
    return path[j] + u * seg[j]


def to_robot_frame(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """World points ``(..., 2)`` in the frame of ``pose = [x, y, θ]`` (x forward, y left)."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    d = np.asarray(points, dtype=float) - pose[:2]
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


def rotate_to_robot(vectors: np.ndarray, theta: float) -> np.ndarray:
    """Free vectors ``(..., 2)`` (velocities) expressed in a frame rotated by ``theta``."""
    c, s = math.cos(theta), math.sin(theta)
    v = np.asarray(vectors, dtype=float)
    return np.stack([c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1]], axis=-1)


def graph_observation(
    graph: RelationGraphState,
    tracks: Tracks,
    pose: np.ndarray,
    max_nodes: int,
    robot_size: float,
    goal_size: float,
    relation_features: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``nodes (max_nodes, 9)``, ``adjacency (max_nodes, max_nodes)``, ``mask (max_nodes,)``.

    Node rows ``[x, y, vx, vy, size, is_robot, is_goal, is_static, is_dynamic]`` in the
    robot frame of ``pose`` (positions / 10 m, velocities / 2 m/s, size = max half extent
    / 10 m): row 0 the robot, row 1 the goal, then the graph's track nodes nearest first,
    cut at ``max_nodes``. ``adjacency`` is the graph's A_ij (eq 2) on the kept nodes. With
    ``relation_features=False`` only the robot and goal rows are kept and the adjacency is 0.
    """
    nodes = np.zeros((max_nodes, NODE_FEATURES), dtype=np.float32)
    adj = np.zeros((max_nodes, max_nodes), dtype=np.float32)
    mask = np.zeros(max_nodes, dtype=np.float32)
    n = len(graph)
    if n < 2 or max_nodes < 2:
        return nodes, adj, mask
    pos = np.asarray(graph.positions, dtype=float)
    others = np.arange(2, n)
    if relation_features and len(others):
        d = np.linalg.norm(pos[others] - pose[:2], axis=1)
        others = others[np.argsort(d, kind="stable")][: max_nodes - 2]
    else:
        others = others[:0]
    keep = np.concatenate([[0, 1], others])
    k = len(keep)
    types = np.asarray(graph.node_types)[keep]
    sizes = np.zeros(k)
    sizes[0], sizes[1] = robot_size, goal_size
    if len(others):
        tid = np.asarray(tracks.ids)
        order = np.argsort(tid, kind="stable")
        ids = np.asarray(graph.node_ids)[others]
        at = np.clip(np.searchsorted(tid, ids, sorter=order), 0, max(len(tid) - 1, 0))
        if len(tid):
            rows = order[at]
            found = tid[rows] == ids
            half = np.max(np.asarray(tracks.sizes, dtype=float).reshape(-1, 2)[rows], axis=1)
            sizes[2:] = np.where(found, half, 0.0)
    nodes[:k, 0:2] = to_robot_frame(pos[keep], pose) / DIST_SCALE
    nodes[:k, 2:4] = rotate_to_robot(np.asarray(graph.velocities, dtype=float)[keep], pose[2]) / VEL_SCALE
    nodes[:k, 4] = sizes / DIST_SCALE
    nodes[0, 5] = 1.0
    nodes[1:k, 6] = types[1:] == TARGET
    nodes[1:k, 7] = types[1:] == STATIC
    nodes[1:k, 8] = types[1:] == DYNAMIC
    mask[:k] = 1.0
    if relation_features:
        a = np.asarray(graph.adjacency, dtype=float)
        adj[:k, :k] = a[np.ix_(keep, keep)]
    nodes, adj = finite(nodes), finite(adj)
    return nodes, adj, mask


@dataclass(frozen=True)
class ObservationParams:
    """Everything ``build_observation`` needs besides the tick's signals."""

    goal: np.ndarray
    time_limit: float
    beam_index: np.ndarray
    range_max: float
    max_nodes: int
    robot_radius: float
    goal_tolerance: float
    relation_features: bool = True
    waypoint_ahead: float = 1.5


def build_observation(
    params: ObservationParams, pose: np.ndarray, velocity: np.ndarray, scan: np.ndarray,
    graph: RelationGraphState, tracks: Tracks, global_path: np.ndarray, time_s: float,
) -> dict[str, np.ndarray]:
    """The policy's observation (the env's Dict space) from one tick's estimates.

    Shared by ``OrrNavEnv`` and the ``ObservationBuilder`` system, so that a policy sees
    the same numbers in training and in the navigation diagram.
    """
    pose = np.asarray(pose, dtype=float)
    if not np.all(np.isfinite(pose)):  # a degraded EKF must not crash the policy
        pose = np.nan_to_num(pose, nan=0.0, posinf=0.0, neginf=0.0)
    goal_r = to_robot_frame(params.goal, pose)
    wp_r = to_robot_frame(lookahead_point(global_path, pose[:2], params.waypoint_ahead), pose)
    robot = np.array([goal_r[0] / DIST_SCALE, goal_r[1] / DIST_SCALE,
                      np.linalg.norm(goal_r) / DIST_SCALE, wp_r[0] / DIST_SCALE, wp_r[1] / DIST_SCALE,
                      velocity[0], velocity[1], time_s / params.time_limit])
    scan_obs = np.asarray(scan, dtype=float)[params.beam_index] / params.range_max
    nodes, adj, mask = graph_observation(
        graph, tracks, pose, params.max_nodes, params.robot_radius, params.goal_tolerance,
        params.relation_features,
    )
    return {
        "robot": finite(robot).astype(np.float32),
        "scan": np.clip(finite(scan_obs, nan=1.0, posinf=np.finfo(float).max, neginf=-np.finfo(float).max),
                        0.0, 1.0).astype(np.float32),
        "nodes": nodes,
        "adjacency": np.clip(adj, 0.0, 1.0),
        "mask": mask,
    }


class OrrNavEnv(gym.Env):
    """Navigation in a scenario of the paper as a gymnasium environment.

    Each ``reset`` builds the episode's diagram: ``add_world_and_sensors`` +
    ``add_perception`` + ``ActionToVelocity`` (input exported as ``actions``) → PidTracker →
    robot, with the ``Reward`` system; the layout and every noise draw come from the episode
    seed. ``reset(seed=s)`` starts the sequence ``s, s + 1000, s + 2000, …`` for the
    following ``reset(seed=None)`` calls (what SB3's ``make_vec_env`` does after the first
    reset); with no seed ever given, the base seed is drawn once from OS entropy (and
    reported in ``info["base_seed"]``, so such an episode can be replayed).

    Action: ``Box(-1, 1, (2,))`` → ``v = clip(a0 v_max, v_min, v_max)``, ``w = a1 w_max``.
    Observation (float32 ``Dict``): ``robot (8,)``, ``scan (scan_beams,)``,
    ``nodes (max_nodes, 9)``, ``adjacency (max_nodes, max_nodes)``, ``mask (max_nodes,)``
    (see ``_observe`` and ``graph_observation``). ``terminated`` on success or collision,
    ``truncated`` on timeout (the scenario's ``task.time_limit_s``).

    Args:
        scenario: built-in name, YAML path or ScenarioConfig.
        reward: ``two_layer`` (eq 7 + λ_r eq 8), ``fusion`` (eq 3) or ``base`` (eq 7).
        lambda_r: λ_r of the two-layer reward.
        relation_features: False for the no-ORR / PPO baselines: only the robot and goal
            node rows, zero adjacency.
        max_nodes, scan_beams: observation sizes.
        seed: base seed (see above).
        scenario_overrides: dotted overrides for ``load_scenario``, e.g.
            ``{"task.time_limit_s": 5}``.
        l_max: eq 7's L_max (default ``time_limit · v_max``).
        progress_weight: weight of the optional dense progress term (not in the paper; 0 = off).
        waypoint_ahead: how far along the global path the observed waypoint lies (m).
        expert: report the ``classical`` planner's governed command as a normalised
            action in ``info["expert_action"]`` (the label for imitation learning,
            ``learning.imitation``). The planner only watches: the robot follows
            ``step``'s action.
        guide: where the observed waypoint comes from: ``"planner"`` (default) the path
            the ``classical`` planner, run on the same estimates, follows — the global path,
            or D* Lite's around tracked objects blocking it; ``"global"`` the plain OMPL
            global path. The learned methods' diagrams use the same planner, so a policy
            sees the same waypoint in training and in ``orr-nav run``.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        scenario: str | Path | ScenarioConfig = "indoor_dynamic",
        reward: str = "two_layer",
        lambda_r: float = 0.4,
        relation_features: bool = True,
        max_nodes: int = 32,
        scan_beams: int = 90,
        seed: int | None = None,
        scenario_overrides: dict[str, Any] | None = None,
        l_max: float | None = None,
        progress_weight: float = 0.0,
        waypoint_ahead: float = 1.5,
        expert: bool = False,
        guide: str = "planner",
    ) -> None:
        super().__init__()
        if guide not in ("planner", "global"):
            raise ValueError(f"OrrNavEnv: guide must be 'planner' or 'global', got {guide!r}")
        self.expert = bool(expert)
        self.guide = guide
        if reward not in REWARD_KINDS:
            raise ValueError(
                f"OrrNavEnv: reward '{reward}' unknown; expected one of: {', '.join(REWARD_KINDS)}"
            )
        if max_nodes < 2:
            raise ValueError(f"OrrNavEnv: max_nodes must be >= 2 (robot and goal), got {max_nodes}")
        if isinstance(scenario, ScenarioConfig):
            if scenario_overrides:
                raise ValueError("OrrNavEnv: scenario_overrides need a scenario name or path, not a config")
            self.cfg = scenario
        else:
            self.cfg = load_scenario(scenario, scenario_overrides)
        beams = self.cfg.sensors.lidar.beams
        if not 1 <= scan_beams <= beams:
            raise ValueError(
                f"OrrNavEnv: scan_beams must be in [1, {beams}] (the LiDAR's beams), got {scan_beams}"
            )
        self.reward_kind = reward
        self.relation_features = bool(relation_features)
        self.max_nodes = int(max_nodes)
        self.scan_beams = int(scan_beams)
        self.waypoint_ahead = float(waypoint_ahead)
        self.dt = self.cfg.control_period_s
        self.time_limit = self.cfg.task.time_limit_s
        robot = self.cfg.robot
        self.l_max = default_l_max(self.time_limit, robot.v_max) if l_max is None else float(l_max)
        self.reward_params = RewardParams(lambda_r=lambda_r, progress_weight=progress_weight)
        self._beam_index = (np.arange(self.scan_beams) * beams) // self.scan_beams
        self._range_max = self.cfg.sensors.lidar.range_max
        self._base_seed = seed
        self._episode_index = -1
        self.action_space = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
        inf = np.inf
        n = self.max_nodes
        self.observation_space = spaces.Dict({
            "robot": spaces.Box(-inf, inf, (ROBOT_FEATURES,), dtype=np.float32),
            "scan": spaces.Box(0.0, 1.0, (self.scan_beams,), dtype=np.float32),
            "nodes": spaces.Box(-inf, inf, (n, NODE_FEATURES), dtype=np.float32),
            "adjacency": spaces.Box(0.0, 1.0, (n, n), dtype=np.float32),
            "mask": spaces.Box(0.0, 1.0, (n,), dtype=np.float32),
        })
        self._sim: Simulator | None = None

    # ----------------------------------------------------------------- episode set-up
    @property
    def layout(self) -> Layout | None:
        """The current episode's layout (None before the first reset)."""
        return getattr(self, "_layout", None)

    @property
    def diagram(self) -> Diagram | None:
        """The current episode's diagram (None before the first reset)."""
        return getattr(self, "_diagram", None)

    @property
    def global_path(self) -> np.ndarray:
        """The current episode's global path ``(K, 2)``."""
        return self._path

    def episode_seed(self, index: int) -> int:
        """Seed of the ``index``-th episode since the last seeded reset."""
        return int(self._base_seed) + SEED_STRIDE * int(index)

    def _build(self, layout: Layout) -> None:
        cfg = self.cfg
        builder = DiagramBuilder()
        systems = add_world_and_sensors(builder, layout)
        perception = add_perception(builder, layout, systems)
        estimator = perception["estimator"]
        amap = builder.AddNamedSystem("action_map", ActionToVelocity(cfg.robot))
        pid = builder.AddNamedSystem(
            "pid", _PassThrough() if PidTracker is None else PidTracker(cfg.robot, layout.friction, self.dt)
        )
        reward = builder.AddNamedSystem(
            "reward",
            Reward(layout.goal, self.l_max, self.reward_kind, self.reward_params, layout.start, self.dt),
        )
        c = builder.Connect
        c(amap.GetOutputPort("velocity_reference"), pid.GetInputPort("velocity_reference"))
        c(estimator.GetOutputPort("velocity_estimate"), pid.GetInputPort("velocity_estimate"))
        c(pid.GetOutputPort("command"), systems["robot"].GetInputPort("command"))
        c(systems["robot"].GetOutputPort("pose"), reward.GetInputPort("pose"))
        c(systems["world"].GetOutputPort("objects"), reward.GetInputPort("objects"))
        c(perception["relation_graph"].GetOutputPort("graph"), reward.GetInputPort("graph"))
        if self.expert or self.guide == "planner":
            from orr_drake.controllers.classical import make_classical

            teacher = builder.AddNamedSystem("planner", make_classical(layout))
            c(estimator.GetOutputPort("pose_estimate"), teacher.GetInputPort("pose_estimate"))
            c(estimator.GetOutputPort("velocity_estimate"), teacher.GetInputPort("velocity_estimate"))
            c(perception["tracker"].GetOutputPort("tracks"), teacher.GetInputPort("tracks"))
            c(systems["lidar"].GetOutputPort("scan"), teacher.GetInputPort("scan"))
            builder.ExportOutput(teacher.GetOutputPort("velocity_reference"), "expert_velocity")
            builder.ExportOutput(teacher.GetOutputPort("path"), "guide_path")
        builder.ExportInput(amap.GetInputPort("actions"), "actions")
        # Fed by the env with the monitor's pending update (see the module docstring).
        builder.ExportInput(reward.GetInputPort("status"), "reward_status")
        out = builder.ExportOutput
        out(estimator.GetOutputPort("pose_estimate"), "pose_estimate")
        out(estimator.GetOutputPort("velocity_estimate"), "velocity_estimate")
        out(systems["lidar"].GetOutputPort("scan"), "scan")
        out(perception["relation_graph"].GetOutputPort("graph"), "graph")
        out(perception["tracker"].GetOutputPort("tracks"), "tracks")
        out(reward.GetOutputPort("reward"), "reward")
        extra = self._add_systems(builder, layout, systems, perception)
        diagram = builder.Build()
        diagram.set_name(f"orr_nav[{cfg.name}, seed {layout.seed}]")
        self._diagram = diagram
        self._monitor = systems["monitor"]
        self._sim = Simulator(diagram)
        ctx = self._sim.get_mutable_context()
        self._ctx = ctx
        self._monitor_ctx = self._monitor.GetMyContextFromRoot(ctx)
        self._monitor_scratch = self._monitor.CreateDefaultContext()
        self._ports = {name: diagram.GetOutputPort(name) for name in
                       ("pose_estimate", "velocity_estimate", "scan", "graph", "tracks", "reward")}
        if self.expert or self.guide == "planner":
            self._ports["expert_velocity"] = diagram.GetOutputPort("expert_velocity")
            self._ports["guide_path"] = diagram.GetOutputPort("guide_path")
        for name in extra:
            self._ports[name] = diagram.GetOutputPort(name)
        self._actions = diagram.GetInputPort("actions")
        self._reward_status = diagram.GetInputPort("reward_status")
        self._actions.FixValue(ctx, np.zeros(2))
        self._reward_status.FixValue(ctx, np.zeros(6))
        self._sim.Initialize()

    def _add_systems(self, builder: DiagramBuilder, layout: Layout, systems: dict, perception: dict
                     ) -> list[str]:
        """Hook for subclasses: add systems to the episode's diagram before it is built and
        return the names of the outputs they export (readable as ``self._ports[name]``)."""
        return []

    def _status_now(self) -> np.ndarray:
        """The monitor's status once it has checked the motion up to the current pose: its
        pending periodic update applied to a copy of its context (the output itself lags
        one tick)."""
        pending = self._monitor.EvalUniquePeriodicDiscreteUpdate(self._monitor_ctx)
        # A sub-context cannot be cloned; a free-standing context of the monitor can hold the
        # pending state, and ``status`` depends on that state alone.
        self._monitor_scratch.SetDiscreteState(pending)
        return np.array(self._monitor.GetOutputPort("status").Eval(self._monitor_scratch), dtype=float)

    # ----------------------------------------------------------------- gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode; ``options={"episode_seed": s}`` runs exactly episode seed ``s``."""
        super().reset(seed=seed)
        if seed is not None:
            self._base_seed, self._episode_index = int(seed), 0
        else:
            if self._base_seed is None:
                self._base_seed = int(np.random.SeedSequence().entropy % (2**31))
            self._episode_index += 1
        ep_seed = self.episode_seed(self._episode_index)
        if options and "episode_seed" in options:
            ep_seed = int(options["episode_seed"])
        self._layout = generate_layout(self.cfg, ep_seed)
        self._path = plan_global_path(self._layout, ep_seed)
        self._ep_seed = ep_seed
        self._step_count = 0
        self._build(self._layout)
        status = self._status_now()
        return self._observe(), self._info(status)

    def step(self, action):
        """Apply ``action`` for one control period; return obs, reward, terminated, truncated, info."""
        if self._sim is None:
            raise RuntimeError("OrrNavEnv.step() called before reset()")
        a = np.nan_to_num(np.asarray(action, dtype=float).reshape(2), nan=0.0)
        self._actions.FixValue(self._ctx, np.clip(a, -1.0, 1.0))
        self._step_count += 1
        self._sim.AdvanceTo(self._step_count * self.dt)
        status = self._status_now()
        self._reward_status.FixValue(self._ctx, status)
        reward = float(self._ports["reward"].Eval(self._ctx)[0])
        code = int(status[0])
        terminated = code in (SUCCESS, COLLISION)
        truncated = code == TIMEOUT
        return self._observe(), reward, terminated, truncated, self._info(status)

    # ----------------------------------------------------------------- observation
    def _observe(self) -> dict[str, np.ndarray]:
        ctx = self._ctx
        p = self._ports
        return build_observation(
            self._obs_params, np.asarray(p["pose_estimate"].Eval(ctx), dtype=float),
            np.asarray(p["velocity_estimate"].Eval(ctx), dtype=float), np.asarray(p["scan"].Eval(ctx)),
            p["graph"].Eval(ctx), p["tracks"].Eval(ctx), self.guide_path(), ctx.get_time(),
        )

    def guide_path(self) -> np.ndarray:
        """The path the observed waypoint lies on (see ``guide``); the global path when the
        planner's is empty."""
        if self.guide == "planner":
            path = np.asarray(self._ports["guide_path"].Eval(self._ctx))
            if len(path):
                return path
        return self._path

    @property
    def _obs_params(self) -> ObservationParams:
        return ObservationParams(
            goal=self._layout.goal, time_limit=self.time_limit, beam_index=self._beam_index,
            range_max=self._range_max, max_nodes=self.max_nodes, robot_radius=self.cfg.robot.radius,
            goal_tolerance=self.cfg.task.goal_tolerance, relation_features=self.relation_features,
            waypoint_ahead=self.waypoint_ahead,
        )

    def _info(self, status: np.ndarray) -> dict[str, Any]:
        graph: RelationGraphState = self._ports["graph"].Eval(self._ctx)
        code = int(status[0])
        return {
            "outcome": STATUS_NAMES[code],
            "is_success": code == SUCCESS,
            "episode_seed": self._ep_seed,
            "base_seed": int(self._base_seed),
            "episode_index": self._episode_index,
            "steps": self._step_count,
            "time": self._ctx.get_time(),
            "path_length": float(status[2]),
            "min_clearance": float(status[3]) if math.isfinite(status[3]) else 1e9,
            "complexity": float(graph.complexity),
            "confidence": float(graph.confidence),
            "learning_rate": float(graph.learning_rate),
            "exploration": float(graph.exploration),
            "running": code == RUNNING,
            **({"expert_action": self.expert_action()} if self.expert else {}),
        }

    def expert_action(self) -> np.ndarray:
        """The classical expert's command for the current observation as a normalised
        action (the inverse of ``action_to_velocity``); needs ``expert=True``."""
        if not self.expert:
            raise RuntimeError("OrrNavEnv.expert_action() needs OrrNavEnv(expert=True)")
        v, w = np.asarray(self._ports["expert_velocity"].Eval(self._ctx), dtype=float)
        r = self.cfg.robot
        return np.clip(np.array([v / r.v_max, w / r.w_max], dtype=np.float32), -1.0, 1.0)
