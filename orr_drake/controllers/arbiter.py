"""Policy / fallback arbitration on the relation graph's confidence (paper §3.4)."""

from __future__ import annotations

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from orr_drake.reasoning.pipeline import empty_graph
from orr_drake.timing import timed


def use_fallback(
    policy: np.ndarray | None, confidence: float | None, tau_c: float,
    v_limits: tuple[float, float], w_limits: tuple[float, float], available: bool = True,
) -> bool:
    """True when the fallback must drive: no policy (or flagged unavailable), a non-finite
    or out-of-range policy command, or no graph / ``Conf(t) < tau_c``."""
    if policy is None or not available:
        return True
    if type(policy) is np.ndarray and policy.shape == (2,) and policy.dtype == np.float64:
        v, w = policy.tolist()  # Python floats: the same comparisons without numpy's overhead
        if not (math.isfinite(v) and math.isfinite(w)):
            return True
    else:
        policy = np.asarray(policy, dtype=float)
        if policy.shape != (2,) or not np.all(np.isfinite(policy)):
            return True
        v, w = policy[0], policy[1]
    tol = 1e-9
    if not (v_limits[0] - tol <= v <= v_limits[1] + tol
            and w_limits[0] - tol <= w <= w_limits[1] + tol):
        return True
    if confidence is None:
        return True
    finite = math.isfinite(confidence) if isinstance(confidence, float) else np.isfinite(confidence)
    return not finite or confidence < tau_c


class Arbiter(LeafSystem):
    """Pass the policy's command, or the fallback's when the policy cannot be trusted.

    Direct feedthrough (no added tick). Each policy→fallback transition counts as one
    switch (the paper's "policy adaptive adjustments"); the count lives in discrete state
    and restarts with each episode's context. The first tick sets the mode without counting.

    Input ports:
        policy_command: ``[v, w]`` (may be left unconnected: fallback).
        fallback_command: ``[v, w]``.
        graph: abstract RelationGraphState (unconnected: fallback).
        policy_available: optional ``[flag]``, ≥ 0.5 when the policy may drive.
    Output ports:
        command: ``[v, w]``.
        arbiter_stats: ``[using_fallback 0/1, switches so far]``.
    """

    def __init__(self, tau_c: float = 0.2, v_limits: tuple[float, float] = (-0.3, 1.0),
                 w_limits: tuple[float, float] = (-1.5, 1.5), dt: float = 0.05) -> None:
        super().__init__()
        self._tau_c = float(tau_c)
        self._v_limits = (float(v_limits[0]), float(v_limits[1]))
        self._w_limits = (float(w_limits[0]), float(w_limits[1]))
        self._state = self.DeclareDiscreteState(3)  # using fallback, switches, started
        self._policy = self.DeclareVectorInputPort("policy_command", 2)
        self._fallback = self.DeclareVectorInputPort("fallback_command", 2)
        self._graph = self.DeclareAbstractInputPort("graph", AbstractValue.Make(empty_graph()))
        self._available = self.DeclareVectorInputPort("policy_available", 1)
        self.DeclarePeriodicDiscreteUpdateEvent(float(dt), 0.0, self._update)
        self.DeclareVectorOutputPort("command", 2, self._calc_command)
        self.DeclareVectorOutputPort("arbiter_stats", 2, self._calc_stats)

    def _decide(self, context: Context) -> tuple[bool, float]:
        policy = self._policy.Eval(context) if self._policy.HasValue(context) else None
        conf = self._graph.Eval(context).confidence if self._graph.HasValue(context) else None
        available = (not self._available.HasValue(context)) or self._available.Eval(context)[0] >= 0.5
        fallback = use_fallback(policy, conf, self._tau_c, self._v_limits, self._w_limits, bool(available))
        prev, switches, started = context.get_discrete_state(self._state).get_value().tolist()
        if started > 0.5 and fallback and prev < 0.5:
            switches += 1
        return fallback, switches

    @timed("arbiter")
    def _calc_command(self, context: Context, output: BasicVector) -> None:
        fallback, _ = self._decide(context)
        if fallback:
            if self._fallback.HasValue(context):
                v, w = np.asarray(self._fallback.Eval(context), dtype=float).tolist()
                # A broken fallback stops the robot.
                cmd = [v if math.isfinite(v) else 0.0, w if math.isfinite(w) else 0.0]
            else:
                cmd = [0.0, 0.0]
        else:
            cmd = self._policy.Eval(context)
        output.SetFromVector(cmd)

    def _calc_stats(self, context: Context, output: BasicVector) -> None:
        fallback, switches = self._decide(context)
        output.SetFromVector([float(fallback), switches])

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        fallback, switches = self._decide(context)
        discrete_state.set_value(self._state, [float(fallback), switches, 1.0])


