"""Images of the textured room (sim.room), ray cast per pixel with each row's own pose.

A sample at raw (distorted) pixel ``(u, v)`` of the image stamped ``t_k`` sees along the ray of
``undistort(u, v)`` (the estimators' camera model, factors.camera_model) from the camera pose at IMU
time ``t_k + t_d + (v/H) t_r`` (CONVENTIONS §2): rolling shutter, time offset and every intrinsic
effect of §5 are therefore in the pixels exactly as the estimators model them. Pixel centres are at
integer coordinates (OpenCV's convention, which the front end reports). Optional, each a parameter
of :class:`RenderParams`: supersampling (anti-aliasing), motion blur (poses sampled over an
exposure centred on the row time, so blur adds no time shift), a Gaussian optics blur, a per-image
exposure gain and sensor noise; 8-bit output."""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from factors.calibration import Calibration
from factors.camera_model import undistort

from .camera import exposure_time
from .room import TexturedRoom
from .trajectory import Trajectory

GREY_RANGE = (25.0, 230.0)  # texture [0, 1] → grey levels (headroom for gain and noise)


@dataclass
class RenderParams:
    """How images are rendered (defaults: a clean global-exposure EuRoC-like camera)."""

    supersample: int = 2  # rays per pixel per axis (anti-aliasing)
    exposure_s: float = 0.0  # motion blur: exposure time [s] (0: instantaneous)
    blur_samples: int = 5  # poses over the exposure when exposure_s > 0
    optics_blur_px: float = 0.6  # σ of the Gaussian point spread [px] (0: none)
    gain_sigma: float = 0.0  # σ of the per-image exposure gain (relative)
    noise_grey: float = 1.0  # σ of the per-pixel sensor noise [grey levels]


class Renderer:
    """Renders the images of a camera moving along ``traj`` in ``room`` with calibration ``calib``."""

    def __init__(self, traj: Trajectory, calib: Calibration, room: TexturedRoom,
                 params: RenderParams | None = None):
        self.traj, self.calib, self.room = traj, calib, room
        self.params = params or RenderParams()
        cam = calib.camera
        s = max(int(self.params.supersample), 1)
        offsets = (np.arange(s) + 0.5) / s - 0.5
        self.sample_u = (np.arange(cam.width)[:, None] + offsets[None, :]).reshape(-1)  # (W·s,)
        self.sample_v = (np.arange(cam.height)[:, None] + offsets[None, :]).reshape(-1)  # (H·s,)
        uu, vv = np.meshgrid(self.sample_u, self.sample_v)
        x_n = undistort(cam, np.stack([uu.ravel(), vv.ravel()], axis=1))
        rays = np.concatenate([x_n, np.ones((x_n.shape[0], 1))], axis=1)
        self.valid = np.all(np.isfinite(rays), axis=1).reshape(uu.shape)  # past the lens fold: black
        rays[~self.valid.ravel()] = (0.0, 0.0, 1.0)
        self.rays_C = rays.reshape(uu.shape + (3,)).astype(np.float32)  # (H·s, W·s, 3), not normalized (z = 1)

    def row_times(self, t_cam: float) -> np.ndarray:
        """IMU time [s] of each sample row of the image stamped ``t_cam`` (CONVENTIONS §2)."""
        return exposure_time(self.calib, t_cam, self.sample_v)

    def radiance(self, t_rows: np.ndarray) -> np.ndarray:
        """Texture value [0, 1] of every sample, each sample row seen from its pose at ``t_rows``."""
        c = self.calib
        R_GI = self.traj.rotation(t_rows).as_matrix()  # (R,3,3)
        p_G_I = self.traj.position(t_rows)  # (R,3)
        R_GC = R_GI @ c.R_IC
        p_G_C = p_G_I + R_GI @ c.p_I_C
        # float32 for the image (sub-micrometre at room scale); surface_points stays in float64
        d_G = np.einsum("rab,rcb->rca", R_GC.astype(np.float32), self.rays_C)  # (R, W·s, 3)
        origin = p_G_C.astype(np.float32)
        depth, face = self.room.intersect_rows(origin, d_G)
        d = d_G.reshape(-1, 3)
        value = self.room.texture(np.repeat(origin, d_G.shape[1], axis=0) + depth[:, None] * d, face)
        return value.reshape(d_G.shape[:2])

    def render(self, t_cam: float, rng: np.random.Generator | None = None) -> np.ndarray:
        """The 8-bit grey image (H, W) stamped ``t_cam`` [s from the simulation start]."""
        p, cam = self.params, self.calib.camera
        t_rows = self.row_times(t_cam)
        if p.exposure_s > 0 and p.blur_samples > 1:
            shifts = (np.arange(p.blur_samples) + 0.5) / p.blur_samples - 0.5
            value = np.mean([self.radiance(t_rows + p.exposure_s * s) for s in shifts], axis=0)
        else:
            value = self.radiance(t_rows)
        value = np.where(self.valid, value, 0.0)
        s = max(int(p.supersample), 1)
        value = value.reshape(cam.height, s, cam.width, s).mean(axis=(1, 3))
        grey = GREY_RANGE[0] + (GREY_RANGE[1] - GREY_RANGE[0]) * value
        if p.optics_blur_px > 0:
            grey = cv2.GaussianBlur(grey, (0, 0), p.optics_blur_px)
        if rng is not None:
            if p.gain_sigma > 0:
                grey = grey * (1.0 + p.gain_sigma * rng.standard_normal())
            if p.noise_grey > 0:
                grey = grey + p.noise_grey * rng.standard_normal(grey.shape)
        return np.clip(np.rint(grey), 0, 255).astype(np.uint8)

    def surface_points(self, t_cam: float, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The room points ``p_G`` (N,3) seen at raw pixels ``uv`` (N,2) of the image stamped ``t_cam``
        (each from its own row's pose), and the face each lies on (N,); NaN where no preimage."""
        c = self.calib
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        t = exposure_time(c, t_cam, uv[:, 1])
        R_GI = self.traj.rotation(t).as_matrix()
        R_GC = R_GI @ c.R_IC
        p_G_C = self.traj.position(t) + R_GI @ c.p_I_C
        x_n = undistort(c.camera, uv)
        ray = np.einsum("nab,nb->na", R_GC, np.concatenate([x_n, np.ones((len(uv), 1))], axis=1))
        ok = np.all(np.isfinite(ray), axis=1)
        depth, face = self.room.intersect(p_G_C[ok], ray[ok])
        p = np.full((len(uv), 3), np.nan)
        f = np.full(len(uv), -1)
        p[ok] = p_G_C[ok] + depth[:, None] * ray[ok]
        f[ok] = face
        return p, f

    def visible(self, t_cam_rows: np.ndarray, p_G: np.ndarray, tol_m: float = 0.01) -> np.ndarray:
        """Mask (N,): point ``p_G[i]`` is the first surface on its ray from the camera at IMU time
        ``t_cam_rows[i]`` (not hidden by a pillar)."""
        c = self.calib
        R_GI = self.traj.rotation(t_cam_rows).as_matrix()
        p_G_C = self.traj.position(t_cam_rows) + R_GI @ c.p_I_C
        d = p_G - p_G_C
        dist = np.linalg.norm(d, axis=1)
        depth, _ = self.room.intersect(p_G_C, d / dist[:, None])
        return depth >= dist - tol_m
