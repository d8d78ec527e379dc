"""``rvio2 demo [--out DIR] [--real]``: the whole loop on a built-in data set with a hidden effect.
Simulate ``handheld`` motion with a hidden camera-IMU time offset (10 ms by default), diagnose
the nominal model, add the recommended effect (``model.with_effect(NAME)``), refit, and print and
plot the before and after: ``DIR/dataset`` (the data set and its truth.json), ``DIR/diagnosis``
(diagnosis.json, report.html, figures), ``DIR/demo.json``.

``--real``: the same loop on real data: EuRoC V1_01_easy, 30 s (gtsam's eqvio_processed_30s.csv,
imported as ``rvio2 import eqvio`` does), with the hidden effect put into the real measurements
exactly (``rvio2 hide``); noise measured from the data (docs/real_data.md)."""
from __future__ import annotations

from ..errors import UsageError

import json
import time
from pathlib import Path

from .help import HelpFormatter, effects_help, plain
from .options import add_config_argument, add_out_argument, count, number, seed


def add_parser(sub) -> None:
    p = sub.add_parser("demo", help="simulate a hidden effect, diagnose it, add it, refit", description=plain(__doc__), epilog=effects_help(),
                       formatter_class=HelpFormatter)
    add_out_argument(p, "output folder (default ./rvio2_demo)", required=False, default=Path("rvio2_demo"))
    add_config_argument(p)
    p.add_argument("--duration", type=number(float, 8.0, what="[s]"), default=15.0, help="seconds of data, rest included (default 15)")
    p.add_argument("--seed", type=seed, default=0, help="random seed of the simulation")
    p.add_argument("--effect", default="time_offset=0.01", metavar="NAME=VALUE[,VALUE...]",
                   help="the hidden effect (default time_offset=0.01)")
    p.add_argument("--workers", type=count, default=None, help="parallel fits (default: every core)")
    p.add_argument("--real", action="store_true",
                   help="real EuRoC V1_01 data (30 s, gtsam's example file) with the effect hidden in them")


def run(args) -> int:
    from factors.effects import get_effect

    from ..diagnosis.pool import shared_pool
    from ..diagnosis.report import diagnose, model_options, write_diagnosis
    from ..diagnosis.words import fmt_pm
    from ..diagnosis.terminal import summary_lines
    from ..estimator.model import model_for
    from ..io import read_dataset
    from ..outputs import atomic_output_dir
    from ..sim.simulate import SimConfig, simulate, write_simulation
    from .simulate_cmd import parse_effect

    name, value = parse_effect(args.effect)
    if args.real:
        return _run_real(args, name, value)
    if args.duration < 8.0:
        raise UsageError(f"--duration {args.duration}: the demo needs at least 8 s (2.5 s of rest and ramp)")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers {args.workers}: must be at least 1")
    t0 = time.perf_counter()
    with shared_pool(args.workers), atomic_output_dir(args.out) as tmp:  # the workers start during the simulation
        print(f"1. simulate {args.duration:g} s of handheld motion, hidden: {name} = {value}")
        sim = simulate(SimConfig(duration=args.duration, seed=args.seed, effects={name: value}))
        write_simulation(sim, tmp / "dataset")
        ds = read_dataset(tmp / "dataset")
        model = model_for(ds)
        print("2. diagnose the nominal model with the square-root filter (base fit + one refit per candidate effect)")
        d = diagnose(ds, model, workers=args.workers, progress=True)
        js = write_diagnosis(tmp / "diagnosis", d, model.nominal.camera)
        print("\n".join(summary_lines(js)[:-1] if "after" in js else summary_lines(js)))
        first = js["effects"][0]["name"] if js["effects"] else None
        if d.after_name is None:
            print(f"3. verdict: {js['verdict']}: nothing to add (first ranked: {first})")
        else:
            a = js["after"]
            print(f"3. add the first-ranked effect: model.with_effect({d.after_name!r})  "
                  f"(rvio2 run {args.out}/dataset --estimator filter --with {d.after_name})")
            print("4. refit, before → after:")
            print(f"   χ²/dof (ungated) {js['chi2_per_dof']:.3g} → {a['chi2_per_dof']:.3g}; "
                  f"gated {js['chi2_per_dof_gated']:.3g} → {a['chi2_per_dof_gated']:.3g}; "
                  f"landmarks gated {100 * js['gated_fraction']:.0f} % → {100 * a['gated_fraction']:.0f} %")
            print(f"   ATE {js['ate_m']:.3g} m → {a['ate_m']:.3g} m")
            tr = a.get("truth")
            unit = get_effect(d.after_name).units
            est = ", ".join(fmt_pm(v, s) for v, s in zip(a["estimate"], a["sigma"]))
            print(f"   {d.after_name} = {est} {unit} (±1σ)"
                  + (f"; truth {', '.join(f'{v:g}' for v in tr)} {unit}" if tr is not None else ""))
        summary = {"hidden": {name: value}, "first_ranked": first, "added": d.after_name,
                   "found_hidden": d.after_name == name, "chi2_per_dof_before": js["chi2_per_dof"],
                   "chi2_per_dof_after": js.get("after", {}).get("chi2_per_dof"),
                   "ate_m_before": js["ate_m"], "ate_m_after": js.get("after", {}).get("ate_m"),
                   "estimate": js.get("after", {}).get("estimate"), "sigma": js.get("after", {}).get("sigma"),
                   "truth": value, "seconds": round(time.perf_counter() - t0, 1)}
        (tmp / "demo.json").write_text(json.dumps(summary, indent=1))
    print(f"wrote {args.out}/ (report: {args.out}/diagnosis/report.html) in {summary['seconds']:.0f} s")
    opts = model_options(d, False)  # the simulator declares its pixel σ
    print(f"next: rvio2 run {args.out}/dataset --estimator filter {' '.join(opts) + ' ' if opts else ''}--out {args.out}/run")
    return 0


