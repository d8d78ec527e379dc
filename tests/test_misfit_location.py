"""Where the misfit lives (diagnosis/misfit_location.py) and the rules of the verdict built on it:
synthetic residuals with a known structure, each rule shown to matter by the case it decides."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.stats import chi2

from factors.calibration import CameraIntrinsics
from rvio2_gtsam.diagnosis import effect_tests as et
from rvio2_gtsam.diagnosis import misfit_location as ml
from rvio2_gtsam.diagnosis.effect_tests import EffectTest, is_consistent, rank, unexplained_locations, verdict
from rvio2_gtsam.diagnosis.recording import FitRecord, ImuRecord, LandmarkRecord

W, H, RATE = 752, 480, 20.0
CAM = CameraIntrinsics(W, H, 458.0, 457.0, 367.0, 248.0)
N_IMG = 400


def _tracks(rng, n_lm=1500, m=8, sigma=1.0):
    """Straight tracks of ``m`` observations with pixel noise ``sigma``: ``(landmark, image, uv_true, uv)``."""
    lm = np.repeat(np.arange(n_lm), m)
    start = rng.integers(0, N_IMG - m, n_lm)
    img = start[lm] + np.tile(np.arange(m), n_lm)
    p0 = np.c_[rng.uniform(40, W - 40, n_lm), rng.uniform(40, H - 40, n_lm)]
    v = rng.normal(0, 6.0, (n_lm, 2))  # px per image
    uv_true = np.clip(p0[lm] + v[lm] * np.tile(np.arange(m), n_lm)[:, None], 0, [W - 1, H - 1])
    return lm, img, uv_true, uv_true + rng.normal(0, sigma, uv_true.shape)


def _fit(lm, img, uv, residual, d2=None, aiding=None) -> FitRecord:
    """A FitRecord of the given observations (the recorded velocity: np.gradient along each track)."""
    from rvio2_gtsam.diagnosis.recording import track_velocities

    n_lm = int(lm.max()) + 1
    m = np.bincount(lm)
    dof = 2 * m - 3
    if d2 is None:
        d2 = chi2.rvs(dof, random_state=np.random.default_rng(7))
    t = np.arange(N_IMG) / RATE
    L = LandmarkRecord(lm, img, uv, residual, track_velocities(lm, t[img], uv), np.asarray(d2, float), dof,
                       np.ones(n_lm, bool), np.array([img[lm == k].max() for k in range(n_lm)]), np.zeros(n_lm),
                       np.c_[np.arange(n_lm), np.zeros(n_lm, int), np.zeros(n_lm, int)])
    imu = ImuRecord(np.arange(1, N_IMG), np.zeros((N_IMG - 1, 15)), np.random.default_rng(3).normal(0, 0.8, (N_IMG - 1, 3)),
                    np.zeros((N_IMG - 1, 3)))
    return FitRecord(None, L, imu, {}, 1.0, aiding or {})


def _locate(fit, **kw):
    t = np.arange(N_IMG) / RATE
    return ml.locate(fit, CAM, t, t[0], **kw)


def _triangulated_residual(lm, uv_true, uv):
    """The residual a correct model leaves: ẑ − z with the track's mean noise absorbed (the landmark)."""
    noise = uv - uv_true
    mean = np.stack([np.bincount(lm, weights=noise[:, i]) / np.bincount(lm) for i in range(2)], axis=1)
    return -(noise - mean[lm])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_correct_model_has_no_location(seed):
    """Pure noise (each track's mean absorbed by its landmark, as a triangulation does): nothing located in
    a family of a few hundred bins, and the smallest Bonferroni-adjusted p is not small."""
    rng = np.random.default_rng(seed)
    lm, img, uv_true, uv = _tracks(rng)
    fit = _fit(lm, img, uv, _triangulated_residual(lm, uv_true, uv))
    loc = _locate(fit)
    assert loc.tests > 150 and not loc.localized
    assert et.is_consistent(SimpleNamespace(chi2_per_dof_ungated=1.0), [], (0.9, 1.1), loc)


def test_a_lens_misfit_is_localized_at_the_radius():
    """A radial residual of −0.35 px beyond 330 px from the principal point (a lens term no candidate has):
    the first location is the radius, on the radial component, over the outer radii, with the sign."""
    rng = np.random.default_rng(4)
    lm, img, uv_true, uv = _tracks(rng)
    r = _triangulated_residual(lm, uv_true, uv)
    d = uv - [CAM.cu, CAM.cv]
    rad = np.linalg.norm(d, axis=1)
    r += -0.35 * (rad > 330)[:, None] * d / rad[:, None]
    loc = _locate(_fit(lm, img, uv, r))
    top = loc.locations[0]
    assert top.coordinate == "radius" and top.component == "radial" and top.z < 0
    assert 290 < top.where[0] < 360 and top.where[1] >= np.quantile(rad, 0.99)
    assert top.mean == pytest.approx(-0.35, abs=0.1)
    assert top.words().startswith("image radius 3") and "radial residual -0.2" in top.words()


