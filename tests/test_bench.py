"""`escooter-sil bench`: every benchmark in one run, the table and the JSON keys users paste
into an issue. The figures are the benchmarks' business (printed, never asserted against a
speed); what is checked here is that they are there, consistent and of the right kind."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest

from hil.cli.bench import table
from hil.verdict import EXIT_STATUS



def test_bench_json_has_every_figure_and_they_agree(tmp_path):
    res = subprocess.run([sys.executable, "-m", "hil.cli.main", "bench", "--json", "--quick"],
                         cwd=tmp_path, capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    f = json.loads(res.stdout)
    lock, rt, dump, machine = f["lockstep"], f["realtime"], f["dump"], f["machine"]
    assert 0 < lock["library_floor_us"] < lock["period_us"]  # our code costs something too
    # one figure two ways: the factor is the control period over the wall time per period
    assert lock["realtime_factor"] * lock["period_us"] == pytest.approx(1e6 / lock["rate_hz"], rel=1e-9)
    assert lock["period_over_floor"] == lock["period_us"] / lock["library_floor_us"]
    # the plant, sensors and controller are our code inside the period, beside the floor
    assert 0 < lock["model_us"] < lock["period_us"] - lock["library_floor_us"]
    assert 0 < lock["library_in_run_us"] < lock["period_us"]
    assert rt["verdict"] in EXIT_STATUS and rt["rate_hz"] == 500.0
    assert 0 <= rt["lateness_p99_ms"] <= rt["lateness_max_ms"]
    assert rt["misses_per_10k"] >= 0 and rt["late_wakeups_per_10k"] >= 0
    assert (rt["host"] is not None) == (shutil.which("cyclictest") is not None)
    assert dump["lossless_fps"] is None or dump["lossless_fps"] > 0.5 * min(dump["rates_tried"])
    assert machine["reference_loop_us"] > 0 and machine["cores"] >= 1 and machine["quick"]
    assert 0 < f["campaign"]["efficiency"] <= 1.5
    text = table(f).splitlines()
    assert text[0].startswith("escooter-sil bench --quick, ") and len(text) == 14
    assert any(line.startswith("lockstep") and f"{lock['period_us']:.0f} us" in line for line in text)


def test_library_calls_timed_inside_a_run_are_every_call_and_put_back(tmp_path):
    """The in-run timing wraps the floor's calls for one run: it must see every one (a frame
    encoded and logged once each) and leave the libraries as they were for whatever runs next."""
    import can_dbc
    from bench import lockstep_rtf
    from hil import scenario

    before = [cls.__dict__[name] for _, cls, name in lockstep_rtf.library_calls()]
    sc = scenario.load("rest_10s").with_overrides(duration_s=0.5)
    got = lockstep_rtf.library_in_run(sc, can_dbc.default_database(), tmp_path)
    assert [cls.__dict__[name] for _, cls, name in lockstep_rtf.library_calls()] == before
    frames = sum(json.loads((tmp_path / "summary.json").read_text())["frames_by_message"].values())
    assert got["cantools Message.encode"][0] == frames
    assert got["python-can candump Logger"][0] == frames
    assert got["PitchKalman.step (filterpy)"][0] > 0
    assert all(seconds > 0 for _, seconds in got.values())
