"""The sixth-order radial distortion term ``k3`` of a radial-tangential lens (OpenCV's fifth distortion
coefficient; Kalibr's ``radtan`` model stops at ``k2``).

OpenCV's radial factor is ``1 + k1 r² + k2 r⁴ + k3 r⁶`` on the undistorted normalized point ``x_n``
(r² = x² + y²), so the term adds to the distorted point (CONVENTIONS §3)::

    δ = k3 r⁶ x_n,   ∂δ/∂x_n = k3 (r⁶ I + 6 r⁴ x_n x_nᵀ),   ∂δ/∂k3 = r⁶ x_n

With it the radial map is ``r (1 + k1 r² + k2 r⁴ + k3 r⁶)``, whose derivative
``1 + 3 k1 u + 5 k2 u² + 7 k3 u³`` (u = r²) first vanishes at the camera's fold radius.
"""
from __future__ import annotations

import numpy as np

from factors.calibration import RADTAN
from factors.effects import LensTerm, lens_term_effect


class RadialK3(LensTerm):
    """``δ = k3 r⁶ x_n`` (module docstring)."""

    opencv_coefficients = (4,)  # OpenCV's k3

    def correction(self, value, x_n, jacobians):
        k3 = float(value[0])
        r2 = x_n[:, 0] ** 2 + x_n[:, 1] ** 2
        r4 = r2 * r2
        r6 = r4 * r2
        delta = (k3 * r6)[:, None] * x_n
        if not jacobians:
            return delta, None, None
        J_x = (6.0 * k3 * r4)[:, None, None] * (x_n[:, :, None] * x_n[:, None, :])
        J_x[:, 0, 0] += k3 * r6
        J_x[:, 1, 1] += k3 * r6
        return delta, J_x, (r6[:, None] * x_n)[:, :, None]

    def valid_radius(self, camera, value):
        from factors.camera_model import smallest_positive_root

        k1, k2, k3 = float(camera.dist[0]), float(camera.dist[1]), float(value[0])
        u = smallest_positive_root([7.0 * k3, 5.0 * k2, 3.0 * k1, 1.0], np.inf)
        return float(np.sqrt(u))


EFFECT = lens_term_effect(
    "radial_k3", ("k3",),
    "sixth-order radial distortion k3 of the radial-tangential model: x_d += k3 r⁶ x_n (absolute, nominal 0)",
    RadialK3(), prior_sigma=0.05, lens_model=RADTAN, study_value=(0.002,),
    signature=(
        "The lens bends rays more (or less) toward the image corners than the model's k1, k2 allow: a sixth-order "
        "radial term k3 r⁶ (OpenCV's fifth distortion coefficient; Kalibr's radial-tangential model has none). "
        "Signature: radial camera residuals that are nearly zero over the inner half of the image and grow "
        "steeply toward the corners (residual_vs_radius.png, residual_field.png); refitting k1, k2 alone bends "
        "the inner image to reduce them and leaves a residual at the largest radii."),
)
