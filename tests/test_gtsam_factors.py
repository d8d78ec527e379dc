"""The GTSAM wrappers (factors/gtsam_factors.py) hand GTSAM the Jacobians of the terms: checked
here as GTSAM sees them, on the factors of a real oracle window in the R-VIO2 paper's
configuration (calibration variables included), against central differences of each factor's
whitened error through GTSAM's own retract."""
from __future__ import annotations

import gtsam
import numpy as np

from rvio2_gtsam.estimator.model import PAPER_CONFIGURATION, model_for
from rvio2_gtsam.sim.simulate import SimConfig, simulate
from rvio2_gtsam.smoother.oracle import OracleSmoother

HIDDEN = {"time_offset": [0.010], "extrinsic_rotation": [0.03, 0.03, 0.03], "extrinsic_translation": [0.03, -0.03, 0.03]}


def _numerical_jacobian(f, values, h=1e-6):
    cols = []
    for k in f.keys():
        try:
            x, rot = values.atRot3(k), True
            dim = 3
        except RuntimeError:
            x, rot = values.atVector(k), False
            dim = len(x)
        for d in range(dim):
            e = []
            for s in (1.0, -1.0):
                v = gtsam.Values(values)
                dx = np.zeros(dim)
                dx[d] = s * h
                v.update(k, x.retract(dx) if rot else x + dx)
                e.append(f.whitenedError(v))
            cols.append((e[0] - e[1]) / (2 * h))
    return np.array(cols).T


def test_every_factor_of_a_window_has_the_jacobian_gtsam_differentiates(monkeypatch):
    # the camera terms' Huber loss off: GTSAM's robust reweighting of the rows is GTSAM's, ours is the Jacobian
    monkeypatch.setattr("rvio2_gtsam.sensors.camera.smoother_part.ROBUST_LOSS", False)
    sim = simulate(SimConfig(duration=4.0, seed=0, effects=HIDDEN))
    model = model_for(sim.dataset, PAPER_CONFIGURATION)
    smoother = OracleSmoother(sim.dataset, model, 15, "rest")
    smoother.run(max_steps=45)
    graph, est = smoother.smoother.getFactors(), smoother.smoother.calculateEstimate()
    checked = {}
    for i in range(graph.size()):
        f = graph.at(i)
        if not isinstance(f, gtsam.CustomFactor):
            continue
        A = f.linearize(est).jacobian()[0]  # whitened, as GTSAM solves with it
        J = _numerical_jacobian(f, est)
        rel = np.max(np.abs(A - J)) / max(1.0, np.max(np.abs(J)))
        checked[len(f.keys())] = max(checked.get(len(f.keys()), 0.0), rel)
    assert len(checked) >= 5  # priors, IMU (+ t_d), composition, cameras of several lengths
    assert max(checked.values()) < 1e-6, checked
