"""A simulated altimeter (the model of factors.altimeter_term): the IMU's height on the simulated
trajectory relative to where it was at the first sample (a barometer zeroed at the start, where
the recording is at rest), plus the bias ``b_h`` and white noise, at ``rate_hz`` on the IMU clock."""
from __future__ import annotations

import numpy as np

from ...types import StampedSeries

RATE_HZ = 20.0
NOISE_M = 0.1  # σ of one height [m]: a MEMS barometer (MS5611-class) at high oversampling


def heights(traj, t0_ns: int, b_h: float, rng: np.random.Generator, rate_hz: float = RATE_HZ,
            noise: float = NOISE_M, bias_variation=None) -> StampedSeries:
    """Heights at ``t0 + n/rate`` inside the trajectory: ``z(t) − z(0) + b_h(t) + n``;
    ``bias_variation(t)`` (optional, (N, 1)) is added to ``b_h`` (a drifting bias)."""
    step = int(round(1e9 / rate_hz))
    rel = step * np.arange(int((traj.duration - 0.01) * 1e9) // step + 1, dtype=np.int64)
    t = rel * 1e-9
    z = traj.position(t)[:, 2] - traj.position(np.zeros(1))[0, 2] + b_h
    if bias_variation is not None:
        z = z + bias_variation(t)[:, 0]
    return StampedSeries(t_ns=t0_ns + rel, z=(z + noise * rng.standard_normal(z.shape)).reshape(-1, 1))
