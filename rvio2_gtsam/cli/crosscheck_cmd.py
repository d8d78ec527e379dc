"""``rvio2 crosscheck DATASET --estimate FILE.tum [--covariance FILE] [--with NAME]... --out DIR``:
compare an external estimator's trajectory (for instance the C++ R-VIO2 on the same data) with
the oracle smoother, pose by pose, normalized by the oracle's covariance.

The estimate is a TUM file of IMU poses in G on the IMU clock (as ``rvio2 run`` writes). The
optional covariance file is the ``covariance.csv`` format of ``rvio2 run``: header line
``#timestamp [ns], cov_theta (3x3 row-major, rad^2), cov_p (3x3 row-major, m^2)`` then one row per
pose, 19 comma-separated numbers; δθ with ``R_true = R_est·Exp(δθ)`` (right perturbation),
δp = p_true − p_est in G. The estimate's G must be the oracle's: run both from the same
initialization (``--init groundtruth`` when the external estimator starts from ground truth).
Writes ``crosscheck.json`` and ``crosscheck.png``."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import DataError
from .run_cmd import add_dataset_arguments, load
from .help import HelpFormatter, plain


def add_parser(sub) -> None:
    p = sub.add_parser("crosscheck", help="compare an external estimate with the oracle smoother",
                       description=plain(__doc__), formatter_class=HelpFormatter)
    p.add_argument("--estimate", required=True, type=Path, help="TUM trajectory of the estimator to check")
    p.add_argument("--covariance", type=Path, help="its covariance file (format above)")
    add_dataset_arguments(p)


def run(args) -> int:
    from ..estimator.run import run_estimator
    from ..evaluation.crosscheck import crosscheck, read_covariance_csv
    from ..io.tum import read_tum
    from ..outputs import atomic_output_dir

    estimate = read_tum(args.estimate)
    cov_t = cov_p = None
    if args.covariance is not None:
        t_c, cov_t, cov_p = read_covariance_csv(args.covariance)
        if len(t_c) != len(estimate.t_ns) or np.any(t_c != estimate.t_ns):
            raise DataError(args.covariance, f"its stamps are not those of {args.estimate}")
    ds, model = load(args)
    oracle = run_estimator("smoother", ds, model, window=args.window, init=args.init, progress=True)
    cc = crosscheck(oracle, estimate, cov_t, cov_p)
    summary = {"dataset": str(args.dataset), "estimate": str(args.estimate), "model": list(model.effects),
               **cc.summary()}
    with atomic_output_dir(args.out) as tmp:
        (tmp / "crosscheck.json").write_text(json.dumps(summary, indent=1))
        _figure(cc, tmp / "crosscheck.png", oracle)
    print(json.dumps(summary))
    return 0


def _figure(cc, path, oracle) -> None:
    from .. import timebase

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = timebase.seconds(cc.t_ns, oracle)
    fig, ax = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    for a, d2, joint, name in ((ax[0], cc.d2_orientation, cc.d2_orientation_joint, "orientation"),
                               (ax[1], cc.d2_position, cc.d2_position_joint, "position")):
        a.semilogy(t, np.maximum(d2, 1e-12), label=f"{name}: d² by the oracle covariance")
        if joint is not None:
            a.semilogy(t, np.maximum(joint, 1e-12), label=f"{name}: d² by oracle + estimate covariance")
        a.axhline(3.0, color="k", ls="--", lw=0.8, label="3 (one σ² per axis)")
        a.legend(fontsize=7)
        a.set_ylabel("d²")
    ax[1].set_xlabel(timebase.label(oracle))
    from ..diagnosis.figures import save_figure

    save_figure(fig, path)
