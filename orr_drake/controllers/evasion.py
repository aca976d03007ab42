"""Evasive action against moving obstacles that do not yield (``navigation.evasion``).

The speed governor stops the robot short of what the scan shows, but a person who does
not see the robot walks into it anyway, standing or not. Here every tracked moving object
is predicted along its tracked velocity (constant velocity, the trackers' estimates, never
ground truth) for ``horizon`` seconds, its disc widened by ``uncertainty`` σ of that
velocity per second ahead; where the command would let one come within ``margin`` of the
robot's disc (a *threat*), alternatives are rolled out against the same predictions —
arcs (slower, stopped, backing off, faster, turning either way) and escapes (turn toward
one of twelve headings, then drive off or back away) — each first passed through the
LiDAR check (``safety.safe_velocity``, reversing included). The one taken keeps the first
predicted contact furthest off (none within the horizon first), then keeps the larger
capped gap at the least change from the command, and does not swap the side it turned to
at the tick before without cause (``evasive_command``). That includes getting out of the
way while standing.

The detector sees 87° ahead, so a person coming from the side or from behind is not among
the tracks; with a ``scan_tracks`` input (a ``KalmanTracker`` of ``systems.scan_segments``:
LiDAR returns the map does not explain, tracked all round) the moving ones of those join
the prediction, except where a detected track already stands for them (``scan_movers``).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pyrvo
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem, ValueProducer

from orr_drake.config import ScenarioConfig
from orr_drake.controllers.safety import safe_velocity
from orr_drake.controllers.separation import arc_positions
from orr_drake.geometry import rotate_to_robot
from orr_drake.objects import DYNAMIC, Tracks
from orr_drake.plants.layout import Layout
from orr_drake.plants.world import ORCA_AGENT_DEFAULTS, ORCA_SPEEDUP, add_static_obstacles
from orr_drake.seeding import tick_of
from orr_drake.systems.lidar import beam_angles
from orr_drake.timing import timed

#: Seconds between the rollout's samples.
CHECK_DT = 0.1
#: How much a gap beyond the margin is still worth (m): past this, closeness to the command
#: decides among candidates.
GAP_CAP = 0.5
#: Score per rad/s of turning and per m/s of speed away from the command.
TURN_COST, SPEED_COST = 0.05, 0.1
#: Score lost by turning against the evasive turn of the tick before: an evasion that
#: swaps sides every tick goes neither way.
SWITCH_COST = 0.3
#: Seconds of predicted contact a candidate gives up by driving against the evasive drive
#: direction of the tick before (forward after backing, or back after forward): the robot's
#: own velocity changes what each candidate predicts, so without it an evasion can
#: alternate between driving off and backing away every tick and move neither way.
REVERSAL_TIME = 0.3


#: A person's usual walking pace (m/s; CrowdNav's preferred speed): an object moving slower
#: may set off in any direction (``EvasionGuard``'s ``restart``).
WALK_SPEED = 1.0


def restart_growth(velocities: np.ndarray, restart: float, walk_speed: float = WALK_SPEED) -> np.ndarray:
    """How fast (m/s) each predicted disc widens because its object moves slower than
    ``walk_speed``: ``restart · max(0, walk_speed − |v|)`` (a standing person may walk off
    anywhere; a walking one keeps to its line)."""
    speed = np.hypot(velocities[:, 0], velocities[:, 1]) if len(velocities) else np.zeros(0)
    return restart * np.maximum(walk_speed - speed, 0.0)


def turned_predictions(positions: np.ndarray, velocities: np.ndarray, radii: np.ndarray, growth: np.ndarray,
                       turn_deg: float, near: np.ndarray | None = None,
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The objects again, each also walking at its speed turned by ``+turn_deg`` and by
    ``-turn_deg`` (``(K + 2M, 2)`` positions and velocities, ``(K + 2M,)`` radii and growth;
    the constant-velocity prediction of all K first, then the M turned ones). A person
    changes course for a new goal or for someone else in the way, which the
    constant-velocity prediction alone cannot see; the candidates are then scored against
    every course (``gaps_along`` takes the nearest). ``near`` (a ``(K,)`` mask) turns only
    those objects (``near_objects``: the ones close enough that a turn leaves no time to
    react), every object without it. ``turn_deg`` 0 returns the inputs."""
    if turn_deg == 0.0 or len(positions) == 0:
        return positions, velocities, radii, growth
    m = np.ones(len(positions), dtype=bool) if near is None else np.asarray(near, dtype=bool)
    a = math.radians(turn_deg)
    # rotate_to_robot(v, θ) expresses v in a frame turned by θ: the vector turned by -θ.
    vel = velocities[m]
    turned = [velocities, rotate_to_robot(vel, -a), rotate_to_robot(vel, a)]
    return (np.vstack([positions, positions[m], positions[m]]), np.vstack(turned),
            np.concatenate([radii, radii[m], radii[m]]), np.concatenate([growth, growth[m], growth[m]]))


