"""The diagnosis on short simulated data: a hidden time offset is named, clean data is
consistent, the CLI follows CONVENTIONS §6. The full battery (all 11 effects, two at once, clean
seeds, degenerate motions) is a benchmark, not a test."""
from __future__ import annotations

import json
import math
import numpy as np
import pytest
from conftest import one_line_error, rvio2, simulated
from scipy.stats import chi2

from factors.effects import EFFECT_NAMES, get_effect
from rvio2_gtsam.diagnosis.effect_tests import (EffectTest, consistency_band, likelihood_ratio, log10_chi2_sf,
                                                rank, run_effect_tests, wald_test)
from rvio2_gtsam.diagnosis.explanations import SIGNATURES, explanation
from rvio2_gtsam.diagnosis.recording import FitRecord, LandmarkRecord, RecordingFilter
from rvio2_gtsam.estimator.model import model_for
from rvio2_gtsam.filter.srf import SquareRootFilter
from rvio2_gtsam.sim.simulate import SimConfig, simulate

SECTION6_KEYS = {"model", "chi2_per_dof", "consistent", "effects"}
EFFECT_KEYS = {"name", "statistic", "dof", "p_value", "observable", "estimate", "sigma", "explanation"}
DURATION = 8.0  # s: 1.5 s rest + ramp + ~5.5 s of handheld motion


# ------------------------------------------------------------------------------ fast unit tests
def _record(keys, nll, positions=None):
    """A FitRecord holding only landmark innovations ``keys`` with d² = ``nll`` (log det S = 0)."""
    n = len(keys)
    z = np.zeros(n)
    lm = LandmarkRecord(np.zeros(0, int), np.zeros(0, int), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2)),
                        np.asarray(nll, float), np.full(n, 3), np.ones(n, bool), np.zeros(n, int), z,
                        np.asarray(keys, int).reshape(n, 3))
    return FitRecord(None, lm, None, aiding_nll=positions or {})


def test_likelihood_ratio_uses_the_common_innovations_and_the_laplace_term():
    base = _record([(1, 0, 4), (2, 0, 5), (3, 1, 6)], [10.0, 20.0, 30.0], {("position", 7): (4.0, 3, 1.0)})
    refit = _record([(2, 0, 5), (3, 1, 6), (4, 2, 7)], [15.0, 5.0, 99.0], {("position", 7): (1.0, 3, 1.0)})
    P0 = np.diag([4.0, 9.0])
    # same posterior as prior and d = 0: the Laplace term vanishes; (1,0,4) and (4,2,7) are not common
    lr, lp, frac = likelihood_ratio(base, refit, np.zeros(2), P0, P0)
    assert lr == pytest.approx((20 + 30 + 5) - (15 + 5 + 2)) and frac == pytest.approx(3 / 4)
    assert lp == pytest.approx(log10_chi2_sf(lr, 2))
    # a tighter posterior and an estimate away from nominal: + log(det P0 / det P) + dᵀ P0⁻¹ d
    d, P = np.array([1.0, -3.0]), np.diag([0.04, 0.09])
    lr2, _, _ = likelihood_ratio(base, refit, d, P0, P)
    assert lr2 == pytest.approx(lr + math.log(36.0 / 0.0036) + 1 / 4 + 9 / 9)


