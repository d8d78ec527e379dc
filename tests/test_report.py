"""The diagnosis report: grouping of findings that absorb the same misfit, figures that
cannot mislead, tables a reader can trust. Fast: the fits are synthetic FitRecords fed through the
real pipeline (``run_effect_tests`` with ``run_fits`` replaced), so every statistic, the grouping,
diagnosis.json, the figures and report.html are the code's own; no filter runs."""
from __future__ import annotations

import json
import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.stats import chi2

import rvio2_gtsam.diagnosis.effect_tests as et
from rvio2_gtsam.diagnosis import pool as fit_pool
from factors.calibration import Calibration, CameraIntrinsics
from factors.effects import get_effect
from factors.imu_term import ImuNoise
from rvio2_gtsam.diagnosis.effect_tests import EffectTest, absorbed_share, group_findings, rank, verdict
from rvio2_gtsam.diagnosis.recording import FitRecord, ImuRecord, LandmarkRecord
from rvio2_gtsam.diagnosis.report_figures import FIGURE_PARTS
from rvio2_gtsam.diagnosis.report_html import _html
from rvio2_gtsam.diagnosis.outcome import dataset_name
from rvio2_gtsam.diagnosis.report import diagnose, diagnosis_json, write_diagnosis
from rvio2_gtsam.diagnosis.words import fmt_num, fmt_pm, status_words
from rvio2_gtsam.diagnosis.terminal import summary_lines
from rvio2_gtsam.estimator.model import Model
from rvio2_gtsam.estimator.result import EstimatorResult

W, H = 752, 480
N_IMG, N_LM, M_OBS = 120, 400, 5  # images, landmarks, observations per landmark
RATE = 20.0


def _camera():
    return CameraIntrinsics(W, H, 458.0, 457.0, 367.0, 248.0, dist=[-0.28, 0.07, 0.0002, 0.00002])


def _model():
    return Model(nominal=Calibration(camera=_camera()), imu_noise=ImuNoise(1.7e-4, 1.9e-5, 2e-3, 3e-3))


def _fit(rng, names_values: dict, misfit_a: float, misfit_b: float, noise_scale: float = 1.0) -> FitRecord:
    """A synthetic fit: landmarks whose d² is χ²(dof)·noise_scale plus ``misfit_a`` on the first 60 %
    (the "fast motion" landmarks: time-offset-like, residual along the image velocity) and ``misfit_b``
    on the last 10 % (a second, distinct misfit); effects ``{name: (value, sigma)}`` held."""
    r = np.random.default_rng(0)  # the same measurements in every fit
    dof = np.full(N_LM, 2 * M_OBS - 3)
    base_d2 = chi2.rvs(dof, random_state=r)
    a = np.arange(N_LM) < 0.6 * N_LM
    b = np.arange(N_LM) >= 0.9 * N_LM
    d2 = base_d2 * noise_scale + misfit_a * a * dof + misfit_b * b * dof + 0.05 * rng.standard_normal(N_LM)
    step = np.sort(r.integers(10, N_IMG, N_LM))
    keys = np.c_[np.arange(N_LM), np.zeros(N_LM, int), step]
    lm = np.repeat(np.arange(N_LM), M_OBS)
    uv = np.c_[r.uniform(0, W, lm.size), r.uniform(0, H, lm.size)]
    vel = r.normal(0.0, 300.0, (lm.size, 2))
    tau = 2e-3 * np.sqrt(misfit_a)
    shift = np.array([0.8, -0.6]) * np.sqrt(misfit_b)  # the b-misfit: a shift of the whole image
    res = -vel * tau * a[lm][:, None] + shift * b[lm][:, None] + r.normal(0.0, 1.0, (lm.size, 2))
    L = LandmarkRecord(lm, np.clip(step[lm] - r.integers(0, 5, lm.size), 0, N_IMG - 1), uv, res, vel,
                       d2, dof, d2 < chi2.ppf(0.95, dof), step, np.zeros(N_LM), keys)
    S = N_IMG - 1
    imu = ImuRecord(np.arange(1, N_IMG), 0.01 * r.standard_normal((S, 15)), r.normal(0, 0.5, (S, 3)),
                    r.normal(0, 2.0, (S, 3)) + [9.81, 0, 0])
    t_ns = (np.arange(N_IMG) * 1e9 / RATE).astype(np.int64)
    effects, sigmas, cov = {}, {}, {}
    decay = 1.0 + 20.0 * np.exp(-np.arange(N_IMG) / 15.0)
    for name, (value, sigma) in names_values.items():
        e = get_effect(name)
        nominal = e.nominal_value(_model().nominal)
        v = np.asarray(value, float).reshape(-1)
        s = np.broadcast_to(np.asarray(sigma, float), v.shape)
        sig_t = np.minimum(s[None, :] * decay[:, None], e.prior_sigma)
        effects[name] = nominal[None, :] + (v - nominal)[None, :] * (1 - np.exp(-np.arange(N_IMG) / 10.0))[:, None]
        sigmas[name] = sig_t
        cov[name] = np.diag(s ** 2)
    result = EstimatorResult("filter", tuple(names_values), t_ns, np.repeat(np.eye(3)[None], N_IMG, 0),
                             np.zeros((N_IMG, 3)), np.zeros((N_IMG, 3, 3)), np.zeros((N_IMG, 3, 3)), effects, sigmas,
                             chi2=float(d2[L.accepted].sum()), dof=int(dof[L.accepted].sum()),
                             extra={"time_origin_ns": 0, "time_origin": "the first image", "first_image": 0})
    return FitRecord(result, L, imu, cov, 1.0)


