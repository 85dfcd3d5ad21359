"""escooter-sil plot: the figure shows the run's data, and bad folders are refused."""

import struct

import numpy as np
import pytest

from hil.evidence.plot import figure, runs_in
from tests.cli import escooter


@pytest.mark.slow
def test_plot_shows_the_states_of_a_run(lockstep_run):
    r = lockstep_run("paper_fig7")
    fig = figure(runs_in(r.out))
    pitch, torque, adapt, yaw = fig.axes[:4]
    assert np.allclose(pitch.lines[0].get_ydata(), np.degrees(r["theta"]))
    assert np.allclose(pitch.lines[1].get_ydata(), np.degrees(r["theta_hat"]))
    assert np.allclose(torque.lines[0].get_ydata(), r["C_L"])
    assert np.allclose(adapt.lines[0].get_ydata(), r["g1_hat"])
    res = escooter("plot", r.out, timeout=120)
    assert res.returncode == 0, res.stderr
    png = (r.out / "states.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert struct.unpack(">II", png[16:24]) == (990, 1100)  # 9 x 10 in at 110 dpi


@pytest.mark.slow
def test_plot_overlays_every_variant_of_a_sweep(lockstep_run):
    runs = lockstep_run("paper_fig11")
    labels = [label for label, _ in runs_in(runs[0].out.parent)]
    assert len(labels) == 3 and all("yaw_zeta" in lbl for lbl in labels)


def test_plot_refuses_a_folder_without_states(tmp_path):
    res = escooter("plot", tmp_path, timeout=120)
    assert res.returncode == 2 and "no states.csv" in res.stderr and "Traceback" not in res.stderr
