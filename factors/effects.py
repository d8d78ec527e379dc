"""The physical effects of CONVENTIONS §5: one parameter block each, defined once here.

An effect reads its parameter vector out of a :class:`~factors.calibration.Calibration`
(``get``) and writes one into it (``set``). Corrections are relative to the nominal
calibration of the data set where §5 says so (extrinsics), absolute otherwise. The simulator
hides effects with ``set``; the estimators and the diagnosis turn the same block into a
variable. Every consumer finds an effect by name through :func:`get_effect`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import gtsam
import numpy as np

from .calibration import RADTAN, Calibration

# index layouts of §5
_UPPER_TRI = [(0, 0), (0, 1), (1, 1), (0, 2), (1, 2), (2, 2)]  # d1..d6 of D_w / D_a


def upper_triangular_from_vector(d: np.ndarray) -> np.ndarray:
    """``[[d1, d2, d4], [0, d3, d5], [0, 0, d6]]`` (CONVENTIONS §5, gyro/accel_intrinsics)."""
    M = np.zeros((3, 3))
    for value, (i, j) in zip(np.asarray(d, dtype=float), _UPPER_TRI):
        M[i, j] = value
    return M


def upper_triangular_to_vector(M: np.ndarray) -> np.ndarray:
    """Inverse of :func:`upper_triangular_from_vector`."""
    return np.array([M[i, j] for i, j in _UPPER_TRI])


class EffectError(ValueError):
    """An effect asked for that cannot be held: an unknown name, values of the wrong count, an effect of
    another camera model. A user's mistake, not a bug (the command line reports it as bad input)."""


class UnknownEffect(EffectError):
    """An effect name that is not in CONVENTIONS §5."""


class LensTerm:
    """How a lens-term effect enters the projection (CONVENTIONS §3): a correction added to the
    distorted normalized coordinates, ``x_d = distort(x_n) + δ(x_n; θ)``, with ``θ`` the effect's
    parameter vector. The camera term, its batched path, the triangulation, the undistortion, the
    simulator and ``rvio2 hide`` all call it through factors/camera_model.py; the compiled kernels
    do not (a camera holding a lens term runs the numpy paths, which make the same decisions).
    A subclass defines :meth:`correction`; ``docs/adding_an_effect.md`` walks through one."""

    # the indices in OpenCV's distCoeffs (k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4, τx, τy) that hold
    # this term's parameters, in order, when OpenCV's model has it (the tests check the term against
    # cv2.projectPoints there); None when it has not
    opencv_coefficients: tuple[int, ...] | None = None

    def correction(self, value: np.ndarray, x_n: np.ndarray, jacobians: bool):
        """``(δ (N,2), ∂δ/∂x_n (N,2,2), ∂δ/∂θ (N,2,dim))`` at the normalized points ``x_n`` (N,2);
        the two Jacobians ``None`` when ``jacobians`` is false."""
        raise NotImplementedError

    def valid_radius(self, camera, value: np.ndarray) -> float | None:
        """The normalized radius where the camera with this term folds (``d r_d / d r`` first vanishes),
        or ``None`` when the term does not move the camera model's own (factors/camera_model.max_valid_radius)."""
        return None


class ImuTerm:
    """How an IMU-term effect enters the IMU model (CONVENTIONS §3): a correction of the signals the model takes
    the sensor to mean, ``[ω'; a'] = [ω; a] + δ(ω, a; θ)``, with ``ω = D_w (ω_m − b_g − T_g a)`` and
    ``a = R_aIᵀ D_a (a_m − b_a)`` the corrected angular rate and specific force (self-calibration paper
    eqs. 14–15) and ``θ`` the effect's parameter vector. The preintegration (factors/imu_term.py: its
    Jacobians and its noise carry ``∂δ/∂[ω; a]``), the rolling shutter's row rotations, the simulator and
    ``rvio2 hide`` (factors/imu_model.py: its forward model inverts ``δ`` by Newton steps) call it; the
    compiled recursion does not (a calibration holding an IMU term runs the numpy recursion, which computes
    the same). The rest prior does not: an IMU term must not change what the sensor reads at rest by more
    than the start's priors allow. A subclass defines :meth:`correction`; ``docs/adding_an_effect.md``."""

    def correction(self, value: np.ndarray, omega: np.ndarray, accel: np.ndarray, jacobians: bool):
        """``(δ (N,6), ∂δ/∂[ω; a] (N,6,6), ∂δ/∂θ (N,6,dim))`` at the corrected signals ``omega``, ``accel``
        (N,3); ``δ = [δω; δa]``; the two Jacobians ``None`` when ``jacobians`` is false."""
        raise NotImplementedError


