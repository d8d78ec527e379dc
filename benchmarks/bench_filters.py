"""Cost of the estimators (issues 4 and 15), all measured in one run on this machine:

1. ms per image step of the square-root filter, the EKF and the oracle smoother (200 features);
   the filter against window size and features per image (50–400), each beside the code of
   ``--before`` (a git revision, run from a temporary worktree in the same run) and beside its
   dense-QR floor (every matrix the filter triangularizes, timed alone as geqrf; and with its own routines);
2. a cProfile table of the filter's largest entries, before and after;
3. the C++ peers: GTSAM's world-centric VIO (ImuFactor + smart factors, ISAM2) on the same simulated
   data, and GTSAM's EqVIO on the real EuRoC V1_01 (the gtsam wheel's eqvio_processed_30s.csv);
4. the hand-written structured steps against their generic products.

    python benchmarks/bench_filters.py [--duration 10] [--repeats 3] [--before dbf7982]

Filter timings are the median of ``--repeats`` runs (this machine's timings vary by ±30 % between
runs minutes apart; the ratios are measured pair by pair in the same process where possible).
Writes docs/results/bench_filters.md.
"""
from __future__ import annotations

import argparse
import cProfile
import json
import os
import platform
import pstats
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import scipy.linalg as sla

from rvio2_gtsam.estimator.model import model_for
from rvio2_gtsam.estimator.run import ate_against_groundtruth, run_estimator
from rvio2_gtsam.sim.simulate import SimConfig, simulate
from rvio2_gtsam.studies.report import write_report

ROOT = Path(__file__).resolve().parents[1]
BEFORE = "dbf7982"  # the last commit with the per-landmark camera step (the reference of the vectorized one)
FEATURES = (50, 100, 200, 400)


def timed(est, ds, **kw):
    t0 = time.perf_counter()
    res = run_estimator(est, ds, model_for(ds), init="groundtruth", **kw)
    return res, time.perf_counter() - t0


def median_ms(est, ds, repeats: int, **kw) -> tuple[float, object]:
    """Median ms/step of ``repeats`` runs (and the last result)."""
    ms, res = [], None
    for _ in range(repeats):
        res, _ = timed(est, ds, **kw)
        ms.append(res.ms_per_step)
    return float(np.median(ms)), res


def qr_floor(ds) -> dict:
    """Every matrix the filter triangularizes in one run (IMU fold-in, update, marginalization), timed
    alone: as one dense QR of the stacked system each (``filter/srf.triangularize``, LAPACK geqrf: the
    dense-QR floor, ms/step) and with the filter's own routines (the fold-ins by ``srf.fold_in``, tpqrt)."""
    import rvio2_gtsam.filter.srf as srf

    recorded, folded = [], []
    original, original_fold = srf.triangularize, srf.fold_in

    def recording(A, b=None):
        recorded.append((np.array(A, copy=True), None if b is None else np.array(b, copy=True)))
        return original(A, b)

    def recording_fold(R, c, J, e):
        folded.append(tuple(np.array(a, copy=True) for a in (R, c, J, e)))
        return original_fold(R, c, J, e)

    srf.triangularize, srf.fold_in = recording, recording_fold
    try:
        res, _ = timed("filter", ds)
    finally:
        srf.triangularize, srf.fold_in = original, original_fold
    stacked = recorded + [(np.vstack([R, J]), np.concatenate([c, e])) for R, c, J, e in folded]
    dense = own = np.inf
    for _ in range(3):
        t0 = time.perf_counter()
        for A, b in stacked:
            original(A, b)
        t1 = time.perf_counter()
        for A, b in recorded:
            original(A, b)
        for R, c, J, e in folded:
            original_fold(R, c, J, e)
        dense, own = min(dense, t1 - t0), min(own, time.perf_counter() - t1)
    steps = len(res.t_ns) - 1
    return {"qr_ms": 1e3 * dense / steps, "own_qr_ms": 1e3 * own / steps, "qrs_per_step": len(stacked) / steps,
            "rows_max": max(A.shape[0] for A, _ in stacked), "cols_max": max(A.shape[1] for A, _ in stacked)}