def near_objects(pose: np.ndarray, positions: np.ndarray, radii: np.ndarray, radius: float,
                 within: float) -> np.ndarray:
    """Mask ``(K,)`` of the objects whose disc is within ``within`` m of the robot's disc
    now; ``within`` 0 (or less) marks every object."""
    if within <= 0.0 or len(positions) == 0:
        return np.ones(len(positions), dtype=bool)
    gap = np.hypot(positions[:, 0] - pose[0], positions[:, 1] - pose[1]) - radii - radius
    return gap <= within


#: Escape headings tried, relative to the robot's heading (rad): every 30°.
ESCAPE_HEADINGS = np.deg2rad(np.arange(-150.0, 181.0, 30.0))
#: Gain (1/s) of the turn toward an escape heading: ``w = clip(gain · error, ±w_max)``.
HEADING_GAIN = 3.0


def gaps_along(p: np.ndarray, positions: np.ndarray, velocities: np.ndarray, radii: np.ndarray, radius: float,
               times: np.ndarray, growth: np.ndarray | None = None,
               predicted: np.ndarray | None = None) -> np.ndarray:
    """Smallest disc-to-disc gap at each of ``times`` between the robot at positions ``p``
    (``(T, 2)``, or ``(C, T, 2)`` for C candidate motions) and objects at ``positions``
    moving at ``velocities`` (inf without any). ``growth`` (m/s per object, e.g. the σ of
    its tracked velocity) widens each object's disc by ``growth · t``: where it will be is
    the less certain the further ahead. ``predicted`` ``(T, K, 2)``: the objects' predicted
    positions at ``times`` (``CrowdPredictor``) in place of the constant-velocity ones."""
    if len(positions) == 0:
        return np.full(p.shape[:-1], math.inf)
    q = (positions[None, :, :] + times[:, None, None] * velocities[None, :, :]) if predicted is None \
        else predicted  # (T, K, 2)
    d = np.hypot(p[..., :, None, 0] - q[:, :, 0], p[..., :, None, 1] - q[:, :, 1]) - radii - radius
    if growth is not None:
        d = d - times[:, None] * growth[None, :]
    return d.min(axis=-1)


def gap_profile(pose: np.ndarray, v: float, w: float, positions: np.ndarray, velocities: np.ndarray,
                radii: np.ndarray, radius: float, times: np.ndarray,
                growth: np.ndarray | None = None, predicted: np.ndarray | None = None) -> np.ndarray:
    """``gaps_along`` the arc of the robot driving ``(v, w)`` from ``pose``."""
    return gaps_along(arc_positions(pose, v, w, times), positions, velocities, radii, radius, times, growth,
                      predicted)


def predicted_gap(pose: np.ndarray, v: float, w: float, positions: np.ndarray, velocities: np.ndarray,
                  radii: np.ndarray, radius: float, times: np.ndarray,
                  growth: np.ndarray | None = None, predicted: np.ndarray | None = None) -> float:
    """Smallest disc-to-disc gap over ``times`` (``gap_profile``'s minimum; inf without any)."""
    return float(gap_profile(pose, v, w, positions, velocities, radii, radius, times, growth,
                             predicted).min())


