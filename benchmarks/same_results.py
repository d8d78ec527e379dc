"""Are the filters' results unchanged by a refactor? The filter and EKF Monte Carlo (simulated
``handheld``, started from a draw of the prior) run on the code of ``--before`` (a git revision, from a
temporary worktree) and on the current code, in one call: χ²/dof, ATE and mean NEES per run, and the
largest difference (the vectorized camera step must leave them unchanged to 1e-6). The current
code runs twice: with the algorithm of ``--before`` (``SAME_ALGORITHM``: the refactor's check) and with
its defaults (what a changed default did).

    python benchmarks/same_results.py [--before dbf7982] [--runs 6] [--duration 6]

Writes docs/results/same_results.md.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# the current code run with the algorithm of --before (it had no early stop of the adaptive iterations)
SAME_ALGORITHM = {"converged_decrement": 0.0}
FIELDS = ("χ²/dof", "ATE m", "ATE deg", "mean NEES position", "mean NEES orientation")

SCRIPT = r"""
import json
import rvio2_gtsam  # first: one BLAS thread before numpy loads
import numpy as np
from rvio2_gtsam.studies.montecarlo import RunSpec, run_one
out = []
for est in ("filter", "ekf"):
    for s in range({runs}):
        r = run_one(RunSpec(seed=s, estimator=est, duration={duration}, init="sampled", options={options}))
        out.append([est, s, r.chi2_per_dof, r.ate_m, r.ate_deg, float(np.mean(r.nees_position)),
                    float(np.mean(r.nees_orientation))])
print("RESULT" + json.dumps(out))
"""


def run(pythonpath: str | None, runs: int, duration: float, cwd: str, options: dict | None = None) -> list:
    env = dict(os.environ)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    proc = subprocess.run([sys.executable, "-c", SCRIPT.format(runs=runs, duration=duration, options=repr(options or {}))], capture_output=True,
                          text=True, env=env, cwd=cwd)
    line = next((x for x in proc.stdout.splitlines() if x.startswith("RESULT")), None)
    if line is None:
        raise SystemExit(f"same_results: the run failed:\n{proc.stderr[-2000:]}")
    return json.loads(line[len("RESULT"):])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", default="dbf7982")
    ap.add_argument("--runs", type=int, default=6)
    ap.add_argument("--duration", type=float, default=6.0)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "same_results.md")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        wt = Path(tmp) / "before"
        if subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(wt), args.before],
                          capture_output=True).returncode != 0:
            raise SystemExit(f"same_results: cannot check out {args.before}")
        try:
            before = run(str(wt), args.runs, args.duration, tmp)
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(wt)], capture_output=True)
        same = run(None, args.runs, args.duration, tmp, SAME_ALGORITHM)
        now = run(None, args.runs, args.duration, tmp)

    def worst(a, b):
        return [max(abs(x[i] - y[i]) for x, y in zip(a, b)) for i in range(2, 2 + len(FIELDS))]

    def table(res):
        return ["| estimator | seed | " + " | ".join(FIELDS) + " |", "|---|---:|" + "---:|" * len(FIELDS)] + [
            f"| {n[0]} | {n[1]} | " + " | ".join(f"{v:.9g}" for v in n[2:]) + " |" for n in res]

    def words(w):
        return ", ".join(f"{f} {x:.1e}" for f, x in zip(FIELDS, w))

    lines = ["# Filter and EKF Monte Carlo: before and after", "",
             f"`python benchmarks/same_results.py --before {args.before} --runs {args.runs} --duration {args.duration:g}`: "
             f"simulated `handheld`, {args.duration:g} s, started from a draw of the prior (`init=sampled`), "
             f"the code of `{args.before}` (from a git worktree) and the current code in one call.", "",
             f"**The refactor**: the current code with `{SAME_ALGORITHM}` (the algorithm of `{args.before}`: the "
             "adaptive iterations never stop early), largest difference against before: " + words(worst(before, same)) + ".",
             "",
             "**The defaults now** (the adaptive iterations stop once a step moves the state by less than 10 % of its σ, "
             "`filter/driver.CONVERGED_DECREMENT`), largest difference against before: " + words(worst(before, now)) + ".",
             "", "The values now, with the defaults:", "", *table(now), "",
             "The values with the algorithm of before:", "", *table(same), ""]
    args.out.write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
