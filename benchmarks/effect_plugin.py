"""Effect plugins end to end: each hidden at its study magnitude in simulated data (``handheld``, 10 s, 100
features, seeds 3, 4, ...), the square-root filter with and without it (estimate ± σ against the truth, ATE), and the
diagnosis's verdict. Cases: ``radial_k3`` (shipped, a default candidate), ``gyro_scale_nonlinearity`` (shipped,
enabled by ``RVIO2_EFFECT_PLUGINS``), ``thin_prism`` (benchmarks/plugins/thin_prism.py: a plugin outside the
package, one file and the variable). Each case runs in its own process with its plugin enabled.

    python benchmarks/effect_plugin.py [--workers 2] [--seeds 3]

Writes docs/results/effect_plugin.md (the real-data counterpart of radial_k3: docs/results/real_hidden_radial_k3.md).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "results" / "effect_plugin.md"
CASES = (("radial_k3", None), ("gyro_scale_nonlinearity", "gyro_scale_nonlinearity"), ("thin_prism", "thin_prism"))

CASE = r"""
import json, sys, time
import numpy as np
from factors.effects import get_effect
from rvio2_gtsam.diagnosis.report import diagnose
from rvio2_gtsam.estimator.model import model_for
from rvio2_gtsam.estimator.run import ate_against_groundtruth, run_estimator
from rvio2_gtsam.sim.simulate import SimConfig, simulate
name, workers, seed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
truth = list(get_effect(name).study_value)
ds = simulate(SimConfig(duration=10.0, seed=seed, features=100, effects={name: truth})).dataset
base = run_estimator("filter", ds, model_for(ds))
held = run_estimator("filter", ds, model_for(ds).with_effect(name))
t0 = time.time()
d = diagnose(ds, model_for(ds), workers=workers, drift=False)
first = d.first
print(json.dumps({"truth": truth, "estimate": held.effects[name][-1].tolist(), "sigma": held.effect_sigmas[name][-1].tolist(),
                  "ate_base": ate_against_groundtruth(base, ds).rmse_m, "ate_held": ate_against_groundtruth(held, ds).rmse_m,
                  "chi2_base": base.chi2_per_dof, "chi2_held": held.chi2_per_dof, "first": first.name,
                  "verdict": d.candidates.verdict, "candidates": len(d.candidates.tests), "diagnose_s": time.time() - t0}))
"""


def run_case(name: str, variable: str | None, workers: int, seed: int) -> dict:
    env = dict(os.environ)
    if variable:
        env["RVIO2_EFFECT_PLUGINS"] = variable
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT / "benchmarks" / "plugins"), env.get("PYTHONPATH")) if p)
    r = subprocess.run([sys.executable, "-c", CASE, name, str(workers), str(seed)], env=env, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"{name}: {r.stderr[-2000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def _v(x, digits=4):
    return ", ".join(f"{v:.{digits}g}" for v in x)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seeds", type=int, default=3, help="simulation seeds 3, 4, ... per case")
    args = ap.parse_args()
    t0 = time.time()
    rows = []
    named = {}
    for name, variable in CASES:
        for seed in range(3, 3 + args.seeds):
            out = run_case(name, variable, args.workers, seed)
            named.setdefault(name, []).append(out["first"] == name and out["verdict"] == f"add {name}")
            z = max(abs(e - t) / s for e, t, s in zip(out["estimate"], out["truth"], out["sigma"]))
            rows.append(f"| `{name}` | {seed} | {'`RVIO2_EFFECT_PLUGINS=' + variable + '`' if variable else 'PLUGINS (default)'} | "
                        f"{_v(out['truth'])} | {_v(out['estimate'])} ± {_v(out['sigma'], 2)} | {z:.2f} | "
                        f"{100 * out['ate_base']:.2f} → {100 * out['ate_held']:.2f} | {out['first']} | {out['verdict']} | "
                        f"{out['candidates']} | {out['diagnose_s']:.0f} |")
            print(rows[-1], flush=True)
    text = "\n".join([
        "# Effect plugins end to end", "",
        f"`python benchmarks/effect_plugin.py --workers {args.workers} --seeds {args.seeds}` ({time.time() - t0:.0f} s wall): "
        "each plugin hidden at its study magnitude in simulated data (`handheld`, 10 s, 100 features, 1 px, seeds "
        f"{', '.join(str(3 + i) for i in range(args.seeds))}); the square-root filter "
        "without and with it; `diagnose` (no drift test). How a plugin is written: docs/adding_an_effect.md.", "",
        "| effect | seed | enabled by | truth | estimate ± σ | max \\|est − truth\\|/σ | ATE [cm] without → with | first ranked | verdict | candidates | diagnose [s] |",
        "|---|---:|---|---|---|---:|---|---|---|---:|---:|",
        *rows, "",
        "Named first (ranked first and the verdict): " + "; ".join(f"`{n}` {sum(v)} of {len(v)}" for n, v in named.items())
        + ".", "",
        "On real data: `radial_k3` hidden in the real V1_01 pixels is named first, its estimate 1.97σ from the "
        "expected one ([real_hidden_radial_k3.md](real_hidden_radial_k3.md)).", ""])
    OUT.write_text(text)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
