"""``Scenario``: one validated scenario, what the boards are built from.

Times in profiles and pushes count from the release (t = 0 when the master starts to balance).
A scenario with a ``[sweep]`` is several variants (``variants``), one per combination; the
command line's overrides and fault rules are validated like the file (``with_overrides``,
``with_faults``), and a campaign's axes too (``with_values``).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

from firmware.app.kalman import KalmanTuning
from firmware.app.laws.backstepping import BacksteppingGains
from firmware.app.motor_control import MotorControlConfig
from firmware.app.sensor_loss import SensorLossConfig
from firmware.app.yaw_pd import YawTuning
from firmware.config import MasterConfig
from hil.diag.requests import DiagStep
from hil.errors import ScenarioError
from hil.faults import kills, stalls
from hil.faults import rules as fault_rules
from hil.faults.rules import FaultRule, cli_table
from hil.scenarios import laws
from hil.scenarios.schema import (
    KALMAN_PRESETS,
    LAW_TABLES,
    SCHEMA,
    SECTIONS_AS_ARRAY,
    check_law_value,
    check_table,
    check_value,
    dotted,
)
from plant.drivetrain import HubMotorParams
from plant.params import Push, ScooterParams
from plant.profiles import Profile
from plant.sensors import SensorConfig


@dataclass(frozen=True)
class Scenario:
    path: Path | Traversable | None
    values: dict[tuple[str, str], Any]
    pushes: tuple[Push, ...] = ()
    faults: tuple[FaultRule, ...] = ()
    sweep: tuple[tuple[tuple[str, str], tuple[Any, ...]], ...] = ()
    label: str = ""
    diag: tuple[DiagStep, ...] = ()  # [[diag]]: a tester's requests, in time order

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
            law=laws.law_spec(self, "law"), yaw_law=laws.law_spec(self, "yaw_law"),
            pitch_model=laws.pitch_model(self),
            control_rate_hz=self.control_rate_hz, kalman=tuning, gains=gains,
            yaw=YawTuning(zeta=g("controller", "yaw_zeta"), omega_n=g("controller", "yaw_omega_n")),
            torque_limit_nm=g("controller", "torque_limit_nm"),
            gyro_calibration=g("controller", "gyro_calibration"),
            calibration_s=g("controller", "calibration_s"),
            accel_compensation=g("controller", "accel_compensation"),
            accel_comp_filter_s=g("controller", "accel_comp_filter_s"),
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
            values = {k: v for (_, k), v in check_table(table, "fault", at).items()}
            faults.append(fault_rules.from_values(values, len(faults) + 1, text, at))
        check_schedules(faults)
        return replace(self, faults=tuple(faults))

    def with_overrides(self, **overrides: Any) -> Scenario:
        """Top-level keys replaced (CLI --seed, --duration, --rate), validated like the file."""
        return self.with_values({("", k): v for k, v in overrides.items() if v is not None},
                                "command line")

    def with_law(self, name: str, where: str) -> Scenario:
        """Another balance law (``--law``): the scenario's [controller.params], its law's, go."""
        if name == self.get("controller", "law"):
            return self
        kept = {k: v for k, v in self.values.items() if k[0] != "controller.params"}
        return replace(self, values=kept).with_values({("controller", "law"): name}, where)

    def with_values(self, values: dict[tuple[str, str], Any], where: str) -> Scenario:
        """Keys ``(section, key)`` replaced (a campaign's axes), each validated like the file,
        and the result checked across fields; errors name ``where``."""
        merged = dict(self.values)
        for (section, key), value in values.items():
            if section in LAW_TABLES:  # a law's parameter: checked against the law (check_fields)
                merged[(section, key)] = check_law_value(section, key, value, where)
                continue
            if section not in SCHEMA or section in SECTIONS_AS_ARRAY or key not in SCHEMA[section]:
                raise ScenarioError(f"{where}: {dotted(section, key)!r} is not a scenario key")
            merged[(section, key)] = check_value(SCHEMA[section][key], section, key, value, where)
        out = replace(self, values=merged)
        check_fields(out, where)
        return out


def _or(value, default):
    return default if value is None else value


def check_fields(scenario: Scenario, where: str) -> None:
    """The cross-field checks the dataclasses make (a rider that does not fit, ...)."""
    try:
        scenario.scooter_params(), scenario.hub_motor_params()
        laws.check_laws(scenario.master_config())
        scenario.motor_control_config()
        scenario.sensor_config()
    except ValueError as exc:
        raise ScenarioError(f"{where}: {exc}") from None


def check_schedules(faults) -> None:
    """Kills and stalls that cannot happen (a board down already, the plant stalled): refused
    when the scenario is read, before any plan is built."""
    kills.schedule(faults)
    stalls.schedule(faults)
