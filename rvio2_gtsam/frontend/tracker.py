"""An OpenCV feature tracker in the style of R-VIO2's ``Tracker`` (rpng/R-VIO2, config/rvio2_euroc.yaml).

Per image: histogram equalization (CLAHE 3.0 on 5×5 tiles as R-VIO2, or global ``equalizeHist``);
pyramidal Lucas–Kanade (``cv2.calcOpticalFlowPyrLK``) of the previous image's features, kept only when
the backward flow returns within ``fb_max_px`` and the point stays inside the image; outliers rejected
with RANSAC on the fundamental matrix (``cv2.findFundamentalMat``; on undistorted normalized points
when a camera is given, threshold in pixels divided by the focal length); then new Shi–Tomasi corners
(``cv2.goodFeaturesToTrack`` + ``cv2.cornerSubPix``) refill each grid block (150×120 px) up to its share
of ``max_features``, masked around the existing features. A track that reaches ``max_track_length``
observations ends; its corner is detected again in the next image under a new id (ids are never reused).
Output: raw (distorted) pixel coordinates, CONVENTIONS §4.

With ``gyro`` (the IMU samples) and a camera, the flow of every feature is predicted by the gyro
rotation between the two images (infinite depth) and given to KLT as its initial guess.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import cv2
import numpy as np

from ..errors import DataError
from ..types import CameraSensor, Tracks


def _param(default, unit: str, why: str):
    return field(default=default, metadata={"unit": unit, "why": why})


@dataclass(frozen=True)
class TrackerParams:
    """The front end's settings (frontend/tracker.py). Defaults are R-VIO2's EuRoC configuration where it has
    one; the options' ``frontend`` group (rvio2_gtsam/options.py)."""

    max_features: int = _param(200, "features", "features kept per image (R-VIO2 Tracker.nFeatures)")
    quality_level: float = _param(0.01, "", "corner quality relative to the best (Tracker.nQualLvl)")
    min_distance: float = _param(15.0, "px", "least distance between corners (Tracker.nMinDist)")
    block_size: tuple[int, int] = _param((150, 120), "px", "the detection grid's cells (Tracker.nBlockSizeX/Y)")
    candidate_factor: float = _param(1.5, "", "candidates detected per feature kept, before the grid (R-VIO2)")
    subpix: bool = _param(True, "", "cv2.cornerSubPix on new corners (R-VIO2's DetectWithSubPix)")
    equalize: str | None = _param("clahe", "", "clahe (R-VIO2: clip 3, 5×5 tiles), hist or null")
    clahe_clip: float = _param(3.0, "", "CLAHE clip limit")
    clahe_tiles: tuple[int, int] = _param((5, 5), "tiles", "CLAHE tile grid")
    win_size: tuple[int, int] = _param((21, 21), "px", "KLT window")
    pyramid_levels: int = _param(3, "levels", "KLT pyramid, cv2 maxLevel (0-based, as R-VIO2 passes it)")
    klt_iterations: int = _param(30, "iterations", "KLT iterations per level")
    klt_epsilon: float = _param(0.01, "px", "KLT convergence")
    fb_max_px: float = _param(1.0, "px", "forward–backward error bound; null: no backward check")
    ransac_threshold_px: float | None = _param(1.0, "px", "RANSAC's epipolar distance; null: no RANSAC")
    ransac_confidence: float = _param(0.99, "", "RANSAC confidence")
    max_track_length: int = _param(15, "observations", "a track is cut after this many (Tracker.nMaxTrackingLength)")
    min_track_length: int = _param(2, "observations", "tracks with fewer observations are not output")
    border_px: float = _param(1.0, "px", "a tracked point closer than this to the image edge is dropped")


def _options_in_force() -> TrackerParams:
    """The front end's options in force (rvio2_gtsam/options.py, loaded only by a run given --config)."""
    from ..options_used import options_in_force

    options = options_in_force()
    return TrackerParams() if options is None else options.frontend


def load_image(image) -> np.ndarray:
    """A grayscale uint8 image from a path (DataError naming it when missing/unreadable) or an array."""
    if isinstance(image, (str, Path)):
        path = Path(image)
        if not path.is_file():
            raise DataError(path, "image file not found")
        img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise DataError(path, "not a readable image file")
        return img
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
    if img.dtype != np.uint8:
        img = cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8) if img.dtype.kind == "f" \
            else np.clip(img, 0, 255).astype(np.uint8)
    return np.ascontiguousarray(img)


