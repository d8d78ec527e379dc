"""Drifting effects: an effect held as a random walk in both filters and the
smoother, simulated drifting (random walk or linear, e.g. a 200 ppm camera clock), and the
diagnosis's test that tells a drifting effect from a constant one (diagnosis/drift.py)."""
from __future__ import annotations

import numpy as np
import pytest

from conftest import simulated

from rvio2_gtsam.estimator.model import model_for
from rvio2_gtsam.estimator.run import run_estimator


def test_square_root_diffusion_equals_the_covariance_form():
    """SRF.diffuse (augment with x' = x + w, marginalize x) gives (RᵀR)⁻¹ + W on the columns, exactly."""
    from rvio2_gtsam.filter.srf import SquareRootFilter

    rng = np.random.default_rng(0)
    A = rng.normal(size=(12, 9))
    f = SquareRootFilter.__new__(SquareRootFilter)
    f.dtype = np.dtype(float)
    f.R = np.linalg.qr(A, mode="r")
    P = np.linalg.inv(f.R.T @ f.R)
    cols, var = np.array([2, 5, 6]), np.array([0.3, 0.01, 2.0])
    f.diffuse(cols, var)
    expect = P.copy()
    expect[cols, cols] += var
    assert np.allclose(f.covariance(np.arange(9)), expect, rtol=1e-10, atol=1e-12)
    assert np.allclose(np.tril(f.R, -1), 0.0)


def test_square_root_linear_drift_equals_the_covariance_form():
    """SRF.drift (R' = qr(R F⁻¹)) and the EKF's (F P Fᵀ) give the same covariance as F P Fᵀ computed
    directly, F = I + Δt E with E the rate columns into the effect columns."""
    from rvio2_gtsam.filter.ekf import RobocentricEKF
    from rvio2_gtsam.filter.srf import SquareRootFilter

    rng = np.random.default_rng(1)
    f = SquareRootFilter.__new__(SquareRootFilter)
    f.dtype = np.dtype(float)
    f.R = np.linalg.qr(rng.normal(size=(14, 10)), mode="r")
    P = np.linalg.inv(f.R.T @ f.R)
    eff, rate, dt = np.array([3, 4]), np.array([8, 9]), 0.05
    F = np.eye(10)
    F[eff, rate] = dt
    expect = F @ P @ F.T
    f.drift(eff, rate, dt)
    assert np.allclose(f.covariance(np.arange(10)), expect, rtol=1e-10, atol=1e-12)
    assert np.allclose(np.tril(f.R, -1), 0.0)
    e = RobocentricEKF.__new__(RobocentricEKF)
    e.dtype = np.dtype(float)
    e.P = P.copy()
    e.drift(eff, rate, dt)
    assert np.allclose(e.P, expect, rtol=1e-12, atol=1e-14)


def test_linear_drift_held_by_filter_ekf_and_smoother_recovers_the_rate():
    """A camera clock 2 ms late and 1000 ppm fast (5 s): held as a linear drift (--drift), the filter and the
    EKF agree to 1e-6 and the smoother within 0.5σ, each rate within 3σ of the truth."""
    sim = simulated(duration=5.0, seed=3, features=30, effects={"time_offset": [0.002]}, drifts={"time_offset": 1e-3})
    model = model_for(sim.dataset).with_drift("time_offset")
    assert model.drifts == ("time_offset",) and model.time_variation("time_offset") == "linear"
    rates = {}
    for name in ("filter", "ekf", "smoother"):
        r = run_estimator(name, sim.dataset, model).extra["effect_rates"]["time_offset"]
        rates[name] = (r["rate"][0], r["sigma"][0])
        assert abs(r["rate"][0] - 1e-3) < 3 * r["sigma"][0], (name, r)
    (rf, sf), (re, se), (rs, ss) = rates["filter"], rates["ekf"], rates["smoother"]
    assert abs(rf - re) < 1e-4 * sf and abs(sf / se - 1) < 1e-6, rates  # one algebra in two forms
    assert abs(rf - rs) < 0.5 * sf and abs(sf / ss - 1) < 0.15, rates
    with pytest.raises(ValueError, match="random walk"):
        model_for(sim.dataset).with_walk("time_offset", 1e-3).with_drift("time_offset")


def test_model_with_walk_holds_the_effect_and_rejects_bad_densities():
    ds = simulated(duration=4.0, seed=1, features=30).dataset
    m = model_for(ds).with_walk("time_offset", 1e-3)
    assert m.effects == ("time_offset",) and m.walks == {"time_offset": 1e-3}
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="random-walk density"):
            model_for(ds).with_walk("time_offset", bad)


