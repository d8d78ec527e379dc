"""What a sensor plugin's simulator is given (sensors.base.AidingSensor.simulate): the true
trajectory, the start stamp, the true calibration and the random walks of drifting effects."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from factors.effects import get_effect


@dataclass
class SimulatedRun:
    """The truth a sensor's simulator measures."""

    trajectory: object  # sim.trajectory.Trajectory (IMU pose over time since t0)
    t0_ns: int
    calibration: object  # factors.calibration.Calibration (the true one)
    walk_densities: dict = field(default_factory=dict)  # effect name -> random-walk density [unit/√s]

    def walk(self, name: str, rate_hz: float, rng: np.random.Generator) -> np.ndarray | None:
        """The random walk of effect ``name`` added to its constant value at ``rate_hz`` samples from
        t0 over the trajectory, (N, dim), 0 at t0; None when the effect does not drift."""
        density = self.walk_densities.get(name)
        if not density:
            return None
        n = int((self.trajectory.duration - 0.01) * rate_hz) + 1
        steps = density / np.sqrt(rate_hz) * rng.standard_normal((n, get_effect(name).dim))
        steps[0] = 0.0
        return np.cumsum(steps, axis=0)
