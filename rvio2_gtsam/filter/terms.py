"""The terms of ``factors`` linearized into rows over a FilterState (shared by the square-root
filter and the EKF): propagation of the newest block (R-VIO2 eq. 11–15), the IMU term rows
(eq. 16–21), the camera term rows with λ eliminated by the nullspace projection (eq. 32–37),
composition (eq. 42–48) and the choice of blocks to marginalize (§III-D.2).
Rows are whitened and follow the linearized cost ``‖r + J δx‖²``."""
from __future__ import annotations

import numpy as np

from factors import camera_batch
from factors.camera_term import CAMERA_EFFECTS, landmark_residual, project_out_landmark, triangulate_landmark
from factors.composition import compose_global, composition_jacobians
from factors.imu_term import IMU_EFFECTS, imu_residual, preintegrate, whiten
from factors.row_motion import chain_row_rotations, row_rotation

from ..estimator.model import Model
from ..estimator.schedule import MIN_TRIMMED_OBSERVATIONS, observation_gate, rolling_shutter_delay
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


def _imu_term(state: FilterState, model: Model, pre, k: int, jacobians: bool = True):
    """``factors.imu_term.imu_residual`` of interval k−1 → k at the state's values, and the IMU effects."""
    x = state.values
    names = model.effects_of(IMU_EFFECTS)
    r, J = imu_residual(pre, x[("g",)], x[("v", k - 1)], x[("b_g", k - 1)], x[("b_a", k - 1)], x[("R_rel", k)],
                        x[("p_rel", k)], x[("v", k)], x[("b_g", k)], x[("b_a", k)],
                        effect_values={n: x[("effect", n)] for n in names}, jacobians=jacobians)
    return r, J, names


def imu_rows(state: FilterState, model: Model, pre, k: int):
    """Whitened IMU term (R-VIO2 eq. 20–21): ``(r, J)`` over the state's columns."""
    r, J, names = _imu_term(state, model, pre, k)
    rw, Jw = whiten(r, J, pre.cov)
    blocks = {("g",): Jw["g"], ("v", k - 1): Jw["v0"], ("b_g", k - 1): Jw["b_g0"], ("b_a", k - 1): Jw["b_a0"],
              ("R_rel", k): Jw["R_rel"], ("p_rel", k): Jw["p_rel"], ("v", k): Jw["v1"], ("b_g", k): Jw["b_g1"],
              ("b_a", k): Jw["b_a1"]}
    blocks.update({("effect", n): Jw[n] for n in names})
    return rw, state.scatter(15, blocks)


def imu_residual_whitened(state: FilterState, model: Model, pre, k: int) -> np.ndarray:
    """The whitened IMU residual of :func:`imu_rows` alone (no Jacobians: the diagnosis's record)."""
    r, _, _ = _imu_term(state, model, pre, k, jacobians=False)
    return whiten(r, {}, pre.cov)[0]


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


class StepLandmarkRows:
    """The camera terms of L landmarks of one step with λ eliminated (``landmark_batch``); arrays
    are padded to the longest track, ``n_rows[l]`` = 2M_l − 3 rows of landmark l are real."""

    def __init__(self, L: int, n: int):
        self.ok = np.zeros(L, dtype=bool)
        self.reasons: list = [None] * L  # LandmarkRejected's message where not ok
        self.lam = np.zeros((L, 3))
        self.r: list = [None] * L  # (2M_l,) whitened residual at λ (before the elimination)
        self.n_rows = np.zeros(L, dtype=int)
        self.r2 = np.zeros((L, 0))  # (L, R) projected residual, zero-padded
        self.J2 = np.zeros((L, 0, n))  # (L, R, n) projected Jacobian over the state's columns, zero-padded

    def rows(self, l: int) -> tuple[np.ndarray, np.ndarray]:
        """``(r2, J2)`` of landmark l."""
        m = self.n_rows[l]
        return self.r2[l, :m], self.J2[l, :m]