def profile_rows(ds, top: int = 14) -> tuple[list[str], float]:
    """The filter's largest cumulative entries under cProfile (ms per step)."""
    prof = cProfile.Profile()
    prof.enable()
    res = run_estimator("filter", ds, model_for(ds), init="groundtruth")
    prof.disable()
    st = pstats.Stats(prof)
    steps = len(res.t_ns)
    items = sorted(st.stats.items(), key=lambda kv: kv[1][3], reverse=True)
    out = []
    for (file, line, fn), (_, nc, tt, ct, _) in items:
        if not line or "site-packages" in file or fn in ("run_estimator", "run_filter", "run_srf", "<listcomp>"):
            continue
        out.append(f"| `{fn}` | `{Path(file).parent.name}/{Path(file).name}` | {nc} | {1e3 * tt / steps:.2f} | "
                   f"{1e3 * ct / steps:.2f} |")
        if len(out) == top:
            break
    return out, res.ms_per_step


_BEFORE_SCRIPT = r"""
import json, sys, time
import rvio2_gtsam  # first: its one-BLAS-thread setting must precede numpy (factors/_threads.py)
import numpy as np
sys.path.insert(0, {bench!r})
from rvio2_gtsam.estimator.model import model_for
from rvio2_gtsam.estimator.run import run_estimator
from rvio2_gtsam.sim.simulate import SimConfig, simulate
import bench_filters as bf
out = {{"features": {{}}}}
for nf in {features!r}:
    ds = simulate(SimConfig(duration={duration!r}, seed=0, features=nf)).dataset
    ms = [run_estimator("filter", ds, model_for(ds), init="groundtruth").ms_per_step for _ in range({repeats!r})]
    out["features"][nf] = float(np.median(ms))
    if nf == 200:
        out["profile"], out["profile_ms"] = bf.profile_rows(ds)
        r = run_estimator("filter", ds, model_for(ds), init="groundtruth")
        out["p"] = r.p_G_I.tolist()
print("RESULT" + json.dumps(out))
"""


def run_before(rev: str, duration: float, repeats: int) -> dict | None:
    """The same filter measurements on the code of ``rev``, from a temporary git worktree."""
    with tempfile.TemporaryDirectory() as tmp:
        wt = Path(tmp) / "before"
        if subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(wt), rev],
                          capture_output=True).returncode != 0:
            print(f"bench_filters: cannot check out {rev}; the 'before' columns are left out", file=sys.stderr)
            return None
        try:
            script = _BEFORE_SCRIPT.format(bench=str(ROOT / "benchmarks"), features=list(FEATURES), duration=duration,
                                           repeats=repeats)
            env = dict(os.environ, PYTHONPATH=str(wt))
            proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, cwd=tmp)
            line = next((x for x in proc.stdout.splitlines() if x.startswith("RESULT")), None)
            if line is None:
                print(f"bench_filters: the run of {rev} failed:\n{proc.stderr[-2000:]}", file=sys.stderr)
                return None
            return json.loads(line[len("RESULT"):])
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(wt)], capture_output=True)


