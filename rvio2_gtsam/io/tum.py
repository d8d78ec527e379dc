"""TUM trajectory files ``timestamp[s] tx ty tz qx qy qz qw`` (CONVENTIONS §1, §6), stamps exact to the ns."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..types import GroundTruth
from .csv_io import (check_increasing, check_unit_quaternions, format_floats, format_ints, ns_to_seconds,
                     read_table, write_table)

TUM_NAMES = ["timestamp [s]", "tx", "ty", "tz", "qx", "qy", "qz", "qw"]
TUM_HEADER = "# timestamp[s] tx ty tz qx qy qz qw"


def read_tum(path: str | Path) -> GroundTruth:
    """A TUM trajectory (whitespace separated, extra columns ignored) as a GroundTruth with
    ``q_wxyz`` (§1: TUM files are x, y, z, w) and ``t_ns`` parsed exactly from the decimal seconds."""
    table = read_table(path, "dfffffff", TUM_NAMES, delimiter=None, extra_ok=True)
    t = table.columns[0]
    check_increasing(table, t)
    q_xyzw = table.floats(4, 8)
    check_unit_quaternions(table, q_xyzw, 5)
    return GroundTruth(t_ns=t, p=table.floats(1, 4), q_wxyz=q_xyzw[:, [3, 0, 1, 2]])


def write_tum(path: str | Path, gt: GroundTruth) -> Path:
    """A TUM trajectory with seconds written exactly from the int ns (``%d.%09d``) and floats by repr."""
    p = np.asarray(gt.p, dtype=float).reshape(-1, 3)
    q = np.asarray(gt.q_wxyz, dtype=float).reshape(-1, 4)
    cols = [[ns_to_seconds(int(t)) for t in format_ints(gt.t_ns)]]
    cols += [format_floats(p[:, j]) for j in range(3)] + [format_floats(q[:, j]) for j in (1, 2, 3, 0)]
    return write_table(path, TUM_HEADER, cols, delimiter=" ")
