"""states.png: a run's states.csv drawn, laid out like the paper's Fig. 7-12: pitch (truth and
the master's estimate), wheel torques, the adaptive estimates, yaw and speed. A sweep's folder
gets one figure with every variant overlaid. Needs the ``[plot]`` extra (matplotlib)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hil.errors import EscooterError
from hil.evidence.run_folder import STATES_CSV, STATES_PNG, SUMMARY_JSON, check_new_file, read_marker
from hil.evidence.states import read_states
from hil.extras import require
from plant.board import STATE_COLUMNS


def runs_in(folder: Path) -> list[tuple[str, dict[str, np.ndarray]]]:
    """(label, columns) of the run in folder, or of every variant of a sweep."""
    dirs = [folder] if (folder / STATES_CSV).exists() else sorted(
        d for d in folder.iterdir() if (d / STATES_CSV).exists())
    if not dirs:
        raise EscooterError(f"{folder}: no {STATES_CSV} here or in its sub-folders")
    out = []
    for d in dirs:
        try:
            rows = np.array(read_states(d / STATES_CSV), dtype=float)
        except (ValueError, UnicodeDecodeError):  # a truncated line, text that is no number
            raise EscooterError(f"{d / STATES_CSV}: not a states.csv this tool wrote (a line "
                                "that is cut short or not numbers)") from None
        if rows.size and rows.ndim != 2 or rows.ndim == 2 and rows.shape[1] != len(STATE_COLUMNS):
            raise EscooterError(f"{d / STATES_CSV}: rows of {len(STATE_COLUMNS)} columns expected")
        if rows.size == 0:
            raise EscooterError(f"{d / STATES_CSV}: no rows (the scooter was never released)")
        label = d.name if d != folder else ""
        try:
            label = json.loads((d / SUMMARY_JSON).read_text()).get("scenario", label)
        except (OSError, ValueError):
            pass
        out.append((label, {name: rows[:, i] for i, name in enumerate(STATE_COLUMNS)}))
    return out


def figure(runs):
    import matplotlib  # draw() made sure it is there

    matplotlib.use("Agg")  # files only: no display needed
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    ax_pitch, ax_torque, ax_adapt, ax_yaw = axes
    for label, c in runs:
        t = c["t"]
        ax_pitch.plot(t, np.degrees(c["theta"]), label=f"theta {label}".strip())
        ax_pitch.plot(t, np.degrees(c["theta_hat"]), "--", lw=0.8, label=f"theta_hat {label}".strip())
        ax_torque.plot(t, c["C_L"], label=f"C_L {label}".strip())
        ax_torque.plot(t, c["C_R"], lw=0.8, label=f"C_R {label}".strip())
        ax_adapt.plot(t, c["g1_hat"], label=f"g1_hat {label}".strip())
        ax_yaw.plot(t, np.degrees(c["delta"]), label=f"delta {label}".strip())
        ax_yaw.plot(t, c["x_dot"], lw=0.8, label=f"x_dot m/s {label}".strip())
    ax_tau = ax_adapt.twinx()
    for label, c in runs:
        ax_tau.plot(c["t"], c["tau_hat"], ":", color="k", lw=0.8)
    ax_tau.set_ylabel("tau_hat (dotted)")
    ax_pitch.axhspan(-0.5, 0.5, color="0.9", zorder=0)  # the settling band
    for ax, ylabel in zip(axes, ("pitch, deg", "wheel torque, N m", "g1_hat", "yaw deg / speed m/s")):
        ax.set_ylabel(ylabel)
        ax.grid(True, lw=0.3)
        ax.legend(fontsize=7, loc="upper right")
    ax_yaw.set_xlabel("time after release, s")
    fig.tight_layout()
    return fig


def draw(run: Path, output: Path | None = None) -> Path:
    """Draw ``run``'s states into ``output`` (default: ``run/states.png``, which only a run's
    own may be replaced); returns the path written."""
    require("plot", "plotting")  # the missing extra first, before the folder is looked at
    if not run.is_dir():
        raise EscooterError(f"{run}: no such run folder")
    runs = runs_in(run)
    out = output or run / STATES_PNG
    if not (out.name == STATES_PNG and read_marker(out.parent) is not None):
        check_new_file(out, "--output")  # only a run's own states.png is ever replaced
    fig = figure(runs)
    try:
        fig.savefig(out, dpi=110)
    except ValueError as exc:  # matplotlib: "Format 'xyz' is not supported"
        raise EscooterError(f"--output {out}: {' '.join(str(exc).split())}") from None
    except OSError as exc:
        raise EscooterError(f"--output {out}: cannot write it ({exc.strerror or exc})") from None
    return out
