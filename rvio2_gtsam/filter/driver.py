"""The robocentric filter loop shared by the square-root filter (R-VIO2) and the covariance
EKF (R-VIO): per image, preintegrate and append the new relative pose, update with the IMU
term (the EKF: propagate) and the landmarks whose tracks end, compose, marginalize, record.
Subclasses supply the algebra in information or covariance form."""
from __future__ import annotations

import time
from functools import lru_cache

import numpy as np
from scipy.stats import chi2
from tqdm import tqdm

from factors.camera_model import undistort
from factors.camera_term import LandmarkRejected
from factors.effects import get_effect
from factors.position_term import PositionOutsideImu

from ..estimator.initialization import initialize
from ..estimator.model import Model
from ..estimator.result import EstimatorResult, pose_covariance_in_G
from ..estimator.schedule import landmark_schedule, rest_steps, rolling_shutter_delay, trim_track_ends
from ..smoother.oracle import SKIP_REASONS, skip_reason
from ..types import Dataset
from . import terms
from .state import FilterState


GATE_PROBABILITY = 0.95  # χ² test of each landmark's projected innovation (R-VIO2's implementation)
NO_CAMERA_WINDOW = 2  # relative poses kept without a camera (no term reaches older ones)


@lru_cache(maxsize=None)
def _gate(dof: int) -> float:
    """The χ² gate of a landmark with ``dof`` residuals (``GATE_PROBABILITY`` quantile)."""
    return float(chi2.ppf(GATE_PROBABILITY, dof))



def _whiten(S: np.ndarray, r: np.ndarray) -> np.ndarray:
    """``L⁻¹ r`` with ``S = L Lᵀ`` (Cholesky): the innovation in units of its predicted σ."""
    from scipy.linalg import cho_factor, solve_triangular

    L, _ = cho_factor(S, lower=True, check_finite=False)
    return solve_triangular(L, r, lower=True, check_finite=False)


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