RATE_PRIOR_SECONDS = 10.0  # a linear drift's rate prior: one prior σ of the effect over this many seconds


@dataclass(frozen=True)
class Effect:
    """One physical effect: its parameter block and how it sits in the calibration."""

    name: str
    params: tuple[str, ...]
    units: str
    sensor: str  # "camera", "imu", or a plugin sensor's name ("position", "altimeter", rvio2_gtsam/sensors)
    meaning: str
    get: Callable[[Calibration, Calibration], np.ndarray]  # (calib, nominal) -> value
    set: Callable[[Calibration, Calibration, np.ndarray], None]  # in place
    prior_sigma: float = 1.0  # σ of the estimator's prior on each parameter, around the nominal
    # where it enters, declared once here: every list of effects elsewhere is derived from these (entering,
    # effects_where); a new effect is one entry of EFFECTS with its fields
    enters: tuple[str, ...] = ()  # the measurement terms whose model it changes: "camera", "imu", "position", "altimeter"
    lens_model: str | None = None  # the distortion model it is defined for (None: any camera)
    projection: bool = False  # an intrinsic of the projection: every pixel's ray changes with it
    at_rest: bool = False  # changes what the gyroscope reads at rest (factors/rest_prior.py)
    frees_scale: bool = False  # with it free, a monocular camera cannot see the metric scale (factors/gravity_magnitude.py)
    hidden_in_real: str = ""  # how `rvio2 hide` puts it into real measurements: "stamps", "pixels", "imu"
    not_hidable: str = ""  # else why it cannot be hidden exactly in real measurements
    in_projection: tuple[str, int, int] | None = None  # a built-in intrinsic's columns of the projection's
    #   Jacobians (factors/camera_model.project_jacobians): ("intrinsics" | "dist", first, end)
    lens_term: LensTerm | None = None  # a lens-term effect's correction of the projection (LensTerm)
    imu_term: ImuTerm | None = None  # an IMU-term effect's correction of the corrected signals (ImuTerm)
    study_value: tuple[float, ...] | None = None  # the realistic magnitude the tests and studies hide it at
    signature: str = ""  # the report's explanation of an effect defined outside this file (diagnosis/explanations.py)

    @property
    def dim(self) -> int:
        return len(self.params)

    @property
    def rate_prior_sigma(self) -> float:
        """σ of the prior on each parameter's rate of a linear drift (``Model.with_drift``) [unit/s]: one prior
        σ over ``RATE_PRIOR_SECONDS`` (a time offset's 0.02 s over 10 s is 2000 ppm, ten times a drifting
        camera clock's 200 ppm)."""
        return self.prior_sigma / RATE_PRIOR_SECONDS

    def value(self, calib: Calibration, nominal: Calibration) -> np.ndarray:
        """This effect's parameter vector in ``calib`` (relative to ``nominal`` where §5 says so)."""
        return np.asarray(self.get(calib, nominal), dtype=float).reshape(self.dim)

    def nominal_value(self, nominal: Calibration) -> np.ndarray:
        """The value that means "effect absent": the nominal calibration's own."""
        return self.value(nominal, nominal)

    def applied(self, calib: Calibration, nominal: Calibration, value) -> Calibration:
        """A copy of ``calib`` with this effect's parameters set to ``value``."""
        value = np.asarray(value, dtype=float).reshape(-1)
        if value.size != self.dim:
            raise EffectError(
                f"effect {self.name} takes {self.dim} value(s) ({', '.join(self.params)}), got {value.size}"
            )
        if not np.all(np.isfinite(value)):
            raise EffectError(f"effect {self.name}: values must be finite, got {value.tolist()}")
        camera = getattr(calib, "camera", None)
        if self.lens_model is not None and camera is not None and camera.distortion_model != self.lens_model:
            raise EffectError(f"effect {self.name} is defined for the {self.lens_model} model only, "
                              f"the camera is {camera.distortion_model}")
        out = calib.copy()
        self.set(out, nominal, value)
        return out


def _set_attr(name):
    def setter(c, n, v):
        setattr(c, name, float(v[0]))

    return setter


def _set_param(name):
    """Setter of a plugin sensor's parameter (``Calibration.sensor_params``)."""
    def setter(c, n, v):
        c.sensor_params[name] = float(v[0])

    return setter


def _set_cam(*names):
    def setter(c, n, v):
        for name, x in zip(names, v):
            if name.startswith("dist"):
                c.camera.dist[int(name[4:])] = x
            else:
                setattr(c.camera, name, float(x))

    return setter


