"""The filter's vectorized camera term (factors/camera_batch.py, filter/terms.landmark_batch) against
the per-landmark reference (factors/camera_term.py through filter/terms.landmark_rows), on the
landmarks of real filter steps: same λ, same projected rows, same rejections (1e-9); and whole
filter runs with the batched step against runs with the per-landmark step."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import simulated

from factors import camera_batch
from factors.camera_term import LandmarkRejected, project_out_landmark
from rvio2_gtsam.estimator.model import model_for
from rvio2_gtsam.estimator.schedule import trim_track_ends
from rvio2_gtsam.filter import terms
from rvio2_gtsam.filter.ekf import RobocentricEKF
from rvio2_gtsam.filter.srf import SquareRootFilter
from rvio2_gtsam.sensors.camera import filter_part
from rvio2_gtsam.sensors.camera.skips import skip_reason

CAMERA_EFFECTS_HELD = ("rolling_shutter", "extrinsic_rotation", "extrinsic_translation", "focal_length",
                       "principal_point", "radial_distortion", "tangential_distortion")
TOL = 1e-9


def _cases():
    return {
        "global shutter, radtan, nominal model": (dict(duration=4.0, seed=1, features=60), ()),
        "rolling shutter, every camera effect held": (
            dict(duration=4.0, seed=2, features=60, effects={"rolling_shutter": [0.02]}), CAMERA_EFFECTS_HELD),
        "equidistant camera, intrinsics held": (
            dict(duration=4.0, seed=3, features=60, distortion_model="equidistant"),
            ("focal_length", "principal_point", "extrinsic_rotation")),
    }


@pytest.mark.parametrize("case", list(_cases()))
def test_batch_equals_per_landmark_reference_on_filter_steps(case):
    config, held = _cases()[case]
    ds = simulated(**config).dataset
    model = model_for(ds, effects=held)
    seen = {"compared": 0, "rejected": 0, "worst_lam": 0.0, "worst_rows": 0.0}

    class Checked(SquareRootFilter):
        def update(self, linearize):
            cam = self.part("camera")
            w0 = self.state.window_frames()[0]
            tracks = [t for t in cam.schedule.get(self.state.newest, []) if len(t.images) >= 2 and t.images[0] >= w0]
            if tracks:
                batch = terms.landmark_batch(self.state, model, tracks, self.ds.images.t_ns,
                                             row_rotations=cam.row_rotations)
                for l, t in enumerate(tracks):
                    try:
                        r2, J2, lam, r, *_ = terms.landmark_rows(self.state, model, t, self.ds.images.t_ns,
                                                                 row_rotations=cam.row_rotations)
                    except LandmarkRejected as err:
                        assert not batch.ok[l]
                        assert skip_reason(LandmarkRejected(batch.reasons[l])) == skip_reason(err), \
                            (batch.reasons[l], str(err))
                        seen["rejected"] += 1
                        continue
                    assert batch.ok[l], batch.reasons[l]
                    r2b, J2b = batch.rows(l)
                    assert r2b.shape == r2.shape and J2b.shape == J2.shape
                    seen["worst_lam"] = max(seen["worst_lam"], np.max(np.abs(batch.lam[l] - lam)) / np.max(np.abs(lam)))
                    seen["worst_rows"] = max(seen["worst_rows"], np.max(np.abs(r2b - r2)),
                                             np.max(np.abs(J2b - J2)) / np.max(np.abs(J2)),
                                             np.max(np.abs(batch.r[l] - r)))
                    seen["compared"] += 1
            super().update(linearize)

    Checked(ds, model, init="groundtruth").run()
    assert seen["compared"] > 100 and seen["rejected"] > 20, seen
    assert seen["worst_lam"] < TOL and seen["worst_rows"] < TOL, seen


@pytest.mark.parametrize("case", list(_cases()))
def test_compiled_refinement_equals_the_numpy_loop(case):
    """factors/triangulation_kernel.py (numba: the linear triangulation and the Gauss-Newton loop)
    against the numpy code it replaces (the fallback without numba): same λ, same verdicts and
    rejection reasons, same residual at λ, on the landmarks of filter steps."""
    from factors import triangulation_kernel

    if not triangulation_kernel.available():
        pytest.skip("numba is not installed: only the numpy loop runs")
    config, held = _cases()[case]
    ds = simulated(**config).dataset
    model = model_for(ds, effects=held)
    seen = {"landmarks": 0, "rejected": 0, "worst": 0.0}
    original = camera_batch.triangulate

    def both(geo, chain, x_n, calib, sigma, **kw):
        kw.pop("kernel", None)
        trim = kw.pop("trim", None)  # the kernel's own end trimming: test_trimming_inside_the_kernel_…
        lam_k, ok_k, why_k, r_k = original(geo, chain, x_n, calib, sigma, kernel=True, **kw)
        lam_n, ok_n, why_n, r_n = original(geo, chain, x_n, calib, sigma, kernel=False, **kw)
        assert np.array_equal(ok_k, ok_n)
        for a, b in zip(why_k, why_n):
            assert (a is None) == (b is None) and (a is None or skip_reason(LandmarkRejected(a)) ==
                                                   skip_reason(LandmarkRejected(b))), (a, b)
        if ok_k.any():
            seen["worst"] = max(seen["worst"], np.max(np.abs(lam_k[ok_k] - lam_n[ok_n])), np.max(np.abs(r_k - r_n)))
        seen["landmarks"] += int(ok_k.sum())
        seen["rejected"] += int((~ok_k).sum())
        return original(geo, chain, x_n, calib, sigma, trim=trim, **kw) if trim else (lam_k, ok_k, why_k, r_k)

    camera_batch.triangulate = both
    try:
        SquareRootFilter(ds, model, init="groundtruth").run()
    finally:
        camera_batch.triangulate = original
    assert seen["landmarks"] > 100 and seen["rejected"] > 20, seen
    assert seen["worst"] < TOL, seen


@pytest.mark.parametrize("kernel", [False, True], ids=["numpy", "compiled"])
def test_project_out_is_lapacks_householder(kernel):
    """The batched nullspace projection (three reflections, zero-padded rows) against np.linalg.qr's Q₂,
    in numpy and compiled (factors/nullspace_kernel.py); one landmark's first λ column is already
    reduced (the reflection is the identity, τ = 0)."""
    from factors import nullspace_kernel

    if kernel and not nullspace_kernel.available():
        pytest.skip("numba is not installed: only the numpy loop runs")
    rng = np.random.default_rng(0)
    lengths = [2, 5, 9, 15, 6]
    R = 2 * max(lengths)
    J_lam = np.zeros((len(lengths), R, 3))
    Z = np.zeros((len(lengths), R, 7))
    for l, m in enumerate(lengths):
        J_lam[l, :2 * m] = rng.normal(size=(2 * m, 3))
        Z[l, :2 * m] = rng.normal(size=(2 * m, 7))
    J_lam[4, 1:, 0] = 0.0
    out = camera_batch.project_out(J_lam, Z, kernel=kernel)
    for l, m in enumerate(lengths):
        r2, J2 = project_out_landmark(Z[l, :2 * m, 0], J_lam[l, :2 * m], Z[l, :2 * m, 1:])
        assert np.max(np.abs(out[l, :2 * m - 3, 0] - r2)) < 1e-12
        assert np.max(np.abs(out[l, :2 * m - 3, 1:] - J2)) < 1e-12
        assert np.all(out[l, 2 * m - 3:] == 0)  # padding stays zero
    if kernel:  # the same arithmetic as numpy's, to round-off
        assert np.max(np.abs(out - camera_batch.project_out(J_lam, Z, kernel=False))) < 1e-13


def _per_landmark_linearizer(self, tracks):
    """The camera part's step landmark by landmark (as it was before the vectorized step): the reference of the batched step."""
    from scipy.linalg import cho_factor, solve_triangular

    filt, model = self.filt, self.filt.model
    batch = filter_part.LandmarkBatch(filt.state, model, filt.ds.images.t_ns, self.row_rotations)
    for track in tracks:
        if len(track.images) < 2:
            self.skipped["single_observation"] += 1
            continue
        if track.images[0] < filt.state.window_frames()[0]:
            self.skipped["outside_window"] += 1
            continue
        rows = {}

        def whitened(t):
            rows["out"] = terms.landmark_rows(filt.state, model, t, filt.ds.images.t_ns, row_rotations=self.row_rotations)
            return rows["out"][3]

        try:
            track, dropped = trim_track_ends(track, whitened)
            self.skipped["track_end_outlier"] += dropped
            r2, J2, lam, r, *_ = rows["out"]
        except LandmarkRejected as err:
            self.skipped[skip_reason(err)] += 1
            continue
        S = filt.innovation_covariance(J2)
        w = solve_triangular(cho_factor(S, lower=True)[0], r2, lower=True)
        self.record_tested(batch, track, None, lam, r, r2, J2, float(w @ w), w, S)
    return batch