def test_common_innovations_match_the_dict_of_records():
    """common_innovations (arrays, sorted keys) against the plain reading of the records as dicts: a
    key both hold with the same dof and finite values, the last record of a key recorded twice, in the
    base's order; random keys with repeats, other dofs, NaNs and two aiding sensors."""
    from rvio2_gtsam.diagnosis.recording import common_innovations

    def records(r):  # {key: (d² + log det S, dof)}, a later record of a key replacing an earlier one
        lm = r.landmarks
        out = {("landmark", *map(int, k)): (float(d + ld), int(n)) for k, d, ld, n in zip(lm.key, lm.d2, lm.logdet, lm.dof)}
        out.update({key: (d + ld, n) for key, (d, n, ld) in r.aiding_nll.items()})
        return out

    rng = np.random.default_rng(3)
    for _ in range(20):
        def rec(n):
            keys = rng.integers(0, 6, size=(n, 3))
            r = _record(keys, rng.normal(10, 3, n))
            r.landmarks.dof[:] = rng.choice([3, 5], n)
            r.landmarks.d2[rng.random(n) < 0.1] = np.nan
            r.aiding_nll.update({(s, int(t)): (float(rng.normal(3, 1)), int(rng.choice([1, 3])), 0.0)
                                 for s in ("position", "altimeter") for t in rng.integers(0, 5, 3) * 10**15})
            return r

        a, b = rec(40), rec(40)
        da, db = records(a), records(b)
        want = [k for k in da if k in db and da[k][1] == db[k][1] and np.isfinite(da[k][0]) and np.isfinite(db[k][0])]
        ta, tb = a.innovation_table(), b.innovation_table()
        ia, ib, n = common_innovations(ta, tb)
        assert n == len(da) and len(ia) == len(want) and np.all(np.diff(ia) > 0)
        assert sorted(ta.nll[ia] - tb.nll[ib]) == pytest.approx(sorted(da[k][0] - db[k][0] for k in want))
        assert sum(ta.nll[ia]) == pytest.approx(sum(da[k][0] for k in want))
    # two aiding sensors whose long names share their first 60 characters stay two
    long = "x" * 60
    a = _record([(1, 0, 4)], [1.0], {(long + "a", 5): (1.0, 1, 0.0), (long + "b", 5): (2.0, 1, 0.0)})
    b = _record([(1, 0, 4)], [1.0], {(long + "b", 5): (3.0, 1, 0.0)})
    ia, ib, n = common_innovations(a.innovation_table(), b.innovation_table())
    assert ia.tolist() == [0, 2] and ib.tolist() == [0, 1] and n == 3


def test_wald_statistic_is_the_mahalanobis_distance_from_nominal():
    """W = (θ − θ₀)ᵀ P⁻¹ (θ − θ₀), p = χ²_sf(W, dim), σ = √diag P, observable when σ/σ_prior < the
    ratio: computed by hand for a 2-parameter effect (focal_length, nominal from the model)."""
    from types import SimpleNamespace

    from rvio2_gtsam.diagnosis.effect_tests import OBSERVABLE_RATIO

    sim = simulated(duration=3.0, seed=1)
    model = model_for(sim.dataset)
    e = get_effect("focal_length")
    theta0 = np.asarray(e.nominal_value(model.nominal), float)
    d = np.array([0.8, -0.3])
    P = np.array([[0.04, 0.01], [0.01, 0.09]])
    res = SimpleNamespace(effects={"focal_length": (theta0 + d)[None]}, chi2_per_dof=1.0)
    refit = SimpleNamespace(result=res, effect_cov={"focal_length": P}, chi2_per_dof_ungated=1.0,
                            gated_fraction=0.0, seconds=0.0)
    t = wald_test("focal_length", model, refit)
    W = float(d @ np.linalg.solve(P, d))
    assert t.statistic == pytest.approx(W, rel=1e-12) and t.dof == 2
    assert t.p_value == pytest.approx(chi2.sf(W, 2), rel=1e-9)
    assert t.sigma == pytest.approx(np.sqrt(np.diag(P)).tolist(), rel=1e-12)
    assert t.observable == bool(np.all(np.sqrt(np.diag(P)) / e.prior_sigma < OBSERVABLE_RATIO))
    assert t.estimate == pytest.approx((theta0 + d).tolist())


def test_decision_threshold_is_bonferroni_over_the_candidates():
    from rvio2_gtsam.diagnosis.effect_tests import ALPHA, decision_threshold

    assert decision_threshold(ALPHA, 11) == pytest.approx(ALPHA / 11)
    assert decision_threshold(ALPHA, 1) == pytest.approx(ALPHA)


