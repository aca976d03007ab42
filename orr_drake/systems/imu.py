"""IMU yaw-rate gyro with drift."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from orr_drake.config import FaultConfig, ImuConfig
from orr_drake.seeding import STREAM_IMU, STREAM_IMU_BIAS, CounterRng, episode_rng, tick_of


class Imu(LeafSystem):
    """Yaw-rate gyro: ``w + b + n`` with a constant drift ``b`` of ``drift_deg_s`` (its sign
    drawn from the episode seed) and white noise of ``noise_deg_s``. Direct feedthrough.

    Input ports:
        velocity: ``[v, w]`` of the robot body (ground truth: this is a sensor).
    Output ports:
        yaw_rate: ``[w_measured]`` in rad/s; NaN during an ``imu_blackout`` window.
    """

    def __init__(self, cfg: ImuConfig, dt: float = 0.05, seed: int = 0,
                 faults: FaultConfig | None = None) -> None:
        super().__init__()
        self._cfg = cfg
        self._faults = faults or FaultConfig()
        self._dt = float(dt)
        self._rng = CounterRng(seed, STREAM_IMU)
        sign = 1.0 if episode_rng(seed, STREAM_IMU_BIAS).random() < 0.5 else -1.0
        self._bias = sign * np.deg2rad(cfg.drift_deg_s)
        self._velocity = self.DeclareVectorInputPort("velocity", 2)
        self.DeclareVectorOutputPort("yaw_rate", 1, self._calc)

    @property
    def bias(self) -> float:
        """The constant yaw-rate drift of this episode (rad/s)."""
        return self._bias

    def _calc(self, context: Context, output: BasicVector) -> None:
        if self._faults.active("imu_blackout", context.get_time()):
            output.SetFromVector([np.nan])
            return
        w = self._velocity.Eval(context)[1]
        rng = self._rng.at(tick_of(context.get_time(), self._dt))
        noise = np.deg2rad(self._cfg.noise_deg_s) * rng.standard_normal()
        output.SetFromVector([w + self._bias + noise])
