"""How far the square-root filter is from its dense-QR floor (issue 15, item 2): one filter run on
simulated handheld data, every matrix the filter triangularizes recorded (the IMU fold-in, the
update, the marginalization, the drifting-effect diffusion: ``filter/srf.triangularize``), then the
same QRs timed alone in the same process. The ratio says how much of a step is the algebra the
paper's filter cannot avoid and how much is the Python work around it (landmarks: triangulation,
Jacobian chains, nullspace projection; benchmarks/profile_filter.py).

    python benchmarks/qr_floor.py [--duration 10] [--features 50 100 200 400]

Writes docs/results/qr_floor.md.
"""
from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "results" / "qr_floor.md"


def one(features: int, duration: float, seed: int = 1) -> dict:
    import rvio2_gtsam.filter.srf as srf
    from rvio2_gtsam.estimator.model import model_for
    from rvio2_gtsam.estimator.run import run_estimator
    from rvio2_gtsam.sim.simulate import SimConfig, simulate

    ds = simulate(SimConfig(duration=duration, seed=seed, features=features)).dataset
    model = model_for(ds)
    res = run_estimator("filter", ds, model, init="groundtruth")  # the step time, nothing recorded
    recorded = []
    original = srf.triangularize

    def recording(A, b=None):
        recorded.append((np.array(A, copy=True), None if b is None else np.array(b, copy=True)))
        return original(A, b)

    srf.triangularize = recording
    try:
        run_estimator("filter", ds, model, init="groundtruth")
    finally:
        srf.triangularize = original
    t0 = time.perf_counter()
    for A, b in recorded:
        original(A, b)
    qr_s = time.perf_counter() - t0
    steps = len(res.t_ns) - 1
    rows = [A.shape[0] for A, _ in recorded]
    return {"features": features, "steps": steps, "filter_ms": res.ms_per_step, "qr_ms": 1e3 * qr_s / steps,
            "qrs_per_step": len(recorded) / steps, "rows_max": max(rows), "cols_max": max(A.shape[1] for A, _ in recorded)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=10.0)
    p.add_argument("--features", type=int, nargs="+", default=[50, 100, 200, 400])
    args = p.parse_args(argv)
    lines = ["# The square-root filter against its dense-QR floor", "",
             f"`python benchmarks/qr_floor.py --duration {args.duration:g} --features {' '.join(map(str, args.features))}`: "
             f"simulated handheld, {args.duration:g} s, window 15, start from the truth, nominal model; "
             f"{platform.processor() or platform.machine()}, one BLAS thread (factors/_threads.py). The QR time is every "
             "matrix the filter triangularized in the run (`filter/srf.triangularize`: IMU fold-in, update, "
             "marginalization), re-triangularized alone in the same process.", "",
             "| features/image | steps | filter ms/step | dense-QR floor ms/step | filter / floor | QRs per step | largest QR (rows × cols) |",
             "|---:|---:|---:|---:|---:|---:|---|"]
    for f in args.features:
        r = one(f, args.duration)
        lines.append(f"| {f} | {r['steps']} | {r['filter_ms']:.1f} | {r['qr_ms']:.2f} | {r['filter_ms'] / r['qr_ms']:.1f} | "
                     f"{r['qrs_per_step']:.1f} | {r['rows_max']} × {r['cols_max']} |")
        print(lines[-1], flush=True)
    OUT.write_text("\n".join(lines) + "\n")
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