# candidate -> (estimate, σ, misfit left on the "a" landmarks, misfit left on the "b" landmarks)
WORLD = {
    "time_offset": (0.010, 1e-4, 0.0, 1.0),  # explains the a-misfit entirely
    "rolling_shutter": (0.013, 2e-4, 1.2, 1.0),  # absorbs part of the same a-misfit
    "principal_point": ([371.0, 244.0], 0.2, 2.0, 0.0),  # explains the distinct b-misfit only
    "focal_length": ([458.0, 457.0], 0.3, 2.5, 1.3),  # at nominal, its refit worse than the model: diverged
    "gyro_intrinsics": ([1, 0, 1, 0, 0, 1], 0.02, 2.0, 1.0),  # posterior σ = prior σ: unobservable
}


def _dataset(root, truth=True):
    if truth:
        (root / "truth.json").write_text(json.dumps({
            "trajectory": "handheld", "duration_s": 6.0, "seed": 3, "hidden_effects": {"time_offset": [0.01]},
            "effects": {"time_offset": {"value": [0.01]}, "rolling_shutter": {"value": [0.0]},
                        "principal_point": {"value": [367.0, 248.0]}}}))
    imu_t = (np.arange(0, N_IMG / RATE, 0.005) * 1e9).astype(np.int64)
    return SimpleNamespace(root=root, imu=SimpleNamespace(t_ns=imu_t), images=SimpleNamespace(t_ns=imu_t[::10]),
                           tracks=SimpleNamespace(t_ns=np.zeros(N_LM * M_OBS), feature_id=np.repeat(np.arange(N_LM), M_OBS)),
                           aiding={}, groundtruth=None, sensors=("imu", "camera"))