def _set_rotation(c, n, v):
    c.R_IC = n.R_IC @ gtsam.Rot3.Expmap(np.asarray(v, dtype=float)).matrix()


def _get_rotation(c, n):
    return gtsam.Rot3.Logmap(gtsam.Rot3(n.R_IC.T @ c.R_IC))


def _set_matrix_upper(attr):
    def setter(c, n, v):
        setattr(c, attr, upper_triangular_from_vector(v))

    return setter


def _set_tg(c, n, v):
    c.T_g = np.asarray(v, dtype=float).reshape(3, 3, order="F")


_DEPTH = "real tracks do not carry the landmark's depth"
EFFECTS: dict[str, Effect] = {
    e.name: e
    for e in [
        Effect("time_offset", ("t_d",), "s", "camera", "camera-IMU time offset: t_imu = t_cam + t_d",
               lambda c, n: [c.t_d], _set_attr("t_d"), prior_sigma=0.02,
               enters=("imu", "position", "altimeter"), hidden_in_real="stamps", study_value=(0.01,)),
        Effect("rolling_shutter", ("t_r",), "s", "camera",
               "full-frame readout time: row v is exposed at t + t_d + (v/H) t_r",
               lambda c, n: [c.t_r], _set_attr("t_r"), prior_sigma=0.03, enters=("camera",), study_value=(0.03,),
               not_hidable="a readout time moves each observation to the pose of its row's exposure, a pixel shift "
                           f"that depends on the landmark's depth and the motion between rows; {_DEPTH}"),
        Effect("extrinsic_rotation", ("dtheta_x", "dtheta_y", "dtheta_z"), "rad", "camera",
               "R_IC = R_IC,nominal · Exp(δθ)", _get_rotation, _set_rotation, prior_sigma=0.05,
               enters=("camera",), hidden_in_real="pixels", study_value=(0.02, -0.02, 0.02)),
        Effect("extrinsic_translation", ("dp_x", "dp_y", "dp_z"), "m", "camera",
               "p_I_C = p_I_C,nominal + δp",
               lambda c, n: c.p_I_C - n.p_I_C,
               lambda c, n, v: setattr(c, "p_I_C", n.p_I_C + v), prior_sigma=0.1, enters=("camera",),
               study_value=(0.05, -0.05, 0.05),
               not_hidable=f"moving the camera centre changes each pixel by a parallax that depends on the landmark's "
                           f"depth; {_DEPTH}"),
        Effect("focal_length", ("f_u", "f_v"), "px", "camera", "focal lengths (absolute)",
               lambda c, n: [c.camera.fu, c.camera.fv], _set_cam("fu", "fv"), prior_sigma=10.0,
               enters=("camera",), projection=True, hidden_in_real="pixels", in_projection=("intrinsics", 0, 2),
               study_value=(467.8, 448.1)),
        Effect("principal_point", ("c_u", "c_v"), "px", "camera", "principal point (absolute)",
               lambda c, n: [c.camera.cu, c.camera.cv], _set_cam("cu", "cv"), prior_sigma=10.0,
               enters=("camera",), projection=True, hidden_in_real="pixels", in_projection=("intrinsics", 2, 4),
               study_value=(375.0, 240.0)),
        Effect("radial_distortion", ("k1", "k2"), "", "camera",
               "radial distortion k1, k2 of the radial-tangential model (absolute)",
               lambda c, n: c.camera.dist[:2], _set_cam("dist0", "dist1"), prior_sigma=0.05,
               enters=("camera",), lens_model=RADTAN, projection=True, hidden_in_real="pixels",
               in_projection=("dist", 0, 2), study_value=(-0.25, 0.06)),
        Effect("tangential_distortion", ("p1", "p2"), "", "camera",
               "tangential distortion p1, p2 of the radial-tangential model (absolute)",
               lambda c, n: c.camera.dist[2:4], _set_cam("dist2", "dist3"), prior_sigma=0.005,
               enters=("camera",), lens_model=RADTAN, projection=True, hidden_in_real="pixels",
               in_projection=("dist", 2, 4), study_value=(0.004, -0.004)),
        Effect("gyro_intrinsics", ("d1", "d2", "d3", "d4", "d5", "d6"), "", "imu",
               "gyroscope scale and misalignment D_w (upper triangular), ω = D_w (ω_m − T_g a − b_g)",
               lambda c, n: upper_triangular_to_vector(c.D_w), _set_matrix_upper("D_w"), prior_sigma=0.02,
               enters=("imu",), at_rest=True, hidden_in_real="imu", study_value=(1.01, 0.004, 0.99, -0.003, 0.005, 1.012)),
        Effect("accel_intrinsics", ("d1", "d2", "d3", "d4", "d5", "d6"), "", "imu",
               "accelerometer scale and misalignment D_a (upper triangular), a = R_aI^T D_a (a_m − b_a)",
               lambda c, n: upper_triangular_to_vector(c.D_a), _set_matrix_upper("D_a"), prior_sigma=0.02,
               enters=("imu",), at_rest=True, frees_scale=True, hidden_in_real="imu",
               study_value=(0.99, 0.003, 1.01, 0.004, -0.003, 1.008)),
        Effect("gyro_g_sensitivity", tuple(f"t{i}" for i in range(1, 10)), "rad/s per m/s²", "imu",
               "gravity sensitivity of the gyroscope T_g (column-major)",
               lambda c, n: c.T_g.reshape(-1, order="F"), _set_tg, prior_sigma=0.005,
               enters=("imu",), at_rest=True, hidden_in_real="imu",
               study_value=(0.002, -0.001, 0.0015, 0.001, 0.002, -0.001, -0.0015, 0.001, 0.002)),
        # a position sensor (factors.position_term, docs/adding_a_sensor.md): an extension of §5
        Effect("position_lever_arm", ("l_x", "l_y", "l_z"), "m", "position",
               "lever arm l of the measured point in I: z = p_G_I(t) + R_GI(t) l (absolute; nominal 0 "
               "unless the position sensor's T_BS is used)",
               lambda c, n: c.p_I_P, lambda c, n, v: setattr(c, "p_I_P", np.array(v, dtype=float)), prior_sigma=0.1,
               enters=("position",),
               not_hidable="a lever arm moves each position by R_GI(t)·δl, which needs the true orientation at "
                           "every measurement, unknown in real data"),
        Effect("position_time_offset", ("t_p",), "s", "position",
               "position-IMU time offset: the measurement stamped t is at IMU time t + t_p",
               lambda c, n: [c.t_p], _set_attr("t_p"), prior_sigma=0.1, enters=("position",),
               not_hidable="not implemented by rvio2 hide (shifting the leica0 stamps as time_offset shifts the "
                           "camera's would be exact, and is not built)"),
        # an altimeter (factors.altimeter_term, rvio2_gtsam/sensors/altimeter): the worked example of a plugin
        Effect("altimeter_bias", ("b_h",), "m", "altimeter",
               "altimeter (barometer) offset: h = e_z' p_G_I(t) - h_0 + b_h (absolute, nominal 0)",
               lambda c, n: [c.sensor_params.get("b_h", 0.0)], _set_param("b_h"), prior_sigma=2.0,
               enters=("altimeter",),
               not_hidable="not implemented by rvio2 hide (adding b_h to the baro0 heights would be exact, and "
                           "is not built)"),
    ]
}



