"""The diagnosis on data with an effect no candidate holds: where the misfit lives, what it is not.

Cases (each a whole ``diagnose``, the nominal model unless said):

- ``clean``: simulated, nothing hidden (must be "consistent", no location);
- ``lens6``, ``lens12``: simulated, then every track's pixels moved by a radial term the radial-tangential
  model does not have, ``x_d ← x_d (1 + k r^(2n))`` in normalized distorted coordinates (r⁶: k = 0.02; r¹²:
  k = 0.03), applied to the written measurements, not by the simulator's camera; and the same with
  ``radial_distortion`` held (the second round a user would run). Must end in a lens effect whose refit
  removes the radius structure or in "no candidate explains the misfit" at the radius, never an IMU, timing or
  extrinsic effect;
- ``clock``: a camera clock 2 ms late and 200 ppm fast (the simulator's ``--effect-drift``): must be "add
  time_offset" drifting linearly with the rate within 3σ;
- ``real``: EuRoC V1_01 (gtsam's eqvio_processed_30s.csv, real IMU and tracks), with the noise measured as
  ``rvio2 diagnose`` does;

and ``calibration``: the base fit of ``--seeds`` clean simulated data sets, the number of locations found
(α = 10⁻³ family-wise: about one in a thousand) and the smallest Bonferroni-adjusted p of each.

    python benchmarks/outside_the_list.py [--duration 20] [--seeds 30] [--cases clean lens6 ...] [--workers 2]

Writes docs/results/outside_the_list.md.
"""
from __future__ import annotations

import argparse
import copy
import time
from pathlib import Path

import numpy as np

from rvio2_gtsam.diagnosis.misfit_location import locate
from rvio2_gtsam.diagnosis.recording import fit
from rvio2_gtsam.diagnosis.report import diagnose, diagnosis_json
from rvio2_gtsam.estimator.model import model_for
from rvio2_gtsam.sim.simulate import SimConfig, simulate

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "results" / "outside_the_list.md"
FEATURES = 120
LENSES = {"lens6": (0.02, 3), "lens12": (0.03, 6)}  # k, n of x_d (1 + k r^(2n))


def lens_beyond_radtan(ds, k: float, n: int):
    """A copy of ``ds`` whose track pixels are moved radially by ``x_d (1 + k r^(2n))`` (normalized distorted
    coordinates), observations leaving the image dropped."""
    out = copy.deepcopy(ds)
    fu, fv, cu, cv = np.asarray(out.camera_sensor.intrinsics, dtype=float)
    width, height = out.camera_sensor.resolution
    uv = out.tracks.uv
    x, y = (uv[:, 0] - cu) / fu, (uv[:, 1] - cv) / fv
    s = 1.0 + k * (x * x + y * y) ** n
    moved = np.c_[cu + fu * x * s, cv + fv * y * s]
    keep = (moved[:, 0] >= 0) & (moved[:, 0] < width) & (moved[:, 1] >= 0) & (moved[:, 1] < height)
    out.tracks.t_ns, out.tracks.feature_id, out.tracks.uv = out.tracks.t_ns[keep], out.tracks.feature_id[keep], moved[keep]
    return out


def equidistant_declared_radtan(args):
    """A simulation through an equidistant (fisheye) lens whose cam0/sensor.yaml declares the best
    radial-tangential k1, k2 of it instead (least squares over the image's distorted radii): a lens model
    the candidates do not hold, as when a rig's calibration used the wrong model. Returns the data set and
    the radial RMS the fitted k1, k2 leave over the image [px]."""
    from dataclasses import replace

    from factors.camera_model import distort

    sim = simulate(SimConfig(duration=args.duration, seed=args.seed + 2, features=FEATURES,
                             distortion_model="equidistant"))
    ds = sim.dataset
    cs = ds.camera_sensor
    fu, fv, cu, cv = np.asarray(cs.intrinsics, dtype=float)
    W, H = cs.resolution
    # undistorted normalized points whose equidistant images fill the frame
    g = np.stack(np.meshgrid(np.linspace(-1.2, 1.2, 60), np.linspace(-0.8, 0.8, 40)), -1).reshape(-1, 2)
    xd_eq = distort("equidistant", np.asarray(cs.distortion_coefficients, dtype=float), g)
    inside = (np.abs(xd_eq[:, 0] * fu) < cu) & (np.abs(xd_eq[:, 1] * fv) < H - cv)
    g, xd_eq = g[inside], xd_eq[inside]
    r2 = np.sum(g * g, axis=1)
    A = np.concatenate([(g * r2[:, None]).reshape(-1, 1), (g * (r2 ** 2)[:, None]).reshape(-1, 1)], axis=1)
    b = (xd_eq - g).reshape(-1)
    k, *_ = np.linalg.lstsq(A, b, rcond=None)
    coeffs = np.array([k[0], k[1], 0.0, 0.0])
    left = distort("radial-tangential", coeffs, g) - xd_eq
    rms_px = float(np.sqrt(np.mean((left[:, 0] * fu) ** 2 + (left[:, 1] * fv) ** 2)))
    ds.camera_sensor = replace(cs, distortion_model="radial-tangential", distortion_coefficients=coeffs)
    return ds, rms_px