def _diagnose(tmp_path, monkeypatch, world=WORLD, noise_scale=1.0, truth=True, base_misfit=(2.0, 1.0)):
    """``diagnose`` on the synthetic fits of ``world`` (candidate -> estimate, σ, misfit left)."""
    rng = np.random.default_rng(1)
    monkeypatch.setattr(et, "candidate_effects", lambda model: (list(world), {"extrinsic_rotation": "not in this test"}))

    def run_fits(dataset, models, *args, **kwargs):
        out = []
        for m in models:
            if not m.effects:
                out.append(_fit(rng, {}, *base_misfit, noise_scale))
                continue
            name = m.effects[-1]
            v, s, ma, mb = world[name]
            if name == "gyro_intrinsics":
                s = get_effect(name).prior_sigma
            out.append(_fit(rng, {name: (v, s)}, ma, mb, noise_scale))
        return out

    monkeypatch.setattr(et, "run_fits", run_fits)
    root = tmp_path / ".demo.partial-x1" / "dataset"
    root.mkdir(parents=True)
    d = diagnose(_dataset(root, truth), _model(), workers=1)  # the fits are fakes: no pool of workers
    return d


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """The whole report (figures included) once for the module: rendering is the slow part."""
    tmp = tmp_path_factory.mktemp("report")
    with pytest.MonkeyPatch.context() as mp:
        d = _diagnose(tmp, mp)
    out = tmp / "out"
    js = write_diagnosis(out, d, _camera(), command=["rvio2", "diagnose", "ds dir", "--out", "out"])
    return d, js, out


def _page(d):
    """diagnosis.json and report.html without rendering the figures."""
    js = diagnosis_json(d, None, _camera(), command="rvio2 diagnose x --out out")
    return js, _html(d, js, {})


# ------------------------------------------------------------------------------ grouping
def test_absorbed_share_is_the_part_of_what_one_refit_explains_that_the_other_removes_too():
    e1, e2 = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    r = {1: 2 * e1 + e2, 2: 2 * e2, 3: e1}  # the model's residual
    x = {k: (d, r[k]) for k, d in {1: 2 * e1, 2: 0 * e1, 3: 0 * e1}.items()}  # x removes the e1-part at 1
    y = {k: (d, r[k]) for k, d in {1: e1, 2: 0 * e1, 3: 0 * e1}.items()}  # y removes half of the same
    z = {k: (d, r[k]) for k, d in {1: e2, 2: 2 * e2, 3: 0 * e1}.items()}  # z removes the e2-parts
    assert absorbed_share(y, x) == pytest.approx(1.0)  # all y explains, x explains too
    assert absorbed_share(z, x) == pytest.approx(0.0)  # x leaves what z explains: distinct
    assert absorbed_share(x, y) == pytest.approx(0.5)  # y removes half of what x explains
    noisy = {k: (d + (0.3 * e2 if k == 3 else 0), rk) for k, (d, rk) in y.items()}  # noise ⟂ residual
    assert absorbed_share(noisy, x) == pytest.approx(1.0)
    assert np.isnan(absorbed_share({4: (e1, e1)}, x))  # nothing in common


def test_group_findings_puts_the_absorbing_effect_under_the_one_that_explains_the_data(monkeypatch):
    base = SimpleNamespace()
    kw = dict(finding=True, recommended=True, observable=True)
    t = [EffectTest("x", 1, predictive_gain=10.0, log10_p=-50, chi2_per_dof_ungated=1.01, explains_data=True, **kw),
         EffectTest("y", 1, predictive_gain=40.0, log10_p=-90, chi2_per_dof_ungated=1.40, **kw),
         EffectTest("z", 1, predictive_gain=30.0, log10_p=-20, chi2_per_dof_ungated=1.90, **kw),
         EffectTest("w", 1, predictive_gain=-5.0, log10_p=-30, chi2_per_dof_ungated=2.00, finding=True,
                    observable=True)]
    e1, e2 = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    o = 0 * e1
    r = {1: 3 * e1, 2: 3 * e1, 3: e2, 4: e1}
    d = {"x": {1: 3 * e1, 2: 3 * e1, 3: o, 4: o}, "y": {1: e1, 2: 2 * e1, 3: o, 4: o},
         "z": {1: o, 2: o, 3: e2, 4: o}, "w": {1: e2, 2: -e2, 3: o, 4: e1}}
    delta = {n: {k: (v, r[k]) for k, v in dd.items()} for n, dd in d.items()}
    monkeypatch.setattr(et, "corrections", lambda b, refit: delta[refit])
    heads = group_findings(t, base, {n: n for n in delta})
    assert [h.name for h in heads] == ["x", "z"]  # by how well the refit explains the data, not by p or gain
    assert t[1].absorbed_by == "x" and t[1].absorbed_share == pytest.approx(1.0)
    assert t[0].absorbed_by is None and t[2].absorbed_by is None  # z: a distinct misfit, a head of its own
    assert t[3].absorbed_by is None  # not recommended, explains what x leaves: on its own, heads nothing
    ranked = rank(t)
    assert [r.name for r in ranked] == ["x", "y", "z", "w"]  # y (smaller p!) under x, not before it
    assert verdict(ranked, consistent=False) == "add x"


