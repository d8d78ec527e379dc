"""Composition (R-VIO2 eq. 42–44, Lemma 1, eq. 46–48): moving the global state from ``R_k``
to ``R_{k+1}`` through the newest relative pose, in the conventions of docs/conventions.md.

``R_G_Rk1 = R_G_Rk · R_rel``, ``p_Rk1_G = R_relᵀ (p_Rk_G − p_rel)``, ``g_Rk1 = R_relᵀ g_Rk``.
"""
from __future__ import annotations

import numpy as np

from . import so3


def compose_global(R_G_Rk, p_Rk_G, g_Rk, R_rel, p_rel):
    """The global state in ``R_{k+1}`` (eq. 42–44)."""
    return R_G_Rk @ R_rel, R_rel.T @ (p_Rk_G - p_rel), R_rel.T @ g_Rk


def composition_jacobians(R_rel, p_Rk1_G, g_Rk1):
    """``V_G`` (9×9) and ``V_w`` (9×6) of eq. 47–48: d x_G,k+1 / d (x_G,k) and / d (δθ_rel, p_rel),
    error order [δθ, δp, δg] and [δθ_rel, δp_rel]. With right errors the rotation rows read
    ``δθ⁺ = R_relᵀ δθ + δθ_rel`` (the paper's ``C`` is our ``R_relᵀ``)."""
    Rt = R_rel.T
    V_G = np.zeros((9, 9))
    V_G[0:3, 0:3] = V_G[3:6, 3:6] = V_G[6:9, 6:9] = Rt
    V_w = np.zeros((9, 6))
    V_w[0:3, 0:3] = np.eye(3)
    V_w[3:6, 0:3] = so3.skew(p_Rk1_G)
    V_w[3:6, 3:6] = -Rt
    V_w[6:9, 0:3] = so3.skew(g_Rk1)
    return V_G, V_w


def composition_residual(R_G_Rk, p_Rk_G, g_Rk, R_rel, p_rel, R_G_Rk1, p_Rk1_G, g_Rk1, jacobians=True):
    """Residual (9) of the global state at ``k+1`` against its composition, and its Jacobians
    w.r.t. the eight arguments (rotations by right perturbation): used by the smoother, where
    composition is a factor between per-step global states."""
    R_pred, p_pred, g_pred = compose_global(R_G_Rk, p_Rk_G, g_Rk, R_rel, p_rel)
    E = R_pred.T @ R_G_Rk1
    e_theta = so3.log(E)
    r = np.concatenate([e_theta, p_Rk1_G - p_pred, g_Rk1 - g_pred])
    if not jacobians:
        return r, None
    Jinv = so3.right_jacobian_inverse(e_theta)
    Z = np.zeros((9, 3))
    J = {k: Z.copy() for k in ("R_G_Rk", "p_Rk_G", "g_Rk", "R_rel", "p_rel", "R_G_Rk1", "p_Rk1_G", "g_Rk1")}
    Rt = R_rel.T
    J["R_G_Rk"][0:3] = -Jinv @ E.T @ Rt
    J["R_rel"][0:3] = -Jinv @ E.T
    J["R_rel"][3:6] = -so3.skew(p_pred)
    J["R_rel"][6:9] = -so3.skew(g_pred)
    J["R_G_Rk1"][0:3] = Jinv
    J["p_Rk_G"][3:6] = -Rt
    J["p_rel"][3:6] = Rt
    J["p_Rk1_G"][3:6] = np.eye(3)
    J["g_Rk"][6:9] = -Rt
    J["g_Rk1"][6:9] = np.eye(3)
    return r, J