#: Positions, velocities, radii, times → predicted positions ``(T, K, 2)`` (``CrowdPredictor``).
Predictor = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]

class CrowdPredictor:
    """Interaction-aware prediction (``navigation.evasion_interaction``): the moving tracks
    walk on as ORCA agents (pyrvo) among each other and the static map, each preferring its
    tracked velocity (the goal is unknown: straight on), so two people about to meet are
    predicted stepping round each other instead of through each other. The robot is not one
    of the agents: the people this is for do not see it. Tracks only, never ground truth. The
    walkers have the ORCA parameters the simulated crowd walks with
    (``plants.world.ORCA_AGENT_DEFAULTS``, ``ORCA_SPEEDUP``): the prediction assumes people avoid
    each other the way this project's crowd does, as CrowdNav's policies learn it of CrowdNav's
    ORCA humans.

    The pyrvo simulator is a scratch pad: its agents are cleared and loaded from the
    arguments on every call, so a prediction depends on its arguments alone."""

    def __init__(self, layout: Layout, dt: float = CHECK_DT) -> None:
        self._sim = pyrvo.RVOSimulator()
        self._sim.set_time_step(float(dt))
        self._sim.set_agent_defaults(*ORCA_AGENT_DEFAULTS)
        add_static_obstacles(self._sim, layout)
        self._dt = float(dt)

    def __call__(self, positions: np.ndarray, velocities: np.ndarray, radii: np.ndarray,
                 times: np.ndarray) -> np.ndarray:
        """Predicted positions ``(T, K, 2)`` at ``times`` (``times[0]`` = 0, spaced ``dt``)."""
        if len(times) > 1 and not np.allclose(np.diff(times), self._dt):
            raise ValueError(f"CrowdPredictor: times must be spaced {self._dt} s")
        sim = self._sim
        sim.clear_agents()
        out = np.zeros((len(times), len(positions), 2))
        out[0] = positions
        speed = np.hypot(velocities[:, 0], velocities[:, 1]) if len(velocities) else np.zeros(0)
        for k, (p, vel, r, s) in enumerate(zip(positions.tolist(), velocities.tolist(), radii.tolist(),
                                                speed.tolist(), strict=True)):
            sim.add_agent((p[0], p[1]))  # agent k: the simulator was cleared
            sim.set_agent_radius(k, r)
            sim.set_agent_max_speed(k, max(ORCA_SPEEDUP * s, 1e-3))
            sim.set_agent_velocity(k, (vel[0], vel[1]))
            sim.set_agent_pref_velocity(k, (vel[0], vel[1]))
        get = sim.get_agent_position
        for t in range(1, len(times)):
            sim.do_step()
            for k in range(len(positions)):
                q = get(k)
                out[t, k, 0], out[t, k, 1] = q.x, q.y
        return out


#: Seconds ahead an evasive candidate's driven path is checked against the scan's returns,
#: and the clearance (m) it must keep from them (or, already closer, get no closer).
STATIC_HORIZON, STATIC_MARGIN = 1.0, 0.03