class StallGate(LeafSystem):
    """Takes the policy off the wheels for ``hold_s`` when the robot has not moved
    ``min_motion`` metres in ``stuck_after_s`` seconds (a policy pushing into an obstacle
    its speed governor will not let it pass, or waiting for good), so that the fallback
    plans a way around; then the policy drives again. The classical method detours the
    same way when its governor holds it back (``PathSelector``).

    Input ports:
        pose_estimate: ``[x, y, theta]``.
        recovery: (optional) a ``RecoveryBehavior``'s ``[phase, recoveries]``: while a
            recovery runs, and for ``hold_s`` after it, the policy stays off the wheels, so
            the fallback drives from where the recovery left the robot.
        threat: (optional) an ``EvasionGuard``'s ``[threat, ticks]``: a predicted collision
            holds the policy off the wheels the same way.
    Output ports:
        policy_available: ``[1]`` while the policy may drive, ``[0]`` during a hold.
    """

    def __init__(self, stuck_after_s: float = 3.0, hold_s: float = 4.0, min_motion: float = 0.25,
                 dt: float = 0.05) -> None:
        super().__init__()
        self._stuck, self._hold, self._motion = float(stuck_after_s), float(hold_s), float(min_motion)
        self._pose = self.DeclareVectorInputPort("pose_estimate", 3)
        self._recovery = self.DeclareVectorInputPort("recovery", 2)
        self._threat = self.DeclareVectorInputPort("threat", 2)
        # anchor x, anchor y, anchor time (< 0: not set), hold-until time
        self._state = self.DeclareDiscreteState([0.0, 0.0, -1.0, -1.0])
        self.DeclarePeriodicDiscreteUpdateEvent(float(dt), 0.0, self._update)
        self.DeclareVectorOutputPort("policy_available", 1, self._calc)

    def _next(self, context: Context) -> list[float]:
        """The next state ``[anchor x, anchor y, anchor time, hold-until time]``."""
        ax, ay, t0, until = context.get_discrete_state(self._state).get_value().tolist()
        t = context.get_time()
        x, y = np.asarray(self._pose.Eval(context), dtype=float)[:2].tolist()
        if not (math.isfinite(x) and math.isfinite(y)):
            return [ax, ay, t0, until]
        for port in (self._recovery, self._threat):
            if port.HasValue(context) and port.Eval(context)[0] != 0:
                return [x, y, t, t + self._hold]  # recovering or evading: hold through it and after
        if t0 < 0 or self._moved(x - ax, y - ay):
            return [x, y, t, until]  # moving: restart the clock here
        if t - t0 >= self._stuck:
            return [x, y, t + self._hold, t + self._hold]  # stalled: hold
        return [ax, ay, t0, until]

    def _moved(self, dx: float, dy: float) -> bool:
        """``np.hypot(dx, dy) > min_motion``. ``math.hypot`` is cheaper but not numpy's (C)
        hypot: the two can differ in the last bit, so within a hair of the threshold (or
        for a non-finite distance) numpy's decides, as before."""
        dist = math.hypot(dx, dy)
        if not abs(dist - self._motion) > 1e-9 * max(dist, self._motion) + 1e-300:
            return bool(np.hypot(dx, dy) > self._motion)
        return dist > self._motion

    def _calc(self, context: Context, output: BasicVector) -> None:
        until = self._next(context)[3]
        output.SetFromVector([0.0 if context.get_time() < until else 1.0])

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        discrete_state.set_value(self._state, self._next(context))
