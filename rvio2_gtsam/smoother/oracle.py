"""The oracle: a fixed-lag smoother (GTSAM's Levenberg-Marquardt and elimination,
:mod:`.fixed_lag`, which unlike ``gtsam.BatchFixedLagSmoother`` relinearizes every variable) over
the robocentric variables of the last ``window`` images, on the terms of ``factors`` (IMU, inverse-depth camera with λ kept as a
variable, priors), with composition as a tight factor between per-step global states (the
smoother keeps one global state per image; R-VIO2's filter composes in place instead).
It relinearizes the whole window at every step (Levenberg-Marquardt to convergence)."""
from __future__ import annotations

import time

import gtsam
import numpy as np
from tqdm import tqdm

from factors import gtsam_factors as gf
from factors.composition import compose_global
from factors.effects import get_effect
from factors.gravity_magnitude import holds_scale
from factors.imu_term import IMU_EFFECTS, preintegrate

from .. import timebase
from ..estimator.initialization import initialize
from ..estimator.model import Model
from ..estimator.result import EstimatorResult, pose_covariance_in_G
from ..estimator.schedule import rest_steps
from .fixed_lag import FixedLagSmoother
from .marginals import WindowMarginals
from ..types import Dataset
from . import keys as K

LINEAR_DRIFT_SIGMA = 1e-5  # a linear drift's step as an equality up to this many prior σ of its effect
COMPOSITION_SIGMA = (1e-5, 1e-5, 1e-4)  # composition as an equality up to (rad, m, m/s²); a tighter gravity
# block against the weak prior on gravity at rest makes GTSAM's Cholesky (Marginals) indeterminate


