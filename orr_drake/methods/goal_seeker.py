"""The ``goal_seeker`` method: drive at the goal with a heading PID, ignoring obstacles."""

from __future__ import annotations

from pydrake.systems.framework import System

from orr_drake.controllers.goal_seeker import GoalSeeker
from orr_drake.plants.layout import Layout


def make_goal_seeker(layout: Layout) -> System:
    """A ``GoalSeeker`` for ``layout``'s goal on the scenario's control period."""
    return GoalSeeker(layout.goal, dt=layout.scenario.control_period_s)


__all__ = ["make_goal_seeker"]
