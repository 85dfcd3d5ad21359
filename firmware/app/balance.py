"""The master's control law: a balance law + a turning law -> wheel torques (equations.md
sections 4-5). The laws are the configured ones (``firmware.app.laws``): the paper's adaptive
backstepping and yaw PD by default. A law that raises or gives no finite number is a
``LawFailure``, which the master turns into its NON_FINITE fault.
"""

from __future__ import annotations

from typing import NamedTuple

from firmware.app.laws import LawFailure, checked_number
from firmware.app.laws.catalogue import build_pitch_law, build_yaw_law
from firmware.app.torque_split import split_torque
from firmware.config import MasterConfig


class TorqueCommand(NamedTuple):  # NamedTuple: immutable, and cheap to build each period
    c_left: float
    c_right: float
    c_theta: float
    c_delta: float
    saturated: bool


class BalanceController:
    def __init__(self, config: MasterConfig):
        self.config = config
        self.pitch = build_pitch_law(config)
        self.yaw = build_yaw_law(config)

    def reset(self) -> None:
        try:
            self.pitch.reset()
            self.yaw.reset()
        except Exception as exc:  # the law is a guest: its failure is a firmware fault
            raise LawFailure(f"its reset raised {type(exc).__name__}: {exc}") from exc

    def step(self, dt: float, theta: float, theta_dot: float, delta: float, delta_dot: float,
             delta_ref: float = 0.0, theta_ref: float = 0.0) -> TorqueCommand:
        try:
            c_theta = self.pitch.step(dt, theta, theta_dot, theta_ref)
            c_delta = self.yaw.step(dt, delta, delta_dot, delta_ref)
        except Exception as exc:  # the law is a guest: its failure is a firmware fault
            raise LawFailure(f"the control law raised {type(exc).__name__}: {exc}") from exc
        c_theta = checked_number(c_theta, "the balance law", theta)
        c_delta = checked_number(c_delta, "the turning law", theta)
        c_l, c_r, sat = split_torque(c_theta, c_delta, self.config.torque_limit_nm)
        return TorqueCommand(c_l, c_r, c_theta, c_delta, sat)

    def estimates(self) -> dict[str, float]:
        """The balance law's online estimates (g1_hat, tau_hat for the paper's), for the
        telemetry and the DIDs; none for a law that has none."""
        try:
            return {name: float(v) for name, v in self.pitch.estimates().items()}
        except Exception as exc:  # the law is a guest: its failure is a firmware fault
            raise LawFailure(f"its estimates raised {type(exc).__name__}: {exc}") from exc
