"""A square-root filter run that also records what the diagnosis looks at.

:class:`RecordingFilter` is R-VIO2's square-root filter (``rvio2_gtsam.filter.srf``) unchanged
in its estimate; it additionally keeps, for every landmark that reaches the update:

- its innovation ``d² = r₂ᵀ S⁻¹ r₂`` with ``r₂`` the nullspace-projected residual and ``S`` its
  predicted covariance, and whether the χ² gate (95 %) accepted it. The filter's own χ²/dof
  (``summary.json``) sums the accepted landmarks only; a model that is missing an effect gets
  many landmarks gated out and then looks *better* than it is, so the diagnosis also reports the
  χ²/dof of every landmark that triangulated ("ungated");
- the per-observation pixel residual ``ẑ − z`` at the filter's predicted window (before this
  step's landmark update), with ``λ`` triangulated at those poses (Gauss-Newton in pixels,
  ``factors.camera_term.triangulate_landmark``): what the innovation is made of before the
  nullspace projection; the triangulated landmark absorbs the part of a systematic error that a
  single 3-D point can explain, what remains is the signature of the missing effect;
- the whitened IMU residual of each step at the updated state (``terms.imu_rows``), with the mean
  measured angular rate and specific force of the interval;
- at the end, the full marginal covariance of each effect block (for the Wald test);
- for the likelihood-ratio test, every innovation's ``d² + log det S`` (its −2 log-likelihood up
  to a constant: the prediction-error decomposition) keyed by what it measures (landmark:
  feature id, sub-track part and processing image; an aiding sensor's measurement: (sensor, stamp)), so that two fits are compared on the
  measurements both used.

A refit can be given the base fit's running χ² (``stop_reference``, :meth:`FitRecord.chi2_by_step`):
it then stops as soon as it fits clearly worse than the base did on the same images
(:func:`stops_early`) and raises :class:`RefitDiverged`: a refit's model contains the
base model, so a refit that falls that far behind has left its linearization, and the rest of its
run would be spent on a verdict ("diverged: not evidence") that is already known.

The landmark loop mirrors ``CameraFilterPart.linearizer`` (sensors/camera/filter_part.py) (same gate, same skip
counters); ``tests/test_diagnosis.py`` checks that the recorded run's χ² equals the plain filter's.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


from ..estimator.result import EstimatorResult
from ..filter import terms
from ..filter.srf import SquareRootFilter


# Early stop of a diverging refit: once the base fit had used EARLY_STOP_MIN_SHARE of its landmark dof
# by the same image, a refit whose ungated χ²/dof so far exceeds the base's on the same images by
# EARLY_STOP_RATIO (plus 4 sampling σ) is stopped. The final verdict (effect_tests.diverged) uses DIVERGED_RATIO.
# Measured (benchmarks/early_stop.py, docs/results/early_stop.md: the 418 refits of 38 data sets, simulated
# and real, each run to its end): after 30 % of the data no refit that ends not diverged ran above 1.082×
# the base; before 30 % one ran at 1.126×. This rule stopped 19 refits, none of them a false stop; the
# one before it (1.25 after 20 %) stopped 13.
EARLY_STOP_MIN_SHARE = 0.3
EARLY_STOP_RATIO = 1.15
SAMPLING_SIGMAS = 4.0  # every χ²/dof comparison of the diagnosis allows this many sampling σ, √(2/dof) each


class RefitDiverged(Exception):
    """A refit stopped early: it fits clearly worse than the base fit on the same images."""

    def __init__(self, fraction: float, chi2_per_dof: float, base_chi2_per_dof: float, seconds: float,
                 effects: dict | None = None):
        self.fraction, self.chi2_per_dof, self.base_chi2_per_dof = fraction, chi2_per_dof, base_chi2_per_dof
        self.seconds = seconds
        self.effects = dict(effects or {})  # name -> (estimate, σ) where it stopped
        super().__init__(f"stopped early at {100 * fraction:.0f} % of the data: ungated χ²/dof {chi2_per_dof:.3g} "
                         f"against the base fit's {base_chi2_per_dof:.3g} on the same images (diverged)")

    def __reduce__(self):  # picklable across the process pool
        return (RefitDiverged, (self.fraction, self.chi2_per_dof, self.base_chi2_per_dof, self.seconds, self.effects))


def worse_than_reference(c, d, c0, d0, ratio: float | None = None):
    """Whether a refit with ungated χ² ``c`` over ``d`` dof has fallen clearly behind the base fit's
    ``c0`` over ``d0`` on the same images (``ratio`` plus ``SAMPLING_SIGMAS`` sampling σ); elementwise on arrays
    (benchmarks/early_stop.py replays it with other ratios)."""
    ratio = EARLY_STOP_RATIO if ratio is None else ratio  # at call time: rvio2_gtsam/options.py may rebind it
    c, d, c0, d0 = (np.asarray(x, dtype=float) for x in (c, d, c0, d0))
    with np.errstate(divide="ignore", invalid="ignore"):
        out = (d > 0) & (d0 > 0) & (c / d > ratio * c0 / d0 + SAMPLING_SIGMAS * np.sqrt(2.0 / np.minimum(d, d0)))
    return bool(out) if out.ndim == 0 else out


def stops_early(c, d, c0, d0, d0_total, ratio: float | None = None, share: float | None = None):
    """The early-stop rule: the base fit had used ``share`` of its ``d0_total`` landmark dof by this
    image (``d0``) and the refit is :func:`worse_than_reference`; elementwise on arrays."""
    share = EARLY_STOP_MIN_SHARE if share is None else share  # at call time: rvio2_gtsam/options.py may rebind it
    ratio = EARLY_STOP_RATIO if ratio is None else ratio  # at call time: rvio2_gtsam/options.py may rebind it
    out = (np.asarray(d0) >= share * d0_total) & worse_than_reference(c, d, c0, d0, ratio)
    return bool(out) if np.ndim(out) == 0 else out


@dataclass
class LandmarkRecord:
    """Observation-level arrays (one row per observation of a processed landmark)."""

    landmark: np.ndarray  # (N,) landmark number (index into d2/dof/accepted/step)
    image: np.ndarray  # (N,) image index
    uv: np.ndarray  # (N,2) measured raw pixels
    residual_px: np.ndarray  # (N,2) ẑ − z [px] at the predicted window, λ triangulated
    velocity_px_s: np.ndarray  # (N,2) measured image velocity of the track [px/s]
    # per landmark
    d2: np.ndarray  # (L,) innovation Mahalanobis distance
    dof: np.ndarray  # (L,) rows after the nullspace projection (2M − 3)
    accepted: np.ndarray  # (L,) bool: passed the χ² gate
    step: np.ndarray  # (L,) image index at which it was processed
    logdet: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (L,) log det S of the innovation
    key: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), int))  # (L,3) feature id, part, processing image


@dataclass
class ImuRecord:
    """Per step: whitened IMU residual (15: δθ, δp, δv, δb_g, δb_a) at the updated state, and the
    interval's mean measured angular rate [rad/s] and specific force [m/s²] (IMU frame)."""

    step: np.ndarray  # (S,)
    residual: np.ndarray  # (S,15)
    gyro: np.ndarray  # (S,3)
    accel: np.ndarray  # (S,3)


