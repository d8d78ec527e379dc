"""Writing a study's Markdown result (docs/results/*.md): the one routine every benchmark ends with."""
from __future__ import annotations

from pathlib import Path


def write_report(out: Path, lines: list[str]) -> None:
    """Write ``lines`` as the Markdown file ``out`` (its folder created) and echo them to stdout."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    text = "\n".join(lines)
    out.write_text(text)
    print(text)
