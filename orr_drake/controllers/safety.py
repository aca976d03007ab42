"""A LiDAR speed governor: never drive into what the scan shows ahead.

Classical navigation stacks check the commanded arc against the latest scan before it
reaches the wheels (the "dynamic window" idea). Here the reference (v, w) is rolled out
along its arc for ``horizon`` seconds; the free distance before the footprint (radius +
``margin``) would touch a LiDAR return bounds v so that the robot can still stop with
deceleration ``a_brake``. Rotation in place is always allowed.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from orr_drake.config import LidarConfig
from orr_drake.systems.lidar import beam_angles


def safe_velocity(
    v: float, w: float, scan: np.ndarray, angles: np.ndarray, radius: float, range_max: float,
    margin: float = 0.03, horizon: float = 1.5, a_brake: float = 1.0, steps: int = 16,
) -> tuple[float, float]:
    """Limit ``v`` so that the arc of ``(v, w)`` stays clear of the scan's returns.

    Args:
        v, w: reference linear (m/s) and angular (rad/s) velocity.
        scan: LiDAR ranges; ``angles`` their beam angles in the robot frame.
        radius: the robot's footprint radius; ``margin`` extra clearance kept.
    Returns:
        ``(v_safe, w)``; non-finite scan values are ignored.
    """
    if not (np.isfinite(v) and np.isfinite(w)) or v <= 0.0:
        return (0.0 if not np.isfinite(v) else float(v)), (0.0 if not np.isfinite(w) else float(w))
    ok = np.isfinite(scan) & (scan < range_max - 1e-6)
    if not np.any(ok):
        return float(v), float(w)
    pts = np.column_stack([scan[ok] * np.cos(angles[ok]), scan[ok] * np.sin(angles[ok])])
    reach = v * horizon + radius + margin
    pts = pts[np.einsum("ij,ij->i", pts, pts) < reach * reach]
    if len(pts) == 0:
        return float(v), float(w)
    # Arc samples from the robot's centre (robot frame), by arc length s.
    s = np.linspace(0.0, v * horizon, steps)
    if abs(w) > 1e-6:
        r = v / w
        th = s / r
        arc = np.column_stack([r * np.sin(th), r * (1.0 - np.cos(th))])
    else:
        arc = np.column_stack([s, np.zeros_like(s)])
    d2 = ((arc[:, None, :] - pts[None, :, :]) ** 2).sum(axis=2).min(axis=1)
    hit = np.flatnonzero(d2 < (radius + margin) ** 2)
    if len(hit) == 0:
        return float(v), float(w)
    free = s[hit[0]] - (s[1] - s[0] if hit[0] > 0 else 0.0)
    return float(min(v, np.sqrt(2.0 * a_brake * max(free, 0.0)))), float(w)


class SpeedGovernor(LeafSystem):
    """``safe_velocity`` as a direct-feedthrough system.

    Input ports:
        velocity_reference: ``[v, w]``.
        scan: LiDAR ranges.
    Output ports:
        velocity_reference: ``[v_safe, w]``.
    """

    def __init__(self, lidar: LidarConfig, radius: float, margin: float = 0.03,
                 horizon: float = 1.5, a_brake: float = 1.0) -> None:
        super().__init__()
        self._angles = beam_angles(lidar)
        self._range_max = float(lidar.range_max)
        self._radius, self._margin = float(radius), float(margin)
        self._horizon, self._a_brake = float(horizon), float(a_brake)
        self._ref = self.DeclareVectorInputPort("velocity_reference", 2)
        self._scan = self.DeclareVectorInputPort("scan", lidar.beams)
        self.DeclareVectorOutputPort("velocity_reference", 2, self._calc)

    def _calc(self, context: Context, output: BasicVector) -> None:
        v, w = self._ref.Eval(context)
        output.SetFromVector(safe_velocity(
            float(v), float(w), np.asarray(self._scan.Eval(context)), self._angles, self._radius,
            self._range_max, self._margin, self._horizon, self._a_brake))
