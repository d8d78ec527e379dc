"""The diagnosis's figure plumbing: a headless pyplot and one way to save a finished figure."""
from __future__ import annotations

from pathlib import Path


def pyplot():
    """matplotlib.pyplot on the Agg backend (the diagnosis runs without a display)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: Path, rect=None) -> str:
    """Lay out ``fig``, write it to ``path`` as PNG (110 dpi), close it; return the file's name."""
    import matplotlib.pyplot as plt

    fig.tight_layout(**({} if rect is None else {"rect": rect}))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path).name
