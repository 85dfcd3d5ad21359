"""map.png: the fall rate over the matrix's two map axes, each cell marked falls/runs; with
``[map] longest``, the longest value of that axis survived in every run instead.

Cells of the other axes (if any) are pooled into the map's cells, and the title says so.
"""

from __future__ import annotations

from pathlib import Path

from hil.campaign.matrix import Matrix
from hil.campaign.results import Cell, cell_text, longest_survived
from hil.extras import require

MAP_PNG = "map.png"


def draw(path: Path, matrix: Matrix, summary: list[Cell]) -> Path:
    require("plot", "map.png")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    axes = dict(matrix.axes)
    x = matrix.map_axes[0] if matrix.map_axes else None
    y = matrix.map_axes[1] if len(matrix.map_axes) > 1 else None
    xs = [cell_text(v) for v in axes[x]] if x else [""]
    ys = [cell_text(v) for v in axes[y]] if y else [""]
    labels_in = 0.07 * max(map(len, ys))  # the y labels' width, beside the cells
    fig, ax = plt.subplots(figsize=(max(4.0, 1.2 + labels_in + 1.1 * len(xs)), 1.6 + 0.6 * len(ys)),
                           layout="constrained")
    if matrix.map_longest is not None:
        image, title, label = _longest(ax, matrix, summary, xs, ys)
    else:
        image, title, label = _fall_rate(ax, matrix, summary, (x, xs), (y, ys))
    ax.set_xticks(range(len(xs)), xs)
    if len(xs) > 3 and max(map(len, xs)) > 5:  # long labels side by side would overlap
        ax.tick_params(axis="x", labelrotation=30)
    ax.set_yticks(range(len(ys)), ys)
    ax.set_xlabel(x or "")
    ax.set_ylabel(y or "")
    pooled = [a for a in matrix.axis_names if a not in (*matrix.map_axes, matrix.map_longest)]
    if pooled:
        title += f"\npooled over {', '.join(pooled)} and {len(matrix.seeds)} seeds"
    ax.set_title(title, fontsize=10)
    fig.colorbar(image, ax=ax, label=label)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _fall_rate(ax, matrix: Matrix, summary: list[Cell], x_axis, y_axis):
    """Each cell's falls/runs, coloured by the rate: (image, title, colour bar label)."""
    import numpy as np

    (x, xs), (y, ys) = x_axis, y_axis
    falls = np.zeros((len(ys), len(xs)))
    runs = np.zeros((len(ys), len(xs)))
    late = np.zeros((len(ys), len(xs)))  # frames past their deadline, summed over the runs
    bus = any(c.bus_troubled for c in summary)
    for c in summary:
        values = dict(c.values)
        i = ys.index(values[y]) if y else 0
        j = xs.index(values[x]) if x else 0
        falls[i, j] += c.falls
        runs[i, j] += c.runs
        late[i, j] += sum(c.frames_late)
    rate = np.divide(falls, runs, out=np.full_like(falls, np.nan), where=runs > 0)
    image = ax.imshow(rate, cmap="Reds", vmin=0.0, vmax=1.0, aspect="auto")
    for i in range(len(ys)):
        for j in range(len(xs)):
            text = f"{int(falls[i, j])}/{int(runs[i, j])}" if runs[i, j] else "-"
            if bus and runs[i, j]:  # the bus's own limit, where some cell reached it
                text += f"\n{late[i, j] / runs[i, j]:.0f} late"
            ax.text(j, i, text, ha="center", va="center",
                    color="white" if rate[i, j] > 0.6 else "black", fontsize=9)
    title = f"{matrix.name}: fall rate (falls/runs, {len(matrix.seeds)} seeds per cell)"
    if bus:
        title += "\nand frames past their deadline per run"
    return image, title, "fall rate"


def _longest(ax, matrix: Matrix, summary: list[Cell], xs: list[str], ys: list[str]):
    """Each cell's longest value of [map] longest survived in every run: (image, title, label)."""
    import numpy as np

    assert matrix.map_longest is not None
    longest = longest_survived(matrix, summary)
    top = max(float(v) for v in dict(matrix.axes)[matrix.map_longest])
    value = np.full((len(ys), len(xs)), np.nan)
    for i, v in enumerate(ys):
        for j, u in enumerate(xs):
            got = longest.get((u, v))
            value[i, j] = 0.0 if got is None else float(got) if got else np.nan
            ax.text(j, i, "none" if got is None else got or "-", ha="center", va="center",
                    color="white" if value[i, j] > 0.6 * top else "black", fontsize=9)
    image = ax.imshow(value, cmap="Greens", vmin=0.0, vmax=top, aspect="auto")
    return (image, f"{matrix.name}: longest {matrix.map_longest}\nsurvived in every run",
            matrix.map_longest)
