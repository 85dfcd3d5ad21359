"""Scenario files (TOML): what to run, validated before anything runs.

Every key is declared in ``SCHEMA`` with its type, range, unit and default; an unknown key, a
wrong type or a value out of range raises ``ScenarioError`` naming the file, the key and what is
allowed. Times in profiles and pushes count from the release (t = 0 when the master starts to
balance). ``[sweep]`` lists keys with several values: the run repeats once per combination
(``paper_fig11`` sweeps the yaw damping). ``[[fault]]`` tables are fault rules
(``hil.faults.rules``), the same grammar as ``run --fault``; ``[[kill]]`` (board, t_s) is short
for a kill fault.
"""

from __future__ import annotations

import itertools
import math
import tomllib
from dataclasses import dataclass, replace
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

from firmware.app.backstepping import BacksteppingGains
from firmware.app import sensor_loss
from firmware.app.kalman import FIRMWARE_TUNING, PAPER_TUNING, KalmanTuning
from firmware.app.sensor_loss import SensorLossConfig
from firmware.app.yaw_pd import YawTuning
from firmware.config import CALIBRATION_S_RANGE, CONTROL_RATE_RANGE_HZ, MasterConfig
from firmware.app.motor_control import MotorControlConfig
from hil.errors import ScenarioError
from hil.faults import kills, rules as fault_rules
from hil.faults.rules import FaultRule, cli_table, fault_text
from plant.drivetrain import HubMotorParams
from plant.params import RANGES as PLANT_RANGES, Push, ScooterParams
from plant.profiles import Profile
from plant.sensors import ACCEL_MODELS, SensorConfig

# The boards by command-line name -> DBC node. Order = tick order within a period in lockstep.
BOARD_NAMES = {"plant": "PLANT", "master": "MASTER", "motor-left": "MOTOR_L",
               "motor-right": "MOTOR_R", "hmi": "HMI"}
SHIPPED = resources.files("hil.scenarios")  # installed with the package, wherever that is
BOARD_CHOICES = tuple(BOARD_NAMES)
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
        "end_s": F("float", None, 0, 600, "s", "window end after release (default: run end)"),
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
        "kalman": F("choice", DEFAULT_KALMAN, choices=tuple(KALMAN_PRESETS),
                    help="Kalman preset: " + ", ".join(
                        f"{name} Q=diag({t.q_angle:g},{t.q_bias:g})" for name, t in KALMAN_PRESETS.items())),
        "q_angle": F("float", None, 0, 10, "", "override Q[0,0]"),
        "q_bias": F("float", None, 0, 10, "", "override Q[1,1]"),
        "r": F("float", None, 1e-9, 100, "", "override R"),
        "gyro_calibration": F("bool", MasterConfig.gyro_calibration,
                              help="average the gyro offset while held"),
        "calibration_s": F("float", MasterConfig.calibration_s, *CALIBRATION_S_RANGE, "s",
                           "calibration time"),
        "accel_compensation": F("bool", MasterConfig.accel_compensation,
                                help="remove axle acceleration from the accelerometer"),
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
SECTIONS_AS_ARRAY = {"push", "kill", "fault"}
RENAMED = {("fault", "restart_s"): "restart_at_s: when the fresh board starts, a time after "
                                   "release like start_s (not a down-time)"}


def _fmt_key(section: str, key: str) -> str:
    return f"[{section}] {key}" if section else key


