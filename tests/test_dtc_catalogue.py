"""Every DTC of the catalogue is set by what it stands for, and read back through UDS after the
ride (``result.dtcs``, the tester's read): a fault rule where one can cause it, else the
condition itself (a gyro with a bias, a fall)."""

from __future__ import annotations

import pytest

from firmware.diag import dtc as dtcs
from hil import api as sil
from tests.cli import first_fast

# DTC -> (board that holds it, a scenario or TOML text of a condition, fault rules)
CASES = {
    "SENSOR_TIMEOUT": ("master", "default",
                       ["drop message=PLANT_SENSORS board=master start_s=1 duration_s=1"]),
    "MOTOR_TIMEOUT": ("master", "default", ["kill board=motor-left start_s=1"]),
    "BAD_FRAMES": ("master", "default", ["corrupt message=PLANT_SENSORS board=master start_s=1"]),
    "COMMAND_TIMEOUT": ("motor-left", "default",
                        ["drop message=MASTER_TORQUE_CMD_L board=motor-left start_s=1 duration_s=0.1"]),
    # a wiring fault on the slave's analog inputs: its temperature and hall readings jump
    "OVER_TEMPERATURE": ("motor-left", "default",
                         ["corrupt message=PLANT_MOTOR_L_SENSE valid_crc=true start_s=1 duration_s=0.5"]),
    "OVER_SPEED": ("motor-left", "default",
                   ["corrupt message=PLANT_MOTOR_L_SENSE valid_crc=true start_s=1 duration_s=0.5"]),
    "MOTOR_FAULT": ("master", "default",
                    ["corrupt message=PLANT_MOTOR_L_SENSE valid_crc=true start_s=1 duration_s=0.5"]),
    "LOST_COMMUNICATION_MASTER": ("hmi", "default",
                                  ["drop message=MASTER_HEARTBEAT board=hmi start_s=1 duration_s=1"]),
    "LOST_COMMUNICATION_MOTOR_L": ("hmi", "default",
                                   ["drop message=MOTOR_L_HEARTBEAT board=hmi start_s=1 duration_s=1"]),
    "LOST_COMMUNICATION_MOTOR_R": ("hmi", "default",
                                   ["drop message=MOTOR_R_HEARTBEAT board=hmi start_s=1 duration_s=1"]),
    "CAN_BUS_OFF": ("motor-left", "default", ["bit_error board=motor-left start_s=1 duration_s=0.1"]),
    # a gyro whose zero-rate offset is past what "held still" allows
    "CALIBRATION_MOVED": ("master", "[sensors]\ngyro_bias_rad_s = 0.5\n", []),
    # a fall the master sees coming: motors too weak for a 0.1 rad start (4 N m against the
    # ~80 N m gravity puts on the body), on a plant that lets it lean past the 0.5 rad cutoff.
    # No fault rule does it any more: the default strategy rides out every sensor gap below
    # its permanent-loss limit, which then faults SENSOR_TIMEOUT first (docs/faults.md).
    "TILT_LIMIT": ("master", "[initial]\ntheta_rad = 0.1\n[plant]\nfall_angle_rad = 0.8\n"
                   "[controller]\ntorque_limit_nm = 2.0\n", []),
}
# only a defective law gives NaN: tests/test_boards.py's non-finite torque test sets this one
NOT_BY_A_RULE = {"NON_FINITE"}


def test_every_dtc_of_the_catalogue_has_its_case():
    assert set(CASES) | NOT_BY_A_RULE == {d.name for d in dtcs.CATALOGUE}
    for name, (board, _, _) in CASES.items():
        assert dtcs.BY_NAME[name].boards[0] in ("MASTER", "MOTOR_L", "MOTOR_R", "HMI")
        assert {"master": "MASTER", "motor-left": "MOTOR_L", "hmi": "HMI"}[board] in dtcs.BY_NAME[name].boards


@pytest.mark.parametrize("name", first_fast(3, list(CASES)))
def test_a_dtc_is_set_by_its_fault_and_read_through_uds(tmp_path, name):
    board, scenario, faults = CASES[name]
    if "\n" in scenario:
        path = tmp_path / "cond.toml"
        path.write_text('name = "condition"\nduration_s = 3.0\n' + scenario)
        scenario = path
    r = sil.run(scenario, faults, duration_s=3.0, out=tmp_path / "run")
    held = {d["name"]: d for d in r.dtcs(board)}
    assert name in held, (r.verdict, r.summary["dtcs"])
    d = held[name]
    assert d["dtc"] == dtcs.BY_NAME[name].code and d["confirmed"] and d["occurrences"] >= 1
    assert d["snapshot"] is not None and d["snapshot"]["time_s"] is not None