class StepCamera:
    """The camera term of the landmarks processed at one step, at one state (factors.camera_batch):
    the window's chain of poses and the calibration are composed once and serve every call."""

    def __init__(self, state: FilterState, model: Model, image_t_ns, row_rotations=None):
        x = state.values
        self.state, self.model = state, model
        self.frames = np.array(state.window_frames())
        self.w0, self.newest = int(self.frames[0]), int(self.frames[-1])
        self.chain = camera_batch.window_chain([x[("R_rel", i)] for i in self.frames[1:]],
                                               [x[("p_rel", i)] for i in self.frames[1:]],
                                               np.diff(image_t_ns[self.frames]) * 1e-9,
                                               chain_row_rotations(row_rotations, self.frames))
        self.calib = current_calibration(state, model)
        self.effects = model.effects_of(CAMERA_EFFECTS)
        self.rolling_shutter = self.calib.t_r != 0 or "rolling_shutter" in self.effects
        self._last = None  # (id → position, geometry, tracks) of the last _geometry call

    def _geometry(self, tracks):
        """The tracks' LandmarkBatchGeometry; of the last call's tracks (or some of them: the ones
        that triangulated, for their rows) it is the last one's, not computed again."""
        ids = [id(t) for t in tracks]
        if self._last is not None:
            where = self._last[0]
            if all(i in where for i in ids):
                pos = [where[i] for i in ids]
                return self._last[1] if pos == list(range(len(where))) else self._last[1].take(pos)
        geo = self._prepare(tracks)
        self._last = ({i: n for n, i in enumerate(ids)}, geo, list(tracks))  # the tracks: their ids stay theirs
        return geo

    def _prepare(self, tracks):
        for t in tracks:
            if int(t.chain[-1]) != self.newest or int(t.images[0]) < self.w0:
                raise ValueError(f"landmark_batch: track {t.feature_id} (images {t.images[0]}..{t.chain[-1]}) "
                                 f"is not inside the window {self.w0}..{self.newest} ending at the newest image")
        return camera_batch.prepare(self.chain, [t.uv for t in tracks], [t.images - self.w0 for t in tracks],
                                    self.calib, self.rolling_shutter)

    def triangulate(self, tracks, x_n=None, lam0=None, trim: bool = False):
        """λ of every track (camera_term.triangulate_landmark): ``(λ (L,3), ok (L,), reasons, r)`` with
        ``r[l]`` the (2M_l,) whitened residual at λ. ``x_n``: the tracks' undistorted pixels (list)
        when the caller has them; ``lam0`` (L,3): where Gauss–Newton starts (NaN rows: the midpoint).
        ``trim``: the compiled refinement also drops end observations as trim_track_ends does
        (camera_batch.triangulate); a fifth output ``kept`` (L,2) holds, per track, the observations
        dropped at its start and the number kept after them (λ and ``r`` are of those), and
        ``reasons[l] == camera_batch.RETRY`` marks a trimmed track to triangulate again from ``λ[l]``."""
        geo = self._geometry(tracks)
        if x_n is None:
            from factors.camera_model import undistort

            x_n = np.split(undistort(self.calib.camera, np.concatenate([t.uv for t in tracks])),
                           np.cumsum([len(t.uv) for t in tracks])[:-1])
        L, M = geo.f.shape
        xn = np.empty((L, M, 2))
        for l, xl in enumerate(x_n):
            xn[l, :len(xl)], xn[l, len(xl):] = xl, xl[0]
        out = camera_batch.triangulate(geo, self.chain, xn, self.calib, self.model.pixel_noise,
                                       lam0=None if lam0 is None else np.asarray(lam0, dtype=float),
                                       trim=(observation_gate(), MIN_TRIMMED_OBSERVATIONS) if trim else None)
        lam, ok, reasons, r = out[:4]
        n = out[4][:, 1] if trim else geo.n_obs
        r = [r[l, :2 * n[l]] for l in range(L)]
        return (lam, ok, reasons, r, out[4]) if trim else (lam, ok, reasons, r)

    def rows(self, tracks, lam) -> "StepLandmarkRows":
        """The camera terms of ``tracks`` at their λ (L,3) with λ eliminated (eq. 34–37)."""
        state, names = self.state, self.effects
        out = StepLandmarkRows(len(tracks), state.dim)
        if not tracks:
            return out
        geo = self._geometry(tracks)
        L, M = geo.f.shape
        out.lam = np.asarray(lam, dtype=float).reshape(L, 3)
        res = camera_batch.evaluate(geo, self.chain, out.lam, self.calib, self.model.nominal, self.model.pixel_noise,
                                    effects=names)
        K = self.chain.K
        keys = [key for i in self.frames[1:] for key in (("R_rel", int(i)), ("p_rel", int(i)))]
        cols = state.columns(keys + [("effect", n) for n in names])
        Z = np.concatenate([res.r[..., None], np.stack([res.J_R, res.J_p], axis=3).reshape(L, 2 * M, 6 * K)]
                           + [res.J_eff[n] for n in names], axis=2)
        P = camera_batch.project_out(res.J_lam, Z)
        out.r2 = P[..., 0]
        out.J2 = np.zeros((L, P.shape[1], state.dim))
        out.J2[:, :, cols] = P[..., 1:]
        n_obs = geo.n_obs
        for l in range(L):
            if not res.ok[l]:
                out.reasons[l] = res.reasons[l]
                continue
            out.ok[l] = True
            out.r[l] = res.r[l, :2 * n_obs[l]]
            out.n_rows[l] = 2 * n_obs[l] - 3
        return out


def landmark_batch(state: FilterState, model: Model, tracks, image_t_ns, x_n=None,
                   row_rotations=None, lam0=None) -> StepLandmarkRows:
    """:func:`landmark_rows` of every track of a step at once (StepCamera: triangulation, then the
    rows): the tracks' chains end at the window's newest image. ``x_n``: the tracks' undistorted
    pixels (list) when the caller has them; ``lam0`` (L,3): λ at a nearby state to start
    Gauss–Newton from (the iterations of an update). Equal to landmark_rows, landmark by landmark,
    to round-off (tests/test_camera_batch.py)."""
    out = StepLandmarkRows(len(tracks), state.dim)
    if not tracks:
        return out
    cam = StepCamera(state, model, image_t_ns, row_rotations)
    lam, ok, reasons, _ = cam.triangulate(tracks, x_n, lam0)
    idx = np.flatnonzero(ok)
    rows = cam.rows([tracks[l] for l in idx], lam[idx])
    out.lam, out.reasons = lam, list(reasons)
    out.r2 = np.zeros((len(tracks),) + rows.r2.shape[1:])
    out.J2 = np.zeros((len(tracks),) + rows.J2.shape[1:])
    out.r2[idx], out.J2[idx] = rows.r2, rows.J2
    for i, l in enumerate(idx):
        out.ok[l], out.n_rows[l], out.r[l] = rows.ok[i], rows.n_rows[i], rows.r[i]
        if not rows.ok[i]:
            out.reasons[l] = rows.reasons[i]
    return out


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
