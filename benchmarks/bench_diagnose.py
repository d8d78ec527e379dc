"""Cost of the diagnosis: wall time of ``rvio2 diagnose`` (the command, as a user runs
it) on 30 s of simulated ``handheld`` data with 150 features and a hidden 10 ms time offset,
against one fit of the square-root filter on the same data in the same run (the diagnosis is
one base fit plus one refit per candidate effect, run on every core). ``--repeats`` runs of the
command, and with ``--before REV`` as many of the same command on the code of ``REV`` (a temporary
git worktree), the two in turn (now, before, now, before, …) so that the machine's drift hits both:
the table gives medians, ranges and the median of the pairwise ratios.

    python benchmarks/bench_diagnose.py [--duration 30] [--workers N] [--repeats 3] [--before REV]

Writes docs/results/bench_diagnose.md.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from rvio2_gtsam.estimator.model import model_for
from rvio2_gtsam.estimator.run import run_estimator
from rvio2_gtsam.io.euroc import read_dataset
from rvio2_gtsam.sim.simulate import SimConfig, simulate, write_simulation
from rvio2_gtsam.studies.report import write_report

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--repeats", type=int, default=3, help="runs of the command (each of now and before)")
    ap.add_argument("--before", default=None, help="git revision to time beside, in turn (default: none)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "bench_diagnose.md")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "data"
        write_simulation(simulate(SimConfig(duration=args.duration, seed=0, effects={"time_offset": [0.01]})), data)
        ds = read_dataset(data)
        t0 = time.perf_counter()
        one = run_estimator("filter", ds, model_for(ds))
        t_fit = time.perf_counter() - t0
        trees = {"now": ROOT}
        if args.before:
            wt = Path(tmp) / "before"
            if subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(wt), args.before],
                              capture_output=True).returncode != 0:
                raise SystemExit(f"bench_diagnose: cannot check out {args.before}")
            trees["before"] = wt
        times: dict = {k: [] for k in trees}
        try:
            for rep in range(args.repeats + (1 if args.before else 0)):  # with --before: one warm-up each (its kernel cache)
                for label, tree in trees.items():
                    cmd = [sys.executable, "-m", "rvio2_gtsam.cli.main", "diagnose", str(data), "--out",
                           str(Path(tmp) / f"diag_{label}")]
                    if args.workers:
                        cmd += ["--workers", str(args.workers)]
                    env = dict(os.environ, PYTHONPATH=str(tree))
                    t0 = time.perf_counter()
                    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=tree)
                    dt = time.perf_counter() - t0
                    if proc.returncode != 0:
                        raise SystemExit(f"rvio2 diagnose ({label}) failed: {proc.stderr}")
                    if rep or not args.before:
                        times[label].append(dt)
                    print(f"{label}: {dt:.1f} s", flush=True)
                    if label == "now":
                        now_proc = proc
                        js = json.loads((Path(tmp) / "diag_now" / "diagnosis.json").read_text())
        finally:
            if args.before:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(trees["before"])],
                               capture_output=True)
        proc = now_proc
        t_diag = float(np.median(times["now"]))
    n_walks = sum(len(t.get("densities", [])) for t in js.get("drift_tests", []) if t.get("conclusive"))
    n_fits = 1 + len(js["effects"]) + n_walks
    eta = next((x for x in proc.stderr.replace("\r", "\n").splitlines() if x.startswith("diagnose: the base fit took")), None)
    stopped = [e["name"] for e in js["effects"] if e.get("stopped_at") is not None]
    refit_s = [e["refit"]["seconds"] for e in js["effects"] if e["refit"].get("seconds")]
    lines = ["# Diagnosis: cost", "",
             f"`python benchmarks/bench_diagnose.py --duration {args.duration:g}` on {platform.machine()} "
             f"({os.cpu_count()} cores), Python {platform.python_version()}; simulated `handheld`, "
             f"{len(ds.images)} images, {len(ds.tracks)} observations, hidden `time_offset` 10 ms.", "",
             "| what | wall s | × one filter fit |", "|---|---:|---:|",
             f"| one square-root filter fit (nominal model, {one.ms_per_step:.0f} ms/step) | {t_fit:.1f} | 1.0 |",
             f"| `rvio2 diagnose` ({n_fits} fits: base + {len(js['effects'])} candidate effects + {n_walks} drift-test walks, "
             f"all cores), median of "
             f"{len(times['now'])} ({min(times['now']):.1f}–{max(times['now']):.1f}) | {t_diag:.1f} | {t_diag / t_fit:.1f} |",
             *([f"| the same on `{args.before}` (before), median of {len(times['before'])} "
                f"({min(times['before']):.1f}–{max(times['before']):.1f}) | {np.median(times['before']):.1f} | "
                f"{np.median(times['before']) / t_fit:.1f} |"] if args.before else []), "",
             *([f"Now / before, pair by pair (run in turn): median "
                f"{np.median(np.array(times['now']) / np.array(times['before'])):.3f} (pairs: "
                f"{', '.join(f'{a / b:.3f}' for a, b in zip(times['now'], times['before']))}).", ""] if args.before else []),
             f"First-ranked effect: `{js['effects'][0]['name']}` (finding: {js['effects'][0]['finding']}); "
             f"data duration {args.duration:g} s: the diagnosis takes {t_diag / args.duration:.1f}× the data's duration.", "",
             f"What it said once the base fit was done: `{eta}`." if eta else "It printed no estimate of the time left.", "",
             f"Refits: {len(refit_s)} ran, median {np.median(refit_s):.1f} s each (two at a time on the two cores); "
             f"stopped early as diverged: {', '.join(stopped) if stopped else 'none'}.", ""]
    write_report(args.out, lines)


if __name__ == "__main__":
    main()
