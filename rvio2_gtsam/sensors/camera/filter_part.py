"""The camera inside one filter run: the landmarks whose tracks end at a step, triangulated,
trimmed, gated (χ² of the projected innovation, R-VIO2's implementation) and turned into the
update's rows (inverse depth eliminated by the left nullspace, filter/terms.landmark_rows), with
the innovations, gate verdicts and pixel residuals the noise measurement and the diagnosis read."""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from factors.effects import effects_where
from factors.camera_model import compiled_lens, undistort
from factors import triangulation_kernel
from factors.camera_batch import RETRY
from factors.camera_term import LandmarkRejected

from ... import chi2
from ...estimator.schedule import (end_to_drop, landmark_schedule, observation_range, rolling_shutter_delay,
                                   without_end)
from ...filter import terms
from ...filter.state import FilterState
from .skips import SKIP_REASONS, skip_reason

from . import GATE_PROBABILITY  # the camera plugin's one gate

INTRINSIC_EFFECTS = effects_where(projection=True)  # the registry's (factors/effects.py)


def _gate(dof: int) -> float:
    """The χ² gate of a landmark with ``dof`` residuals: the ``GATE_PROBABILITY`` quantile (read at call time:
    rvio2_gtsam/options.py may rebind it)."""
    return _gate_quantile(GATE_PROBABILITY, dof)


@lru_cache(maxsize=256)
def _gate_quantile(probability: float, dof: int) -> float:
    """The χ²(dof) quantile (rvio2_gtsam.chi2: once per probability and dof, not per landmark)."""
    return float(chi2.ppf(probability, dof))


_SCHEDULES: dict = {}  # data digest, window, delay, camera -> (schedule, rays): the last few of this process


def _digest(ds) -> str:
    import hashlib

    h = hashlib.blake2b(digest_size=16)
    for a in (ds.tracks.t_ns, ds.tracks.feature_id, ds.tracks.uv, ds.images.t_ns):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _schedule_and_rays(ds, window: int, delay: int, camera):
    """The landmark schedule (estimator/schedule.py) and, with a fixed ``camera`` (None: the model
    holds intrinsic effects), the undistorted rays that start each triangulation ({id(track): x_n}).
    Neither depends on the model's effects beyond the delay and the camera, so the fits of one
    process (a diagnosis worker's base fit and refits) compute them once per data set."""
    key = (_digest(ds), window, delay, None if camera is None else
           (camera.width, camera.height, camera.fu, camera.fv, camera.cu, camera.cv, camera.distortion_model,
            tuple(np.asarray(camera.dist, dtype=float).tolist()),
            tuple((k, tuple(np.asarray(v, dtype=float).tolist())) for k, v in sorted(camera.lens_terms.items()))))
    if key not in _SCHEDULES:
        schedule = landmark_schedule(ds.tracks, ds.images, window, delay)
        rays = None
        tracks = [t for ts in schedule.values() for t in ts]
        if tracks and camera is not None:
            x_n = undistort(camera, np.concatenate([t.uv for t in tracks]))
            rays = dict(zip(map(id, tracks), np.split(x_n, np.cumsum([len(t.uv) for t in tracks])[:-1])))
        while len(_SCHEDULES) >= 4:
            _SCHEDULES.pop(next(iter(_SCHEDULES)))
        _SCHEDULES[key] = (schedule, rays)
    return _SCHEDULES[key]


