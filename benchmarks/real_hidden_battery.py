"""The diagnosis on real data with a known answer: EuRoC V1_01 (gtsam's eqvio_processed_30s.csv, real
IMU and real feature tracks), each effect of ``HIDABLE_IN_REAL`` hidden exactly in the real
measurements (rvio2_gtsam/sim/hide_real.py) at a realistic magnitude, then diagnosed.

Per effect: the hidden value, the first-ranked effect, whether the hidden effect is named first (ranked
first and a finding), its estimate on the unmodified and on the modified data (each the effect test's
refit), the difference of the modified estimate from the expected one in σ of that estimate, and χ²/dof
(ungated) of the nominal model → with the first-ranked finding added. The expected estimate is the
unmodified one moved by the hidden change (hide_real's "Exactness"): ``t̂_d + v``;
``Log(Exp(δθ̂)·Exp(v))``; camera intrinsics ``θ̂ + (v − nominal)`` (= ``v`` itself when θ̂ is nominal);
``D̂·D_h``; ``T̂_g + T_h``.

    python benchmarks/real_hidden_battery.py [--quick] [--effects NAME ...] [--duration S] [--workers N] [--keep DIR]
                                             [--scale K] [--out FILE]

``--quick``: time_offset and focal_length on the first 10 s. ``--keep DIR``: also pickle each case's
diagnosis (rvio2_gtsam.diagnosis.report.Diagnosis, with every refit) as DIR/CASE.pkl, to study the
decision rules on them without refitting. Writes docs/results/real_hidden_battery.md.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import gtsam
from types import SimpleNamespace

import numpy as np

from factors.effects import get_effect, upper_triangular_from_vector, upper_triangular_to_vector
from rvio2_gtsam.diagnosis.report import diagnose
from rvio2_gtsam.estimator.model import model_for
from rvio2_gtsam.estimator.noise import noise_model
from rvio2_gtsam.estimator.steps import slice_dataset
from rvio2_gtsam.io.eqvio import eqvio_dataset, read_eqvio_csv
from rvio2_gtsam.sim.hide_real import HIDABLE_IN_REAL, declared_calibration, hide_effect
from rvio2_gtsam.studies.report import write_report

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "results" / "real_hidden_battery.md"
QUICK_EFFECTS = ("time_offset", "focal_length")
MAX_REFERENCE_EFFECTS = 2  # effects the unmodified data's own diagnoses may add to the reference model
QUICK_DURATION_S = 10.0
_AXIS = np.array([1.0, -2.0, 2.0]) / 3.0  # a mixed axis (unit)


def hidden_values(nominal) -> dict[str, list[float]]:
    """Realistic magnitudes on the V1_01 camera (absolute values where §5 says so)."""
    c = nominal.camera
    chosen = {
        "time_offset": [0.015],  # s, relative to the declared t_d
        "extrinsic_rotation": (np.radians(1.5) * _AXIS).tolist(),  # 1.5° about (1, −2, 2)/3
        "focal_length": [c.fu + 6.0, c.fv + 6.0],
        "principal_point": [c.cu + 5.0, c.cv - 4.0],
        "radial_distortion": [-0.03, 0.01],
        "tangential_distortion": [1e-3, -1e-3],
        "gyro_intrinsics": [1.01, 0.005, 0.99, -0.005, 0.005, 1.01],  # ~1 % scale, ~0.5 % misalignment
        "accel_intrinsics": [0.99, 0.004, 1.01, 0.005, -0.004, 1.01],
        "gyro_g_sensitivity": [0.002, -0.001, 0.0015, 0.001, 0.002, -0.001, -0.0015, 0.001, 0.002],
    }
    # any other hidable effect (a plugin's) at the magnitude of its registry entry
    return {**chosen, **{n: list(get_effect(n).study_value) for n in HIDABLE_IN_REAL
                         if n not in chosen and get_effect(n).study_value is not None}}


def scaled_values(values: dict[str, list[float]], nominal, scale: float) -> dict[str, list[float]]:
    """Each hidden change multiplied by ``scale`` (``--scale``): t_d, δθ and T_g times scale, D = I + scale·(D − I),
    camera intrinsics nominal + scale·(v − nominal)."""
    out = {}
    for name, v in values.items():
        v = np.asarray(v, float)
        if name in ("gyro_intrinsics", "accel_intrinsics"):
            base = upper_triangular_to_vector(np.eye(3))
        elif get_effect(name).projection:  # absolute camera intrinsics
            base = np.asarray(get_effect(name).nominal_value(nominal), float)
        else:  # time_offset (relative to the declared t_d), extrinsic_rotation, gyro_g_sensitivity: zero-based
            base = np.zeros_like(v)
        out[name] = (base + scale * (v - base)).tolist()
    return out


def expected_estimate(name: str, unmodified: np.ndarray, applied: np.ndarray, nominal) -> np.ndarray:
    """What the estimate on the modified data should be, given the one on the unmodified data."""
    if name in ("time_offset", "gyro_g_sensitivity"):
        return unmodified + applied
    if name == "extrinsic_rotation":
        return gtsam.Rot3.Logmap(gtsam.Rot3.Expmap(unmodified).compose(gtsam.Rot3.Expmap(applied)))
    if name in ("gyro_intrinsics", "accel_intrinsics"):
        return upper_triangular_to_vector(upper_triangular_from_vector(unmodified) @ upper_triangular_from_vector(applied))
    return unmodified + (applied - get_effect(name).nominal_value(nominal))  # absolute camera intrinsics


def _fmt(v, digits=5) -> str:
    return "[" + ", ".join(f"{x:.{digits}g}" for x in np.atleast_1d(v)) + "]"


def _test(d, name):
    """The effect's test, or, when the reference model already holds it, its estimate in the base fit."""
    found = next((t for t in d.candidates.tests if t.name == name), None)
    if found is not None:
        return found
    res = d.base.result
    return SimpleNamespace(name=name, estimate=res.effects[name][-1].tolist(), sigma=res.effect_sigmas[name][-1].tolist(),
                           finding=False, recommended=False, in_model=True)


