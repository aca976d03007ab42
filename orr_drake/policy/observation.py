"""The deployed policy's contract: what it observes and how its action drives the robot.

One home for the observation (``build_observation``: the robot vector, the scan, the
padded relation graph) and its space (``observation_space``), and for the action map
(``action_to_velocity``). The gym env (``orr_drake.learning.env``) and the navigation
diagram's ``ObservationBuilder`` / ``PolicySystem`` both call these, so a policy sees the
same numbers in training and in ``orr-nav run``. Plain numpy; no torch.

Scales: distances / 10 m, node velocities / 2 m/s, sizes (max half extent) / 10 m; the
scan's ranges / the LiDAR's range, or near-weighted (``scan_encoding``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from gymnasium import spaces
from numba import njit

from orr_drake._kernels import clip_scalar_bounds, nan_last_less_nb, np_clip_nb, np_maximum_nb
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
    a0, a1 = np.asarray(action, dtype=float).reshape(2).tolist()
    # nan_to_num then clip to [-1, 1]: NaN → 0, ±inf → ±1.
    a0 = 0.0 if a0 != a0 else (-1.0 if a0 < -1.0 else (1.0 if a0 > 1.0 else a0))
    a1 = 0.0 if a1 != a1 else (-1.0 if a1 < -1.0 else (1.0 if a1 > 1.0 else a1))
    v_min, v_max = float(v_min), float(v_max)
    return np.array([clip_scalar_bounds(a0 * v_max, v_min, v_max), a1 * float(w_max)])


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

    Compiled (``_graph_observation_nb``); ``graph_observation_reference`` is the plain
    numpy version, run for inputs off the fast path.
    """
    n = len(graph)
    pos, vel, adjacency = graph.positions, graph.velocities, graph.adjacency
    tid, tsizes = tracks.ids, tracks.sizes
    if not (n >= 2 and max_nodes >= 2 and isinstance(pose, np.ndarray) and pose.dtype == np.float64
            and pose.shape == (3,) and _is_f64(pos, vel, tsizes) and pos.shape == vel.shape == (n, 2)
            and _is_int(graph.node_ids, graph.node_types, tid) and graph.node_types.shape == (n,)
            and isinstance(adjacency, np.ndarray) and adjacency.shape == (n, n)
            and adjacency.dtype in _ADJ_DTYPES and tid.ndim == 1 and tsizes.ndim == 2
            and tsizes.shape[1] == 2 and len(tsizes) >= len(tid)):
        return graph_observation_reference(graph, tracks, pose, max_nodes, robot_size, goal_size,
                                           relation_features)
    px, py, th = pose.tolist()
    nodes = np.zeros((max_nodes, NODE_FEATURES), dtype=np.float32)
    adj = np.zeros((max_nodes, max_nodes), dtype=np.float32)
    mask = np.zeros(max_nodes, dtype=np.float32)
    _graph_observation_nb(pos, vel, graph.node_types, graph.node_ids, adjacency, tid, tsizes, px, py,
                          math.cos(th), math.sin(th), float(robot_size), float(goal_size),
                          bool(relation_features), nodes, adj, mask)
    return nodes, adj, mask


_ADJ_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))


def _is_f64(*arrays: object) -> bool:
    return all(isinstance(a, np.ndarray) and a.dtype == np.float64 for a in arrays)


def _is_int(*arrays: object) -> bool:
    return all(isinstance(a, np.ndarray) and a.dtype.kind == "i" for a in arrays)