def test_one_outlier_track_is_not_a_location():
    """One landmark 15 px off in every observation: the self-normalized sum of its bin is dominated by that
    one track in numerator and denominator alike (z ≤ 1 for it alone), so it is not a structure."""
    rng = np.random.default_rng(5)
    lm, img, uv_true, uv = _tracks(rng)
    r = _triangulated_residual(lm, uv_true, uv)
    r[lm == 17] += [15.0, -12.0]
    assert not _locate(_fit(lm, img, uv, r)).localized


def test_a_transient_in_time_is_localized_by_the_excess():
    """Landmarks processed in 6–8 s with 5× their χ² (a takeoff): a location in time, the excess component,
    holding most of the excess χ²."""
    rng = np.random.default_rng(6)
    lm, img, uv_true, uv = _tracks(rng)
    r = _triangulated_residual(lm, uv_true, uv)
    m = np.bincount(lm)
    d2 = chi2.rvs(2 * m - 3, random_state=rng)
    last_t = np.array([img[lm == k].max() for k in range(len(m))]) / RATE
    burst = (last_t > 6.0) & (last_t < 8.0)
    d2[burst] *= 5.0
    r[burst[lm]] *= np.sqrt(5.0)
    loc = _locate(_fit(lm, img, uv, r, d2=d2))
    t = [x for x in loc.locations if x.coordinate == "time" and x.component == "excess"]
    assert t and 5.0 <= t[0].where[0] <= 6.5 and 7.5 <= t[0].where[1] <= 9.0
    assert t[0].excess_share > 0.5


def test_the_velocity_of_a_track_end_excludes_the_observation_s_own_noise():
    """The recorded velocity at a track's first observation is a one-sided difference holding that
    observation's noise, which its residual also holds: projected on it, a correct model's residual has a
    positive mean (a false "track age 0" location). The velocity from the other observations has none."""
    rng = np.random.default_rng(8)
    lm, img, uv_true, uv = _tracks(rng, n_lm=3000, m=4)
    r = -(uv - uv_true)  # the residual holds the observation's own noise
    fit = _fit(lm, img, uv, r)
    first = np.r_[True, lm[1:] != lm[:-1]]
    v_rec = fit.landmarks.velocity_px_s[first]
    along_rec = np.sum(r[first] * v_rec, axis=1) / np.linalg.norm(v_rec, axis=1)
    v_own = ml._velocity_without_own_noise(lm, img / RATE, uv)[first]
    along_own = np.sum(r[first] * v_own, axis=1) / np.linalg.norm(v_own, axis=1)
    se = 1.0 / np.sqrt(first.sum())
    assert along_rec.mean() > 5 * se  # the bias the rule removes
    assert abs(along_own.mean()) < 4 * se


def test_an_aiding_sensor_s_bad_span_is_located_on_its_own_time():
    rng = np.random.default_rng(9)
    lm, img, uv_true, uv = _tracks(rng)
    stamps = np.arange(0, 19.0, 0.05)
    d2 = chi2.rvs(3, size=len(stamps), random_state=rng) * np.where((stamps > 10) & (stamps < 12), 6.0, 1.0)
    aiding = {("position", int(s * 1e9)): (float(x), 3, 0.0) for s, x in zip(stamps, d2)}
    loc = _locate(_fit(lm, img, uv, _triangulated_residual(lm, uv_true, uv), aiding=aiding))
    top = loc.locations[0]
    assert top.coordinate == "position" and top.component == "excess" and 8.0 <= top.where[0] <= 10.5


def test_statistic_at_a_base_location_on_a_refit_says_what_it_removes():
    rng = np.random.default_rng(10)
    lm, img, uv_true, uv = _tracks(rng)
    r0 = _triangulated_residual(lm, uv_true, uv)
    d = uv - [CAM.cu, CAM.cv]
    rad = np.linalg.norm(d, axis=1)
    lens = -0.35 * (rad > 330)[:, None] * d / rad[:, None]
    base, t = _fit(lm, img, uv, r0 + lens), np.arange(N_IMG) / RATE
    loc = _locate(base)
    top = loc.locations[0]
    fixed = _fit(lm, img, uv, r0)
    removed, share = ml.removes(fixed, top, CAM, t, t[0], _locate(fixed))
    assert removed and share > 0.9
    part = _fit(lm, img, uv, r0 + 0.8 * lens)
    removed, share = ml.removes(part, top, CAM, t, t[0], _locate(part))
    assert not removed and share == pytest.approx(1 - 0.8 ** 2, abs=0.08)  # 80 % of the size left
    # removed means: a diagnosis of the refit's model finds nothing there (its own locations), the same answer
    assert any(ml.overlaps(x, top) for x in _locate(part).locations)
    assert not any(ml.overlaps(x, top) for x in _locate(fixed).locations)


