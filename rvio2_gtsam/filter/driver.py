"""The robocentric filter loop shared by the square-root filter (R-VIO2) and the covariance
EKF (R-VIO): per image, preintegrate and append the new relative pose, update with the IMU
term (the EKF: propagate) and the landmarks whose tracks end, compose, marginalize, record.
Subclasses supply the algebra in information or covariance form."""
from __future__ import annotations

import time

import numpy as np
import scipy.linalg as sla
from tqdm import tqdm

from factors.effects import get_effect
from factors.gravity_magnitude import combined_start, gravity_magnitude_residual, holds_scale

from .. import timebase
from ..estimator.initialization import initialize
from ..estimator.model import Model
from ..estimator.result import EstimatorResult, pose_covariance_in_G
from ..estimator.schedule import rest_steps
from ..types import Dataset
from . import terms
from .state import FilterState

NO_CAMERA_WINDOW = 2  # relative poses kept when no sensor's term reaches older ones


# Adaptive relinearization (not in R-VIO2): when an update moves the state by more than this
# (squared, whitened by the prior: δxᵀ P⁻¹ δx), the prediction it was linearized at was far from
# the posterior and the update is iterated (ADAPTIVE_ITERATIONS Gauss-Newton steps, as with
# ``iterations``). On simulated handheld runs started from a draw of the prior the median
# correction is 0.1–0.3; the first visual updates after the initial rest reach 3–13, and they left
# the 0-iteration filter with a mean position NEES of 5.99 (20 runs × 6 s, bounds [2.02, 4.16]).
# Iterating above 3: NEES 3.18 / 3.56 (orientation / position) at 27 ms/step (26 without);
# above 1: 3.21 / 3.23 at 60 ms/step (docs/estimators.md, docs/results/mc_filters.md).
RELINEARIZE_ABOVE = 3.0
ADAPTIVE_ITERATIONS = 3
# The adaptive iterations stop early once an iteration's Gauss–Newton step is small: its squared length
# in the posterior's metric (δᵀ P⁺⁻¹ δ, the decrement) below CONVERGED_DECREMENT, i.e. the state moved by
# less than 10 % of its σ along any direction. Each iteration shrinks the step 10–1000× (V1_01: medians
# 3e-3, 4e-6, 5e-9 after the first, second, third), so the step skipped would move it by less than
# about 1 % of σ; on V1_01, of 229 iterated updates 164 stop after one iteration and 64 after two (6.0 →
# 4.5–5.3 ms/step, ATE 2.543 → 2.529 cm). On the simulated Monte Carlo the first iterations move the state more
# (decrements mostly 0.07–3.6): over the 12 runs of benchmarks/same_results.py the early stops change the mean
# NEES by ≤ 0.008 and the ATE by ≤ 3 µm. Fixed ``iterations`` always run in full (the equivalence tests
# compare them).
CONVERGED_DECREMENT = 1e-2


