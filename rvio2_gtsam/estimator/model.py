"""The model an estimator fits: the nominal calibration of the data set, the IMU and pixel
noise, and exactly the effects of CONVENTIONS §5 it holds as variables (``with_effect``)."""
from __future__ import annotations

from ..errors import UsageError

from dataclasses import dataclass, field, replace

import numpy as np

from factors.calibration import Calibration
from factors.effects import EFFECT_NAMES, get_effect
from factors.imu_term import ImuNoise

from ..calibration import calibration_from_sensors
from ..types import Dataset

PAPER_CONFIGURATION = ("time_offset", "extrinsic_rotation", "extrinsic_translation")  # R-VIO2's online calibration


@dataclass(frozen=True)
class Model:
    """Nominal calibration + noise + the effects estimated online (none by default)."""

    nominal: Calibration
    imu_noise: ImuNoise
    pixel_noise: float = 1.0
    effects: tuple[str, ...] = ()
    initial_values: dict = field(default_factory=dict)  # effect -> starting value (default: nominal)
    sensor_noise: dict = field(default_factory=dict)  # plugin sensor -> σ per residual component (rvio2_gtsam/sensors)
    sensors: tuple[str, ...] = ("imu", "camera")  # the sensors of the data set (Dataset.sensors)
    # (gyro, accel) factors by which imu_noise's white-noise densities were scaled from imu0/sensor.yaml
    # (model_for(imu_noise_scale=...); docs/results/real_mh01.md §4 measures them on EuRoC MH_01)
    imu_noise_scale: tuple[float, float] = (1.0, 1.0)
    # held effects that drift: effect -> random-walk density [unit/√s] (docs/effects.md, drifting effects);
    # both estimators add density² Δt to the effect's variance at every step, the smoother keeps one
    # value per step tied by a random-walk factor
    walks: dict = field(default_factory=dict)
    # held effects that drift linearly, θ(t) = θ(t₀) + θ̇ (t − t₀) (a camera clock's ppm, a bias ramp): each
    # estimator holds the rate θ̇ as a variable of its own, prior N(0, Effect.rate_prior_sigma²)
    drifts: tuple[str, ...] = ()

    def with_effect(self, name: str, initial=None) -> "Model":
        """This model with effect ``name`` added as a variable (``UnknownEffect`` on a bad name)."""
        effect = get_effect(name)
        if name in self.effects:
            return self
        values = dict(self.initial_values)
        if initial is not None:
            effect.applied(self.nominal, self.nominal, initial)  # validates size
            values[name] = np.asarray(initial, dtype=float)
        elif effect.sensor == "camera" and self.nominal.camera is not None:  # EffectError now, not in a fit:
            effect.applied(self.nominal, self.nominal, effect.nominal_value(self.nominal))  # e.g. radtan-only
        ordered = tuple(n for n in EFFECT_NAMES if n in self.effects or n == name)
        return replace(self, effects=ordered, initial_values=values)

    def with_walk(self, name: str, density: float) -> "Model":
        """This model with effect ``name`` held as a random walk of ``density`` [unit/√s] (added as a
        variable if it is not held yet); ValueError unless the density is finite and positive."""
        density = float(density)
        if not (np.isfinite(density) and density > 0):
            raise UsageError(f"random-walk density of {name} must be finite and > 0, got {density}")
        model = self.with_effect(name)
        return replace(model, walks={**model.walks, name: density})

    def with_drift(self, name: str) -> "Model":
        """This model with effect ``name`` drifting linearly at an estimated rate (added as a variable if it
        is not held yet); ValueError if it is a random walk already (one kind of time variation per effect)."""
        if name in self.walks:
            raise UsageError(f"{name} is held as a random walk (--walk); a linear drift (--drift) replaces it, not both")
        model = self.with_effect(name)
        if name in model.drifts:
            return model
        return replace(model, drifts=tuple(n for n in model.effects if n in model.drifts or n == name))

    def time_variation(self, name: str) -> str:
        """How effect ``name`` varies in time in this model: "constant", "linear" or "walk"."""
        return "walk" if name in self.walks else "linear" if name in self.drifts else "constant"

    def initial_effect_value(self, name: str) -> np.ndarray:
        """The starting value of an effect's parameters (its nominal value unless given)."""
        effect = get_effect(name)
        if name in self.initial_values:
            return np.asarray(self.initial_values[name], dtype=float)
        return effect.nominal_value(self.nominal)

    def calibration(self, values: dict[str, np.ndarray]) -> Calibration:
        """The nominal calibration with the estimated effect ``values`` set."""
        calib = self.nominal
        for name, value in values.items():
            calib = get_effect(name).applied(calib, self.nominal, value)
        return calib

    @property
    def position_noise(self) -> float:
        """σ per axis [m] of the position sensor (``sensor_noise["position"]``)."""
        from ..sensors import get_sensor

        return get_sensor("position").noise(self)

    def effects_of(self, kind: tuple[str, ...]) -> tuple[str, ...]:
        """The held effects that belong to a term (e.g. ``IMU_EFFECTS``)."""
        return tuple(e for e in self.effects if e in kind)


