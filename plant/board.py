"""The plant board: the physical world as one more node on the bus.

Each period it integrates the scooter with the torques the motor slaves last reported applying
(MOTOR_x_STATUS), samples the sensors into ADC counts and sends PLANT_SENSORS and the two
PLANT_HALL frames. It holds the scooter still (a stand) until the master first commands torque
with Enable = 1, then lets go: that instant is t = 0 of the scenario (pushes, profiles, the
states.csv time axis). It also records the truth beside the master's telemetry, which is why it,
not a harness, writes the states rows: in the multi-process mode it is the process that knows.
"""

from __future__ import annotations

from collections.abc import Callable
from enum import IntEnum

import cantools

from firmware.boards.base import Board
from plant.dynamics import wheel_speeds
from plant.integrator import Plant
from plant.params import ScooterParams
from plant.profiles import Profile
from plant.sensors import SensorConfig, SensorSuite

STATE_COLUMNS = ("t", "theta", "theta_dot", "x", "x_dot", "delta", "delta_dot", "C_L", "C_R",
                 "theta_hat", "g1_hat", "tau_hat")


class PlantState(IntEnum):
    HELD = 0
    RELEASED = 1
    FALLEN = 2


class PlantBoard(Board):
    node = "PLANT"

    def __init__(self, db: cantools.database.Database, period_s: float, params: ScooterParams,
                 x0, sensors: SensorConfig = SensorConfig(), seed: int = 0,
                 handlebar: Profile = Profile.constant(0.0), duration_s: float = 5.0,
                 on_state: Callable[[tuple], None] | None = None, phase: float = 0.0):
        super().__init__(db, period_s, phase)
        self.plant = Plant(params, x0)
        self.plant.held = True
        self.sensors = SensorSuite(sensors, seed, params.gravity)
        self.handlebar = handlebar
        self.duration_s = duration_s
        self.on_state = on_state
        self.torque = {"L": 0.0, "R": 0.0}
        self.estimates = (0.0, 0.0, 0.0)  # theta_hat, g1_hat, tau_hat from MASTER_TELEMETRY
        self.release_time: float | None = None
        self._last_now: float | None = None

    # -- inputs -------------------------------------------------------------------------------
    def on_frame(self, name: str, signals: dict, now: float) -> None:
        if name in ("MOTOR_L_STATUS", "MOTOR_R_STATUS"):
            self.torque[name[6]] = signals["TorqueApplied"]
        elif name == "MASTER_TELEMETRY":
            self.estimates = (signals["ThetaHat"], signals["G1Hat"], signals["TauHat"])
        elif name.startswith("MASTER_TORQUE_CMD") and signals["Enable"]:
            self.release_time = now
            self.plant.held = False
            self.plant.t = 0.0
            # Released for good: the commands themselves are the motors' business.
            self.port.stop_listening("MASTER_TORQUE_CMD_L")
            self.port.stop_listening("MASTER_TORQUE_CMD_R")

    # -- periodic task ------------------------------------------------------------------------
    def step(self, now: float) -> list:
        plant = self.plant
        u = (self.torque["L"], self.torque["R"])
        if self._last_now is not None and self.release_time is not None:
            dt = now - max(self._last_now, self.release_time)
            if dt > 0:
                plant.advance(u, dt)
        self._last_now = now
        t_rel = plant.t
        x = plant.x
        raw = self.sensors.sample(x, plant.derivative(u), self.handlebar(t_rel))
        w_l, w_r = wheel_speeds(x, plant.params)
        port = self.port
        out = [
            port.encode("PLANT_SENSORS", {"AccelFwd": raw.accel_fwd, "AccelUp": raw.accel_up,
                                          "Gyro": raw.gyro, "Handlebar": raw.handlebar}, now),
            port.encode("PLANT_HALL_L", {"HallSpeed": self.sensors.hall_counts(w_l)}, now),
            port.encode("PLANT_HALL_R", {"HallSpeed": self.sensors.hall_counts(w_r)}, now),
        ]
        if self.release_time is not None and self.on_state is not None:
            self.on_state((t_rel, *x, u[0], u[1], *self.estimates))
        return out

    def node_state(self) -> int:
        if self.plant.fall.fell:
            return PlantState.FALLEN
        return PlantState.HELD if self.release_time is None else PlantState.RELEASED

    @property
    def finished(self) -> bool:
        """The scenario is over: its duration has elapsed since release, or the scooter fell."""
        return self.release_time is not None and (
            self.plant.fall.fell or self.plant.t >= self.duration_s - 1e-9)