def _chi2_quantiles(q: float, dof: np.ndarray) -> np.ndarray:
    """The χ²(dof) quantile ``q`` of every entry of ``dof``, one call per distinct dof."""
    from .. import chi2

    dof = np.asarray(dof, dtype=int)
    if dof.size == 0:
        return np.zeros(0)
    u, inv = np.unique(dof, return_inverse=True)
    return chi2.ppf(q, u)[inv.reshape(-1)]


def _innovation_key(kinds) -> np.dtype:
    """The key of an innovation: its kind ("landmark" or an aiding sensor's name, as long as the
    longest) and three integers."""
    width = max([len("landmark"), *(len(k) for k in kinds)])
    return np.dtype([("kind", f"U{width}"), ("a", np.int64), ("b", np.int64), ("c", np.int64)])


@dataclass
class InnovationTable:
    """Every innovation of a fit (FitRecord.innovation_table): ``key`` ("landmark", feature id, part,
    processing image) or (sensor, stamp [ns], 0, 0); ``nll`` = d² + log det S; ``dof``."""

    key: np.ndarray
    nll: np.ndarray
    dof: np.ndarray


def common_innovations(a: InnovationTable, b: InnovationTable) -> tuple[np.ndarray, np.ndarray, int]:
    """``(ia, ib, n)``: the innovations both fits produced (same key, same dof, finite in both), in the
    order of ``a``, and ``n`` the number of distinct keys of ``a``; a key recorded twice counts with
    its last record (as a dict of the records would)."""
    kinds = {k: n for n, k in enumerate(sorted(set(a.key["kind"].tolist()) | set(b.key["kind"].tolist())))}

    def codes(t):  # each key as 32 bytes (kind number, a, b, c): sorted and matched as raw bytes
        k = np.empty((len(t.key), 4), dtype=np.int64)
        k[:, 0] = [kinds[x] for x in t.key["kind"].tolist()] if len(kinds) > 1 else 0
        k[:, 1], k[:, 2], k[:, 3] = t.key["a"], t.key["b"], t.key["c"]
        return np.ascontiguousarray(k).view(np.dtype((np.void, 32)))[:, 0]

    def last(c):
        _, i = np.unique(c[::-1], return_index=True)
        return len(c) - 1 - i  # the last record of each key

    ca, cb = codes(a), codes(b)
    ua, ub = last(ca), last(cb)
    _, ja, jb = np.intersect1d(ca[ua], cb[ub], assume_unique=True, return_indices=True)
    ia, ib = ua[ja], ub[jb]
    keep = (a.dof[ia] == b.dof[ib]) & np.isfinite(a.nll[ia]) & np.isfinite(b.nll[ib])
    ia, ib = ia[keep], ib[keep]
    order = np.argsort(ia, kind="stable")
    return ia[order], ib[order], len(ua)