def peers(repeats: int) -> list[str]:
    """The filter beside GTSAM's world-centric VIO (simulated, 30 s, 150 features) and EqVIO (real V1_01)."""
    from dataclasses import replace

    from rvio2_gtsam.baseline.worldcentric import run_worldcentric

    rows = ["| data | this filter ms/step | peer | peer ms/frame | filter / peer |", "|---|---:|---|---:|---:|"]
    ds = simulate(SimConfig(duration=30.0, seed=7)).dataset
    f_ms, _ = median_ms("filter", ds, repeats)
    wc = [run_worldcentric(ds, window=15, init="groundtruth").ms_per_step for _ in range(2)]
    wc_ms = float(np.median(wc))
    rows.append(f"| simulated handheld, 30 s, 150 features (seed 7), start at the truth | {f_ms:.1f} | GTSAM world-centric "
                f"VIO (C++ ISAM2, smart factors) | {wc_ms:.1f} | {f_ms / wc_ms:.2f} |")
    try:
        from rvio2_gtsam.baseline.eqvio import run_eqvio
        from rvio2_gtsam.estimator.noise import noise_model
        from rvio2_gtsam.io import read_dataset
        from rvio2_gtsam.io.eqvio import import_eqvio, read_eqvio_csv
    except ImportError as err:  # gtsam_unstable missing
        rows.append(f"| EuRoC V1_01 | – | GTSAM EqVIO | – | not run: {err} |")
        return rows
    with tempfile.TemporaryDirectory() as tmp:
        try:
            import_eqvio(Path(tmp) / "v101")
        except (FileNotFoundError, OSError, ValueError) as err:
            rows.append(f"| EuRoC V1_01 | – | GTSAM EqVIO | – | not run: {err} |")
            return rows
        real = read_dataset(Path(tmp) / "v101")
        model, _ = noise_model(real, model_for(real))
        ms = [run_estimator("filter", real, model).ms_per_step for _ in range(repeats)]
        res = run_estimator("filter", real, model)
        eq = [float(np.mean(run_eqvio(read_eqvio_csv()).ms_per_frame)) for _ in range(repeats)]
        f_ms, eq_ms = float(np.median(ms)), float(np.median(eq))
        rows.append(f"| real EuRoC V1_01, 30 s, EqVIO's tracks (≈ 22 per image), `rvio2 run` defaults "
                    f"({res.extra['relinearized_steps']} of {len(res.t_ns) - 1} steps relinearized) | {f_ms:.1f} | "
                    f"GTSAM EqVIO (C++, gtsam_unstable) | {eq_ms:.1f} | {f_ms / eq_ms:.2f} |")
        rows.append(f"| the same, the paper's filter (no relinearization: `relinearize_above=None`) | "
                    f"{float(np.median([run_estimator('filter', real, model, relinearize_above=None).ms_per_step for _ in range(repeats)])):.1f} | "
                    f"GTSAM EqVIO | {eq_ms:.1f} | |")
    return rows


