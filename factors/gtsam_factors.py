"""The terms of ``factors`` as custom GTSAM factors (thin wrappers, explicit keys, as in GTSAM's
Python examples). A variable is a ``Rot3`` (right perturbation, GTSAM's retract) or a vector
(``Values.insert(key, np.ndarray)``); each wrapper reads its variables, calls the one residual
function of the term and hands GTSAM the residual and the analytic Jacobians."""
from __future__ import annotations

from typing import Callable, Sequence

import gtsam
import numpy as np

from .camera_term import LandmarkRejected, landmark_residual
from .composition import composition_residual
from .effects import get_effect
from .imu_term import imu_residual
from .prior_term import prior_residual

ROT, VEC = "rot", "vec"
REJECTED_RESIDUAL = 1e3  # per coordinate, in σ: what a landmark costs when a trial step puts it behind a camera


def read_values(values: gtsam.Values, keys: Sequence[int], kinds: Sequence[str]) -> list[np.ndarray]:
    """The variables ``keys`` as numpy arrays (3×3 for rotations)."""
    return [values.atRot3(k).matrix() if kind == ROT else values.atVector(k) for k, kind in zip(keys, kinds)]


def custom_factor(keys: Sequence[int], kinds: Sequence[str], noise, fn: Callable) -> gtsam.CustomFactor:
    """A CustomFactor from ``fn(variables, want_jacobians) -> (residual, [J per key])``."""
    keys = [int(k) for k in keys]

    def error(this, values, H):
        r, J = fn(read_values(values, keys, kinds), H is not None)
        if H is not None:
            for i, Ji in enumerate(J):
                H[i] = np.asarray(Ji, dtype=float)
        return np.asarray(r, dtype=float)

    return gtsam.CustomFactor(noise, gtsam.KeyVector(keys), error)


def imu_factor(pre, keys: dict[str, int], effect_keys: dict[str, int]) -> gtsam.CustomFactor:
    """The robocentric IMU term (R-VIO2 eq. 16–21) on keys g, v0, b_g0, b_a0, R_rel, p_rel, v1, b_g1, b_a1
    and one key per IMU effect; noise = the preintegrated covariance."""
    names = ["g", "v0", "b_g0", "b_a0", "R_rel", "p_rel", "v1", "b_g1", "b_a1"]
    kinds = [VEC, VEC, VEC, VEC, ROT, VEC, VEC, VEC, VEC] + [VEC] * len(effect_keys)
    effects = list(effect_keys)

    def fn(x, want):
        r, J = imu_residual(pre, *x[:9], effect_values=dict(zip(effects, x[9:])), jacobians=want)
        return r, ([J[n] for n in names] + [J[e] for e in effects]) if want else None

    return custom_factor([keys[n] for n in names] + list(effect_keys.values()), kinds,
                         gtsam.noiseModel.Gaussian.Covariance(pre.cov), fn)


def camera_factor(track, frame_dt, rel_keys: list[tuple[int, int]], lam_key: int, effect_keys: dict[str, int],
                  model, row_rotations=None, huber_k: float | None = None) -> gtsam.CustomFactor:
    """The inverse-depth camera term of one landmark (R-VIO2 eq. 22–33), λ kept as a variable:
    keys λ, then (R_rel, p_rel) of each interval of the track, then the camera effects;
    ``row_rotations`` shape the rolling-shutter row poses (factors/row_motion.py). ``huber_k``: a
    ``gtsam.noiseModel.Robust`` Huber loss on the landmark's whitened residual norm (weight 1 up to k)."""
    effects = list(effect_keys)
    frames = track.images - track.images[0]
    K = len(rel_keys)
    keys = [lam_key] + [k for pair in rel_keys for k in pair] + list(effect_keys.values())
    kinds = [VEC] + [ROT, VEC] * K + [VEC] * len(effects)

    def fn(x, want):
        lam = x[0]
        R_rel = np.array(x[1:1 + 2 * K:2])
        p_rel = np.array(x[2:2 + 2 * K:2])
        calib = model.calibration(dict(zip(effects, x[1 + 2 * K:])))
        try:
            out = landmark_residual(track.uv, frames, R_rel, p_rel, lam, calib, model.nominal, model.pixel_noise,
                                    effects=tuple(effects), frame_dt=frame_dt, jacobians=want, check_in_front=False,
                                    row_rotations=row_rotations)
        except LandmarkRejected:  # a trial step put the point exactly in a camera plane (or NaN):
            r = np.full(2 * len(frames), REJECTED_RESIDUAL)  # a large cost, so that the step is refused
            J_lam = np.zeros((len(r), 3))
            J_lam[:3] = np.eye(3)  # keeps λ determined in the (refused) linearization
            return r, ([J_lam] + [np.zeros((len(r), 3))] * (2 * K) + [np.zeros((len(r), get_effect(e).dim))
                                                                     for e in effects] if want else None)
        if not want:
            return out, None
        r, J_lam, J_R, J_p, J_eff = out
        J = [J_lam]
        for n in range(K):
            J += [J_R[:, n, :], J_p[:, n, :]]
        return r, J + [J_eff[e] for e in effects]

    noise = gtsam.noiseModel.Unit.Create(2 * len(frames))
    if huber_k is not None:
        noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(float(huber_k)), noise)
    return custom_factor(keys, kinds, noise, fn)