# ------------------------------------------------------------------------------ the verdict's rules
def _loc(coordinate="radius"):
    return ml.Location(coordinate, [361.0, 431.0], "px", "radial", 300.0, -17.3, 1e-67, -67.0, 0.26, -0.34, 900, 80,
                       "the lens", -0.34)


def _rec(name, removes, **kw):
    kw = dict(dict(finding=True, recommended=True, observable=True, plausible=True, explains_data=True,
                   predictive_gain=400.0, predictive_gain_late=200.0, lr_common_fraction=0.99, log10_p=-79.0), **kw)
    return EffectTest(name, 6, removes=removes, **kw)


def test_a_refit_inside_the_band_that_leaves_the_location_is_not_the_verdict():
    """The lens beyond radial_distortion (round 2): gyro_intrinsics recommended, χ²/dof 1.002 → 1.001, but its
    refit leaves the radius structure: "no candidate explains the misfit", the nearest named with its share.
    Without the rule the verdict would be the wrong physical effect ("add gyro_intrinsics")."""
    loc = SimpleNamespace(locations=[_loc()], localized=True)
    gyro = _rec("gyro_intrinsics", [(False, 0.08)])
    focal = EffectTest("focal_length", 2, finding=True, removes=[(False, 0.3)])
    left = unexplained_locations(loc, [gyro, focal])
    assert [(x[0].coordinate, x[1]) for x in left] == [("radius", "focal_length")] and left[0][2] == 0.3
    assert verdict([gyro, focal], consistent=False, unexplained=left) == "no candidate explains the misfit"
    assert verdict([gyro, focal], consistent=False) == "add gyro_intrinsics"  # the rule broken: the wrong effect
    # a refit that removes it is the verdict
    lens = _rec("radial_distortion", [(True, 0.97)])
    assert unexplained_locations(loc, [lens, gyro]) == []
    assert verdict([lens, gyro], consistent=False, unexplained=[]) == "add radial_distortion"


def test_a_location_removed_by_a_second_recommended_head_is_a_second_effect_not_unexplained():
    loc = SimpleNamespace(locations=[_loc("speed"), _loc("row")], localized=True)
    to = _rec("time_offset", [(True, 0.99), (False, 0.2)])
    rs = _rec("rolling_shutter", [(False, 0.4), (True, 0.95)])
    assert unexplained_locations(loc, [to, rs]) == []


def test_consistent_needs_no_location():
    """A misfit in a few hundred of 56 000 observations (lens corners) leaves χ²/dof inside the band."""
    base = SimpleNamespace(chi2_per_dof_ungated=1.002)
    assert not is_consistent(base, [], (0.83, 1.17), SimpleNamespace(localized=True))
    assert is_consistent(base, [], (0.83, 1.17), SimpleNamespace(localized=False))