def _row(name: str, d, js: dict, seconds: float, truth_rate: float | None = None) -> str:
    loc = js.get("misfit_location") or []
    top = f"{loc[0]['coordinate']}: {_words(loc[0])}" if loc else "–"
    drift = next((t for t in js.get("drift_tests", []) if t["held"] == "added"), None)
    kind = "–" if drift is None else drift["kind"]
    if drift is not None and drift["kind"] == "linear" and drift["rate"]:
        r, s = drift["rate"][0], drift["rate_sigma"][0]
        kind += f" {1e6 * r:.1f} ± {1e6 * s:.1f} ppm" if truth_rate is not None else f" {r:.3g} ± {s:.2g}/s"
        if truth_rate is not None:
            kind += f" ({(r - truth_rate) / s:+.1f}σ)"
    shape = (js.get("missing_shape") or {}).get("words", "–")
    ate = "–" if js.get("ate_m") is None else f"{js['ate_m']:.4f}" + (
        f" → {js['after']['ate_m']:.4f}" if "after" in js and js["after"].get("ate_m") is not None else "")
    return (f"| {name} | {js['verdict']} | {js['chi2_per_dof']:.3f} | {top} | {len(loc)} | {kind} | {ate} | "
            f"{shape} | {seconds:.0f} |")


def _words(loc: dict) -> str:
    from rvio2_gtsam.diagnosis.words import location_words

    return location_words(loc)


def cases(args) -> list[str]:
    lines = ["| case | verdict | χ²/dof | first location | locations | drift test of the verdict's effect | ATE [m] "
             "before → after | shape of what is missing | s |", "|---|---|---:|---|---:|---|---|---|---:|"]
    clean = simulate(SimConfig(duration=args.duration, seed=args.seed, features=FEATURES)).dataset
    todo = []
    if "clean" in args.cases:
        todo.append(("clean", clean, model_for(clean), None))
    for name, (k, n) in LENSES.items():
        if name in args.cases:
            ds = lens_beyond_radtan(clean, k, n)
            todo.append((name, ds, model_for(ds), None))
            todo.append((f"{name} --with radial_distortion", ds, model_for(ds, ["radial_distortion"]), None))
    if "equidistant" in args.cases:
        ds, rms = equidistant_declared_radtan(args)
        print(f"equidistant lens declared as radial-tangential: the best k1, k2 leave {rms:.2f} px RMS", flush=True)
        todo.append((f"equidistant lens, declared radtan ({rms:.2f} px RMS left)", ds, model_for(ds), None))
        todo.append(("equidistant lens, declared radtan --with radial_distortion", ds,
                     model_for(ds, ["radial_distortion"]), None))
    if "clock" in args.cases:
        ds = simulate(SimConfig(duration=args.duration, seed=args.seed + 1, features=FEATURES,
                                effects={"time_offset": [0.002]}, drifts={"time_offset": 2e-4})).dataset
        todo.append(("clock (2 ms, 200 ppm)", ds, model_for(ds), 2e-4))
    if "real" in args.cases:
        from rvio2_gtsam.estimator.noise import noise_model
        from rvio2_gtsam.io.eqvio import eqvio_dataset, read_eqvio_csv

        ds = eqvio_dataset(read_eqvio_csv())
        model, _ = noise_model(ds, model_for(ds))
        todo.append(("real V1_01 (30 s)", ds, model, None))
    for name, ds, model, rate in todo:
        t0 = time.perf_counter()
        d = diagnose(ds, model, workers=args.workers)
        js = diagnosis_json(d, camera=model.nominal.camera)
        lines.append(_row(name, d, js, time.perf_counter() - t0, rate))
        print(lines[-1], flush=True)
        print("   ", js["headline"], flush=True)
    return lines


def calibration(args) -> list[str]:
    lines = ["| seed | χ²/dof | bins tested | locations | smallest p × tests |", "|---:|---:|---:|---:|---:|"]
    found, small = 0, []
    for seed in range(args.seed + 100, args.seed + 100 + args.seeds):
        ds = simulate(SimConfig(duration=8.0, seed=seed)).dataset
        model = model_for(ds)
        f = fit(ds, model)
        t = ds.images.t_ns * 1e-9
        m = locate(f, model.nominal.camera, t, t[0])
        every = locate(f, model.nominal.camera, t, t[0], alpha=1.0)  # the smallest p of the family
        p = every.locations[0].p_value * m.tests if every.locations else float("nan")
        found += m.localized
        small.append(p)
        lines.append(f"| {seed} | {f.chi2_per_dof_ungated:.3f} | {m.tests} | {len(m.locations)} | "
                     f"{'≥ 1' if not np.isfinite(p) else f'{p:.3g}'} |")
        print(lines[-1], flush=True)
    small = np.array([1.0 if not np.isfinite(p) else p for p in small])
    lines += ["", f"Located: {found} of {args.seeds}. Smallest p × tests below 0.05: {int(np.sum(small < 0.05))} "
              f"of {args.seeds} (a uniform p would give {0.05 * args.seeds:.1f})."]
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--cases", nargs="*", default=["clean", "lens6", "lens12", "equidistant", "clock", "real",
                                                   "calibration"])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    t0 = time.perf_counter()
    body = cases(args) if set(args.cases) - {"calibration"} else []
    if "calibration" in args.cases:
        body += ["", "### Calibration: the base fit of clean data (8 s handheld)", ""] + calibration(args)
    head = [f"# The diagnosis outside its own list", "",
            f"`python benchmarks/outside_the_list.py --duration {args.duration:g} --seed {args.seed} --seeds {args.seeds} "
            f"--cases {' '.join(args.cases)} --workers {args.workers}` ({time.perf_counter() - t0:.0f} s wall). Simulated: "
            f"`handheld`, {FEATURES} features, 1 px; the square-root filter, initialized at rest. What each case must give: "
            "the module docstring of the benchmark.", ""]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(head + body) + "\n")
    print("\n".join(head + body))


if __name__ == "__main__":
    main()