def test_log10_p_is_accurate_and_finite_beyond_underflow():
    for x, k in [(3.0, 1), (30.0, 3), (400.0, 6), (1200.0, 9)]:
        assert log10_chi2_sf(x, k) == pytest.approx(chi2.logsf(x, k) / math.log(10), rel=1e-3)
    big = [log10_chi2_sf(x, 1) for x in (2e3, 5e4, 1e5)]
    assert all(np.isfinite(big)) and big[0] > big[1] > big[2]
    assert log10_chi2_sf(5e4, 1) == pytest.approx(-5e4 / 2 / math.log(10), rel=1e-3)


def test_ranking_observable_first_then_p_then_fit():
    t = [EffectTest("a", 1, log10_p=-50, observable=False, chi2_per_dof_ungated=1.0),
         EffectTest("b", 1, log10_p=-3, observable=True, chi2_per_dof_ungated=2.0),
         EffectTest("c", 1, log10_p=-40, observable=True, chi2_per_dof_ungated=3.0),
         EffectTest("d", 1, log10_p=-40, observable=True, chi2_per_dof_ungated=1.0),
         EffectTest("e", 1, log10_p=-90, observable=True, diverged=True, chi2_per_dof_ungated=5.0),
         EffectTest("f", 1, error="ValueError: x"),
         EffectTest("g", 1, log10_p=-80, observable=True, plausible=False, chi2_per_dof_ungated=1.0)]
    assert [x.name for x in rank(t)] == ["d", "c", "b", "g", "e", "a", "f"]


def test_band_and_explanations():
    lo, hi = consistency_band(40000)
    assert 0.8 < lo < 0.9 and 1.1 < hi < 1.2
    assert set(SIGNATURES) == set(EFFECT_NAMES)
    assert "image speed" in SIGNATURES["time_offset"] and "row" in SIGNATURES["rolling_shutter"]
    assert "radius" in SIGNATURES["radial_distortion"] and "angular rate" in SIGNATURES["gyro_intrinsics"]
    assert "not a finding" in explanation("gyro_intrinsics", observable=False)


def test_unknown_effect_in_with_exits_2_with_one_line(tmp_path):
    r = rvio2("diagnose", tmp_path / "nowhere", "--with", "time_ofset", "--out", tmp_path / "out")
    one_line_error(r, "unknown effect 'time_ofset'", "time_offset")
    assert not (tmp_path / "out").exists()


def test_missing_dataset_exits_2_and_writes_nothing(tmp_path):
    r = rvio2("diagnose", tmp_path / "nowhere", "--out", tmp_path / "out")
    one_line_error(r, f"{tmp_path / 'nowhere'}: data set folder not found")
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------------------ the demo: a hidden time offset (CLI)
@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """``rvio2 demo --duration 8``: simulate a hidden 10 ms time offset, diagnose through the data set
    as written and read back, add the first-ranked effect, refit (the README's first command, short)."""
    root = tmp_path_factory.mktemp("demo")
    r = rvio2("demo", "--duration", DURATION, "--out", root / "demo")
    assert r.returncode == 0, r.stderr[-2000:]
    out = root / "demo"
    return (out, r.stdout, json.loads((out / "demo.json").read_text()),
            json.loads((out / "diagnosis" / "diagnosis.json").read_text()))


