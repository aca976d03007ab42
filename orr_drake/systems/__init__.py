"""Sensing, estimation and reasoning systems (LeafSystems over plain functions)."""

from orr_drake.systems.detector import ObjectDetector
from orr_drake.systems.estimator import RobotStateEstimator
from orr_drake.systems.fusion import SensorFusion
from orr_drake.systems.imu import Imu
from orr_drake.systems.lidar import Lidar
from orr_drake.systems.monitor import EpisodeMonitor
from orr_drake.systems.relation_graph import RelationGraph
from orr_drake.systems.tracker import KalmanTracker

__all__ = ["EpisodeMonitor", "Imu", "KalmanTracker", "Lidar", "ObjectDetector", "RelationGraph",
           "RobotStateEstimator", "SensorFusion"]
