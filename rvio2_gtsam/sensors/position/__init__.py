"""The position sensor as a plugin (docs/adding_a_sensor.md): a point rigidly mounted on the body at
lever arm ``ℓ``, measured in the sensor's own world frame at IMU time ``t_stamp + t_p``, e.g. the
EuRoC Leica MS50 tracking a prism (``mav0/leica0``). Term: factors.position_term; data: io.py;
simulator: sim.py; frame initialization: frame.py."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from factors.position_term import POSITION_EFFECTS, position_residual

from ...types import DEFAULT_POSITION_NOISE, SensorRecording
from ..base import AidingSensor, SensorSetup

FRAME_MEANING = "T_WG: z_W = R_z(psi) z_G + t, [psi (rad), t_x, t_y, t_z (m)]"


class Position(AidingSensor):
    name = "position"
    folder = "leica0"
    dim = 3
    units = "m"
    effects = POSITION_EFFECTS
    blocks = (("frame", 4, FRAME_MEANING),)
    clock_offset = "t_p"
    default_noise = DEFAULT_POSITION_NOISE
    explanations = {
        "position_lever_arm": (
            "The position sensor measures a point (e.g. a prism) away from the IMU by a lever arm l that the "
            "model does not know, so every rotation moves the measured point by R·l on top of the IMU's "
            "motion. Signature: position residuals that follow the orientation (they change when the "
            "vehicle yaws or tilts, constant at rest) of the size of the lever arm (position_residuals.png); "
            "along a fixed rotation axis the lever arm is unobservable."),
        "position_time_offset": (
            "The position measurements are stamped late or early by t_p on the IMU clock, so the model "
            "compares them with the pose at the wrong time. Signature: position residuals along the "
            "velocity, proportional to the speed (position_residuals.png), zero "
            "at rest; needs a changing velocity to be told from a constant position offset."),
    }

    def read(self, folder: Path) -> SensorRecording:
        from .io import read_position, read_position_sensor
        from ...types import PositionSensor

        yaml_path = Path(folder) / "sensor.yaml"
        config = read_position_sensor(yaml_path) if yaml_path.exists() else PositionSensor()
        return SensorRecording(config, read_position(Path(folder) / "data.csv"))

    def write(self, folder: Path, rec: SensorRecording) -> None:
        from .io import write_position, write_position_sensor
        from ...types import PositionSensor

        write_position(Path(folder) / "data.csv", rec.measurements)
        write_position_sensor(Path(folder) / "sensor.yaml", rec.config or PositionSensor())

    def simulate(self, truth, rng, **options):
        from .sim import PositionSimConfig, position_measurements
        from ...types import PositionSensor

        cfg = PositionSimConfig(**options)
        cfg.lever_arm = np.asarray(truth.calibration.p_I_P, dtype=float)
        cfg.time_offset = float(truth.calibration.t_p)
        meas = position_measurements(truth.trajectory, truth.t0_ns, cfg, rng)
        return (SensorRecording(PositionSensor(position_noise=cfg.noise), meas),
                {"world_yaw": cfg.world_yaw, "world_translation": np.asarray(cfg.world_translation).tolist(),
                 "noise": cfg.noise, "rate_hz": cfg.rate_hz})

    def configured_noise(self, config):
        return getattr(config, "position_noise", None)

    def setup(self, dataset, init, calib) -> SensorSetup:
        from .frame import initialize_position_frame

        frame, sigma = initialize_position_frame(dataset, init, calib)
        return SensorSetup(values={"frame": np.asarray(frame, dtype=float)}, sigmas={"frame": np.asarray(sigma, dtype=float)})

    def motion_start(self, dataset, calib, model, chain):
        from .motion_start import position_motion_start

        return position_motion_start(dataset, calib, chain, model)

    def residual(self, meas, imu, x, setup, calib, effects, jacobians=True):
        return position_residual(meas, imu, x["R_G"], x["p_G"], x["g"], x["v"], x["b_g"], x["b_a"], x["frame"],
                                 calib, effects=effects, jacobians=jacobians)


POSITION = Position()
