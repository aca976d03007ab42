"""The fast-loop rewrites of the speed governor, the PID and the arbiter, held bit for bit
to copies of the numpy code they replaced (kept below as it was): on inputs recorded from a
classical episode and on random and edge-case ones (NaN, ±inf, ±0, empty arrays, other
dtypes). Results must match in value bits, type, dtype and shape, and raise where the old
code raised."""

from __future__ import annotations

import itertools
import struct
import warnings
from dataclasses import replace

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from orr_drake._kernels import clip_scalar_bounds
from orr_drake.config import LidarConfig, RobotConfig, load_scenario
from orr_drake.controllers import arbiter as arb_mod
from orr_drake.controllers import pid as pid_mod
from orr_drake.controllers import safety
from orr_drake.controllers.arbiter import Arbiter, StallGate, use_fallback
from orr_drake.controllers.pid import PidGains, PidTracker, pid_command
from orr_drake.controllers.safety import SpeedGovernor, safe_velocity
from orr_drake.diagram import build_navigation_diagram
from orr_drake.reasoning.pipeline import empty_graph
from orr_drake.systems.lidar import beam_angles, fill_invalid_beams, simulate_scan

# ---------------------------------------------------------------- the replaced code, as it was


def old_arc_free_length(v, w, pts, radius, horizon, steps):
    s = np.linspace(0.0, v * horizon, steps)
    if abs(w) > 1e-6:
        r = v / w
        th = s / r
        arc = np.column_stack([r * np.sin(th), r * (1.0 - np.cos(th))])
    else:
        arc = np.column_stack([s, np.zeros_like(s)])
    d2 = ((arc[:, None, :] - pts[None, :, :]) ** 2).sum(axis=2).min(axis=1)
    hit = np.flatnonzero(d2 < radius * radius)
    if len(hit) == 0:
        return float(s[-1])
    return float(s[hit[0]] - (s[1] - s[0] if hit[0] > 0 else 0.0))


def old_safe_velocity(v, w, scan, angles, radius, range_max, margin=0.03, horizon=1.5, a_brake=1.0,
                      steps=16, w_max=1.5, turn_offsets=(0.3, 0.6, 1.0), guard_reverse=False):
    # The reference of the default path only (navigation.reverse_guard off).
    assert not guard_reverse
    if not (np.isfinite(v) and np.isfinite(w)):
        return float("nan"), float("nan")
    blind = bool(np.isnan(scan).any())
    if blind:
        scan = fill_invalid_beams(scan, angles, blocked_range=radius + margin + 1e-6)
    if v < 0.0 and blind:
        back, w_back = old_safe_velocity(-v, -w, scan, np.pi - angles, radius, range_max, margin, horizon,
                                         a_brake, steps, w_max, ())
        return -back, -w_back
    if v <= 0.0:
        return float(v), float(w)
    ok = np.isfinite(scan) & (scan < range_max - 1e-6)
    if not np.any(ok):
        return float(v), float(w)
    pts = np.column_stack([scan[ok] * np.cos(angles[ok]), scan[ok] * np.sin(angles[ok])])
    foot = radius + margin
    reach = v * horizon + foot
    pts = pts[np.einsum("ij,ij->i", pts, pts) < reach * reach]
    if len(pts) == 0:
        return float(v), float(w)

    def speed_on(wc):
        free = old_arc_free_length(v, wc, pts, foot, horizon, steps)
        return min(v, float(np.sqrt(2.0 * a_brake * max(free, 0.0))))

    best_v, best_w = speed_on(w), float(w)
    if best_v >= 0.9 * v:
        return best_v, best_w
    best_score = best_v
    for off in turn_offsets:
        for wc in (w + off, w - off):
            wc = float(np.clip(wc, -w_max, w_max))
            vc = speed_on(wc)
            score = vc - 0.3 * v * off
            if score > best_score + 1e-9:
                best_score, best_v, best_w = score, vc, wc
    return best_v, best_w