@dataclass
class FitRecord:
    """One fit: the estimator result plus the diagnostic records (small, picklable)."""

    result: EstimatorResult
    landmarks: LandmarkRecord
    imu: ImuRecord
    effect_cov: dict = field(default_factory=dict)  # name -> (dim, dim) final marginal covariance
    seconds: float = float("nan")
    aiding_nll: dict = field(default_factory=dict)  # (sensor, stamp [ns]) -> (d², dof, log det S) of each aiding innovation

    def innovation_table(self, cap_quantile: float | None = None) -> "InnovationTable":
        """Every innovation (landmarks, gated or not, and the aiding sensors') with its −2 log-likelihood up
        to a constant, ``d² + log det S`` (the prediction-error decomposition), what two fits' comparisons
        match (:func:`common_innovations`). ``cap_quantile``: each ``d²`` capped at that χ²(dof) quantile
        (a robust score: on real data a few outlier landmarks with d² in the thousands otherwise decide
        any comparison of two fits)."""
        lm = self.landmarks
        d2 = np.asarray(lm.d2, dtype=float)
        dof = np.asarray(lm.dof, dtype=int)
        if cap_quantile:  # the quantile once per dof (scipy's ppf costs ~0.1 ms a call)
            d2 = np.minimum(d2, _chi2_quantiles(cap_quantile, dof))
        dtype = _innovation_key(name for name, _ in self.aiding_nll)
        key = np.zeros(len(d2), dtype=dtype)
        key["kind"] = "landmark"
        if len(d2):
            k = np.asarray(lm.key, dtype=np.int64).reshape(-1, 3)
            key["a"], key["b"], key["c"] = k[:, 0], k[:, 1], k[:, 2]
        nll = d2 + np.asarray(lm.logdet, dtype=float)
        if self.aiding_nll:
            ka = np.zeros(len(self.aiding_nll), dtype=dtype)
            ka["kind"] = [name for name, _ in self.aiding_nll]
            ka["a"] = [int(t) for _, t in self.aiding_nll]
            d, n, ld = (np.array([v[i] for v in self.aiding_nll.values()]) for i in range(3))
            if cap_quantile:
                d = np.minimum(d, _chi2_quantiles(cap_quantile, n))
            key, nll, dof = np.r_[key, ka], np.r_[nll, d + ld], np.r_[dof, np.asarray(n, dtype=int)]
        return InnovationTable(key, nll, dof)

    def _aiding_chi2(self) -> tuple[float, int]:
        """χ² and dof of every term but the camera's (the aiding sensors' innovations: never gated)."""
        terms = [v for k, v in self.result.chi2_by_term.items() if k != "camera"]
        return float(sum(c for c, _ in terms)), int(sum(d for _, d in terms))

    def chi2_by_step(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(image, cumulative ungated landmark χ², cumulative dof)`` after each processing image: what a
        refit is compared with while it runs (``RecordingFilter(stop_reference=...)``)."""
        lm = self.landmarks
        order = np.argsort(lm.step, kind="stable")
        steps, idx = np.unique(lm.step[order], return_index=True)
        c, d = np.cumsum(lm.d2[order]), np.cumsum(lm.dof[order])
        last = np.r_[idx[1:], len(order)] - 1
        return steps, c[last] if len(order) else c, d[last] if len(order) else d

    @property
    def chi2_gated(self) -> tuple[float, int]:
        a = self.landmarks.accepted
        c, d = self._aiding_chi2()
        return float(self.landmarks.d2[a].sum()) + c, int(self.landmarks.dof[a].sum()) + d

    @property
    def chi2_ungated(self) -> tuple[float, int]:
        c, d = self._aiding_chi2()
        return float(self.landmarks.d2.sum()) + c, int(self.landmarks.dof.sum()) + d

    @property
    def chi2_per_dof_ungated(self) -> float:
        c, d = self.chi2_ungated
        return c / d if d else float("nan")

    @property
    def gated_fraction(self) -> float:
        n = len(self.landmarks.accepted)
        return float(np.mean(~self.landmarks.accepted)) if n else float("nan")


class RecordingFilter(SquareRootFilter):
    """The square-root filter, recording landmark innovations, pixel residuals and IMU residuals."""

    name = "filter"

    def __init__(self, *args, stop_reference=None, **kwargs):
        super().__init__(*args, **kwargs)
        self.stop_reference = stop_reference  # FitRecord.chi2_by_step() of the base fit, or None
        self._c, self._d = 0.0, 0  # running ungated landmark χ² and dof
        self._t0 = None
        self._obs: list[tuple] = []
        self._lm: list[tuple] = []
        self._imu: list[tuple] = []
        self._aiding: dict = {}

    def _landmark_tested(self, track, r, d2, dof, accepted, S, logdet=None) -> None:
        n = len(self._lm)
        # the sub-track's identity in the schedule (feature id, part, processing image): unchanged when the
        # estimator trims an end observation, so two fits' innovations of one landmark stay matched
        key = (int(track.feature_id), int(track.part), int(track.chain[-1]))
        self._lm.append((d2, dof, accepted, int(self.state.newest), _logdet(S) if logdet is None else logdet, key))
        self._c += float(d2)
        self._d += int(dof)
        m = len(track.images)
        self._obs.append((np.full(m, n), track.images.copy(), track.uv.copy(),
                          r.reshape(-1, 2) * self.model.pixel_noise))

    def _measurement_tested(self, sensor, m, d2, dof, S) -> None:
        self._aiding[(sensor, int(m.t_ns))] = (float(d2), int(dof), _logdet(S))

    def _step(self, k: int) -> None:
        super()._step(k)
        if self.stop_reference is not None:
            steps, c0, d0 = self.stop_reference
            i = int(np.searchsorted(steps, k, side="right")) - 1
            if i >= 0 and stops_early(self._c, self._d, c0[i], d0[i], d0[-1]):
                import time

                at_stop = {n: (self.state.values[("effect", n)].tolist(),
                               np.sqrt(np.clip(np.diag(self.covariance(self.state.columns([("effect", n)]))), 0, None)).tolist())
                           for n in self.model.effects}
                raise RefitDiverged(float(d0[i] / d0[-1]), self._c / self._d, float(c0[i] / d0[i]),
                                    time.perf_counter() - self._t0, at_stop)

    def update(self, linearize) -> None:
        super().update(linearize)
        try:
            r_I = terms.imu_residual_whitened(self.state, self.model, self.pre, self.k_new)
        except ValueError:
            return
        k = self.k_new
        imu = self.ds.imu
        t0, t1 = self.ds.images.t_ns[k - 1], self.ds.images.t_ns[k]
        lo, hi = np.searchsorted(imu.t_ns, t0, side="left"), np.searchsorted(imu.t_ns, t1, side="right")
        sel = slice(lo, hi) if hi > lo else np.argmin(np.abs(imu.t_ns - t1))  # the samples in [t0, t1]
        self._imu.append((k, np.asarray(r_I, dtype=float), np.atleast_2d(imu.gyro[sel]).mean(0),
                          np.atleast_2d(imu.accel[sel]).mean(0)))

    def run_recorded(self, progress: bool = False) -> FitRecord:
        import time

        t0 = self._t0 = time.perf_counter()
        result = self.run(progress=progress)
        cov = {n: self.covariance(self.state.columns([("effect", n)])) for n in self.model.effects}
        if self._obs:
            cat = lambda i: np.concatenate([o[i] for o in self._obs])  # noqa: E731
            lm_of, images, uv = cat(0), cat(1), cat(2)
            lmk = LandmarkRecord(lm_of, images, uv, cat(3),
                                 track_velocities(lm_of, self.ds.images.t_ns[images] * 1e-9, uv),
                                 np.array([x[0] for x in self._lm]), np.array([x[1] for x in self._lm]),
                                 np.array([x[2] for x in self._lm], dtype=bool), np.array([x[3] for x in self._lm]),
                                 np.array([x[4] for x in self._lm]), np.array([x[5] for x in self._lm], dtype=int))
        else:
            z2, z1 = np.zeros((0, 2)), np.zeros(0)
            lmk = LandmarkRecord(z1.astype(int), z1.astype(int), z2, z2, z2, z1, z1.astype(int),
                                 z1.astype(bool), z1.astype(int))
        if self._imu:
            imu = ImuRecord(np.array([x[0] for x in self._imu]), np.array([x[1] for x in self._imu]),
                            np.array([x[2] for x in self._imu]), np.array([x[3] for x in self._imu]))
        else:
            imu = ImuRecord(np.zeros(0, int), np.zeros((0, 15)), np.zeros((0, 3)), np.zeros((0, 3)))
        return FitRecord(result, lmk, imu, cov, time.perf_counter() - t0, dict(self._aiding))


def track_velocities(track_of: np.ndarray, t: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Image velocity [px/s] of every observation, ``np.gradient(uv, t)`` along each track (rows of
    one track contiguous, ``track_of`` its number): second-order central differences inside a track,
    one-sided at its ends, zero for a single observation."""
    track_of, t, uv = np.asarray(track_of), np.asarray(t, dtype=float), np.asarray(uv, dtype=float)
    N = len(t)
    vel = np.zeros_like(uv)
    if N < 2:
        return vel
    same = track_of[1:] == track_of[:-1]  # observations i, i+1 of one track
    dt = np.diff(t)
    du = np.diff(uv, axis=0)
    start = np.r_[True, ~same]  # first observation of its track
    end = np.r_[~same, True]
    fwd = np.flatnonzero(start & ~end)  # a track's first, with a successor
    vel[fwd] = du[fwd] / dt[fwd, None]
    bwd = np.flatnonzero(end & ~start)
    vel[bwd] = du[bwd - 1] / dt[bwd - 1, None]
    mid = np.flatnonzero(~start & ~end)
    if mid.size:  # numpy's non-uniform interior formula
        h1, h2 = dt[mid - 1][:, None], dt[mid][:, None]
        a = -h2 / (h1 * (h1 + h2))
        b = (h2 - h1) / (h1 * h2)
        c = h1 / (h2 * (h1 + h2))
        vel[mid] = a * uv[mid - 1] + b * uv[mid] + c * uv[mid + 1]
    return vel


def _logdet(S: np.ndarray) -> float:
    """log det of an innovation covariance (symmetric positive definite)."""
    sign, ld = np.linalg.slogdet(np.asarray(S, dtype=float))
    return float(ld) if sign > 0 else float("nan")


def fit(dataset, model, window: int = 15, init: str = "auto", progress: bool = False, **options) -> FitRecord:
    """Run the recording square-root filter (``run_estimator("filter", ...)`` plus the records)."""
    return RecordingFilter(dataset, model, window, init, **options).run_recorded(progress=progress)
