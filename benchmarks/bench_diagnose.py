"""Cost of the diagnosis (issue 5): wall time of ``rvio2 diagnose`` (the command, as a user runs
it) on 30 s of simulated ``handheld`` data with 150 features and a hidden 10 ms time offset,
against one fit of the square-root filter on the same data in the same run (the diagnosis is
one base fit plus one refit per candidate effect, run on every core).

    python benchmarks/bench_diagnose.py [--duration 30] [--workers N]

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
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "bench_diagnose.md")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "data"
        write_simulation(simulate(SimConfig(duration=args.duration, seed=0, effects={"time_offset": [0.01]})), data)
        ds = read_dataset(data)
        t0 = time.perf_counter()
        one = run_estimator("filter", ds, model_for(ds))
        t_fit = time.perf_counter() - t0
        cmd = [sys.executable, "-m", "rvio2_gtsam.cli.main", "diagnose", str(data), "--out", str(Path(tmp) / "diag")]
        if args.workers:
            cmd += ["--workers", str(args.workers)]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        t_diag = time.perf_counter() - t0
        if proc.returncode != 0:
            raise SystemExit(f"rvio2 diagnose failed: {proc.stderr}")
        js = json.loads((Path(tmp) / "diag" / "diagnosis.json").read_text())
    n_fits = 1 + len(js["effects"])
    eta = next((x for x in proc.stderr.replace("\r", "\n").splitlines() if x.startswith("diagnose: the base fit took")), None)
    stopped = [e["name"] for e in js["effects"] if e.get("stopped_at") is not None]
    refit_s = [e["refit"]["seconds"] for e in js["effects"] if e["refit"].get("seconds")]
    lines = ["# Diagnosis: cost", "",
             f"`python benchmarks/bench_diagnose.py --duration {args.duration:g}` on {platform.machine()} "
             f"({os.cpu_count()} cores), Python {platform.python_version()}; simulated `handheld`, "
             f"{len(ds.images)} images, {len(ds.tracks)} observations, hidden `time_offset` 10 ms.", "",
             "| what | wall s | × one filter fit |", "|---|---:|---:|",
             f"| one square-root filter fit (nominal model, {one.ms_per_step:.0f} ms/step) | {t_fit:.1f} | 1.0 |",
             f"| `rvio2 diagnose` ({n_fits} fits: base + {n_fits - 1} candidate effects, all cores) | {t_diag:.1f} | "
             f"{t_diag / t_fit:.1f} |", "",
             f"First-ranked effect: `{js['effects'][0]['name']}` (finding: {js['effects'][0]['finding']}); "
             f"data duration {args.duration:g} s: the diagnosis takes {t_diag / args.duration:.1f}× the data's duration.", "",
             f"What it said once the base fit was done: `{eta}`." if eta else "It printed no estimate of the time left.", "",
             f"Refits: {len(refit_s)} ran, median {np.median(refit_s):.1f} s each (two at a time on the two cores); "
             f"stopped early as diverged: {', '.join(stopped) if stopped else 'none'}.", ""]
    write_report(args.out, lines)


if __name__ == "__main__":
    main()