def driven_paths(pose: np.ndarray, velocity: tuple[float, float] | None, times: np.ndarray,
                 motor_limits: tuple[float, float], w_max: float, v_cmd: np.ndarray,
                 w_cmd: np.ndarray | None = None, headings: np.ndarray | None = None,
                 gain: float = HEADING_GAIN) -> tuple[np.ndarray, np.ndarray]:
    """Positions ``(C, T, 2)`` the robot drives from ``pose`` at its current ``velocity``
    ``(v, w)`` under C commands, its speed changing by at most ``a · Δt`` and its turn rate
    by ``α · Δt`` per step (``motor_limits = (a, α)``, the plant's ``robot.a_motor`` and
    ``robot.alpha_motor``), and each motion's first command ``(C, 2)``.

    The commands are fixed ``(v_cmd, w_cmd)`` or, with ``headings``, "turn away, then go"
    (which a single arc, a circle, cannot be): ``w = clip(gain · error, ±w_max)``,
    ``v = v_cmd · max(cos error, 0)`` (no driving while facing away). A robot still turning
    one way does not follow the arc of a command to turn the other way: this is the path it
    will drive. ``velocity=None`` starts each motion at its own first command, and infinite
    ``motor_limits`` give the ideal response."""
    n = len(v_cmd)
    x, y, th = np.full(n, float(pose[0])), np.full(n, float(pose[1])), np.full(n, float(pose[2]))
    v, w = (np.zeros(n), np.zeros(n)) if velocity is None else (np.full(n, float(velocity[0])),
                                                                  np.full(n, float(velocity[1])))
    a_max, alpha_max = float(motor_limits[0]), float(motor_limits[1])
    out = np.zeros((n, len(times), 2))
    first = np.zeros((n, 2))
    for k in range(len(times)):
        out[:, k, 0], out[:, k, 1] = x, y
        if headings is None:
            vt, wt = v_cmd, w_cmd
        else:
            err = np.arctan2(np.sin(headings - th), np.cos(headings - th))
            wt, vt = np.clip(gain * err, -w_max, w_max), v_cmd * np.maximum(np.cos(err), 0.0)
        if k == 0:
            first[:, 0], first[:, 1] = vt, wt
            if velocity is None:
                v, w = np.array(vt, dtype=float), np.array(wt, dtype=float)
        if k + 1 < len(times):
            dt = times[k + 1] - times[k]
            v1 = v + np.clip(vt - v, -a_max * dt, a_max * dt)
            w1 = w + np.clip(wt - w, -alpha_max * dt, alpha_max * dt)
            vm, wm = 0.5 * (v + v1), 0.5 * (w + w1)
            x, y = x + vm * dt * np.cos(th + 0.5 * wm * dt), y + vm * dt * np.sin(th + 0.5 * wm * dt)
            th, v, w = th + wm * dt, v1, w1
    return out, first


