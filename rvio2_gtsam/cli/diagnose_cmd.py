"""``rvio2 diagnose DATASET [--with NAME]... --out DIR`` (CONVENTIONS §6): fit the model with the
square-root filter, refit it with every effect of docs/effects.md it does not hold (in parallel on the local
cores), test each (Wald test, observability, Bonferroni-corrected decision) and write
``DIR/diagnosis.json``, the figures (PNG) and ``DIR/report.html`` with the before/after of adding
the first-ranked finding. The statistics and how to read the report: docs/diagnosis.md."""
from __future__ import annotations

from ..errors import UsageError


from .run_cmd import add_dataset_arguments, load
from .help import HelpFormatter, effects_help, plain
from .options import count


def add_parser(sub) -> None:
    p = sub.add_parser("diagnose", help="name the physical effect a model is missing", description=plain(__doc__), epilog=effects_help(values=False),
                       formatter_class=HelpFormatter)
    p.add_argument("--workers", type=count, default=None, help="parallel fits (default: every core)")
    add_dataset_arguments(p)


def run(args) -> int:
    from ..diagnosis.pool import shared_pool

    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers {args.workers}: must be at least 1")
    # the workers start first, and warm up while this process imports the diagnosis, reads the data
    # and measures the noise; they also render figures of the report
    with shared_pool(args.workers):
        from ..diagnosis.report import diagnose, write_diagnosis
        from ..diagnosis.terminal import summary_lines

        ds, model = load(args)
        d = diagnose(ds, model, window=args.window, init=args.init, workers=args.workers, progress=True)
        js = write_diagnosis(args.out, d, model.nominal.camera)
    print("\n".join(summary_lines(js)))
    print(f"wrote {args.out}/diagnosis.json, report.html and {len(js.get('figures', {}))} figures")
    print(f"next: {next_command(args, d)}")
    return 0


def next_command(args, d) -> str:
    """The ``rvio2 run`` command that fits the model of the report's "after" (or the model) exactly as the
    diagnosis did: the filter, the data set options given, every effect as the drift test chose it and the
    pixel σ the fits used when it was measured (report.model_options)."""
    import shlex

    from ..diagnosis.report import model_options
    from .run_cmd import dataset_options, pixel_noise_measured

    opts = [*model_options(d, pixel_noise_measured(args)), *dataset_options(args)]
    return (f"rvio2 run {shlex.quote(str(args.dataset))} --estimator filter {' '.join(opts) + ' ' if opts else ''}"
            f"--out {shlex.quote(str(args.out))}_run")