class CameraFilterPart:
    """The camera in one filter run (``filt``: filter.driver.RobocentricFilter)."""

    name = "camera"

    def __init__(self, filt):
        self.filt = filt
        ds = filt.ds
        held_intrinsics = bool(filt.model.effects_of(INTRINSIC_EFFECTS))
        self.schedule, self.rays = _schedule_and_rays(ds, filt.window, rolling_shutter_delay(filt.model),
                                                      None if held_intrinsics else filt.model.nominal.camera)
        self.keeps_window = len(ds.tracks) > 0  # its terms reach the window's older relative poses
        if self.keeps_window:  # the compiled kernels, loaded before the first step (not timed in it)
            from factors import camera_batch

            camera_batch.load_kernels()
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
        """The landmarks of this step that pass triangulation and the gate, as rows at any state:
        all tracks in one vectorized pass (filter/terms.landmark_batch), trimmed tracks again."""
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
        if self.rays is not None and all(id(t) in self.rays for t in usable):
            rays = [self.rays[id(t)] for t in usable]
        else:  # one undistortion of every pixel of the step
            x_n = undistort(terms.current_calibration(filt.state, model).camera, np.concatenate([t.uv for t in usable]))
            rays = np.split(x_n, np.cumsum([len(t.uv) for t in usable])[:-1])
        cam = terms.StepCamera(filt.state, model, filt.ds.images.t_ns, self.row_rotations)
        # the compiled triangulation applies end_to_drop's rule itself (camera_batch.triangulate, trim=): its
        # tracks need no second check; the numpy loop (no numba, or a lens term) keeps every observation, this part trims
        kernel_trims = triangulation_kernel.available() and compiled_lens(cam.calib.camera)
        pending = [(i, t, x, 0, np.full(3, np.nan)) for i, (t, x) in enumerate(zip(usable, rays))]
        final = []  # (position, track, rays, λ)
        while pending:  # trim_track_ends on the whole step: a trimmed track is triangulated again (from its λ)
            # (the compiled refinement drops end observations itself: `kept` says which it kept)
            lam, ok, reasons, r, kept = cam.triangulate([p[1] for p in pending], [p[2] for p in pending],
                                                        np.array([p[4] for p in pending]), trim=True)
            again = []
            for l, (i, track, x, dropped, _) in enumerate(pending):
                first, n = int(kept[l, 0]), int(kept[l, 1])
                if n < len(track.images):
                    dropped += len(track.images) - n
                    track, x = observation_range(track, first, first + n), x[first:first + n]
                if reasons[l] is RETRY:
                    again.append((i, track, x, dropped, lam[l]))
                elif not ok[l]:
                    self.skipped[skip_reason(LandmarkRejected(reasons[l]))] += 1
                elif not kernel_trims and (end := end_to_drop(track, r[l])) is not None:
                    # without its last observation the anchor stays and λ is a start; without its first it moves
                    start = lam[l] if end == -1 else np.full(3, np.nan)
                    again.append((i, without_end(track, end), x[1:] if end == 0 else x[:-1], dropped + 1, start))
                else:
                    self.skipped["track_end_outlier"] += dropped
                    final.append((i, track, x, lam[l]))
            pending = again
        if not final:
            return batch
        final.sort(key=lambda e: e[0])
        rows = cam.rows([f[1] for f in final], np.array([f[3] for f in final]))
        sel = np.flatnonzero(rows.ok)
        for l in np.flatnonzero(~rows.ok):
            self.skipped[skip_reason(LandmarkRejected(rows.reasons[l]))] += 1
        tested = []  # (track, rays, λ, r, r2, J2, d2, w, S, log det S)
        if sel.size:
            S_all = filt.innovation_covariances(rows.J2[sel], rows.n_rows[sel])
            L_all = np.linalg.cholesky(S_all)
            w_all = np.linalg.solve(L_all, rows.r2[sel][..., None])[..., 0]  # S^{-1/2} r₂
            # log det S (the padded rows' identity blocks add 0)
            logdets = 2.0 * np.sum(np.log(np.diagonal(L_all, axis1=1, axis2=2)), axis=1)
            for l, S, w, ld in zip(sel, S_all, w_all, logdets):
                m = rows.n_rows[l]
                r2, J2 = rows.rows(l)
                tested.append((final[l][1], final[l][2], rows.lam[l], rows.r[l], r2, J2, float(w[:m] @ w[:m]), w[:m],
                               S[:m, :m], float(ld)))
        for entry in tested:
            self.record_tested(batch, *entry)
        return batch

    def record_tested(self, batch, track, rays, lam, r, r2, J2, d2: float, w, S, logdet: float | None = None) -> None:
        """One landmark that reached the χ² gate: its verdict, innovation and pixel residuals recorded,
        and its rows added to ``batch`` when the gate accepts it (``logdet``: log det S, when known)."""
        model = self.filt.model
        accepted = d2 <= _gate(len(r2))
        self.innovations.append(w)
        self.innovation_accepted.append(accepted)
        m2 = len(r)  # 2M pixel residuals at the triangulated λ: E r² = σ² (2M − 3)/(2M) per coordinate
        self.pixel_residuals.append(r * model.pixel_noise * np.sqrt(m2 / max(m2 - 3, 1)))
        self.filt._landmark_tested(track, r, d2, len(r2), accepted, S, logdet)
        if not accepted:
            self.skipped["chi2_gate"] += 1
            return
        self.nis += d2
        self.nis_dof += len(r2)
        self.cam_sq += float(np.sum((r * model.pixel_noise) ** 2))
        self.cam_n += len(r)
        batch.accepted.append((track, lam, r2, J2))
        batch.rays.append(rays)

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
        self.lam: np.ndarray | None = None  # (L,3) λ of the latest linearization (each re-triangulation starts there)
        self.rays: list[np.ndarray] = []  # the accepted tracks' undistorted pixels (triangulation's first rays)

    def __call__(self, state: FilterState) -> list[tuple[np.ndarray, np.ndarray]]:
        if state is self.origin:
            return [(r2, J2) for _, _, r2, J2 in self.accepted]
        if not self.accepted:
            return []
        if self.lam is None:
            self.lam = np.array([lam for _, lam, _, _ in self.accepted])
        rows = terms.landmark_batch(state, self.model, [t for t, _, _, _ in self.accepted], self.image_t_ns,
                                    x_n=self.rays if len(self.rays) == len(self.accepted) else None,
                                    row_rotations=self.row_rotations, lam0=self.lam)
        self.lam = np.where(rows.ok[:, None], rows.lam, self.lam)  # the next iteration starts from these
        return [rows.rows(l) for l in np.flatnonzero(rows.ok)]