def test_when_no_refit_explains_the_data_the_wald_test_orders_them_not_the_chi2_nor_the_gain(monkeypatch):
    """Neither refit inside the band: the stronger Wald test heads, not the smaller ungated χ²/dof (which a
    refit lowers by only widening S) nor the predictive gain (biased for a rolling-shutter refit, whose
    landmarks few of the model's innovations match). Real V1_01 with a 15 ms time offset hidden: the
    rolling-shutter refit χ²/dof 4.3, log10 p −869, gain 108; the time-offset refit 8.6, −1403, 5213."""
    kw = dict(finding=True, recommended=True, observable=True)
    monkeypatch.setattr(et, "corrections", lambda b, refit: {1: (np.array([1.0, 0.0]), np.array([1.0, 0.0]))}
                        if refit == "time_offset" else {2: (np.array([0.0, 1.0]), np.array([0.0, 1.0]))})
    for rs_gain in (108.0, 9000.0):  # the gain does not decide either
        t = [EffectTest("rolling_shutter", 1, predictive_gain=rs_gain, log10_p=-869, chi2_per_dof_ungated=4.3, **kw),
             EffectTest("time_offset", 1, predictive_gain=5213.0, log10_p=-1403, chi2_per_dof_ungated=8.6, **kw)]
        heads = group_findings(t, SimpleNamespace(), {n.name: n.name for n in t})
        assert [h.name for h in heads] == ["time_offset", "rolling_shutter"]  # distinct corrections: two heads
        assert [r.name for r in rank(t)] == ["time_offset", "rolling_shutter"]
        assert verdict(rank(t), consistent=False) == "add time_offset (explains part of the misfit)"
    # inside the band too the evidence decides, not the refits' χ²/dof: the predictive gain when both refits
    # share most of the model's innovations, else the Wald test
    for frac, first in ((0.99, "time_offset"), (float("nan"), "rolling_shutter")):
        t = [EffectTest("rolling_shutter", 1, predictive_gain=10.0, log10_p=-90, chi2_per_dof_ungated=0.95,
                        explains_data=True, lr_common_fraction=frac, **kw),
             EffectTest("time_offset", 1, predictive_gain=20.0, log10_p=-50, chi2_per_dof_ungated=1.10, explains_data=True,
                        lr_common_fraction=frac, **kw)]
        assert rank(t)[0].name == first