@pytest.mark.parametrize("estimator", [SquareRootFilter, RobocentricEKF])
def test_filter_runs_with_the_batched_step_equal_the_per_landmark_step(estimator, monkeypatch):
    """Whole runs (2 relinearizations per update, rolling shutter and t_d held): trajectory, covariance,
    effects, χ², gate verdicts and skip counts as with the per-landmark step."""
    ds = simulated(duration=3.0, seed=2, features=60, effects={"rolling_shutter": [0.02]}).dataset
    model = model_for(ds, effects=("rolling_shutter", "time_offset", "extrinsic_rotation"))
    batched = estimator(ds, model, init="groundtruth", iterations=2).run()
    monkeypatch.setattr(filter_part.CameraFilterPart, "linearizer", _per_landmark_linearizer)
    monkeypatch.setattr(filter_part.LandmarkBatch, "__call__", _per_landmark_relinearization)
    reference = estimator(ds, model, init="groundtruth", iterations=2).run()
    assert batched.skipped == reference.skipped
    assert batched.dof == reference.dof and abs(batched.chi2 - reference.chi2) < 1e-6 * reference.chi2
    assert np.max(np.abs(batched.p_G_I - reference.p_G_I)) < 1e-9
    assert np.max(np.abs(batched.cov_p - reference.cov_p)) < 1e-12
    for n in model.effects:
        assert np.max(np.abs(batched.effects[n] - reference.effects[n])) < 1e-9
    b, r = batched.extra["camera_innovations"], reference.extra["camera_innovations"]
    assert np.array_equal(b["accepted"], r["accepted"])
    assert np.max(np.abs(b["whitened"] - r["whitened"])) < 1e-8


