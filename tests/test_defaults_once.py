"""Each default and range written once: the scenario schema reads them from the dataclasses and
constants they feed; the fault grammar reads back what it writes."""

from __future__ import annotations

import dataclasses

import pytest

from firmware.app.motor_control import MotorControlConfig
from firmware.config import CALIBRATION_S_RANGE, MasterConfig
from hil import scenarios as scenario_mod
from hil.errors import ScenarioError
from hil.faults import rules
from hil.faults.rules import cli_table, fault_text
from plant.drivetrain import HubMotorParams
from plant.params import RANGES, ScooterParams
from plant.sensors import SensorConfig

BARE = scenario_mod.Scenario(None, {})  # every key at the schema's default


def test_a_scenario_without_keys_builds_the_dataclasses_defaults():
    built = BARE.master_config()
    # The design model is the plant's linearisation (central differences, ~1e-12 off); the
    # firmware's default is the paper's closed form for the same riderless scooter.
    model, nominal = built.pitch_model, MasterConfig().pitch_model
    assert (model.a, model.b) == pytest.approx((nominal.a, nominal.b), rel=1e-9)
    assert dataclasses.replace(built, pitch_model=nominal) == MasterConfig()
    assert BARE.sensor_config() == SensorConfig()
    assert BARE.hub_motor_params() == HubMotorParams()
    assert BARE.motor_control_config() == MotorControlConfig()
    plant = BARE.scooter_params()
    for name in ("wheel_mass", "body_mass", "wheel_radius", "cog_distance", "track_width",
                 "fall_angle", "rider_mass", "rider_cog_height", "rider_gyration_radius"):
        assert getattr(plant, name) == getattr(ScooterParams(), name), name


def test_the_slave_is_built_for_its_motor_by_default():
    # One scenario key feeds both (the firmware's datasheet and the plant's motor).
    assert MotorControlConfig().torque_constant == HubMotorParams().torque_constant
    assert MotorControlConfig().bus_voltage_v == HubMotorParams().bus_voltage_v


@pytest.mark.parametrize("key,name", [("body_mass_kg", "body_mass"), ("wheel_mass_kg", "wheel_mass"),
                                      ("wheel_radius_m", "wheel_radius"),
                                      ("cog_distance_m", "cog_distance"),
                                      ("track_width_m", "track_width"),
                                      ("fall_angle_rad", "fall_angle")])
def test_plant_ranges_are_the_schemas(key, name):
    fld = scenario_mod.SCHEMA["plant"][key]
    assert fld.bounds == RANGES[name]
    lo, hi = RANGES[name]
    ScooterParams(**{name: hi})  # the edge is allowed
    with pytest.raises(ValueError, match=name):
        ScooterParams(**{name: hi * 1.01})


def test_calibration_range_is_the_firmwares():
    assert scenario_mod.SCHEMA["controller"]["calibration_s"].bounds == CALIBRATION_S_RANGE
    lo, hi = CALIBRATION_S_RANGE
    MasterConfig(calibration_s=lo)
    with pytest.raises(ValueError, match=r"calibration_s must be in \[0.05, 10\] s"):
        MasterConfig(calibration_s=lo * 0.99)
    with pytest.raises(ScenarioError, match=r"calibration_s = 10.5 is out of range; allowed 0.05 .. 10 s"):
        BARE.with_values({("controller", "calibration_s"): 10.5}, "test")


def test_the_schema_knows_every_fault_key_and_no_other():
    assert set(scenario_mod.SCHEMA["fault"]) == set(rules.KEYS)
    assert scenario_mod.SCHEMA["fault"]["kind"].choices == rules.KINDS


@pytest.mark.parametrize("table", [
    {"kind": "drop", "message": "PLANT_SENSORS", "p": 0.1},
    {"kind": "drop", "message": "0x080", "p": 0.123456789, "start_s": 1.0},  # :g would round
    {"kind": "delay", "delay_ms": 2.5, "jitter_ms": 1e-05, "board": "master", "direction": "tx"},
    {"kind": "corrupt", "valid_crc": True},
    {"kind": "corrupt", "bits": 3, "end_s": 12345678.9},  # :g would write 1.23457e+07
    {"kind": "drop", "burst": 1000000},
    {"kind": "kill", "board": "hmi", "start_s": 1, "restart_at_s": 2.0},
])
def test_fault_text_reads_back_the_same_table(table):
    back = cli_table(fault_text(table))
    assert back == table
    assert [type(v) for v in back.values()] == [type(v) for v in table.values()]


def test_fault_text_is_the_command_line_spelling():
    assert fault_text({"kind": "corrupt", "message": "PLANT_SENSORS", "valid_crc": True, "p": 0.05}) \
        == "corrupt message=PLANT_SENSORS valid_crc=true p=0.05"


def test_a_scenario_fault_table_and_its_text_make_the_same_rule():
    sc = scenario_mod.parse({"fault": [{"kind": "drop", "message": "PLANT_SENSORS", "p": 0.123456789,
                                        "start_s": 1.0}]})
    (rule,) = sc.faults
    (again,) = BARE.with_faults([rule.text]).faults
    assert again.identity == rule.identity  # same values, same types: the same random stream


def test_the_ecus_are_boards_by_the_same_names_and_the_dbcs_ecus():
    """The tester's ECUs (hil.diag) are the schema's boards under the same DBC nodes, and the
    nodes the DBC gives diagnostic responses: a board renamed in one place is caught here."""
    import can_dbc
    from hil.diag import ECU_NAMES

    assert all(scenario_mod.schema.BOARD_NAMES[b] == n for b, n in ECU_NAMES.items())
    assert list(ECU_NAMES.values()) == can_dbc.ecus(can_dbc.default_database())
