"""The command line's shared option types: every number is range-checked when the command line is
parsed (before any work), and every output folder comes with ``--force`` (rvio2_gtsam.outputs)."""
from __future__ import annotations

import argparse
import math
from pathlib import Path


def number(kind: type = float, low: float | None = None, high: float | None = None, low_open: bool = False,
           what: str = ""):
    """An argparse ``type``: a finite ``kind`` (int or float) in [low, high] (``low_open``: > low). The
    message says the range: ``argument --window: must be an integer ≥ 2 (got '0')``."""
    name = "an integer" if kind is int else "a number"
    bounds = []
    if low is not None:
        bounds.append(f"{'>' if low_open else '≥'} {low:g}")
    if high is not None:
        bounds.append(f"≤ {high:g}")
    rule = f"{name}{' ' + ' and '.join(bounds) if bounds else ''}{' ' + what if what else ''}"

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {rule} (got {text!r})") from None
        if (not math.isfinite(value) or (low is not None and (value <= low if low_open else value < low))
                or (high is not None and value > high)):
            raise argparse.ArgumentTypeError(f"must be {rule} (got {text!r})")
        return value

    parse.__name__ = rule  # what argparse would print for an unnamed type
    return parse


positive = number(float, 0.0, low_open=True)
nonnegative = number(float, 0.0)
seconds_from_start = number(float, 0.0, what="[s]")
count = number(int, 1)
seed = number(int, 0)


def add_out_argument(p, help: str, required: bool = True, default: Path | None = None) -> None:
    """``--out DIR`` (checked before any work: rvio2_gtsam.outputs.check_output_dir) and ``--force``."""
    p.add_argument("--out", required=required, type=Path, default=default, metavar="DIR", help=help)
    p.add_argument("--force", action="store_true",
                   help="write into an --out folder that holds files rvio2 did not write (only files of the "
                        "names rvio2 writes are replaced; without it such a folder is refused)")
    p.set_defaults(out_is_folder=True)


def add_config_argument(p) -> None:
    """``--config FILE.yaml``: the tunables of rvio2_gtsam/options.py for this run (``rvio2 config`` prints them)."""
    p.add_argument("--config", type=Path, default=None, metavar="FILE.yaml",
                   help="options file overriding any tunable of the front end, the initialization, the noise "
                        "measurement, the filters, the smoother and the diagnosis (rvio2 config prints them all, "
                        "with their units and reasons; a key left out keeps its default)")