def evasive_command(v: float, w: float, pose: np.ndarray, positions: np.ndarray, velocities: np.ndarray,
                    radii: np.ndarray, radius: float, scan: np.ndarray, angles: np.ndarray, range_max: float,
                    v_limits: tuple[float, float], w_max: float, horizon: float = 2.0,
                    margin: float = 0.15, growth: np.ndarray | None = None,
                    previous_turn: float = 0.0, velocity: tuple[float, float] | None = None,
                    motor_limits: tuple[float, float] = (2.0, 4.0),
                    map_clearance: Callable[[np.ndarray], np.ndarray] | None = None,
                    previous_v: float = 0.0, keep_footprint: bool = False,
                    predict: Predictor | None = None) -> tuple[float, float, bool]:
    """``(v', w', threat)``: the command, or the evasive one where the command is a threat.

    Candidates: arcs — the command's speed, half of it, stopped, backing at
    ``v_limits[0]``, full and half forward speed ``v_limits[1]`` (escaping ahead of someone
    who comes from behind), each with the command's turn, ±0.8 rad/s from it, ±``w_max``
    and none — and escapes: turn toward each of ``ESCAPE_HEADINGS`` and drive off at full
    or half speed or back away (``driven_paths``). Each candidate's command of this tick
    is governed by the scan (``safe_velocity``, reversing checked); an escape whose command
    the scan would cut is dropped (its rollout would not hold). The best keeps contact
    furthest off (no predicted contact within the horizon first; a contact later rather
    than sooner leaves more ticks to act), then scores highest: its predicted gap, capped
    at ``margin + GAP_CAP``, less ``TURN_COST`` · |Δw| and ``SPEED_COST`` · |Δv|, less
    ``SWITCH_COST`` where it turns against ``previous_turn`` (the last tick's evasive turn
    rate, 0 when none); a candidate driving against ``previous_v`` (the last tick's evasive
    speed, 0 when none) counts its first contact ``REVERSAL_TIME`` sooner. ``growth``
    widens the predicted discs as in ``gaps_along``.
    Every candidate is rolled out as the robot will drive it from its current ``velocity``
    (``driven_paths``, within ``motor_limits``); without a ``velocity``, as an ideal
    response to the command. With
    ``map_clearance`` (points ``(N, 2)`` to their distance from the static map,
    ``Layout.static_clearance``) a candidate whose driven path comes within
    ``STATIC_MARGIN`` of the map's walls and furniture over the first ``STATIC_HORIZON``
    seconds is dropped, unless it gets no closer than the robot is now. (The scan check of
    each first command stays; the map check covers what the robot does after it, which the
    scan cannot tell apart from the people it is evading.) With ``predict`` (positions,
    velocities, radii, times → positions ``(T, K, 2)``, ``CrowdPredictor``) the objects
    follow its prediction instead of their constant velocity.
    Non-finite inputs pass the command through (the arbiter and the governor handle them).
    """
    if not (math.isfinite(v) and math.isfinite(w) and np.all(np.isfinite(pose[:3]))):
        return v, w, False
    growth = np.zeros(len(positions)) if growth is None else np.asarray(growth, dtype=float)
    ok = (np.isfinite(positions).all(axis=1) & np.isfinite(velocities).all(axis=1) & np.isfinite(radii)
          & np.isfinite(growth))
    positions, velocities, radii, growth = positions[ok], velocities[ok], radii[ok], growth[ok]
    times = np.arange(0.0, horizon + 1e-9, CHECK_DT)
    predicted = predict(positions, velocities, radii, times) if predict and len(positions) else None
    if predicted_gap(pose, v, w, positions, velocities, radii, radius, times, growth, predicted) >= margin:
        return v, w, False
    v_lo, v_hi = float(v_limits[0]), float(v_limits[1])
    commands, paths = [], []
    for vc in dict.fromkeys((v, 0.5 * v, 0.0, v_lo, v_hi, 0.5 * v_hi)):
        for wc in dict.fromkeys((w, w + 0.8, w - 0.8, w_max, -w_max, 0.0)):
            wc = float(np.clip(wc, -w_max, w_max))
            vs, ws = safe_velocity(float(vc), wc, scan, angles, radius, range_max, turn_offsets=(),
                                   guard_reverse=True, keep_footprint=keep_footprint)
            if math.isfinite(vs) and math.isfinite(ws):
                commands.append((float(vs), float(ws)))
    speeds = np.tile(np.array([v_hi, 0.5 * v_hi, v_lo]), len(ESCAPE_HEADINGS))
    heads = float(pose[2]) + np.repeat(ESCAPE_HEADINGS, 3)
    if velocity is None or not all(math.isfinite(float(x)) for x in velocity):
        velocity, motor_limits = None, (math.inf, math.inf)
    arcs = np.array(commands).reshape(-1, 2)
    paths = list(driven_paths(pose, velocity, times, motor_limits, w_max, arcs[:, 0], arcs[:, 1])[0])
    escape, first = driven_paths(pose, velocity, times, motor_limits, w_max, speeds, headings=heads)
    for path, (ve, we) in zip(escape, first, strict=True):
        vs, ws = safe_velocity(float(ve), float(we), scan, angles, radius, range_max, turn_offsets=(),
                               guard_reverse=True, keep_footprint=keep_footprint)
        if math.isfinite(vs) and abs(vs - ve) < 1e-9 and ws == we:
            commands.append((float(ve), float(we)))
            paths.append(path)
    if commands and map_clearance is not None:
        steps = int(round(STATIC_HORIZON / CHECK_DT)) + 1
        head = np.stack(paths)[:, :steps]
        clear = map_clearance(head.reshape(-1, 2)).reshape(head.shape[:2]).min(axis=1) - radius
        now = float(map_clearance(np.asarray(pose[:2], dtype=float).reshape(1, 2))[0]) - radius
        keep = (clear >= STATIC_MARGIN) | (clear >= now - 1e-6)
        commands = [c for c, k in zip(commands, keep, strict=True) if k]
        paths = [p for p, k in zip(paths, keep, strict=True) if k]
    if not commands:
        return v, w, True
    profiles = gaps_along(np.stack(paths), positions, velocities, radii, radius, times, growth,
                          predicted)  # (C, T)
    best, best_key = (v, w), (-math.inf, -math.inf)
    for (vs, ws), profile in zip(commands, profiles, strict=True):
        contact = np.flatnonzero(profile < 0.0)
        first_contact = float(times[contact[0]]) if len(contact) else math.inf
        switch = SWITCH_COST if ws * previous_turn < 0.0 else 0.0
        cost = TURN_COST * abs(ws - w) + SPEED_COST * abs(vs - v) + switch
        reversal = REVERSAL_TIME if vs * previous_v < 0.0 else 0.0
        key = (min(first_contact, horizon + CHECK_DT) - reversal,
               min(float(profile.min()), margin + GAP_CAP) - cost)
        if key[0] > best_key[0] or (key[0] == best_key[0] and key[1] > best_key[1] + 1e-12):
            best, best_key = (vs, ws), key
    return best[0], best[1], True