class _Camera:
    """OpenCV views of a CameraSensor: K, D, undistortion to normalized points and projection."""

    def __init__(self, camera: CameraSensor):
        fu, fv, cu, cv = (float(v) for v in camera.intrinsics)
        self.K = np.array([[fu, 0.0, cu], [0.0, fv, cv], [0.0, 0.0, 1.0]])
        self.D = np.asarray(camera.distortion_coefficients, dtype=float).reshape(-1)
        self.fisheye = camera.distortion_model.lower().replace("_", "-") in ("equidistant", "fisheye")
        self.f = 0.5 * (fu + fv)
        self.R_IC = np.asarray(camera.T_BS, dtype=float)[:3, :3]
        self.t_d_ns = int(round(float(camera.timeshift_cam_imu) * 1e9))

    def undistort(self, uv: np.ndarray) -> np.ndarray:
        pts = np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2)
        if self.fisheye:
            out = cv2.fisheye.undistortPoints(pts, self.K, self.D)
        else:
            crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
            out = cv2.undistortPoints(pts, self.K, self.D, None, None, None, crit)
        return out.reshape(-1, 2)

    def project(self, p_C: np.ndarray) -> np.ndarray:
        pts = np.asarray(p_C, dtype=np.float64).reshape(-1, 1, 3)
        z = np.zeros(3)
        if self.fisheye:
            out, _ = cv2.fisheye.projectPoints(pts, z, z, self.K, self.D)
        else:
            out, _ = cv2.projectPoints(pts, z, z, self.K, self.D)
        return out.reshape(-1, 2)


def _gyro_arrays(gyro):
    if gyro is None:
        return None
    if hasattr(gyro, "t_ns") and hasattr(gyro, "gyro"):
        return np.asarray(gyro.t_ns, dtype=np.int64), np.asarray(gyro.gyro, dtype=float).reshape(-1, 3)
    t, w = gyro
    return np.asarray(t, dtype=np.int64), np.asarray(w, dtype=float).reshape(-1, 3)


def _integrate_gyro(t_ns: np.ndarray, w: np.ndarray, a_ns: int, b_ns: int) -> np.ndarray | None:
    """R_{I(a)}^{I(b)}... i.e. the orientation of the IMU at ``b`` in the IMU frame at ``a`` (midpoint rule)."""
    if len(t_ns) < 2 or a_ns < t_ns[0] or b_ns > t_ns[-1] or b_ns <= a_ns:
        return None
    inner = t_ns[(t_ns > a_ns) & (t_ns < b_ns)]
    grid = np.concatenate([[a_ns], inner, [b_ns]]).astype(np.int64)
    tf = (t_ns - a_ns).astype(float)
    gf = (grid - a_ns).astype(float)
    wg = np.stack([np.interp(gf, tf, w[:, j]) for j in range(3)], axis=1)
    R = np.eye(3)
    for k in range(len(grid) - 1):
        dt = (gf[k + 1] - gf[k]) * 1e-9
        Rk, _ = cv2.Rodrigues(0.5 * (wg[k] + wg[k + 1]) * dt)
        R = R @ Rk
    return R