class RobocentricFilter:
    """Common driver; ``name`` is reported in summary.json."""

    name = "filter"

    def __init__(self, dataset: Dataset, model: Model, window: int = 15, init: str = "auto",
                 iterations: int = 0, dtype=np.float64, max_features: int | None = None, init_seed: int = 0,
                 relinearize_above: float | None | str = "default", relinearize_relative: float | None = None,
                 converged_decrement: float | None = None):
        # the defaults at call time (rvio2_gtsam/options.py may rebind them); relinearize_above=None: never iterate
        relinearize_above = RELINEARIZE_ABOVE if relinearize_above == "default" else relinearize_above
        converged_decrement = CONVERGED_DECREMENT if converged_decrement is None else converged_decrement
        from factors import imu_kernel

        from ..estimator.steps import with_steps
        from ..sensors import sensor_parts

        imu_kernel.load()  # the compiled preintegration, loaded before the first step (not timed in it)
        dataset = with_steps(dataset)  # without a camera: one step per measurement of the first aiding sensor
        self.ds, self.model, self.window = dataset, model, window
        self.init_seed = init_seed
        self.init_mode, self.iterations, self.dtype = init, int(iterations), np.dtype(dtype)
        self.relinearize_above = None if relinearize_above is None else float(relinearize_above)
        # a study option (benchmarks/relinearize_trigger.py), off by default: iterate only when the correction
        # also exceeds this many times its expectation under the linear model, E[δxᵀP⁻¹δx] = tr(I − P⁻¹P⁺)
        self.relinearize_relative = None if relinearize_relative is None else float(relinearize_relative)
        # the adaptive iterations stop once a step's decrement is below this (0: they always run in full)
        self.converged_decrement = float(converged_decrement)
        self.relinearized_steps = 0  # steps at which the adaptive rule iterated
        self.converged_early = 0  # of those, the ones whose iterations stopped before ADAPTIVE_ITERATIONS (converged)
        # the sensors (rvio2_gtsam/sensors): one part each, in the registry's order
        self.max_features = max_features  # the camera's landmarks per step (None: all)
        self.parts = sensor_parts(dataset, model, lambda sensor: sensor.filter_part(self))
        if not any(getattr(p, "keeps_window", False) for p in self.parts):
            self.window = min(self.window, NO_CAMERA_WINDOW)  # marginalizing an older pose at once is exact
        self.zero_velocity_steps = 0

    def part(self, name: str):
        """The part of sensor ``name`` in this run (KeyError when the run does not use it)."""
        for p in self.parts:
            if p.name == name:
                return p
        raise KeyError(f"this run uses no sensor {name!r} (it uses: {', '.join(p.name for p in self.parts)})")

    def iterations_after(self, correction: float, expected=None) -> int:
        """Relinearizations of this update: ``iterations``, or ADAPTIVE_ITERATIONS when the first
        correction ``δxᵀ P⁻¹ δx`` exceeds ``relinearize_above`` (None: never) and, with
        ``relinearize_relative``, ``relinearize_relative × expected()`` (``expected``: a callable giving
        ``tr(I − P⁻¹P⁺)``, evaluated only then)."""
        if self.relinearize_above is not None and correction > self.relinearize_above and (
                self.relinearize_relative is None or expected is None
                or correction > self.relinearize_relative * expected()):
            self.relinearized_steps += 1
            return max(self.iterations, ADAPTIVE_ITERATIONS)
        return self.iterations

    def converged(self, decrement: float, done: int) -> bool:
        """Whether the iterations of an adaptive relinearization stop after ``done`` of them, the last
        step's decrement ``δᵀ P⁺⁻¹ δ`` being ``decrement`` (``converged_decrement``, CONVERGED_DECREMENT);
        fixed ``iterations`` never stop early."""
        if done < self.iterations:
            return False
        if decrement < self.converged_decrement:
            self.converged_early += 1
            return True
        return False

    # ------------------------------------------------------------------ algebra (subclasses)
    def init_prior(self, sigmas: np.ndarray, coupled: list | None = None, rows: list | None = None) -> None:
        """The prior centred on the starting values: square-root information ``diag(1/σ)`` plus the
        off-diagonal blocks ``coupled`` = ``[(rows, cols, B)]`` (the rest's coupling of ``b_g`` to ``T_g``,
        factors/rest_prior.py) and the extra rows ``rows`` = ``[(cols, J)]`` (the magnitude of gravity,
        factors/gravity_magnitude.py)."""
        raise NotImplementedError

    @staticmethod
    def prior_information_sqrt(sigmas: np.ndarray, coupled: list | None, rows: list | None = None) -> np.ndarray:
        """The upper-triangular square root of the prior's information: ``diag(1/σ)`` with the blocks of
        ``coupled`` added and the ``rows`` stacked below, triangularized by a QR (init_prior)."""
        L = np.diag(1.0 / np.asarray(sigmas, dtype=float))
        for r, c, B in coupled or []:
            L[np.ix_(r, c)] += B
        extra = []
        for cols, J in rows or []:
            row = np.zeros((J.shape[0], L.shape[1]))
            row[:, cols] = J
            extra.append(row)
        return sla.qr(np.vstack([L, *extra]), mode="r", check_finite=False)[0][: L.shape[1]]

    def augment(self, pre, k: int) -> None:
        raise NotImplementedError

    def diffuse(self, columns: np.ndarray, variances: np.ndarray) -> None:
        """A random-walk step of the state on ``columns``: ``x ← x + w``, ``w ~ N(0, diag(variances))``."""
        raise NotImplementedError

    def drift(self, effect_columns: np.ndarray, rate_columns: np.ndarray, dt: float) -> None:
        """A linear drift's step of the error state: ``δθ ← δθ + Δt δθ̇`` on ``effect_columns`` from
        ``rate_columns`` (the transition ``F = I + Δt E``; the means are moved by the caller)."""
        raise NotImplementedError

    def update(self, linearize) -> None:
        raise NotImplementedError

    def compose(self, V: np.ndarray, G: np.ndarray, W: np.ndarray) -> None:
        raise NotImplementedError

    def marginalize(self, columns: np.ndarray) -> None:
        raise NotImplementedError

    def covariance(self, columns: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def innovation_covariance(self, J: np.ndarray) -> np.ndarray:
        """``J P Jᵀ + I`` for whitened rows ``J``."""
        raise NotImplementedError

    def innovation_covariances(self, J: np.ndarray, n_rows: np.ndarray | None = None) -> np.ndarray:
        """``J_l P J_lᵀ + I`` of a stack ``J`` (L, R, n) of whitened rows (zero rows give identity blocks;
        ``n_rows``: landmark l's rows past ``n_rows[l]`` are such padding, when the caller knows it)."""
        return np.array([self.innovation_covariance(Jl) for Jl in J]).reshape(J.shape[0], J.shape[1], J.shape[1])

    # ------------------------------------------------------------------ loop
    def _initial_state(self) -> FilterState:
        model = self.model
        calib = model.calibration({n: model.initial_effect_value(n) for n in model.effects})
        init = initialize(self.init_mode, self.ds, calib, seed=self.init_seed, model=model)
        calib = init.start_calibration(model)  # effects the initializer measured (t_p) start the run and its schedules
        self.k0 = k = init.k0
        self.init_notes = list(init.notes) + init.prior_notes(self.model.effects, self.model.nominal.gravity)
        self.rest_steps = rest_steps(self.ds.images, init, calib.t_d)
        s = init.sigma
        st = FilterState()
        sig = []
        for key, val, sg in [(("theta_G",), init.R_G_R0, s["theta_G"]), (("p_G",), init.p_R0_G, s["p_G"]),
                             (("g",), init.g_R0, s["g"])]:
            st.add(key, val)
            sig += [sg] * 3
        for part in self.parts:  # the sensors' own blocks after the global state (composition leaves them unchanged)
            for key, value, sigma in part.start(init, calib):
                st.add(key, value)
                sig += list(np.broadcast_to(sigma, value.shape))
        for n in model.effects:
            st.add(("effect", n), init.effect_start(model, n))
            sig += [get_effect(n).prior_sigma] * get_effect(n).dim
        for n in model.drifts:  # a linear drift's rate, after the effects (composition leaves both unchanged)
            st.add(("effect_rate", n), np.zeros(get_effect(n).dim))
            sig += [get_effect(n).rate_prior_sigma] * get_effect(n).dim
        joint = init.information[0] if init.information is not None else ()
        for key, val, sg in [(("v", k), init.v_I0, s["v"]), (("b_g", k), init.b_g, s["b_g"]),
                             (("b_a", k), init.b_a, s["b_a"])]:
            st.add(key, val)
            sig += [sg] * 3
        self.state = st
        block_key = {"g": ("g",), "v": ("v", k), "b_g": ("b_g", k), "b_a": ("b_a", k)}
        rows = []
        if joint:  # a joint prior (the initializer in motion): its rows replace the blocks' σ
            cols = st.columns([block_key[b] for b in joint])
            sig = np.asarray(sig, dtype=float)
            sig[cols] = np.inf
            rows.append((cols, init.information[1]))
        coupled = []  # the rest measured b_g + T_g a, not b_g alone (factors/rest_prior.py)
        for n, J in init.coupling(calib, model.effects).items():
            if np.any(J != 0):
                coupled.append((st.columns([("b_g", k)]), st.columns([("effect", n)]), J / s["b_g"]))
        # with D_a estimated, the known |g| holds the metric scale (factors/gravity_magnitude.py)
        if holds_scale(model.effects):
            g_known = float(np.linalg.norm(model.nominal.gravity))
            st.values[("g",)] = combined_start(st.values[("g",)], s["g"], g_known)  # the combined prior's mean
            rows.append((st.columns([("g",)]), gravity_magnitude_residual(st.values[("g",)], g_known)[1]))
        self.init_prior(np.array(sig), coupled, rows)  # the prior is centred on the starting values
        return st

    def _landmark_tested(self, track, r: np.ndarray, d2: float, dof: int, accepted: bool, S: np.ndarray,
                         logdet: float | None = None) -> None:
        """Called with every landmark that reached the χ² gate: its whitened residual ``r`` (before
        λ is eliminated), its projected ``d²`` with ``dof``, the gate's verdict and the innovation
        covariance ``S`` (``logdet``: its log det, when the caller has it). Nothing here; the diagnosis records them (diagnosis/recording.py)."""

    def _measurement_tested(self, sensor: str, m, d2: float, dof: int, S: np.ndarray) -> None:
        """Called with every measurement ``m`` of an aiding sensor used: its innovation ``d²`` with
        ``dof`` and covariance ``S``. Nothing here; the diagnosis records them (diagnosis/recording.py)."""

    def _step(self, k: int) -> None:
        st, model = self.state, self.model
        pre = terms.preintegrate_step(st, model, self.ds, k)
        for part in self.parts:
            part.before_augment(k)
        if model.drifts:  # linearly drifting effects: θ ← θ + θ̇ Δt over the interval
            dt = (int(self.ds.images.t_ns[k]) - int(self.ds.images.t_ns[k - 1])) * 1e-9
            effect_cols = st.columns([("effect", n) for n in model.drifts])
            rate_cols = st.columns([("effect_rate", n) for n in model.drifts])
            self.drift(effect_cols, rate_cols, dt)
            for n in model.drifts:
                st.values[("effect", n)] = st.values[("effect", n)] + dt * st.values[("effect_rate", n)]
        if model.walks:  # drifting effects: their variance grows by density² Δt over the interval
            dt = (int(self.ds.images.t_ns[k]) - int(self.ds.images.t_ns[k - 1])) * 1e-9
            cols = st.columns([("effect", n) for n in model.walks])
            var = np.concatenate([np.full(get_effect(n).dim, model.walks[n] ** 2 * dt) for n in model.walks])
            self.diffuse(cols, var)
        terms.append_prediction(st, pre, k)
        self.augment(pre, k)
        rows = [(part, r) for part in self.parts if (r := part.rows(k)) is not None]
        sources = [r for _, r in rows]
        if k in self.rest_steps:  # at rest: the zero-velocity term (factors/zero_velocity.py)
            sources.append(ZeroVelocityRows(k))
            self.zero_velocity_steps += 1
        self.update(sources[0] if len(sources) == 1 else CombinedRows(*sources))
        for part, r in rows:
            part.after_update(r)
        V, G, W, _, _ = terms.compose(self.state, k)
        self.compose(V, G, W)
        keys = terms.keys_to_marginalize(self.state, k, self.window)
        cols = self.state.columns(keys)
        self.marginalize(cols)
        self.state.remove(keys)

    def _record(self, k: int) -> dict:
        st = self.state
        R_G, p_G = st.values[("theta_G",)], st.values[("p_G",)]
        names = self.model.effects
        cols = [st.columns([("theta_G",), ("p_G",)])] + [st.columns([("effect", n)]) for n in names]
        cov_all = self.covariance(np.concatenate(cols))  # one solve for the pose and every effect
        cov_GI = pose_covariance_in_G(R_G, p_G, cov_all[:6, :6])
        var = np.diag(cov_all)
        ends = np.cumsum([len(c) for c in cols])
        eff, sig = {}, {}
        for i, n in enumerate(names):
            eff[n] = st.values[("effect", n)].copy()
            sig[n] = np.sqrt(var[ends[i]:ends[i + 1]])
        t_d = self.model.calibration(eff).t_d
        return dict(t_ns=int(self.ds.images.t_ns[k] + round(t_d * 1e9)), R=R_G.copy(), p=-R_G @ p_G,
                    cov_theta=cov_GI[:3, :3], cov_p=cov_GI[3:, 3:], eff=eff, sig=sig,
                    **{part.name: part.record() for part in self.parts})

    def effect_rates(self) -> dict:
        """``{effect: {"rate": [...], "sigma": [...]}}`` of every linearly drifting effect at the end [unit/s]."""
        out = {}
        for n in self.model.drifts:
            cols = self.state.columns([("effect_rate", n)])
            sig = np.sqrt(np.clip(np.diag(self.covariance(cols)), 0.0, None))
            out[n] = {"rate": self.state.values[("effect_rate", n)].tolist(), "sigma": sig.tolist()}
        return out

    def run(self, progress: bool = False, max_steps: int | None = None) -> EstimatorResult:
        self._initial_state()
        n_img = len(self.ds.images)
        last = n_img if max_steps is None else min(n_img, self.k0 + 1 + max_steps)
        rows, times = [self._record(self.k0)], []
        for k in tqdm(range(self.k0 + 1, last), desc=self.name, unit="img", disable=None if progress else True):
            t0 = time.perf_counter()
            try:
                self._step(k)
            except ValueError as err:
                if "cover" in str(err):  # the IMU data end before this image
                    break
                raise
            times.append(time.perf_counter() - t0)
            rows.append(self._record(k))
        effects = self.model.effects
        by_term, res_rms, inn_rms, extra, skipped = {}, {}, {}, {}, {}
        for part in self.parts:
            out = part.result(rows)
            by_term[part.name] = out["chi2"]
            if out["residual_rms"] is not None:
                res_rms[part.name] = out["residual_rms"]
            if out["innovation_rms"] is not None:
                inn_rms[part.name] = out["innovation_rms"]
            extra.update(out["extra"])
            skipped.update(part.skipped)
        return EstimatorResult(
            estimator=self.name, model_effects=effects,
            t_ns=np.array([r["t_ns"] for r in rows], dtype=np.int64),
            R_GI=np.array([r["R"] for r in rows]), p_G_I=np.array([r["p"] for r in rows]),
            cov_theta=np.array([r["cov_theta"] for r in rows]), cov_p=np.array([r["cov_p"] for r in rows]),
            effects={n: np.array([r["eff"][n] for r in rows]) for n in effects},
            effect_sigmas={n: np.array([r["sig"][n] for r in rows]) for n in effects},
            chi2=sum(c for c, _ in by_term.values()), dof=sum(d for _, d in by_term.values()), chi2_by_term=by_term,
            ms_per_step=1e3 * float(np.mean(times)) if times else float("nan"), skipped=skipped,
            residual_rms=res_rms, innovation_rms=inn_rms, extra=extra | timebase.record(self.ds) | {"first_image": self.k0, "effect_rates": self.effect_rates(),
                                                                         "relinearized_steps": self.relinearized_steps, "converged_early": self.converged_early,
                                                                         "zero_velocity_steps": self.zero_velocity_steps,
                                                                         "init_notes": self.init_notes})


class ZeroVelocityRows:
    """The zero-velocity term of a step at rest as rows over the state (factors/zero_velocity.py)."""

    def __init__(self, k: int):
        self.k = k

    def __call__(self, state: FilterState) -> list[tuple[np.ndarray, np.ndarray]]:
        from factors.zero_velocity import zero_velocity_residual

        r, J = zero_velocity_residual(state.values[("v", self.k)])
        return [(r, state.scatter(3, {("v", self.k): J}))]


class CombinedRows:
    """Several row sources of one update (the sensors' parts, zero velocity) as one ``linearize(state)``."""

    def __init__(self, *parts):
        self.parts = parts

    def __call__(self, state: FilterState) -> list[tuple[np.ndarray, np.ndarray]]:
        return [row for part in self.parts for row in part(state)]
