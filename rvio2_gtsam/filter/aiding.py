"""An aiding sensor (sensors.base.AidingSensor: position, altimeter, …) inside one filter run:
its state blocks, its rows of each update, its innovation χ² (never gated) and its outputs.

At the update of step k the global state is still in ``R_{k−1}`` (composition follows the update):
the term is written on the global state in ``R_k`` and reaches the state's columns through
composition's Jacobians, ``δx_G,k = V_G δx_G,k−1 + V_w δ(R_rel, p_rel)_k`` (R-VIO2 eq. 47–48)."""
from __future__ import annotations

import numpy as np

from factors.body_point import OutsideImu
from factors.composition import compose_global, composition_jacobians

from .state import FilterState


def block_key(sensor, block: str) -> tuple:
    """The filter state's key of a sensor's own block (e.g. ``("position_frame",)``)."""
    return (f"{sensor.name}_{block}",)


def aiding_rows(sensor, setup, state: FilterState, model, dataset, meas, k: int, whitened: bool = True):
    """One measurement of step k as rows over the state: ``(r, J)`` (whitened by the sensor's σ)."""
    x = state.values
    R_G, p_G, g = compose_global(x[("theta_G",)], x[("p_G",)], x[("g",)], x[("R_rel", k)], x[("p_rel", k)])
    V_G, V_w = composition_jacobians(x[("R_rel", k)], p_G, g)
    names = sensor.term_effects(model)
    calib = model.calibration({n: x[("effect", n)] for n in names})
    values = {"R_G": R_G, "p_G": p_G, "g": g, "v": x[("v", k)], "b_g": x[("b_g", k)], "b_a": x[("b_a", k)]}
    values.update({b: x[block_key(sensor, b)] for b, _, _ in sensor.blocks})
    imu = (dataset.imu.t_ns, dataset.imu.gyro, dataset.imu.accel)
    r, J = sensor.residual(meas, imu, values, setup, calib, names)
    s = sensor.noise(model) if whitened else 1.0
    J_G = np.hstack([J["R_G"], J["p_G"], J["g"]]) / s
    JGV, JW = J_G @ V_G, J_G @ V_w
    blocks = {("theta_G",): JGV[:, 0:3], ("p_G",): JGV[:, 3:6], ("g",): JGV[:, 6:9],
              ("R_rel", k): JW[:, 0:3], ("p_rel", k): JW[:, 3:6],
              ("v", k): J["v"] / s, ("b_g", k): J["b_g"] / s, ("b_a", k): J["b_a"] / s}
    blocks.update({block_key(sensor, b): J[b] / s for b, _, _ in sensor.blocks})
    blocks.update({("effect", n): J[n] / s for n in names})
    return np.asarray(r, dtype=float) / s, state.scatter(len(r), blocks)


class AidingFilterPart:
    """One aiding sensor in one filter run (the driver calls ``start``, ``rows``, ``after_update``,
    ``record``, ``result``)."""

    def __init__(self, sensor, filt):
        self.sensor, self.filt, self.name = sensor, filt, sensor.name
        self.setup = None
        self.measurements: dict = {}
        self.nis, self.dof = 0.0, 0
        self.innovation: list[np.ndarray] = []  # ẑ − z [units] at the prediction
        self.residual: list[np.ndarray] = []  # ẑ − z [units] at the updated state
        self.t_ns: list[int] = []
        self.skipped = {f"{self.name}_outside_imu": 0}

    def start(self, init, calib) -> list[tuple[tuple, np.ndarray, np.ndarray]]:
        """Its schedule and state blocks ``[(key, value, σ)]`` (after the global state: composition
        leaves them unchanged)."""
        self.measurements = self.sensor.schedule(self.filt.ds, calib)
        self.setup = init.sensor_setups.get(self.name) or self.sensor.setup(self.filt.ds, init, calib)
        return [(block_key(self.sensor, b), np.asarray(self.setup.values[b], dtype=float),
                 np.asarray(self.setup.sigmas[b], dtype=float)) for b, _, _ in self.sensor.blocks]

    def before_augment(self, k: int) -> None:
        pass

    def _rows(self, state, meas, k, whitened=True):
        return aiding_rows(self.sensor, self.setup, state, self.filt.model, self.filt.ds, meas, k, whitened)

    def rows(self, k: int):
        """The measurements of step k as a ``linearize(state)`` (None without any); their innovation χ²."""
        filt = self.filt
        meas = self.measurements.get(k, []) if k > filt.k0 else []
        if not meas:
            return None
        batch = _AidingRows(self, filt.state, k)
        sigma = self.sensor.noise(filt.model)
        for m in meas:
            try:
                r, J = self._rows(filt.state, m, k)
            except OutsideImu:
                self.skipped[f"{self.name}_outside_imu"] += 1
                continue
            S = filt.innovation_covariance(J)
            d2 = float(r @ np.linalg.solve(S, r))
            filt._measurement_tested(self.name, m, d2, len(r), S)
            self.nis += d2
            self.dof += len(r)
            self.innovation.append(r * sigma)
            batch.accepted.append((m, r, J))
        return batch if batch.accepted else None

    def after_update(self, batch) -> None:
        """Its residuals at the updated state (before composition)."""
        for m, _, _ in batch.accepted:
            try:
                r, _ = self._rows(self.filt.state, m, batch.k, whitened=False)
            except OutsideImu:
                continue
            self.residual.append(r)
            self.t_ns.append(int(m.t_ns))

    def record(self) -> dict:
        """Its own blocks at this step (the poses are in G as estimated now: T_WG moves with it)."""
        return {b: self.filt.state.values[block_key(self.sensor, b)].copy() for b, _, _ in self.sensor.blocks}

    def result(self, records: list[dict]) -> dict:
        """``{"chi2": (χ², dof), "residual_rms", "innovation_rms", "extra"}`` for the EstimatorResult."""
        filt, dim = self.filt, self.sensor.dim
        rms = lambda a: float(np.sqrt(np.mean(np.square(a)))) if len(a) else None  # noqa: E731
        extra = {}
        for b, _, meaning in self.sensor.blocks:
            key = block_key(self.sensor, b)
            cov = filt.covariance(filt.state.columns([key]))
            extra[key[0]] = {"value": filt.state.values[key].tolist(), "sigma": np.sqrt(np.diag(cov)).tolist(),
                             "meaning": meaning}
            extra[f"{key[0]}_per_step"] = np.array([r[self.name][b] for r in records])  # at each recorded step
        extra[f"{self.name}_residuals"] = {"t_ns": np.array(self.t_ns, dtype=np.int64),
                                           "residual": np.array(self.residual).reshape(-1, dim),
                                           "innovation": np.array(self.innovation).reshape(-1, dim),
                                           "units": self.sensor.units}
        return {"chi2": (self.nis, self.dof), "residual_rms": rms(np.array(self.residual)),
                "innovation_rms": rms(np.array(self.innovation)), "extra": extra}


class _AidingRows:
    """The measurements accepted at one step: rows at the origin state, or re-linearized at another
    (the iterations of the update)."""

    def __init__(self, part: AidingFilterPart, origin: FilterState, k: int):
        self.part, self.origin, self.k = part, origin, k
        self.accepted: list[tuple] = []  # (measurement, r, J) at the origin

    def __call__(self, state: FilterState) -> list[tuple[np.ndarray, np.ndarray]]:
        if state is self.origin:
            return [(r, J) for _, r, J in self.accepted]
        rows = []
        for m, _, _ in self.accepted:
            try:
                rows.append(self.part._rows(state, m, self.k))
            except OutsideImu:
                continue
        return rows
