"""One figure style for every notebook, and the label that synthetic figures carry.

Use :func:`figure` to get a styled figure and :func:`mark_synthetic` on every
axes that shows synthetic data, so that a reader never mistakes it for field
data.
"""

from __future__ import annotations

from typing import Any

from leafkit.errors import choice

SYNTHETIC_LABEL = "SYNTHETIC DATA"

STYLE = {
    "figure.dpi": 110,
    "savefig.dpi": 150,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "font.size": 10,
    "axes.titlesize": 11,
    "legend.frameon": False,
    "image.cmap": "viridis",
}

LEAF_GREEN = "#3a7d2c"
THESIS_COLOR = "#c0392b"  # the thesis's own numbers
OURS_COLOR = "#1f4e79"  # leafkit's numbers


def use_style() -> None:
    """Apply leafkit's matplotlib style (idempotent)."""
    import matplotlib

    matplotlib.rcParams.update(STYLE)


def figure(*args: Any, **kwargs: Any):
    """``plt.subplots`` with leafkit's style applied; returns (fig, axes)."""
    import matplotlib.pyplot as plt

    use_style()
    kwargs.setdefault("layout", "constrained")
    return plt.subplots(*args, **kwargs)


# Where mark_synthetic can put its stamp: axes-fraction x, y and the text's alignment.
STAMP_CORNERS = {
    "lower right": (0.99, 0.01, "right", "bottom"),
    "lower left": (0.01, 0.01, "left", "bottom"),
    "upper right": (0.99, 0.99, "right", "top"),
    "upper left": (0.01, 0.99, "left", "top"),
}


def mark_synthetic(ax, text: str = SYNTHETIC_LABEL, loc: str = "lower right") -> None:
    """Stamp ``text`` in a corner of ``ax`` so the figure is never taken for field data.

    ``loc`` is the corner (one of :data:`STAMP_CORNERS`, as matplotlib's legend names them):
    choose one where the stamp hides no data, e.g. ``"upper right"`` over a bar chart whose
    last bars stand in the lower right.  Works on 3-D axes too (their ``text`` takes x, y, z;
    the stamp goes through ``text2D``).
    """
    choice("mark_synthetic: loc", loc, STAMP_CORNERS)
    x, y, ha, va = STAMP_CORNERS[loc]
    put = getattr(ax, "text2D", ax.text)
    put(
        x,
        y,
        text,
        transform=ax.transAxes,
        ha=ha,
        va=va,
        fontsize=8,
        color="white",
        bbox={"boxstyle": "round,pad=0.2", "facecolor": "#b03a2e", "alpha": 0.85, "linewidth": 0},
        zorder=10,
    )


def savefig(fig, path) -> None:
    """Save a figure atomically (PNG or SVG from the suffix)."""
    from leafkit.fsutil import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, bbox_inches="tight", format=str(path).rsplit(".", 1)[-1])
