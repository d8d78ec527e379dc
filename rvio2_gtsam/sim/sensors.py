"""What a sensor plugin's simulator is given (sensors.base.AidingSensor.simulate): the true
trajectory, the start stamp, the true calibration and the time variation of drifting effects."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from factors.effects import EFFECT_NAMES, get_effect

WALK_GRID_HZ = 200.0  # the random walks are drawn on this grid and interpolated linearly


@dataclass
class SimulatedRun:
    """The truth a sensor's simulator measures. A drifting effect's value at time ``t`` (seconds
    since t0) is its constant value plus :meth:`variation`: ``rate·t`` (``drift_rates``, unit/s)
    plus a random walk (``walk_densities``, unit/√s) that starts at 0 at t0; one realization per
    effect and seed, whoever asks."""

    trajectory: object  # sim.trajectory.Trajectory (IMU pose over time since t0)
    t0_ns: int
    calibration: object  # factors.calibration.Calibration (the true one)
    walk_densities: dict = field(default_factory=dict)  # effect name -> random-walk density [unit/√s]
    drift_rates: dict = field(default_factory=dict)  # effect name -> linear drift [unit/s]
    seed: int = 0

    def drifts(self, name: str) -> bool:
        return bool(self.walk_densities.get(name)) or bool(self.drift_rates.get(name))

    def variation(self, name: str, t_s) -> np.ndarray | None:
        """(N, dim): effect ``name``'s departure from its constant value at times ``t_s`` [s since t0];
        None when it does not drift."""
        if not self.drifts(name):
            return None
        t_s = np.atleast_1d(np.asarray(t_s, dtype=float))
        dim = get_effect(name).dim
        out = np.outer(t_s, np.full(dim, float(self.drift_rates.get(name, 0.0))))
        density = self.walk_densities.get(name)
        if density:
            rng = np.random.default_rng([self.seed, 2000 + EFFECT_NAMES.index(name)])
            grid = np.arange(0.0, self.trajectory.duration + 2.0 / WALK_GRID_HZ, 1.0 / WALK_GRID_HZ)
            steps = density / np.sqrt(WALK_GRID_HZ) * rng.standard_normal((len(grid), dim))
            steps[0] = 0.0
            walk = np.cumsum(steps, axis=0)
            out += np.column_stack([np.interp(t_s, grid, walk[:, i]) for i in range(dim)])
        return out