def imu_noise_scales(scale) -> tuple[float, float]:
    """``(gyro, accel)`` white-noise scale factors from one number (both) or a pair; ValueError unless positive."""
    if scale is None:
        return (1.0, 1.0)
    if isinstance(scale, str):
        scale = [float(x) for x in scale.split(",")]
    vals = [float(x) for x in np.atleast_1d(np.asarray(scale, dtype=float))]
    if len(vals) == 1:
        vals = vals * 2
    if len(vals) != 2 or not all(np.isfinite(v) and v > 0 for v in vals):
        raise UsageError(f"IMU noise scale {scale!r}: one positive number (gyro and accel) or two (gyro, accel)")
    return (vals[0], vals[1])


def model_for(dataset: Dataset, effects=(), initial_values=None, position_lever_arm_from_yaml: bool = False,
              position_noise: float | None = None, imu_noise_scale=None, sensor_noise: dict | None = None) -> Model:
    """The nominal model of a data set (its sensor.yaml files), holding ``effects``. Without a camera
    (IMU + plugin sensors) the calibration has no camera part. The position sensor's nominal lever arm is
    zero unless ``position_lever_arm_from_yaml`` (then its sensor.yaml T_BS, in the IMU frame).
    Each plugin sensor's σ: ``sensor_noise[name]`` (``position_noise`` for the position sensor), else
    its sensor.yaml's, else the plugin's default. ``imu_noise_scale`` (a number, or ``(gyro, accel)``)
    multiplies imu0/sensor.yaml's white-noise densities (the random walks are kept): datasheet
    densities understate a vibrating vehicle's. ``dataset``: a Dataset or its folder; ``effects``: names."""
    from factors.calibration import Calibration

    from ..io import as_dataset
    from ..sensors import get_sensor, no_sensor_error

    dataset = as_dataset(dataset)
    if isinstance(effects, str):
        effects = (effects,)

    if dataset.camera_sensor is None and not dataset.aiding:
        raise no_sensor_error(dataset.root)
    s = dataset.imu_sensor
    nominal = (calibration_from_sensors(dataset.camera_sensor, s) if dataset.camera_sensor is not None
               else Calibration())
    if dataset.position is not None and position_lever_arm_from_yaml and dataset.position_sensor is not None:
        T_IP = np.linalg.inv(np.asarray(s.T_BS, dtype=float)) @ np.asarray(dataset.position_sensor.T_BS, dtype=float)
        nominal.p_I_P = T_IP[:3, 3].copy()
    given = dict(sensor_noise or {})
    if position_noise is not None:
        given["position"] = position_noise
    noise = {}
    for name, rec in dataset.aiding.items():
        sensor = get_sensor(name)
        sigma = given.get(name, sensor.configured_noise(rec.config))
        noise[name] = float(sigma if sigma is not None else sensor.default_noise)
    k_g, k_a = imu_noise_scales(imu_noise_scale)
    model = Model(
        nominal=nominal,
        imu_noise=ImuNoise(k_g * s.gyroscope_noise_density, s.gyroscope_random_walk,
                           k_a * s.accelerometer_noise_density, s.accelerometer_random_walk),
        imu_noise_scale=(k_g, k_a),
        pixel_noise=float(dataset.camera_sensor.pixel_noise) if dataset.camera_sensor is not None else 1.0,
        sensor_noise=noise,
        sensors=dataset.sensors,
    )
    for name in effects:
        model = model.with_effect(name, (initial_values or {}).get(name))
    return model
