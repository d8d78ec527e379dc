"""An aiding sensor (sensors.base.AidingSensor: position, altimeter, …) inside one oracle run: its
own blocks (never leaving the window), one factor per measurement on the global state of its step
(factors.gtsam_factors.term_factor around the sensor's residual), and its outputs."""
from __future__ import annotations

import gtsam
import numpy as np

from factors import gtsam_factors as gf

from . import keys as K


class AidingSmootherPart:
    """One aiding sensor in one oracle run (the oracle calls ``start``, ``factors``, ``record``, ``result``)."""

    def __init__(self, sensor, oracle):
        self.sensor, self.oracle, self.name = sensor, oracle, sensor.name
        self.setup = None
        self.measurements: dict = {}
        self.skipped: dict = {}

    def _block_keys(self) -> dict[str, int]:
        return {b: K.sensor_block(self.name, b) for b, _, _ in self.sensor.blocks}

    def start(self, init, calib, graph, values, stamps) -> None:
        """Its schedule, blocks and their priors."""
        ds = self.oracle.ds
        self.measurements = self.sensor.schedule(ds, calib)
        self.setup = init.sensor_setups.get(self.name) or self.sensor.setup(ds, init, calib)
        for b, key in self._block_keys().items():
            value = np.asarray(self.setup.values[b], dtype=float)
            sigma = np.broadcast_to(np.asarray(self.setup.sigmas[b], dtype=float), value.shape)
            values.insert(key, value)
            stamps[key] = self.oracle._time(self.oracle.k0)  # the first step's time (older: marginalized at once)
            self.oracle._add(graph, "prior", gf.prior_factor(np.diag(1.0 / sigma), np.zeros(value.size), [key],
                                                             [gf.VEC], [value]))

    def factors(self, k: int, est, calib, graph, values, stamps, t: float) -> None:
        """The factors of the measurements attached to step k."""
        for key in self._block_keys().values():
            stamps[key] = t  # a sensor's own blocks never leave the window
        model, ds = self.oracle.model, self.oracle.ds
        imu = (ds.imu.t_ns, ds.imu.gyro, ds.imu.accel)
        names = list(self.sensor.variables())
        step_keys = {"R_G": K.R_G(k), "p_G": K.p_G(k), "g": K.g(k), "v": K.v(k), "b_g": K.b_g(k), "b_a": K.b_a(k)}
        step_keys.update(self._block_keys())
        effects = list(self.sensor.term_effects(model))
        noise = gtsam.noiseModel.Isotropic.Sigma(self.sensor.dim, self.sensor.noise(model))
        for meas in self.measurements.get(k, []):
            def residual(x, calib, want, meas=meas):
                return self.sensor.residual(meas, imu, x, self.setup, calib, effects, jacobians=want)

            factor = gf.term_factor(names, [step_keys[n] for n in names], [gf.ROT] + [gf.VEC] * (len(names) - 1),
                                    effects, [self.oracle.effect_key(e, k) for e in effects], model.calibration, noise, residual)
            self.oracle._add(graph, self.name, factor)

    def record(self, est) -> dict:
        return {b: est.atVector(key).copy() for b, key in self._block_keys().items()}

    def result(self, est, marginals, records: list[dict], by_term: dict) -> dict:
        extra = {}
        for (b, _, meaning), key in zip(self.sensor.blocks, self._block_keys().values()):
            extra[f"{self.name}_{b}"] = {"value": est.atVector(key).tolist(),
                                         "sigma": np.sqrt(np.diag(marginals.marginal(key))).tolist(), "meaning": meaning}
            extra[f"{self.name}_{b}_per_step"] = np.array([r[self.name][b] for r in records])
        c, d = by_term.get(self.name, (0.0, 0))  # isotropic: σ √(χ²/dim) is the RMS residual in its units
        rms = float(self.sensor.noise(self.oracle.model) * np.sqrt(c / d)) if d else None
        return {"residual_rms": rms, "extra": extra}