def composition_factor(keys_k: tuple[int, int, int], rel: tuple[int, int], keys_k1: tuple[int, int, int],
                       sigmas) -> gtsam.CustomFactor:
    """Composition (R-VIO2 eq. 42–44) between per-step global states, as a tight factor; ``sigmas``
    = (rotation, position, gravity)."""
    keys = [*keys_k, *rel, *keys_k1]
    kinds = [ROT, VEC, VEC, ROT, VEC, ROT, VEC, VEC]
    names = ("R_G_Rk", "p_Rk_G", "g_Rk", "R_rel", "p_rel", "R_G_Rk1", "p_Rk1_G", "g_Rk1")

    def fn(x, want):
        r, J = composition_residual(*x, jacobians=want)
        return r, ([J[n] for n in names] if want else None)

    return custom_factor(keys, kinds, gtsam.noiseModel.Diagonal.Sigmas(np.repeat(np.asarray(sigmas, float), 3)), fn)


def prior_factor(R: np.ndarray, r: np.ndarray, keys: Sequence[int], kinds: Sequence[str],
                 linearization: Sequence[np.ndarray]) -> gtsam.CustomFactor:
    """The square-root information prior ``‖R (x ⊖ x̂) − r‖²`` (R-VIO2 eq. 38) over ``keys``."""

    def fn(x, want):
        return prior_residual(R, r, kinds, x, linearization, jacobians=want)

    return custom_factor(keys, kinds, gtsam.noiseModel.Unit.Create(R.shape[0]), fn)


def diagonal_prior(keys: Sequence[int], kinds: Sequence[str], means: Sequence[np.ndarray],
                   sigmas: Sequence[float]) -> gtsam.CustomFactor:
    """An independent prior on each variable, ``σ`` per variable (initialization, effect priors)."""
    dims = [3 if k == ROT else np.asarray(m).size for k, m in zip(kinds, means)]
    R = np.diag(np.concatenate([np.full(d, 1.0 / s) for d, s in zip(dims, sigmas)]))
    return prior_factor(R, np.zeros(R.shape[0]), keys, kinds, means)


def gravity_magnitude_factor(key: int, g_known: float) -> gtsam.CustomFactor:
    """``(|g| − g_known)/σ`` on gravity's variable (factors/gravity_magnitude.py)."""
    from .gravity_magnitude import gravity_magnitude_residual

    def fn(x, want):
        r, J = gravity_magnitude_residual(x[0], g_known, jacobians=want)
        return r, ([J] if want else None)

    return custom_factor([key], [VEC], gtsam.noiseModel.Unit.Create(1), fn)


def random_walk_factor(key0: int, key1: int, dim: int, sigma: float) -> gtsam.CustomFactor:
    """``x1 − x0 ~ N(0, σ² I)``: one step of a random walk of a vector (a drifting effect)."""
    eye = np.eye(dim)

    def fn(x, want):
        return x[1] - x[0], ([-eye, eye] if want else None)

    return custom_factor([key0, key1], [VEC, VEC], gtsam.noiseModel.Isotropic.Sigma(dim, float(sigma)), fn)


def linear_drift_factor(key0: int, key1: int, key_rate: int, dim: int, dt: float, sigma: float) -> gtsam.CustomFactor:
    """``x1 − x0 − Δt ẋ ~ N(0, σ² I)``: one step of a linear drift of a vector at the rate ``ẋ`` (``σ`` tight:
    an equality up to it)."""
    eye = np.eye(dim)

    def fn(x, want):
        return x[1] - x[0] - dt * x[2], ([-eye, eye, -dt * eye] if want else None)

    return custom_factor([key0, key1, key_rate], [VEC, VEC, VEC], gtsam.noiseModel.Isotropic.Sigma(dim, float(sigma)), fn)


def term_factor(names: Sequence[str], keys: Sequence[int], kinds: Sequence[str], effect_names: Sequence[str],
                effect_keys: Sequence[int], calibration: Callable, noise, residual: Callable) -> gtsam.CustomFactor:
    """A term on named variables and effects as a CustomFactor: ``residual(x, calib, want) -> (r, J)``
    with ``x`` by name, ``J`` by variable and effect name; ``calibration(values by effect name)`` gives
    the calibration at the effects' current values (e.g. ``Model.calibration``). Used by every
    sensor plugin's term (rvio2_gtsam/smoother/aiding.py)."""
    names, effect_names = list(names), list(effect_names)
    n = len(names)

    def fn(x, want):
        calib = calibration(dict(zip(effect_names, x[n:])))
        r, J = residual(dict(zip(names, x[:n])), calib, want)
        return r, ([J[v] for v in names] + [J[e] for e in effect_names]) if want else None

    return custom_factor(list(keys) + list(effect_keys), list(kinds) + [VEC] * len(effect_names), noise, fn)