class RobocentricFilter:
    """Common driver; ``name`` is reported in summary.json."""

    name = "filter"

    def __init__(self, dataset: Dataset, model: Model, window: int = 15, init: str = "rest",
                 iterations: int = 0, dtype=np.float64, max_features: int | None = None, init_seed: int = 0,
                 relinearize_above: float | None = RELINEARIZE_ABOVE):
        from ..estimator.steps import position_schedule, with_steps

        dataset = with_steps(dataset)  # IMU + position only: one step per position measurement
        self.ds, self.model, self.window = dataset, model, window
        self.init_seed = init_seed
        self.init_mode, self.iterations, self.dtype = init, int(iterations), np.dtype(dtype)
        self.relinearize_above = None if relinearize_above is None else float(relinearize_above)
        self.relinearized_steps = 0  # steps at which the adaptive rule iterated
        self.schedule = landmark_schedule(dataset.tracks, dataset.images, window, rolling_shutter_delay(model))
        self.max_features = max_features
        self.skipped = {k: 0 for k in SKIP_REASONS}
        self.row_rotations: dict = {}  # image k -> factors.row_motion.RowRotation of k−1 → k (rolling shutter)
        self.nis, self.nis_dof = 0.0, 0
        # the position sensor (docs/adding_a_sensor.md): measurements per step, innovations, residuals
        self.use_position = dataset.position is not None and "position" in model.sensors
        c0 = model.calibration({n: model.initial_effect_value(n) for n in model.effects})
        self.positions = position_schedule(dataset, c0.t_p, c0.t_d) if self.use_position else {}
        if len(dataset.tracks) == 0:  # no term touches an older relative pose: marginalizing it at once is exact
            self.window = min(self.window, NO_CAMERA_WINDOW)
        self.pos_nis, self.pos_dof = 0.0, 0
        self.pos_innovation: list[np.ndarray] = []  # ẑ − z [m] at the prediction
        self.pos_residual: list[np.ndarray] = []  # ẑ − z [m] at the updated state
        self.pos_t_ns: list[int] = []
        self.cam_sq, self.cam_n = 0.0, 0  # pixel residuals of the accepted landmarks at the prediction
        self.innovations: list[np.ndarray] = []  # whitened projected innovation of every gated landmark
        self.innovation_accepted: list[bool] = []  # its gate verdict (estimator/noise.py measures σ from both)
        self.pixel_residuals: list[np.ndarray] = []  # its pixel residuals [px] at λ, dof-corrected (estimator/noise.py)
        self.skipped["position_outside_imu"] = 0
        self.zero_velocity_steps = 0

    def iterations_after(self, correction: float) -> int:
        """Relinearizations of this update: ``iterations``, or ADAPTIVE_ITERATIONS when the first
        correction ``δxᵀ P⁻¹ δx`` exceeds ``relinearize_above`` (None: never)."""
        if self.relinearize_above is not None and correction > self.relinearize_above:
            self.relinearized_steps += 1
            return max(self.iterations, ADAPTIVE_ITERATIONS)
        return self.iterations

    # ------------------------------------------------------------------ algebra (subclasses)
    def init_prior(self, sigmas: np.ndarray) -> None:
        raise NotImplementedError

    def augment(self, pre, k: int) -> None:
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

    # ------------------------------------------------------------------ loop
    def _initial_state(self) -> FilterState:
        model = self.model
        calib = model.calibration({n: model.initial_effect_value(n) for n in model.effects})
        init = initialize(self.init_mode, self.ds, calib, seed=self.init_seed)
        self.k0 = k = init.k0
        self.init_notes = list(init.notes)
        self.rest_steps = rest_steps(self.ds.images, init, calib.t_d)
        s = init.sigma
        st = FilterState()
        sig = []
        for key, val, sg in [(("theta_G",), init.R_G_R0, s["theta_G"]), (("p_G",), init.p_R0_G, s["p_G"]),
                             (("g",), init.g_R0, s["g"])]:
            st.add(key, val)
            sig += [sg] * 3
        if self.use_position:  # T_WG after the global state (composition leaves it unchanged)
            from ..estimator.steps import initialize_position_frame

            frame, fsig = initialize_position_frame(self.ds, init, calib)
            st.add(terms.POSITION_FRAME, frame)
            sig += list(fsig)
        for n in model.effects:
            st.add(("effect", n), model.initial_effect_value(n))
            sig += [get_effect(n).prior_sigma] * get_effect(n).dim
        for key, val, sg in [(("v", k), init.v_I0, s["v"]), (("b_g", k), init.b_g, s["b_g"]),
                             (("b_a", k), init.b_a, s["b_a"])]:
            st.add(key, val)
            sig += [sg] * 3
        self.state = st
        self.init_prior(np.array(sig))  # the prior is centred on the starting values
        return st

    def _landmark_linearizer(self, tracks) -> "LandmarkBatch":
        """The landmarks of this step that pass triangulation and the gate, as rows at any state."""
        batch = LandmarkBatch(self.state, self.model, self.ds.images.t_ns, self.row_rotations)
        usable = []
        for track in tracks:
            if len(track.images) < 2:
                self.skipped["single_observation"] += 1
            elif track.images[0] < self.state.window_frames()[0]:
                self.skipped["outside_window"] += 1
            else:
                usable.append(track)
        if not usable:
            return batch
        # one undistortion of every pixel of the step (the rays that start each triangulation)
        x_n = undistort(terms.current_calibration(self.state, self.model).camera,
                        np.concatenate([t.uv for t in usable]))
        splits = np.cumsum([len(t.uv) for t in usable])[:-1]
        for track, x_track in zip(usable, np.split(x_n, splits)):
            rows = {}

            def whitened(t, x=x_track, full=len(track.images)):
                rows["out"] = terms.landmark_rows(self.state, self.model, t, self.ds.images.t_ns,
                                                  row_rotations=self.row_rotations,
                                                  x_n=x if len(t.images) == full else None)
                return rows["out"][3]

            try:
                track, dropped = trim_track_ends(track, whitened)
                self.skipped["track_end_outlier"] += dropped
                r2, J2, lam, r, *_ = rows["out"]
            except LandmarkRejected as err:
                self.skipped[skip_reason(err)] += 1
                continue
            if len(r2) == 0:
                continue
            S = self.innovation_covariance(J2)
            w = _whiten(S, r2)  # S^{-1/2} r₂: N(0, I) when the model is right
            d2 = float(w @ w)
            accepted = d2 <= _gate(len(r2))
            self.innovations.append(w)
            self.innovation_accepted.append(accepted)
            m2 = len(r)  # 2M pixel residuals at the triangulated λ: E r² = σ² (2M − 3)/(2M) per coordinate
            self.pixel_residuals.append(r * self.model.pixel_noise * np.sqrt(m2 / max(m2 - 3, 1)))
            self._landmark_tested(track, r, d2, len(r2), accepted, S)
            if not accepted:
                self.skipped["chi2_gate"] += 1
                continue
            self.nis += d2
            self.nis_dof += len(r2)
            self.cam_sq += float(np.sum((r * self.model.pixel_noise) ** 2))
            self.cam_n += len(r)
            batch.accepted.append((track, lam, r2, J2))
        return batch

    def _landmark_tested(self, track, r: np.ndarray, d2: float, dof: int, accepted: bool, S: np.ndarray) -> None:
        """Called with every landmark that reached the χ² gate: its whitened residual ``r`` (before
        λ is eliminated), its projected ``d²`` with ``dof``, the gate's verdict and the innovation
        covariance ``S``. Nothing here; the diagnosis records them (diagnosis/recording.py)."""

    def _position_tested(self, m, d2: float, dof: int, S: np.ndarray) -> None:
        """Called with every position measurement ``m`` used: its innovation ``d²`` with ``dof`` and
        covariance ``S``. Nothing here; the diagnosis records them (diagnosis/recording.py)."""

    def _step(self, k: int) -> None:
        st, model = self.state, self.model
        pre = terms.preintegrate_step(st, model, self.ds, k)
        rows = terms.row_rotation_step(st, model, self.ds, k)
        if rows is not None:
            self.row_rotations[k] = rows
            self.row_rotations.pop(k - 2 * self.window - 2, None)  # long out of every track's chain
        terms.append_prediction(st, pre, k)
        self.augment(pre, k)
        tracks = self.schedule.get(k, [])
        if self.max_features is not None:
            tracks = tracks[: self.max_features]
        batch = self._landmark_linearizer(tracks)
        positions = self._position_linearizer(k)
        parts = [batch] + ([positions] if positions is not None else [])
        if k in self.rest_steps:  # at rest: the zero-velocity term (factors/zero_velocity.py)
            parts.append(ZeroVelocityRows(k))
            self.zero_velocity_steps += 1
        self.update(parts[0] if len(parts) == 1 else CombinedRows(*parts))
        if positions is not None:
            self._position_posterior(positions)
        V, G, W, _, _ = terms.compose(self.state, k)
        self.compose(V, G, W)
        keys = terms.keys_to_marginalize(self.state, k, self.window)
        cols = self.state.columns(keys)
        self.marginalize(cols)
        self.state.remove(keys)

    def _position_linearizer(self, k: int) -> "PositionBatch | None":
        """The position measurements of step k as rows; their innovation χ² (never gated)."""
        meas = self.positions.get(k, []) if self.use_position and k > self.k0 else []
        if not meas:
            return None
        batch = PositionBatch(self.state, self.model, self.ds, k)
        for m in meas:
            try:
                r, J = terms.position_rows(self.state, self.model, self.ds, m, k)
            except PositionOutsideImu:
                self.skipped["position_outside_imu"] += 1
                continue
            S = self.innovation_covariance(J)
            d2 = float(r @ np.linalg.solve(S, r))
            self._position_tested(m, d2, len(r), S)
            self.pos_nis += d2
            self.pos_dof += len(r)
            self.pos_innovation.append(r * self.model.position_noise)
            batch.accepted.append((m, r, J))
        return batch if batch.accepted else None

    def _position_posterior(self, batch: "PositionBatch") -> None:
        for m, _, _ in batch.accepted:
            try:
                r, _ = terms.position_rows(self.state, self.model, self.ds, m, batch.k, whitened=False)
            except PositionOutsideImu:
                continue
            self.pos_residual.append(r)
            self.pos_t_ns.append(int(m.t_ns))

    def _residual_summary(self) -> tuple[dict, dict]:
        """``residual_rms`` (at the updated state) and ``innovation_rms`` (at the prediction) per term, in
        the term's units: RMS over the residual's coordinates (px; m)."""
        rms = lambda a: float(np.sqrt(np.mean(np.square(a)))) if len(a) else None  # noqa: E731
        res, inn = {}, {}
        if self.cam_n:
            inn["camera"] = float(np.sqrt(self.cam_sq / self.cam_n))
        if self.pos_residual:
            res["position"] = rms(np.array(self.pos_residual))
            inn["position"] = rms(np.array(self.pos_innovation))
        return res, inn

    def _record(self, k: int) -> dict:
        st = self.state
        R_G, p_G = st.values[("theta_G",)], st.values[("p_G",)]
        cov = self.covariance(st.columns([("theta_G",), ("p_G",)]))
        cov_GI = pose_covariance_in_G(R_G, p_G, cov)
        eff, sig = {}, {}
        for n in self.model.effects:
            eff[n] = st.values[("effect", n)].copy()
            sig[n] = np.sqrt(np.diag(self.covariance(st.columns([("effect", n)]))))
        t_d = self.model.calibration(eff).t_d
        frame = st.values[terms.POSITION_FRAME].copy() if self.use_position else None
        return dict(t_ns=int(self.ds.images.t_ns[k] + round(t_d * 1e9)), R=R_G.copy(), p=-R_G @ p_G,
                    cov_theta=cov_GI[:3, :3], cov_p=cov_GI[3:, 3:], eff=eff, sig=sig, frame=frame)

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
        by_term = {"camera": (self.nis, self.nis_dof)}
        if self.use_position:
            by_term["position"] = (self.pos_nis, self.pos_dof)
        res_rms, inn_rms = self._residual_summary()
        extra = {}
        if self.use_position:
            cov = self.covariance(self.state.columns([terms.POSITION_FRAME]))
            extra["position_frame"] = {"value": self.state.values[terms.POSITION_FRAME].tolist(),
                                       "sigma": np.sqrt(np.diag(cov)).tolist(),
                                       "meaning": "T_WG: z_W = R_z(psi) z_G + t, [psi (rad), t_x, t_y, t_z (m)]"}
            extra["position_frame_per_step"] = np.array([r["frame"] for r in rows])  # T_WG at each recorded step
            extra["position_residuals"] = {"t_ns": np.array(self.pos_t_ns, dtype=np.int64),
                                           "residual_m": np.array(self.pos_residual).reshape(-1, 3),
                                           "innovation_m": np.array(self.pos_innovation).reshape(-1, 3)}
        if self.innovations:
            extra["camera_innovations"] = {"whitened": np.concatenate(self.innovations),
                                           "accepted": np.array(self.innovation_accepted, dtype=bool),
                                           "pixel_residual_px": np.concatenate(self.pixel_residuals),
                                           "pixel_residual_len": np.array([len(x) for x in self.pixel_residuals])}
        return EstimatorResult(
            estimator=self.name, model_effects=effects,
            t_ns=np.array([r["t_ns"] for r in rows], dtype=np.int64),
            R_GI=np.array([r["R"] for r in rows]), p_G_I=np.array([r["p"] for r in rows]),
            cov_theta=np.array([r["cov_theta"] for r in rows]), cov_p=np.array([r["cov_p"] for r in rows]),
            effects={n: np.array([r["eff"][n] for r in rows]) for n in effects},
            effect_sigmas={n: np.array([r["sig"][n] for r in rows]) for n in effects},
            chi2=self.nis + self.pos_nis, dof=self.nis_dof + self.pos_dof, chi2_by_term=by_term,
            ms_per_step=1e3 * float(np.mean(times)) if times else float("nan"), skipped=dict(self.skipped),
            residual_rms=res_rms, innovation_rms=inn_rms, extra=extra | {"relinearized_steps": self.relinearized_steps, "zero_velocity_steps": self.zero_velocity_steps,
                                                                         "init_notes": self.init_notes})


