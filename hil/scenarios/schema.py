"""The scenario schema: every key a scenario file may have, with its type, range, unit and
default, and the checks of a value and of a table against it.

An unknown key, a wrong type or a value out of range raises ``ScenarioError`` naming the file,
the key and what is allowed. The defaults are the dataclasses' the keys feed
(``ScooterParams.body_mass``, ``MasterConfig.calibration_s``, ...): one place each
(``tests/test_defaults_once.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from firmware.app import sensor_loss
from firmware.app.kalman import FIRMWARE_TUNING, PAPER_TUNING
from firmware.app.laws.backstepping import BacksteppingGains
from firmware.app.motor_control import MotorControlConfig
from firmware.app.sensor_loss import SensorLossConfig
from firmware.app.yaw_pd import YawTuning
from firmware.config import CALIBRATION_S_RANGE, CONTROL_RATE_RANGE_HZ, MasterConfig
from hil.diag import ECU_NAMES
from hil.errors import ScenarioError
from hil.faults import rules as fault_rules
from hil.faults.rules import FaultRule
from plant.drivetrain import HubMotorParams
from plant.params import RANGES as PLANT_RANGES
from plant.params import ScooterParams
from plant.sensors import ACCEL_MODELS, SensorConfig

# The boards by command-line name -> DBC node. Order = tick order within a period in lockstep.
BOARD_NAMES = {"plant": "PLANT", "master": "MASTER", "motor-left": "MOTOR_L",
               "motor-right": "MOTOR_R", "hmi": "HMI"}
BOARD_CHOICES = tuple(BOARD_NAMES)
ECU_CHOICES = tuple(ECU_NAMES)  # the boards that answer diagnostics
KALMAN_PRESETS = {"firmware": FIRMWARE_TUNING, "paper": PAPER_TUNING}
# The schema's defaults are the dataclasses' (ScooterParams.body_mass, ...): one place each.
DEFAULT_KALMAN = next(name for name, tuning in KALMAN_PRESETS.items() if tuning == MasterConfig.kalman)


@dataclass(frozen=True)
class Field:
    kind: str  # float, int, bool, str, choice, profile
    default: Any = None
    lo: float | None = None
    hi: float | None = None
    unit: str = ""
    help: str = ""
    choices: tuple[str, ...] = ()

    @property
    def bounds(self) -> tuple[float, float]:
        """(lo, hi) of a number or a profile's values."""
        if self.lo is None or self.hi is None:
            raise AssertionError(f"a {self.kind} field needs lo and hi")
        return self.lo, self.hi

    def describe(self) -> str:
        if self.kind == "choice":
            return "one of " + ", ".join(repr(c) for c in self.choices)
        if self.kind in ("float", "int"):
            lo, hi = self.bounds
            return f"a number in {lo:g} .. {hi:g}{' ' + self.unit if self.unit else ''}"
        if self.kind == "profile":
            lo, hi = self.bounds
            return (f"a list of [t_s, value] pairs with t_s >= 0 and values in {lo:g} .. "
                    f"{hi:g} {self.unit}")
        return {"bool": "true or false", "str": "a string"}[self.kind]


