"""The prior term (R-VIO2 eq. 38): ``‖R (x ⊖ x̂) − r‖²`` over a set of variables, the
square-root information ``R`` and offset ``r`` a filter (or a marginalization) leaves behind.

``x ⊖ x̂`` stacks, per variable, ``Log(R̂ᵀ R)`` for a rotation and ``x − x̂`` for a vector.
"""
from __future__ import annotations

import numpy as np

from . import so3


def local_error(kind: str, x, x_hat) -> np.ndarray:
    """``x ⊖ x̂`` of one variable; ``kind`` is ``"rot"`` (3×3) or ``"vec"``."""
    if kind == "rot":
        return so3.log(np.asarray(x_hat).T @ np.asarray(x))
    return np.asarray(x, dtype=float).reshape(-1) - np.asarray(x_hat, dtype=float).reshape(-1)


def local_error_jacobian(kind: str, delta: np.ndarray) -> np.ndarray:
    """d (x ⊖ x̂) / d ε at ``x · Exp(ε)`` (rotation) or ``x + ε``: ``J_r⁻¹(δ)`` or ``I``."""
    if kind == "rot":
        return so3.right_jacobian_inverse(delta)
    return np.eye(len(delta))


def prior_residual(R, r, kinds, values, linearization, jacobians=True):
    """Residual ``R (x ⊖ x̂) − r`` and its Jacobian per variable (list, same order as ``kinds``)."""
    deltas = [local_error(k, x, xh) for k, x, xh in zip(kinds, values, linearization)]
    res = R @ np.concatenate(deltas) - r
    if not jacobians:
        return res, None
    J, col = [], 0
    for k, d in zip(kinds, deltas):
        J.append(R[:, col:col + len(d)] @ local_error_jacobian(k, d))
        col += len(d)
    return res, J