def test_the_ground_truth_vetoes_a_recommendation_only_when_the_ate_is_worse_beyond_chance():
    """Real V1_01 with a 1.5° extrinsic rotation hidden: its refit predicted the measurements best and
    estimated the rotation to 0.4σ, but its ATE was 1.27× the model's with p = 0.09 (paired over time)."""
    kw = dict(finding=True, plausible=True, observable=True, predictive_gain=623.0, predictive_gain_late=413.0)
    assert et.is_recommended(EffectTest("extrinsic_rotation", 3, ate_ratio=1.27, ate_p=0.09, **kw))
    vetoed = EffectTest("extrinsic_rotation", 3, ate_ratio=1.27, ate_p=0.003, **kw)
    assert not et.is_recommended(vetoed)
    assert et.is_recommended(EffectTest("x", 3, ate_ratio=1.04, ate_p=1e-9, **kw))  # significant, but small
    assert not et.is_recommended(EffectTest("x", 3, ate_ratio=1.27, ate_p=float("nan"), **kw))  # untestable: the ratio
    assert et.is_recommended(EffectTest("x", 3, **kw))  # no ground truth
    assert not et.is_recommended(EffectTest("x", 3, ate_ratio=0.9, ate_p=0.9, **dict(kw, predictive_gain_late=-1.0)))
    c = SimpleNamespace(threshold=1e-4)
    assert status_words(vetoed, c) == ("significant, not recommended: its refit's ATE is 1.27× the model's "
                                       "(paired over time: p = 0.003)")
    from rvio2_gtsam.diagnosis.report_html import _ate_clause

    assert "more than 5 % above the model's, beyond chance (p &lt; 0.01" in _ate_clause({"ate_m": 0.03})
    assert _ate_clause({"ate_m": None}) == ""  # no ground truth: the page does not speak of it


def test_verdict_never_names_an_absorbed_effect_and_says_when_the_best_explains_only_part():
    a = SimpleNamespace(name="rolling_shutter", recommended=True, absorbed_by="time_offset", explains_data=True)
    b = SimpleNamespace(name="time_offset", recommended=True, absorbed_by=None, explains_data=False)
    assert verdict([a, b], consistent=False) == "add time_offset (explains part of the misfit)"
    assert verdict([a], consistent=False) == "no candidate explains the misfit"


# ------------------------------------------------------------------------------ the report, end to end
def test_pipeline_groups_and_names_the_effect_that_explains_the_data(report):
    d, js, _ = report
    e = {x["name"]: x for x in js["effects"]}
    assert js["verdict"] == "add time_offset" and js["after"]["added"] == "time_offset"
    assert e["rolling_shutter"]["finding"] and e["rolling_shutter"]["absorbed_by"] == "time_offset"
    assert e["principal_point"]["finding"] and e["principal_point"]["absorbed_by"] is None  # distinct misfit
    assert e["focal_length"]["diverged"] and e["focal_length"]["absorbed_by"] is None
    assert not e["gyro_intrinsics"]["observable"]
    names = [x["name"] for x in js["effects"]]
    assert names.index("rolling_shutter") == names.index("time_offset") + 1  # listed under its head
    assert {"head": "time_offset", "recommended": True, "absorbed": ["rolling_shutter"]} in js["groups"]
    assert js["headline"].startswith("Add time_offset") and "rolling_shutter" in js["headline"]
    for x in js["effects"]:  # CONVENTIONS §6 keys stay, the extensions are there
        assert {"name", "statistic", "dof", "p_value", "observable", "estimate", "sigma", "explanation",
                "absorbed_by", "units", "params", "status"} <= set(x)
        assert x["units"] == get_effect(x["name"]).units
    assert "absorbs the same misfit as time_offset" in e["rolling_shutter"]["explanation"]


def test_report_html_tables_are_words_with_units_nominal_and_one_sigma(report):
    d, js, out = report
    page = (out / "report.html").read_text()
    assert "<title>Diagnosis of demo/dataset</title>" in page and ".partial-" not in page.split("</h1>")[0]
    text = re.sub(r"<[^>]+>", " ", page)
    assert "[]" not in text and "['" not in text and "{'" not in text and "None" not in text  # no Python reprs
    assert "nominal calibration (no effect estimated)" in text and "nominal calibration + time_offset" in text
    assert "estimate ±1σ" in text and "± 3σ" not in text and "(3σ)" not in text
    assert "t_d = 0.01000 ± 0.00010 s" in text  # time_offset's estimate, σ to two digits, in s (factors.effects)
    row = re.search(r"<td rowspan='2'><b>principal_point</b></td><td>c_u</td><td>px</td>"
                    r"<td class='n'>([^<]+)</td><td class='n'>([^<]+)</td><td class='n'>([^<]+)</td>", page)
    assert row and row.group(1) == "367.00" and row.group(2) == "371.00 ± 0.20" and row.group(3) == "367.00"
    assert "<th>truth</th>" in page  # truth.json next to the data set
    for k in ("command", "rvio2-gtsam version", "data set", "data", "estimator", "noise model"):
        assert f"<th>{k}</th>" in page
    assert "rvio2 diagnose &#x27;ds dir&#x27; --out out" in page
    assert "absorbs the same misfit as time_offset" in page and "↳ rolling_shutter" in page


