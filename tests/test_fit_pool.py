"""The diagnosis's pool of worker processes (diagnosis/effect_tests.shared_pool, issue 15): inside the
block every ``run_fits`` uses one pool, started at once; the fits it returns are those of a pool of its
own; an error inside the block ends the workers instead of waiting for them."""
from __future__ import annotations

import pytest
from conftest import simulated

from rvio2_gtsam.diagnosis import effect_tests
from rvio2_gtsam.estimator.model import model_for


def test_one_pool_serves_every_run_fits_in_the_block_and_gives_the_same_fits(monkeypatch):
    ds = simulated(duration=3.0, seed=2, features=40).dataset
    model = model_for(ds)
    models = [model, model.with_effect("time_offset")]
    alone = effect_tests.run_fits(ds, models, workers=2)  # a pool of its own
    started = []
    real = effect_tests._pool
    monkeypatch.setattr(effect_tests, "_pool", lambda workers: started.append(workers) or real(workers))
    with effect_tests.shared_pool(2):
        assert started == [2] and effect_tests._shared is not None
        pool = effect_tests._shared[1]
        assert len(pool._processes) == 2  # both workers started with the block, not at the first fit
        first = effect_tests.run_fits(ds, models, workers=2)
        again = effect_tests.run_fits(ds, models[1:], workers=2)
        assert started == [2]  # no second pool
    assert effect_tests._shared is None
    for a, b in zip(alone, first):
        assert a.chi2_ungated == b.chi2_ungated
    assert again[0].chi2_ungated == alone[1].chi2_ungated


def test_an_error_in_the_block_ends_the_workers():
    with pytest.raises(ValueError, match="bad input"):
        with effect_tests.shared_pool(2):
            procs = list(effect_tests._shared[1]._processes.values())
            raise ValueError("bad input")
    for p in procs:
        p.join(timeout=10)
        assert not p.is_alive()
    assert effect_tests._shared is None


def test_one_worker_needs_no_pool(monkeypatch):
    monkeypatch.setattr(effect_tests, "_pool", lambda workers: pytest.fail("a pool for one worker"))
    with effect_tests.shared_pool(1):
        assert effect_tests._shared is None
