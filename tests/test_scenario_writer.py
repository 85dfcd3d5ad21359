"""hil.scenarios.writer: a Scenario written as TOML reads back as the same scenario."""

from __future__ import annotations

import tomllib
from dataclasses import replace

import pytest

from hil.scenarios import files
from hil.scenarios.scenario import Scenario
from hil.scenarios.writer import fault_table, to_toml

FAULTS = [
    "drop message=PLANT_SENSORS start_s=1.0 end_s=1.3",
    "kill board=motor-left start_s=2 restart_at_s=3.5",
    "delay message=MASTER_TORQUE_CMD_L delay_ms=3 jitter_ms=1 p=0.5",
    "babble message=0x001 load=0.3 start_s=1 end_s=2",
    "drop p_good_bad=0.01 p_bad_good=0.3 loss_bad=0.9 start_s=0.5 duration_s=2",
    "corrupt message=PLANT_SENSORS valid_crc=true start_s=1.5 end_s=1.6",
    "stall board=master start_s=4 duration_ms=25",
    "bus_dominant start_s=3 duration_s=0.002",
]


def read_back(scenario: Scenario, header: str | None = None) -> Scenario:
    return files.parse(tomllib.loads(to_toml(scenario, header)))


def assert_same(again: Scenario, scenario: Scenario) -> None:
    assert again.values == scenario.values
    assert {k: type(v) for k, v in again.values.items()} == {k: type(v) for k, v in scenario.values.items()}
    assert again.pushes == scenario.pushes
    assert [replace(f, text="", index=0) for f in again.faults] == \
           [replace(f, text="", index=0) for f in scenario.faults]
    assert again.diag == scenario.diag
    assert again.sweep == scenario.sweep


@pytest.mark.parametrize("name", files.shipped_names())
def test_every_shipped_scenario_reads_back_the_same(name):
    scenario = files.load(name)
    assert_same(read_back(scenario), scenario)


def test_pushes_and_faults_of_every_kind_read_back_the_same_and_in_order():
    base = files.load("push_recovery")
    scenario = replace(base, pushes=(*base.pushes, replace(base.pushes[0], t_start=3.25,
                                                           force_n=-400.0, height_m=0.6)))
    scenario = scenario.with_faults(FAULTS)
    again = read_back(scenario)
    assert_same(again, scenario)
    assert len(again.faults) == len(FAULTS)
    assert [f.index for f in again.faults] == [f.index for f in scenario.faults]
    # The rules' text reads back as written, and the rule's own spelling is kept in a comment.
    assert [f.text for f in again.faults] == FAULTS
    assert all(f"# --fault {text}\n[[fault]]" in to_toml(scenario) for text in FAULTS)


def test_a_window_by_its_duration_stays_one():
    rule = files.default().with_faults(["bus_dominant start_s=3 duration_s=0.002"]).faults[-1]
    assert fault_table(rule) == {"kind": "bus_dominant", "start_s": 3, "duration_s": 0.002}


def test_a_rule_whose_text_does_not_read_back_is_written_from_its_fields():
    rule = files.default().with_faults(["drop message=PLANT_SENSORS p=0.25"]).faults[-1]
    odd = replace(rule, text="dropped some sensor frames")  # a caller's own label
    assert fault_table(odd) == {"kind": "drop", "message": "PLANT_SENSORS", "p": 0.25}
    again = read_back(replace(files.default(), faults=(odd,)))
    assert replace(again.faults[0], text="") == replace(odd, text="")


def test_a_kill_table_is_written_as_a_kill_fault():
    text = 'duration_s = 5.0\n[[kill]]\nboard = "hmi"\nt_s = 1.25\n[[fault]]\nkind = "drop"\np = 0.1\n'
    scenario = files.parse(tomllib.loads(text))
    written = to_toml(scenario)
    assert "[[kill]]" not in written
    assert_same(read_back(scenario), scenario)


def test_a_sweep_reads_back_the_same():
    scenario = files.load("paper_fig11")
    assert scenario.sweep
    written = to_toml(scenario)
    assert '[sweep]\n"controller.yaw_zeta" = [0.5, 1.0, 2.0]' in written
    again = read_back(scenario)
    assert_same(again, scenario)
    assert [v.values for v in again.variants()] == [v.values for v in scenario.variants()]


def test_a_top_level_sweep_key_reads_back():
    scenario = files.parse(tomllib.loads('[sweep]\nseed = [1, 2, 3]\n"rider.mass_kg" = [60.0, 90]\n'))
    assert_same(read_back(scenario), scenario)


def test_diag_steps_read_back_the_same():
    text = ('[[diag]]\nt_s = 2.0\nboard = "master"\nrequest = "read software_version"\n'
            '[[diag]]\nt_s = 0.5\nboard = "hmi"\nrequest = "read-dtc"\n'
            '[[diag]]\nt_s = 3\nboard = "motor-left"\nrequest = "session extended"\n')
    scenario = files.parse(tomllib.loads(text))
    assert len(scenario.diag) == 3
    assert_same(read_back(scenario), scenario)


def test_a_laws_parameters_are_written_as_their_own_table():
    scenario = files.parse(tomllib.loads('[controller]\nlaw = "pd"\n[controller.params]\nkp = 3.0\n'))
    written = to_toml(scenario)
    assert '[controller]\nlaw = "pd"\n\n[controller.params]\nkp = 3.0' in written
    assert_same(read_back(scenario), scenario)


def test_floats_read_back_bit_for_bit():
    scenario = files.default().with_values({("controller", "yaw_zeta"): 0.1 + 0.2,
                                            ("controller", "r"): 1e-05,
                                            ("sensors", "gyro_bias_rad_s"): -1 / 3}, "test")
    written = to_toml(scenario)
    assert "yaw_zeta = 0.30000000000000004" in written and "r = 1e-05" in written
    again = read_back(scenario)
    assert again.get("controller", "yaw_zeta") == 0.1 + 0.2
    assert_same(again, scenario)


def test_a_profile_with_two_points_at_one_time_reads_back_and_loads(tmp_path):
    scenario = files.default().with_values({("rider", "lean_deg"): [[0.0, 0.0], [3.0, 0.0], [3.0, 1.5]]},
                                           "test")
    assert "lean_deg = [[0.0, 0.0], [3.0, 0.0], [3.0, 1.5]]" in to_toml(scenario)
    path = tmp_path / "ride.toml"
    path.write_text(to_toml(scenario, header="Saved from the live page"), encoding="utf-8")
    again = files.load(path)
    assert_same(again, scenario)
    again.scooter_params()  # the boards are built from it


def test_strings_are_escaped_and_the_header_is_comments():
    description = 'a "quoted" ride\\with\ta tab, a newline\nand \u00e9\u00e8 \U0001f6f4 \x7f\x01'
    scenario = files.default().with_values({("", "description"): description}, "test")
    written = to_toml(scenario, header="Saved ride\n\nseed 1\x00")
    assert written.startswith("# Saved ride\n#\n# seed 1\n\n")
    again = read_back(scenario)
    assert again.get("", "description") == description
    assert_same(again, scenario)


def test_a_scenario_with_nothing_given_reads_back_empty():
    scenario = Scenario(None, {})
    assert to_toml(scenario) == "\n"
    assert_same(read_back(scenario), scenario)


def test_a_key_no_file_can_hold_is_refused():
    with pytest.raises(ValueError, match="not scenario keys"):
        to_toml(Scenario(None, {("bogus", "x"): 1.0}))
