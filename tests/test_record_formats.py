"""--record and replay in every format python-can has, the optional one (.mf4, through asammdf:
the [mf4] extra) refused early, in one line, where its package is missing."""

from __future__ import annotations

import can
import pytest
from can.io import MESSAGE_READERS, MESSAGE_WRITERS

from tests.cli import escooter, first_fast, refused

EXTRA = "pip install 'escooter-sil[mf4]'"


@pytest.mark.slow
def test_mf4_without_asammdf_is_refused_before_anything_runs(tmp_path):
    out = tmp_path / "run"
    refused(escooter("run", "--lockstep", "--duration", "0.2", "--out", out, "--record", out / "bus.mf4",
                     hide="asammdf"), EXTRA)
    assert not out.exists()  # no empty run folder left behind
    refused(escooter("run", "--duration", "0.2", "--out", out, "--record", tmp_path / "bus.mf4",
                     hide="asammdf"), EXTRA)  # real time: refused before five nodes start
    assert not out.exists()
    refused(escooter("dump", "--bus", "virtual:x", "--record", tmp_path / "x.mf4", hide="asammdf"), EXTRA)
    assert not (tmp_path / "x.mf4").exists()
    log = tmp_path / "capture.mf4"
    log.write_bytes(b"MDF     4.10    ")  # what an MF4 file starts with: not judged without asammdf
    res = escooter("replay", log, "--bus", "virtual:x", hide="asammdf")
    refused(res, EXTRA)
    assert "not a valid" not in res.stderr


@pytest.mark.slow
def test_an_mf4_recording_reads_back_as_the_runs_bus_log(tmp_path):
    pytest.importorskip("asammdf", reason="the [mf4] extra is not installed")
    out = tmp_path / "run"
    res = escooter("run", "--lockstep", "--scenario", "rest_10s", "--duration", "0.5", "--out", out,
                   "--record", out / "bus.mf4")
    assert res.returncode == 0, res.stderr[-2000:]

    def frames(path):
        return [(m.arbitration_id, bytes(m.data)) for m in can.LogReader(path)]

    bus_log = frames(out / "bus.log")
    assert len(bus_log) > 1000 and frames(out / "bus.mf4") == bus_log
    # and replay takes it like any other log
    res = escooter("replay", out / "bus.mf4", "--bus", "virtual:x", "--fast")
    assert res.returncode == 0 and f"replayed {len(bus_log)} frames" in res.stdout, res.stderr


@pytest.mark.parametrize("command,suffixes", first_fast(1, [
    ("run", MESSAGE_WRITERS), ("dump", MESSAGE_WRITERS), ("replay", MESSAGE_READERS)]))
def test_help_lists_every_suffix_the_command_takes(command, suffixes):
    res = escooter(command, "--help", timeout=60, env={"COLUMNS": "400", "PATH": ""})
    assert res.returncode == 0
    text = " ".join(res.stdout.split())
    for suffix in suffixes:
        assert suffix in text, (command, suffix)
    assert ".mf4 (needs the [mf4] extra)" in text
