"""Controller blocks: planners, path following, safety, arbitration and the PID.

The wiring of blocks into methods lives in ``orr_drake.methods``.
"""

from orr_drake.controllers.arbiter import Arbiter
from orr_drake.controllers.global_planner import GlobalPlanner, plan_global_path
from orr_drake.controllers.goal_seeker import GoalSeeker, HeadingPid
from orr_drake.controllers.local_planner import DStarLitePlanner
from orr_drake.controllers.path_follower import PathFollower
from orr_drake.controllers.pid import PidTracker
from orr_drake.controllers.safety import SpeedGovernor

__all__ = ["Arbiter", "DStarLitePlanner", "GlobalPlanner", "GoalSeeker", "HeadingPid", "PathFollower",
           "PidTracker", "SpeedGovernor", "plan_global_path"]