class OracleSmoother:
    """Fixed-lag smoother on one data set with one model. ``run()`` returns an EstimatorResult."""

    def __init__(self, dataset: Dataset, model: Model, window: int = 15, init: str = "auto",
                 lm_iterations: int = 10, init_seed: int = 0, qr: bool = True, known_gravity: bool = False):
        from ..estimator.steps import with_steps
        from ..sensors import sensor_parts

        dataset = with_steps(dataset)  # without a camera: one step per measurement of the first aiding sensor
        self.ds, self.model, self.window = dataset, model, window
        self.init_mode, self.init_seed = init, init_seed
        self.known_gravity = known_gravity  # |g| held at the nominal gravity's (the initializer's batch), as with D_a
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(lm_iterations)
        params.setRelativeErrorTol(1e-6)
        params.setAbsoluteErrorTol(1e-9)
        dt = float(np.median(np.diff(dataset.images.t_ns))) * 1e-9
        self.lag = (window - 1) * dt + 0.5 * dt
        self.smoother = FixedLagSmoother(self.lag, params, qr=qr)  # QR: smoother/fixed_lag.py
        self.key_time: dict[int, float] = {}
        self.pending: list[tuple[str, gtsam.NonlinearFactor]] = []  # factors not yet scored
        self.chi2_terms: list[tuple[str, float, int]] = []  # (term, χ², dim) of each factor, frozen
        self.chi2_times: list[float] = []  # the time [s] of each scored factor's oldest variable
        self.chi2_keys: set[int] = set()
        self.zero_velocity_steps = 0
        self.qr_marginal_steps = 0  # steps whose covariance came from the QR fallback (smoother/marginals.py)
        # the sensors (rvio2_gtsam/sensors): one part each, in the registry's order
        self.parts = sensor_parts(dataset, model, lambda sensor: sensor.smoother_part(self))
        self.part_of = {p.name: p for p in self.parts}

    # ------------------------------------------------------------------ helpers
    def effect_key(self, name: str, k: int) -> int:
        """The key of effect ``name`` for the terms of step k: one key for a constant effect, one per
        step for a drifting one (``Model.walks``: tied by a random-walk factor; ``Model.drifts``: by a linear
        drift's factor through the rate's key ``keys.effect_rate``)."""
        if name in self.model.walks or name in self.model.drifts:
            return K.effect_at(name, k)
        return K.effect(name)

    def _effect_values(self, est: gtsam.Values, k: int) -> dict[str, np.ndarray]:
        return {n: est.atVector(self.effect_key(n, k)) for n in self.model.effects}

    def _time(self, k: int) -> float:
        return (int(self.ds.images.t_ns[k]) - timebase.origin(self.ds)[0]) * 1e-9  # the report's one time axis

    def _add(self, graph, kind, factor):
        graph.add(factor)
        if kind not in ("composition", "linear_drift", "regularizer", "zero_velocity"):  # equality / not data / pseudo-measurement
            self.pending.append((kind, factor))

    # ------------------------------------------------------------------ initialization
    def _initialize(self):
        calib = self.model.calibration({n: self.model.initial_effect_value(n) for n in self.model.effects})
        init = initialize(self.init_mode, self.ds, calib, seed=self.init_seed, model=self.model)
        calib = init.start_calibration(self.model)  # effects the initializer measured (t_p) start the run and its schedules
        self.k0 = k = init.k0
        self.init_notes = list(init.notes) + init.prior_notes(self.model.effects, self.model.nominal.gravity)
        self.rest_steps = rest_steps(self.ds.images, init, calib.t_d)
        s = init.sigma
        values, graph, stamps = gtsam.Values(), gtsam.NonlinearFactorGraph(), {}
        blocks = [(K.R_G(k), gf.ROT, init.R_G_R0, s["theta_G"]), (K.p_G(k), gf.VEC, init.p_R0_G, s["p_G"]),
                  (K.g(k), gf.VEC, init.g_R0, s["g"]), (K.v(k), gf.VEC, init.v_I0, s["v"]),
                  (K.b_g(k), gf.VEC, init.b_g, s["b_g"]), (K.b_a(k), gf.VEC, init.b_a, s["b_a"])]
        for name in self.model.effects:
            blocks.append((self.effect_key(name, k), gf.VEC, init.effect_start(self.model, name), get_effect(name).prior_sigma))
        for name in self.model.drifts:  # a linear drift's rate, prior N(0, rate_prior_sigma²) as in the filter
            blocks.append((K.effect_rate(name), gf.VEC, np.zeros(get_effect(name).dim), get_effect(name).rate_prior_sigma))
        for part in self.parts:  # the sensors' own blocks and their priors (e.g. T_WG)
            part.start(init, calib, graph, values, stamps)
        for key, kind, mean, sigma in blocks:
            values.insert(key, gtsam.Rot3(mean) if kind == gf.ROT else np.asarray(mean, dtype=float))
            stamps[key] = self._time(k)  # the first step's time: older stamps would leave the window at once
        # the rest measured b_g + T_g a, not b_g alone: its prior row reaches T_g (factors/rest_prior.py),
        # as the filter's
        coupling = {n: J for n, J in init.coupling(calib, self.model.effects).items() if np.any(J != 0)}
        joint = {}
        if init.information is not None:  # a joint prior (the initializer in motion) replaces the blocks' σ
            by_name = {"g": K.g(k), "v": K.v(k), "b_g": K.b_g(k), "b_a": K.b_a(k)}
            names, L = init.information
            joint = {by_name[n]: n for n in names}
            jkeys = [by_name[n] for n in names]
            jmeans = [next(m for kk, _, m, _ in blocks if kk == key) for key in jkeys]
            self._add(graph, "prior", gf.prior_factor(L, np.zeros(L.shape[0]), jkeys, [gf.VEC] * len(jkeys), jmeans))
        for key, kind, mean, sigma in blocks:  # the prior is centred on the starting values, as the filter's
            if key in joint:
                continue
            if key != K.b_g(k) or not coupling:
                self._add(graph, "prior", gf.diagonal_prior([key], [kind], [mean], [sigma]))
                continue
            names = list(coupling)
            R = np.hstack([np.eye(3)] + [coupling[n] for n in names]) / sigma
            keys = [key] + [self.effect_key(n, k) for n in names]
            means = [mean] + [self.model.initial_effect_value(n) for n in names]
            self._add(graph, "prior", gf.prior_factor(R, np.zeros(3), keys, [gf.VEC] * len(keys), means))
        if self.known_gravity or holds_scale(self.model.effects):  # with D_a estimated the known |g| holds the scale, as in the filter
            self._add(graph, "prior", gf.gravity_magnitude_factor(K.g(k), float(np.linalg.norm(self.model.nominal.gravity))))
        self._update(graph, values, stamps)

    def _update(self, graph, values, stamps):
        self.key_time.update(stamps)
        self.smoother.update(graph, values, stamps)

    # ------------------------------------------------------------------ one step
    def _step(self, k: int, est: gtsam.Values):
        ds, model = self.ds, self.model
        graph, values, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
        eff = self._effect_values(est, k - 1)
        calib = model.calibration(eff)
        b_g0, b_a0 = est.atVector(K.b_g(k - 1)), est.atVector(K.b_a(k - 1))
        pre = preintegrate(ds.imu.t_ns, ds.imu.gyro, ds.imu.accel, int(ds.images.t_ns[k - 1]),
                           int(ds.images.t_ns[k]), calib, model.nominal, b_g0, b_a0, model.imu_noise,
                           effects=model.effects_of(IMU_EFFECTS))
        g0, v0 = est.atVector(K.g(k - 1)), est.atVector(K.v(k - 1))
        R_rel = pre.dR
        p_rel = v0 * pre.dt + 0.5 * g0 * pre.dt**2 + pre.dp
        v1 = R_rel.T @ (v0 + g0 * pre.dt + pre.dv)
        R_G, p_G, g1 = compose_global(est.atRot3(K.R_G(k - 1)).matrix(), est.atVector(K.p_G(k - 1)), g0, R_rel, p_rel)
        t = self._time(k)
        for key, val in [(K.R_rel(k), gtsam.Rot3(R_rel)), (K.p_rel(k), p_rel), (K.v(k), v1), (K.b_g(k), b_g0),
                         (K.b_a(k), b_a0), (K.R_G(k), gtsam.Rot3(R_G)), (K.p_G(k), p_G), (K.g(k), g1)]:
            values.insert(key, val)
            stamps[key] = t
        imu_keys = {"g": K.g(k - 1), "v0": K.v(k - 1), "b_g0": K.b_g(k - 1), "b_a0": K.b_a(k - 1),
                    "R_rel": K.R_rel(k), "p_rel": K.p_rel(k), "v1": K.v(k), "b_g1": K.b_g(k), "b_a1": K.b_a(k)}
        imu_eff = {n: self.effect_key(n, k) for n in model.effects_of(IMU_EFFECTS)}
        self._add(graph, "imu", gf.imu_factor(pre, imu_keys, imu_eff))
        self._add(graph, "composition", gf.composition_factor((K.R_G(k - 1), K.p_G(k - 1), K.g(k - 1)),
                                                              (K.R_rel(k), K.p_rel(k)), (K.R_G(k), K.p_G(k), K.g(k)),
                                                              COMPOSITION_SIGMA))
        if k in self.rest_steps:  # at rest: the zero-velocity term (factors/zero_velocity.py)
            from factors.zero_velocity import ZERO_VELOCITY_SIGMA

            self._add(graph, "zero_velocity", gf.diagonal_prior([K.v(k)], [gf.VEC], [np.zeros(3)], [ZERO_VELOCITY_SIGMA]))
            self.zero_velocity_steps += 1
        for n in model.effects:
            if n in model.drifts:  # a linear drift: a new value per step, x_k = x_{k-1} + Δt ẋ (tight)
                key0, key1 = K.effect_at(n, k - 1), K.effect_at(n, k)
                rate = est.atVector(K.effect_rate(n))
                values.insert(key1, np.asarray(eff[n], dtype=float) + pre.dt * rate)
                stamps[key1] = t
                stamps[K.effect_rate(n)] = t  # the rate never leaves the window
                sigma = LINEAR_DRIFT_SIGMA * get_effect(n).prior_sigma
                self._add(graph, "linear_drift", gf.linear_drift_factor(key0, key1, K.effect_rate(n), get_effect(n).dim,
                                                                        pre.dt, sigma))
            elif n in model.walks:  # a drifting effect: a new value per step, x_k = x_{k-1} + w, w ~ N(0, q² Δt)
                key0, key1 = K.effect_at(n, k - 1), K.effect_at(n, k)
                values.insert(key1, np.asarray(eff[n], dtype=float))
                stamps[key1] = t
                sigma = model.walks[n] * np.sqrt(pre.dt)
                self._add(graph, "random_walk", gf.random_walk_factor(key0, key1, get_effect(n).dim, sigma))
            else:
                stamps[K.effect(n)] = t  # a constant calibration never leaves the window
        merged = gtsam.Values(est)  # the sensors' terms see the new step's values too
        merged.insert(values)
        for part in self.parts:
            part.factors(k, merged, calib, graph, values, stamps, t)
        self._update(graph, values, stamps)

    # ------------------------------------------------------------------ run
    def run(self, progress: bool = False, max_steps: int | None = None) -> EstimatorResult:
        ds = self.ds
        self._initialize()
        n_img = len(ds.images)
        last = n_img if max_steps is None else min(n_img, self.k0 + 1 + max_steps)
        rows, times = [], []
        est = self.smoother.calculateEstimate()
        rows.append(self._record(self.k0, est))
        for k in tqdm(range(self.k0 + 1, last), desc="smoother", unit="img", disable=None if progress else True):
            t0 = time.perf_counter()
            try:
                self._step(k, est)
            except ValueError as err:  # IMU data does not cover the interval: stop here
                if "cover" in str(err):
                    break
                raise
            est = self.smoother.calculateEstimate()
            times.append(time.perf_counter() - t0)
            rows.append(self._record(k, est))
            if k + 1 < last:
                self._score_leaving(est, self._time(k + 1) - self.lag)
        self._score_leaving(est, np.inf)
        return self._result(rows, times)

    def _record(self, k, est):
        R_G = est.atRot3(K.R_G(k)).matrix()
        p_G = est.atVector(K.p_G(k))
        marg = WindowMarginals(self.smoother.getFactors(), est)
        cov = marg.joint([K.R_G(k), K.p_G(k)])
        cov_GI = pose_covariance_in_G(R_G, p_G, cov)
        eff, sig = {}, {}
        for n in self.model.effects:
            eff[n] = est.atVector(self.effect_key(n, k))
            sig[n] = np.sqrt(np.diag(marg.marginal(self.effect_key(n, k))))
        self.qr_marginal_steps += int(marg.used_fallback)
        t_d = self.model.calibration(eff).t_d
        return dict(t_ns=int(self.ds.images.t_ns[k] + round(t_d * 1e9)), R=R_G, p=-R_G @ p_G,
                    cov_theta=cov_GI[:3, :3], cov_p=cov_GI[3:, 3:], eff=eff, sig=sig,
                    **{part.name: part.record(est) for part in self.parts})

    def _score_leaving(self, est: gtsam.Values, cutoff: float):
        """χ² of each factor at the last estimate in which all its variables are still jointly
        estimated: the factors whose oldest variable is marginalized at the next update."""
        keep = []
        for kind, f in self.pending:
            if min(self.key_time[key] for key in f.keys()) < cutoff:
                part = self.part_of.get(kind)
                if hasattr(part, "score"):  # a sensor's own scoring (the camera's robust loss)
                    c, counts = part.score(f, est)
                    if not counts:
                        continue
                    self.chi2_terms.append((kind, c, f.dim()))
                else:
                    self.chi2_terms.append((kind, 2.0 * f.error(est), f.dim()))
                self.chi2_times.append(min(self.key_time[key] for key in f.keys()))
                self.chi2_keys.update(f.keys())
            else:
                keep.append((kind, f))
        self.pending = keep

    def _result(self, rows, times) -> EstimatorResult:
        chi2, dof, by_term = _chi2(self.chi2_terms, self.chi2_keys, self.k0, self.model)
        terms_over_time = {"t_s": np.asarray(self.chi2_times, dtype=float),
                           "term": np.array([k for k, _, _ in self.chi2_terms], dtype=object),
                           "chi2": np.array([c for _, c, _ in self.chi2_terms], dtype=float),
                           "dim": np.array([d for _, _, d in self.chi2_terms], dtype=int),
                           "time_origin": timebase.origin(self.ds)[1]}
        residual_rms, extra, skipped = {}, {}, {}
        est = self.smoother.calculateEstimate()
        marg = WindowMarginals(self.smoother.getFactors(), est)
        for part in self.parts:
            out = part.result(est, marg, rows, by_term)
            if out["residual_rms"] is not None:
                residual_rms[part.name] = out["residual_rms"]
            extra.update(out["extra"])
            skipped.update(part.skipped)
        extra["effect_rates"] = {n: {"rate": est.atVector(K.effect_rate(n)).tolist(),
                                     "sigma": np.sqrt(np.clip(np.diag(marg.marginal(K.effect_rate(n))), 0, None)).tolist()}
                                 for n in self.model.drifts}
        extra["zero_velocity_steps"] = self.zero_velocity_steps
        extra["init_notes"] = self.init_notes
        extra["ill_conditioned"] = {"marginals_by_qr": self.qr_marginal_steps,
                                    "marginalizations_by_qr": self.smoother.qr_marginalizations}
        return EstimatorResult(
            estimator="smoother", model_effects=self.model.effects,
            t_ns=np.array([r["t_ns"] for r in rows], dtype=np.int64),
            R_GI=np.array([r["R"] for r in rows]), p_G_I=np.array([r["p"] for r in rows]),
            cov_theta=np.array([r["cov_theta"] for r in rows]), cov_p=np.array([r["cov_p"] for r in rows]),
            effects={n: np.array([r["eff"][n] for r in rows]) for n in self.model.effects},
            effect_sigmas={n: np.array([r["sig"][n] for r in rows]) for n in self.model.effects},
            chi2=chi2, dof=dof, chi2_by_term=by_term,
            ms_per_step=1e3 * float(np.mean(times)) if times else float("nan"),
            skipped=skipped, residual_rms=residual_rms,
            extra=extra | timebase.record(self.ds) | {"first_image": self.k0, "chi2_terms": terms_over_time})


