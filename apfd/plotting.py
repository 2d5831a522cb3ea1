"""The one way apfd draws a PNG (matplotlib, Agg backend): the simulators' and the replays' plots.

::

    with plotting.figure(path, "UAV 1: speed vs time", "time (s)", "speed (m/s)") as ax:
        ax.plot(t, v, label="measured")

opens a figure, hands over its axes, then labels, grids, titles, adds the legend, saves at
110 dpi and closes the figure (also when the drawing raises). matplotlib is imported on the
first plot only: the daemon and the tools that do not plot never load it.
"""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

MAP_SIZE = (6.4, 6.4)  # north against east, equal axes
TIME_SIZE = (7.0, 3.6)  # a quantity against time
DPI = 110


def pyplot() -> Any:
    """matplotlib.pyplot on the Agg backend (files only, no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


@contextmanager
def figure(path: Path, title: str, xlabel: str | None = None, ylabel: str | None = None, *,
           size: tuple[float, float] = TIME_SIZE, equal: bool = False, legend: int | None = 8,
           ylim_bottom: float | None = None) -> Iterator[Any]:
    """One PNG at ``path``: yields the axes to draw on. ``equal``: a map (equal scales);
    ``legend``: its font size, None for no legend; ``ylim_bottom``: e.g. 0 for distances."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=size)
    try:
        yield ax
        if xlabel is not None:
            ax.set_xlabel(xlabel)
        if ylabel is not None:
            ax.set_ylabel(ylabel)
        if equal:
            ax.set_aspect("equal", adjustable="datalim")
        if ylim_bottom is not None:
            ax.set_ylim(bottom=ylim_bottom)
        ax.grid(True, alpha=0.3)
        ax.set_title(title, fontsize=9)
        if legend is not None:
            ax.legend(fontsize=legend)
        fig.tight_layout()
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=DPI)
    finally:
        plt.close(fig)