def test_trimming_inside_the_kernel_equals_trimming_in_python(monkeypatch):
    """The compiled refinement drops a track's end observations itself (trim_track_ends' rule;
    after the first one it re-anchors the landmark, triangulation_kernel._reanchor); with numba off the
    linearizer's loop drops them one round at a time. On data a time offset the model lacks makes
    misfit (ends dropped by the thousand): the same trajectory, χ², gate verdicts and skip counts."""
    from factors import triangulation_kernel

    if not triangulation_kernel.available():
        pytest.skip("numba is not installed: only the numpy loop runs")
    ds = simulated(duration=4.0, seed=4, features=80, effects={"time_offset": [0.01]}).dataset
    model = model_for(ds)
    drops = {"first": 0, "last": 0}
    original = filter_part.end_to_drop

    def counted(track, r):
        end = original(track, r)
        drops["first"] += end == 0
        drops["last"] += end == -1
        return end

    monkeypatch.setattr(filter_part, "end_to_drop", counted)
    kernel = SquareRootFilter(ds, model, init="groundtruth", iterations=1).run()
    assert drops == {"first": 0, "last": 0}  # the kernel dropped every end itself
    monkeypatch.setattr(triangulation_kernel, "available", lambda: False)
    python = SquareRootFilter(ds, model, init="groundtruth", iterations=1).run()
    assert drops["first"] > 20 and drops["last"] > 50, drops  # …which the Python loop drops one round at a time
    assert kernel.skipped == python.skipped and kernel.skipped["track_end_outlier"] > 100
    assert kernel.dof == python.dof and abs(kernel.chi2 - python.chi2) < 1e-9 * python.chi2
    assert np.max(np.abs(kernel.p_G_I - python.p_G_I)) < 1e-9
    k, p = kernel.extra["camera_innovations"], python.extra["camera_innovations"]
    assert np.array_equal(k["accepted"], p["accepted"])


def _per_landmark_relinearization(self, state):
    if state is self.origin:
        return [(r2, J2) for _, _, r2, J2 in self.accepted]
    rows = []
    for track, _, _, _ in self.accepted:
        try:
            r2, J2, *_ = terms.landmark_rows(state, self.model, track, self.image_t_ns, row_rotations=self.row_rotations)
        except LandmarkRejected:
            continue
        rows.append((r2, J2))
    return rows


def test_batch_refuses_a_track_outside_the_window():
    ds = simulated(duration=3.0, seed=1, features=60).dataset
    model = model_for(ds)
    filt = SquareRootFilter(ds, model, init="groundtruth")
    filt.run(max_steps=20)
    cam = filt.part("camera")
    old = next(t for ts in cam.schedule.values() for t in ts if t.chain[-1] < filt.state.newest and len(t.images) > 2)
    with pytest.raises(ValueError, match="not inside the window"):
        terms.landmark_batch(filt.state, model, [old], ds.images.t_ns)


def test_the_kernel_is_loaded_when_the_filter_is_built_not_in_its_first_step(monkeypatch):
    """ms_per_step is a step's cost: the compiled kernels (0.5 s from numba's cache, ~40 s to
    compile on a new machine) are loaded by the camera part's constructor."""
    from factors import triangulation_kernel

    if not triangulation_kernel.available():
        pytest.skip("numba is not installed: only the numpy loop runs")
    calls = []
    monkeypatch.setattr(triangulation_kernel, "_loaded", False)
    original = triangulation_kernel._gauss_newton
    monkeypatch.setattr(triangulation_kernel, "_gauss_newton", lambda *a: calls.append(a[0].shape) or original(*a))
    from factors import nullspace_kernel

    projected = nullspace_kernel._project_out
    monkeypatch.setattr(nullspace_kernel, "_project_out", lambda *a: calls.append(a[0].shape) or projected(*a))
    ds = simulated(duration=3.0, seed=1, features=60).dataset
    SquareRootFilter(ds, model_for(ds), init="groundtruth")
    assert triangulation_kernel._loaded and calls == [(0, 0, 3, 3), (0, 3, 3)]  # empty calls, before any step
