"""Smooth 6-DoF trajectories that drive the simulated sensors.

Every motion, built-in or read from a TUM file, becomes a :class:`Trajectory`: a C² cubic
spline on ``p_G_I`` (continuous acceleration) and ``scipy``'s ``RotationSpline`` on ``R_GI``
(continuous angular rate and angular acceleration), with knots at ``KNOT_RATE_HZ``. Each
motion starts with ``REST_S`` seconds at rest and ramps in through a C² time warp, so that
velocity, acceleration and angular rate all start from zero smoothly.
"""
from __future__ import annotations

from ..errors import UsageError

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, RotationSpline

REST_S = 1.5  # initial rest period [s]
RAMP_S = 1.0  # C² ramp from rest to full speed [s]
KNOT_RATE_HZ = 20.0  # knots of the final spline
TUM_KNOT_RATE_HZ = 10.0  # knots taken from a TUM file (smooths estimator jitter)
MOTIONS = ("handheld", "planar", "one_axis", "constant_acceleration")


@dataclass
class Trajectory:
    """The pose of I in G as a function of time ``t`` [s] from the start of the simulation."""

    position_spline: CubicSpline
    rotation_spline: RotationSpline
    duration: float
    name: str

    def position(self, t) -> np.ndarray:
        """``p_G_I(t)``, (N,3)."""
        return self.position_spline(np.atleast_1d(t))

    def velocity(self, t) -> np.ndarray:
        """``v_G(t) = dp_G_I/dt``, (N,3)."""
        return self.position_spline(np.atleast_1d(t), 1)

    def acceleration(self, t) -> np.ndarray:
        """``a_G(t) = d²p_G_I/dt²``, (N,3)."""
        return self.position_spline(np.atleast_1d(t), 2)

    def rotation(self, t) -> Rotation:
        """``R_GI(t)`` as a scipy Rotation of N elements."""
        return self.rotation_spline(np.atleast_1d(t))

    def angular_rate(self, t) -> np.ndarray:
        """Body-frame angular rate ``ω_I(t)`` [rad/s], (N,3) (RotationSpline's first derivative)."""
        return self.rotation_spline(np.atleast_1d(t), 1)

    def specific_force(self, t, gravity) -> np.ndarray:
        """``a_I(t) = R_GI^T (a_G − g_G)``: what an ideal accelerometer measures, (N,3)."""
        return self.rotation(t).inv().apply(self.acceleration(t) - np.asarray(gravity))


def _time_warp(t: np.ndarray) -> np.ndarray:
    """Motion time ``s(t)``: 0 during the rest, then ``ds/dt`` rises from 0 to 1 by smootherstep.

    ``s' = 6x⁵ − 15x⁴ + 10x³`` on the ramp (x = (t − REST_S)/RAMP_S) is C², so ``s`` is C³.
    """
    x = np.clip((np.asarray(t, dtype=float) - REST_S) / RAMP_S, 0.0, 1.0)
    s_ramp = RAMP_S * (x**6 - 3 * x**5 + 2.5 * x**4)  # ∫ smootherstep
    return np.where(t < REST_S + RAMP_S, s_ramp, 0.5 * RAMP_S + (t - REST_S - RAMP_S))


# Base attitude: the camera (EuRoC R_IC: camera z ≈ IMU z) looks along +x of G, image rows down.
_R_GC0 = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def base_attitude(R_IC: np.ndarray) -> Rotation:
    """``R_GI`` that makes the camera look horizontally along +x of G."""
    return Rotation.from_matrix(_R_GC0 @ np.asarray(R_IC).T)


def _sinusoids(s, amplitudes, freqs_hz, phases):
    """Σ A sin(2π f s + φ) per column."""
    s = np.asarray(s)[:, None]
    return np.sum(
        [a * np.sin(2 * np.pi * f * s + p) for a, f, p in zip(amplitudes, freqs_hz, phases)], axis=0
    )


def _handheld(s, R0: Rotation):
    p = _sinusoids(s, [np.array([0.6, 0.6, 0.3]), np.array([0.25, 0.2, 0.15])],
                   [np.array([0.19, 0.23, 0.31]), np.array([0.53, 0.61, 0.47])],
                   [np.zeros(3), np.array([0.3, 1.1, 2.0])])
    euler = _sinusoids(s, [np.radians([35.0, 15.0, 15.0]), np.radians([8.0, 8.0, 8.0])],
                       [np.array([0.13, 0.27, 0.21]), np.array([0.71, 0.83, 0.67])],
                       [np.zeros(3), np.array([0.5, 1.3, 2.1])])
    return p, Rotation.from_euler("ZYX", euler) * R0