def moving_tracks(tracks: Tracks) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Positions, velocities ``(K, 2)``, radii ``(K,)`` and velocity σ ``(K,)`` (the larger
    axis's) of the dynamic tracks."""
    if len(tracks) == 0:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), np.zeros(0)
    m = tracks.types == DYNAMIC
    cov = tracks.covariances[m]
    sigma = np.sqrt(np.maximum(np.maximum(cov[:, 2, 2], cov[:, 3, 3]), 0.0))
    return tracks.positions[m].reshape(-1, 2), tracks.velocities[m].reshape(-1, 2), \
        tracks.sizes[m].reshape(-1, tracks.sizes.shape[-1]).max(axis=1), sigma


#: A LiDAR-only track moves when its speed exceeds this (m/s) and twice its velocity σ.
MIN_SCAN_SPEED = 0.2
#: Metres beyond a detected moving track's size within which a LiDAR-only track is that one.
SAME_OBJECT_GAP = 0.3


def scan_movers(scan_tracks: Tracks, tracks: Tracks, min_speed: float = MIN_SCAN_SPEED,
                same_gap: float = SAME_OBJECT_GAP) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``moving_tracks`` of the LiDAR-only tracks that
    move (speed above ``min_speed`` and above twice the σ of their velocity along it) and
    are not within a detected moving track's size + ``same_gap`` of one of ``tracks``."""
    pos, vel, radii, sig = moving_tracks(scan_tracks)
    if len(pos) == 0:
        return pos, vel, radii, sig
    cov = scan_tracks.covariances[scan_tracks.types == DYNAMIC]
    speed = np.hypot(vel[:, 0], vel[:, 1])
    u = vel / np.maximum(speed, 1e-12)[:, None]
    # Variance of the velocity along its own direction: uᵀ Σ_v u.
    var = (u[:, 0] ** 2 * cov[:, 2, 2] + 2 * u[:, 0] * u[:, 1] * cov[:, 2, 3] + u[:, 1] ** 2 * cov[:, 3, 3])
    keep = (speed > min_speed) & (speed > 2.0 * np.sqrt(np.maximum(var, 0.0)))
    dpos, _, dradii, _ = moving_tracks(tracks)
    if len(dpos) and keep.any():
        gap = np.hypot(pos[:, None, 0] - dpos[None, :, 0], pos[:, None, 1] - dpos[None, :, 1])
        keep &= ~(gap < dradii[None, :] + same_gap).any(axis=1)
    return pos[keep], vel[keep], radii[keep], sig[keep]


