"""The diagnosis's pool of worker processes (diagnosis/pool.shared_pool): inside the
block every ``run_fits`` uses one pool, started at once; the fits it returns are those of a pool of its
own; an error inside the block ends the workers instead of waiting for them."""
from __future__ import annotations

import time

import pytest
from conftest import simulated

from rvio2_gtsam.diagnosis import effect_tests
from rvio2_gtsam.diagnosis import pool as fit_pool
from rvio2_gtsam.estimator.model import model_for


def test_one_pool_serves_every_run_fits_in_the_block_and_gives_the_same_fits(monkeypatch):
    ds = simulated(duration=3.0, seed=2, features=40).dataset
    model = model_for(ds)
    models = [model, model.with_effect("time_offset")]
    alone = effect_tests.run_fits(ds, models, workers=2)  # a pool of its own
    started = []
    real = fit_pool._pool
    monkeypatch.setattr(fit_pool, "_pool", lambda workers, **kw: started.append(workers) or real(workers, **kw))
    with fit_pool.shared_pool(2):
        assert started == [2] and fit_pool._shared is not None
        pool = fit_pool._shared[1]
        assert len(pool._processes) == 2  # both workers started with the block, not at the first fit
        first = effect_tests.run_fits(ds, models, workers=2)
        again = effect_tests.run_fits(ds, models[1:], workers=2)
        assert started == [2]  # no second pool
    assert fit_pool._shared is None
    for a, b in zip(alone, first):
        assert a.chi2_ungated == b.chi2_ungated
    assert again[0].chi2_ungated == alone[1].chi2_ungated


def test_an_error_in_the_block_ends_the_workers():
    with pytest.raises(ValueError, match="bad input"):
        with fit_pool.shared_pool(2):
            procs = list(fit_pool._shared[1]._processes.values())
            raise ValueError("bad input")
    # join(timeout) can return early here while the process is still going (seen after a terminate
    # during the worker's start): poll instead
    deadline = time.monotonic() + 10
    while any(p.is_alive() for p in procs) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(p.is_alive() for p in procs)
    assert fit_pool._shared is None


def test_one_worker_needs_no_pool(monkeypatch):
    monkeypatch.setattr(fit_pool, "_pool", lambda workers, **kw: pytest.fail("a pool for one worker"))
    with fit_pool.shared_pool(1):
        assert fit_pool._shared is None


def test_a_speculative_fit_runs_once_ahead_of_the_queue_and_changes_no_fit():
    """run_fits(speculation=...): a proposed model is fitted once however often it is proposed, before
    the fits still queued, with the plain options; the regular fits are those of a run without it."""
    ds = simulated(duration=3.0, seed=2, features=40).dataset
    model = model_for(ds)
    models = [model] + [model.with_effect(n) for n in ("time_offset", "principal_point", "focal_length")]
    plain = effect_tests.run_fits(ds, models, workers=2, base_first=True)
    calls, order, base_seen = [], [], []

    def propose(results):
        calls.append([r is not None for r in results])
        if results[0] is None:
            return {}
        if not base_seen:
            base_seen.append(len(order))  # submissions before the base fit ended
        return {"walk": model.with_walk("time_offset", 1e-4)}

    spec = effect_tests.Speculation(propose)
    real_job = effect_tests._job
    with fit_pool.shared_pool(2):
        pool = fit_pool._shared[1]
        submit = pool.submit
        pool.submit = lambda fn, args: order.append(args[1]) or submit(fn, args)
        try:
            got = effect_tests.run_fits(ds, models, workers=2, base_first=True, speculation=spec)
        finally:
            pool.submit = submit
    assert len(calls) == len(models)  # asked after every regular fit
    assert list(spec.results) == ["walk"] and isinstance(spec.results["walk"], effect_tests.FitRecord)
    walk_model = model.with_walk("time_offset", 1e-4)
    assert sum(m == walk_model for m in order) == 1  # proposed after each fit, fitted once
    # ahead of the queue: the first fit submitted once the base fit had ended
    assert order.index(walk_model) == base_seen[0] < len(models), [m.effects for m in order]
    alone = real_job((ds, walk_model, 15, "rest", {}))
    assert spec.results["walk"].chi2_ungated == alone.chi2_ungated
    for a, b in zip(plain, got):
        assert type(a) is type(b)
        if isinstance(a, effect_tests.FitRecord):
            assert a.chi2_ungated == b.chi2_ungated


