"""The known magnitude of gravity: a prior on ``|g_R0|`` when the accelerometer's intrinsics are estimated.

The robocentric state carries gravity as a free 3-vector ``g_R`` (R-VIO eq. 1; R-VIO2 §III), started at
rest from the mean accelerometer reading (``g_R0 = −ā_m``, σ 0.1 m/s² per axis). With ``D_a`` fixed the
accelerometer's own scale sets the metric scale. With ``D_a`` estimated (``accel_intrinsics``) a common
scale ``s`` of the trajectory, of ``D_a`` and of ``g_R`` leaves every measurement unchanged, monocular
vision being scale-free: the only thing that holds the scale is what is known about ``|g|``. The rest
reading does not tell it (it is ``D_a⁻¹``-scaled too), but physics does: local gravity is 9.78–9.83 m/s²
anywhere on the Earth's surface, and the data set declares it (CONVENTIONS §1: 9.81 unless it says
otherwise). OpenVINS, which estimates ``D_a`` as well, holds ``|g|`` fixed at its ``gravity_mag``.

On the real V1_01 (30 s) the accel_intrinsics refit without this prior let ``|g_R|`` drift from 9.78 to
9.24 m/s² and its ATE rose to 6.5 cm (model 2.3 cm); with it ``|g_R|`` ended at 9.75 and the ATE was 2.3 cm.

Residual ``r = (|g| − g_known)/σ``, ``∂r/∂g = gᵀ/(|g| σ)`` (gravity's error is additive). Gravity's
magnitude is invariant under the robocentric composition (``g_{k+1} = R_relᵀ g_k``), so one prior row at
the first image holds it for the whole run.
"""
from __future__ import annotations

import numpy as np

from .effects import effects_where

GRAVITY_MAGNITUDE_SIGMA = 0.03  # m/s²: local gravity (9.78 equator – 9.83 poles) about the contract's 9.81
SCALE_EFFECTS: tuple[str, ...] = effects_where(frees_scale=True)  # effects that free the metric scale (the registry's)


def holds_scale(effects) -> bool:
    """Whether a model estimating ``effects`` needs the gravity-magnitude prior (module docstring)."""
    return any(n in SCALE_EFFECTS for n in effects)


def gravity_magnitude_residual(g, g_known: float, sigma: float | None = None,
                               jacobians: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """``(r, J)``: ``r = (|g| − g_known)/σ`` (1,) and ``∂r/∂g`` (1, 3)."""
    sigma = GRAVITY_MAGNITUDE_SIGMA if sigma is None else sigma  # at call time: rvio2_gtsam/options.py may rebind it
    g = np.asarray(g, dtype=float)
    n = float(np.linalg.norm(g))
    r = np.array([(n - float(g_known)) / sigma])
    return r, ((g / (n * sigma))[None, :] if jacobians else None)


def combined_start(g0, sigma_g: float, g_known: float, sigma: float | None = None) -> np.ndarray:
    """The mean of the isotropic prior ``N(g0, σ_g² I)`` combined with the magnitude prior: ``g0``'s direction,
    the magnitude ``(|g0|/σ_g² + g_known/σ²) / (1/σ_g² + 1/σ²)`` (the residual is linear along ``g0``, so
    one Gauss-Newton step is exact)."""
    sigma = GRAVITY_MAGNITUDE_SIGMA if sigma is None else sigma  # at call time: rvio2_gtsam/options.py may rebind it
    g0 = np.asarray(g0, dtype=float)
    n = float(np.linalg.norm(g0))
    m = (n / sigma_g**2 + float(g_known) / sigma**2) / (1.0 / sigma_g**2 + 1.0 / sigma**2)
    return g0 * (m / n)
