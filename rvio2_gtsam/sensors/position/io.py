"""A position sensor in the EuRoC layout (an extension of CONVENTIONS §4, docs/adding_a_sensor.md):

```
<dataset>/mav0/leica0/data.csv     #timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m]   (CRLF accepted)
<dataset>/mav0/leica0/sensor.yaml  T_BS (the measured point in the body frame), optional
                                   position_noise [m] (σ per axis; default types.DEFAULT_POSITION_NOISE)
```

Stamps strictly increasing (a duplicated or earlier stamp is a DataError naming the line);
positions finite (NaN is a DataError naming the line and column)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ...io.csv_io import format_floats, format_ints, read_stamped, write_table, write_text
from ...io.yaml_io import Section, load_yaml, yaml_float, yaml_matrix4
from ...types import PositionMeasurements, PositionSensor

POSITION_NAMES = ["timestamp [ns]", "p_RS_R_x [m]", "p_RS_R_y [m]", "p_RS_R_z [m]"]
POSITION_HEADER = "#" + ",".join(POSITION_NAMES)


def read_position(path: str | Path) -> PositionMeasurements:
    """leica0/data.csv: int64 ns stamps strictly increasing, three finite coordinates [m]."""
    t, p = read_stamped(path, POSITION_NAMES, "position")
    return PositionMeasurements(t_ns=t, p=p)


def read_position_sensor(path: str | Path) -> PositionSensor:
    """leica0/sensor.yaml: T_BS and the optional position_noise [m] (> 0)."""
    s = Section(path, load_yaml(path))
    noise = s.number("position_noise", None, positive=True) if "position_noise" in s.data else None
    return PositionSensor(T_BS=s.matrix4("T_BS", np.eye(4)), position_noise=noise)


def write_position(path: str | Path, pos: PositionMeasurements) -> Path:
    """leica0/data.csv with the EuRoC header."""
    p = np.asarray(pos.p, dtype=float).reshape(-1, 3)
    return write_table(path, POSITION_HEADER, [format_ints(pos.t_ns)] + [format_floats(p[:, j]) for j in range(3)])


def write_position_sensor(path: str | Path, sensor: PositionSensor) -> Path:
    """leica0/sensor.yaml in the EuRoC style."""
    text = ("sensor_type: position\ncomment: written by rvio2_gtsam\n" + yaml_matrix4("T_BS", sensor.T_BS)
            + (f"position_noise: {yaml_float(sensor.position_noise)}\n" if sensor.position_noise is not None else ""))
    return write_text(path, text)
