"""The hub motors and their power stages: what a motor slave's setpoint does to a wheel.

Each wheel has a BLDC hub motor fed by its slave's power stage (half-bridges and gate driver).
The slave only sends the stage a phase-current setpoint and a gate enable (MOTOR_x_DRIVE); the
physics from there on lives here:

- the phase current follows the setpoint through the stage's current loop, first order with
  time constant ``current_loop_tau_s``, from the instant the setpoint arrives;
- but only as far as the bus voltage can push current through the winding against the
  back-EMF, |I R + Ke w| <= V_bus: at speed the available current, and torque, falls;
- the torque on the wheel is C = Kt I (Kt = Ke in SI units);
- the winding heats with I^2 R through one thermal resistance and capacity;
- with the gates off (disabled, or the stage's watchdog ran out because no setpoint came for
  the DBC's timeout of MOTOR_x_DRIVE) the motor coasts: no current, no torque. (Above the
  no-load speed V_bus/Ke the body diodes would rectify and brake; that is not modelled.)

Within one RK4 sub-step the wheel speed is taken from its start: the current's exponential is
then exact, and the speed moves by far less than the back-EMF headroom in 2 ms.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from plant.dynamics import wheel_speeds
from plant.integrator import MAX_SUBSTEP_S, Plant

SIDES = ("L", "R")
_EPS_S = 1e-12


@dataclass(frozen=True)
class HubMotorParams:
    """A 36 V scooter hub motor and its power stage; Kt = Ke = 1.2 N m/A gives a no-load speed
    V/Ke = 30 rad/s (6 m/s on 0.2 m wheels)."""

    torque_constant: float = 1.2  # Kt, N m / A (= Ke in V s / rad)
    phase_resistance_ohm: float = 0.25
    current_loop_tau_s: float = 0.002  # the stage's closed current loop, first order
    bus_voltage_v: float = 36.0
    thermal_resistance_k_w: float = 1.5  # winding to ambient
    thermal_capacity_j_k: float = 400.0
    ambient_c: float = 25.0

    def __post_init__(self) -> None:
        for name in ("torque_constant", "phase_resistance_ohm", "bus_voltage_v",
                     "thermal_resistance_k_w", "thermal_capacity_j_k"):
            if getattr(self, name) <= 0:
                raise ValueError(f"hub motor {name} must be > 0")
        if self.current_loop_tau_s < 0:
            raise ValueError("hub motor current_loop_tau_s must be >= 0")

    def current_window(self, wheel_speed: float) -> tuple[float, float]:
        """(I_min, I_max) the bus voltage can drive against the back-EMF at this speed."""
        emf = self.torque_constant * wheel_speed
        r = self.phase_resistance_ohm
        return (-self.bus_voltage_v - emf) / r, (self.bus_voltage_v - emf) / r


class HubMotor:
    """One wheel's motor and power stage: phase current, winding temperature, gate state, and
    the setpoints received but not yet due."""

    def __init__(self, params: HubMotorParams, watchdog_s: float | None):
        self.params = params
        self.watchdog_s = watchdog_s  # None: the stage holds its last setpoint forever
        self.current_a = 0.0
        self.temperature_c = params.ambient_c
        self.setpoint_a = 0.0
        self.gate_on = False
        self.last_input_t: float | None = None
        self.watchdog_trips = 0
        self._pending: list[tuple[float, float, bool]] = []  # (time, setpoint, gate), time order
        self._profile = (0.0, 0.0, 0.0)
        self._heat_i2 = 0.0

    @property
    def torque_nm(self) -> float:
        return self.params.torque_constant * self.current_a

    def command(self, t: float, setpoint_a: float, gate_on: bool) -> None:
        """A setpoint that reaches the stage at time t (acts from then on)."""
        pending = self._pending
        if pending and t < pending[-1][0]:
            t = pending[-1][0]  # inputs act in arrival order
        pending.append((t, setpoint_a, gate_on))

    def next_change(self, t: float) -> float | None:
        """The first instant after t at which the input changes: a due setpoint, or the
        watchdog running out."""
        change = self._pending[0][0] if self._pending else None
        if self.gate_on and self.watchdog_s is not None and self.last_input_t is not None:
            expiry = max(t, self.last_input_t + self.watchdog_s)
            change = expiry if change is None else min(change, expiry)
        return change

    def apply_due(self, t: float) -> str | None:
        """Take the inputs due at t; returns 'watchdog' when the stage's watchdog switched the
        gates off at t (no setpoint for longer than its timeout)."""
        pending = self._pending
        while pending and pending[0][0] <= t + _EPS_S:
            when, self.setpoint_a, self.gate_on = pending.pop(0)
            self.last_input_t = when
        tripped = None
        if (self.gate_on and self.watchdog_s is not None and self.last_input_t is not None
                and t >= self.last_input_t + self.watchdog_s - _EPS_S):
            self.gate_on = False
            self.watchdog_trips += 1
            tripped = "watchdog"
        if not self.gate_on:
            self.current_a = 0.0  # coasting: the winding current dies within microseconds
        return tripped

    def torques(self, h: float, wheel_speed: float) -> tuple[float, float, float]:
        """Torque at the start, middle and end of a sub-step of h; ``finish`` commits it."""
        p = self.params
        if not self.gate_on:
            self._profile = (0.0, 0.0, 0.0)
            self._heat_i2 = 0.0
            return 0.0, 0.0, 0.0
        lo, hi = p.current_window(wheel_speed)
        target = lo if self.setpoint_a < lo else hi if self.setpoint_a > hi else self.setpoint_a
        i0 = self.current_a
        tau = p.current_loop_tau_s
        if tau == 0.0:
            i0 = i_mid = i_end = target
        else:
            decay = math.exp(-0.5 * h / tau)
            i_mid = target + (i0 - target) * decay
            i_end = target + (i0 - target) * decay * decay
        self._profile = (i0, i_mid, i_end)
        self._heat_i2 = (i0 * i0 + 4.0 * i_mid * i_mid + i_end * i_end) / 6.0  # Simpson
        kt = p.torque_constant
        return kt * i0, kt * i_mid, kt * i_end

    def finish(self, h: float) -> None:
        p = self.params
        self.current_a = self._profile[2]
        heat = self._heat_i2 * p.phase_resistance_ohm
        cooling = (self.temperature_c - p.ambient_c) / p.thermal_resistance_k_w
        self.temperature_c += (heat - cooling) * h / p.thermal_capacity_j_k


class Drivetrain:
    """Both wheels' motors and power stages, advancing the body with the torques they produce.

    ``command`` queues a setpoint at the time it reached its stage (a frame's timestamp);
    ``advance`` integrates up to a time, splitting at every input change and watchdog expiry
    so that each acts at the instant it happens. Times are the plant board's clock.
    """

    def __init__(self, params: HubMotorParams = HubMotorParams(),
                 watchdogs: dict[str, float] | None = None, t0: float = 0.0,
                 max_substep_s: float = MAX_SUBSTEP_S):
        """``watchdogs``: each power stage's timeout, s (None: the stages never time out)."""
        watchdogs = watchdogs or {}
        self.motors = {side: HubMotor(params, watchdogs.get(side)) for side in SIDES}
        self.t = t0
        self.max_substep_s = max_substep_s
        self.events: list[tuple[float, str, str]] = []  # (time, side, what): watchdog trips

    def command(self, side: str, t: float, setpoint_a: float, gate_on: bool) -> None:
        # An input can never act before the time already integrated: it acts from now on.
        self.motors[side].command(max(t, self.t), setpoint_a, gate_on)

    @property
    def torques(self) -> tuple[float, float]:
        return self.motors["L"].torque_nm, self.motors["R"].torque_nm

    def advance(self, body: Plant, until: float) -> None:
        left, right = self.motors["L"], self.motors["R"]
        t = self.t
        while True:
            for side, motor in (("L", left), ("R", right)):
                if motor.apply_due(t) == "watchdog":
                    self.events.append((t, side, "watchdog"))
            if t >= until - _EPS_S:
                break
            end = until
            for motor in (left, right):
                change = motor.next_change(t)
                if change is not None and t + _EPS_S < change < end:
                    end = change
            span = end - t
            n = max(1, math.ceil(span / self.max_substep_s - 1e-9))
            h = span / n
            for _ in range(n):
                w_l, w_r = wheel_speeds(body.x, body.params)
                c_l, c_r = left.torques(h, w_l), right.torques(h, w_r)
                body.step(h, (c_l[0], c_r[0]), (c_l[1], c_r[1]), (c_l[2], c_r[2]))
                left.finish(h)
                right.finish(h)
            t = end
        self.t = until
