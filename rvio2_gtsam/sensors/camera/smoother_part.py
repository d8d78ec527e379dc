"""The camera inside one oracle run: each landmark whose track ends (or fills the window) at a
step, triangulated at the current window, trimmed and gated, becomes an inverse-depth camera
factor (λ kept as a variable, Huber-robust) with a weak prior on ρ."""
from __future__ import annotations

import numpy as np
from scipy.stats import chi2 as chi2_dist

from factors import gtsam_factors as gf
from factors.camera_term import CAMERA_EFFECTS, LandmarkRejected, landmark_residual, triangulate_landmark
from factors.row_motion import chain_row_rotations, row_rotation

from ...estimator.schedule import landmark_schedule, rolling_shutter_delay, trim_track_ends
from ...smoother import keys as K
from . import GATE_PROBABILITY
from .skips import SKIP_REASONS, skip_reason

CHI2_GATE = 0.999  # landmarks whose triangulated residual exceeds this χ² quantile are rejected
# The camera's one gate, GATE_PROBABILITY (sensors/camera/__init__.py), is the robust loss's: the Huber loss of a
# camera factor is quadratic up to this χ²(2M − 3) quantile of its whitened norm, so both estimators weigh the
# same inliers fully; beyond it the landmark is down-weighted, scored as a robust outlier and left out of χ²
ROBUST_LOSS = True  # False: plain Gaussian camera factors (tests of the analytic Jacobians against GTSAM's)
INVERSE_DEPTH_PRIOR_SIGMA = 1.0  # 1/m: a weak prior on each landmark's ρ keeps a landmark without
# parallax (at rest, the estimated drift fakes a baseline) from making the window's system singular;
# it is a regularizer, not a measurement, and is left out of χ² (its information is ≪ the data's).


class CameraSmootherPart:
    """The camera in one oracle run (``oracle``: smoother.oracle.OracleSmoother)."""

    name = "camera"

    def __init__(self, oracle):
        self.oracle = oracle
        ds = oracle.ds
        self.schedule = landmark_schedule(ds.tracks, ds.images, oracle.window, rolling_shutter_delay(oracle.model))
        self.row_rotations: dict = {}  # image k -> factors.row_motion.RowRotation of k−1 → k (rolling shutter)
        self.skipped = {k: 0 for k in SKIP_REASONS}
        self.n_landmarks = 0

    def start(self, init, calib, graph, values, stamps) -> None:
        pass

    def factors(self, k: int, est, calib, graph, values, stamps, t: float) -> None:
        """The landmarks whose tracks end (or fill the window) at image k; ``est`` holds the new step's values."""
        oracle, ds = self.oracle, self.oracle.ds
        if rolling_shutter_delay(oracle.model):  # the gyro's rotation inside the interval, for the row poses
            self.row_rotations[k] = row_rotation(ds.imu.t_ns, ds.imu.gyro, ds.imu.accel, int(ds.images.t_ns[k - 1]),
                                                 int(ds.images.t_ns[k]), calib, est.atVector(K.b_g(k - 1)),
                                                 est.atVector(K.b_a(k - 1)))
        for track in self.schedule.get(k, []):
            self._add_landmark(track, k, est, calib, graph, values, stamps, t)

    def _add_landmark(self, track, k, est, calib, graph, values, stamps, t):
        model = self.oracle.model
        if len(track.images) < 2:
            self.skipped["single_observation"] += 1
            return
        if track.images[0] < self.oracle.k0:
            self.skipped["outside_window"] += 1
            return
        tri = {}

        def whitened(trk):  # λ triangulated at the current window, then the whitened residual
            chain = trk.chain
            R_rel = np.array([est.atRot3(K.R_rel(i)).matrix() for i in chain[1:]])
            p_rel = np.array([est.atVector(K.p_rel(i)) for i in chain[1:]])
            frame_dt = np.diff(self.oracle.ds.images.t_ns[chain]) * 1e-9
            frames = trk.images - trk.images[0]
            rows = chain_row_rotations(self.row_rotations, chain)
            lam = triangulate_landmark(trk.uv, frames, R_rel, p_rel, calib, model.pixel_noise, frame_dt=frame_dt,
                                       row_rotations=rows)
            r = landmark_residual(trk.uv, frames, R_rel, p_rel, lam, calib, model.nominal, model.pixel_noise,
                                  frame_dt=frame_dt, jacobians=False, row_rotations=rows)
            tri.update(lam=lam, frame_dt=frame_dt, rows=rows, r=r)
            return r

        try:
            track, dropped = trim_track_ends(track, whitened)
            self.skipped["track_end_outlier"] += dropped
            r = tri["r"]  # trim_track_ends evaluates the returned track last
        except LandmarkRejected as err:
            self.skipped[skip_reason(err)] += 1
            return
        idx, chain = track.images, track.chain
        lam, frame_dt, rows = tri["lam"], tri["frame_dt"], tri["rows"]
        if r @ r > chi2_dist.ppf(CHI2_GATE, max(2 * len(idx) - 3, 1)):
            self.skipped["chi2_gate"] += 1
            return
        j = self.n_landmarks
        self.n_landmarks += 1
        values.insert(K.lam(j), np.asarray(lam, dtype=float))
        stamps[K.lam(j)] = t
        rel_keys = [(K.R_rel(i), K.p_rel(i)) for i in chain[1:]]
        cam_eff = {n: self.oracle.effect_key(n, k) for n in model.effects_of(CAMERA_EFFECTS)}
        huber_k = float(np.sqrt(chi2_dist.ppf(GATE_PROBABILITY, max(2 * len(idx) - 3, 1)))) if ROBUST_LOSS else None
        self.oracle._add(graph, "camera", gf.camera_factor(track, frame_dt, rel_keys, K.lam(j), cam_eff, model,
                                                           row_rotations=rows, huber_k=huber_k))
        R = np.zeros((1, 3))
        R[0, 2] = 1.0 / INVERSE_DEPTH_PRIOR_SIGMA
        self.oracle._add(graph, "regularizer", gf.prior_factor(R, np.zeros(1), [K.lam(j)], [gf.VEC], [np.asarray(lam, float)]))

    def score(self, factor, est) -> tuple[float, bool]:
        """The χ² of one of its factors when it leaves the window: the unweighted one (robust loss),
        and whether it counts (beyond the Huber knee it is a robust outlier, left out of χ²)."""
        r = np.asarray(factor.unwhitenedError(est), dtype=float)
        if r @ r > chi2_dist.ppf(GATE_PROBABILITY, max(factor.dim() - 3, 1)):
            self.skipped["robust_outlier"] += 1
            return 0.0, False
        return float(r @ r), True

    def record(self, est) -> dict:
        return {}

    def result(self, est, marginals, records, by_term) -> dict:
        c, d = by_term.get("camera", (0.0, 0))
        rms = float(self.oracle.model.pixel_noise * np.sqrt(c / d)) if d else None
        return {"residual_rms": rms, "extra": {}}
