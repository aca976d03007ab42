"""The deployed policy's contract: what it observes and how its action drives the robot.

One home for the observation (``build_observation``: the robot vector, the scan, the
padded relation graph) and its space (``observation_space``), and for the action map
(``action_to_velocity``). The gym env (``orr_drake.learning.env``) and the navigation
diagram's ``ObservationBuilder`` / ``PolicySystem`` both call these, so a policy sees the
same numbers in training and in ``orr-nav run``. Plain numpy; no torch.

Scales: distances / 10 m, node velocities / 2 m/s, sizes (max half extent) / 10 m.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from gymnasium import spaces

from orr_drake.geometry import lookahead_point, rotate_to_robot, to_robot_frame
from orr_drake.objects import DYNAMIC, STATIC, TARGET, RelationGraphState, Tracks, finite
from orr_drake.systems.lidar import fill_invalid_beams

#: Observation scales: distances / 10 m, node velocities / 2 m/s.
DIST_SCALE = 10.0
VEL_SCALE = 2.0
NODE_FEATURES = 9
ROBOT_FEATURES = 8
#: The observation entries, in the order the networks take them.
OBS_KEYS = ("robot", "scan", "nodes", "adjacency", "mask")


def action_to_velocity(action: np.ndarray, v_min: float, v_max: float, w_max: float) -> np.ndarray:
    """``[clip(a0 · v_max, v_min, v_max), clip(a1, -1, 1) · w_max]`` (non-finite → 0)."""
    a = np.clip(np.nan_to_num(np.asarray(action, dtype=float).reshape(2), nan=0.0), -1.0, 1.0)
    return np.array([np.clip(a[0] * v_max, v_min, v_max), a[1] * w_max])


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
    #: The LiDAR's beam angles (for filling invalid beams; None: a full circle).
    beam_angles: np.ndarray | None = None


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
    scan = np.asarray(scan, dtype=float)
    if np.isnan(scan).any():  # the governor's rule: strays from a neighbour, sectors blocked
        scan = fill_invalid_beams(scan, np.linspace(0.0, 2 * np.pi, len(scan), endpoint=False)
                                  if params.beam_angles is None else params.beam_angles)
    scan_obs = scan[params.beam_index] / params.range_max
    nodes, adj, mask = graph_observation(
        graph, tracks, pose, params.max_nodes, params.robot_radius, params.goal_tolerance,
        params.relation_features,
    )
    return {
        "robot": finite(robot).astype(np.float32),
        # A beam of an invalid sector (NaN: dropout, blackout) reads 0, an obstacle at the
        # robot, never free space; a stray one its neighbour's range; +inf reads 1.
        "scan": np.clip(finite(scan_obs, nan=0.0, posinf=np.finfo(float).max, neginf=-np.finfo(float).max),
                        0.0, 1.0).astype(np.float32),
        "nodes": nodes,
        "adjacency": np.clip(adj, 0.0, 1.0),
        "mask": mask,
    }


def observation_space(robot_dim: int = ROBOT_FEATURES, scan_beams: int = 90, max_nodes: int = 32,
                      node_dim: int = NODE_FEATURES) -> spaces.Dict:
    """The env's observation space (OrrNav-v0) rebuilt from its sizes."""
    inf = np.inf
    return spaces.Dict({
        "robot": spaces.Box(-inf, inf, (robot_dim,), np.float32),
        "scan": spaces.Box(0.0, 1.0, (scan_beams,), np.float32),
        "nodes": spaces.Box(-inf, inf, (max_nodes, node_dim), np.float32),
        "adjacency": spaces.Box(0.0, 1.0, (max_nodes, max_nodes), np.float32),
        "mask": spaces.Box(0.0, 1.0, (max_nodes,), np.float32),
    })


def space_sizes(space: spaces.Dict) -> dict[str, int]:
    """The sizes ``observation_space`` needs, read from an env's space."""
    return {"robot_dim": int(space["robot"].shape[0]), "scan_beams": int(space["scan"].shape[0]),
            "max_nodes": int(space["nodes"].shape[0]), "node_dim": int(space["nodes"].shape[1])}