def _rank(d, name):
    names = [t.name for t in d.candidates.tests]
    return names.index(name) + 1 if name in names else "in the model"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help=f"{', '.join(QUICK_EFFECTS)} on the first {QUICK_DURATION_S:g} s")
    ap.add_argument("--effects", nargs="+", choices=HIDABLE_IN_REAL, help="the effects to hide (default: all hidable)")
    ap.add_argument("--duration", type=float, default=None, help="seconds of the recording (default 30, quick 10)")
    ap.add_argument("--workers", type=int, default=None, help="parallel fits (default: every core)")
    ap.add_argument("--init", default="rest", choices=["rest", "groundtruth"],
                    help="initialization (default rest, as rvio2 diagnose)")
    ap.add_argument("--csv", type=Path, default=None, help="the EqVIO CSV (default: the gtsam wheel's)")
    ap.add_argument("--scale", type=float, default=1.0,
                    help="multiply each hidden change by this (default 1: the realistic magnitudes; a detection threshold study)")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--keep", type=Path, default=None,
                    help="also pickle each case's diagnosis there (CASE.pkl: replay the decision rules without refitting)")
    args = ap.parse_args()
    names = list(args.effects or (QUICK_EFFECTS if args.quick else HIDABLE_IN_REAL))
    duration = args.duration if args.duration is not None else (QUICK_DURATION_S if args.quick else None)
    t_start = time.perf_counter()

    ds0 = eqvio_dataset(read_eqvio_csv(args.csv))
    ds0 = slice_dataset(ds0, None, duration)
    span = (ds0.imu.t_ns[-1] - ds0.imu.t_ns[0]) * 1e-9
    nominal = declared_calibration(ds0)
    values = scaled_values(hidden_values(nominal), nominal, args.scale)

    reference: list[str] = []  # what the unmodified data call for (the loop followed on them first)

    def run(ds, truth):
        t0 = time.perf_counter()
        # as rvio2 diagnose: noise measured per data set, then the reference model's effects added
        model, _ = noise_model(ds, model_for(ds), init=args.init)
        for e in reference:
            model = model.with_effect(e)
        d = diagnose(ds, model, init=args.init, workers=args.workers, truth=truth, progress=True)
        if args.keep is not None:
            import pickle

            args.keep.mkdir(parents=True, exist_ok=True)
            case = next(iter(truth), "unmodified") + "".join(f"+{e}" for e in reference)
            (args.keep / f"{case}.pkl").write_bytes(pickle.dumps(d))
        return d, time.perf_counter() - t0

    base, s_base = run(ds0, {})
    loop = [f"{base.candidates.verdict} (χ²/dof {base.base.chi2_per_dof_ungated:.3f}, ATE {base.ate_base:.4f} m)"]
    while base.after_name is not None and len(reference) < MAX_REFERENCE_EFFECTS:  # follow the loop on the real data
        reference.append(base.after_name)
        base, s = run(ds0, {})
        s_base += s
        loop.append(f"{base.candidates.verdict} (χ²/dof {base.base.chi2_per_dof_ungated:.3f}, ATE {base.ate_base:.4f} m)")
    print("unmodified data, the loop: " + " → ".join(loop), flush=True)
    first0 = base.candidates.tests[0]
    print(f"unmodified: χ²/dof {base.base.chi2_per_dof_ungated:.3f}, first ranked {first0.name} "
          f"(recommended {first0.recommended}), {s_base:.0f} s", flush=True)
    rows = ["| hidden effect | hidden value | first ranked | named first | rank (recommended) | estimate on unmodified ± σ | "
            "estimate on modified ± σ | expected | max |mod − expected|/σ | χ²/dof nominal → first added | "
            "dropped | s |", "|---|---|---|---|---|---|---|---|---:|---|---|---:|"]
    a0 = base.after
    rows.append(f"| (none) | – | {first0.name} | – | – | – | – | – | – | {base.base.chi2_per_dof_ungated:.3f} → "
                f"{'–' if a0 is None else f'{a0.chi2_per_dof_ungated:.3f}'} "
                f"({base.after_name or base.candidates.verdict}) | – | {s_base:.0f} |")
    for name in names:
        ds, info = hide_effect(ds0, name, values[name])
        applied = np.asarray(info["effects"][name], float)
        t_unmod = _test(base, name)
        expected = expected_estimate(name, np.asarray(t_unmod.estimate, float), applied, nominal)
        d, secs = run(ds, {name: expected})
        t = _test(d, name)
        first = d.candidates.tests[0]
        named = first.name == name and first.recommended if name not in reference else None
        z = np.max(np.abs(np.asarray(t.estimate) - expected) / np.maximum(np.asarray(t.sigma), 1e-300))
        after = d.after
        chi2 = (f"{d.base.chi2_per_dof_ungated:.3f} → {'–' if after is None else f'{after.chi2_per_dof_ungated:.3f}'}"
                f" ({d.after_name or d.candidates.verdict})")
        drops = ", ".join(f"{k} {v}" for k, v in info["dropped"].items() if v) or "–"
        rows.append(f"| {name} | {_fmt(applied)} | {first.name} | {'n/a (in the model)' if named is None else 'yes' if named else 'no'} | {_rank(d, name)} "
                    f"({'yes' if t.recommended else 'no'}) | {_fmt(t_unmod.estimate)} ± {_fmt(t_unmod.sigma, 2)} | "
                    f"{_fmt(t.estimate)} ± {_fmt(t.sigma, 2)} | {_fmt(expected)} | {z:.2f} | {chi2} | {drops} | {secs:.0f} |")
        print(rows[-1], flush=True)

    cmd = "python benchmarks/real_hidden_battery.py" + (" --quick" if args.quick else "") + \
        (f" --effects {' '.join(args.effects)}" if args.effects else "") + \
        (f" --duration {args.duration:g}" if args.duration is not None else "") + \
        (f" --scale {args.scale:g}" if args.scale != 1.0 else "") + \
        (f" --out {args.out.relative_to(ROOT) if args.out.is_relative_to(ROOT) else args.out}" if args.out != OUT else "")
    head = [
        "# The diagnosis on real data with a known answer (EuRoC V1_01, effects hidden in the real measurements)", "",
        "Reference model: the loop followed on the unmodified data first (diagnose, add what it recommends, "
        f"again): {' → '.join(loop)}; reference model {reference or 'nominal'}. Each hidden case is diagnosed "
        "with the reference model, as a user who has followed the loop on the recording would.", "",
        f"`{cmd}` ({time.perf_counter() - t_start:.0f} s wall{', QUICK: a subset' if args.quick else ''}). "
        f"Data: gtsam's eqvio_processed_30s.csv (`rvio2 import eqvio`), {span:.1f} s: the real ADIS16448 IMU and EqVIO's "
        "real feature tracks (undistorted pixels K·(x_n, y_n), distortion zero). Each effect hidden alone with "
        "`rvio2_gtsam.sim.hide_real.hide_effect` (the declared calibration unchanged), then `diagnose` (square-root "
        f"filter, window 15, init {args.init}, noise measured on each data set as `rvio2 diagnose` does: "
        "estimator/noise.py).", "",
        "Columns: *named first* = the hidden effect is ranked first **and** recommended (the verdict \"add it\"); estimates are each effect "
        "test's refit (final value ± σ); *expected* = the unmodified estimate moved by the hidden change "
        "(t̂_d + v; Log(Exp(δθ̂)Exp(v)); camera intrinsics θ̂ + (v − nominal); D̂·D_h; T̂_g + T_h), *max |mod − "
        "expected|/σ* in σ of the modified estimate (the two fits share the measurements, so their noise mostly "
        "cancels in the difference); χ²/dof ungated, nominal model → the first-ranked finding added, on the same data. "
        "First row: the unmodified data.", "",
    ]
    write_report(args.out, head + rows + [""])


if __name__ == "__main__":
    main()