def lens_term_effect(name: str, params: tuple[str, ...], meaning: str, term: LensTerm, prior_sigma: float,
                     lens_model: str | None = None, **fields) -> Effect:
    """An effect that enters the projection as ``term`` (a :class:`LensTerm`): its parameters live in
    ``Calibration.camera.lens_terms[name]`` (absent: zeros, the term's "effect absent"), it changes every
    pixel's ray, and ``rvio2 hide`` puts it into real pixels exactly (one map of every tracked pixel)."""
    dim = len(params)

    def get(c, n):
        value = c.camera.lens_terms.get(name) if c.camera is not None else None
        return np.zeros(dim) if value is None else value

    def set_(c, n, v):
        c.camera.lens_terms[name] = np.array(v, dtype=float).reshape(dim)

    return Effect(name, tuple(params), fields.pop("units", ""), "camera", meaning, get, set_, prior_sigma=prior_sigma,
                  enters=("camera",), lens_model=lens_model, projection=True, hidden_in_real="pixels", lens_term=term,
                  **fields)


def imu_term_effect(name: str, params: tuple[str, ...], meaning: str, term: ImuTerm, prior_sigma: float,
                    **fields) -> Effect:
    """An effect that enters the IMU model as ``term`` (an :class:`ImuTerm`): its parameters live in
    ``Calibration.imu_terms[name]`` (absent: zeros, the term's "effect absent"), and ``rvio2 hide`` puts it into
    real IMU samples through the forward model (factors/imu_model.imu_measurement)."""
    dim = len(params)

    def get(c, n):
        value = c.imu_terms.get(name)
        return np.zeros(dim) if value is None else value

    def set_(c, n, v):
        c.imu_terms[name] = np.array(v, dtype=float).reshape(dim)

    return Effect(name, tuple(params), fields.pop("units", ""), "imu", meaning, get, set_, prior_sigma=prior_sigma,
                  enters=("imu",), hidden_in_real="imu", imu_term=term, **fields)


