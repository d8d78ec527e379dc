"""The oracle (issue 3): a fixed-lag smoother (GTSAM's Levenberg-Marquardt and elimination,
:mod:`.fixed_lag`, which unlike ``gtsam.BatchFixedLagSmoother`` relinearizes every variable) over
the robocentric variables of the last ``window`` images, on the terms of ``factors`` (IMU, inverse-depth camera with λ kept as a
variable, priors), with composition as a tight factor between per-step global states (the
smoother keeps one global state per image; R-VIO2's filter composes in place instead).
It relinearizes the whole window at every step (Levenberg-Marquardt to convergence)."""
from __future__ import annotations

import time

import gtsam
import numpy as np
from scipy.stats import chi2 as chi2_dist
from tqdm import tqdm

from factors import gtsam_factors as gf
from factors.camera_term import LandmarkRejected, landmark_residual, triangulate_landmark
from factors.composition import compose_global
from factors.effects import get_effect
from factors.imu_term import IMU_EFFECTS, preintegrate
from factors.row_motion import chain_row_rotations, row_rotation
from factors.camera_term import CAMERA_EFFECTS

from ..estimator.initialization import initialize
from ..estimator.model import Model
from ..estimator.result import EstimatorResult, pose_covariance_in_G
from ..estimator.schedule import landmark_schedule, rest_steps, rolling_shutter_delay, trim_track_ends
from .fixed_lag import FixedLagSmoother
from .marginals import WindowMarginals
from ..types import Dataset
from . import keys as K

COMPOSITION_SIGMA = (1e-5, 1e-5, 1e-4)  # composition as an equality up to (rad, m, m/s²); a tighter gravity
# block against the weak prior on gravity at rest makes GTSAM's Cholesky (Marginals) indeterminate
CHI2_GATE = 0.999  # landmarks whose triangulated residual exceeds this χ² quantile are rejected
ROBUST_GATE = 0.95  # the filter's gate (filter/driver.py GATE_PROBABILITY): the Huber loss of a camera factor
# is quadratic up to this χ²(2M − 3) quantile of its whitened norm, so both estimators weigh the same inliers
# fully; beyond it the landmark is down-weighted, scored as a robust outlier and left out of χ²
ROBUST_LOSS = True  # False: plain Gaussian camera factors (tests of the analytic Jacobians against GTSAM's)
INVERSE_DEPTH_PRIOR_SIGMA = 1.0  # 1/m: a weak prior on each landmark's ρ keeps a landmark without
# parallax (at rest, the estimated drift fakes a baseline) from making the window's system singular;
# it is a regularizer, not a measurement, and is left out of χ² (its information is ≪ the data's).


SKIP_REASONS = ("single_observation", "behind_camera", "small_parallax", "non_finite", "not_converged",
                "chi2_gate", "outside_window", "track_end_outlier", "robust_outlier")


def skip_reason(err: LandmarkRejected) -> str:
    """The summary.json counter a rejected landmark goes to."""
    text = str(err)
    for word, key in (("parallax", "small_parallax"), ("behind", "behind_camera"), ("observation", "single_observation"),
                      ("non-finite", "non_finite"), ("undistorted", "non_finite")):
        if word in text:
            return key
    return "not_converged"


