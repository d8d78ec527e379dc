"""The front end against truth on rendered images: where each tracked feature truly is.

A track is anchored at its first observation: the room point seen at that pixel (ray cast from that
row's pose, sim.render.Renderer.surface_points). Its true pixel in every later image is the
projection of that point with the true calibration, rolling shutter solved per point
(sim.camera.project_rolling), or none when the point left the image or a pillar hides it. The
error of an observation is its distance to the true pixel; the first observation has none by
construction and is left out of the statistics."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..types import Tracks
from .camera import exposure_time, project_rolling

INLIER_PX = 3.0  # an observation further than this from its true pixel is an outlier


@dataclass
class TrackTruth:
    """Per observation of ``tracks`` (same order): the true pixel (NaN: not visible), the error."""

    tracks: Tracks
    uv_true: np.ndarray  # (N,2)
    first: np.ndarray  # (N,) bool: the observation that anchors its track
    error_px: np.ndarray  # (N,) |uv − uv_true|; inf where the anchored point is not visible

    def exact_tracks(self, pixel_noise: float = 0.0, rng: np.random.Generator | None = None) -> Tracks:
        """The same tracks with every observation at its true pixel (plus white Gaussian noise of σ
        ``pixel_noise`` px per coordinate, the simulator's track model, when asked); observations whose
        point is not visible, or that are outliers (the track jumped to another point), end their
        track there."""
        keep = np.isfinite(self.error_px) & ((self.error_px <= INLIER_PX) | self.first)
        fid = self.tracks.feature_id
        # a track is cut at its first outlier (its later pixels belong to another point)
        bad_fids = {}
        for i in np.flatnonzero(~keep):
            bad_fids.setdefault(int(fid[i]), int(self.tracks.t_ns[i]))
        cut = np.array([int(f) in bad_fids and int(t) >= bad_fids[int(f)]
                        for f, t in zip(fid, self.tracks.t_ns)], dtype=bool)
        m = ~cut
        uv = self.uv_true[m].copy()
        if pixel_noise > 0:
            uv += pixel_noise * (rng or np.random.default_rng(0)).standard_normal(uv.shape)
        return Tracks(t_ns=self.tracks.t_ns[m].copy(), feature_id=fid[m].copy(), uv=uv)

    def quality(self) -> dict:
        """Inlier error RMS [px], outlier fraction, track lifetimes [images], features per image."""
        later = ~self.first
        err = self.error_px[later]
        inlier = np.isfinite(err) & (err <= INLIER_PX)
        _, lengths = np.unique(self.tracks.feature_id, return_counts=True)
        _, per_image = np.unique(self.tracks.t_ns, return_counts=True)
        e = err[inlier]
        return {
            "observations": int(len(self.error_px)), "tracked_observations": int(later.sum()),
            "inlier_rms_px": float(np.sqrt(np.mean(e ** 2))) if e.size else float("nan"),
            "inlier_median_px": float(np.median(e)) if e.size else float("nan"),
            "outlier_fraction": float(1.0 - inlier.mean()) if err.size else float("nan"),
            "occluded_or_lost_fraction": float(np.mean(~np.isfinite(err))) if err.size else float("nan"),
            "track_length_median": float(np.median(lengths)), "track_length_mean": float(np.mean(lengths)),
            "features_per_image_median": float(np.median(per_image)),
            "inlier_px": INLIER_PX,
        }


def track_truth(sim, tracks: Tracks) -> TrackTruth:
    """True pixels of the front end's ``tracks`` on the rendered images of simulation ``sim``."""
    r = sim.renderer
    if r is None:
        raise ValueError("track_truth needs a rendered simulation (SimConfig.render)")
    calib = r.calib
    n = len(tracks)
    uv_true = np.full((n, 2), np.nan)
    first = np.zeros(n, dtype=bool)
    anchor: dict[int, np.ndarray] = {}
    order = np.argsort(tracks.t_ns, kind="stable")
    t_sorted = tracks.t_ns[order]
    bounds = np.flatnonzero(np.diff(t_sorted)) + 1
    for rows in np.split(order, bounds):
        if rows.size == 0:
            continue
        t_ns = int(tracks.t_ns[rows[0]])
        t_rel = (t_ns - sim.t0_ns) * 1e-9
        fids = tracks.feature_id[rows]
        new = np.array([int(f) not in anchor for f in fids], dtype=bool)
        if new.any():
            p, _ = r.surface_points(t_rel, tracks.uv[rows[new]])
            for f, pt in zip(fids[new], p):
                anchor[int(f)] = pt
            first[rows[new]] = True
        pts = np.array([anchor[int(f)] for f in fids])
        finite = np.all(np.isfinite(pts), axis=1)
        uv = np.full((len(rows), 2), np.nan)
        if finite.any():
            uv_f, inside = project_rolling(sim.trajectory, calib, pts[finite], t_rel)
            t_rows = exposure_time(calib, t_rel, np.clip(uv_f[:, 1], 0, calib.camera.height))
            seen = inside.copy()
            if inside.any():
                seen[inside] = r.visible(t_rows[inside], pts[finite][inside])
            uv_f[~seen] = np.nan
            uv[finite] = uv_f
        uv_true[rows] = uv
    err = np.linalg.norm(tracks.uv - uv_true, axis=1)
    err[~np.isfinite(err)] = np.inf
    err[first] = 0.0
    return TrackTruth(tracks, uv_true, first, err)