@dataclass(frozen=True)
class Scenario:
    path: Path | Traversable | None
    values: dict[tuple[str, str], Any]
    pushes: tuple[Push, ...] = ()
    faults: tuple[FaultRule, ...] = ()
    sweep: tuple[tuple[tuple[str, str], tuple[Any, ...]], ...] = ()
    label: str = ""

    # -- access -------------------------------------------------------------------------------
    def get(self, section: str, key: str) -> Any:
        if (section, key) in self.values:
            return self.values[(section, key)]
        return SCHEMA[section][key].default

    @property
    def name(self) -> str:
        return self.get("", "name") or (Path(self.path.name).stem if self.path else "default")

    @property
    def title(self) -> str:
        """The name, with the sweep combination of a variant: ``paper_fig11 [zeta=0.5]``."""
        return self.name + (f" [{self.label}]" if self.label else "")

    @property
    def duration_s(self) -> float:
        return float(self.get("", "duration_s"))

    @property
    def seed(self) -> int:
        return int(self.get("", "seed"))

    @property
    def control_rate_hz(self) -> float:
        return float(self.get("", "control_rate_hz"))

    @property
    def theta0(self) -> float:
        deg, rad = self.get("initial", "theta_deg"), self.get("initial", "theta_rad")
        return math.radians(deg) if deg is not None else float(rad or 0.0)

    @property
    def outages(self) -> tuple[kills.Outage, ...]:
        """The kill faults as one schedule (``hil.faults.kills``): a board dies at start_s, and
        a fresh one starts at restart_at_s."""
        return kills.schedule(self.faults)

    @property
    def paper(self) -> dict[str, Any]:
        return {k: v for (s, k), v in self.values.items() if s == "paper"}

    # -- builders for the boards --------------------------------------------------------------
    def scooter_params(self) -> ScooterParams:
        g = self.get
        lean = g("rider", "lean_deg")
        lean_profile = (Profile.from_points([(t, math.radians(v)) for t, v in lean],
                                            g("rider", "lean_kind")) if lean else Profile.constant(0.0))
        return ScooterParams(
            wheel_mass=g("plant", "wheel_mass_kg"), body_mass=g("plant", "body_mass_kg"),
            wheel_radius=g("plant", "wheel_radius_m"), cog_distance=g("plant", "cog_distance_m"),
            track_width=g("plant", "track_width_m"), fall_angle=g("plant", "fall_angle_rad"),
            rider_mass=g("rider", "mass_kg"), rider_cog_height=g("rider", "cog_height_m"),
            rider_gyration_radius=g("rider", "gyration_radius_m"), rider_lean=lean_profile,
            pushes=self.pushes)

    def handlebar_profile(self) -> Profile:
        pts = self.get("handlebar", "angle_deg")
        if not pts:
            return Profile.constant(0.0)
        return Profile.from_points([(t, math.radians(v)) for t, v in pts], self.get("handlebar", "kind"))

    def sensor_config(self) -> SensorConfig:
        g = self.get
        return SensorConfig(
            accel_model=g("sensors", "accel_model"), mount_height_m=g("sensors", "mount_height_m"),
            accel_noise_g=g("sensors", "accel_noise_g"), gyro_noise_rad_s=g("sensors", "gyro_noise_rad_s"),
            gyro_bias_rad_s=g("sensors", "gyro_bias_rad_s"), pot_noise_v=g("sensors", "pot_noise_v"),
            hall_noise_rad_s=g("sensors", "hall_noise_rad_s"))

    def master_config(self) -> MasterConfig:
        g = self.get
        base = KALMAN_PRESETS[g("controller", "kalman")]
        tuning = KalmanTuning(
            q_angle=_or(g("controller", "q_angle"), base.q_angle),
            q_bias=_or(g("controller", "q_bias"), base.q_bias),
            r=_or(g("controller", "r"), base.r), p0_angle=base.p0_angle, p0_bias=base.p0_bias)
        gains = BacksteppingGains(k1=g("controller", "k1"), k2=g("controller", "k2"),
                                  c1=g("controller", "c1"), k4=g("controller", "k4"),
                                  k5=g("controller", "k5"), g1_hat0=g("controller", "g1_hat0"))
        return MasterConfig(
            control_rate_hz=self.control_rate_hz, kalman=tuning, gains=gains,
            yaw=YawTuning(zeta=g("controller", "yaw_zeta"), omega_n=g("controller", "yaw_omega_n")),
            torque_limit_nm=g("controller", "torque_limit_nm"),
            gyro_calibration=g("controller", "gyro_calibration"),
            calibration_s=g("controller", "calibration_s"),
            accel_compensation=g("controller", "accel_compensation"),
            imu_height_m=g("controller", "imu_height_m"),
            handlebar_yaw_gain=g("controller", "handlebar_yaw_gain"),
            sensor_loss=SensorLossConfig(g("controller", "sensor_loss"),
                                         g("controller", "sensor_loss_limit_s"),
                                         g("controller", "sensor_predict_s")))

    def hub_motor_params(self) -> HubMotorParams:
        """The physical motors and power stages (plant)."""
        g = self.get
        return HubMotorParams(
            torque_constant=g("motor", "torque_constant"), bus_voltage_v=g("motor", "bus_voltage_v"),
            phase_resistance_ohm=g("motor", "phase_resistance_ohm"),
            current_loop_tau_s=g("motor", "torque_tau_s"))

    def motor_control_config(self) -> MotorControlConfig:
        """What the motor slaves' firmware is built with: the datasheet values of its motor."""
        g = self.get
        return MotorControlConfig(
            torque_constant=g("motor", "torque_constant"), torque_limit_nm=g("motor", "torque_limit_nm"),
            current_limit_a=g("motor", "current_limit_a"), bus_voltage_v=g("motor", "bus_voltage_v"))

    # -- variants and overrides ---------------------------------------------------------------
    def variants(self) -> list[Scenario]:
        """One scenario per combination of the [sweep] values (just self without a sweep)."""
        if not self.sweep:
            return [self]
        keys = [k for k, _ in self.sweep]
        out = []
        for combo in itertools.product(*(vals for _, vals in self.sweep)):
            values = dict(self.values)
            values.update(zip(keys, combo))
            label = ",".join(f"{k[1]}={v:g}" if isinstance(v, (int, float)) else f"{k[1]}={v}"
                             for k, v in zip(keys, combo))
            out.append(replace(self, values=values, sweep=(), label=label))
        return out

    def with_faults(self, texts, where: str | None = None) -> Scenario:
        """Fault rules given on the command line (``--fault "KIND key=value ..."``), after the
        scenario's own, validated with the same schema; errors name ``where`` (default: the
        option as given)."""
        faults = list(self.faults)
        for text in texts or ():
            at = where or f"--fault {text!r}"
            table = cli_table(text)
            values = {k: v for (_, k), v in _check_table(table, "fault", at).items()}
            faults.append(fault_rules.from_values(values, len(faults) + 1, text, at))
        kills.schedule(faults)  # kills that cannot happen (a board down already): refused now
        return replace(self, faults=tuple(faults))

    def with_overrides(self, **overrides: Any) -> Scenario:
        """Top-level keys replaced (CLI --seed, --duration, --rate), validated like the file."""
        return self.with_values({("", k): v for k, v in overrides.items() if v is not None},
                                "command line")

    def with_values(self, values: dict[tuple[str, str], Any], where: str) -> Scenario:
        """Keys ``(section, key)`` replaced (a campaign's axes), each validated like the file,
        and the result checked across fields; errors name ``where``."""
        merged = dict(self.values)
        for (section, key), value in values.items():
            if section not in SCHEMA or section in SECTIONS_AS_ARRAY or key not in SCHEMA[section]:
                raise ScenarioError(f"{where}: {_dotted(section, key)!r} is not a scenario key")
            merged[(section, key)] = _check_value(SCHEMA[section][key], section, key, value, where)
        out = replace(self, values=merged)
        _check_fields(out, where)
        return out


