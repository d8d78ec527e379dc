"""The square-root filter against GTSAM on the same graph: one update equals one
Gauss-Newton step, and its square-root information equals the graph's information; composition
and marginalization equal their information-form counterparts."""
from __future__ import annotations

import gtsam
import numpy as np
import pytest

from factors import gtsam_factors as gf
from rvio2_gtsam.estimator.model import model_for
from rvio2_gtsam.filter import terms
from rvio2_gtsam.filter.srf import SquareRootFilter
from rvio2_gtsam.filter.state import is_rotation
from rvio2_gtsam.sim.simulate import SimConfig, simulate


@pytest.fixture(scope="module")
def filter_mid_run():
    """A filter 45 images into a run (moving, window full), about to process image k."""
    sim = simulate(SimConfig(duration=4.0, seed=2))
    f = SquareRootFilter(sim.dataset, model_for(sim.dataset, ("time_offset",)), window=10, init="groundtruth",
                         relinearize_above=None)
    f._initial_state()
    for k in range(1, 45):
        f._step(k)
    return f, 45


def _graph_of(f, state, keys_of):
    """GTSAM values of a filter state (rotations as Rot3, the rest as vectors)."""
    values = gtsam.Values()
    for key in state.keys:
        v = state.values[key]
        values.insert(keys_of[key], gtsam.Rot3(v) if is_rotation(key) else np.asarray(v, float))
    return values


def _step_graph(f, x0, old_state, R_old, pre, k, batch):
    """The GTSAM graph of one filter step: the old prior, the IMU term and the accepted landmarks
    (λ as variables), with values at ``x0``; returns (graph, values, keys_of)."""
    keys_of = {key: gtsam.symbol("z", i) for i, key in enumerate(x0.keys)}
    graph = gtsam.NonlinearFactorGraph()
    values = _graph_of(f, x0, keys_of)
    kinds = [gf.ROT if is_rotation(key) else gf.VEC for key in old_state.keys]
    graph.add(gf.prior_factor(R_old, np.zeros(R_old.shape[0]), [keys_of[key] for key in old_state.keys], kinds,
                              [old_state.values[key] for key in old_state.keys]))
    imu_keys = {"g": keys_of[("g",)], "v0": keys_of[("v", k - 1)], "b_g0": keys_of[("b_g", k - 1)],
                "b_a0": keys_of[("b_a", k - 1)], "R_rel": keys_of[("R_rel", k)], "p_rel": keys_of[("p_rel", k)],
                "v1": keys_of[("v", k)], "b_g1": keys_of[("b_g", k)], "b_a1": keys_of[("b_a", k)]}
    graph.add(gf.imu_factor(pre, imu_keys, {n: keys_of[("effect", n)] for n in f.model.effects}))
    for j, (track, lam, _, _) in enumerate(batch.accepted):
        values.insert(gtsam.symbol("l", j), np.asarray(lam, float))
        frame_dt = np.diff(f.ds.images.t_ns[track.images]) * 1e-9
        rel = [(keys_of[("R_rel", i)], keys_of[("p_rel", i)]) for i in track.images[1:]]
        graph.add(gf.camera_factor(track, frame_dt, rel, gtsam.symbol("l", j), {}, f.model))
    return graph, values, keys_of


def _prepare(f, k):
    st = f.state
    pre = terms.preintegrate_step(st, f.model, f.ds, k)
    R_old, old_state = f.R.copy(), st.copy()
    terms.append_prediction(st, pre, k)
    f.augment(pre, k)
    return pre, R_old, old_state


def test_update_equals_one_gauss_newton_step_of_the_gtsam_graph(filter_mid_run):
    f, k = filter_mid_run
    pre, R_old, old_state = _prepare(f, k)
    x0 = f.state.copy()
    linearize = f.part("camera").linearizer(f.part("camera").schedule.get(k, []))
    rows = linearize(x0)
    assert len(rows) >= 3, "the test needs a few landmarks at this step"
    f.update(linearize)
    delta_filter = x0.local(f.state)

    # the same prior, IMU term and landmarks (λ kept as variables) in a GTSAM graph
    graph, values, keys_of = _step_graph(f, x0, old_state, R_old, pre, k, linearize)
    landmarks = linearize.accepted
    lin = graph.linearize(values)
    delta = lin.optimize()
    delta_gtsam = np.concatenate([delta.at(keys_of[key]) for key in x0.keys])
    scale = np.max(np.abs(delta_gtsam))
    assert np.max(np.abs(delta_filter - delta_gtsam)) < 1e-9 * max(scale, 1.0) + 1e-12

    # information: the filter's RᵀR equals the graph's Hessian with λ eliminated (Schur complement)
    order = [keys_of[key] for key in x0.keys] + [gtsam.symbol("l", j) for j in range(len(landmarks))]
    ordering = gtsam.Ordering()
    for key in order:
        ordering.push_back(key)
    A, _ = lin.jacobian(ordering)
    H = A.T @ A
    n = x0.dim
    H_xx, H_xl, H_ll = H[:n, :n], H[:n, n:], H[n:, n:]
    info = H_xx - H_xl @ np.linalg.solve(H_ll, H_xl.T)
    info_filter = f.R.T @ f.R
    assert np.max(np.abs(info_filter - info)) < 1e-9 * np.max(np.abs(info))


def _information(graph_lin: gtsam.GaussianFactorGraph, keys) -> np.ndarray:
    ordering = gtsam.Ordering()
    for key in keys:
        ordering.push_back(key)
    A, _ = graph_lin.jacobian(ordering)
    return A.T @ A