class _Grid:
    """R-VIO2's image grid: blocks of ``block_size`` centred in the image, ``max_features // blocks`` each."""

    def __init__(self, width: int, height: int, block: tuple[int, int], max_features: int):
        bx, by = block
        self.cols, self.rows = max(1, width // bx), max(1, height // by)
        self.bx, self.by = bx, by
        self.ox = 0.5 * (width - self.cols * bx)
        self.oy = 0.5 * (height - self.rows * by)
        self.per_block = max(1, max_features // (self.cols * self.rows))

    def block_of(self, pts: np.ndarray) -> np.ndarray:
        """Block index of each point, −1 outside the grid."""
        pts = np.asarray(pts, dtype=float).reshape(-1, 2)
        c = np.floor((pts[:, 0] - self.ox) / self.bx).astype(int)
        r = np.floor((pts[:, 1] - self.oy) / self.by).astype(int)
        ok = (c >= 0) & (c < self.cols) & (r >= 0) & (r < self.rows)
        return np.where(ok, r * self.cols + c, -1)


class FeatureTracker:
    """The tracker's state between images; :func:`track_images` drives it."""

    def __init__(self, camera: CameraSensor | None = None, gyro=None, params: TrackerParams | None = None):
        self.p = params or _options_in_force()
        self.cam = _Camera(camera) if camera is not None else None
        self.gyro = _gyro_arrays(gyro)
        if self.gyro is not None and self.cam is None:
            raise ValueError("gyro prediction needs the camera (its intrinsics and T_BS)")
        self.clahe = (cv2.createCLAHE(self.p.clahe_clip, tuple(self.p.clahe_tiles))
                      if self.p.equalize == "clahe" else None)
        if self.p.equalize not in ("clahe", "hist", None):
            raise ValueError(f"equalize must be 'clahe', 'hist' or None, not {self.p.equalize!r}")
        self.prev_img = None
        self.prev_t = None
        self.pts = np.zeros((0, 2), np.float32)
        self.ids = np.zeros(0, np.int64)
        self.length = np.zeros(0, np.int64)
        self.next_id = 0
        self.grid = None
        self.lk_criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, self.p.klt_iterations,
                            self.p.klt_epsilon)

    # ------------------------------------------------------------------ steps
    def preprocess(self, img: np.ndarray) -> np.ndarray:
        if self.p.equalize == "clahe":
            return self.clahe.apply(img)
        if self.p.equalize == "hist":
            return cv2.equalizeHist(img)
        return img

    def _klt(self, a, b, pts, guess=None):
        flags = 0
        nxt = None
        if guess is not None:
            nxt, flags = guess.astype(np.float32).reshape(-1, 1, 2).copy(), cv2.OPTFLOW_USE_INITIAL_FLOW
        out, st, _ = cv2.calcOpticalFlowPyrLK(a, b, pts.reshape(-1, 1, 2), nxt, winSize=tuple(self.p.win_size),
                                              maxLevel=self.p.pyramid_levels, criteria=self.lk_criteria,
                                              flags=flags)
        return out.reshape(-1, 2), st.reshape(-1).astype(bool)

    def _predict(self, t0: int, t1: int) -> np.ndarray | None:
        if self.gyro is None or len(self.pts) == 0:
            return None
        R_I0_I1 = _integrate_gyro(*self.gyro, t0 + self.cam.t_d_ns, t1 + self.cam.t_d_ns)
        if R_I0_I1 is None:
            return None
        R_C0_C1 = self.cam.R_IC.T @ R_I0_I1 @ self.cam.R_IC
        xn = self.cam.undistort(self.pts)
        b0 = np.column_stack([xn, np.ones(len(xn))])
        b1 = b0 @ R_C0_C1  # rows: (R_C0_C1^T b0)^T
        guess = self.pts.astype(float).copy()
        ok = b1[:, 2] > 1e-3
        if ok.any():
            guess[ok] = self.cam.project(b1[ok])
        return guess

    def _inside(self, uv: np.ndarray, shape) -> np.ndarray:
        h, w = shape[:2]
        m = self.p.border_px
        return (uv[:, 0] >= m) & (uv[:, 1] >= m) & (uv[:, 0] <= w - 1 - m) & (uv[:, 1] <= h - 1 - m)

    def _ransac(self, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
        n = len(p0)
        keep = np.ones(n, bool)
        if self.p.ransac_threshold_px is None or n < 8:
            return keep
        if self.cam is not None:
            a, b = self.cam.undistort(p0), self.cam.undistort(p1)
            thr = self.p.ransac_threshold_px / self.cam.f
        else:
            a, b = p0.astype(np.float64), p1.astype(np.float64)
            thr = self.p.ransac_threshold_px
        F, mask = cv2.findFundamentalMat(a, b, cv2.FM_RANSAC, thr, self.p.ransac_confidence)
        if F is None or mask is None:
            return keep
        return mask.reshape(-1).astype(bool)

    def _track(self, img: np.ndarray, t_ns: int) -> None:
        if self.prev_img is None or len(self.pts) == 0:
            return
        guess = self._predict(self.prev_t, t_ns)
        p1, ok = self._klt(self.prev_img, img, self.pts, guess)
        if self.p.fb_max_px is not None:
            p0b, okb = self._klt(img, self.prev_img, p1, self.pts)
            ok &= okb & (np.linalg.norm(p0b - self.pts, axis=1) <= self.p.fb_max_px)
        ok &= np.isfinite(p1).all(axis=1) & self._inside(p1, img.shape)
        idx = np.flatnonzero(ok)
        inl = self._ransac(self.pts[idx], p1[idx])
        idx = idx[inl]
        self.pts = p1[idx].astype(np.float32)
        self.ids = self.ids[idx]
        self.length = self.length[idx] + 1

    def _detect(self, img: np.ndarray) -> None:
        p = self.p
        h, w = img.shape[:2]
        if self.grid is None:
            self.grid = _Grid(w, h, p.block_size, p.max_features)
        room = p.max_features - len(self.pts)
        if room <= 0:
            return
        mask = np.full((h, w), 255, np.uint8)
        r = int(np.ceil(p.min_distance))
        for u, v in self.pts:
            cv2.circle(mask, (int(round(u)), int(round(v))), r, 0, -1)
        ncand = int(np.ceil(p.candidate_factor * p.max_features))
        cand = cv2.goodFeaturesToTrack(img, ncand, p.quality_level, p.min_distance, mask=mask)
        if cand is None or len(cand) == 0:
            return
        cand = cand.reshape(-1, 2).astype(np.float32)
        counts = np.bincount(np.clip(self.grid.block_of(self.pts), 0, None)[self.grid.block_of(self.pts) >= 0],
                             minlength=self.grid.cols * self.grid.rows)
        blocks = self.grid.block_of(cand)
        take = []
        for i, b in enumerate(blocks):  # candidates come strongest first
            if b < 0 or counts[b] >= self.grid.per_block:
                continue
            counts[b] += 1
            take.append(i)
            if len(take) >= room:
                break
        if not take:
            return
        new = cand[take]
        if p.subpix:
            half = max(1, int(np.floor(0.5 * p.min_distance)))
            crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 0.01)
            new = cv2.cornerSubPix(img, new.reshape(-1, 1, 2).copy(), (half, half), (-1, -1), crit).reshape(-1, 2)
            new = new[self._inside(new, img.shape)]
        n = len(new)
        self.pts = np.vstack([self.pts, new.astype(np.float32)])
        self.ids = np.concatenate([self.ids, np.arange(self.next_id, self.next_id + n, dtype=np.int64)])
        self.length = np.concatenate([self.length, np.ones(n, np.int64)])
        self.next_id += n

    def step(self, t_ns: int, image) -> tuple[np.ndarray, np.ndarray]:
        """Process one image: returns the (ids, uv) observed in it."""
        img = self.preprocess(load_image(image))
        if self.prev_img is not None and img.shape != self.prev_img.shape:
            raise ValueError(f"image at {t_ns} ns is {img.shape[1]}x{img.shape[0]}, the previous "
                             f"{self.prev_img.shape[1]}x{self.prev_img.shape[0]}")
        self._track(img, int(t_ns))
        self._detect(img)  # masked around every feature of this image, capped ones included
        ids, uv = self.ids.copy(), self.pts.astype(np.float64)
        alive = self.length < self.p.max_track_length  # a capped track ends here
        self.pts, self.ids, self.length = self.pts[alive], self.ids[alive], self.length[alive]
        self.prev_img, self.prev_t = img, int(t_ns)
        return ids, uv


def track_images(images: Iterable[tuple[int, object]] | Sequence[tuple[int, object]],
                 camera: CameraSensor | None = None, gyro=None,
                 params: TrackerParams | None = None) -> Tracks:
    """Track features through ``images`` = [(t_ns, path or array), ...] (increasing time) and return
    :class:`~rvio2_gtsam.types.Tracks` in raw pixels, grouped by time, ids never reused; tracks shorter
    than ``params.min_track_length`` are left out. ``gyro``: ImuSamples (or ``(t_ns, gyro)``) for the
    KLT initial guess, needs ``camera``. A missing image file raises DataError naming it."""
    params = params or _options_in_force()
    tr = FeatureTracker(camera, gyro, params)
    ts, fids, uvs = [], [], []
    last_t = None
    for t, im in images:
        t = int(t)
        if last_t is not None and t <= last_t:
            raise ValueError(f"image times must increase: {t} after {last_t}")
        last_t = t
        ids, uv = tr.step(t, im)
        order = np.argsort(ids, kind="stable")
        ts.append(np.full(len(ids), t, np.int64))
        fids.append(ids[order])
        uvs.append(uv[order])
    if not ts:
        return Tracks(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 2)))
    t_all, id_all, uv_all = np.concatenate(ts), np.concatenate(fids), np.vstack(uvs).reshape(-1, 2)
    if params.min_track_length > 1 and len(id_all):
        uniq, cnt = np.unique(id_all, return_counts=True)
        keep = np.isin(id_all, uniq[cnt >= params.min_track_length])
        t_all, id_all, uv_all = t_all[keep], id_all[keep], uv_all[keep]
    return Tracks(t_ns=t_all, feature_id=id_all, uv=uv_all)


def image_paths(dataset, mav0) -> list:
    """The image files of ``dataset`` (cam0/data.csv names under ``mav0/cam0/data/``); DataError naming the
    first missing one, or cam0/data.csv when it lists none."""
    from pathlib import Path

    from ..errors import DataError

    folder = Path(mav0) / "cam0" / "data"
    paths = [folder / name for name in dataset.images.filenames]
    if not paths:
        raise DataError(Path(mav0) / "cam0" / "data.csv", "lists no images")
    for p in paths:  # fail before any work, naming the first missing file
        if not p.is_file():
            raise DataError(p, "image file not found (listed in cam0/data.csv)")
    return paths