def old_pid_command(reference, measured, integral, prev_measured, kp, gains, lo, hi, dt, first):
    ref = np.clip(np.where(np.isfinite(reference), reference, 0.0), lo, hi)
    y = np.where(np.isfinite(measured), measured, ref)
    e = ref - y
    dy = np.zeros(2) if first else (y - prev_measured) / dt
    gain = dt * gains.bandwidth
    near = np.abs(e) < gains.integral_band
    new_integral = np.clip(integral + near * e * dt, -gains.integral_limit, gains.integral_limit)
    raw = y + gain * (kp * e + gains.ki * new_integral) - gains.kd * dy
    winding = ((raw > hi) & (e > 0)) | ((raw < lo) & (e < 0))
    new_integral = np.where(winding, integral, new_integral)
    u = np.clip(y + gain * (kp * e + gains.ki * new_integral) - gains.kd * dy, lo, hi)
    return u, new_integral


def old_pid_step(tracker, x, ref, meas):
    """The old ``PidTracker._step``: command, and the state its update stored."""
    y = np.asarray(meas, dtype=float)
    u, integral = old_pid_command(np.asarray(ref, dtype=float), y, x[:2], x[2:4], tracker._kp,
                                  tracker._gains, tracker._lo, tracker._hi, tracker._dt, x[4] < 0.5)
    return u, np.concatenate([integral, np.where(np.isfinite(y), y, 0.0), [1.0]])


def old_use_fallback(policy, confidence, tau_c, v_limits, w_limits, available=True):
    if policy is None or not available:
        return True
    policy = np.asarray(policy, dtype=float)
    if policy.shape != (2,) or not np.all(np.isfinite(policy)):
        return True
    tol = 1e-9
    if not (v_limits[0] - tol <= policy[0] <= v_limits[1] + tol
            and w_limits[0] - tol <= policy[1] <= w_limits[1] + tol):
        return True
    return confidence is None or not np.isfinite(confidence) or confidence < tau_c


def old_stall_next(gate, state, t, pose):
    ax, ay, t0, until = state
    p = np.asarray(pose, dtype=float)
    if not np.all(np.isfinite(p[:2])):
        return np.array([ax, ay, t0, until])
    if t0 < 0 or np.hypot(p[0] - ax, p[1] - ay) > gate._motion:
        return np.array([p[0], p[1], t, until])
    if t - t0 >= gate._stuck:
        return np.array([p[0], p[1], t + gate._hold, t + gate._hold])
    return np.array([ax, ay, t0, until])


# ---------------------------------------------------------------- comparison helpers


def same(a, b) -> bool:
    """Equal bits, types, dtypes and shapes (NaNs included, payload and sign too)."""
    if isinstance(a, tuple | list):
        return type(a) is type(b) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, np.ndarray):
        return (type(b) is np.ndarray and a.dtype == b.dtype and a.shape == b.shape
                and a.tobytes() == b.tobytes())
    if isinstance(a, float | np.floating):
        return type(a) is type(b) and np.asarray(a).tobytes() == np.asarray(b).tobytes()
    return type(a) is type(b) and a == b