def register(effect: Effect) -> None:
    """Add ``effect`` to the registry, after every effect already there (the built-ins keep their indices:
    the oracle's keys and the simulator's random streams are numbered by them)."""
    if effect.name in EFFECTS:
        raise ValueError(f"effect {effect.name!r} is defined twice")
    if not effect.enters:
        raise ValueError(f"effect {effect.name!r} enters no measurement term (Effect.enters)")
    if effect.lens_term is not None and not (effect.projection and effect.enters == ("camera",)):
        raise ValueError(f"effect {effect.name!r}: a lens term enters the camera's projection only")
    if effect.imu_term is not None and (effect.enters != ("imu",) or effect.at_rest):
        raise ValueError(f"effect {effect.name!r}: an IMU term enters the IMU term only, and not the rest prior "
                         f"(at_rest)")
    if effect.study_value is not None and len(effect.study_value) != effect.dim:
        raise ValueError(f"effect {effect.name!r}: study_value has {len(effect.study_value)} values, "
                         f"{effect.dim} parameters")
    EFFECTS[effect.name] = effect


# Effects written as plugins: one module each in factors/effect_plugins/ defining ``EFFECT``
# (docs/adding_an_effect.md). A new one is its file and its name here.
PLUGINS: tuple[str, ...] = ("radial_k3",)
# ... or, without editing the package, named in this environment variable (comma-separated: a module of
# factors/effect_plugins/ by its name, else any importable module by its name or dotted path); read at import
PLUGINS_VARIABLE = "RVIO2_EFFECT_PLUGINS"
PLUGIN_EFFECTS: dict[str, str] = {}  # effect name -> its plugin module
# a plugin named in the variable that could not be loaded: one line each (the command line refuses to run with
# them, exit 2; get_effect of an unknown name says them too)
PLUGIN_ERRORS: list[str] = []


def _load_plugins() -> None:
    import importlib
    import importlib.util
    import os

    extra = [m.strip() for m in os.environ.get(PLUGINS_VARIABLE, "").split(",") if m.strip()]
    for module in PLUGINS:  # shipped: an error here is the package's
        effect = importlib.import_module(f"factors.effect_plugins.{module}").EFFECT
        register(effect)
        PLUGIN_EFFECTS[effect.name] = f"factors.effect_plugins.{module}"
    for module in (m for m in extra if m not in PLUGINS):
        # a module of factors/effect_plugins/ by its name, else any importable module (a dotted path, or a
        # top-level module on PYTHONPATH)
        path = module
        if "." not in module and importlib.util.find_spec(f"factors.effect_plugins.{module}") is not None:
            path = f"factors.effect_plugins.{module}"
        try:
            effect = importlib.import_module(path).EFFECT
            register(effect)
        except (ImportError, AttributeError, ValueError) as err:
            PLUGIN_ERRORS.append(f"{PLUGINS_VARIABLE}: effect plugin {module!r} cannot be loaded: {err}")
            continue
        PLUGIN_EFFECTS[effect.name] = path


_load_plugins()
EFFECT_NAMES: tuple[str, ...] = tuple(EFFECTS)


def entering(term: str) -> tuple[str, ...]:
    """The effects whose model is part of ``term`` ("camera", "imu", "position", "altimeter"), in registry order."""
    return tuple(n for n, e in EFFECTS.items() if term in e.enters)


def effects_where(**fields) -> tuple[str, ...]:
    """The effects whose fields equal ``fields`` (e.g. ``projection=True``, ``lens_model=RADTAN``), in registry order."""
    return tuple(n for n, e in EFFECTS.items() if all(getattr(e, k) == v for k, v in fields.items()))


def get_effect(name: str) -> Effect:
    """The effect called ``name``; :class:`UnknownEffect` naming the known ones otherwise."""
    try:
        return EFFECTS[name]
    except KeyError:
        not_loaded = f"; {'; '.join(PLUGIN_ERRORS)}" if PLUGIN_ERRORS else ""
        raise UnknownEffect(f"unknown effect {name!r} (known: {', '.join(EFFECT_NAMES)}{not_loaded})") from None


def apply_effects(nominal: Calibration, values: dict[str, np.ndarray]) -> Calibration:
    """The nominal calibration with every effect in ``values`` set (the simulator's truth)."""
    calib = nominal.copy()
    for name, value in values.items():
        calib = get_effect(name).applied(calib, nominal, value)
    return calib
