"""The diagnosis's figure plumbing: a headless pyplot and one way to save a finished figure."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def pyplot():
    """matplotlib.pyplot on the Agg backend (the diagnosis runs without a display)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


LAYOUT_KEY = "rvio2-layout"  # the PNG text chunk that holds layout_problems (tests read it: every figure)
AXES_KEY = "rvio2-axes"  # the PNG text chunk that holds each panel's axis labels (JSON: [[x, y], ...])


def _texts(fig):
    """Every text a reader must see whole: the figure's titles, each axes' titles and axis labels."""
    out = [t for t in (getattr(fig, "_suptitle", None), getattr(fig, "_supxlabel", None),
                       getattr(fig, "_supylabel", None)) if t is not None]
    for ax in fig.axes:
        out += [ax.title, getattr(ax, "_left_title", None), getattr(ax, "_right_title", None),
                ax.xaxis.label, ax.yaxis.label]
    return [t for t in out if t is not None and t.get_visible() and t.get_text().strip()]


def layout_problems(fig) -> list[str]:
    """What a reader could not read in ``fig`` as drawn: a title or axis label cut by the figure's edge,
    tick labels of one axis that overprint each other (major and minor together, as on a log axis).
    From matplotlib's own bounding boxes, in pixels (1 px tolerance)."""
    renderer = fig.canvas.get_renderer()
    W, H = fig.bbox.width, fig.bbox.height
    problems = []
    for t in _texts(fig):
        bb = t.get_window_extent(renderer)
        if bb.x0 < -1 or bb.y0 < -1 or bb.x1 > W + 1 or bb.y1 > H + 1:
            problems.append(f"clipped: {t.get_text()[:60]!r}")
    for ax in fig.axes:
        if not ax.get_visible():
            continue
        for name, axis in (("x", ax.xaxis), ("y", ax.yaxis)):
            lo, hi = (ax.get_xlim() if name == "x" else ax.get_ylim())
            lo, hi = min(lo, hi), max(lo, hi)
            boxes = []
            for tick in [*axis.get_major_ticks(), *axis.get_minor_ticks()]:
                label = tick.label1
                if not (label.get_visible() and tick.get_visible() and label.get_text().strip()):
                    continue
                if not lo <= tick.get_loc() <= hi:  # outside the view: not drawn
                    continue
                boxes.append(label.get_window_extent(renderer))
            boxes.sort(key=lambda b: b.x0 if name == "x" else b.y0)
            for a, b in zip(boxes, boxes[1:]):
                overlap = (min(a.x1, b.x1) - max(a.x0, b.x0), min(a.y1, b.y1) - max(a.y0, b.y0))
                if overlap[0] > 1 and overlap[1] > 1:
                    problems.append(f"overprinted {name} tick labels in {ax.get_title()[:40]!r}")
                    break
    return problems


def log_axis(ax, which: str = "y", lo: float | None = None, hi: float | None = None) -> None:
    """A log axis whose labels read as plain numbers (1, 2, 5, 10, not 10⁰) and never overprint: minor
    ticks at 2 and 5 of each decade are labelled only when the axis spans at most two decades (from
    ``lo``–``hi``, default the axis's limits), else left unlabelled."""
    from matplotlib.ticker import FormatStrFormatter, LogLocator, NullFormatter

    axis = ax.yaxis if which == "y" else ax.xaxis
    (ax.set_yscale if which == "y" else ax.set_xscale)("log")
    if lo is None or hi is None:
        lo, hi = ax.get_ylim() if which == "y" else ax.get_xlim()
    decades = np.log10(max(hi, 1e-300) / max(lo, 1e-300))
    axis.set_major_formatter(FormatStrFormatter("%g"))
    axis.set_minor_locator(LogLocator(subs=(2, 5)))
    axis.set_minor_formatter(FormatStrFormatter("%g") if decades <= 2 else NullFormatter())
    ax.tick_params(axis=which, which="minor", labelsize=7)


def save_figure(fig, path: Path, rect=None, tight: bool = True) -> str:
    """Lay out ``fig``, write it to ``path`` as PNG (110 dpi), close it; return the file's name. The PNG's
    ``rvio2-layout`` text says what :func:`layout_problems` found ("ok" when nothing). ``tight=False``: the
    caller laid it out (a figure with a colorbar spanning panels)."""
    import matplotlib.pyplot as plt

    if tight:
        fig.tight_layout(**({} if rect is None else {"rect": rect}))
    fig.canvas.draw()
    problems = layout_problems(fig)
    import json

    labels = [[ax.get_xlabel(), ax.get_ylabel()] for ax in fig.axes if ax.get_visible()]
    fig.savefig(path, dpi=110, metadata={LAYOUT_KEY: "; ".join(problems) or "ok", AXES_KEY: json.dumps(labels)})
    plt.close(fig)
    return Path(path).name


def recorded_layout(path) -> str | None:
    """The ``rvio2-layout`` text of a PNG written by :func:`save_figure` (None: not one of ours)."""
    from PIL import Image

    with Image.open(path) as im:
        return im.info.get(LAYOUT_KEY)


def recorded_axes(path) -> list[list[str]]:
    """The ``[x label, y label]`` of each panel of a PNG written by :func:`save_figure`."""
    import json

    from PIL import Image

    with Image.open(path) as im:
        return json.loads(im.info.get(AXES_KEY, "[]"))
