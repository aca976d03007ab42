"""Sensing, monitoring and (later) reasoning systems."""

from orr_drake.systems.detector import ObjectDetector
from orr_drake.systems.imu import Imu
from orr_drake.systems.lidar import Lidar
from orr_drake.systems.monitor import EpisodeMonitor

__all__ = ["EpisodeMonitor", "Imu", "Lidar", "ObjectDetector"]