F = Field
SCHEMA: dict[str, dict[str, Field]] = {
    "": {
        "name": F("str", help="short name (default: the file name)"),
        "description": F("str", "", help="what the scenario shows"),
        "duration_s": F("float", 5.0, 0.1, 600, "s", "simulated time after release"),
        "seed": F("int", 0, 0, 2**32 - 1, "", "seeds every random choice (sensor noise)"),
        "control_rate_hz": F("float", MasterConfig.control_rate_hz, *CONTROL_RATE_RANGE_HZ, "Hz",
                             "control loop rate"),
    },
    "initial": {
        "theta_deg": F("float", None, -28.0, 28.0, "deg", "pitch while held (alternative to theta_rad)"),
        "theta_rad": F("float", None, -0.49, 0.49, "rad", "pitch while held, + forward"),
    },
    "rider": {
        "mass_kg": F("float", ScooterParams.rider_mass, *PLANT_RANGES["rider_mass"], "kg",
                     "rider mass, merged into the body"),
        "cog_height_m": F("float", ScooterParams.rider_cog_height, *PLANT_RANGES["rider_cog_height"],
                          "m", "rider's CoG above the axle"),
        "gyration_radius_m": F("float", ScooterParams.rider_gyration_radius, 0, 1.0, "m",
                               "rider's radius of gyration (pitch)"),
        "lean_deg": F("profile", None, -20, 20, "deg", "rider lean vs. the platform over time"),
        "lean_kind": F("choice", "linear", choices=("linear", "step"), help="lean interpolation"),
    },
    "handlebar": {
        "angle_deg": F("profile", None, -60, 60, "deg", "handlebar angle over time (-> yaw ref)"),
        "kind": F("choice", "step", choices=("linear", "step"), help="handlebar interpolation"),
    },
    "push": {  # array of tables [[push]]
        "t_s": F("float", None, 0, 600, "s", "start, after release"),
        "duration_s": F("float", 0.1, 0.001, 10, "s", "how long the force acts"),
        "force_n": F("float", None, -2000, 2000, "N", "horizontal force, + forward"),
        "height_m": F("float", None, 0, 2.5, "m", "height above the axle (default: body CoG)"),
    },
    "kill": {  # array of tables [[kill]]: a board dies (real time: SIGKILL; lockstep: stops)
        "board": F("choice", None, choices=BOARD_CHOICES, help="board to kill"),
        "t_s": F("float", None, 0, 600, "s", "when, after release"),
    },
    "fault": {  # array of tables [[fault]]: see hil.faults.rules (the same keys as run --fault)
        "kind": F("choice", None, choices=fault_rules.KINDS, help="what the fault does"),
        "message": F("str", None, help="DBC name or 0x ID (default: every vehicle message)"),
        "board": F("choice", None, choices=BOARD_CHOICES, help="where it acts (default: all)"),
        "direction": F("choice", FaultRule.direction, choices=fault_rules.DIRECTIONS,
                       help="rx: at the receiving board; tx: at the sender"),
        "start_s": F("float", None, 0, 600, "s", "window start after release (default: run start)"),
        "end_s": F("float", None, 0, 600, "s", "window end after release (default: the ride's end)"),
        "duration_s": F("float", None, 0.001, 600, "s", "window length from start_s (instead of end_s)"),
        "p": F("float", FaultRule.p, 0, 1, "", "probability per matching frame"),
        "burst": F("int", None, 1, 1_000_000, "frames", "drop: N consecutive frames from start_s"),
        "p_good_bad": F("float", None, 0, 1, "", "drop, Gilbert-Elliott: good -> bad per frame"),
        "p_bad_good": F("float", None, 0, 1, "", "drop, Gilbert-Elliott: bad -> good per frame"),
        "loss_bad": F("float", None, 0, 1, "", "drop, Gilbert-Elliott: loss in the bad state"),
        "delay_ms": F("float", None, 0, 10_000, "ms", "delay: how late"),
        "jitter_ms": F("float", FaultRule.jitter_ms, 0, 10_000, "ms", "delay: plus up to this much, uniform"),
        "bits": F("int", FaultRule.bits, 1, 64, "", "corrupt: bits flipped (the CRC fails)"),
        "valid_crc": F("bool", FaultRule.valid_crc, help="corrupt: change a value and recompute the CRC"),
        "restart_at_s": F("float", None, 0, 600, "s", "kill: when a fresh board starts, after release"),
        "duration_ms": F("float", None, 0.001, 60_000, "ms", "stall: how long the board's task is held up"),
        "rate_hz": F("float", None, 0.1, 100_000, "Hz", "babble: frames per second"),
        "load": F("float", None, 0.001, 1.0, "", "babble: its share of the bus (instead of rate_hz)"),
        "dlc": F("int", None, 0, 8, "bytes", "babble: its frames' length (default 8)"),
    },
    "diag": {  # array of tables [[diag]]: a tester's request at its time (hil.diag.requests)
        "t_s": F("float", None, 0, 600, "s", "when, after release"),
        "board": F("choice", None, choices=ECU_CHOICES, help="the ECU asked"),
        "request": F("str", None, help="read-dtc, clear-dtc, read DID, write DID VALUE, session NAME, "
                                       "unlock, reset, tester-present, routine NAME start|results, raw HEX"),
    },
    "bus": {  # lockstep's CAN bus (a real-time run's is the transport's: hil.transport.spec)
        "model": F("choice", "can", choices=("can", "ideal"),
                   help="can: arbitration, frame lengths and error confinement at the bitrate; "
                        "ideal: every frame at once"),
        "bitrate": F("int", None, 10_000, 1_000_000, "bit/s", "the bus's (default: the DBC's Baudrate)"),
    },
    "sensors": {
        "accel_model": F("choice", SensorConfig.accel_model, choices=ACCEL_MODELS,
                         help="gravity = the paper's simulation; specific_force = physical"),
        "mount_height_m": F("float", SensorConfig.mount_height_m, 0, 2.0, "m", "IMU above the axle"),
        "accel_noise_g": F("float", SensorConfig.accel_noise_g, 0, 1, "g",
                           "accelerometer noise, 1 sigma"),
        "gyro_noise_rad_s": F("float", SensorConfig.gyro_noise_rad_s, 0, 1, "rad/s",
                              "gyro noise, 1 sigma"),
        "gyro_bias_rad_s": F("float", SensorConfig.gyro_bias_rad_s, -1, 1, "rad/s",
                             "gyro zero-rate offset"),
        "pot_noise_v": F("float", SensorConfig.pot_noise_v, 0, 0.5, "V", "handlebar pot noise"),
        "hall_noise_rad_s": F("float", SensorConfig.hall_noise_rad_s, 0, 5, "rad/s",
                              "hall tachometer noise"),
    },
    "controller": {
        "law": F("str", MasterConfig.law.name, help="balance law: adaptive_backstepping (the paper's), "
                 "pd, lqr, or 'package.module:factory' (hil.scenarios.laws); parameters in "
                 "[controller.params]"),
        "yaw_law": F("str", MasterConfig.yaw_law.name, help="turning law: pd (the paper's), or "
                     "'package.module:factory'; parameters in [controller.yaw_params]"),
        "design_rider_mass_kg": F("float", None, *PLANT_RANGES["rider_mass"], "kg",
                                  "rider the law is designed for (default: [rider] mass_kg)"),
        "design_rider_cog_height_m": F("float", None, *PLANT_RANGES["rider_cog_height"], "m",
                                       "its CoG height (default: [rider] cog_height_m)"),
        "kalman": F("choice", DEFAULT_KALMAN, choices=tuple(KALMAN_PRESETS),
                    help="Kalman preset: " + ", ".join(
                        f"{name} Q=diag({t.q_angle:g},{t.q_bias:g}) R={t.r:g}"
                        for name, t in KALMAN_PRESETS.items())),
        "q_angle": F("float", None, 0, 10, "", "override Q[0,0]"),
        "q_bias": F("float", None, 0, 10, "", "override Q[1,1]"),
        "r": F("float", None, 1e-9, 100, "", "override R"),
        "gyro_calibration": F("bool", MasterConfig.gyro_calibration,
                              help="average the gyro offset while held"),
        "calibration_s": F("float", MasterConfig.calibration_s, *CALIBRATION_S_RANGE, "s",
                           "calibration time"),
        "accel_compensation": F("bool", MasterConfig.accel_compensation,
                                help="remove axle acceleration from the accelerometer"),
        "accel_comp_filter_s": F("float", MasterConfig.accel_comp_filter_s, 0.0, 0.5, "s",
                                 "low-pass on the differentiated wheel speed it removes"),
        "imu_height_m": F("float", MasterConfig.imu_height_m, 0, 2.0, "m",
                          "IMU height the firmware assumes"),
        "k1": F("float", BacksteppingGains.k1, 0.01, 1000, "", "backstepping gain"),
        "k2": F("float", BacksteppingGains.k2, 0.01, 1000, "", "backstepping gain"),
        "c1": F("float", BacksteppingGains.c1, 0, 100, "", "integral gain"),
        "k4": F("float", BacksteppingGains.k4, 1e-9, 100, "", "tau_hat adaptation gain (> 0)"),
        "k5": F("float", BacksteppingGains.k5, -100, -1e-9, "", "g1_hat adaptation gain (< 0)"),
        "g1_hat0": F("float", BacksteppingGains.g1_hat0, -49, -0.2, "", "initial g1_hat"),
        "yaw_zeta": F("float", YawTuning.zeta, 0.05, 10, "", "yaw PD damping"),
        "yaw_omega_n": F("float", YawTuning.omega_n, 0.1, 100, "rad/s", "yaw PD natural frequency"),
        "torque_limit_nm": F("float", MasterConfig.torque_limit_nm, 1, 100, "N m",
                             "per-wheel command limit"),
        "handlebar_yaw_gain": F("float", MasterConfig.handlebar_yaw_gain, 0, 10, "",
                                "delta_ref per handlebar angle"),
        "sensor_loss": F("choice", SensorLossConfig.strategy, choices=sensor_loss.STRATEGIES,
                         help="reaction to silent sensors past their timeout (firmware.app.sensor_loss)"),
        "sensor_loss_limit_s": F("float", None, 0.001, sensor_loss.MAX_LIMIT_S, "s",
                                 "silence that is a permanent loss: FAULT (default: the strategy's)"),
        "sensor_predict_s": F("float", SensorLossConfig.predict_s, 0, sensor_loss.MAX_LIMIT_S, "s",
                              "torque_off: prediction before the torque goes off"),
    },
    "plant": {
        "body_mass_kg": F("float", ScooterParams.body_mass, *PLANT_RANGES["body_mass"], "kg", "M_B"),
        "wheel_mass_kg": F("float", ScooterParams.wheel_mass, *PLANT_RANGES["wheel_mass"], "kg", "M_W"),
        "wheel_radius_m": F("float", ScooterParams.wheel_radius, *PLANT_RANGES["wheel_radius"], "m", "R"),
        "cog_distance_m": F("float", ScooterParams.cog_distance, *PLANT_RANGES["cog_distance"], "m",
                            "L [choice]"),
        "track_width_m": F("float", ScooterParams.track_width, *PLANT_RANGES["track_width"], "m", "D"),
        "fall_angle_rad": F("float", ScooterParams.fall_angle, *PLANT_RANGES["fall_angle"], "rad",
                            "|theta| that counts as a fall"),
    },
    "motor": {  # the hub motors (plant) and what the slave firmware is built for
        "torque_limit_nm": F("float", MotorControlConfig.torque_limit_nm, 1, 200, "N m",
                             "motor torque rating (slave's limit)"),
        "current_limit_a": F("float", MotorControlConfig.current_limit_a, 1, 500, "A",
                             "power stage rating (slave's limit)"),
        # The motor's and the slave's datasheet agree by default (tests/test_defaults_once.py).
        "torque_constant": F("float", HubMotorParams.torque_constant, 0.01, 20, "N m/A",
                             "Kt = Ke (motor; the slave's datasheet value)"),
        "bus_voltage_v": F("float", HubMotorParams.bus_voltage_v, 1, 200, "V", "battery voltage"),
        "phase_resistance_ohm": F("float", HubMotorParams.phase_resistance_ohm, 0.001, 10, "ohm",
                                  "winding resistance"),
        "torque_tau_s": F("float", HubMotorParams.current_loop_tau_s, 0, 0.1, "s",
                          "power stage current-loop time constant"),
    },
    "paper": {
        "figure": F("str", None, help="the paper's figure this reproduces"),
        "settle_time_s": F("float", None, 0, 60, "s", "the paper's settling (or sway) time"),
        "note": F("str", None, help="what the paper shows"),
    },
}
SECTIONS_AS_ARRAY = {"push", "kill", "fault", "diag"}
# Sub-tables of [controller] whose keys are the chosen law's parameters: checked against the law
# (hil.scenarios.laws), so their keys are not in SCHEMA. Law table -> the key naming the law.
LAW_TABLES = {"controller.params": "law", "controller.yaw_params": "yaw_law"}
RENAMED = {("fault", "restart_s"): "restart_at_s: when the fresh board starts, a time after "
                                   "release like start_s (not a down-time)"}


