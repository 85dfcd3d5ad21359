"""What a user gets wrong is refused with one line on stderr, exit status 2, no traceback, and
nothing recorded lost: no partial output left behind. The bus cases (multicast scope, in-process
buses, a missing interface) are in test_realtime.py, --out and --overwrite in test_run_folder.py,
the record formats in test_record_formats.py."""

from __future__ import annotations

import os

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import can_dbc
from hil import scenarios as scenario_mod
from hil.errors import EscooterError
from hil.tools.dump import Decoder
from hil.tools.replay import read_log
from tests.cli import escooter, refused, short_run

# -- inputs that are not what they claim ----------------------------------------------------

def test_a_scenario_that_is_not_utf8(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_bytes(b"duration_s = 1.0\n# \xff\xfe latin-1 noise\n")
    refused(escooter("run", "--lockstep", "--scenario", bad, "--out", tmp_path / "out"), "not UTF-8 text")
    assert not (tmp_path / "out").exists()


def test_a_dbc_whose_signal_was_renamed_is_refused_before_the_run(tmp_path):
    dbc = tmp_path / "renamed.dbc"
    dbc.write_text(can_dbc.DBC_PATH.read_text(encoding="cp1252").replace(" TorqueCmd ", " TorqueCommand "),
                   encoding="cp1252")
    refused(short_run(tmp_path / "out", "--dbc", dbc), "MASTER_TORQUE_CMD_L lacks the signal TorqueCmd")
    assert not (tmp_path / "out").exists()


def test_a_binary_file_given_as_dbc_is_named_not_echoed(tmp_path):
    junk = tmp_path / "junk.dbc"
    junk.write_bytes(bytes(range(256)) * 4)
    res = escooter("dbc", "--dbc", junk)
    refused(res, "a binary file, not a DBC")
    assert len(res.stderr) < 200


@pytest.mark.parametrize("bitrate", ["0", "-500000"])
def test_dbc_refuses_a_bitrate_that_is_no_bitrate(bitrate):
    refused(escooter("dbc", "--bitrate", bitrate), f"--bitrate {bitrate}: give a bus bitrate")


def test_dump_decode_names_a_frame_longer_than_its_message():
    import can

    db = can_dbc.default_database()
    cmd = db.get_message_by_name("MASTER_TORQUE_CMD_L")
    long = can.Message(arbitration_id=cmd.frame_id, data=bytes(cmd.length + 2), is_extended_id=False)
    assert Decoder(db)(long) == (f"MASTER_TORQUE_CMD_L (wrong length: {cmd.length + 2} bytes, "
                                 f"the DBC says {cmd.length})")


# -- where the outputs go -------------------------------------------------------------------

@pytest.mark.slow
def test_out_that_is_a_file_under_a_file_or_unwritable(tmp_path):
    a_file = tmp_path / "file"
    a_file.write_text("mine\n")
    refused(short_run(a_file), "is a file, not a folder")
    refused(short_run(a_file / "run"), "cannot write there")
    assert a_file.read_text() == "mine\n"
    refused(short_run("/proc/escooter-x"), "cannot write there")


@pytest.mark.parametrize("record,expect", [
    ("bus.xyz", "python-can writes no .xyz log"),
    ("missing/bus.asc", "no folder"),
])
def test_record_with_an_unknown_suffix_or_a_missing_folder(tmp_path, record, expect):
    out = tmp_path / "out"
    refused(short_run(out, "--record", tmp_path / record), expect)
    assert not out.exists()  # no empty bus.log and hmi.log left behind


# -- plot -----------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def a_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("plot") / "run"
    assert short_run(out).returncode == 0
    return out


@pytest.mark.parametrize("damage", ["truncated", "binary"])
@pytest.mark.slow
def test_plot_of_a_damaged_states_csv(a_run, tmp_path, damage):
    run = tmp_path / "run"
    run.mkdir()
    text = (a_run / "states.csv").read_text()
    if damage == "truncated":
        (run / "states.csv").write_text(text[: len(text) // 2 + 7])  # cut in the middle of a line
    else:
        (run / "states.csv").write_bytes(b"\x89PNG\r\n\x1a\n" + os.urandom(256))
    refused(escooter("plot", run), "not a states.csv this tool wrote")
    assert not (run / "states.png").exists()


@pytest.mark.slow
def test_plot_never_overwrites_a_file_it_did_not_write(a_run, tmp_path):
    mine = tmp_path / "figure.png"
    mine.write_bytes(b"my figure")
    refused(escooter("plot", a_run, "--output", mine), f"--output {mine}: exists already")
    assert mine.read_bytes() == b"my figure"
    for _ in range(2):  # the run's own states.png, in the run's marked folder: replaced
        assert escooter("plot", a_run).returncode == 0
    assert (a_run / "states.png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.slow
def test_plot_with_a_bad_output(a_run, tmp_path):
    refused(escooter("plot", a_run, "--output", tmp_path / "states.xyz"), "--output")
    refused(escooter("plot", a_run, "--output", tmp_path / "no" / "such" / "states.png"), "cannot write it")


@pytest.mark.slow
def test_plot_and_run_plot_without_matplotlib_say_how_to_install_it(a_run, tmp_path):
    refused(escooter("plot", a_run, hide="matplotlib"), "pip install 'escooter-sil[plot]'")
    out = tmp_path / "out"
    refused(escooter("run", "--lockstep", "--duration", "0.2", "--plot", "--out", out, hide="matplotlib"),
            "--plot needs matplotlib")
    assert not out.exists()  # refused before the run, not after it


# -- the loaders never raise anything but the error root ------------------------------------

toml_values = st.recursive(
    st.one_of(st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True),
              st.text(max_size=12)),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=10), inner, max_size=4),
    max_leaves=12)
scenario_keys = st.sampled_from(
    ["duration_s", "seed", "control_rate_hz", "name", "bogus"]
    + [f"{section}.{key}" for section, fields in scenario_mod.SCHEMA.items() if section for key in fields])


def _scenario_tables(pairs) -> dict:
    data: dict = {}
    for dotted, value in pairs:
        section, _, key = dotted.rpartition(".")
        if section in scenario_mod.SECTIONS_AS_ARRAY:
            data.setdefault(section, [{}])[0][key] = value
        elif section:
            table = data.setdefault(section, {})
            if isinstance(table, dict):
                table[key] = value
        else:
            data[key] = value
    return data


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(scenario_keys, toml_values), max_size=8))
@pytest.mark.slow
def test_random_scenarios_load_or_raise_the_error_root(pairs):
    try:
        sc = scenario_mod.parse(_scenario_tables(pairs), "<random>")
    except EscooterError:
        return
    for variant in sc.variants():  # what loads must also build
        variant.master_config(), variant.scooter_params(), variant.sensor_config()


candump_lines = st.one_of(
    st.text(max_size=60),
    st.builds(lambda t, i, d: f"({t}) vcan0 {i}#{d}",
              st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(str), st.text(max_size=8)),
              st.one_of(st.integers(0, 2**32).map(lambda v: f"{v:X}"), st.text(max_size=9)),
              st.one_of(st.binary(max_size=70).map(bytes.hex), st.text(max_size=20))))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(candump_lines, min_size=1, max_size=5))
@pytest.mark.slow
def test_random_candump_lines_read_or_raise_the_error_root(tmp_path, lines):
    path = tmp_path / "random.log"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8", errors="surrogatepass")
    try:
        for _ in read_log(path):
            pass
    except EscooterError:
        pass
