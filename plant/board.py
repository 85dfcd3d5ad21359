"""The plant board: the physical world as one more node on the bus.

Its inputs are the motor slaves' power-stage outputs (MOTOR_x_DRIVE, bench I/O): each setpoint
acts on its hub motor from the instant the frame was received (its timestamp), so a setpoint
sent half-way through a period acts from half-way through it, in lockstep and in real time
alike. Each period the plant integrates the scooter up to now with what the motors produced
(``plant.drivetrain``), samples the sensors into ADC counts and sends PLANT_SENSORS (the
master's analog inputs) and PLANT_MOTOR_x_SENSE (each slave's hall, current and temperature
inputs); at its DBC cycle, PLANT_TRUTH (the true pitch and yaw, the bench's instruments, which
no board receives: it is there to be watched beside the master's estimates). It never reads
what a board reports about itself: a board that is dead or silent drives no current once its
power stage's watchdog has run out.

It holds the scooter still (a stand) until a power stage first switches its gates on, then lets
go: that instant is t = 0 of the scenario (pushes, profiles, the states.csv time axis). It also
records the truth beside the master's telemetry, which is why it, not a harness, writes the
states rows: in the multi-process mode it is the process that knows.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum

import cantools

from firmware.boards.base import Board
from plant.drivetrain import SIDES, Drivetrain, HubMotorParams
from plant.dynamics import wheel_speeds
from plant.integrator import Plant
from plant.params import ScooterParams
from plant.profiles import Profile
from plant.rider import MESSAGE as BENCH_RIDER
from plant.rider import BenchRider
from plant.sensors import SensorConfig, SensorSuite

STATE_COLUMNS = ("t", "theta", "theta_dot", "x", "x_dot", "delta", "delta_dot", "C_L", "C_R",
                 "theta_hat", "g1_hat", "tau_hat")
DRIVE_MESSAGES = {f"MOTOR_{side}_DRIVE": side for side in SIDES}


class PlantState(IntEnum):
    HELD = 0
    RELEASED = 1
    FALLEN = 2


@dataclass(frozen=True)
class PlantReport:
    """What the plant says of the run when it stops (board time)."""
    release_time_s: float | None  # when it let go of the scooter
    fell: bool
    fall_time_s: float | None  # after release


class PlantBoard(Board):
    node = "PLANT"

    def __init__(self, db: cantools.database.Database, period_s: float, params: ScooterParams,
                 x0, sensors: SensorConfig = SensorConfig(), seed: int = 0,
                 handlebar: Profile = Profile.constant(0.0), duration_s: float = 5.0,
                 on_state: Callable[[tuple], None] | None = None, phase: float = 0.0,
                 motor: HubMotorParams = HubMotorParams(), log=None):
        super().__init__(db, period_s, phase, log)
        self.plant = Plant(params, x0)
        self.plant.held = True
        # The power stages' watchdog: the DBC's receive timeout of their drive frames.
        watchdogs = {side: self.port.rx_timeout_s(name, period_s) for name, side in DRIVE_MESSAGES.items()}
        self.drivetrain = Drivetrain(motor, watchdogs)
        self.sensors = SensorSuite(sensors, seed, params.gravity)
        self.rider = BenchRider(params, handlebar)
        self.duration_s = duration_s
        self.on_state = on_state
        self.estimates = (0.0, 0.0, 0.0)  # theta_hat, g1_hat, tau_hat from MASTER_TELEMETRY
        self.release_time: float | None = None
        self._gates_seen = False
        self._started = False
        self._events_logged = 0
        self._fall_logged = False
        self._truth = self.cycle_timer("PLANT_TRUTH")

    # -- inputs -------------------------------------------------------------------------------
    def on_frame(self, name: str, signals: dict, now: float, stamp: float) -> None:
        side = DRIVE_MESSAGES.get(name)
        if side is not None:
            gate = bool(signals["GateEnable"])
            # Received after the period's end (this process woke late): it acts from now.
            self.drivetrain.command(side, min(stamp, now), signals["CurrentSetpoint"], gate)
            self._gates_seen = self._gates_seen or gate
        elif name == "MASTER_TELEMETRY":
            self.estimates = (signals["ThetaHat"], signals["G1Hat"], signals["TauHat"])
        elif name == BENCH_RIDER:
            # Scenario time of its arrival (held: from the release on). The body has been
            # integrated up to the previous period's end, so a step at the arrival is ahead.
            rider = self.rider
            at = 0.0 if self.release_time is None else max(0.0, min(stamp, now) - self.release_time)
            if rider.follow(signals, at):
                self.plant.params = rider.params
                self.log(now, f"bench rider at t = {at:.4f} s: lean {signals['Lean']:+.2f} deg, "
                              f"handlebar {signals['Handlebar']:+.2f} deg, pushes {len(rider.params.pushes)}")

    # -- periodic task ------------------------------------------------------------------------
    def step(self, now: float) -> list:
        plant, drivetrain = self.plant, self.drivetrain
        if not self._started:
            drivetrain.t = now
            self._started = True
        drivetrain.advance(plant, now)
        self._log_physics(now)
        if self.release_time is None and self._gates_seen:
            self.release_time = now
            plant.held = False
            plant.t = 0.0
            self.log(now, "HELD -> RELEASED: a power stage switched its gates on; t = 0")
        t_rel = plant.t
        x = plant.x
        u = drivetrain.torques
        sensors = self.sensors
        raw = sensors.sample(x, plant.derivative(u), self.rider.handlebar(t_rel))
        port = self.port
        out = [port.encode("PLANT_SENSORS", {"AccelFwd": raw.accel_fwd, "AccelUp": raw.accel_up,
                                             "Gyro": raw.gyro, "Handlebar": raw.handlebar}, now)]
        for side, speed in zip(SIDES, wheel_speeds(x, plant.params)):
            motor = drivetrain.motors[side]
            sample = sensors.motor_sample(speed, motor.current_a, motor.temperature_c)
            out.append(port.encode(f"PLANT_MOTOR_{side}_SENSE", {
                "HallSpeed": sample.hall_speed, "PhaseCurrent": sample.phase_current,
                "WindingTemp": sample.winding_temp}, now))
        if self._truth.due(now):
            theta, theta_dot, _, _, delta, delta_dot = x
            out.append(port.encode("PLANT_TRUTH", {"Theta": theta, "ThetaDot": theta_dot,
                                                   "Yaw": delta, "YawRate": delta_dot}, now))
        if self.release_time is not None and self.on_state is not None:
            self.on_state((t_rel, *x, u[0], u[1], *self.estimates))
        return out

    def _log_physics(self, now: float) -> None:
        """Power-stage watchdog trips and the fall, as they happened."""
        events = self.drivetrain.events
        for t, side, _ in events[self._events_logged:]:
            stage = self.drivetrain.motors[side]
            assert stage.watchdog_s is not None  # a stage without one never trips
            self.log(t, f"MOTOR_{side} power stage: no MOTOR_{side}_DRIVE for "
                        f"{stage.watchdog_s * 1e3:.0f} ms, gates off, the motor coasts")
        self._events_logged = len(events)
        fall = self.plant.fall
        if fall.fell and not self._fall_logged:
            assert fall.theta_rad is not None and fall.time_s is not None  # set with fell
            self._fall_logged = True
            self.log(now, f"RELEASED -> FALLEN: |theta| = {abs(fall.theta_rad):.3f} rad "
                          f"({math.degrees(abs(fall.theta_rad)):.1f} deg) at t = {fall.time_s:.3f} s")

    def node_state(self) -> int:
        if self.plant.fall.fell:
            return PlantState.FALLEN
        return PlantState.HELD if self.release_time is None else PlantState.RELEASED

    def report(self) -> PlantReport:
        return PlantReport(self.release_time, self.fell, self.plant.fall.time_s)

    @property
    def fell(self) -> bool:
        return self.plant.fall.fell

    @property
    def scenario_time(self) -> float:
        """Time since release (negative while held)."""
        return self.plant.t

    @property
    def finished(self) -> bool:
        """The scenario is over: its duration has elapsed since release, or the scooter fell."""
        return self.release_time is not None and (
            self.plant.fall.fell or self.plant.t >= self.duration_s - 1e-9)
