"""Gymnasium environment over the Drake navigation diagram (``OrrNav-v0``).

Why our own wrapper around a ``Simulator`` rather than ``pydrake.gym.DrakeGymEnv``:

- every episode has a different *diagram* (the layout fixes the number of obstacles,
  agents and port sizes), whereas DrakeGymEnv holds one simulator and only resets its
  context; rebuilding it per reset means fighting its constructor;
- its traps (docs/design.md, dependencies): ``info_handler`` dropped by the constructor, ``Initialize()``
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
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder

from orr_drake.config import ScenarioConfig, load_scenario
from orr_drake.controllers.global_planner import plan_global_path
from orr_drake.controllers.pid import PidTracker
from orr_drake.diagram import add_perception, add_world_and_sensors, release_diagram
from orr_drake.learning.rewards import REWARD_KINDS, Reward, RewardParams, default_l_max
from orr_drake.methods.classical import make_classical
from orr_drake.objects import RelationGraphState
from orr_drake.plants.layout import Layout, generate_layout
from orr_drake.policy.blocks import ActionToVelocity
from orr_drake.policy.observation import ObservationParams, build_observation, observation_space
from orr_drake.systems.lidar import beam_angles
from orr_drake.systems.monitor import COLLISION, RUNNING, STATUS_NAMES, SUCCESS, TIMEOUT

#: Episode seeds after the first: base_seed + SEED_STRIDE * episode_index.
SEED_STRIDE = 1000


class OrrNavEnv(gym.Env):
    """Navigation in a scenario of the paper as a gymnasium environment.

    Each ``reset`` builds the episode's diagram: ``add_world_and_sensors`` +
    ``add_perception`` + ``ActionToVelocity`` (input exported as ``actions``) → PidTracker →
    robot, with the ``Reward`` system; the layout and every noise draw come from the episode
    seed. ``reset(seed=s)`` starts the sequence ``s, s + 1000, s + 2000, …`` for the
    following ``reset(seed=None)`` calls (what SB3's ``make_vec_env`` does after the first
    reset); with no seed ever given, the base seed is drawn once from OS entropy (and
    reported in ``info["base_seed"]``, so such an episode can be replayed). A reset releases
    the previous episode's diagram (``diagram.release_diagram``): a ``diagram`` kept from
    before it no longer runs.

    Action: ``Box(-1, 1, (2,))`` → ``v = clip(a0 v_max, v_min, v_max)``, ``w = a1 w_max``.
    Observation (float32 ``Dict``): ``robot (8,)``, ``scan (scan_beams,)``,
    ``nodes (max_nodes, 9)``, ``adjacency (max_nodes, max_nodes)``, ``mask (max_nodes,)``
    (see ``orr_drake.policy.observation.build_observation``). ``terminated`` on success or collision,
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
        clearance_weight, clearance_margin, clearance_shaping: the optional clearance cost
            near walls and furniture (``rewards.clearance_penalty``; not in the paper; weight
            0 = off), added or as a potential (``"potential"``).
        relation_shaping: how eq 8 enters the two-layer reward: ``"additive"`` (the paper's
            ``r_base + λ_r r_rel``) or ``"potential"`` (``λ_r (γ r_rel' - r_rel)``, not in the
            paper: no constant cost per step, see ``rewards.potential_shaping``).
        shaping_gamma: γ of the potential shaping; must be the discount PPO trains with
            (``orr-nav train --gamma`` passes it).
        waypoint_ahead: how far along the global path the observed waypoint lies (m).
        scan_near_scale: the scan entry's encoding (``policy.observation.scan_encoding``):
            0 ranges / the LiDAR's range (every shipped policy), s > 0 ``1 − exp(−d / s)``,
            finer near the robot (not in the paper).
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
        relation_shaping: str = "additive",
        shaping_gamma: float = 0.99,
        clearance_weight: float = 0.0,
        clearance_margin: float = 0.1,
        clearance_shaping: str = "additive",
        scan_near_scale: float = 0.0,
    ) -> None:
        super().__init__()
        if not (math.isfinite(scan_near_scale) and scan_near_scale >= 0.0):
            raise ValueError(f"OrrNavEnv: scan_near_scale must be a finite number >= 0 (m), "
                             f"got {scan_near_scale}")
        self.scan_near_scale = float(scan_near_scale)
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
        self.reward_params = RewardParams(lambda_r=lambda_r, progress_weight=progress_weight,
                                          relation_shaping=relation_shaping, gamma=float(shaping_gamma),
                                          clearance_weight=float(clearance_weight),
                                          clearance_margin=float(clearance_margin),
                                          clearance_shaping=clearance_shaping)
        self._beam_index = (np.arange(self.scan_beams) * beams) // self.scan_beams
        self._range_max = self.cfg.sensors.lidar.range_max
        self._beam_angles = beam_angles(self.cfg.sensors.lidar)
        self._base_seed = seed
        self._episode_index = -1
        self.action_space = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
        self.observation_space = observation_space(scan_beams=self.scan_beams, max_nodes=self.max_nodes)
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
        pid = builder.AddNamedSystem("pid", PidTracker(cfg.robot, layout.friction, self.dt))
        reward = builder.AddNamedSystem(
            "reward",
            Reward(layout.goal, self.l_max, self.reward_kind, self.reward_params, layout.start, self.dt,
                   layout.static_clearance, cfg.robot.radius),
        )
        c = builder.Connect
        c(amap.GetOutputPort("velocity_reference"), pid.GetInputPort("velocity_reference"))
        c(estimator.GetOutputPort("velocity_estimate"), pid.GetInputPort("velocity_estimate"))
        c(pid.GetOutputPort("command"), systems["robot"].GetInputPort("command"))
        c(systems["robot"].GetOutputPort("pose"), reward.GetInputPort("pose"))
        c(systems["world"].GetOutputPort("objects"), reward.GetInputPort("objects"))
        c(perception["relation_graph"].GetOutputPort("graph"), reward.GetInputPort("graph"))
        if self.expert or self.guide == "planner":
            # The planner only watches (its path guides, its command labels): no PID of its own.
            teacher = builder.AddNamedSystem("planner", make_classical(layout, with_pid=False,
                                                                 global_path=self._path))
            c(estimator.GetOutputPort("pose_estimate"), teacher.GetInputPort("pose_estimate"))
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
        previous = getattr(self, "_diagram", None)
        self._sim = None  # the previous episode's simulator and context go first
        self._build(self._layout)
        if previous is not None:
            release_diagram(previous)  # pydrake would keep its systems alive (release_diagram)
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
            waypoint_ahead=self.waypoint_ahead, beam_angles=self._beam_angles,
            scan_near_scale=self.scan_near_scale,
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
