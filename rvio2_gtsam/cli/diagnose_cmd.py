"""``rvio2 diagnose DATASET [--with NAME]... --out DIR`` (CONVENTIONS §6): fit the model with the
square-root filter, refit it with every effect of docs/effects.md it does not hold (in parallel on the local
cores), test each (Wald test, observability, Bonferroni-corrected decision) and write
``DIR/diagnosis.json``, the figures (PNG) and ``DIR/report.html`` with the before/after of adding
the first-ranked finding. See rvio2_gtsam/diagnosis/ for the statistics."""
from __future__ import annotations


from .run_cmd import add_dataset_arguments, load
from .help import HelpFormatter, effects_help, plain


def add_parser(sub) -> None:
    p = sub.add_parser("diagnose", help="name the physical effect a model is missing", description=plain(__doc__), epilog=effects_help(),
                       formatter_class=HelpFormatter)
    p.add_argument("--workers", type=int, default=None, help="parallel fits (default: every core)")
    add_dataset_arguments(p)


def run(args) -> int:
    from ..diagnosis.pool import shared_pool

    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers {args.workers}: must be at least 1")
    # the workers start first, and warm up while this process imports the diagnosis, reads the data
    # and measures the noise; they also render figures of the report
    with shared_pool(args.workers):
        from ..diagnosis.report import diagnose, summary_lines, write_diagnosis

        ds, model = load(args)
        d = diagnose(ds, model, window=args.window, init=args.init, workers=args.workers, progress=True)
        js = write_diagnosis(args.out, d, model.nominal.camera)
    print("\n".join(summary_lines(js)))
    print(f"wrote {args.out}/diagnosis.json, report.html and {len(js.get('figures', {}))} figures")
    drifting = {t.name: t.density for t in d.drift if t.drifting}
    withs = " ".join(f"--walk {n}={drifting[n]:.2g}" if n in drifting else f"--with {n}"
                     for n in [*args.effects, *([d.after_name] if d.after_name else [])])
    withs = " ".join([withs] + [f"--walk {n}={q:g}" for n, q in getattr(d.model, "walks", {}).items()]).strip()
    print(f"next: rvio2 run {args.dataset} --estimator filter {withs + ' ' if withs else ''}--out {args.out}_run")
    return 0
