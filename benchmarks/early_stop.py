"""The early stop of a diverging refit: which rule can stop a refit early
without stopping one that would not have diverged, and how much fit time it saves.

Every refit of the diagnosis is run to its end (no early stop) on many data sets: simulated
(each effect of CONVENTIONS §5 hidden alone, 8 s seed 0 and 20 s seed 1, clean 8 s seeds 0–4, and
the 30 s of benchmarks/bench_diagnose.py) and real (gtsam's V1_01 EqVIO tracks, unmodified and with
each hidable effect hidden in the real measurements, as benchmarks/real_hidden_battery.py does).
For each refit the running ungated landmark χ²/dof is compared with the base fit's on the same
images (recording.FitRecord.chi2_by_step), as ``RecordingFilter`` does while it runs; the final
verdict is effect_tests.diverged. A rule (ratio, share) stops a refit at the first image after the
base fit had used ``share`` of its landmark dof where the refit's χ²/dof exceeds ``ratio`` × the base's
plus 4 sampling σ. A **false stop** is a refit so stopped that does not end diverged: its test would
have been reported, and might have been a finding.

    python benchmarks/early_stop.py [--quick] [--workers N] [--cache DIR]

``--quick``: the 30 s and V1_01 data sets only. ``--cache``: keep each data set's fits there and
reuse them. Writes docs/results/early_stop.md.
"""
from __future__ import annotations

import argparse
import pickle
import time
from pathlib import Path

import numpy as np

from rvio2_gtsam.diagnosis import recording
from rvio2_gtsam.diagnosis.effect_tests import candidate_effects, diverged, run_fits
from rvio2_gtsam.estimator.model import model_for
from rvio2_gtsam.estimator.noise import noise_model

ROOT = Path(__file__).resolve().parents[1]
RULES = [(1.25, 0.2), (1.15, 0.2), (1.15, 0.3), (1.12, 0.3), (1.10, 0.3), (1.05, 0.3), (1.02, 0.3), (1.10, 0.2)]
SHARES = (0.2, 0.3, 0.4, 0.5)


def data_sets(quick: bool):
    """(tag, dataset) of every case, built lazily."""
    from rvio2_gtsam.sim.defaults import HIDDEN_EFFECT_VALUES as HIDDEN
    from rvio2_gtsam.sim.simulate import SimConfig, simulate

    yield "sim 30 s, time_offset (bench_diagnose)", lambda: simulate(SimConfig(duration=30.0, seed=0, effects={"time_offset": [0.01]})).dataset
    from rvio2_gtsam.io.eqvio import eqvio_dataset, read_eqvio_csv

    try:
        v101 = eqvio_dataset(read_eqvio_csv(None))
    except (FileNotFoundError, ValueError) as err:
        print(f"real V1_01 skipped: {err}", flush=True)
        v101 = None
    if v101 is not None:
        yield "real V1_01", lambda: v101
    if quick:
        return
    if v101 is not None:
        import sys

        sys.path.insert(0, str(ROOT / "benchmarks"))
        from real_hidden_battery import hidden_values
        from rvio2_gtsam.sim.hide_real import HIDABLE_IN_REAL, declared_calibration, hide_effect

        values = hidden_values(declared_calibration(v101))
        for name in HIDABLE_IN_REAL:
            yield f"real V1_01, {name} hidden", lambda name=name: hide_effect(v101, name, values[name])[0]
    for duration, seed in ((8.0, 0), (20.0, 1)):
        for name in [*HIDDEN, None]:
            effects = {name: HIDDEN[name]} if name else {}
            yield (f"sim {duration:g} s seed {seed}, {name or 'clean'}",
                   lambda d=duration, s=seed, e=effects: simulate(SimConfig(duration=d, seed=s, effects=e)).dataset)
    for seed in (2, 3, 4):
        yield f"sim 8 s seed {seed}, clean", lambda s=seed: simulate(SimConfig(duration=8.0, seed=s)).dataset


def fits_of(dataset, workers):
    """The base fit and every candidate's refit, each run to its end: the running χ² of each."""
    model, _ = noise_model(dataset, model_for(dataset))
    names, _ = candidate_effects(model)
    fits = run_fits(dataset, [model] + [model.with_effect(n) for n in names], workers=workers)
    base = fits[0]
    refits = {n: (f.chi2_by_step(), diverged(base, f), f.seconds) for n, f in zip(names, fits[1:]) if not isinstance(f, str)}
    return {"base": base.chi2_by_step(), "refits": refits, "failed": [n for n, f in zip(names, fits[1:]) if isinstance(f, str)]}


def running_ratio(base, ref):
    """(share of the base's landmark dof, refit χ²/dof ÷ base χ²/dof, refit dof, base dof, base χ²/dof) per image."""
    s0, c0, d0 = base
    s1, c1, d1 = ref
    i = np.searchsorted(s0, s1, side="right") - 1
    ok = (i >= 0) & (d1 > 0)
    i, c1, d1 = i[ok], c1[ok], d1[ok]
    ok = d0[i] > 0
    i, c1, d1 = i[ok], c1[ok], d1[ok]
    b = c0[i] / d0[i]
    return d0[i] / d0[-1], (c1 / d1) / b, d1, d0[i], b