def test_diagnosis_json_and_report_have_their_fields(demo):
    out, _, _, js = demo
    d = out / "diagnosis"
    assert SECTION6_KEYS <= set(js) and js["model"] == [] and js["held"] == []
    section5 = {n for n in EFFECT_NAMES if get_effect(n).sensor in ("imu", "camera")}  # no position sensor here
    assert len(js["effects"]) == len(section5) and {e["name"] for e in js["effects"]} == section5
    for e in js["effects"]:
        assert EFFECT_KEYS <= set(e), e["name"]
        assert len(e["estimate"]) == len(e["sigma"]) == e["dof"] and all(s > 0 for s in e["sigma"])
        stopped = e["stopped_at"] is not None  # a diverging refit stopped early: no test, no p-value
        assert isinstance(e["observable"], bool) and e["explanation"]
        assert (e["p_value"] is None and e["diverged"]) if stopped else 0.0 <= e["p_value"] <= 1.0
    html = (d / "report.html").read_text()
    assert js["figures"]
    for f in js["figures"].values():
        assert (d / f).is_file() and (d / f).stat().st_size > 10_000 and f in html
    assert js["verdict"] in html and "time_offset" in html
    assert not any(p.name.startswith(".") for p in out.parent.iterdir())  # no partial folder left
    from rvio2_gtsam.diagnosis.report_checks import check_report

    assert check_report(d) == []  # the page, its figures and diagnosis.json tell one story
    from rvio2_gtsam.diagnosis.browser import check_page, find_chromium

    if find_chromium() is not None:  # and the page draws every figure, readable, at 1400 px
        page = check_page(d / "report.html", width=1400)
        assert all(i["ok"] and i["shown"] >= 0.6 * i["width"] for i in page["images"]), page["images"]


def test_hidden_time_offset_is_ranked_first_and_the_error_falls(demo):
    _, stdout, summary, js = demo
    first = js["effects"][0]
    assert first["name"] == "time_offset" and first["observable"] and first["finding"]
    assert first["p_value"] < 1e-3 and not js["consistent"]
    assert abs(first["estimate"][0] - 0.010) < 3 * first["sigma"][0]
    assert first["sigma"][0] < 0.002  # a 10 ms offset measured to better than 2 ms, not merely "within 3σ"
    assert js["verdict"] == "add time_offset" and first["absorbed_by"] is None
    for e in js["effects"][1:]:  # the other findings absorb the same misfit, listed under it
        assert e["absorbed_by"] in (None, "time_offset"), e["name"]
        if e["recommended"]:
            assert e["absorbed_by"] == "time_offset", e["name"]
    a = js["after"]
    assert a["added"] == "time_offset" and a["chi2_per_dof"] < js["chi2_per_dof"]
    lo, hi = js["chi2_band"]
    assert lo <= a["chi2_per_dof"] <= hi, (a["chi2_per_dof"], (lo, hi))
    assert a["ate_m"] < 0.8 * js["ate_m"], (a["ate_m"], js["ate_m"])
    assert summary["found_hidden"] and summary["added"] == "time_offset" and summary["truth"] == [0.010]
    assert summary["chi2_per_dof_after"] < summary["chi2_per_dof_before"] and summary["ate_m_after"] < summary["ate_m_before"]
    for step in ("1. simulate", "2. diagnose", "3. add the first-ranked effect", "4. refit", "ATE"):
        assert step in stdout, step


# ------------------------------------------------------------------------------ clean data (library)
@pytest.fixture(scope="module")
def clean():
    sim = simulated(duration=DURATION, seed=5)
    return sim, run_effect_tests(sim.dataset, model_for(sim.dataset))


def test_clean_data_is_consistent(clean):
    _, c = clean
    lo, hi = c.band
    assert lo <= c.base.chi2_per_dof_ungated <= hi
    assert not any(t.finding for t in c.tests), [(t.name, t.p_value) for t in c.tests if t.finding]
    assert c.consistent