class EvasionGuard(LeafSystem):
    """``evasive_command`` on the method's command each tick, each object's predicted disc
    widened by ``uncertainty`` σ of its tracked velocity per second ahead, and by
    ``restart_growth`` where it moves slower than a walking pace; with ``turn_deg`` each is
    also predicted turned by ± that angle (``turned_predictions``), with ``turn_within``
    only those within that many metres (``near_objects``); with ``interaction`` they walk as
    ``CrowdPredictor`` predicts them instead. Direct feedthrough.

    Input ports:
        velocity_reference: ``[v, w]``.
        pose_estimate: ``[x, y, theta]``.
        tracks: the robot's ``Tracks``.
        scan: LiDAR ranges.
        scan_tracks: (optional) ``Tracks`` of LiDAR-only objects (``scan_movers``).
        velocity_estimate: (optional) ``[v, w]``, the robot's velocity now: candidates are
            checked along the paths it will drive from it (``driven_paths``); without it,
            from the command of the tick before.
    Output ports:
        velocity_reference: ``[v, w]``.
        threat: ``[1 while a threat was evaded at the last tick, else 0, threat ticks]``
            (state: it can hold a policy off the wheels without a loop, ``StallGate``).
    """

    def __init__(self, cfg: ScenarioConfig, horizon: float = 2.0, margin: float = 0.15,
                 uncertainty: float = 1.0, layout: Layout | None = None, restart: float = 0.0,
                 turn_deg: float = 0.0, turn_within: float = 0.0, interaction: bool = False) -> None:
        super().__init__()
        if interaction and (layout is None or turn_deg):
            raise ValueError("EvasionGuard: the interaction-aware prediction needs the layout and turn_deg 0")
        self._predict = CrowdPredictor(layout) if interaction else None
        # The static map the driven paths must keep off (``evasive_command``'s map_clearance).
        self._map_clearance = layout.static_clearance if layout is not None else None
        if not (horizon >= CHECK_DT and margin >= 0 and uncertainty >= 0 and restart >= 0
                and 0 <= turn_deg <= 180 and turn_within >= 0):
            raise ValueError(f"EvasionGuard: horizon must be >= {CHECK_DT} s, margin, uncertainty, "
                             f"restart and turn_within >= 0, turn_deg in [0, 180]")
        self._turn_deg, self._turn_within = float(turn_deg), float(turn_within)
        self._uncertainty = float(uncertainty)
        self._restart = float(restart)
        robot = cfg.robot
        self._keep_footprint = bool(cfg.navigation.keep_footprint)  # the governor's rule
        self._radius, self._w_max = float(robot.radius), float(robot.w_max)
        self._v_limits = (float(robot.v_min), float(robot.v_max))
        self._angles = beam_angles(cfg.sensors.lidar)
        self._range_max = float(cfg.sensors.lidar.range_max)
        self._horizon, self._margin = float(horizon), float(margin)
        self._ref = self.DeclareVectorInputPort("velocity_reference", 2)
        self._pose = self.DeclareVectorInputPort("pose_estimate", 3)
        self._tracks = self.DeclareAbstractInputPort("tracks", AbstractValue.Make(Tracks.empty()))
        self._scan = self.DeclareVectorInputPort("scan", cfg.sensors.lidar.beams)
        self._scan_tracks = self.DeclareAbstractInputPort("scan_tracks", AbstractValue.Make(Tracks.empty()))
        self._velocity = self.DeclareVectorInputPort("velocity_estimate", 2)
        self._motor_limits = (float(robot.a_motor), float(robot.alpha_motor))
        self._dt = float(cfg.control_period_s)
        # [tick of the last update, threat at it, threat ticks, its evasive turn rate, its v', w']
        self._state = self.DeclareDiscreteState(np.array([-1.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
        # (v', w', threat) of this tick, once for the output and the update alike.
        self._decision = self.DeclareCacheEntry(
            "evasive command of this tick",
            ValueProducer(allocate=lambda: AbstractValue.Make(np.zeros(3)), calc=self._calc_decision),
            {self.all_sources_ticket()},
        )
        self._out = self.DeclareVectorOutputPort("velocity_reference", 2, self._calc,
                                                 prerequisites_of_calc={self._decision.ticket()})
        self.DeclareVectorOutputPort("threat", 2, self._calc_threat, {self.xd_ticket()})
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)

    @timed("evasion")
    def _calc_decision(self, context: Context, value: AbstractValue) -> None:
        tick, threat, _, turn, v_out, w_out = context.get_discrete_state(self._state).get_value()
        if int(tick) == tick_of(context.get_time(), self._dt):
            # This tick's update is stored: what it decided, not a second decision taken with
            # its own turn as "the tick before".
            value.set_value(np.array([v_out, w_out, threat]))
            return
        v, w = (float(x) for x in self._ref.Eval(context))
        tracks = self._tracks.Eval(context)
        pos, vel, radii, sig = moving_tracks(tracks)
        if self._scan_tracks.HasValue(context):
            spos, svel, sradii, ssig = scan_movers(self._scan_tracks.Eval(context), tracks)
            if len(spos):
                pos, vel = np.vstack([pos, spos]), np.vstack([vel, svel])
                radii, sig = np.concatenate([radii, sradii]), np.concatenate([sig, ssig])
        growth = self._uncertainty * sig
        if self._restart > 0.0:
            growth = growth + restart_growth(vel, self._restart)
        pose = np.asarray(self._pose.Eval(context), dtype=float)
        near = near_objects(pose, pos, radii, self._radius, self._turn_within) if self._turn_deg else None
        pos, vel, radii, growth = turned_predictions(pos, vel, radii, growth, self._turn_deg, near)
        v2, w2, now = evasive_command(
            v, w, pose, pos, vel, radii, self._radius,
            np.asarray(self._scan.Eval(context), dtype=float), self._angles, self._range_max, self._v_limits,
            self._w_max, self._horizon, self._margin, growth, float(turn) if threat else 0.0,
            self._velocity_now(context, v_out, w_out), self._motor_limits, self._map_clearance,
            float(v_out) if threat else 0.0, self._keep_footprint, self._predict)
        value.set_value(np.array([v2, w2, float(now)]))

    def _velocity_now(self, context: Context, v_out: float, w_out: float) -> tuple[float, float]:
        """The EKF's velocity estimate where connected, else the command of the tick before."""
        if self._velocity.HasValue(context):
            v, w = (float(x) for x in self._velocity.Eval(context))
            return v, w
        return float(v_out), float(w_out)

    def _calc(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._decision.Eval(context)[:2])

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        v, w, threat = self._decision.Eval(context)
        count = context.get_discrete_state(self._state).get_value()[2]
        # The side of the evasion: the last non-zero evasive turn while the threat lasts (a
        # tick of driving straight between two turns does not reset it).
        old = context.get_discrete_state(self._state).get_value()
        turn = (w if w != 0.0 else (old[3] if old[1] else 0.0)) if threat else 0.0
        discrete_state.set_value(self._state, [float(tick_of(context.get_time(), self._dt)), threat,
                                               count + threat, turn, v, w])

    def _calc_threat(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(context.get_discrete_state(self._state).get_value()[1:3])

    def threat_ticks(self, context: Context) -> int:
        """Ticks at which a threat was evaded so far."""
        return int(context.get_discrete_state(self._state).get_value()[2])


__all__ = ["ESCAPE_HEADINGS", "MIN_SCAN_SPEED", "REVERSAL_TIME", "SAME_OBJECT_GAP",
           "SWITCH_COST", "WALK_SPEED", "CrowdPredictor", "EvasionGuard", "Predictor", "driven_paths",
           "evasive_command", "gap_profile", "gaps_along", "moving_tracks", "near_objects", "predicted_gap",
           "restart_growth", "scan_movers", "turned_predictions"]