def _chi2(terms, keys, k0, model):
    """Total χ², dof = scored residual dims − dims of the free variables they touch (the global
    state of later steps, R_G, p_G and g, is fixed by composition and not free: counting R_G, p_G,
    which the position factors touch, made the dof of IMU + position data negative), and (χ², dim)
    per term."""
    from factors.effects import EFFECT_NAMES

    total = sum(c for _, c, _ in terms)
    by: dict[str, tuple[float, int]] = {}
    for kind, c, d in terms:
        c0, d0 = by.get(kind, (0.0, 0))
        by[kind] = (c0 + c, d0 + d)
    n_var = 0
    for key in keys:
        sym = gtsam.Symbol(key)
        ch, idx = chr(sym.chr()), sym.index()
        if ch in ("g", "o", "x") and idx > k0:  # the global state after k0 is fixed by composition
            continue
        if ch == "e":
            n_var += get_effect(EFFECT_NAMES[idx]).dim
        elif ch == "d":  # a drifting effect's value at one step
            n_var += get_effect(EFFECT_NAMES[idx >> 32]).dim
        else:
            n_var += K.sensor_blocks()[idx][2] if ch == "y" else 3
    return total, sum(d for _, _, d in terms) - n_var, by


def run_smoother(dataset: Dataset, model: Model, window: int = 15, init: str = "auto", progress=False,
                 max_steps=None) -> EstimatorResult:
    """Run the oracle on a data set."""
    return OracleSmoother(dataset, model, window, init).run(progress=progress, max_steps=max_steps)