def graph_observation_reference(
    graph: RelationGraphState,
    tracks: Tracks,
    pose: np.ndarray,
    max_nodes: int,
    robot_size: float,
    goal_size: float,
    relation_features: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Plain numpy reference of ``graph_observation``."""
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
    #: How the scan's ranges are encoded (``scan_encoding``): 0 linear, else the scale (m)
    #: of the near-weighted encoding.
    scan_near_scale: float = 0.0


def scan_encoding(ranges: np.ndarray, range_max: float, near_scale: float = 0.0) -> np.ndarray:
    """The scan entry of the observation from ranges (m), before clipping to [0, 1].

    ``near_scale`` 0 (the default, every shipped policy): ``d / range_max``, so that 5 cm
    near an obstacle is 0.005 of the input's range at a 10 m LiDAR. ``near_scale`` s > 0:
    ``1 − exp(−d / s)``, which spends the input's range near the robot (with s = 1 m, 5 cm
    at the footprint's edge is ~0.04) and still reads 0 at the sensor and ~1 far off (not in
    the paper; the raw policy's collisions are side grazes, docs/results/raw_collisions/)."""
    ranges = np.asarray(ranges, dtype=float)
    if near_scale > 0.0:
        return -np.expm1(-ranges / near_scale)
    return ranges / range_max


def build_observation(
    params: ObservationParams, pose: np.ndarray, velocity: np.ndarray, scan: np.ndarray,
    graph: RelationGraphState, tracks: Tracks, global_path: np.ndarray, time_s: float,
) -> dict[str, np.ndarray]:
    """The policy's observation (the env's Dict space) from one tick's estimates.

    Shared by ``OrrNavEnv`` and the ``ObservationBuilder`` system, so that a policy sees
    the same numbers in training and in the navigation diagram.
    """
    pose = np.asarray(pose, dtype=float)
    goal = params.goal
    beam_index = params.beam_index
    if not (pose.shape == (3,) and _is_f64(goal) and goal.shape == (2,) and _is_int(beam_index)
            and beam_index.ndim == 1):
        return build_observation_reference(params, pose, velocity, scan, graph, tracks, global_path,
                                           time_s)
    # Plain floats: the reference's element-by-element numpy arithmetic, without the calls.
    px, py, th = pose.tolist()
    if not (math.isfinite(px) and math.isfinite(py) and math.isfinite(th)):
        # A degraded EKF must not crash the policy.
        px, py, th = (v if math.isfinite(v) else 0.0 for v in (px, py, th))
        pose = np.array([px, py, th])
    c, s = math.cos(th), math.sin(th)
    dx, dy = goal.tolist()
    dx, dy = dx - px, dy - py
    goal_x, goal_y = c * dx + s * dy, -s * dx + c * dy
    dx, dy = _lookahead(global_path, pose, params.waypoint_ahead)
    dx, dy = dx - px, dy - py
    goal_dist = math.sqrt(goal_x * goal_x + goal_y * goal_y)
    robot = [goal_x / DIST_SCALE, goal_y / DIST_SCALE, goal_dist / DIST_SCALE,
             (c * dx + s * dy) / DIST_SCALE, (-s * dx + c * dy) / DIST_SCALE,
             float(velocity[0]), float(velocity[1]), time_s / params.time_limit]
    scan = np.asarray(scan, dtype=float)
    scan_obs = np.empty(len(beam_index), dtype=np.float32)
    near = float(params.scan_near_scale)
    if scan.ndim != 1 or not _scan_obs_nb(scan, beam_index, float(params.range_max), near, scan_obs):
        scan_obs = _scan_obs_reference(params, scan)  # NaN beams, or an index numpy rejects
    nodes, adj, mask = graph_observation(
        graph, tracks, pose, params.max_nodes, params.robot_radius, params.goal_tolerance,
        params.relation_features,
    )
    return {
        "robot": np.array([v if math.isfinite(v) else 0.0 for v in robot], dtype=np.float32),
        "scan": scan_obs,
        "nodes": nodes,
        "adjacency": _clip01_nb(adj),
        "mask": mask,
    }


def _lookahead(global_path: np.ndarray, pose: np.ndarray, ahead: float) -> tuple[float, float]:
    """``lookahead_point(global_path, pose[:2], ahead)`` as plain floats, compiled
    (``_lookahead_nb``) for a finite path of two points or more."""
    path = np.asarray(global_path, dtype=float).reshape(-1, 2)
    if len(path) >= 2:
        ok, x, y = _lookahead_nb(path, float(pose[0]), float(pose[1]), float(ahead))
        if ok:
            return x, y
    x, y = lookahead_point(global_path, pose[:2], ahead).tolist()
    return x, y


def _scan_obs_reference(params: ObservationParams, scan: np.ndarray) -> np.ndarray:
    """``build_observation_reference``'s scan entry."""
    scan = np.asarray(scan, dtype=float)
    if np.isnan(scan).any():  # the governor's rule: strays from a neighbour, sectors blocked
        scan = fill_invalid_beams(scan, np.linspace(0.0, 2 * np.pi, len(scan), endpoint=False)
                                  if params.beam_angles is None else params.beam_angles)
    scan_obs = scan_encoding(scan[params.beam_index], params.range_max, params.scan_near_scale)
    # A beam of an invalid sector (NaN: dropout, blackout) reads 0, an obstacle at the
    # robot, never free space; a stray one its neighbour's range; +inf reads 1.
    return np.clip(finite(scan_obs, nan=0.0, posinf=np.finfo(float).max, neginf=-np.finfo(float).max),
                   0.0, 1.0).astype(np.float32)


def build_observation_reference(
    params: ObservationParams, pose: np.ndarray, velocity: np.ndarray, scan: np.ndarray,
    graph: RelationGraphState, tracks: Tracks, global_path: np.ndarray, time_s: float,
) -> dict[str, np.ndarray]:
    """Plain numpy reference of ``build_observation`` (which runs it for inputs off its
    fast path)."""
    pose = np.asarray(pose, dtype=float)
    if not np.all(np.isfinite(pose)):  # a degraded EKF must not crash the policy
        pose = np.nan_to_num(pose, nan=0.0, posinf=0.0, neginf=0.0)
    goal_r = to_robot_frame(params.goal, pose)
    wp_r = to_robot_frame(lookahead_point(global_path, pose[:2], params.waypoint_ahead), pose)
    robot = np.array([goal_r[0] / DIST_SCALE, goal_r[1] / DIST_SCALE,
                      np.linalg.norm(goal_r) / DIST_SCALE, wp_r[0] / DIST_SCALE, wp_r[1] / DIST_SCALE,
                      velocity[0], velocity[1], time_s / params.time_limit])
    nodes, adj, mask = graph_observation_reference(
        graph, tracks, pose, params.max_nodes, params.robot_radius, params.goal_tolerance,
        params.relation_features,
    )
    return {
        "robot": finite(robot).astype(np.float32),
        "scan": _scan_obs_reference(params, scan),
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


# ----------------------------------------------------------------------------- compiled loops
# The references' numpy operations element by element, in their order (no fastmath: no
# fused multiply-add), with numpy's rules for NaN, ties and signed zeros in minimum /
# maximum / clip / sort; tests/test_fast_world_obs.py holds them to the references.


@njit(cache=True, error_model="numpy")
def _stable_argsort(d):  # pragma: no cover
    """``np.argsort(d, kind="stable")``: a bottom-up merge sort in numpy's order."""
    n = d.shape[0]
    idx = np.arange(n)
    tmp = np.empty(n, dtype=np.int64)
    width = 1
    while width < n:
        for lo in range(0, n, 2 * width):
            mid = min(lo + width, n)
            hi = min(lo + 2 * width, n)
            i, j, k = lo, mid, lo
            while i < mid and j < hi:
                if nan_last_less_nb(d[idx[j]], d[idx[i]]):
                    tmp[k] = idx[j]
                    j += 1
                else:
                    tmp[k] = idx[i]
                    i += 1
                k += 1
            while i < mid:
                tmp[k] = idx[i]
                i += 1
                k += 1
            while j < hi:
                tmp[k] = idx[j]
                j += 1
                k += 1
        idx, tmp = tmp, idx
        width *= 2
    return idx


@njit(cache=True, error_model="numpy")
def _graph_observation_nb(pos, vel, types, ids, a, tid, tsizes, px, py, c, s, robot_size, goal_size,
                          relation, nodes, adj, mask):  # pragma: no cover
    """``graph_observation_reference`` into the zeroed ``nodes`` / ``adj`` / ``mask``
    (``c``, ``s``: cos and sin of the heading, as ``to_robot_frame`` takes them)."""
    n = pos.shape[0]
    max_nodes = nodes.shape[0]
    keep = np.empty(max_nodes, dtype=np.int64)
    keep[0], keep[1] = 0, 1
    k = 2
    if relation and n > 2:
        d = np.empty(n - 2)
        for i in range(n - 2):
            dx = pos[i + 2, 0] - px
            dy = pos[i + 2, 1] - py
            d[i] = math.sqrt(dx * dx + dy * dy)
        order = _stable_argsort(d)
        take = min(n - 2, max_nodes - 2)
        for q in range(take):
            keep[2 + q] = order[q] + 2
        k = 2 + take
    for q in range(k):
        i = keep[q]
        if q == 0:
            size = robot_size
        elif q == 1:
            size = goal_size
        else:
            size = 0.0  # the first track row with the node's id (searchsorted on the stable order)
            for j in range(tid.shape[0]):
                if tid[j] == ids[i]:
                    size = np_maximum_nb(tsizes[j, 0], tsizes[j, 1])
                    break
        dx = pos[i, 0] - px
        dy = pos[i, 1] - py
        nodes[q, 0] = (c * dx + s * dy) / 10.0
        nodes[q, 1] = (-s * dx + c * dy) / 10.0
        vx = vel[i, 0]
        vy = vel[i, 1]
        nodes[q, 2] = (c * vx + s * vy) / 2.0
        nodes[q, 3] = (-s * vx + c * vy) / 2.0
        nodes[q, 4] = size / 10.0
        if q == 0:
            nodes[q, 5] = 1.0
        else:
            t = types[i]
            nodes[q, 6] = 1.0 if t == 2 else 0.0  # TARGET
            nodes[q, 7] = 1.0 if t == 0 else 0.0  # STATIC
            nodes[q, 8] = 1.0 if t == 1 else 0.0  # DYNAMIC
        for f in range(5):
            if not np.isfinite(nodes[q, f]):
                nodes[q, f] = 0.0
        mask[q] = 1.0
    if relation:
        for q in range(k):
            for r in range(k):
                v = np.float32(a[keep[q], keep[r]])
                adj[q, r] = v if np.isfinite(v) else np.float32(0.0)


@njit(cache=True, error_model="numpy")
def _lookahead_nb(path, px, py, ahead):  # pragma: no cover
    """``geometry.lookahead_point(path, (px, py), ahead)`` for a finite path of >= 2 points:
    ``(True, x, y)``; ``(False, nan, nan)`` when the path is not finite (the reference's
    search then depends on numpy's probing order)."""
    npt = path.shape[0]
    for i in range(npt):
        if not (np.isfinite(path[i, 0]) and np.isfinite(path[i, 1])):
            return False, np.nan, np.nan
    ns = npt - 1
    lengths = np.empty(ns)
    cum = np.empty(npt)
    t = np.empty(ns)
    cum[0] = 0.0
    best = np.inf
    k = 0
    seen_nan = False
    for i in range(ns):
        sx = path[i + 1, 0] - path[i, 0]
        sy = path[i + 1, 1] - path[i, 1]
        length = math.sqrt(sx * sx + sy * sy)
        lengths[i] = length
        cum[i + 1] = length if i == 0 else cum[i] + length
        rx = px - path[i, 0]
        ry = py - path[i, 1]
        ti = np_clip_nb((rx * sx + ry * sy) / np_maximum_nb(length * length, 1e-12), 0.0, 1.0)
        t[i] = ti
        ex = rx - ti * sx
        ey = ry - ti * sy
        di = math.sqrt(ex * ex + ey * ey)
        if not seen_nan:  # np.argmin: the first minimum, or the first NaN
            if di != di:
                k = i
                seen_nan = True
            elif di < best:
                best = di
                k = i
    s0 = cum[k] + t[k] * lengths[k]
    s = s0 + ahead
    if cum[ns] < s:  # Python's min(s0 + ahead, cum[-1])
        s = cum[ns]
    lo, hi = 0, npt  # np.searchsorted(cum, s, side="right")
    while lo < hi:
        mid = lo + ((hi - lo) >> 1)
        if nan_last_less_nb(s, cum[mid]):
            hi = mid
        else:
            lo = mid + 1
    j = min(max(lo - 1, 0), ns - 1)
    u = 0.0 if lengths[j] <= 0 else (s - cum[j]) / lengths[j]
    x = path[j, 0] + u * (path[j + 1, 0] - path[j, 0])
    return True, x, path[j, 1] + u * (path[j + 1, 1] - path[j, 1])


@njit(cache=True, error_model="numpy")
def _scan_obs_nb(scan, beam_index, range_max, near_scale, out):  # pragma: no cover
    """The observation's scan entry into ``out`` (float32, ``scan_encoding``); False when
    the scan has a NaN beam or an index is out of range (``_scan_obs_reference`` then
    handles it)."""
    n = scan.shape[0]
    for i in range(n):
        if scan[i] != scan[i]:
            return False
    for q in range(beam_index.shape[0]):
        b = beam_index[q]
        if b < 0:
            b += n
        if b < 0 or b >= n:
            return False
        v = -math.expm1(-scan[b] / near_scale) if near_scale > 0.0 else scan[b] / range_max
        # finite(nan=0, posinf=max, neginf=-max), then clip to [0, 1].
        if v != v:
            v = 0.0
        out[q] = 0.0 if v < 0.0 else (1.0 if v > 1.0 else v)
    return True


@njit(cache=True, error_model="numpy")
def _clip01_nb(a):  # pragma: no cover
    """``np.clip(a, 0.0, 1.0)`` of a float32 matrix."""
    out = np.empty_like(a)
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            v = a[i, j]
            out[i, j] = v if v != v else (np.float32(0.0) if v < 0.0 else (np.float32(1.0) if v > 1.0 else v))
    return out