def first_stop(base, ref, ratio, share):
    """Where the rule (recording.stops_early with this ratio and share) stops the refit (share of the data), or None."""
    s0, c0, d0 = base
    s1, c1, d1 = ref
    i = np.searchsorted(s0, s1, side="right") - 1
    ok = i >= 0
    j = np.flatnonzero(recording.stops_early(c1[ok], d1[ok], c0[i[ok]], d0[i[ok]], d0[-1], ratio, share))
    return None if j.size == 0 else float(d0[i[ok][j[0]]] / d0[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the 30 s simulation and the real V1_01 only")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--cache", type=Path, default=None, help="keep (and reuse) each data set's fits here")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "early_stop.md")
    args = ap.parse_args()
    t_start = time.perf_counter()
    cases = {}
    for tag, make in data_sets(args.quick):
        path = None if args.cache is None else args.cache / (tag.replace(" ", "_").replace(",", "").replace("/", "") + ".pkl")
        if path is not None and path.exists():
            cases[tag] = pickle.loads(path.read_bytes())
            continue
        t0 = time.perf_counter()
        cases[tag] = fits_of(make(), args.workers)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(pickle.dumps(cases[tag]))
        n_div = sum(v[1] for v in cases[tag]["refits"].values())
        print(f"{tag}: {len(cases[tag]['refits'])} refits, {n_div} diverged, {time.perf_counter() - t0:.0f} s", flush=True)

    refits = [(tag, n, c["base"], *v) for tag, c in cases.items() for n, v in c["refits"].items()]
    n_div = sum(r[4] for r in refits)
    secs_all = sum(r[5] for r in refits)
    rows = ["| ratio | after share | stopped | **false stops** | refit CPU-s saved | of all refit CPU-s |", "|---:|---:|---:|---:|---:|---:|"]
    for ratio, share in RULES:
        stops = [(r, first_stop(r[2], r[3], ratio, share)) for r in refits]
        stopped = [(r, x) for r, x in stops if x is not None]
        false = [r for r, x in stopped if not r[4]]
        saved = sum((1 - x) * r[5] for r, x in stopped if r[4])
        mark = " (now)" if (ratio, share) == (recording.EARLY_STOP_RATIO, recording.EARLY_STOP_MIN_SHARE) else ""
        rows.append(f"| {ratio:.2f}{mark} | {share:.1f} | {len(stopped)} | {len(false)}"
                    f"{' (' + '; '.join(f'{t}: {n}' for t, n, *_ in false) + ')' if false else ''} | {saved:.0f} | {saved / secs_all:.0%} |")
    margin = ["| after share | largest running ratio of a refit that ends not diverged (the five largest) |", "|---:|---|"]
    for share in SHARES:
        top = []
        for tag, n, base, ref, div, _ in refits:
            if div:
                continue
            frac, r, *_ = running_ratio(base, ref)
            if np.any(frac >= share):
                top.append((float(np.max(r[frac >= share])), tag, n))
        top.sort(reverse=True)
        margin.append(f"| {share:.1f} | " + "; ".join(f"**{x:.3f}** {t}: {n}" if i == 0 else f"{x:.3f} {t}: {n}"
                                                      for i, (x, t, n) in enumerate(top[:5])) + " |")
    per = ["| data set | refit | running ratio at 20 / 30 / 40 / 50 / 100 % | stopped at (rule now) | refit s |", "|---|---|---|---:|---:|"]
    for tag, n, base, ref, div, secs in refits:
        if not div:
            continue
        frac, r, *_ = running_ratio(base, ref)
        at = [r[min(np.searchsorted(frac, f), len(r) - 1)] for f in (0.2, 0.3, 0.4, 0.5)] + [r[-1]]
        x = first_stop(base, ref, recording.EARLY_STOP_RATIO, recording.EARLY_STOP_MIN_SHARE)
        per.append(f"| {tag} | {n} | {' / '.join(f'{v:.2f}' for v in at)} | {'–' if x is None else f'{x:.0%}'} | {secs:.1f} |")
    failed = [f"{t}: {n}" for t, c in cases.items() for n in c["failed"]]
    cmd = "python benchmarks/early_stop.py" + (" --quick" if args.quick else "")
    text = [
        "# Early stop of a diverging refit: the rule and its margin", "",
        f"`{cmd}` ({time.perf_counter() - t_start:.0f} s wall{', QUICK: a subset' if args.quick else ''}). "
        f"{len(cases)} data sets, {len(refits)} refits, each run to its end; {n_div} of them end diverged "
        "(effect_tests.diverged: ungated χ²/dof above 1.02× the base's plus 4σ). Running ratio: a refit's ungated "
        "landmark χ²/dof so far over the base fit's on the same images; share: of the base fit's landmark dof by that "
        "image. The rule in use: recording.EARLY_STOP_RATIO = "
        f"{recording.EARLY_STOP_RATIO}, EARLY_STOP_MIN_SHARE = {recording.EARLY_STOP_MIN_SHARE}.", "",
        "## Rules", "", *rows, "",
        "A false stop would report a refit as diverged that, run to its end, is not: its Wald test is lost.", "",
        "## Margin", "", *margin, "",
        "## The refits that end diverged", "", *per, "",
    ]
    if failed:
        text += [f"Refits that failed (not counted): {', '.join(failed)}", ""]
    args.out.write_text("\n".join(text))
    print("\n".join(rows + [""] + margin))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
