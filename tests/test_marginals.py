"""The smoother's window marginals: GTSAM's where Cholesky works, the QR fallback where it refuses."""
import gtsam
import numpy as np
import pytest

from rvio2_gtsam.smoother.marginals import UNCONSTRAINED_VARIANCE, WindowMarginals


def _chain(n=5, weak=1e-3, seed=0):
    """Vector variables 0..n-1 linked by between factors, a prior on the first, a weak one on the rest."""
    rng = np.random.default_rng(seed)
    g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
    for i in range(n):
        v.insert(i, rng.standard_normal(3))
    g.add(gtsam.PriorFactorVector(0, np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, 0.1)))
    for i in range(1, n):
        g.add(gtsam.BetweenFactorVector(i - 1, i, np.ones(3), gtsam.noiseModel.Isotropic.Sigma(3, 0.2 + 0.1 * i)))
    return g, v


def test_qr_fallback_equals_gtsam_marginals_on_a_well_posed_window():
    g, v = _chain()
    m = WindowMarginals(g, v)
    assert not m.used_fallback
    ref = m.joint([2, 4])
    m._gtsam = None  # force the fallback on the same window
    m._linear = g.linearize(v)
    np.testing.assert_allclose(m._qr_marginal([2, 4]), ref, rtol=1e-9, atol=1e-12)


def test_indeterminate_window_gives_covariances_not_an_exception():
    g, v = _chain()
    v.insert(99, np.zeros(3))  # a variable touched only along x: y, z unconstrained
    g.add(gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(1, 0.5), [99],
                             lambda f, vals, H: (H.__setitem__(0, np.array([[1.0, 0.0, 0.0]])) if H is not None else None)
                             or np.array([vals.atVector(99)[0]])))
    with pytest.raises(RuntimeError, match="ndeterminate"):
        gtsam.Marginals(g, v)
    m = WindowMarginals(g, v)
    assert m.used_fallback
    c = m.marginal(99)
    assert np.isclose(c[0, 0], 0.25)
    assert c[1, 1] >= UNCONSTRAINED_VARIANCE * 0.99 and c[2, 2] >= UNCONSTRAINED_VARIANCE * 0.99
    # the well-constrained chain keeps its exact marginal
    ref = WindowMarginals(*_chain()).marginal(3)
    np.testing.assert_allclose(m.marginal(3), ref, rtol=1e-8)
