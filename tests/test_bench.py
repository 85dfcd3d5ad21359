"""`escooter-sil bench`: every benchmark in one run, the table and the JSON keys users paste
into an issue. The figures are the benchmarks' business (printed, never asserted against a
speed); what is checked here is that they are there, consistent and of the right kind."""

from __future__ import annotations

import json
import shutil
import sys

import pytest

from hil.cli.bench import table
from hil.evidence.verdict import EXIT_STATUS
from tests.cli import escooter, read_summary


@pytest.mark.slow
def test_bench_json_has_every_figure_and_they_agree(tmp_path):
    res = escooter("bench", "--json", "--quick", cwd=tmp_path, timeout=900)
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
    assert text[0].startswith("escooter-sil bench --quick, ") and len(text) == 15
    assert any(line.startswith("lockstep") and f"{lock['period_us']:.0f} us" in line for line in text)
    # the CAN model's cost is the ratio of the two periods the table prints
    (model,) = [line for line in text if "--bus-model ideal" in line]
    assert f"{lock['period_us'] / lock['ideal_bus_period_us']:.2f}x" in model
    assert f"{lock['ideal_bus_period_us']:.0f} us per period on the ideal bus" in model


@pytest.mark.slow
def test_library_calls_timed_inside_a_run_are_every_call_and_put_back(tmp_path):
    """The in-run timing wraps the floor's calls for one run: it must see every one (a frame
    encoded and logged once each) and leave the libraries as they were for whatever runs next."""
    import can_dbc
    from hil import scenarios as scenario
    from hil.bench import lockstep_rtf

    before = [cls.__dict__[name] for _, cls, name in lockstep_rtf.library_calls()]
    sc = scenario.load("rest_10s").with_overrides(duration_s=0.5)
    got = lockstep_rtf.library_in_run(sc, can_dbc.default_database(), tmp_path)
    assert [cls.__dict__[name] for _, cls, name in lockstep_rtf.library_calls()] == before
    counts = read_summary(tmp_path)["frames_by_message"]
    frames = sum(counts.values())
    # the tester's read at the end: ISO-TP frames, built as bytes, not encoded by cantools
    diag = sum(n for name, n in counts.items() if name.startswith("DIAG_"))
    assert diag > 0 and got["cantools Message.encode"][0] == frames - diag
    assert got["python-can candump Logger"][0] == frames
    assert got["PitchKalman.step (filterpy)"][0] > 0
    assert all(seconds > 0 for _, seconds in got.values())


def test_without_dask_bench_runs_the_other_parts_and_its_row_names_the_extra(monkeypatch):
    """Dask is the campaign extra: without it bench still measures the rest, and the campaign
    row says how to install it instead of bench failing after its other parts (the figures of
    those parts are stand-ins here: only the campaign part is under test)."""
    from hil.bench import campaign_throughput, control_period, dump_rate, lockstep_rtf, realtime_holds
    from hil.cli.bench import measure

    monkeypatch.setitem(sys.modules, "distributed", None)  # as on a machine without the extra
    monkeypatch.setattr(lockstep_rtf, "measure", lambda *a, **k: {
        "scenario": "paper_fig12", "rate_hz": 500.0, "period_us": 380.0, "library_floor_us": 120.0,
        "library_in_run_us": 170.0, "realtime_factor": 5.2, "reference_loop_us": 10.0,
        "ideal_period_us": 320.0})
    monkeypatch.setattr(control_period, "measure", lambda *a, **k: {
        "plant": 40.0, "sensors": 18.0, "controller": 4.0})
    monkeypatch.setattr(realtime_holds, "floor_figures", lambda *a, **k: {
        "rate_hz": 500.0, "verdict": "stayed_up", "scheduling": ["fifo"], "lateness_p99_ms": 0.1,
        "lateness_max_ms": 1.0, "misses_per_10k": 0.0, "late_wakeups_per_10k": 0.0, "host": None})
    monkeypatch.setattr(dump_rate, "measure", lambda *a, **k: 7400.0)

    def no_run(*args, **kwargs):
        raise AssertionError("a campaign benchmark run started without Dask")

    monkeypatch.setattr(campaign_throughput.job, "execute", no_run)
    said = []
    f = measure(True, said.append)
    assert list(f["campaign"]) == ["not_measured"]
    assert "pip install 'escooter-sil[campaign]'" in f["campaign"]["not_measured"]
    assert any(text.startswith("campaign") for text in said)
    text = table(f).splitlines()
    (row,) = [line for line in text if line.startswith("campaign")]
    assert "not measured" in row and "pip install 'escooter-sil[campaign]'" in row
    assert len(text) == 15  # the same table, every other row there