class OracleSmoother:
    """Fixed-lag smoother on one data set with one model. ``run()`` returns an EstimatorResult."""

    def __init__(self, dataset: Dataset, model: Model, window: int = 15, init: str = "rest",
                 lm_iterations: int = 10, init_seed: int = 0):
        from ..estimator.steps import position_schedule, with_steps

        dataset = with_steps(dataset)  # IMU + position only: one step per position measurement
        self.ds, self.model, self.window = dataset, model, window
        self.init_mode, self.init_seed = init, init_seed
        self.use_position = dataset.position is not None and "position" in model.sensors
        c0 = model.calibration({n: model.initial_effect_value(n) for n in model.effects})
        self.positions = position_schedule(dataset, c0.t_p, c0.t_d) if self.use_position else {}
        self.schedule = landmark_schedule(dataset.tracks, dataset.images, window, rolling_shutter_delay(model))
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(lm_iterations)
        params.setRelativeErrorTol(1e-6)
        params.setAbsoluteErrorTol(1e-9)
        dt = float(np.median(np.diff(dataset.images.t_ns))) * 1e-9
        self.lag = (window - 1) * dt + 0.5 * dt
        self.smoother = FixedLagSmoother(self.lag, params)
        self.skipped = {k: 0 for k in SKIP_REASONS}
        self.row_rotations: dict = {}  # image k -> factors.row_motion.RowRotation of k−1 → k (rolling shutter)
        self.key_time: dict[int, float] = {}
        self.pending: list[tuple[str, gtsam.NonlinearFactor]] = []  # factors not yet scored
        self.chi2_terms: list[tuple[str, float, int]] = []  # (term, χ², dim) of each factor, frozen
        self.chi2_times: list[float] = []  # the time [s] of each scored factor's oldest variable
        self.chi2_keys: set[int] = set()
        self.n_landmarks = 0
        self.zero_velocity_steps = 0
        self.qr_marginal_steps = 0  # steps whose covariance came from the QR fallback (smoother/marginals.py)

    # ------------------------------------------------------------------ helpers
    def _effect_values(self, est: gtsam.Values) -> dict[str, np.ndarray]:
        return {n: est.atVector(K.effect(n)) for n in self.model.effects}

    def _time(self, k: int) -> float:
        return (self.ds.images.t_ns[k] - self.ds.images.t_ns[self.k0]) * 1e-9

    def _add(self, graph, kind, factor):
        graph.add(factor)
        if kind not in ("composition", "regularizer", "zero_velocity"):  # equality / not data / pseudo-measurement
            self.pending.append((kind, factor))

    # ------------------------------------------------------------------ initialization
    def _initialize(self):
        calib = self.model.calibration({n: self.model.initial_effect_value(n) for n in self.model.effects})
        init = initialize(self.init_mode, self.ds, calib, seed=self.init_seed)
        self.k0 = k = init.k0
        self.init_notes = list(init.notes)
        self.rest_steps = rest_steps(self.ds.images, init, calib.t_d)
        s = init.sigma
        values, graph, stamps = gtsam.Values(), gtsam.NonlinearFactorGraph(), {}
        blocks = [(K.R_G(k), gf.ROT, init.R_G_R0, s["theta_G"]), (K.p_G(k), gf.VEC, init.p_R0_G, s["p_G"]),
                  (K.g(k), gf.VEC, init.g_R0, s["g"]), (K.v(k), gf.VEC, init.v_I0, s["v"]),
                  (K.b_g(k), gf.VEC, init.b_g, s["b_g"]), (K.b_a(k), gf.VEC, init.b_a, s["b_a"])]
        for name in self.model.effects:
            blocks.append((K.effect(name), gf.VEC, self.model.initial_effect_value(name), get_effect(name).prior_sigma))
        if self.use_position:  # T_WG, with its own σ per component
            from ..estimator.steps import initialize_position_frame

            frame, fsig = initialize_position_frame(self.ds, init, calib)
            values.insert(K.position_frame(), np.asarray(frame, dtype=float))
            stamps[K.position_frame()] = 0.0
            self._add(graph, "prior", gf.prior_factor(np.diag(1.0 / np.asarray(fsig)), np.zeros(4),
                                                      [K.position_frame()], [gf.VEC], [np.asarray(frame, dtype=float)]))
        for key, kind, mean, sigma in blocks:
            values.insert(key, gtsam.Rot3(mean) if kind == gf.ROT else np.asarray(mean, dtype=float))
            stamps[key] = 0.0
        for key, kind, mean, sigma in blocks:  # the prior is centred on the starting values, as the filter's
            self._add(graph, "prior", gf.diagonal_prior([key], [kind], [mean], [sigma]))
        self._update(graph, values, stamps)

    def _update(self, graph, values, stamps):
        self.key_time.update(stamps)
        self.smoother.update(graph, values, stamps)

    # ------------------------------------------------------------------ one step
    def _step(self, k: int, est: gtsam.Values):
        ds, model = self.ds, self.model
        graph, values, stamps = gtsam.NonlinearFactorGraph(), gtsam.Values(), {}
        eff = self._effect_values(est)
        calib = model.calibration(eff)
        b_g0, b_a0 = est.atVector(K.b_g(k - 1)), est.atVector(K.b_a(k - 1))
        pre = preintegrate(ds.imu.t_ns, ds.imu.gyro, ds.imu.accel, int(ds.images.t_ns[k - 1]),
                           int(ds.images.t_ns[k]), calib, model.nominal, b_g0, b_a0, model.imu_noise,
                           effects=model.effects_of(IMU_EFFECTS))
        if rolling_shutter_delay(model):  # the gyro's rotation inside the interval, for the row poses
            self.row_rotations[k] = row_rotation(ds.imu.t_ns, ds.imu.gyro, ds.imu.accel, int(ds.images.t_ns[k - 1]),
                                                 int(ds.images.t_ns[k]), calib, b_g0, b_a0)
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
        imu_eff = {n: K.effect(n) for n in model.effects_of(IMU_EFFECTS)}
        self._add(graph, "imu", gf.imu_factor(pre, imu_keys, imu_eff))
        self._add(graph, "composition", gf.composition_factor((K.R_G(k - 1), K.p_G(k - 1), K.g(k - 1)),
                                                              (K.R_rel(k), K.p_rel(k)), (K.R_G(k), K.p_G(k), K.g(k)),
                                                              COMPOSITION_SIGMA))
        if k in self.rest_steps:  # at rest: the zero-velocity term (factors/zero_velocity.py)
            from factors.zero_velocity import ZERO_VELOCITY_SIGMA

            self._add(graph, "zero_velocity", gf.diagonal_prior([K.v(k)], [gf.VEC], [np.zeros(3)], [ZERO_VELOCITY_SIGMA]))
            self.zero_velocity_steps += 1
        for key in (K.effect(n) for n in model.effects):
            stamps[key] = t  # calibration never leaves the window
        if self.use_position:
            from factors.position_term import POSITION_EFFECTS

            stamps[K.position_frame()] = t  # nor does the position sensor's frame
            imu = (ds.imu.t_ns, ds.imu.gyro, ds.imu.accel)
            pkeys = {"R_G": K.R_G(k), "p_G": K.p_G(k), "g": K.g(k), "v": K.v(k), "b_g": K.b_g(k), "b_a": K.b_a(k),
                     "frame": K.position_frame()}
            peff = {n: K.effect(n) for n in model.effects_of(POSITION_EFFECTS)}
            for meas in self.positions.get(k, []):
                self._add(graph, "position", gf.position_factor(meas, imu, pkeys, peff, model))
        # landmarks whose tracks end (or fill the window) at image k
        merged = gtsam.Values(est)
        merged.insert(values)
        for track in self.schedule.get(k, []):
            self._add_landmark(track, k, merged, calib, graph, values, stamps, t)
        self._update(graph, values, stamps)

    def _add_landmark(self, track, k, est, calib, graph, values, stamps, t):
        model = self.model
        if len(track.images) < 2:
            self.skipped["single_observation"] += 1
            return
        if track.images[0] < self.k0:
            self.skipped["outside_window"] += 1
            return
        tri = {}

        def whitened(trk):  # λ triangulated at the current window, then the whitened residual
            chain = trk.chain
            R_rel = np.array([est.atRot3(K.R_rel(i)).matrix() for i in chain[1:]])
            p_rel = np.array([est.atVector(K.p_rel(i)) for i in chain[1:]])
            frame_dt = np.diff(self.ds.images.t_ns[chain]) * 1e-9
            frames = trk.images - trk.images[0]
            rows = chain_row_rotations(self.row_rotations, chain)
            lam = triangulate_landmark(trk.uv, frames, R_rel, p_rel, calib, model.pixel_noise, frame_dt=frame_dt,
                                       row_rotations=rows)
            r = landmark_residual(trk.uv, frames, R_rel, p_rel, lam, calib, model.nominal, model.pixel_noise,
                                  frame_dt=frame_dt, jacobians=False, row_rotations=rows)
            tri.update(lam=lam, frame_dt=frame_dt, rows=rows, r=r)
            return r

        try:
            track, dropped = trim_track_ends(track, whitened)
            self.skipped["track_end_outlier"] += dropped
            r = tri["r"]  # trim_track_ends evaluates the returned track last
        except LandmarkRejected as err:
            self.skipped[skip_reason(err)] += 1
            return
        idx, chain = track.images, track.chain
        lam, frame_dt, rows = tri["lam"], tri["frame_dt"], tri["rows"]
        from scipy.stats import chi2

        if r @ r > chi2.ppf(CHI2_GATE, max(2 * len(idx) - 3, 1)):
            self.skipped["chi2_gate"] += 1
            return
        j = self.n_landmarks
        self.n_landmarks += 1
        values.insert(K.lam(j), np.asarray(lam, dtype=float))
        stamps[K.lam(j)] = t
        rel_keys = [(K.R_rel(i), K.p_rel(i)) for i in chain[1:]]
        cam_eff = {n: K.effect(n) for n in model.effects_of(CAMERA_EFFECTS)}
        huber_k = float(np.sqrt(chi2_dist.ppf(ROBUST_GATE, max(2 * len(idx) - 3, 1)))) if ROBUST_LOSS else None
        self._add(graph, "camera", gf.camera_factor(track, frame_dt, rel_keys, K.lam(j), cam_eff, model,
                                                    row_rotations=rows, huber_k=huber_k))
        R = np.zeros((1, 3))
        R[0, 2] = 1.0 / INVERSE_DEPTH_PRIOR_SIGMA
        self._add(graph, "regularizer", gf.prior_factor(R, np.zeros(1), [K.lam(j)], [gf.VEC], [np.asarray(lam, float)]))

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
            eff[n] = est.atVector(K.effect(n))
            sig[n] = np.sqrt(np.diag(marg.marginal(K.effect(n))))
        self.qr_marginal_steps += int(marg.used_fallback)
        t_d = self.model.calibration(eff).t_d
        frame = est.atVector(K.position_frame()).copy() if self.use_position else None
        return dict(t_ns=int(self.ds.images.t_ns[k] + round(t_d * 1e9)), R=R_G, p=-R_G @ p_G,
                    cov_theta=cov_GI[:3, :3], cov_p=cov_GI[3:, 3:], eff=eff, sig=sig, frame=frame)

    def _score_leaving(self, est: gtsam.Values, cutoff: float):
        """χ² of each factor at the last estimate in which all its variables are still jointly
        estimated: the factors whose oldest variable is marginalized at the next update."""
        keep = []
        for kind, f in self.pending:
            if min(self.key_time[key] for key in f.keys()) < cutoff:
                if kind == "camera":  # robust: its χ² is the unweighted one, beyond the Huber knee an outlier
                    r = np.asarray(f.unwhitenedError(est), dtype=float)
                    if r @ r > chi2_dist.ppf(ROBUST_GATE, max(f.dim() - 3, 1)):
                        self.skipped["robust_outlier"] += 1
                        continue
                    self.chi2_terms.append((kind, float(r @ r), f.dim()))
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
                           "dim": np.array([d for _, _, d in self.chi2_terms], dtype=int)}
        residual_rms, extra = {}, {}  # isotropic terms: σ √(χ²/dim) is the RMS residual in the term's units
        for term, sigma in (("camera", self.model.pixel_noise), ("position", self.model.position_noise)):
            if by_term.get(term, (0, 0))[1]:
                residual_rms[term] = float(sigma * np.sqrt(by_term[term][0] / by_term[term][1]))
        if self.use_position:
            est = self.smoother.calculateEstimate()
            marg = WindowMarginals(self.smoother.getFactors(), est)
            extra["position_frame"] = {"value": est.atVector(K.position_frame()).tolist(),
                                       "sigma": np.sqrt(np.diag(marg.marginal(K.position_frame()))).tolist(),
                                       "meaning": "T_WG: z_W = R_z(psi) z_G + t, [psi (rad), t_x, t_y, t_z (m)]"}
            extra["position_frame_per_step"] = np.array([r["frame"] for r in rows])  # T_WG at each recorded step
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
            skipped=dict(self.skipped), residual_rms=residual_rms, extra=extra | {"chi2_terms": terms_over_time})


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
        n_var += get_effect(EFFECT_NAMES[idx]).dim if ch == "e" else 4 if ch == "y" else 3
    return total, sum(d for _, _, d in terms) - n_var, by


def run_smoother(dataset: Dataset, model: Model, window: int = 15, init: str = "rest", progress=False,
                 max_steps=None) -> EstimatorResult:
    """Run the oracle on a data set."""
    return OracleSmoother(dataset, model, window, init).run(progress=progress, max_steps=max_steps)
