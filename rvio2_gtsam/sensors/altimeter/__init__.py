"""The altimeter (a barometric height sensor) as a plugin: the worked example of
docs/adding_a_sensor.md. Data ``mav0/baro0`` (io.py), simulator (sim.py), term
factors.altimeter_term, effect ``altimeter_bias``. Everything else (filter rows, smoother factors,
χ², outputs, the residual figure) comes from sensors.base.AidingSensor."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from factors.altimeter_term import ALTIMETER_EFFECTS, altimeter_residual

from ...types import SensorRecording
from ..base import AidingSensor, SensorSetup


class Altimeter(AidingSensor):
    name = "altimeter"
    folder = "baro0"
    dim = 1
    units = "m"
    effects = ALTIMETER_EFFECTS
    blocks = ()  # a zeroed barometer: no frame of its own (h_0 is a constant of the run)
    clock_offset = None  # stamped on the IMU clock
    default_noise = 0.1
    explanations = {
        "altimeter_bias": (
            "The altimeter (barometer) reads an offset b_h the model does not know: it was zeroed at a "
            "different height, or the air pressure has changed since. Signature: height residuals with a "
            "constant mean (altimeter_residuals.png), present at rest as in motion, and a vertical drift of "
            "the estimate toward the offset heights; a bias that changes over the run is a drift (a random "
            "walk), not an offset."),
    }

    def read(self, folder: Path) -> SensorRecording:
        from .io import AltimeterConfig, read_config, read_heights

        yaml_path = Path(folder) / "sensor.yaml"
        config = read_config(yaml_path) if yaml_path.exists() else AltimeterConfig()
        return SensorRecording(config, read_heights(Path(folder) / "data.csv"))

    def write(self, folder: Path, rec: SensorRecording) -> None:
        from .io import write_config, write_heights

        write_heights(Path(folder) / "data.csv", rec.measurements)
        write_config(Path(folder) / "sensor.yaml", rec.config)

    drifting_in_simulator = ("altimeter_bias",)  # its simulator applies a drifting bias (sim.sensors.SimulatedRun)

    def simulate(self, truth, rng, rate_hz: float | None = None, noise: float | None = None):
        from factors.altimeter_term import altimeter_bias

        from .io import AltimeterConfig
        from .sim import NOISE_M, RATE_HZ, heights

        rate_hz, noise = rate_hz or RATE_HZ, noise or NOISE_M
        variation = (lambda t: truth.variation("altimeter_bias", t)) if truth.drifts("altimeter_bias") else None
        meas = heights(truth.trajectory, truth.t0_ns, altimeter_bias(truth.calibration), rng, rate_hz, noise,
                       bias_variation=variation)
        return SensorRecording(AltimeterConfig(height_noise=noise), meas), {"noise": noise, "rate_hz": rate_hz}

    def configured_noise(self, config):
        return getattr(config, "height_noise", None)

    def setup(self, dataset, init, calib) -> SensorSetup:
        """``h_0``: the height in G of the IMU at the estimators' first step (where the barometer
        reads zero: it was zeroed at the start, at rest); 0 after a rest initialization."""
        R_G0, p_R0_G = np.asarray(init.R_G_R0, dtype=float), np.asarray(init.p_R0_G, dtype=float)
        return SensorSetup(constants={"h_0": float(-(R_G0 @ p_R0_G)[2])})

    def residual(self, meas, imu, x, setup, calib, effects, jacobians=True):
        return altimeter_residual(meas, imu, x["R_G"], x["p_G"], x["g"], x["v"], x["b_g"], x["b_a"],
                                  setup.constants["h_0"], calib, effects=effects, jacobians=jacobians)


ALTIMETER = Altimeter()
