"""Time ``rvio2 simulate`` on 60 s of ``handheld`` motion, stage by stage.

    python benchmarks/bench_simulate.py [--duration 60] [--repeats 3]

Writes docs/results/simulate_timing.md. The reference in the same run is the simulated
duration itself (the real-time factor) and the cost of the full command line run.
"""
from __future__ import annotations

import argparse
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from rvio2_gtsam.sim.simulate import SimConfig, simulate, write_simulation
from rvio2_gtsam.studies.report import write_report

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "simulate_timing.md")
    args = ap.parse_args()
    sim_s, write_s, cli_s = [], [], []
    for seed in range(args.repeats):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            sim = simulate(SimConfig(duration=args.duration, seed=seed))
            t1 = time.perf_counter()
            write_simulation(sim, Path(tmp) / "ds")
            t2 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "rvio2_gtsam.cli.main", "simulate", "--out",
                            str(Path(tmp) / "cli"), "--duration", str(args.duration), "--seed", str(seed)],
                           check=True, capture_output=True)
            t3 = time.perf_counter()
        sim_s.append(t1 - t0)
        write_s.append(t2 - t1)
        cli_s.append(t3 - t2)
    ds = sim.dataset
    med = lambda v: float(np.median(v))  # noqa: E731
    lines = [
        "# `rvio2 simulate` timing",
        "",
        f"`python benchmarks/bench_simulate.py --duration {args.duration:g} --repeats {args.repeats}` "
        f"on {platform.machine()} ({platform.python_version()}), median of {args.repeats} seeds.",
        "",
        f"Data: `handheld`, {args.duration:g} s, {len(ds.imu)} IMU samples, {len(ds.images)} images, "
        f"{len(ds.tracks)} observations, {len(sim.landmarks)} landmarks.",
        "",
        "| stage | seconds | × real time |",
        "|---|---:|---:|",
        f"| simulate (in memory) | {med(sim_s):.2f} | {med(sim_s) / args.duration:.3f} |",
        f"| write data set + truth.json | {med(write_s):.2f} | {med(write_s) / args.duration:.3f} |",
        f"| whole `rvio2 simulate` command (incl. start-up) | {med(cli_s):.2f} | {med(cli_s) / args.duration:.3f} |",
        "",
    ]
    write_report(args.out, lines)


if __name__ == "__main__":
    main()
