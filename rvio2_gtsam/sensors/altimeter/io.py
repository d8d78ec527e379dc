"""An altimeter (barometric height) in the EuRoC layout, an extension of CONVENTIONS §4:

```
<dataset>/mav0/baro0/data.csv     #timestamp [ns],height [m]       (IMU clock; CRLF accepted)
<dataset>/mav0/baro0/sensor.yaml  sensor_type: altimeter, optional height_noise [m] (σ; default 0.1)
```

Heights are those of a zeroed barometer (relative to where it was zeroed, at the start), in metres,
up positive. Stamps strictly increasing (a duplicated or earlier stamp is a DataError naming the
line); heights finite (NaN is a DataError naming the line and column)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ...io.csv_io import format_floats, format_ints, read_stamped, write_table, write_text
from ...io.yaml_io import Section, load_yaml, yaml_float
from ...types import StampedSeries

NAMES = ["timestamp [ns]", "height [m]"]
HEADER = "#" + ",".join(NAMES)


@dataclass
class AltimeterConfig:
    """baro0/sensor.yaml: ``height_noise`` σ [m] of one height (None: not declared)."""

    height_noise: float | None = None


def read_heights(path: str | Path) -> StampedSeries:
    """baro0/data.csv: int64 ns stamps strictly increasing, one finite height [m] each."""
    t, z = read_stamped(path, NAMES, "height")
    return StampedSeries(t_ns=t, z=z.reshape(-1, 1))


def read_config(path: str | Path) -> AltimeterConfig:
    """baro0/sensor.yaml: the optional height_noise [m] (> 0)."""
    s = Section(path, load_yaml(path))
    return AltimeterConfig(s.number("height_noise", None, positive=True) if "height_noise" in s.data else None)


def write_heights(path: str | Path, heights: StampedSeries) -> Path:
    return write_table(path, HEADER, [format_ints(heights.t_ns), format_floats(heights.z.reshape(-1))])


def write_config(path: str | Path, config: AltimeterConfig) -> Path:
    text = ("sensor_type: altimeter\ncomment: written by rvio2_gtsam (heights of a zeroed barometer, up positive)\n"
            + (f"height_noise: {yaml_float(config.height_noise)}\n" if config.height_noise is not None else ""))
    return write_text(path, text)
