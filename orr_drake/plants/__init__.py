"""What is simulated: the robot, the world around it and the episode layouts."""

from orr_drake.plants.layout import Layout, generate_layout
from orr_drake.plants.robot import DifferentialDriveRobot
from orr_drake.plants.world import ObstacleWorld

__all__ = ["DifferentialDriveRobot", "Layout", "ObstacleWorld", "generate_layout"]
