"""A diagnosis refit that diverges is stopped early (diagnosis/recording.RefitDiverged):
against the base fit's running χ² it stops once it fits clearly worse, and only then; the effect
test that gets it is reported as diverged, never as a finding."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import simulated

from rvio2_gtsam.diagnosis import effect_tests
from rvio2_gtsam.diagnosis.recording import (EARLY_STOP_MIN_SHARE, EARLY_STOP_RATIO, RefitDiverged, fit,
                                               worse_than_reference)
from rvio2_gtsam.diagnosis.words import status_words
from rvio2_gtsam.estimator.model import model_for


@pytest.fixture(scope="module")
def base():
    ds = simulated(duration=5.0, seed=4, features=80).dataset
    model = model_for(ds)
    return ds, model, fit(ds, model)


def test_the_running_chi2_is_the_fits_own(base):
    _, _, rec = base
    steps, c, d = rec.chi2_by_step()
    assert np.all(np.diff(steps) > 0) and np.all(np.diff(d) >= 0)
    assert c[-1] == pytest.approx(rec.landmarks.d2.sum()) and d[-1] == rec.landmarks.dof.sum()


def test_a_refit_as_good_as_the_base_runs_to_the_end(base):
    ds, model, rec = base
    again = fit(ds, model.with_effect("time_offset"), stop_reference=rec.chi2_by_step())
    assert len(again.result.t_ns) == len(rec.result.t_ns)


def test_a_refit_far_worse_than_the_reference_stops_early_and_is_diverged(base):
    ds, model, rec = base
    steps, c, d = rec.chi2_by_step()
    with pytest.raises(RefitDiverged) as stop:  # a reference 3× better than this fit: it falls behind at once
        fit(ds, model.with_effect("time_offset"), stop_reference=(steps, c / 3.0, d))
    assert EARLY_STOP_MIN_SHARE <= stop.value.fraction < 0.5
    assert stop.value.chi2_per_dof > 2.5 * stop.value.base_chi2_per_dof
    assert "stopped early" in str(stop.value)
    est, sig = stop.value.effects["time_offset"]  # the estimate where it stopped, for the report
    assert len(est) == len(sig) == 1 and sig[0] > 0


def test_the_early_rule_is_looser_than_the_final_verdict():
    """A refit is stopped early only when it runs EARLY_STOP_RATIO worse than the base plus 4σ; the final
    verdict (effect_tests.diverged) calls 1.02 worse diverged. Below the ratio nothing is stopped."""
    assert 1.02 < EARLY_STOP_RATIO
    for d in (100, 1000, 100000):
        for c0 in (0.9, 1.0, 3.0):
            assert not worse_than_reference(1.1 * c0 * d, d, c0 * d, d)  # 10 % worse: not stopped
            assert worse_than_reference(2.0 * c0 * d, d, c0 * d, d) == (2.0 * c0 > EARLY_STOP_RATIO * c0 + 4 * np.sqrt(2 / d))


def test_the_share_is_the_base_fits_so_a_refit_that_loses_landmarks_is_still_stopped(base):
    """The minimum share counts the base fit's landmark dof by the same image, not the refit's own: a
    refit that rejects most landmarks (it has left its linearization) is compared as soon as the base had
    used EARLY_STOP_MIN_SHARE of its dof (measured on 30 s with gyro_g_sensitivity: stopped at 73 % of the
    data when the refit's own dof counted, 30 % now)."""
    ds, model, rec = base
    steps, c, d = rec.chi2_by_step()
    # a reference with 10× the dof at the same χ²/dof: the refit's own dof never reach the share
    with pytest.raises(RefitDiverged) as stop:
        fit(ds, model.with_effect("time_offset"), stop_reference=(steps, c / 30.0 * 10, d * 10))
    assert EARLY_STOP_MIN_SHARE <= stop.value.fraction < EARLY_STOP_MIN_SHARE + 0.1


def test_a_stopped_refit_is_a_diverged_test_never_a_finding(base, monkeypatch):
    ds, model, rec = base
    steps, c, d = rec.chi2_by_step()
    real = effect_tests.run_fits

    def stops_every_refit(dataset, models, window, init, workers, options, progress):
        return [RefitDiverged(0.3, 5.0, 1.0, 1.0, {m.effects[-1]: ([0.0] * 9, [1.0] * 9)}) for m in models]

    monkeypatch.setattr(effect_tests, "run_fits", stops_every_refit)
    cand = effect_tests.run_effect_tests(ds, model, workers=1, base=rec)
    monkeypatch.setattr(effect_tests, "run_fits", real)
    assert cand.tests and all(t.diverged and not t.finding and not t.recommended for t in cand.tests)
    assert status_words(cand.tests[0], cand) == "refit diverged (stopped at 30 % of the data): not evidence"


def test_track_velocities_are_numpys_gradient_along_each_track():
    """recording.track_velocities (one vectorized pass over every observation of a fit) against
    np.gradient track by track: interior central differences, one-sided ends, zero for one observation."""
    from rvio2_gtsam.diagnosis.recording import track_velocities

    rng = np.random.default_rng(0)
    lens = [1, 2, 3, 5, 15, 2, 7, 1]
    ids = np.concatenate([np.full(n, i) for i, n in enumerate(lens)])
    t = np.concatenate([np.cumsum(rng.uniform(0.04, 0.06, n)) for n in lens])
    uv = rng.normal(size=(len(t), 2)) * 100
    got = track_velocities(ids, t, uv)
    for i, n in enumerate(lens):
        ref = np.gradient(uv[ids == i], t[ids == i], axis=0) if n > 1 else np.zeros((1, 2))
        assert np.allclose(got[ids == i], ref, rtol=1e-13, atol=0)


def test_the_estimates_table_shows_a_stopped_refit_where_it_stopped():
    """report.html's table of every refit's estimate: a refit stopped early gives its estimate ± σ at the
    stop (RefitDiverged.effects) and says so; only a refit that failed says "refit failed"."""
    from rvio2_gtsam.diagnosis.report_html import _estimate_words
    from rvio2_gtsam.diagnosis.words import fmt_pm

    assert _estimate_words({"error": None}, 0.0123, 0.0004) == fmt_pm(0.0123, 0.0004)
    stopped = _estimate_words({"error": "stopped early at 42 % of the data", "stopped_at": 0.42}, 0.0123, 0.0004)
    assert stopped == f"{fmt_pm(0.0123, 0.0004)} (where stopped, 42 %)"
    assert _estimate_words({"error": "LinAlgError: boom", "stopped_at": None}, 0.0, 0.0) == "refit failed"