def fmt_key(section: str, key: str) -> str:
    return f"[{section}] {key}" if section else key


def dotted(section: str, key: str) -> str:
    return f"{section}.{key}" if section else key


def check_value(fld: Field, section: str, key: str, value: Any, where: str) -> Any:
    where_key = f"{where}: {fmt_key(section, key)}"
    kind = fld.kind
    if kind == "bool":
        if not isinstance(value, bool):
            raise ScenarioError(f"{where_key} = {value!r} has the wrong type; expected {fld.describe()}")
        return value
    if kind == "str":
        if not isinstance(value, str):
            raise ScenarioError(f"{where_key} = {value!r} has the wrong type; expected {fld.describe()}")
        return value
    if kind == "choice":
        if value not in fld.choices:
            raise ScenarioError(f"{where_key} = {value!r} is not allowed; expected {fld.describe()}")
        return value
    if kind in ("float", "int"):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or (
                kind == "int" and not isinstance(value, int)):
            raise ScenarioError(f"{where_key} = {value!r} has the wrong type; expected {fld.describe()}")
        lo, hi = fld.bounds
        if not (lo <= value <= hi) or (isinstance(value, float) and math.isnan(value)):
            raise ScenarioError(f"{where_key} = {value!r} is out of range; allowed {lo:g} .. "
                                f"{hi:g}{' ' + fld.unit if fld.unit else ''}")
        return value
    if kind == "profile":
        ok = isinstance(value, list) and value and all(
            isinstance(p, list) and len(p) == 2 and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in p) for p in value)
        if not ok:
            raise ScenarioError(f"{where_key} has the wrong type; expected {fld.describe()}")
        times = [p[0] for p in value]
        if any(t < 0 for t in times) or any(b < a for a, b in zip(times, times[1:])):
            raise ScenarioError(f"{where_key}: times must be >= 0 and non-decreasing")
        lo, hi = fld.bounds
        for t, v in value:
            if not (lo <= v <= hi):
                raise ScenarioError(f"{where_key}: value {v!r} at t = {t} s is out of range; "
                                    f"allowed {lo:g} .. {hi:g} {fld.unit}")
        return [(float(t), float(v)) for t, v in value]
    raise AssertionError(kind)