def _planar(s, R0: Rotation):
    w = 2 * np.pi / 20.0  # one loop per 20 s
    p = np.c_[2.0 * np.sin(w * s), 1.2 * np.sin(2 * w * s), np.zeros_like(s)]
    yaw = np.radians(40.0) * np.sin(w * s) + np.radians(10.0) * np.sin(2 * np.pi * 0.4 * s)
    return p, Rotation.from_euler("Z", yaw[:, None]) * R0


def _one_axis(s, R0: Rotation):
    p, _ = _handheld(s, R0)
    yaw = np.radians(40.0) * np.sin(2 * np.pi * 0.13 * s) + np.radians(10.0) * np.sin(2 * np.pi * 0.5 * s)
    return p, Rotation.from_euler("Z", yaw[:, None]) * R0


def _constant_acceleration(s, R0: Rotation, accel=0.05):
    p = np.zeros((len(s), 3))
    p[:, 0] = 0.5 * accel * s**2
    return p, Rotation.from_quat(np.tile(R0.as_quat(), (len(s), 1)))


_BUILTIN: dict[str, Callable] = {
    "handheld": _handheld,
    "planar": _planar,
    "one_axis": _one_axis,
    "constant_acceleration": _constant_acceleration,
}


def _fit(t_knots, p_knots, R_knots: Rotation, duration, name) -> Trajectory:
    return Trajectory(CubicSpline(t_knots, p_knots, axis=0), RotationSpline(t_knots, R_knots), duration, name)


def _knot_times(duration, rate):
    n = int(np.ceil(duration * rate)) + 1
    return np.arange(n + 1) / rate  # one knot past the end so that t = duration is inside


def builtin_trajectory(name: str, duration: float, R_IC: np.ndarray) -> Trajectory:
    """One of ``MOTIONS`` for ``duration`` seconds (rest included)."""
    if name not in _BUILTIN:
        raise UsageError(f"unknown motion {name!r} (known: {', '.join(MOTIONS)}, or a TUM file)")
    t = _knot_times(duration, KNOT_RATE_HZ)
    p, R = _BUILTIN[name](_time_warp(t), base_attitude(R_IC))
    return _fit(t, p, R, duration, name)


def tum_trajectory(t_s: np.ndarray, p: np.ndarray, q_wxyz: np.ndarray, duration: float | None,
                   name: str) -> Trajectory:
    """A recorded trajectory (TUM poses of I in G) resampled to ``TUM_KNOT_RATE_HZ`` knots,
    preceded by the rest period; ``duration`` is clipped to what the recording covers."""
    t_s = np.asarray(t_s, dtype=float) - t_s[0]
    keep = np.concatenate([[True], np.diff(t_s) > 0])
    t_s, p, q_wxyz = t_s[keep], p[keep], q_wxyz[keep]
    step = max(1, int(round((1.0 / TUM_KNOT_RATE_HZ) / np.median(np.diff(t_s)))))
    idx = np.unique(np.r_[np.arange(0, len(t_s), step), len(t_s) - 1])
    rot = Rotation.from_quat(q_wxyz[idx][:, [1, 2, 3, 0]])
    first = _fit(t_s[idx], p[idx], rot, t_s[-1], name)
    available = REST_S + 0.5 * RAMP_S + t_s[-1]
    duration = available if duration is None else min(duration, available)
    t = _knot_times(duration, KNOT_RATE_HZ)
    s = np.clip(_time_warp(t), 0.0, t_s[-1])
    return _fit(t, first.position(s), first.rotation(s), duration, name)


def load_trajectory(spec: str, duration: float | None, R_IC: np.ndarray) -> Trajectory:
    """A built-in motion name or a TUM file path."""
    if spec in _BUILTIN:
        return builtin_trajectory(spec, 60.0 if duration is None else duration, R_IC)
    from ..io.tum import read_tum  # local import: the simulator needs I/O only for files

    if not Path(spec).exists() and not Path(spec).suffix:
        raise UsageError(f"unknown motion {spec!r} (known: {', '.join(MOTIONS)}, or a TUM file)")
    gt = read_tum(Path(spec))
    return tum_trajectory((gt.t_ns - gt.t_ns[0]) * 1e-9, gt.p, gt.q_wxyz, duration, Path(spec).stem)