def test_every_figure_has_a_question_caption_and_exists(report):
    _, js, out = report
    figs = js["figures"]
    assert {"effect_tests", "refits", "estimate", "residual_field", "residual_vs_row", "chi2_per_term"} <= set(figs)
    page = (out / "report.html").read_text()
    for k, f in figs.items():
        assert (out / f).stat().st_size > 10_000, f
        assert js["captions"][k].split("?")[0] and "?" in js["captions"][k], k
        assert f"<figcaption><b>{f}.</b>" in page


def test_no_truth_column_without_truth(tmp_path, monkeypatch):
    js, page = _page(_diagnose(tmp_path, monkeypatch, truth=False))
    assert "<th>truth</th>" not in page and not any("truth" in e for e in js["effects"])


def test_when_no_refit_explains_the_data_the_page_does_not_headline_one(tmp_path, monkeypatch):
    # real-data-like: every fit keeps 2.5× the noise model's χ² (heavy tails no candidate removes)
    js, page = _page(_diagnose(tmp_path, monkeypatch, noise_scale=2.5))
    assert js["verdict"] == "add time_offset (explains part of the misfit)"
    assert js["headline"].startswith("No candidate explains the misfit")
    assert not any(e["explains_data"] for e in js["effects"])
    # nothing recommended at all: the headline names no effect
    world = {k: (v[0], v[1], 3.0, 1.5) for k, v in WORLD.items()}  # every refit predicts worse than the model
    js, page = _page(_diagnose(tmp_path / "b", monkeypatch, world=world, noise_scale=2.5))
    assert js["verdict"] == "no candidate explains the misfit" and "after" not in js
    assert not any(n in js["headline"] for n in WORLD)
    assert not any(n in page.split("</p>")[0] for n in WORLD)  # the page's headline neither
    assert summary_lines(js)[0] == "verdict: no candidate explains the misfit"


# ------------------------------------------------------------------------------ words and numbers
def test_numbers_and_names_for_a_reader():
    assert fmt_pm(0.009969, 2.4e-5) == "0.009969 ± 0.000024"
    assert fmt_pm(458.123, 0.12) == "458.12 ± 0.12"
    assert fmt_pm(1.2345e-3, 3e-9).endswith("e-3") and "±" in fmt_pm(1.2345e-3, 3e-9)
    assert fmt_num(367.0, 0.2) == "367.00" and fmt_num(float("nan")) == "–"
    assert dataset_name("/x/.rvio2_demo.partial-ab12/dataset") == "rvio2_demo/dataset"
    assert dataset_name("/tmp/h12/v101") == "v101"
    assert dataset_name("/data/V1_01_easy/mav0") == "V1_01_easy/mav0"


# ------------------------------------------------------------------------------ in a real browser
def test_report_renders_in_a_headless_browser(report, tmp_path):
    """report.html in Debian's Chromium (installed by .ci/run): every image loads and decodes, the
    verdict line is on the page, and a screenshot is drawn (with RVIO2_SCREENSHOTS=DIR it is kept there)."""
    import os

    from rvio2_gtsam.diagnosis.browser import check_page, find_chromium, screenshot

    if find_chromium() is None:
        pytest.skip("no Chromium on PATH (Debian package chromium; .ci/run installs it)")
    _, js, out = report
    page = check_page(out / "report.html")
    figures = sorted((out).glob("*.png"))
    assert len(page["images"]) >= len(figures) >= 5
    assert all(i["ok"] and i["width"] > 100 for i in page["images"]), [i for i in page["images"] if not i["ok"]]
    assert {i["src"] for i in page["images"]} >= {f.name for f in figures}
    headline = js["headline"].split(":")[0]  # "Add time_offset: its refit explains the data ..."
    assert js["verdict"].split()[0] == "add" and headline.lower().startswith(js["verdict"].lower())
    assert headline in page["text"][:300], page["text"][:300]  # the verdict comes first
    keep = os.environ.get("RVIO2_SCREENSHOTS")
    png = screenshot(out / "report.html", Path(keep or tmp_path) / "report_synthetic.png", height=3000)
    assert png.stat().st_size > 50_000


