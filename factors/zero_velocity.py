"""The zero-velocity term: while the platform rests, the velocity of the IMU is zero.

Not in R-VIO2 (which starts its filter once the platform moves); it is OpenVINS's zero-velocity
update (``ov_msckf::UpdaterZeroVelocity``) reduced to its velocity part. In the robocentric state the
velocity ``v_k`` of image k is expressed in ``R_k``; zero in one frame is zero in all, so
``r = v_k / σ_v``, ``∂r/∂δv_k = I / σ_v`` (additive velocity error). σ_v is the velocity of a resting
but vibrating airframe: rotor vibration of amplitude a at frequency f moves the IMU at a/(2πf)
(EuRoC V1_01 at rest: ≈ 1 m/s² at ≥ 30 Hz → ≤ 5 mm/s).
"""
from __future__ import annotations

import numpy as np

ZERO_VELOCITY_SIGMA = 0.005  # m/s (module docstring)


def zero_velocity_residual(v: np.ndarray, sigma: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(r, J)``: the whitened velocity at rest and its Jacobian with respect to ``δv`` (3×3)."""
    sigma = ZERO_VELOCITY_SIGMA if sigma is None else sigma  # at call time: rvio2_gtsam/options.py may rebind it
    return np.asarray(v, dtype=float) / sigma, np.eye(3) / sigma
