"""Rolling shutter in the estimators: with a readout time every observation's pose lies between
its frame and the next (CONVENTIONS §2), so tracks are processed one image after their last
observation (estimator/schedule.py) and no observation is extrapolated; the row rotation inside
an interval follows the gyroscope (factors/row_motion.py), not the chord."""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from factors import so3
from factors.row_motion import RowRotation
from rvio2_gtsam.diagnosis.effect_tests import run_fits, wald_test
from rvio2_gtsam.diagnosis.recording import fit
from rvio2_gtsam.estimator.model import model_for
from rvio2_gtsam.estimator.schedule import landmark_schedule, rolling_shutter_delay
from rvio2_gtsam.sim.simulate import SimConfig, simulate


def test_delayed_schedule_extends_every_chain_by_one_image_and_fits_the_window():
    ds = simulate(SimConfig(duration=3.0, seed=1)).dataset
    window = 10
    plain = landmark_schedule(ds.tracks, ds.images, window)
    delayed = landmark_schedule(ds.tracks, ds.images, window, delay=1)
    for k, tracks in delayed.items():
        for t in tracks:
            assert t.chain[-1] == k == t.images[-1] + 1 and t.chain[0] == t.images[0]
            assert len(t.chain) <= window and np.all(np.diff(t.images) == 1)
    for k, tracks in plain.items():
        assert all(t.chain[-1] == k == t.images[-1] for t in tracks)
    covered = {(t.feature_id, int(i)) for ts in delayed.values() for t in ts for i in t.images}
    last = len(ds.images) - 1
    index = np.searchsorted(ds.images.t_ns, ds.tracks.t_ns)
    ends = {f: index[ds.tracks.feature_id == f].max() for f in np.unique(ds.tracks.feature_id)}
    # every observation is used, except those of the tracks still alive at the last image
    expected = {(int(f), int(i)) for f, i in zip(ds.tracks.feature_id, index) if ends[f] < last}
    assert expected <= covered


def test_rolling_shutter_model_fits_rolling_shutter_data():
    sim = simulate(SimConfig(duration=8.0, seed=0, effects={"rolling_shutter": [0.03]}))
    model = model_for(sim.dataset, ("rolling_shutter",), {"rolling_shutter": np.array([0.03])})
    assert rolling_shutter_delay(model) == 1 and rolling_shutter_delay(model_for(sim.dataset)) == 0
    f = fit(sim.dataset, model)
    # extrapolating the newest frame's row motion gave 1.114 here, the chord inside the interval 1.029
    assert 0.95 < f.chi2_per_dof_ungated < 1.02, f.chi2_per_dof_ungated
    est, sig = f.result.effects["rolling_shutter"][-1, 0], f.result.effect_sigmas["rolling_shutter"][-1, 0]
    assert abs(est - 0.03) < 3 * sig


def test_row_rotation_is_identity_at_constant_rate_and_exact_for_a_ramp():
    h = np.full(10, 0.005)
    rr = RowRotation(h, np.tile([0.3, -0.8, 0.5], (10, 1)))
    C, c_dot = rr.correction(np.linspace(0.0, 1.0, 7))
    np.testing.assert_allclose(C, np.tile(np.eye(3), (7, 1, 1)), atol=1e-12)
    np.testing.assert_allclose(c_dot, 0.0, atol=1e-12)
    # a rate ramping about a fixed axis: the angle is ∫ω = a τ + ½ b τ² in closed form (scipy)
    axis, a, b, dt = np.array([0.6, 0.0, 0.8]), 0.5, 40.0, 0.05
    n = 200
    t_mid = (np.arange(n) + 0.5) * dt / n
    rr = RowRotation(np.full(n, dt / n), (a + b * t_mid)[:, None] * axis)
    s = np.array([0.1, 0.37, 0.5, 0.83])
    tau = s * dt
    angle = lambda t: a * t + 0.5 * b * t**2  # noqa: E731
    expected = (Rotation.from_rotvec(-s[:, None] * angle(dt) * axis) * Rotation.from_rotvec(angle(tau)[:, None] * axis))
    C, _ = rr.correction(s)
    np.testing.assert_allclose(C, expected.as_matrix(), atol=1e-10)
    assert np.max(np.abs(so3.log(C))) > 1e-3  # the ramp bends the rotation off the chord


def test_row_rotation_rate_is_the_derivative_of_the_correction():
    rng = np.random.default_rng(3)
    rr = RowRotation(np.full(10, 0.005), rng.normal(0.0, 2.0, (10, 3)))
    s = np.array([0.07, 0.33, 0.61, 0.94])  # inside sub-steps
    C, c_dot = rr.correction(s)
    eps = 1e-6
    Cp, _ = rr.correction(s + eps)
    Cm, _ = rr.correction(s - eps)
    num = (so3.log(np.transpose(Cm, (0, 2, 1)) @ Cp)) / (2 * eps)  # right perturbation per unit s
    np.testing.assert_allclose(c_dot, num, rtol=1e-6, atol=1e-8)


def test_gyro_shaped_rows_leave_no_gyro_scale_error():
    """With the chord inside each interval the rolling-shutter model left a misfit that a gyro scale
    of +0.4 % absorbed (Wald 265 on 8 s of handheld data, 30 ms readout); with the gyro-shaped rows
    the gyro intrinsics are not significant."""
    sim = simulate(SimConfig(duration=8.0, seed=0, effects={"rolling_shutter": [0.03]}))
    model = model_for(sim.dataset).with_effect("rolling_shutter")
    base, refit = run_fits(sim.dataset, [model, model.with_effect("gyro_intrinsics")], workers=2)
    t = wald_test("gyro_intrinsics", model, refit, base=base)
    assert t.p_value > 1e-3, (t.statistic, t.estimate)


def test_batched_row_corrections_are_each_intervals_own():
    """row_motion.corrections (every row of a step in one pass, sub-steps padded) against
    RowRotation.correction interval by interval: intervals of different sub-step counts, one without
    gyro shape (None: identity), fractions at knots, 0 and 1 and beyond."""
    from factors.row_motion import corrections

    rng = np.random.default_rng(5)
    rotations = [RowRotation(np.full(n, 0.05 / n), rng.normal(0.0, 2.0, (n, 3))) for n in (10, 11, 9)]
    rotations.insert(2, None)
    m = rng.integers(0, len(rotations), 60)
    s = rng.uniform(-0.1, 1.1, 60)
    s[:4] = [0.0, 1.0, 0.1, 0.5]  # 0.1 and 0.5: on knots of the 10-step interval
    m[:4] = 0
    C, c_dot = corrections(rotations, m, s)
    for k, r in enumerate(rotations):
        sel = m == k
        if r is None:
            np.testing.assert_array_equal(C[sel], np.broadcast_to(np.eye(3), (sel.sum(), 3, 3)))
            np.testing.assert_array_equal(c_dot[sel], 0.0)
            continue
        Ck, ck = r.correction(s[sel])
        np.testing.assert_allclose(C[sel], Ck, rtol=0, atol=1e-15)
        np.testing.assert_allclose(c_dot[sel], ck, rtol=0, atol=1e-14)
    C0, c0 = corrections([None, None], np.array([0, 1]), np.array([0.2, 0.4]))
    np.testing.assert_array_equal(C0, np.broadcast_to(np.eye(3), (2, 3, 3)))
