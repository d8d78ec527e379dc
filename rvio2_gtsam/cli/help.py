"""What ``--help`` prints: plain words (no reStructuredText markup), defaults shown, and the effects with
their parameters, units and value counts taken from factors.effects (the one source of truth)."""
from __future__ import annotations

import argparse
import re

from factors.effects import EFFECTS


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Keeps the description's line breaks and appends ``(default: X)`` to an option's help when the help
    does not already say its default and the default is a value (not None, False or an empty list)."""

    def _get_help_string(self, action):
        text = action.help or ""
        default = action.default
        if ("default" in text or default in (None, False, [], argparse.SUPPRESS)
                or not action.option_strings or "%(default)" in text):
            return text
        return f"{text} (default: {default})"


def plain(doc: str | None) -> str:
    """A module docstring as help text: ``code`` and `code` become code, and references to the shared
    conventions file point to the repository's own docs."""
    text = (doc or "").replace("``", "")
    text = re.sub(r"`([^`]+)`", r"\1", text)
    text = re.sub(r"\(?CONVENTIONS §\d+\)?", "(docs/conventions.md)", text)
    return text.replace("../shared/CONVENTIONS.md", "docs/conventions.md")


def effects_help(values: bool = True) -> str:
    """One line per effect: NAME: its parameters and units, for help epilogs. ``values``: the command takes
    ``--effect NAME=VALUE[,VALUE...]`` (simulate, hide, demo); else it names effects (``--with NAME``)."""
    lines = ["effects (NAME=VALUE[,VALUE...]; values as docs/effects.md defines them):" if values else
             "effects (--with NAME; what each parameter means: docs/effects.md):"]
    for name, e in EFFECTS.items():
        units = f" [{e.units}]" if e.units else ""
        lines.append(f"  {name}: {e.dim} value{'s' if e.dim > 1 else ''} ({', '.join(e.params)}){units}")
    return "\n".join(lines)