def micro(n=120, m=9, w=6, reps=2000) -> list[str]:
    """Structured composition / covariance vs the generic matrix products, same inputs."""
    rng = np.random.default_rng(0)
    R = np.triu(rng.normal(size=(n, n))) + 10 * np.eye(n)
    G, W = np.arange(9), np.arange(n - 15, n - 9)
    V = np.eye(n)
    V[np.ix_(G, G)] = np.linalg.qr(rng.normal(size=(9, 9)))[0]
    V[np.ix_(G, W)] = rng.normal(size=(9, w))

    def structured():
        R2 = R.copy()
        RG = R2[:, G] @ V[np.ix_(G, G)].T
        R2[:, W] -= RG @ V[np.ix_(G, W)]
        R2[:, G] = RG
        return R2

    def generic():
        return R @ np.linalg.inv(V)

    assert np.allclose(structured(), generic())
    cols = np.arange(6)

    def cov_structured():
        E = np.zeros((n, len(cols)))
        E[cols, np.arange(len(cols))] = 1
        Y = sla.solve_triangular(R, E, trans="T")
        return Y.T @ Y

    def cov_generic():
        return np.linalg.inv(R.T @ R)[np.ix_(cols, cols)]

    assert np.allclose(cov_structured(), cov_generic())
    out = []
    for name, a, b in (("composition R V⁻¹ (Lemma 1, eq. 49)", structured, generic),
                       ("marginal covariance of 6 columns", cov_structured, cov_generic)):
        t0 = time.perf_counter()
        for _ in range(reps):
            a()
        ta = (time.perf_counter() - t0) / reps
        t0 = time.perf_counter()
        for _ in range(reps):
            b()
        tb = (time.perf_counter() - t0) / reps
        out.append(f"| {name} | {1e6 * ta:.0f} µs | {1e6 * tb:.0f} µs | {tb / ta:.1f}× |")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--before", default=BEFORE, help="git revision to measure beside (default: the per-landmark camera step)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "bench_filters.md")
    args = ap.parse_args()
    period = 50.0
    t_start = time.perf_counter()
    before = run_before(args.before, args.duration, args.repeats) if args.before else None
    print("before:", None if before is None else before["features"], flush=True)
    ds = simulate(SimConfig(duration=args.duration, seed=0, features=200)).dataset
    cases = (("smoother", {}), ("filter", {}), ("filter", {"dtype": np.float32}), ("filter", {"iterations": 2}),
             ("ekf", {}))
    timings = []
    for est, kw in cases:
        ms, res = median_ms(est, ds, 1 if est == "smoother" else args.repeats, **kw)
        name = est + "".join(" float32" if k == "dtype" else f" ({v} it.)" for k, v in kw.items())
        timings.append((name, ms, ate_against_groundtruth(res, ds).rmse_m))
        print(timings[-1], flush=True)
    smoother_ms = timings[0][1]
    rows = ["| estimator | ms/step | fraction of the 50 ms image period (< 1: faster than real time) | "
            "speed-up against the smoother | ATE m |", "|---|---:|---:|---:|---:|"]
    for name, ms, a in timings:
        rows.append(f"| {name} | {ms:.1f} | {ms / period:.2f} | {smoother_ms / ms:.1f}× | {a:.4f} |")
    win = ["| window | ms/step |", "|---:|---:|"]
    for w in (5, 10, 15, 20, 30):
        ms, _ = median_ms("filter", ds, args.repeats, window=w)
        win.append(f"| {w} | {ms:.1f} |")
        print(win[-1], flush=True)
    feat = ["| features per image | before ms/step | now ms/step | speed-up | dense-QR floor ms/step | now / floor | "
            "the filter's own QRs ms/step | QRs per step | largest QR |", "|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    same_p = None
    for nf in FEATURES:
        d = ds if nf == 200 else simulate(SimConfig(duration=args.duration, seed=0, features=nf)).dataset
        ms, res = median_ms("filter", d, args.repeats)
        q = qr_floor(d)
        b = before["features"].get(str(nf)) if before else None
        feat.append(f"| {nf} | {'–' if b is None else f'{b:.1f}'} | {ms:.1f} | {'–' if b is None else f'{b / ms:.1f}×'} | "
                    f"{q['qr_ms']:.2f} | {ms / q['qr_ms']:.1f} | {q['own_qr_ms']:.2f} | {q['qrs_per_step']:.1f} | "
                    f"{q['rows_max']} × {q['cols_max']} |")
        print(feat[-1], flush=True)
        if nf == 200 and before:
            same_p = float(np.max(np.abs(np.array(before["p"]) - res.p_G_I)))
    prof_now, prof_ms = profile_rows(ds)
    head = "| function | where | calls | own ms/step | cumulative ms/step |\n|---|---|---:|---:|---:|"
    prof = ["### Now", "", f"({prof_ms:.1f} ms/step under the profiler)", "", head, *prof_now, ""]
    if before:
        prof = ["### Before (" + args.before + ")", "", f"({before['profile_ms']:.1f} ms/step under the profiler)", "",
                head, *before["profile"], "", *prof]
    peer_rows = peers(args.repeats)
    for r in peer_rows:
        print(r, flush=True)
    lines = ["# Filters: cost per step", "",
             f"`python benchmarks/bench_filters.py --duration {args.duration:g} --repeats {args.repeats}` on "
             f"{platform.machine()} ({os.cpu_count()} cores), Python {platform.python_version()}, one BLAS thread; "
             f"simulated `handheld`, {args.duration:g} s, start at the truth, nominal model. Every filter figure is the "
             f"median of {args.repeats} runs; 'before' is revision `{args.before}` (the per-landmark camera step) run "
             f"from a git worktree in the same call ({(time.perf_counter() - t_start) / 60:.0f} min in all).", "",
             "## The three estimators, 200 features per image, window 15", "", *rows, "",
             "## Square-root filter against features per image (window 15), before and now, and its dense-QR floor", "",
             "The floor: every matrix the filter triangularized in one run (IMU fold-in, update, marginalization), "
             "re-triangularized alone as one dense QR of the stacked system each (`filter/srf.triangularize`, LAPACK "
             "geqrf; best of 3). 'now / floor' is how far the filter is from the algebra the paper's filter cannot avoid. "
             "'The filter's own QRs': the same factorizations with the routines the filter uses (the fold-ins of new "
             "rows into R by `srf.fold_in`, LAPACK tpqrt, which skips the zeros below R's diagonal).", "", *feat, "",
             *([f"Same results: largest difference of the 200-feature trajectory between before and now "
                f"{same_p:.1e} m.", ""] if same_p is not None else []),
             "## Square-root filter against window size (200 features)", "", *win, "",
             "## Where the time goes (200 features, cProfile, largest cumulative entries of the project's code)", "",
             *prof,
             "## Against the C++ peers, same run", "", *peer_rows, "",
             "## Hand-written structured steps against the generic product (n = 120 columns)", "",
             "| step | structured | generic | saving |", "|---|---:|---:|---:|", *micro(), ""]
    write_report(args.out, lines)


if __name__ == "__main__":
    main()
