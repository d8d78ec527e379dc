"""The camera inside one filter run: the landmarks whose tracks end at a step, triangulated,
trimmed, gated (χ² of the projected innovation, R-VIO2's implementation) and turned into the
update's rows (inverse depth eliminated by the left nullspace, filter/terms.landmark_rows), with
the innovations, gate verdicts and pixel residuals the noise measurement and the diagnosis read."""
from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.stats import chi2

from factors.camera_model import undistort
from factors.camera_term import LandmarkRejected

from ...estimator.schedule import landmark_schedule, rolling_shutter_delay, trim_track_ends
from ...filter import terms
from ...filter.state import FilterState
from .skips import SKIP_REASONS, skip_reason

GATE_PROBABILITY = 0.95  # χ² test of each landmark's projected innovation (R-VIO2's implementation)


@lru_cache(maxsize=None)
def _gate(dof: int) -> float:
    """The χ² gate of a landmark with ``dof`` residuals (``GATE_PROBABILITY`` quantile)."""
    return float(chi2.ppf(GATE_PROBABILITY, dof))


def _whiten(S: np.ndarray, r: np.ndarray) -> np.ndarray:
    """``L⁻¹ r`` with ``S = L Lᵀ`` (Cholesky): the innovation in units of its predicted σ."""
    from scipy.linalg import cho_factor, solve_triangular

    L, _ = cho_factor(S, lower=True, check_finite=False)
    return solve_triangular(L, r, lower=True, check_finite=False)


class CameraFilterPart:
    """The camera in one filter run (``filt``: filter.driver.RobocentricFilter)."""

    name = "camera"

    def __init__(self, filt):
        self.filt = filt
        ds = filt.ds
        self.schedule = landmark_schedule(ds.tracks, ds.images, filt.window, rolling_shutter_delay(filt.model))
        self.keeps_window = len(ds.tracks) > 0  # its terms reach the window's older relative poses
        self.max_features = filt.max_features
        self.row_rotations: dict = {}  # image k -> factors.row_motion.RowRotation of k−1 → k (rolling shutter)
        self.skipped = {k: 0 for k in SKIP_REASONS}
        self.nis, self.nis_dof = 0.0, 0
        self.cam_sq, self.cam_n = 0.0, 0  # pixel residuals of the accepted landmarks at the prediction
        self.innovations: list[np.ndarray] = []  # whitened projected innovation of every gated landmark
        self.innovation_accepted: list[bool] = []  # its gate verdict (estimator/noise.py measures σ from both)
        self.pixel_residuals: list[np.ndarray] = []  # its pixel residuals [px] at λ, dof-corrected (estimator/noise.py)

    def start(self, init, calib) -> list:
        return []  # no state blocks of its own (the effects are the model's)

    def before_augment(self, k: int) -> None:
        """The gyro's rotation inside the interval k−1 → k, for the row poses (rolling shutter)."""
        rows = terms.row_rotation_step(self.filt.state, self.filt.model, self.filt.ds, k)
        if rows is not None:
            self.row_rotations[k] = rows
            self.row_rotations.pop(k - 2 * self.filt.window - 2, None)  # long out of every track's chain

    def rows(self, k: int) -> "LandmarkBatch":
        tracks = self.schedule.get(k, [])
        if self.max_features is not None:
            tracks = tracks[: self.max_features]
        return self.linearizer(tracks)

    def linearizer(self, tracks) -> "LandmarkBatch":
        """The landmarks of this step that pass triangulation and the gate, as rows at any state."""
        filt = self.filt
        model = filt.model
        batch = LandmarkBatch(filt.state, model, filt.ds.images.t_ns, self.row_rotations)
        usable = []
        for track in tracks:
            if len(track.images) < 2:
                self.skipped["single_observation"] += 1
            elif track.images[0] < filt.state.window_frames()[0]:
                self.skipped["outside_window"] += 1
            else:
                usable.append(track)
        if not usable:
            return batch
        # one undistortion of every pixel of the step (the rays that start each triangulation)
        x_n = undistort(terms.current_calibration(filt.state, model).camera, np.concatenate([t.uv for t in usable]))
        splits = np.cumsum([len(t.uv) for t in usable])[:-1]
        for track, x_track in zip(usable, np.split(x_n, splits)):
            rows = {}

            def whitened(t, x=x_track, full=len(track.images)):
                rows["out"] = terms.landmark_rows(filt.state, model, t, filt.ds.images.t_ns,
                                                  row_rotations=self.row_rotations,
                                                  x_n=x if len(t.images) == full else None)
                return rows["out"][3]

            try:
                track, dropped = trim_track_ends(track, whitened)
                self.skipped["track_end_outlier"] += dropped
                r2, J2, lam, r, *_ = rows["out"]
            except LandmarkRejected as err:
                self.skipped[skip_reason(err)] += 1
                continue
            if len(r2) == 0:
                continue
            S = filt.innovation_covariance(J2)
            w = _whiten(S, r2)  # S^{-1/2} r₂: N(0, I) when the model is right
            d2 = float(w @ w)
            accepted = d2 <= _gate(len(r2))
            self.innovations.append(w)
            self.innovation_accepted.append(accepted)
            m2 = len(r)  # 2M pixel residuals at the triangulated λ: E r² = σ² (2M − 3)/(2M) per coordinate
            self.pixel_residuals.append(r * model.pixel_noise * np.sqrt(m2 / max(m2 - 3, 1)))
            filt._landmark_tested(track, r, d2, len(r2), accepted, S)
            if not accepted:
                self.skipped["chi2_gate"] += 1
                continue
            self.nis += d2
            self.nis_dof += len(r2)
            self.cam_sq += float(np.sum((r * model.pixel_noise) ** 2))
            self.cam_n += len(r)
            batch.accepted.append((track, lam, r2, J2))
        return batch

    def after_update(self, batch) -> None:
        pass

    def record(self) -> dict:
        return {}

    def result(self, records: list[dict]) -> dict:
        extra = {}
        if self.innovations:
            extra["camera_innovations"] = {"whitened": np.concatenate(self.innovations),
                                           "accepted": np.array(self.innovation_accepted, dtype=bool),
                                           "pixel_residual_px": np.concatenate(self.pixel_residuals),
                                           "pixel_residual_len": np.array([len(x) for x in self.pixel_residuals])}
        return {"chi2": (self.nis, self.nis_dof), "residual_rms": None,
                "innovation_rms": float(np.sqrt(self.cam_sq / self.cam_n)) if self.cam_n else None, "extra": extra}


class LandmarkBatch:
    """The landmarks accepted at one step; called with a state it returns their projected rows
    ``[(r2, J2)]``: those computed at the origin state, or re-linearized (λ re-triangulated) at
    another (the iterations of the update)."""

    def __init__(self, origin: FilterState, model, image_t_ns: np.ndarray, row_rotations=None):
        self.origin, self.model, self.image_t_ns = origin, model, image_t_ns
        self.row_rotations = row_rotations
        self.accepted: list[tuple] = []  # (track, λ, r2, J2) at the origin

    def __call__(self, state: FilterState) -> list[tuple[np.ndarray, np.ndarray]]:
        if state is self.origin:
            return [(r2, J2) for _, _, r2, J2 in self.accepted]
        rows = []
        for track, _, _, _ in self.accepted:
            try:
                r2, J2, *_ = terms.landmark_rows(state, self.model, track, self.image_t_ns,
                                                 row_rotations=self.row_rotations)
            except LandmarkRejected:
                continue
            rows.append((r2, J2))
        return rows