def outcome(f, *args, **kwargs):
    """``f``'s result, or the type of what it raised (warnings silenced, as both warn alike)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            return f(*args, **kwargs)
        except Exception as exc:  # noqa: BLE001 - the same exception type is the contract
            return type(exc)


def check(new, old, *args, **kwargs):
    a, b = outcome(new, *args, **kwargs), outcome(old, *args, **kwargs)
    assert same(a, b), (args, kwargs, a, b)


NAN2 = struct.unpack("d", bytes.fromhex("0100000000f8ff7f"))[0]  # a NaN with another payload
SPECIALS = [-np.inf, -1.5, -1e-300, -0.0, 0.0, 1e-300, 0.7, 1.5, np.inf, np.nan, NAN2, -np.nan]
CFG = LidarConfig(beams=360, range_max=10.0, sigma=0.0)
ANGLES = beam_angles(CFG)


def special_or(rng, value, p=0.1):
    return float(rng.choice(SPECIALS)) if rng.uniform() < p else value


# ---------------------------------------------------------------- recorded inputs


@pytest.fixture(scope="module")
def recorded():
    """Inputs of ``safe_velocity``, ``_arc_free_length`` and ``PidTracker`` in the first 6 s
    of a classical episode (indoor_dynamic, seed 92)."""
    rec = {"safe": [], "arc": [], "pid": []}
    safe_fn, arc_fn, step_fn = safety.safe_velocity, safety._arc_free_length, PidTracker._step

    def copy(args):
        return tuple(np.array(a, copy=True) if isinstance(a, np.ndarray) else a for a in args)

    def safe_rec(*args, **kwargs):
        # The old reference predates keep_footprint; off, it is the old behaviour.
        rec["safe"].append((copy(args), {k: v for k, v in kwargs.items()
                                         if not (k == "keep_footprint" and v is False)}))
        return safe_fn(*args, **kwargs)

    def arc_rec(*args):
        rec["arc"].append(copy(args))
        return arc_fn(*args)

    def step_rec(self, context):
        rec["pid"].append((self, context.get_discrete_state(self._state).get_value().copy(),
                           self._ref.Eval(context).copy(), self._meas.Eval(context).copy()))
        return step_fn(self, context)

    mp = pytest.MonkeyPatch()
    mp.setattr(safety, "safe_velocity", safe_rec)
    mp.setattr(safety, "_arc_free_length", arc_rec)
    mp.setattr(PidTracker, "_step", step_rec)
    try:
        # The old reference covers the governor without the reverse guard (which the
        # recovery also uses): both off here.
        cfg = load_scenario("indoor_dynamic",
                            {"navigation.reverse_guard": False, "navigation.recovery": False})
        nav = build_navigation_diagram(cfg, method="classical", seed=92)
        sim = Simulator(nav.diagram)
        sim.Initialize()
        sim.AdvanceTo(6.0)
    finally:
        mp.undo()
    assert len(rec["safe"]) > 100 and len(rec["arc"]) > 50 and len(rec["pid"]) > 200
    return rec


def test_recorded_governor_calls_match(recorded) -> None:
    for args, kwargs in recorded["safe"]:
        check(safe_velocity, old_safe_velocity, *args, **kwargs)
    for args in recorded["arc"]:
        check(safety._arc_free_length, old_arc_free_length, *args)
        check(safety._arc_free_length_nb, safety._arc_free_length_reference, *args)


def test_recorded_pid_steps_match(recorded) -> None:
    for tracker, x, ref, meas in recorded["pid"]:
        ctx = tracker.CreateDefaultContext()
        ctx.SetDiscreteState(x)
        tracker.GetInputPort("velocity_reference").FixValue(ctx, ref)
        tracker.GetInputPort("velocity_estimate").FixValue(ctx, meas)
        u_old, x_old = old_pid_step(tracker, x, ref, meas)
        assert same(tracker.GetOutputPort("command").Eval(ctx), u_old)
        assert same(tracker.EvalUniquePeriodicDiscreteUpdate(ctx).get_vector(0).get_value(), x_old)
        args = (ref, meas, x[:2], x[2:4], tracker._kp, tracker._gains, tracker._lo, tracker._hi,
                tracker._dt, x[4] < 0.5)
        check(pid_command, old_pid_command, *args)


# ---------------------------------------------------------------- scalar clip


def test_scalar_clips_match_numpy_on_special_values() -> None:
    for x, lo, hi in itertools.product(SPECIALS, repeat=3):
        want = np.clip(x, lo, hi)  # constant bounds: numpy's loop for them
        for f in (clip_scalar_bounds,):
            assert same(np.float64(f(x, lo, hi)), want), (x, lo, hi)
        assert same(np.float64(clip_scalar_bounds(x, lo, hi)),
                    np.clip(np.array([x, 0.3]), lo, hi)[0]), (x, lo, hi)
        want = np.clip(np.array([0.3, x]), np.array([-1.0, lo]), np.array([1.0, hi]))[1]
        assert same(np.float64(pid_mod._clip_array_bounds(x, lo, hi)), want), (x, lo, hi)


# ---------------------------------------------------------------- the speed governor


def random_points(rng, n):
    pts = rng.uniform(-3.0, 3.0, (n, 2))
    if n and rng.uniform() < 0.15:
        pts.flat[rng.integers(0, pts.size, rng.integers(1, 3))] = rng.choice(SPECIALS)
    return pts


def test_arc_free_length_matches_on_random_and_edge_inputs() -> None:
    rng = np.random.default_rng(7)
    for k in range(2500):
        v = special_or(rng, float(rng.choice([rng.uniform(0.0, 1.2), 1e-320, 0.0, -0.4, 1e308])), 0.05)
        w = special_or(rng, float(rng.choice([rng.uniform(-2.0, 2.0), 0.0, 1e-6, -1e-7, 2e-6, 1e300])), 0.05)
        n = int(rng.choice([0, 1, 3, 40, 180]))
        pts = random_points(rng, n)
        radius = special_or(rng, float(rng.choice([0.28, 0.5, 1e-3, 3.0])), 0.05)
        horizon = float(rng.choice([1.5, 1.5, 0.0, 1e-300, 4.0]))
        steps = int(rng.choice([16, 16, 2, 3, 5, 1, 0]))
        check(safety._arc_free_length, old_arc_free_length, v, w, pts, radius, horizon, steps)
        if k % 50 == 0:  # other types take the numpy path, unchanged
            with np.errstate(over="ignore"):
                v32, pts32 = np.float32(v), pts.astype(np.float32)
            check(safety._arc_free_length, old_arc_free_length, v32, w, pts32, radius, horizon,
                  np.int64(steps))


def random_scan(rng):
    boxes = [[*rng.uniform(-4, 4, 2), 0.0, 0.0] for _ in range(rng.integers(0, 4))]
    boxes = [[x, y, x + rng.uniform(0.1, 2.0), y + rng.uniform(0.1, 2.0)] for x, y, _, _ in boxes]
    circles = [[*rng.uniform(-3, 3, 2), rng.uniform(0.05, 0.5)] for _ in range(rng.integers(0, 5))]
    scan = simulate_scan(np.array([0.0, 0.0, 0.0]), CFG, None, np.array(boxes, dtype=float).reshape(-1, 4),
                         np.array(circles, dtype=float).reshape(-1, 3))
    kind = rng.integers(0, 8)
    if kind == 0:  # stray dropouts
        scan[rng.integers(0, 360, rng.integers(1, 6))] = np.nan
    elif kind == 1:  # a blind sector (maybe wrapping past beam 0)
        start = rng.integers(0, 360)
        scan[(start + np.arange(rng.integers(6, 120))) % 360] = np.nan
    elif kind == 2:
        scan[:] = np.nan
    elif kind == 3:  # odd readings: ±inf, negative, tiny and huge ranges
        idx = rng.integers(0, 360, 8)
        scan[idx] = rng.choice([np.inf, -np.inf, -0.5, 0.0, -0.0, 1e-160, 1e200, 9.9999995], 8)
    elif kind == 4:
        scan[:] = rng.uniform(0.2, 2.0, 360)
    return scan


def test_returns_within_matches_its_reference() -> None:
    rng = np.random.default_rng(3)
    for _ in range(600):
        scan = random_scan(rng)
        scan = np.where(np.isnan(scan), rng.uniform(0.0, 3.0), scan)
        reach = float(rng.choice([rng.uniform(0.0, 2.5), 0.0, 1e-155, np.inf, np.nan, 1e200]))
        range_max = float(rng.choice([10.0, 10.0, 1.0, np.inf]))
        a = safety._returns_within(scan, ANGLES, range_max, reach)
        b = safety._returns_within_reference(scan, ANGLES, range_max, reach)
        assert same(a, b), (reach, range_max)


OFFSETS = [(0.3, 0.6, 1.0), (), (0.2,), (np.inf, 0.5)]


def test_safe_velocity_matches_on_random_scans() -> None:
    rng = np.random.default_rng(11)
    for k in range(1500):
        scan = random_scan(rng)
        v = float(rng.choice([rng.uniform(0.0, 1.2), rng.uniform(-0.3, 0.0), 0.0, 1.0]))
        v = special_or(rng, v, 0.03)
        w = special_or(rng, float(rng.choice([rng.uniform(-1.5, 1.5), 0.0, 1e-7])), 0.03)
        kwargs = {}
        if rng.uniform() < 0.3:
            kwargs = {"margin": float(rng.choice([0.0, 0.03, 0.1])),
                      "horizon": float(rng.choice([0.5, 1.5, 3.0])),
                      "a_brake": float(rng.choice([0.3, 1.0, -1.0, np.nan, np.inf])),
                      "steps": int(rng.choice([2, 8, 16, 30])),
                      "w_max": float(rng.choice([0.5, 1.5, np.nan])),
                      "turn_offsets": OFFSETS[rng.integers(0, len(OFFSETS))]}
        radius = float(rng.choice([0.25, 0.25, 0.4, 0.0]))
        check(safe_velocity, old_safe_velocity, v, w, scan, ANGLES, radius, CFG.range_max, **kwargs)
        if k % 100 == 0:  # numpy scalars and other dtypes take the numpy paths, unchanged
            with np.errstate(over="ignore"):
                w32, scan32 = np.float32(w), scan.astype(np.float32)
            check(safe_velocity, old_safe_velocity, np.float64(v), w32, scan32, ANGLES, np.float32(radius),
                  np.float32(CFG.range_max), **kwargs)
            check(safe_velocity, old_safe_velocity, v, w, list(scan), ANGLES, radius, 10)


def test_speed_governor_system_matches() -> None:
    rng = np.random.default_rng(5)
    gov = SpeedGovernor(CFG, 0.25)
    port = gov.GetOutputPort("velocity_reference")
    for _ in range(150):
        ctx = gov.CreateDefaultContext()
        v, w = rng.uniform(-0.3, 1.2), rng.uniform(-1.5, 1.5)
        scan = random_scan(rng)
        gov.GetInputPort("velocity_reference").FixValue(ctx, [v, w])
        gov.GetInputPort("scan").FixValue(ctx, scan)
        want = np.array(old_safe_velocity(v, w, scan, ANGLES, 0.25, CFG.range_max))
        assert same(np.asarray(port.Eval(ctx)), want)


# ---------------------------------------------------------------- the PID


def random_pair(rng, p_special=0.15):
    return np.array([special_or(rng, rng.uniform(-1.6, 1.6), p_special) for _ in range(2)])


def test_pid_command_matches_on_random_and_edge_inputs() -> None:
    rng = np.random.default_rng(13)
    lo_hi = [(np.array([-0.3, -1.5]), np.array([1.0, 1.5])), (np.array([0.0, -0.0]), np.array([-0.0, 0.0]))]
    for k in range(4000):
        lo, hi = lo_hi[0] if rng.uniform() < 0.9 else (random_pair(rng, 0.3), random_pair(rng, 0.3))
        if rng.uniform() < 0.05:
            lo, hi = lo_hi[1]
        gains = PidGains(kp=None, bandwidth=float(rng.choice([4.0, 4.0, 10.0])),
                         ki=float(rng.choice([0.5, 0.0, 50.0])),
                         kd=float(rng.choice([0.0, 0.0, 0.1, -0.2])),
                         integral_limit=special_or(rng, float(rng.choice([0.3, 0.01])), 0.05),
                         integral_band=special_or(rng, float(rng.choice([0.05, 1.0])), 0.05))
        ref = random_pair(rng)
        near = ref + rng.choice([0.0, 0.01, 0.2], 2) * rng.standard_normal(2)
        meas = near if rng.uniform() < 0.6 else random_pair(rng)
        integral = random_pair(rng, 0.05) * 0.3
        prev = random_pair(rng)
        kp = float(rng.choice([1.2, 1.5, 1.8]))
        dt = float(rng.choice([0.05, 0.05, 1e-3, 0.0]))
        first = bool(rng.uniform() < 0.2) if k % 2 else np.bool_(rng.uniform() < 0.2)
        check(pid_command, old_pid_command, ref, meas, integral, prev, kp, gains, lo, hi, dt, first)
        if k % 200 == 0:  # lists, float32, ints, numpy scalars: the numpy path, unchanged
            check(pid_command, old_pid_command, list(ref), meas.astype(np.float32), integral, prev,
                  np.float32(kp), replace(gains, integral_limit=1), lo, hi, np.float32(0.05), first)
            check(pid_command, old_pid_command, ref, meas, integral, prev, kp,
                  replace(gains, ki=np.float32(0.5), integral_band=np.float32(0.05)), lo, hi, dt, first)
            check(pid_command, old_pid_command, ref, meas, integral, prev, 2,
                  replace(gains, integral_limit=0), lo, hi, 1, first)


def test_pid_tracker_system_matches() -> None:
    rng = np.random.default_rng(17)
    tracker = PidTracker(RobotConfig(), 0.35, dt=0.05, gains=PidGains(kd=0.05))
    for _ in range(300):
        ctx = tracker.CreateDefaultContext()
        x = np.array([*random_pair(rng, 0.05) * 0.3, *random_pair(rng), float(rng.choice([0.0, 1.0]))])
        ref, meas = random_pair(rng), random_pair(rng)
        ctx.SetDiscreteState(x)
        tracker.GetInputPort("velocity_reference").FixValue(ctx, ref)
        tracker.GetInputPort("velocity_estimate").FixValue(ctx, meas)
        u_old, x_old = old_pid_step(tracker, x, ref, meas)
        assert same(tracker.GetOutputPort("command").Eval(ctx), u_old)
        assert same(tracker.EvalUniquePeriodicDiscreteUpdate(ctx).get_vector(0).get_value(), x_old)


# ---------------------------------------------------------------- the arbiter and the stall gate


def test_use_fallback_matches() -> None:
    rng = np.random.default_rng(19)
    for _ in range(3000):
        kind = rng.integers(0, 10)
        policy = np.array([special_or(rng, rng.uniform(-0.4, 1.1), 0.05),
                           special_or(rng, rng.uniform(-1.6, 1.6), 0.05)])
        if kind == 0:
            policy = None
        elif kind == 1:
            policy = list(policy)
        elif kind == 2:
            policy = policy.astype(np.float32)
        elif kind == 3:
            policy = np.append(policy, 0.0)
        elif kind == 4:
            policy = np.array([-0.3 - 1e-9, 1.5 + 1e-9]) * rng.choice([1.0, 1.0 + 1e-15])
        conf = rng.choice([None, float(rng.uniform()), np.float64(rng.uniform()), np.nan, np.inf, 0.2,
                           np.float32(0.3)])
        available = bool(rng.uniform() < 0.9)
        check(use_fallback, old_use_fallback, policy, conf, 0.2, (-0.3, 1.0), (-1.5, 1.5), available)


def test_arbiter_system_matches() -> None:
    rng = np.random.default_rng(23)
    arb = Arbiter()
    cmd, stats = arb.GetOutputPort("command"), arb.GetOutputPort("arbiter_stats")
    g0 = empty_graph()
    for _ in range(300):
        ctx = arb.CreateDefaultContext()
        policy = np.array([special_or(rng, rng.uniform(-0.4, 1.1), 0.05),
                           special_or(rng, rng.uniform(-1.6, 1.6), 0.05)])
        fallback = np.array([special_or(rng, rng.uniform(-0.3, 1.0), 0.2),
                             special_or(rng, rng.uniform(-1.5, 1.5), 0.2)])
        conf = float(rng.choice([rng.uniform(), np.nan, 0.2]))
        connected = rng.uniform(size=4) < 0.85
        if connected[0]:
            arb.GetInputPort("policy_command").FixValue(ctx, policy)
        if connected[1]:
            arb.GetInputPort("fallback_command").FixValue(ctx, fallback)
        if connected[2]:
            arb.GetInputPort("graph").FixValue(ctx, replace(g0, confidence=conf))
        avail = float(rng.choice([0.0, 1.0, 0.5, np.nan]))
        if connected[3]:
            arb.GetInputPort("policy_available").FixValue(ctx, [avail])
        state = np.array([float(rng.choice([0.0, 1.0])), float(rng.integers(0, 5)),
                          float(rng.choice([0.0, 1.0]))])
        ctx.SetDiscreteState(state)
        use = old_use_fallback(policy if connected[0] else None, conf if connected[2] else None, 0.2,
                               (-0.3, 1.0), (-1.5, 1.5), bool((not connected[3]) or avail >= 0.5))
        switches = state[1] + 1 if (state[2] > 0.5 and use and state[0] < 0.5) else state[1]
        if use:
            want = np.where(np.isfinite(fallback), fallback, 0.0) if connected[1] else np.zeros(2)
        else:
            want = policy
        assert same(np.asarray(cmd.Eval(ctx)), np.asarray(want, dtype=float))
        assert same(np.asarray(stats.Eval(ctx)), np.array([float(use), switches]))
        assert same(arb.EvalUniquePeriodicDiscreteUpdate(ctx).get_vector(0).get_value(),
                    np.array([float(use), switches, 1.0]))


def test_stall_gate_system_matches() -> None:
    rng = np.random.default_rng(29)
    gate = StallGate()
    out = gate.GetOutputPort("policy_available")
    for _ in range(600):
        ctx = gate.CreateDefaultContext()
        t = float(rng.uniform(0.0, 20.0))
        ctx.SetTime(t)
        pose = np.array([special_or(rng, rng.uniform(-5, 5), 0.05), special_or(rng, rng.uniform(-5, 5), 0.05),
                         rng.uniform(-3, 3)])
        near = pose[:2] + rng.uniform(-0.3, 0.3, 2)
        anchor = near if rng.uniform() < 0.7 else rng.uniform(-5, 5, 2)
        state = np.array([*anchor, float(rng.choice([-1.0, t - 3.0, t - 1.0, t - rng.uniform(0, 6)])),
                          float(rng.choice([-1.0, t + 1.0, t - 1.0]))])
        ctx.SetDiscreteState(state)
        gate.GetInputPort("pose_estimate").FixValue(ctx, pose)
        want = old_stall_next(gate, state, t, pose)
        assert same(gate.EvalUniquePeriodicDiscreteUpdate(ctx).get_vector(0).get_value(), want)
        assert same(np.asarray(out.Eval(ctx)), np.array([0.0 if t < want[3] else 1.0]))


def test_stall_gate_motion_test_is_numpys_hypot() -> None:
    """``math.hypot`` and ``np.hypot`` differ in the last bit for ~0.2 % of inputs; at the
    threshold the gate must decide as ``np.hypot`` does."""
    rng = np.random.default_rng(31)
    gate = StallGate()
    m = gate._motion
    dx = rng.uniform(-0.3, 0.3, 20000)
    dy = np.sqrt(np.maximum(m * m - dx * dx, 0.0)) * rng.choice([-1.0, 1.0], 20000)
    dy = np.nextafter(dy, rng.choice([-np.inf, np.inf], 20000))  # within an ulp or two of the circle
    cases = [*zip(dx.tolist(), dy.tolist(), strict=True), *itertools.product(SPECIALS, repeat=2),
             (m, 0.0), (0.0, -m)]
    for x, y in cases:
        assert gate._moved(x, y) == bool(np.hypot(x, y) > m), (x, y)
    # The cases hold some where math.hypot alone would decide the other way.
    assert any((arb_mod.math.hypot(x, y) > m) != (np.hypot(x, y) > m) for x, y in cases)
