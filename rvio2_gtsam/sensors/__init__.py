"""The sensor plugins (docs/adding_a_sensor.md): every sensor besides the IMU, registered here.

The filter driver, the oracle, the diagnosis, the data set reader and writer and ``rvio2
simulate`` loop over :data:`SENSORS` and name none of them. A new sensor is one folder here
(its data, simulator and explanations; :class:`.base.AidingSensor` gives the estimators' parts),
one term in ``factors/`` (residual with analytic Jacobians), one entry per effect in
``factors/effects.py``, and one line below.
"""
from __future__ import annotations

from .altimeter import ALTIMETER
from .base import AidingSensor, Sensor, SensorSetup
from .camera import CAMERA
from .position import POSITION

# the registry: the order is the order of the estimators' parts (and of the sensors' state blocks)
SENSORS: dict[str, Sensor] = {s.name: s for s in (CAMERA, POSITION, ALTIMETER)}
AIDING_SENSORS: tuple[AidingSensor, ...] = tuple(s for s in SENSORS.values() if isinstance(s, AidingSensor))


class UnknownSensor(ValueError):
    """A sensor name or folder that no plugin registers."""


def get_sensor(name: str) -> Sensor:
    """The sensor called ``name`` or living in ``mav0/<name>`` (e.g. "altimeter" or "baro0")."""
    for s in SENSORS.values():
        if name in (s.name, s.folder):
            return s
    known = ", ".join(f"{s.name} ({s.folder})" for s in SENSORS.values())
    raise UnknownSensor(f"unknown sensor {name!r} (known: {known})")


def no_sensor_error(root):
    """The error of a data set that holds the IMU and nothing to fuse it with (a DataError: bad input)."""
    from ..errors import DataError

    folders = ", ".join(s.folder for s in SENSORS.values())
    return DataError(root, f"no sensor besides the IMU in this data set (none of {folders} is used; nothing to fuse)")


def sensor_parts(dataset, model, make) -> list:
    """``make(sensor)`` for every registered sensor the run uses, in registry order."""
    return [make(s) for s in SENSORS.values() if s.used(dataset, model)]


__all__ = ["SENSORS", "AIDING_SENSORS", "Sensor", "AidingSensor", "SensorSetup", "UnknownSensor", "get_sensor", "no_sensor_error",
           "sensor_parts"]
