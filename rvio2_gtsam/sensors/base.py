"""What a sensor plugin is (docs/adding_a_sensor.md).

Every sensor besides the IMU is one :class:`Sensor` instance registered in
:mod:`rvio2_gtsam.sensors`; the filter driver, the oracle, the diagnosis, the data set reader and
writer and ``rvio2 simulate`` loop over the registered sensors and name none of them. A sensor
contributes, for one estimator run, a *part*: :meth:`Sensor.filter_part` (rows of the filter's
update, its χ² bookkeeping, its outputs) and :meth:`Sensor.smoother_part` (GTSAM factors of the
oracle). The camera is one such sensor (its landmarks); the sensors that measure the trajectory
itself at their own stamps (position, altimeter, …) share :class:`AidingSensor`, which builds both
parts from one residual function with analytic Jacobians in ``factors/``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from factors.body_point import GLOBAL_STATE_KEYS, OutsideImu, StampedMeasurement

from ..types import SensorRecording


class Sensor:
    """A sensor plugin. ``name`` is its name in ``Dataset.sensors``, ``Model.sensors``, summary.json's
    ``chi2_by_term`` and the effects' ``sensor`` field; ``folder`` its folder under ``mav0/``;
    ``explanations`` the plain-words signature of each of its effects (the diagnosis prints them)."""

    name: str = ""
    folder: str = ""
    effects: tuple[str, ...] = ()  # the effects that enter its term(s)
    explanations: dict[str, str] = {}

    def used(self, dataset, model) -> bool:
        """Whether an estimator of ``model`` on ``dataset`` uses this sensor."""
        return self.name in dataset.sensors and self.name in model.sensors

    def filter_part(self, filt):
        """This sensor inside one filter run (``filt``: filter.driver.RobocentricFilter)."""
        raise NotImplementedError

    def smoother_part(self, oracle):
        """This sensor inside one oracle run (``oracle``: smoother.oracle.OracleSmoother)."""
        raise NotImplementedError

    def figures(self, fits: dict, out_dir: Path) -> dict[str, str]:
        """Diagnosis figures of this sensor for ``{label: FitRecord}``: ``{name: file}``."""
        return {}

    def motion_start(self, dataset, calib, model, chain):
        """Its part of the initialization in motion (estimator/motion_init.py): a MotionStart (velocity and
        gravity in ``I_0`` from its measurements over the window's keyframes, ``chain``: the IMU's
        motion between them), or None when it cannot tell them."""
        return None


@dataclass
class SensorSetup:
    """What an aiding sensor adds to one run: its own state blocks (``values``, prior ``sigmas``,
    e.g. the position sensor's frame T_WG) and constants of the run (e.g. the altimeter's h_0)."""

    values: dict = field(default_factory=dict)  # block name -> initial value (1-D array)
    sigmas: dict = field(default_factory=dict)  # block name -> prior σ per component
    constants: dict = field(default_factory=dict)


class AidingSensor(Sensor):
    """A sensor that measures the trajectory at its own stamps: a term on the global state of the
    step it attaches to (``R_G, p_G, g``), that step's ``v, b_g, b_a``, the sensor's own blocks and
    its effects, written with factors.body_point. A subclass supplies the data (``read``, ``write``,
    ``simulate``), ``setup`` and ``residual``; scheduling, filter rows, smoother factors, χ²
    bookkeeping, outputs and the residual figure are common (filter/aiding.py,
    smoother/aiding.py, diagnosis/aiding_figures.py)."""

    dim: int = 1  # residual size
    units: str = "m"
    blocks: tuple[tuple[str, int, str], ...] = ()  # own state blocks: (name, dim, meaning)
    clock_offset: str | None = None  # the Calibration attribute of its clock offset (t_imu = t + offset)
    default_noise: float = 1.0  # σ per residual component [units] when sensor.yaml gives none
    drifting_in_simulator: tuple[str, ...] = ()  # effects its simulator can make drift (SimulatedRun.variation)

    # ---------------------------------------------------------------- data
    def read(self, folder: Path) -> SensorRecording:
        """``mav0/<folder>``: its sensor.yaml (optional) and data.csv (DataError naming file and line)."""
        raise NotImplementedError

    def write(self, folder: Path, rec: SensorRecording) -> None:
        raise NotImplementedError

    def simulate(self, truth, rng: np.random.Generator, **options) -> tuple[SensorRecording, dict]:
        """Measurements of a simulated run (``truth``: sim.sensors.SimulatedRun: trajectory, start
        stamp, true calibration, drifting effects' variation) and what is true about them beyond the
        effects (truth.json)."""
        raise NotImplementedError

    def configured_noise(self, config) -> float | None:
        """σ declared by its sensor.yaml, or None."""
        return getattr(config, "noise", None)

    def noise(self, model) -> float:
        """σ per residual component in the model."""
        return float(model.sensor_noise.get(self.name, self.default_noise))

    # ---------------------------------------------------------------- the term
    def setup(self, dataset, init, calib) -> SensorSetup:
        """Own blocks and constants of a run, from the data and the estimators' initial state."""
        return SensorSetup()

    def residual(self, meas: StampedMeasurement, imu, x: dict, setup: SensorSetup, calib, effects,
                 jacobians: bool = True):
        """``(r, J)``: residual (``dim``, unwhitened) and Jacobians by variable name
        (:data:`factors.body_point.GLOBAL_STATE_KEYS` and the own blocks) and effect name.
        OutsideImu when the IMU does not reach the measurement."""
        raise NotImplementedError

    def term_effects(self, model) -> tuple[str, ...]:
        """The held effects that enter the term."""
        return model.effects_of(self.effects)

    def variables(self) -> tuple[str, ...]:
        return GLOBAL_STATE_KEYS + tuple(b for b, _, _ in self.blocks)

    def schedule(self, dataset, calib) -> dict[int, list[StampedMeasurement]]:
        """``{k: [measurements attached to step k]}``: each at the step nearest its IMU time
        ``t + offset`` (steps at IMU times ``t_k + t_d``), none outside the steps by more than one
        step interval; with steps at the measurements' own stamps, k ↔ j."""
        rec = dataset.aiding.get(self.name)
        if rec is None or dataset.images is None or len(dataset.images) == 0:
            return {}
        steps = dataset.images.t_ns
        meas = rec.measurements
        offset = float(getattr(calib, self.clock_offset)) if self.clock_offset else 0.0
        t_imu = meas.t_ns + int(round((offset - calib.t_d) * 1e9))  # on the steps' clock
        k = np.clip(np.searchsorted(steps, t_imu), 0, len(steps) - 1)
        prev = np.clip(k - 1, 0, len(steps) - 1)
        k = np.where(np.abs(steps[prev] - t_imu) < np.abs(steps[k] - t_imu), prev, k)
        dt = float(np.median(np.diff(steps))) if len(steps) > 1 else 0.1e9
        out: dict[int, list[StampedMeasurement]] = {}
        for j in range(len(meas)):
            if abs(int(steps[k[j]]) - int(t_imu[j])) > dt:  # outside the steps (before the first, after the last)
                continue
            out.setdefault(int(k[j]), []).append(StampedMeasurement(meas.z[j].copy(), int(meas.t_ns[j]), int(steps[k[j]])))
        return out

    # ---------------------------------------------------------------- parts
    def filter_part(self, filt):
        from ..filter.aiding import AidingFilterPart

        return AidingFilterPart(self, filt)

    def smoother_part(self, oracle):
        from ..smoother.aiding import AidingSmootherPart

        return AidingSmootherPart(self, oracle)

    def figures(self, fits: dict, out_dir: Path) -> dict[str, str]:
        from ..diagnosis.aiding_figures import aiding_residual_figure

        return aiding_residual_figure(self, fits, out_dir)


__all__ = ["Sensor", "AidingSensor", "SensorSetup", "OutsideImu", "StampedMeasurement"]