def test_held_effects_are_reported_with_their_estimates():
    """diagnosis.json, the terminal summary and the report list the effects the model already holds,
    with the base fit's estimate ± σ: the context a reader needs for the candidates."""
    from rvio2_gtsam.diagnosis.report import held_effects
    from rvio2_gtsam.diagnosis.terminal import summary_lines

    class _D:  # the parts of a Diagnosis held_effects reads
        pass

    from conftest import simulated
    from rvio2_gtsam.diagnosis.recording import fit
    from rvio2_gtsam.estimator.model import model_for

    sim = simulated(duration=4.0, seed=2, effects={"time_offset": [0.01]})
    model = model_for(sim.dataset, ["time_offset"])
    base = fit(sim.dataset, model)
    d = _D()
    d.model, d.truth = model, {"time_offset": [0.01]}
    d.candidates = type("C", (), {"base": base})()
    held = held_effects(d)
    assert [h["name"] for h in held] == ["time_offset"] and held[0]["params"] == ["t_d"] and held[0]["units"] == "s"
    assert held[0]["estimate"] == pytest.approx(base.result.effects["time_offset"][-1].tolist())
    assert held[0]["sigma"][0] > 0 and abs(held[0]["estimate"][0] - 0.01) < 3 * held[0]["sigma"][0]
    assert held[0]["truth"] == [0.01] and held[0]["nominal"] == [0.0]
    js = {"verdict": "consistent", "headline": "", "model": ["time_offset"], "held": held, "chi2_per_dof": 1.0,
          "chi2_per_dof_gated": 1.0, "gated_fraction": 0.0, "consistent": True, "effects": []}
    line = [x for x in summary_lines(js) if x.strip().startswith("held time_offset")]
    assert len(line) == 1 and "truth 0.01" in line[0] and "±" in line[0]


def test_the_figures_render_on_the_diagnosis_workers_as_in_one_process(tmp_path, monkeypatch):
    """write_diagnosis inside diagnosis/pool.shared_pool renders all the report's figures in parts
    (report.FIGURE_PARTS) on the worker processes: the same files, byte for byte, listed in the
    same order as when one process draws them all; the parts name every figure once; an unknown
    figure name is an error."""
    from rvio2_gtsam.diagnosis.residuals import RESIDUAL_FIGURES, figures

    d = _diagnose(tmp_path, monkeypatch)
    cmd = ["rvio2", "diagnose", "ds", "--out", "out"]
    one = write_diagnosis(tmp_path / "one", d, _camera(), command=cmd)
    with fit_pool.shared_pool(2):
        two = write_diagnosis(tmp_path / "two", d, _camera(), command=cmd)
    assert list(one["figures"].items()) == list(two["figures"].items())
    assert set(RESIDUAL_FIGURES) <= set(one["figures"])
    names = [n for part in FIGURE_PARTS for n in part]
    assert sorted(names) == sorted({"effect_tests", "refits", "estimate", "misfit_shape", "drift", *RESIDUAL_FIGURES})
    assert {"effect_tests", "refits", "estimate"} <= set(one["figures"])
    for name in one["figures"].values():
        assert (tmp_path / "one" / name).read_bytes() == (tmp_path / "two" / name).read_bytes(), name
    with pytest.raises(ValueError, match="unknown residual figure"):
        figures({"before": d.base}, _camera(), tmp_path, only=["residual_feild"])


