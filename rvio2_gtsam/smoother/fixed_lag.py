"""A batch fixed-lag smoother built from GTSAM's parts (LM, linearization, elimination,
``LinearContainerFactor``) that relinearizes every variable in the window.

Why not ``gtsam.BatchFixedLagSmoother`` as is: its ``enforceConsistency`` (on by default, not
exposed in the Python wrapper) puts back, after every accepted LM step, the linearization point of
every variable that a marginal factor touches (``theta_.update(linearKeys_)`` in
``BatchFixedLagSmoother::optimize``), so that every factor on those variables, new ones included,
is linearized at the value they had when they first entered a marginal. In the robocentric
window those are the global state, the oldest relative pose and the calibration: the calibration
never leaves the window and is in every marginal, so it stayed linearized at its first estimate
for the whole run. Started 2° off, the online calibration of R-VIO2's configuration then ended
at 3.5σ and 4.6σ from the truth on two seeds while the square-root filter (which linearizes every
new term at the current estimate) ended within 1.5σ on both. Here, as in the filter, only the
marginal factors stay linear (a ``LinearContainerFactor`` is evaluated at any point by its first
order Taylor expansion); every other factor is relinearized at every LM iteration.

The linear algebra is QR by default (``qr=True``: LM's linear solver ``MULTIFRONTAL_QR`` and the
marginalization by ``EliminateQR``): the window holds stiff factors (composition as an equality up
to a tiny σ) and weak directions (an altimeter sees only z, a position sensor at rest no yaw), and
QR never forms the normal equations whose condition number is the square of the Jacobian's.
With ``qr=False`` (Cholesky, GTSAM's default) a marginalization that Cholesky finds indeterminate
(ill-conditioned, not singular) is repeated with ``EliminateQR`` and counted (``qr_marginalizations``).
docs/results/composition_sigma.md measures the difference.

Same protocol as GTSAM's smoother: ``update(factors, values, timestamps)`` adds, optimizes the
whole window with Levenberg-Marquardt, then marginalizes the variables older than
``latest timestamp − lag``.
"""
from __future__ import annotations

import gtsam


class FixedLagSmoother:
    """Levenberg-Marquardt over the window, marginalization by elimination (see module docstring)."""

    def __init__(self, lag: float, params: gtsam.LevenbergMarquardtParams | None = None, qr: bool = True):
        self.lag = float(lag)
        self.params = params or gtsam.LevenbergMarquardtParams()
        self.qr = bool(qr)
        if self.qr:
            self.params.setLinearSolverType("MULTIFRONTAL_QR")
        self.graph = gtsam.NonlinearFactorGraph()
        self.values = gtsam.Values()
        self.stamps: dict[int, float] = {}
        self.qr_marginalizations = 0  # marginalizations done by QR after Cholesky found the block indeterminate

    def update(self, factors: gtsam.NonlinearFactorGraph, values: gtsam.Values, stamps: dict[int, float]) -> None:
        """Add the new factors and variables (``stamps``: key → time [s], also re-stamps old keys), optimize, marginalize."""
        self.graph.push_back(factors)
        self.values.insert(values)
        self.stamps.update({int(k): float(t) for k, t in stamps.items()})
        self.values = gtsam.LevenbergMarquardtOptimizer(self.graph, self.values, self.params).optimize()
        cutoff = max(self.stamps.values()) - self.lag
        old = [k for k, t in self.stamps.items() if t < cutoff]
        if old:
            self._marginalize(old)

    def _marginalize(self, keys: list[int]) -> None:
        """Replace the factors on ``keys`` by the Gaussian marginal on their other variables
        (linearized at the current estimate, eliminated by GTSAM) and drop ``keys``."""
        gone = set(keys)
        kept = gtsam.NonlinearFactorGraph()
        linear = gtsam.GaussianFactorGraph()
        for i in range(self.graph.size()):
            f = self.graph.at(i)
            if f is None:
                continue
            if gone.intersection(f.keys()):
                linear.push_back(f.linearize(self.values))
            else:
                kept.push_back(f)
        if self.qr:
            _, marginal = linear.eliminatePartialSequential(list(keys), gtsam.EliminateQR)
        else:
            try:
                _, marginal = linear.eliminatePartialSequential(list(keys))
            except RuntimeError as err:  # Cholesky refused an ill-conditioned block: QR does not divide by it
                if "ndeterminate" not in str(err):
                    raise
                _, marginal = linear.eliminatePartialSequential(list(keys), gtsam.EliminateQR)
                self.qr_marginalizations += 1
        for i in range(marginal.size()):
            g = marginal.at(i)
            if g is not None and len(g.keys()) > 0:
                kept.push_back(gtsam.LinearContainerFactor(g, self.values))
        self.graph = kept
        for k in keys:
            self.values.erase(k)
            del self.stamps[k]

    def calculateEstimate(self) -> gtsam.Values:  # noqa: N802 (GTSAM's name)
        return self.values

    def getFactors(self) -> gtsam.NonlinearFactorGraph:  # noqa: N802 (GTSAM's name)
        return self.graph