def test_simulated_clock_drift_shifts_the_image_stamps_by_the_drift():
    """A camera clock 200 ppm fast: image k, exposed at IMU time τ_k + t_d (τ_k the stamp without drift),
    is stamped τ_k − 2e-4 (τ_k − t0): the stamps run slow against the IMU by the drift, in numbers."""
    base = simulated(duration=6.0, seed=3, features=30, effects={"time_offset": [0.004]})
    drift = simulated(duration=6.0, seed=3, features=30, effects={"time_offset": [0.004]}, drifts={"time_offset": 2e-4})
    t0 = base.t0_ns
    lag = (base.dataset.images.t_ns - drift.dataset.images.t_ns) * 1e-9
    expect = 2e-4 * (base.dataset.images.t_ns - t0) * 1e-9
    assert np.max(np.abs(lag - expect)) < 1e-9 and lag[-1] > 1e-3
    assert np.array_equal(base.dataset.tracks.uv, drift.dataset.tracks.uv)  # same pixels, new stamps


def test_simulated_walk_has_the_density_asked_for():
    """The random walk's increments over 0.1 s: variance q² × 0.1 (one realization per effect and seed)."""
    from rvio2_gtsam.sim.sensors import SimulatedRun
    from rvio2_gtsam.sim.trajectory import builtin_trajectory

    run = SimulatedRun(builtin_trajectory("handheld", 600.0, np.eye(3)), 0, None, {"altimeter_bias": 0.05}, {}, seed=4)
    t = np.arange(0.0, 590.0, 0.1)
    v = run.variation("altimeter_bias", t)[:, 0]
    assert v[0] == 0.0 and np.allclose(run.variation("altimeter_bias", t)[:, 0], v)
    ratio = np.var(np.diff(v)) / (0.05**2 * 0.1)
    assert 0.93 < ratio < 1.07, ratio  # 5900 increments: ±4 % at 2σ
    assert run.variation("time_offset", t) is None


@pytest.fixture(scope="module")
def walking_bias():
    """5 s with an altimeter whose bias walks at 0.15 m/√s (and starts at 0.5 m)."""
    return simulated(duration=5.0, seed=2, features=30, sensors=("baro0",), effects={"altimeter_bias": [0.5]},
                     walks={"altimeter_bias": 0.15})


def test_walk_held_by_filter_ekf_and_smoother_tracks_the_drift(walking_bias):
    """Held as a walk of the true density, every estimator follows the bias to within 3σ at the end,
    the three agree, and the constant model fits the heights worse."""
    sim = walking_bias
    ds = sim.dataset
    truth_end = 0.5 + sim.run.variation("altimeter_bias", [(ds.images.t_ns[-1] - sim.t0_ns) * 1e-9])[0, 0]
    model = model_for(ds).with_walk("altimeter_bias", 0.15)
    out = {}
    for name in ("filter", "ekf", "smoother"):
        res = run_estimator(name, ds, model)
        b, s = res.effects["altimeter_bias"][-1, 0], res.effect_sigmas["altimeter_bias"][-1, 0]
        assert abs(b - truth_end) < 3 * s, (name, b, s, truth_end)
        out[name] = (b, s, res.chi2_by_term["altimeter"])
    (bf, sf, _), (be, se, _), (bs, ss, _) = out["filter"], out["ekf"], out["smoother"]
    assert abs(bf - be) < 1e-6 and abs(sf / se - 1) < 1e-6, out  # same algebra in two forms
    assert abs(bf - bs) < 0.5 * sf and abs(sf / ss - 1) < 0.15, out
    const = run_estimator("filter", ds, model_for(ds, ["altimeter_bias"]))
    c_walk, d_walk = out["filter"][2]
    c_const, d_const = const.chi2_by_term["altimeter"]
    assert c_const / d_const > 1.3 * c_walk / d_walk, (c_const / d_const, c_walk / d_walk)