def _prior_graph(state, R, keys_of):
    kinds = [gf.ROT if is_rotation(key) else gf.VEC for key in state.keys]
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gf.prior_factor(R, np.zeros(R.shape[0]), [keys_of[key] for key in state.keys], kinds,
                              [state.values[key] for key in state.keys]))
    return graph


def test_composition_and_marginalization_equal_gtsam_elimination(filter_mid_run):
    f, k = filter_mid_run
    k = k + 1
    pre, _, _ = _prepare(f, k)
    f.update(f.part("camera").linearizer(f.part("camera").schedule.get(k, [])))
    before, R_before = f.state.copy(), f.R.copy()
    keys_of = {key: gtsam.symbol("z", i) for i, key in enumerate(before.keys)}
    new_G = {("theta_G",): gtsam.symbol("y", 0), ("p_G",): gtsam.symbol("y", 1), ("g",): gtsam.symbol("y", 2)}

    # filter: Lemma 1 (R V⁻¹)
    V, G, W, _, _ = terms.compose(f.state, k)
    f.compose(V, G, W)
    info_filter = f.R.T @ f.R

    # GTSAM: the prior R on the old state + the composition as a (tight) factor to new global
    # variables; eliminating the old global state by QR leaves the information of the composed one.
    graph = _prior_graph(before, R_before, keys_of)
    values = _graph_of(f, before, keys_of)
    for key, gkey in new_G.items():
        v = f.state.values[key]
        values.insert(gkey, gtsam.Rot3(v) if is_rotation(key) else np.asarray(v, float))
    graph.add(gf.composition_factor((keys_of[("theta_G",)], keys_of[("p_G",)], keys_of[("g",)]),
                                    (keys_of[("R_rel", k)], keys_of[("p_rel", k)]),
                                    (new_G[("theta_G",)], new_G[("p_G",)], new_G[("g",)]), (1e-9, 1e-9, 1e-9)))
    lin = graph.linearize(values)
    old = gtsam.Ordering()
    for key in (("theta_G",), ("p_G",), ("g",)):
        old.push_back(keys_of[key])
    _, rest = lin.eliminatePartialSequential(old, gtsam.EliminateQR)
    after_keys = [new_G.get(key, keys_of[key]) for key in f.state.keys]
    info_gtsam = _information(rest, after_keys)
    assert np.max(np.abs(info_filter - info_gtsam)) < 1e-6 * np.max(np.abs(info_gtsam))

    # marginalization (Lemma 2) against GTSAM's QR elimination of the same blocks
    R_c, state_c = f.R.copy(), f.state.copy()
    keys_c = {key: after_keys[i] for i, key in enumerate(state_c.keys)}
    m_keys = terms.keys_to_marginalize(f.state, k, f.window)
    f.marginalize(f.state.columns(m_keys))
    f.state.remove(m_keys)
    lin = _prior_graph(state_c, R_c, keys_c).linearize(_graph_of(f, state_c, keys_c))
    elim = gtsam.Ordering()
    for key in m_keys:
        elim.push_back(keys_c[key])
    _, rest = lin.eliminatePartialSequential(elim, gtsam.EliminateQR)
    info_gtsam = _information(rest, [keys_c[key] for key in f.state.keys])
    assert np.max(np.abs(f.R.T @ f.R - info_gtsam)) < 1e-9 * np.max(np.abs(info_gtsam))


def test_iterated_update_converges_to_the_gtsam_optimum_of_the_step():
    """With a poor prediction (2 cm, 0.5° off), the paper's single update stays away from the
    minimum of prior + new terms; iterating converges to GTSAM's Levenberg-Marquardt optimum."""
    from factors.so3 import exp

    sim = simulate(SimConfig(duration=4.0, seed=2))
    results = {}
    for iterations in (0, 6):
        f = SquareRootFilter(sim.dataset, model_for(sim.dataset), window=10, init="groundtruth", iterations=iterations,
                             relinearize_above=None)
        f._initial_state()
        for k in range(1, 45):
            f._step(k)
        k = 45
        R_old, old_state = f.R.copy(), f.state.copy()
        pre = terms.preintegrate_step(f.state, f.model, f.ds, k)
        terms.append_prediction(f.state, pre, k)
        f.state.values[("p_rel", k)] = f.state.values[("p_rel", k)] + np.array([0.02, -0.01, 0.01])
        f.state.values[("R_rel", k)] = f.state.values[("R_rel", k)] @ exp(np.radians([0.5, 0.0, -0.3]))
        f.augment(pre, k)
        x0 = f.state.copy()
        batch = f.part("camera").linearizer(f.part("camera").schedule.get(k, []))
        f.update(batch)
        results[iterations] = (x0, f.state.copy(), batch, pre, R_old, old_state, f)
    x0, _, batch, pre, R_old, old_state, f = results[6]
    graph, values, keys_of = _step_graph(f, x0, old_state, R_old, pre, k, batch)
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(1e-14)
    params.setAbsoluteErrorTol(1e-14)
    params.setMaxIterations(100)
    opt = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    x_opt = x0.copy()
    for key in x0.keys:
        x_opt.values[key] = opt.atRot3(keys_of[key]).matrix() if is_rotation(key) else opt.atVector(keys_of[key])
    err = {it: np.max(np.abs(results[it][1].local(x_opt))) for it in results}
    assert err[6] < 1e-7, err
    assert err[0] > 100 * err[6], err