def _run_real(args, name, value) -> int:
    """The loop on the real V1_01 recording with ``name = value`` hidden in its measurements."""
    from ..diagnosis.pool import shared_pool
    from ..diagnosis.report import diagnose, model_options, write_diagnosis
    from ..diagnosis.terminal import summary_lines
    from ..estimator.model import model_for
    from ..estimator.noise import noise_model
    from ..io import read_dataset, write_dataset
    from ..io.eqvio import eqvio_dataset, read_eqvio_csv
    from ..outputs import atomic_output_dir
    from ..sim.hide_real import hide_effect
    from .run_cmd import noise_lines

    t0 = time.perf_counter()
    with shared_pool(args.workers), atomic_output_dir(args.out) as tmp:
        print(f"1. real EuRoC V1_01 (30 s, real IMU + EqVIO's tracks), hidden in the measurements: {name} = {value}")
        hidden, info = hide_effect(eqvio_dataset(read_eqvio_csv()), name, value)
        write_dataset(tmp / "dataset", hidden, omit_defaults=True)
        ds = read_dataset(tmp / "dataset")
        model, noise = noise_model(ds, model_for(ds))
        print("\n".join("   " + x for x in noise_lines(noise)))
        print("2. diagnose the nominal model with the square-root filter (base fit + one refit per candidate effect)")
        d = diagnose(ds, model, workers=args.workers, progress=True)
        js = write_diagnosis(tmp / "diagnosis", d, model.nominal.camera)
        print("\n".join(summary_lines(js)))
        summary = {"hidden": {name: value}, "verdict": js["verdict"], "added": d.after_name,
                   "found_hidden": d.after_name == name, "ate_m_before": js["ate_m"],
                   "ate_m_after": js.get("after", {}).get("ate_m"), "noise": noise,
                   "seconds": round(time.perf_counter() - t0, 1)}
        (tmp / "demo.json").write_text(json.dumps(summary, indent=1))
    print(f"wrote {args.out}/ (report: {args.out}/diagnosis/report.html) in {summary['seconds']:.0f} s")
    opts = model_options(d, str(noise.get("pixel", {}).get("source", "")).startswith("measured"))
    print(f"next: rvio2 run {args.out}/dataset --estimator filter {' '.join(opts) + ' ' if opts else ''}--out {args.out}/run")
    return 0
