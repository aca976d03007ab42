"""Deterministic random streams drawn from the episode seed.

Every random draw in an episode comes from ``episode_rng(seed, stream, step, ...)``: a
fresh generator keyed by the seed, a stream tag and the tick, so that results never
depend on what ran before in the process or on the order in which systems are evaluated.
"""

from __future__ import annotations

import numpy as np

STREAM_LAYOUT = 1
STREAM_AGENT_GOALS = 2
STREAM_LIDAR = 3
STREAM_DETECTOR = 4
STREAM_IMU = 5
STREAM_ODOMETRY = 6
STREAM_ORCA = 7


def episode_rng(seed: int, stream: int, *keys: int) -> np.random.Generator:
    """A generator for ``(seed, stream, *keys)``; the same keys give the same draws."""
    return np.random.default_rng([int(seed), int(stream), *(int(k) for k in keys)])


def tick_of(time: float, dt: float) -> int:
    """Index of the control tick at ``time`` for period ``dt``."""
    return int(round(time / dt))