def _dotted(section: str, key: str) -> str:
    return f"{section}.{key}" if section else key


def _or(value, default):
    return default if value is None else value


def _check_value(fld: Field, section: str, key: str, value: Any, where: str) -> Any:
    where_key = f"{where}: {_fmt_key(section, key)}"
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


def _check_table(table: Any, section: str, where: str) -> dict[tuple[str, str], Any]:
    if not isinstance(table, dict):
        raise ScenarioError(f"{where}: [{section}] must be a table")
    fields = SCHEMA[section]
    out = {}
    for key, value in table.items():
        if (section, key) in RENAMED:
            raise ScenarioError(f"{where}: {_fmt_key(section, key)} is now {RENAMED[section, key]}")
        if key not in fields:
            raise ScenarioError(f"{where}: unknown key {_fmt_key(section, key)!r}; allowed keys "
                                f"{'at top level' if not section else f'in [{section}]'}: "
                                + ", ".join(fields))
        out[(section, key)] = _check_value(fields[key], section, key, value, where)
    return out


def parse(data: dict, where: str = "<scenario>", path: Path | Traversable | None = None) -> Scenario:
    values: dict[tuple[str, str], Any] = {}
    pushes: list[Push] = []
    faults: list[FaultRule] = []  # [[fault]] and [[kill]] in the file's order: their indices
    sweep: list[tuple[tuple[str, str], tuple[Any, ...]]] = []
    top = {}
    for key, value in data.items():
        if key == "sweep":
            sweep = _sweep(value, where)
        elif key in SECTIONS_AS_ARRAY:
            _add_array(key, value, where, pushes, faults)
        elif key in SCHEMA and key != "":
            values.update(_check_table(value, key, where))
        else:
            top[key] = value
    values.update(_check_table(top, "", where))
    if ("initial", "theta_deg") in values and ("initial", "theta_rad") in values:
        raise ScenarioError(f"{where}: give [initial] theta_deg or theta_rad, not both")
    try:
        kills.schedule(faults)
    except ScenarioError as exc:
        raise ScenarioError(f"{where}: {exc}") from None
    scenario = Scenario(path, values, tuple(pushes), tuple(faults), tuple(sweep))
    for variant in scenario.variants():
        _check_fields(variant, where)
    return scenario


