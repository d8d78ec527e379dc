"""The terms of ``factors`` linearized into rows over a FilterState (shared by the square-root
filter and the EKF): propagation of the newest block (R-VIO2 eq. 11–15), the IMU term rows
(eq. 16–21), the camera term rows with λ eliminated by the nullspace projection (eq. 32–37),
composition (eq. 42–48) and the choice of blocks to marginalize (§III-D.2).
Rows are whitened and follow the linearized cost ``‖r + J δx‖²``."""
from __future__ import annotations

import numpy as np

from factors.camera_term import CAMERA_EFFECTS, landmark_residual, project_out_landmark, triangulate_landmark
from factors.composition import compose_global, composition_jacobians
from factors.imu_term import IMU_EFFECTS, imu_residual, preintegrate, whiten
from factors.row_motion import chain_row_rotations, row_rotation

from ..estimator.model import Model
from ..estimator.schedule import rolling_shutter_delay
from .state import FilterState


def effect_values(state: FilterState, model: Model) -> dict[str, np.ndarray]:
    return {n: state.values[("effect", n)] for n in model.effects}


def current_calibration(state: FilterState, model: Model):
    return model.calibration(effect_values(state, model))


def preintegrate_step(state: FilterState, model: Model, dataset, k: int):
    """IMU preintegration of image interval k−1 → k at the current estimates (eq. 11, 18)."""
    calib = current_calibration(state, model)
    return preintegrate(dataset.imu.t_ns, dataset.imu.gyro, dataset.imu.accel, int(dataset.images.t_ns[k - 1]),
                        int(dataset.images.t_ns[k]), calib, model.nominal, state.values[("b_g", k - 1)],
                        state.values[("b_a", k - 1)], model.imu_noise, effects=model.effects_of(IMU_EFFECTS))


def append_prediction(state: FilterState, pre, k: int) -> None:
    """Append the predicted relative pose, velocity and biases of image k (R-VIO2 §III-B)."""
    g, v0 = state.values[("g",)], state.values[("v", k - 1)]
    state.add(("R_rel", k), pre.dR)
    state.add(("p_rel", k), v0 * pre.dt + 0.5 * g * pre.dt**2 + pre.dp)
    state.add(("v", k), pre.dR.T @ (v0 + g * pre.dt + pre.dv))
    state.add(("b_g", k), state.values[("b_g", k - 1)])
    state.add(("b_a", k), state.values[("b_a", k - 1)])


def imu_rows(state: FilterState, model: Model, pre, k: int):
    """Whitened IMU term (R-VIO2 eq. 20–21): ``(r, J)`` over the state's columns."""
    x = state.values
    names = model.effects_of(IMU_EFFECTS)
    r, J = imu_residual(pre, x[("g",)], x[("v", k - 1)], x[("b_g", k - 1)], x[("b_a", k - 1)], x[("R_rel", k)],
                        x[("p_rel", k)], x[("v", k)], x[("b_g", k)], x[("b_a", k)],
                        effect_values={n: x[("effect", n)] for n in names})
    rw, Jw = whiten(r, J, pre.cov)
    blocks = {("g",): Jw["g"], ("v", k - 1): Jw["v0"], ("b_g", k - 1): Jw["b_g0"], ("b_a", k - 1): Jw["b_a0"],
              ("R_rel", k): Jw["R_rel"], ("p_rel", k): Jw["p_rel"], ("v", k): Jw["v1"], ("b_g", k): Jw["b_g1"],
              ("b_a", k): Jw["b_a1"]}
    blocks.update({("effect", n): Jw[n] for n in names})
    return rw, state.scatter(15, blocks)


def row_rotation_step(state: FilterState, model: Model, dataset, k: int):
    """The gyroscope's rotation inside image interval k−1 → k (``factors.row_motion``) at the
    current estimates, for the rolling-shutter row poses; None when the model has no rolling shutter."""
    if not rolling_shutter_delay(model):
        return None
    calib = current_calibration(state, model)
    return row_rotation(dataset.imu.t_ns, dataset.imu.gyro, dataset.imu.accel, int(dataset.images.t_ns[k - 1]),
                        int(dataset.images.t_ns[k]), calib, state.values[("b_g", k - 1)], state.values[("b_a", k - 1)])


def landmark_rows(state: FilterState, model: Model, track, image_t_ns, lam=None, x_n=None, row_rotations=None):
    """One landmark's camera term with λ eliminated (R-VIO2 eq. 34–37): ``(r2, J2, λ, r, J_lam, J_x)``.
    λ is triangulated at the current window unless given (from the undistorted ``x_n`` when the
    caller has them); LandmarkRejected if it cannot be. ``row_rotations``: {image k: RowRotation of
    interval k−1 → k} (rolling shutter; ``row_rotation_step``)."""
    idx, chain = track.images, track.chain
    x = state.values
    R_rel = np.array([x[("R_rel", i)] for i in chain[1:]])
    p_rel = np.array([x[("p_rel", i)] for i in chain[1:]])
    frame_dt = np.diff(image_t_ns[chain]) * 1e-9
    frames = idx - idx[0]
    calib = current_calibration(state, model)
    rows = chain_row_rotations(row_rotations, chain)
    if lam is None:
        lam = triangulate_landmark(track.uv, frames, R_rel, p_rel, calib, model.pixel_noise, frame_dt=frame_dt,
                                   x_n=x_n, row_rotations=rows)
    names = model.effects_of(CAMERA_EFFECTS)
    r, J_lam, J_R, J_p, J_eff = landmark_residual(track.uv, frames, R_rel, p_rel, lam, calib, model.nominal,
                                                  model.pixel_noise, effects=names, frame_dt=frame_dt,
                                                  row_rotations=rows)
    blocks = {}
    for n, i in enumerate(chain[1:]):
        blocks[("R_rel", i)] = J_R[:, n, :]
        blocks[("p_rel", i)] = J_p[:, n, :]
    blocks.update({("effect", n): J_eff[n] for n in names})
    J_x = state.scatter(len(r), blocks)
    r2, J2 = project_out_landmark(r, J_lam, J_x)
    return r2, J2, lam, r, J_lam, J_x


def compose(state: FilterState, k: int):
    """Shift the global state from R_{k−1} to R_k (eq. 42–44) and return ``V`` (dim × dim) of
    Lemma 1 (eq. 46–48): new error = V · old error."""
    x = state.values
    R_G, p_G, g = compose_global(x[("theta_G",)], x[("p_G",)], x[("g",)], x[("R_rel", k)], x[("p_rel", k)])
    V_G, V_w = composition_jacobians(x[("R_rel", k)], p_G, g)
    sl = state.slices()
    V = np.eye(state.dim)
    G = np.r_[sl[("theta_G",)].start:sl[("g",)].stop]
    W = np.r_[sl[("R_rel", k)].start:sl[("R_rel", k)].stop, sl[("p_rel", k)].start:sl[("p_rel", k)].stop]
    V[np.ix_(G, G)] = V_G
    V[np.ix_(G, W)] = V_w
    x[("theta_G",)], x[("p_G",)], x[("g",)] = R_G, p_G, g
    return V, G, W, V_G, V_w


def keys_to_marginalize(state: FilterState, k: int, window: int) -> list[tuple]:
    """The old velocity and biases, and the oldest relative pose once the window holds more
    than ``window`` images (Lemma 2's x_m)."""
    out = [("v", k - 1), ("b_g", k - 1), ("b_a", k - 1)]
    frames = state.window_frames()
    if len(frames) > window:
        oldest = frames[1]
        out = [("R_rel", oldest), ("p_rel", oldest)] + out
    return out
