"""How much the oracle smoother's result hinges on COMPOSITION_SIGMA.

    python benchmarks/composition_sigma.py [--duration 5] [--out docs/results/composition_sigma.md]

The smoother keeps the global state of every step as variables tied by the composition factor
(R-VIO2 eq. 47–48) with a tiny σ: an equality "up to" σ. This runs the same simulated data with the
σ of the default, 100× and 1000× tighter and 10× looser, with GTSAM's default linear solver (Cholesky)
and with QR in both LM (``MULTIFRONTAL_QR``) and the marginalization (``EliminateQR``, the smoother's
default: smoother/fixed_lag.py), and reports the
ATE, χ²/dof, the largest position difference to the default run, and how often the marginals fell back
to QR (smoother/marginals.py).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

SIGMAS = [(1e-5, 1e-5, 1e-4), (1e-7, 1e-7, 1e-6), (1e-8, 1e-8, 1e-7), (1e-4, 1e-4, 1e-3)]


def run(duration: float, qr: bool, sigma) -> dict:
    import rvio2_gtsam.smoother.oracle as O
    from rvio2_gtsam.estimator.model import model_for
    from rvio2_gtsam.estimator.run import ate_against_groundtruth
    from rvio2_gtsam.sim.simulate import SimConfig, simulate

    ds = simulate(SimConfig(duration=duration, seed=1, features=60)).dataset
    saved = O.COMPOSITION_SIGMA
    O.COMPOSITION_SIGMA = sigma
    try:
        sm = O.OracleSmoother(ds, model_for(ds), window=15, init="groundtruth", qr=qr)
        t0 = time.perf_counter()
        r = sm.run()
        dt = time.perf_counter() - t0
    finally:
        O.COMPOSITION_SIGMA = saved
    return {"result": r, "ate": ate_against_groundtruth(r, ds).rmse_m, "fallbacks": sm.qr_marginal_steps,
            "seconds": dt, "steps": len(r.t_ns)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=5.0)
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs/results/composition_sigma.md")
    args = p.parse_args(argv)
    lines = ["# The oracle smoother against the composition factor's σ", "",
             f"`python benchmarks/composition_sigma.py --duration {args.duration:g}`: simulated `handheld`, "
             f"{args.duration:g} s (1.5 s of rest), 60 features, seed 1, window 15, start from the truth.", "",
             "| solver | σ (rad, m, m/s²) | ATE m | χ²/dof | max \\|Δp\\| to the default m | marginals by QR (steps) | s |",
             "|---|---|---:|---:|---:|---:|---:|"]
    for qr in (False, True):
        solver = "QR (LM and marginalization)" if qr else "Cholesky (GTSAM's default)"
        ref = None
        for s in SIGMAS:
            r = run(args.duration, qr, s)
            ref = ref if ref is not None else r["result"]
            d = float(np.abs(r["result"].p_G_I - ref.p_G_I).max())
            lines.append(f"| {solver} | {s[0]:g}, {s[1]:g}, {s[2]:g} | {r['ate']:.4f} | {r['result'].chi2_per_dof:.3f} | "
                         f"{d:.2e} | {r['fallbacks']} of {r['steps']} | {r['seconds']:.0f} |")
            print(lines[-1], flush=True)
    args.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