def check_table(table: Any, section: str, where: str) -> dict[tuple[str, str], Any]:
    if not isinstance(table, dict):
        raise ScenarioError(f"{where}: [{section}] must be a table")
    fields = SCHEMA[section]
    out = {}
    for key, value in table.items():
        if f"{section}.{key}" in LAW_TABLES:
            out.update(check_law_table(value, f"{section}.{key}", where))
            continue
        if (section, key) in RENAMED:
            raise ScenarioError(f"{where}: {fmt_key(section, key)} is now {RENAMED[section, key]}")
        if key not in fields:
            raise ScenarioError(f"{where}: unknown key {fmt_key(section, key)!r}; allowed keys "
                                f"{'at top level' if not section else f'in [{section}]'}: "
                                + ", ".join(fields))
        out[(section, key)] = check_value(fields[key], section, key, value, where)
    return out


def check_law_value(section: str, key: str, value: Any, where: str) -> float:
    """A law parameter's type (a number); its name and range are the law's (hil.scenarios.laws)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value):
        raise ScenarioError(f"{where}: [{section}] {key} = {value!r} has the wrong type; a law's "
                            "parameters are numbers")
    return float(value)


def check_law_table(table: Any, section: str, where: str) -> dict[tuple[str, str], float]:
    if not isinstance(table, dict):
        raise ScenarioError(f"{where}: [{section}] must be a table of the law's parameters")
    return {(section, k): check_law_value(section, k, v, where) for k, v in table.items()}