def test_the_drift_test_takes_the_speculated_walks_and_they_equal_fresh_ones(monkeypatch):
    """drift.walk_speculation during the effect tests: the refit that brings the misfit base inside
    the consistency band (a hidden 10 ms time offset) gets its walks fitted early, drift_tests
    then fits nothing, and its gains equal those of walks fitted afresh."""
    from rvio2_gtsam.diagnosis.drift import MAX_SPECULATED, drift_tests, walk_speculation

    ds = simulated(duration=4.0, seed=1, features=40, effects={"time_offset": [0.01]}).dataset
    model = model_for(ds)
    walks = walk_speculation(model)
    with fit_pool.shared_pool(2):
        cand = effect_tests.run_effect_tests(ds, model, workers=2, speculation=walks)
        refit = cand.refits["time_offset"]
        assert refit.chi2_per_dof_ungated <= cand.band[1] < cand.base.chi2_per_dof_ungated
        # on 4 s the rolling-shutter refit gets inside the band too: both are guessed (MAX_SPECULATED)
        speculated = {k[0] for k in walks.results}
        assert "time_offset" in speculated and len(speculated) <= MAX_SPECULATED, walks.results
        # per guessed effect: its walks and its linear drift (drift.DENSITY_FACTORS, Model.with_drift)
        assert all(k[1] == "added" for k in walks.results) and len(walks.results) == 3 * len(speculated)
        item = [("time_offset", "added", model.with_effect("time_offset"), refit)]
        fresh = drift_tests(ds, item, 15, "rest", workers=2, band=cand.band)
        real = effect_tests.run_fits
        monkeypatch.setattr(effect_tests, "run_fits", lambda *a, **k: pytest.fail("fitted again") if a[1] else real(*a, **k))
        reused = drift_tests(ds, item, 15, "rest", workers=2, band=cand.band, precomputed=walks.results)
    assert reused[0].gains == fresh[0].gains and reused[0].densities == fresh[0].densities
    assert reused[0].linear_gain == fresh[0].linear_gain and reused[0].kind == fresh[0].kind


def test_a_worker_and_the_program_start_light():
    """What a spawned worker imports before its first fit (the program's main module again, then
    worker._warm_up): not scipy.stats nor the CLI's commands (1.2 s and 1.7 s a process, measured)."""
    import subprocess
    import sys

    code = ("import sys; import rvio2_gtsam.cli.main as m; heavy = lambda: sorted(n for n in ('scipy.stats', "
            "'rvio2_gtsam.estimator.run', 'rvio2_gtsam.cli.run_cmd', 'matplotlib') if n in sys.modules); "
            "a = heavy(); m.build_parser('diagnose'); b = heavy(); "
            "from rvio2_gtsam.diagnosis import worker; worker._warm_up(); c = heavy(); print(a, b, c)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[] ['rvio2_gtsam.cli.run_cmd'] ['rvio2_gtsam.cli.run_cmd']", out


def test_a_worker_draws_the_report_without_scipy_stats():
    """The report's figures are drawn on the workers (report.figure_part), which unpickle the diagnosis
    (report, effect_tests, drift): those imports must not pull in scipy.stats (0.9–2.8 s measured in
    each worker, on the critical path at the end of a diagnosis); the statistics import it where used."""
    import subprocess
    import sys

    code = ("import sys; from rvio2_gtsam.diagnosis import worker; worker._warm_up_with_figures(); "
            "import rvio2_gtsam.diagnosis.report, rvio2_gtsam.diagnosis.drift; print('scipy.stats' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "False", out


def test_the_pool_starts_before_the_filter_is_imported():
    """``rvio2 diagnose`` starts its pool first (diagnose_cmd.run): importing diagnosis.pool must not
    import the filter and the results' module (recording → estimator.result → scipy.spatial: 1.1 s
    measured, during which the workers were not started yet)."""
    import subprocess
    import sys

    code = ("import sys; from rvio2_gtsam.diagnosis import pool; print(sorted(n for n in ('rvio2_gtsam.filter.srf', "
            "'rvio2_gtsam.diagnosis.recording', 'rvio2_gtsam.estimator.result', 'scipy.spatial') if n in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[]", out


def test_the_workers_exit_when_the_diagnosis_is_killed(tmp_path):
    """A worker whose parent is killed (SIGKILL: no shutdown of the pool) exits within a second or two
    instead of finishing its fit (worker._exit_with_parent)."""
    import os
    import signal
    import subprocess
    import sys

    pids = tmp_path / "pids"
    code = (f"import os, time\nfrom rvio2_gtsam.diagnosis import pool\n"
            f"if __name__ == '__main__':\n"
            f"    with pool.shared_pool(2):\n"
            f"        p = pool.shared_executor()\n"
            f"        [f.result() for f in [p.submit(os.getpid) for _ in range(4)]]\n"
            f"        open({str(pids)!r}, 'w').write(' '.join(str(q) for q in p._processes))\n"
            f"        p.submit(time.sleep, 60); p.submit(time.sleep, 60); time.sleep(60)\n")
    script = tmp_path / "parent.py"
    script.write_text(code)
    proc = subprocess.Popen([sys.executable, str(script)])
    deadline = time.monotonic() + 60
    while not (pids.exists() and pids.read_text()) and time.monotonic() < deadline:
        time.sleep(0.1)
    workers = [int(q) for q in pids.read_text().split()]
    assert len(workers) == 2
    time.sleep(0.5)  # both are sleeping in their 60 s jobs
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()

    def alive(pid):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        with open(f"/proc/{pid}/stat") as f:  # a zombie (exited, not yet reaped by init) counts as gone
            return f.read().split(")")[-1].split()[0] != "Z"

    deadline = time.monotonic() + 10
    while any(alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(alive(w) for w in workers)
