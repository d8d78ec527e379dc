"""Thin-prism distortion ``s1, s2, s3, s4`` of a radial-tangential lens (OpenCV's 12-coefficient rational
model, distCoeffs[8:12]; Kalibr's ``radtan`` model has none): an effect plugin written outside the package,
loaded with ``RVIO2_EFFECT_PLUGINS=thin_prism`` and this folder on ``PYTHONPATH`` (benchmarks/effect_plugin.py).
It models a lens element tilted against the sensor (or a slightly prismatic element).

OpenCV adds it to the distorted normalized point, as a function of the undistorted normalized point
``x_n = (x, y)`` (r² = x² + y²)::

    δx = s1 r² + s2 r⁴,   δy = s3 r² + s4 r⁴

    ∂δx/∂x_n = 2 (s1 + 2 s2 r²) (x, y),   ∂δy/∂x_n = 2 (s3 + 2 s4 r²) (x, y)
    ∂δ/∂(s1, s2, s3, s4) = [[r², r⁴, 0, 0], [0, 0, r², r⁴]]

Defined for the radial-tangential model only: OpenCV's fisheye model has no thin-prism term. The term is not
radial, so it does not move the radial fold (``valid_radius`` None); at |s| ~ 1e-3 the map stays one-to-one far
beyond the image.
"""
from __future__ import annotations

import numpy as np

from factors.calibration import RADTAN
from factors.effects import LensTerm, lens_term_effect


class ThinPrism(LensTerm):
    """``δ = (s1 r² + s2 r⁴, s3 r² + s4 r⁴)`` (module docstring)."""

    opencv_coefficients = (8, 9, 10, 11)  # OpenCV's s1..s4

    def correction(self, value, x_n, jacobians):
        s1, s2, s3, s4 = (float(v) for v in np.asarray(value, dtype=float).reshape(4))
        r2 = x_n[:, 0] ** 2 + x_n[:, 1] ** 2
        r4 = r2 * r2
        delta = np.stack([s1 * r2 + s2 * r4, s3 * r2 + s4 * r4], axis=1)
        if not jacobians:
            return delta, None, None
        a = 2.0 * (s1 + 2.0 * s2 * r2)
        b = 2.0 * (s3 + 2.0 * s4 * r2)
        J_x = np.empty((x_n.shape[0], 2, 2))
        J_x[:, 0, :] = a[:, None] * x_n
        J_x[:, 1, :] = b[:, None] * x_n
        J_t = np.zeros((x_n.shape[0], 2, 4))
        J_t[:, 0, 0] = r2
        J_t[:, 0, 1] = r4
        J_t[:, 1, 2] = r2
        J_t[:, 1, 3] = r4
        return delta, J_x, J_t


EFFECT = lens_term_effect(
    "thin_prism", ("s1", "s2", "s3", "s4"),
    "thin-prism distortion of the radial-tangential model: x_d += (s1 r² + s2 r⁴, s3 r² + s4 r⁴) "
    "(OpenCV's distCoeffs[8:12]; absolute, nominal 0)",
    ThinPrism(), prior_sigma=0.005, lens_model=RADTAN, study_value=(0.002, 0.0005, -0.002, -0.0005),
    signature=(
        "A lens element is tilted (or slightly prismatic) against the sensor: thin-prism distortion "
        "s1 r² + s2 r⁴ along x and s3 r² + s4 r⁴ along y. Signature: a camera residual of one fixed direction "
        "that vanishes at the image centre and grows with the radius, of the same sign at opposite corners, "
        "unlike the radial terms; the tangential terms p1, p2 take a share of it."),
)
