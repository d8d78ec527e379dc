"""Composition (R-VIO2 eq. 42–48) and the prior term (eq. 38): analytic vs numerical Jacobians,
and composition against GTSAM's own Pose3 algebra."""
from __future__ import annotations

import gtsam
import numpy as np
import pytest

from factors.composition import compose_global, composition_jacobians, composition_residual
from factors.prior_term import prior_residual
from numdiff import numerical_jacobian, random_rotation, relative_error

NAMES = ("R_G_Rk", "p_Rk_G", "g_Rk", "R_rel", "p_rel", "R_G_Rk1", "p_Rk1_G", "g_Rk1")
KINDS = ("rot", "vec", "vec", "rot", "vec", "rot", "vec", "vec")


def _random_state(rng):
    return [random_rotation(rng), rng.normal(size=3) * 3, rng.normal(size=3) * 9.81 / np.sqrt(3),
            random_rotation(rng, 0.2), rng.normal(size=3) * 0.2,
            random_rotation(rng), rng.normal(size=3) * 3, rng.normal(size=3) * 5]


# a few random states: each more adds little (the same smooth function); was 60 seeds
@pytest.mark.parametrize("seed", range(10))
def test_composition_residual_jacobians(seed):
    args = _random_state(np.random.default_rng(seed))
    _, J = composition_residual(*args)
    for i, name in enumerate(NAMES):
        Jn = numerical_jacobian(lambda *a: composition_residual(*a, jacobians=False)[0], args, KINDS, i)
        assert relative_error(J[name], Jn) < 1e-6, name


@pytest.mark.parametrize("seed", range(5))
def test_composition_matrices_eq_47_48(seed):
    rng = np.random.default_rng(seed)
    R_G, p_G, g, R_rel, p_rel = _random_state(rng)[:5]

    def composed(R_G, p_G, g, R_rel, p_rel):
        return compose_global(R_G, p_G, g, R_rel, p_rel)

    R1, p1, g1 = composed(R_G, p_G, g, R_rel, p_rel)
    V_G, V_w = composition_jacobians(R_rel, p1, g1)

    def local(R_G, p_G, g, R_rel, p_rel):
        Rn, pn, gn = composed(R_G, p_G, g, R_rel, p_rel)
        return np.concatenate([gtsam.Rot3.Logmap(gtsam.Rot3(R1.T @ Rn)), pn - p1, gn - g1])

    args = [R_G, p_G, g, R_rel, p_rel]
    kinds = ("rot", "vec", "vec", "rot", "vec")
    J = [numerical_jacobian(local, args, kinds, i) for i in range(5)]
    assert relative_error(V_G, np.hstack(J[:3])) < 1e-6
    assert relative_error(V_w, np.hstack(J[3:])) < 1e-6


def test_composition_equals_gtsam_pose_algebra():
    rng = np.random.default_rng(1)
    R_G, p_G, g, R_rel, p_rel = _random_state(rng)[:5]
    R1, p1, g1 = compose_global(R_G, p_G, g, R_rel, p_rel)
    T_Rk_G = gtsam.Pose3(gtsam.Rot3(R_G.T), p_G)  # pose of G in R_k
    T_Rk_Rk1 = gtsam.Pose3(gtsam.Rot3(R_rel), p_rel)
    T_Rk1_G = T_Rk_Rk1.inverse().compose(T_Rk_G)
    np.testing.assert_allclose(T_Rk1_G.rotation().matrix().T, R1, atol=1e-12)
    np.testing.assert_allclose(T_Rk1_G.translation(), p1, atol=1e-12)
    np.testing.assert_allclose(T_Rk_Rk1.rotation().unrotate(g), g1, atol=1e-12)


@pytest.mark.parametrize("seed", range(8))
def test_prior_residual_jacobians(seed):
    rng = np.random.default_rng(seed)
    kinds = ("rot", "vec", "rot", "vec")
    values = [random_rotation(rng), rng.normal(size=3), random_rotation(rng), rng.normal(size=6)]
    lin = [v @ random_rotation(rng, 0.3) if k == "rot" else v + rng.normal(size=v.shape) * 0.1
           for k, v in zip(kinds, values)]
    n = 15
    R = np.triu(rng.normal(size=(n, n))) + 5 * np.eye(n)
    r = rng.normal(size=n)
    res, J = prior_residual(R, r, kinds, values, lin)
    for i in range(4):
        f = lambda *vals: prior_residual(R, r, kinds, list(vals), lin, jacobians=False)[0]  # noqa: E731
        assert relative_error(J[i], numerical_jacobian(f, values, kinds, i)) < 1e-6
    assert np.allclose(prior_residual(R, r, kinds, lin, lin)[0], -r)
