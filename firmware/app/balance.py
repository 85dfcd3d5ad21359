"""The master's control law: backstepping pitch + PD yaw -> wheel torques (equations.md sections 4-5)."""

from __future__ import annotations

from typing import NamedTuple

from firmware.app.backstepping import AdaptiveBackstepping
from firmware.app.torque_split import split_torque
from firmware.app.yaw_pd import YawPD
from firmware.config import NOMINAL_C3, MasterConfig


class TorqueCommand(NamedTuple):  # NamedTuple: immutable, and cheap to build each period
    c_left: float
    c_right: float
    c_theta: float
    c_delta: float
    saturated: bool


class BalanceController:
    def __init__(self, config: MasterConfig):
        self.config = config
        self.pitch = AdaptiveBackstepping(config.gains)
        self.yaw = YawPD(NOMINAL_C3, config.yaw)

    def reset(self) -> None:
        self.pitch.reset()

    def step(self, dt: float, theta: float, theta_dot: float, delta: float, delta_dot: float,
             delta_ref: float = 0.0, theta_ref: float = 0.0) -> TorqueCommand:
        c_theta = self.pitch.step(dt, theta, theta_dot, theta_ref)
        c_delta = self.yaw.step(dt, delta, delta_dot, delta_ref)
        c_l, c_r, sat = split_torque(c_theta, c_delta, self.config.torque_limit_nm)
        return TorqueCommand(c_l, c_r, c_theta, c_delta, sat)