def test_drift_test_tells_a_drifting_bias_from_a_constant_one(walking_bias):
    """diagnosis/drift.py on the verdict's refit: the walking bias drifts, a constant bias does not."""
    from rvio2_gtsam.diagnosis.drift import drift_tests
    from rvio2_gtsam.diagnosis.recording import fit

    constant = simulated(duration=5.0, seed=2, features=30, sensors=("baro0",), effects={"altimeter_bias": [0.5]})
    verdicts = {}
    for label, sim in (("walking", walking_bias), ("constant", constant)):
        ds = sim.dataset
        model = model_for(ds, ["altimeter_bias"])
        (t,) = drift_tests(ds, [("altimeter_bias", "added", model, fit(ds, model))], window=15, init="rest", workers=2)
        verdicts[label] = t
    ramp = simulated(duration=5.0, seed=2, features=30, sensors=("baro0",), effects={"altimeter_bias": [0.5]},
                     drifts={"altimeter_bias": 0.2})
    model = model_for(ramp.dataset, ["altimeter_bias"])
    (verdicts["linear"],) = drift_tests(ramp.dataset, [("altimeter_bias", "added", model, fit(ramp.dataset, model))],
                                        window=15, init="rest", workers=2)
    w, c, lin = verdicts["walking"], verdicts["constant"], verdicts["linear"]
    assert w.drifting and w.kind == "walk" and max(w.gains) > w.threshold and "--walk altimeter_bias=" in w.words, w.words
    assert not c.drifting and c.kind == "constant" and max(c.gains) < c.threshold and "constant" in c.words, c.words
    assert c.linear_gain < c.linear_threshold, c.words
    # a bias ramp of 0.2 m/s: linear, not a walk, its rate within 3σ, and the option that holds it
    assert lin.kind == "linear" and lin.linear_gain > lin.linear_threshold and lin.option == "--drift altimeter_bias"
    assert lin.linear_gain >= max(lin.gains), lin.words
    assert abs(lin.rate[0] - 0.2) < 3 * lin.rate_sigma[0], (lin.rate, lin.rate_sigma)
    assert "drifts linearly at" in lin.words and "m/s" in lin.words, lin.words


def test_an_inconclusive_drift_test_fits_no_walk(monkeypatch):
    """A constant fit above the consistency band: the answer is "inconclusive" whatever a walk would
    gain, so drift_tests fits none (no run_fits call), and says so in words, JSON-safe gains."""
    from rvio2_gtsam.diagnosis import effect_tests
    from rvio2_gtsam.diagnosis.drift import drift_tests
    from rvio2_gtsam.diagnosis.recording import fit

    ds = simulated(duration=3.0, seed=2, features=30, effects={"time_offset": [0.01]}).dataset
    model = model_for(ds, ["time_offset"])
    fit_c = fit(ds, model)
    monkeypatch.setattr(effect_tests, "run_fits", lambda *a, **k: pytest.fail("a walk was fitted"))
    band = (0.5, 0.9 * fit_c.chi2_per_dof_ungated)  # the constant fit just above it
    (t,) = drift_tests(ds, [("time_offset", "added", model, fit_c)], window=15, init="rest", workers=2, band=band)
    assert not t.conclusive and not t.drifting and t.walk == {}
    assert len(t.gains) == len(t.densities) == 2 and all(np.isnan(g) for g in t.gains)
    assert "inconclusive" in t.words and "none was fitted" in t.words, t.words


@pytest.mark.slow
def test_diagnosis_tells_a_200_ppm_clock_drift_from_a_constant_offset(tmp_path):
    """rvio2 diagnose with time_offset held: a camera clock drifting 200 ppm is reported drifting,
    a constant 5 ms offset constant (10 s handheld each)."""
    import json

    from conftest import rvio2

    out = {}
    for label, extra in (("drift", ["--effect-drift", "time_offset=2e-4"]), ("constant", [])):
        ds = tmp_path / label
        assert rvio2("simulate", "--out", ds, "--duration", "10", "--seed", "1", "--effect", "time_offset=0.005",
                     *extra).returncode == 0
        r = rvio2("diagnose", ds, "--with", "time_offset", "--out", tmp_path / f"{label}_diag")
        assert r.returncode == 0, r.stderr
        out[label] = json.loads((tmp_path / f"{label}_diag" / "diagnosis.json").read_text())
    (d,) = [t for t in out["drift"]["drift_tests"] if t["name"] == "time_offset"]
    (c,) = [t for t in out["constant"]["drift_tests"] if t["name"] == "time_offset"]
    assert d["drifting"] and not c["drifting"], (d, c)
    assert "drift.png" in out["drift"]["figures"].values()


def test_bad_walk_and_drift_options_are_one_line_errors(tmp_path):
    from conftest import one_line_error, rvio2

    ds = tmp_path / "ds"
    assert rvio2("simulate", "--out", ds, "--duration", "4", "--features", "20").returncode == 0
    one_line_error(rvio2("run", ds, "--walk", "time_offset=0", "--out", tmp_path / "r"), "--walk", "> 0")
    one_line_error(rvio2("run", ds, "--walk", "offset=1e-3", "--out", tmp_path / "r"), "unknown effect 'offset'")
    one_line_error(rvio2("simulate", "--out", tmp_path / "s", "--duration", "4", "--effect-drift", "focal_length=1"),
                   "the simulator makes these effects drift", "time_offset", "not focal_length")
    one_line_error(rvio2("simulate", "--out", tmp_path / "s", "--duration", "4", "--effect-walk", "altimeter_bias=0.1"),
                   "not altimeter_bias")  # only with --sensor baro0
    assert not (tmp_path / "r").exists() and not (tmp_path / "s").exists()