def _sweep(table: Any, where: str) -> list[tuple[tuple[str, str], tuple[Any, ...]]]:
    """[sweep]: each 'section.key' with its values, each value checked like the file's."""
    if not isinstance(table, dict):
        raise ScenarioError(f"{where}: [sweep] must be a table of 'section.key' = [values]")
    sweep = []
    for dotted, options in table.items():
        section, _, name = dotted.rpartition(".")
        if section not in SCHEMA or section in SECTIONS_AS_ARRAY or name not in SCHEMA[section]:
            raise ScenarioError(f"{where}: [sweep] key {dotted!r} is not a scenario key "
                                "(write it as 'section.key', e.g. 'controller.yaw_zeta')")
        if not isinstance(options, list) or not options:
            raise ScenarioError(f"{where}: [sweep] {dotted} must be a non-empty list of values")
        checked = tuple(_check_value(SCHEMA[section][name], section, name, v, where)
                        for v in options)
        sweep.append(((section, name), checked))
    return sweep


def _add_array(key: str, tables: Any, where: str, pushes: list[Push], faults: list[FaultRule]) -> None:
    """[[push]], [[fault]] or [[kill]] tables, appended to ``pushes`` or ``faults`` (a kill is
    a kill fault)."""
    if not isinstance(tables, list):
        raise ScenarioError(f"{where}: '{key}' must be an array of tables ([[{key}]])")
    for i, item in enumerate(tables):
        entry = _check_table(item, key, f"{where} ([[{key}]] #{i + 1})")
        g = {k: v for (_, k), v in entry.items()}
        if key == "fault":
            faults.append(fault_rules.from_values(g, len(faults) + 1, fault_text(g),
                                                  f"{where} ([[fault]] #{i + 1})"))
            continue
        required = ("t_s", "force_n") if key == "push" else ("board", "t_s")
        missing = [k for k in required if k not in g]
        if missing:
            raise ScenarioError(f"{where}: [[{key}]] #{i + 1} lacks {', '.join(missing)}")
        if key == "push":
            pushes.append(Push(g["t_s"], g.get("duration_s", SCHEMA["push"]["duration_s"].default),
                               g["force_n"], g.get("height_m")))
        else:
            kill = {"kind": "kill", "board": g["board"], "start_s": g["t_s"]}
            faults.append(fault_rules.from_values(kill, len(faults) + 1, fault_text(kill), where))


def _check_fields(scenario: Scenario, where: str) -> None:
    """The cross-field checks the dataclasses make (a rider that does not fit, ...)."""
    try:
        scenario.scooter_params(), scenario.master_config(), scenario.hub_motor_params()
        scenario.motor_control_config()
        scenario.sensor_config()
    except ValueError as exc:
        raise ScenarioError(f"{where}: {exc}") from None


def load(path: str | Path | Traversable) -> Scenario:
    """Read and validate a scenario file; a bare name (``push_recovery``) is a shipped one."""
    p = resolve(path) if isinstance(path, (str, Path)) else path
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        names = f"; shipped scenarios: {', '.join(shipped_names())}" if not Path(p.name).suffix else ""
        raise ScenarioError(f"{path}: cannot read scenario ({exc.strerror or exc}{names})") from None
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{p}: not UTF-8 text (byte {exc.start}); a scenario is a TOML file") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{p}: not valid TOML ({exc})") from None
    return parse(data, str(p), p)


def resolve(path: str | Path, shipped: Traversable = SHIPPED) -> Path | Traversable:
    """A path as given, or the shipped file a bare name (``push_recovery``) names."""
    p = Path(path)
    if p.is_file() or p.suffix:  # a folder of that name is no scenario: the shipped one is meant
        return p
    return shipped_file(str(path), shipped) or p


def shipped_file(name: str, shipped: Traversable = SHIPPED) -> Traversable | None:
    """The shipped ``NAME.toml`` of a bare name (no folder, no suffix); None if there is none."""
    if Path(name).name != name or Path(name).suffix:
        return None
    found = shipped / f"{name}.toml"
    return found if found.is_file() else None


def shipped_names(shipped: Traversable = SHIPPED) -> list[str]:
    return sorted(Path(f.name).stem for f in shipped.iterdir() if f.name.endswith(".toml"))


DEFAULT_NAME = "default"


def default() -> Scenario:
    """The shipped ``default.toml``: the ride ``escooter-sil run`` makes without --scenario."""
    return load(SHIPPED / f"{DEFAULT_NAME}.toml")