class LandmarkBatch:
    """The landmarks accepted at one step; called with a state it returns their projected rows
    ``[(r2, J2)]``: those computed at the origin state, or re-linearized (λ re-triangulated) at
    another (the iterations of the update)."""

    def __init__(self, origin: FilterState, model: Model, image_t_ns: np.ndarray, row_rotations=None):
        self.origin, self.model, self.image_t_ns = origin, model, image_t_ns
        self.row_rotations = row_rotations
        self.accepted: list[tuple] = []  # (track, λ, r2, J2) at the origin

    def __call__(self, state: FilterState) -> list[tuple[np.ndarray, np.ndarray]]:
        if state is self.origin:
            return [(r2, J2) for _, _, r2, J2 in self.accepted]
        rows = []
        for track, _, _, _ in self.accepted:
            try:
                r2, J2, *_ = terms.landmark_rows(state, self.model, track, self.image_t_ns,
                                                 row_rotations=self.row_rotations)
            except LandmarkRejected:
                continue
            rows.append((r2, J2))
        return rows


class PositionBatch:
    """The position measurements accepted at one step: rows at the origin state, or re-linearized
    at another (the iterations of the update)."""

    def __init__(self, origin: FilterState, model: Model, dataset, k: int):
        self.origin, self.model, self.ds, self.k = origin, model, dataset, k
        self.accepted: list[tuple] = []  # (measurement, r, J) at the origin

    def __call__(self, state: FilterState) -> list[tuple[np.ndarray, np.ndarray]]:
        if state is self.origin:
            return [(r, J) for _, r, J in self.accepted]
        rows = []
        for m, _, _ in self.accepted:
            try:
                rows.append(terms.position_rows(state, self.model, self.ds, m, self.k))
            except PositionOutsideImu:
                continue
        return rows


class ZeroVelocityRows:
    """The zero-velocity term of a step at rest as rows over the state (factors/zero_velocity.py)."""

    def __init__(self, k: int):
        self.k = k

    def __call__(self, state: FilterState) -> list[tuple[np.ndarray, np.ndarray]]:
        from factors.zero_velocity import zero_velocity_residual

        r, J = zero_velocity_residual(state.values[("v", self.k)])
        return [(r, state.scatter(3, {("v", self.k): J}))]


class CombinedRows:
    """Several row sources of one update (landmarks, positions) as one ``linearize(state)``."""

    def __init__(self, *parts):
        self.parts = parts

    def __call__(self, state: FilterState) -> list[tuple[np.ndarray, np.ndarray]]:
        return [row for part in self.parts for row in part(state)]