def test_recording_filter_is_the_square_root_filter(clean):
    # the first 60 steps of both filters, with effects held (the estimates must not change); among them
    # gyro_g_sensitivity, whose start prior the diagnosis's filter once set apart (factors/rest_prior.py)
    sim, _ = clean
    model = model_for(sim.dataset, ["time_offset", "gyro_g_sensitivity"])
    plain = SquareRootFilter(sim.dataset, model).run(max_steps=60)
    from rvio2_gtsam.filter import terms

    class Checked(RecordingFilter):  # imu_rows's residual where the record is taken
        full: list = []

        def update(self, linearize):
            super().update(linearize)
            self.full.append(terms.imu_rows(self.state, self.model, self.pre, self.k_new)[0])

    rec = Checked(sim.dataset, model)
    mine = rec.run(max_steps=60)
    assert mine.chi2 == pytest.approx(plain.chi2, rel=1e-12) and mine.dof == plain.dof and mine.dof > 0
    np.testing.assert_allclose(mine.p_G_I, plain.p_G_I, atol=1e-12)
    np.testing.assert_allclose(mine.effects["time_offset"], plain.effects["time_offset"], atol=1e-15)
    np.testing.assert_allclose(mine.effects["gyro_g_sensitivity"], plain.effects["gyro_g_sensitivity"], atol=1e-15)
    assert mine.skipped == plain.skipped and len(rec._lm) >= mine.skipped["chi2_gate"]
    # the IMU record (residual without Jacobians, samples by sorted search) is imu_rows's residual at the
    # updated state and the interval's mean measurements
    assert len(rec._imu) == len(rec.full) > 50
    np.testing.assert_allclose(np.array([x[1] for x in rec._imu]), np.array(rec.full), rtol=1e-12, atol=1e-12)
    imu, t = sim.dataset.imu, sim.dataset.images.t_ns
    for k, _, gyro, accel in rec._imu:
        sel = (imu.t_ns >= t[k - 1]) & (imu.t_ns <= t[k])
        np.testing.assert_allclose(np.r_[gyro, accel], np.r_[imu.gyro[sel].mean(0), imu.accel[sel].mean(0)], rtol=1e-14)


def test_planar_motion_reproduces_the_degenerate_motions_of_tables_2_and_3():
    """Self-calibration paper Tables 2–3 on planar motion (yaw only: one rotation axis k, constant
    specific force along k, which is IMU x here): D_w entries not on k's row, T_g's column of k and the
    lever arm along k are unobservable; t_d and the extrinsic rotation stay observable."""
    from rvio2_gtsam.diagnosis.effect_tests import run_fits, wald_test

    sim = simulate(SimConfig(trajectory="planar", duration=DURATION, seed=0))
    ds, model = sim.dataset, model_for(sim.dataset)
    k = int(np.argmax(ds.imu.gyro.std(axis=0)))  # the rotation axis in I
    names = ["gyro_intrinsics", "gyro_g_sensitivity", "extrinsic_translation", "time_offset", "extrinsic_rotation"]
    fits = run_fits(ds, [model.with_effect(n) for n in names])
    t = {n: wald_test(n, model, f) for n, f in zip(names, fits)}
    ratio = {n: np.array(x.sigma_ratio) for n, x in t.items()}
    # D_w = [[d1, d2, d4], [0, d3, d5], [0, 0, d6]], ω = D_w ω_m with ω_m non-zero on axis k only:
    # only column k of D_w is informed (Table 2: constant ω_j makes the entries that multiply it unobservable)
    informed = {0: [0], 1: [1, 2], 2: [3, 4, 5]}[k]
    assert np.all(ratio["gyro_intrinsics"][informed] < 0.5)
    assert np.all(np.delete(ratio["gyro_intrinsics"], informed) > 0.5)
    assert np.all(ratio["gyro_g_sensitivity"][3 * k:3 * k + 3] > 0.5)  # T_g column k (constant a_k = g)
    assert ratio["extrinsic_translation"][k] > 0.5 and np.all(np.delete(ratio["extrinsic_translation"], k) < 0.5)
    assert not t["gyro_intrinsics"].observable and not t["gyro_g_sensitivity"].observable
    assert not t["extrinsic_translation"].observable
    assert t["time_offset"].observable and t["extrinsic_rotation"].observable
