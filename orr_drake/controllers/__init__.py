"""Planning and control: methods that turn sensor outputs into wheel commands."""

from orr_drake.controllers.goal_seeker import GoalSeeker, HeadingPid

__all__ = ["GoalSeeker", "HeadingPid"]