def test_the_run_row_counts_every_fit_started_and_says_which_stopped(tmp_path, monkeypatch):
    """run.fits counts the base and every refit started, a refit stopped early included (it once counted
    only the refits run to their end: "8 fits" for the demo's 12), and the page says how many stopped
    and how many random-walk fits the drift test made."""
    import html as html_lib

    d = _diagnose(tmp_path, monkeypatch)
    js, page = _page(d)
    n = len(d.candidates.tests)
    assert js["run"]["fits"] == 1 + n and js["run"]["fits_stopped_early"] == 0
    assert f"{1 + n} fits (the model and one refit per candidate) " in html_lib.unescape(page)
    d.candidates.tests[-1].stopped_at = 0.3
    walks = sum(len(t.densities) for t in d.drift if t.conclusive)
    js, page = _page(d)
    assert js["run"]["fits"] == 1 + n and js["run"]["fits_stopped_early"] == 1 and js["run"]["drift_walks"] == walks
    text = html_lib.unescape(page)
    assert f"{1 + n} fits (the model and one refit per candidate, 1 of them stopped early as diverged)" in text
    assert (f"and {walks} random-walk fits of the drift test" in text) == (walks > 0)


def test_the_page_and_its_figures_tell_one_story(report):
    """report_checks on the synthetic report: every statement agrees with diagnosis.json, every figure
    was laid out without clipped titles or overprinted ticks and uses the one time axis."""
    from rvio2_gtsam.diagnosis.report_checks import check_report

    _, js, out = report
    assert check_report(out) == []
    assert js["dataset"]["time_origin"]["what"] == "the first image"


def test_the_story_checks_fail_when_a_statement_or_a_figure_is_wrong(report, tmp_path):
    """Each rule of report_checks catches its own breakage: a status the table does not show, a σ ratio
    that contradicts "observable", an LR shown over few matched innovations, a figure with overprinted
    ticks and a clipped title, a time axis with another origin."""
    import shutil

    from rvio2_gtsam.diagnosis.figures import layout_problems, pyplot, save_figure
    from rvio2_gtsam.diagnosis.report_checks import check_report

    _, js, out = report
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(3, 2))
    ax.set_xticks(range(20))
    ax.set_xticklabels([f"label {i}" for i in range(20)])
    ax.set_title("a title much too long for a figure this narrow " * 3)
    fig.canvas.draw()
    problems = layout_problems(fig)
    assert any("overprinted x tick labels" in p for p in problems) and any("clipped" in p for p in problems)
    plt.close(fig)

    def broken(change):
        d = tmp_path / f"case{len(list(tmp_path.iterdir()))}"
        shutil.copytree(out, d)
        bad = json.loads((d / "diagnosis.json").read_text())
        change(bad, d)
        (d / "diagnosis.json").write_text(json.dumps(bad))
        return check_report(d)

    def status(bad, d):
        bad["effects"][0]["status"] = "a status the page does not show"

    def observable(bad, d):
        e = next(e for e in bad["effects"] if not e["observable"])
        e["sigma_ratio"] = [0.01] * len(e["sigma_ratio"])

    def lr(bad, d):
        e = next(e for e in bad["effects"] if e["likelihood_ratio"]["common_fraction"] is not None)
        e["likelihood_ratio"]["common_fraction"] = 0.03

    def figure(bad, d):
        name = next(iter(bad["figures"].values()))
        fig, ax = plt.subplots()
        ax.plot([0, 1], [0, 1])
        ax.set_xlabel("time since the first update [s]")
        ax.set_ylabel("y [m]")
        save_figure(fig, d / name)

    assert any("diagnosis.json's status" in p for p in broken(status))
    assert any("observable False but" in p for p in broken(observable))
    assert any("LR over 0.03" in p for p in broken(lr))
    assert any("time axis 'time since the first update [s]'" in p for p in broken(figure))
