"""The diagnosis battery, one scenario per call:

- ``single``: each effect with a study magnitude in the registry (``HIDDEN_EFFECT_VALUES``, docs/effects.md)
  hidden alone at it: rank of the hidden effect, its p-value, estimate vs
  truth, χ²/dof and ATE before and after adding the first-ranked effect;
- ``clean``: no hidden effect, ``--seeds`` seeds: fraction "consistent", fraction with no p < 1e-3;
- ``two``: time_offset and rolling_shutter hidden at once: diagnose, add the first, diagnose again,
  add the second;
- ``degenerate``: ``planar`` and ``one_axis`` motion, clean: the σ_post/σ_prior of every component
  (the self-calibration paper's Tables 2–3) and which effects are reported unobservable.

    python benchmarks/diagnose_battery.py SCENARIO [--duration 8] [--seeds 20] [--workers 1]

Writes docs/results/diagnosis_SCENARIO.md.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from factors.effects import get_effect
from rvio2_gtsam.diagnosis.report import diagnose
from rvio2_gtsam.estimator.model import model_for
from rvio2_gtsam.sim.defaults import HIDDEN_EFFECT_VALUES
from rvio2_gtsam.sim.simulate import SimConfig, simulate

ROOT = Path(__file__).resolve().parents[1]
HIDDEN = HIDDEN_EFFECT_VALUES


def _truth(sim):
    return {n: get_effect(n).value(sim.truth, sim.nominal) for n in HIDDEN}


def _lp(t):
    return "–" if t.log10_p is None or not np.isfinite(t.log10_p) else f"1e{t.log10_p:.0f}" if t.log10_p < -300 else f"{t.p_value:.1e}"


def single(args) -> list[str]:
    lines = ["| hidden | rank | p | first ranked | finding | verdict | max |est−truth|/σ | χ²/dof before → after | ATE [m] before → after | where (base fit) | s |",
             "|---|---:|---:|---|---|---|---:|---|---|---|---:|"]
    names = args.effects or list(HIDDEN)
    for name in names:
        t0 = time.perf_counter()
        sim = simulate(SimConfig(duration=args.duration, seed=args.seed, effects={name: HIDDEN[name]}))
        d = diagnose(sim.dataset, model_for(sim.dataset), workers=args.workers, truth=_truth(sim))
        tests = d.candidates.tests
        rank = [t.name for t in tests].index(name) + 1
        t = tests[rank - 1]
        z = np.max(np.abs(np.array(t.estimate) - np.array(HIDDEN[name])) / np.array(t.sigma))
        after = d.after
        c1 = f"{after.chi2_per_dof_ungated:.3f}" if after is not None else "–"
        a1 = f"{d.ate_after:.4f}" if d.ate_after is not None else "–"
        where = d.candidates.location.locations[0].words() if d.candidates.location and d.candidates.location.localized else "–"
        lines.append(f"| {name} | {rank} | {_lp(t)} | {tests[0].name} | {t.finding} | {d.candidates.verdict} | {z:.2f} | "
                     f"{d.base.chi2_per_dof_ungated:.3f} → {c1} | {d.ate_base:.4f} → {a1} | {where} | {time.perf_counter() - t0:.0f} |")
        print(lines[-1], flush=True)
    return lines


def clean(args) -> list[str]:
    lines = ["| seed | χ²/dof | consistent | smallest p (effect) | findings |", "|---:|---:|---|---|---|"]
    n_cons = n_nop = 0
    for seed in range(args.seed, args.seed + args.seeds):
        sim = simulate(SimConfig(duration=args.duration, seed=seed))
        d = diagnose(sim.dataset, model_for(sim.dataset), workers=args.workers, truth=_truth(sim))
        obs = [t for t in d.candidates.tests if t.error is None]
        best = min(obs, key=lambda t: t.log10_p)
        n_cons += d.candidates.consistent
        n_nop += not any(t.p_value < 1e-3 and t.observable and not t.diverged for t in obs)
        lines.append(f"| {seed} | {d.base.chi2_per_dof_ungated:.3f} | {d.candidates.consistent} | {_lp(best)} ({best.name}"
                     f"{', diverged' if best.diverged else ''}) | {[t.name for t in obs if t.finding]} |")
        print(lines[-1], flush=True)
    lines += ["", f"consistent: {n_cons}/{args.seeds}; no observable, non-diverged effect with p < 1e-3: {n_nop}/{args.seeds}"]
    return lines


def two(args) -> list[str]:
    hidden = {"time_offset": HIDDEN["time_offset"], "rolling_shutter": HIDDEN["rolling_shutter"]}
    sim = simulate(SimConfig(duration=args.duration, seed=args.seed, effects=hidden))
    model = model_for(sim.dataset)
    truth = _truth(sim)
    lines = []
    for step in range(3):
        d = diagnose(sim.dataset, model, workers=args.workers, truth=truth)
        first = d.candidates.tests[0]
        lines.append(f"- model {list(model.effects) or 'nominal'}: χ²/dof {d.base.chi2_per_dof_ungated:.3f}, consistent "
                     f"{d.candidates.consistent}; first ranked {first.name} (p {_lp(first)}, finding {first.finding}, "
                     f"estimate {np.round(first.estimate, 5).tolist()} ± {np.round(first.sigma, 5).tolist()})")
        print(lines[-1], flush=True)
        for name in model.effects:  # the effects the model already holds: their estimates in this fit
            est = np.asarray(d.base.result.effects[name][-1], float)
            sig = np.sqrt(np.diag(d.base.effect_cov[name]))
            z = np.abs(est - np.asarray(truth[name])) / sig
            lines.append(f"  - holds {name}: {np.round(est, 6).tolist()} ± {np.round(sig, 6).tolist()} "
                         f"(truth {np.round(truth[name], 6).tolist()}, max |est−truth|/σ {z.max():.2f}); ATE {d.ate_base:.4f} m")
            print(lines[-1], flush=True)
        if d.after_name is None:
            break
        model = model.with_effect(d.after_name)
    return lines


def degenerate(args) -> list[str]:
    lines = []
    for motion in ("planar", "one_axis"):
        sim = simulate(SimConfig(trajectory=motion, duration=args.duration, seed=args.seed))
        d = diagnose(sim.dataset, model_for(sim.dataset), workers=args.workers, truth=_truth(sim))
        lines += [f"### {motion}", "", "| effect | observable | p | σ_post/σ_prior per component |", "|---|---|---:|---|"]
        for t in d.candidates.tests:
            lines.append(f"| {t.name} | {t.observable} | {_lp(t)} | {np.round(t.sigma_ratio, 2).tolist()} |")
        lines.append("")
        print("\n".join(lines[-len(d.candidates.tests) - 2:]), flush=True)
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", choices=["single", "clean", "two", "degenerate"])
    ap.add_argument("--duration", type=float, default=8.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--effects", nargs="*", help="single: only these hidden effects")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results")
    args = ap.parse_args()
    t0 = time.perf_counter()
    body = {"single": single, "clean": clean, "two": two, "degenerate": degenerate}[args.scenario](args)
    head = [f"# Diagnosis battery: {args.scenario}", "",
            f"`python benchmarks/diagnose_battery.py {args.scenario} --duration {args.duration:g} --seed {args.seed}"
            + (f" --seeds {args.seeds}" if args.scenario == "clean" else "") + f" --workers {args.workers}` "
            f"({time.perf_counter() - t0:.0f} s wall). `handheld` unless stated, square-root filter, initialized at rest.", ""]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"diagnosis_{args.scenario}.md").write_text("\n".join(head + body) + "\n")
    print("\n".join(head + body))


if __name__ == "__main__":
    main()