def test_a_significant_refit_that_removes_none_of_a_small_unlocalized_excess_is_not_needed():
    """A lens beyond radial_distortion, round 2 (radial_distortion held): nothing localized, χ²/dof 1.007 inside
    the band, focal_length significant with χ²/dof 1.007 → 1.007: "significant, not needed", and the data are
    consistent. A hidden accelerometer scale leaves no location either but takes 1.011 → 1.001 (91 % of the
    excess): still "add accel_intrinsics". With a location or outside the band the rule does not apply."""
    band, none = (0.85, 1.15), SimpleNamespace(localized=False)
    base = SimpleNamespace(chi2_per_dof_ungated=1.007)
    focal = _rec("focal_length", [], chi2_per_dof_ungated=1.0069)
    focal.excess_removed = et.excess_removed(base, focal_fit := SimpleNamespace(chi2_per_dof_ungated=1.0069))
    assert 0.0 < focal.excess_removed < 0.05
    et.demote_not_needed([focal], base, band, none)
    assert focal.not_needed and not focal.recommended
    assert is_consistent(base, [focal], band, none) and verdict([focal], consistent=True) == "consistent"
    # the rule broken (no demotion): the wrong effect is the verdict
    kept = _rec("focal_length", [], excess_removed=focal.excess_removed)
    assert verdict([kept], consistent=False) == "add focal_length"

    base = SimpleNamespace(chi2_per_dof_ungated=1.011)
    accel = _rec("accel_intrinsics", [], excess_removed=et.excess_removed(base, SimpleNamespace(chi2_per_dof_ungated=1.001)))
    assert accel.excess_removed == pytest.approx(10 / 11)
    et.demote_not_needed([accel], base, band, none)
    assert accel.recommended and not accel.not_needed
    assert verdict([accel], consistent=False) == "add accel_intrinsics"
    # no excess to remove (χ²/dof ≤ 1): nothing is needed
    flat = _rec("principal_point", [], excess_removed=et.excess_removed(SimpleNamespace(chi2_per_dof_ungated=0.99),
                                                                       focal_fit))
    et.demote_not_needed([flat], SimpleNamespace(chi2_per_dof_ungated=0.99), band, none)
    assert flat.not_needed
    # outside the band, or with a location, the rule is not this one
    for b, loc in ((SimpleNamespace(chi2_per_dof_ungated=1.3), none),
                   (SimpleNamespace(chi2_per_dof_ungated=1.007), SimpleNamespace(localized=True))):
        t = _rec("focal_length", [], excess_removed=0.0)
        et.demote_not_needed([t], b, band, loc)
        assert t.recommended and not t.not_needed

def test_recommended_heads_are_ordered_by_predictive_gain_not_the_third_decimal_of_chi2():
    """A camera clock drifting 200 ppm: time_offset χ²/dof 0.998, gain +386; rolling_shutter 0.999, +9.9 —
    ordered by χ²/dof the rolling shutter came first; by the evidence the time offset does."""
    to = _rec("time_offset", [], chi2_per_dof_ungated=0.999, predictive_gain=386.0, log10_p=-64.9)
    rs = _rec("rolling_shutter", [], chi2_per_dof_ungated=0.998, predictive_gain=9.9, log10_p=-36.5)
    assert [t.name for t in rank([rs, to])] == ["time_offset", "rolling_shutter"]
    # a refit that shares too few of the model's innovations has no comparable gain: the Wald test decides
    rs2 = _rec("rolling_shutter", [], predictive_gain=9000.0, log10_p=-36.5, lr_common_fraction=0.02)
    assert [t.name for t in rank([rs2, to])] == ["time_offset", "rolling_shutter"]
    rs3 = _rec("rolling_shutter", [], predictive_gain=9000.0, log10_p=-100.0, lr_common_fraction=0.02)
    assert [t.name for t in rank([to, rs3])] == ["rolling_shutter", "time_offset"]


# ------------------------------------------------------------------------------ the shape of what is missing
def test_the_shape_of_a_sixth_order_radial_term_is_recovered_with_its_power():
    """A radial residual −0.6 (r/400)⁶ px (a lens term beyond the model's): the fitted correction follows it
    within 3σ where the data are, removes the structure of the location, and its power law over the span
    where it is clear of 2σ is 6 within 3σ (and within ±1.5)."""
    from rvio2_gtsam.diagnosis.shape import missing_shape, shape_words

    rng = np.random.default_rng(11)
    lm, img, uv_true, uv = _tracks(rng, n_lm=3000)
    r = _triangulated_residual(lm, uv_true, uv)
    d = uv - [CAM.cu, CAM.cv]
    rad = np.linalg.norm(d, axis=1)
    true = lambda x: -0.6 * (x / 400.0) ** 6  # noqa: E731
    r += true(rad)[:, None] * d / rad[:, None]
    fit = _fit(lm, img, uv, r)
    loc = next(x for x in _locate(fit).locations if x.coordinate == "radius" and x.component == "radial")
    t = np.arange(N_IMG) / RATE
    s = missing_shape(fit, loc, CAM, t, t[0])
    inside = (s["x"] > 50) & (s["x"] < np.quantile(rad, 0.99))
    assert np.all(np.abs(s["delta"][inside] - true(s["x"][inside])) < 3 * s["sigma"][inside] + 0.02)
    assert s["removes"] > 0.9
    assert abs(s["power"] - 6.0) < max(3 * s["power_sigma"], 0.3) and abs(s["power"] - 6.0) < 1.5, (s["power"], s["power_sigma"])
    assert "radial correction" in shape_words(s) and "r^" in shape_words(s)


