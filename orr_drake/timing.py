"""Wall time spent in the navigation stages during an episode (evaluation only).

Systems decorate their compute callbacks with ``timed("stage")``. While ``STAGE_CLOCK`` is
off (the default) a decorated callback costs one attribute check. The evaluation harness
turns it on, resets it before each episode and reads the totals after: per-episode
relation inference time (stage ``relation_graph``) and decision response time (the sum of
the stages between the sensors' outputs and the wheel command). These are wall-clock
figures: they never feed back into the simulation, and the harness keeps them in columns
named ``wall_*`` so that reruns compare everything else exactly.
"""

from __future__ import annotations

import functools
import time
from collections import defaultdict
from collections.abc import Callable
from typing import Any, TypeVar

F = TypeVar("F", bound=Callable[..., Any])

#: Stages between the sensors' outputs and the wheel command (decision response time).
PERCEPTION_STAGES = ("fusion", "tracking", "relation_graph")
DECISION_STAGES = (*PERCEPTION_STAGES, "observation", "policy", "arbiter", "local_planner", "path_follower",
                   "speed_governor", "orca", "goal_seeker", "dqn_map", "pid", "scan_segments", "evasion")


class StageClock:
    """Accumulated wall seconds and call counts per stage name."""

    def __init__(self) -> None:
        self.enabled = False
        self.seconds: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        # Time spent in timed callees of the call in progress, one entry per nesting level:
        # a stage's own time excludes the stages it pulls (a tracker step evaluating fusion).
        self._children: list[float] = []

    def reset(self) -> None:
        """Forget every total."""
        self.seconds.clear()
        self.calls.clear()

    def add(self, stage: str, seconds: float) -> None:
        """Add one call of ``seconds`` to ``stage``."""
        self.seconds[stage] += seconds
        self.calls[stage] += 1

    def total(self, stages: tuple[str, ...]) -> float:
        """Seconds summed over ``stages``."""
        return float(sum(self.seconds.get(s, 0.0) for s in stages))


STAGE_CLOCK = StageClock()


def timed(stage: str) -> Callable[[F], F]:
    """Decorator: add the wall time of each call to ``STAGE_CLOCK[stage]`` while it is on,
    less the time of timed stages it calls."""

    def wrap(fn: F) -> F:
        @functools.wraps(fn)
        def inner(*args: Any, **kwargs: Any) -> Any:
            if not STAGE_CLOCK.enabled:
                return fn(*args, **kwargs)
            children = STAGE_CLOCK._children
            children.append(0.0)
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                elapsed = time.perf_counter() - t0
                STAGE_CLOCK.add(stage, elapsed - children.pop())
                if children:
                    children[-1] += elapsed

        return inner  # type: ignore[return-value]

    return wrap


__all__ = ["DECISION_STAGES", "PERCEPTION_STAGES", "STAGE_CLOCK", "StageClock", "timed"]
