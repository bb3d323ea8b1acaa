"""Figures, shared by the stages (which save them) and the notebooks (which show them).

Every function builds a :class:`matplotlib.figure.Figure` directly, without pyplot: no backend is chosen and no
global figure state is kept, so a stage draws headless and a notebook displays the same object inline.
"""

from __future__ import annotations

from pathlib import Path

from matplotlib.figure import Figure

from pipeline.io import atomic_path


def new_figure(width: float, height: float) -> Figure:
    return Figure(figsize=(width, height))


def save(fig: Figure, path: Path, dpi: int = 110) -> None:
    """Write ``fig`` as PNG, atomically."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