def test_excess_peak_tells_many_bad_landmarks_from_one_enormous_one():
    """One landmark with a χ² of 10⁵ carries most of the excess wherever it is: its window is the peak, but the
    permutation p is not small (any window could have held it). Two hundred landmarks at 3× their χ² in 8–10 s
    are a concentration no shuffle reproduces."""
    rng = np.random.default_rng(12)
    lm, img, uv_true, uv = _tracks(rng)
    r = _triangulated_residual(lm, uv_true, uv)
    m = np.bincount(lm)
    d2 = chi2.rvs(2 * m - 3, random_state=rng)
    step = np.array([img[lm == k].max() for k in range(len(m))])
    one = d2.copy()
    one[np.argmin(np.abs(step / RATE - 9.0))] = 1e5
    t = np.arange(N_IMG) / RATE
    p1 = ml.excess_peak(_fit(lm, img, uv, r, d2=one), t, t[0])
    assert p1["where"][0] <= 9.0 <= p1["where"][1] and p1["share"] > 0.5 and p1["half_carried_by"] == 1
    assert p1["p_permutation"] > 0.01
    many = d2.copy()
    burst = (step / RATE >= 8.0) & (step / RATE < 10.0)
    many[burst] *= 3.0
    p2 = ml.excess_peak(_fit(lm, img, uv, r, d2=many), t, t[0])
    assert 7.0 <= p2["where"][0] <= 8.0 and 10.0 <= p2["where"][1] <= 11.0
    assert p2["p_permutation"] < 2.0 / p2["permutations"] and p2["half_carried_by"] > 20
    assert "not significant" in ml.peak_words(p1, 1e-5) and "not significant" not in ml.peak_words(p2, 1e-3)


# ------------------------------------------------------------------------------ the next command
def test_the_next_command_holds_the_model_of_the_after_as_the_drift_test_chose_and_the_measured_sigma():
    """`next:` reproduces the reported fit: every effect as the drift test chose it (--drift, --walk, else
    --with), the pixel σ the fits used to full precision when it was measured (on the real V1_01 a re-measured
    σ with the added effect was 0.261 px, not the diagnosis's 0.272), and the data set options given."""
    from argparse import Namespace

    from rvio2_gtsam.cli.diagnose_cmd import next_command
    from rvio2_gtsam.cli.run_cmd import dataset_options, pixel_noise_measured
    from rvio2_gtsam.diagnosis.report import model_options

    model = SimpleNamespace(effects=("radial_distortion", "altimeter_bias"), walks={"altimeter_bias": 0.05}, drifts=(),
                            pixel_noise=0.2717287545762496,
                            time_variation=lambda n: "walk" if n == "altimeter_bias" else "constant")
    drift = [SimpleNamespace(name="time_offset", option="--drift time_offset"), SimpleNamespace(name="radial_distortion", option=None)]
    d = SimpleNamespace(model=model, after_name="time_offset", drift=drift)
    assert model_options(d, True) == ["--with radial_distortion", "--walk altimeter_bias=0.05", "--drift time_offset",
                                      "--pixel-noise 0.2717287545762496"]
    assert model_options(d, False)[-1] == "--drift time_offset"
    args = Namespace(dataset="my data", out="diag", window=20, init="auto", start=2.5, end=None, calib=None,
                     imu_calib=None, groundtruth=None, position_noise=None, imu_noise_scale=None, imu_noise="auto",
                     sensor_noise=[], position_lever_arm_from_yaml=False,
                     noise_report={"pixel": {"sigma_px": 0.27, "source": "measured"}})
    assert dataset_options(args) == ["--window 20", "--start 2.5"] and pixel_noise_measured(args)
    assert not pixel_noise_measured(Namespace(noise_report={"pixel": {"source": "declared (cam0/sensor.yaml pixel_noise)"}}))
    assert next_command(args, d) == ("rvio2 run 'my data' --estimator filter --with radial_distortion --walk "
                                     "altimeter_bias=0.05 --drift time_offset --pixel-noise 0.2717287545762496 "
                                     "--window 20 --start 2.5 --out diag_run")


def test_outside_the_band_the_wald_test_orders_the_recommended_heads_even_when_gains_compare():
    """Both refits outside the band (real data): the gain follows what each absorbs of a gross misfit, so the
    Wald test orders them, as it did before the gain was used inside the band."""
    a = _rec("principal_point", [], explains_data=False, predictive_gain=40.0, log10_p=-300.0)
    b = _rec("tangential_distortion", [], explains_data=False, predictive_gain=90.0, log10_p=-60.0)
    assert [t.name for t in rank([b, a])] == ["principal_point", "tangential_distortion"]
    a.explains_data = b.explains_data = True  # inside the band the gain decides
    assert [t.name for t in rank([a, b])] == ["tangential_distortion", "principal_point"]
