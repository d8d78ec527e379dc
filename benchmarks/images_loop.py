"""The loop from pixels: rolling shutter and a time offset hidden in rendered images (rvio2 simulate
--images), the OpenCV front end on them, and the estimator and diagnosis on its tracks.

    python benchmarks/images_loop.py [--scale 1.0] [--duration 30] [--seed 0] [--out docs/results/images_loop.md]

1. Render the images (textured room, each row from its own pose; EuRoC camera 752×480 at --scale 1).
2. Front end (rvio2_gtsam.frontend, as `rvio2 track`) → cam0/tracks.csv; its ms/frame.
3. Against truth (sim.track_truth): inlier error RMS, outlier fraction, lifetimes, features per image.
4. The same tracks at their true pixels ("exact tracks": same features, same lifetimes, no tracker error).
5. `rvio2 run --estimator filter` on both, without and with the hidden effects: ATE, χ²/dof, estimates.
6. `rvio2 diagnose` on the images: does it name the hidden effects?
Timings are wall-clock on this machine, while other jobs may share it (stated in the output).
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rvio2_gtsam.cli.main import main as rvio2  # noqa: E402
from rvio2_gtsam.frontend import track_images  # noqa: E402
from rvio2_gtsam.io import write_tracks  # noqa: E402
from rvio2_gtsam.sim.render import RenderParams  # noqa: E402
from rvio2_gtsam.sim.simulate import SimConfig, simulate, write_simulation  # noqa: E402
from rvio2_gtsam.sim.track_truth import track_truth  # noqa: E402

HIDDEN = {"rolling_shutter": [0.03], "time_offset": [0.01]}
EXACT_NOISE_PX = 1.0  # the simulator's own track model (rvio2 simulate without --images): true pixel + 1 px
SOURCE_LABEL = {"images": "front end on the images", "exact": "exact tracks (true pixels)",
                "exact1px": "exact tracks + 1 px noise"}


def cli(*argv) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = rvio2([str(a) for a in argv])
    return code, err.getvalue()


def run_filter(dataset: Path, out: Path, effects: list[str], reuse: bool = False) -> dict:
    if reuse and (out / "summary.json").exists():
        return json.loads((out / "summary.json").read_text())
    argv = ["run", dataset, "--estimator", "filter", "--out", out]
    for e in effects:
        argv += ["--with", e]
    code, err = cli(*argv)
    if code != 0:
        raise RuntimeError(f"rvio2 {' '.join(map(str, argv))} failed: {err}")
    return json.loads((out / "summary.json").read_text())


def diagnosis_table(d: dict, title: str) -> list[str]:
    """A diagnosis.json as Markdown: verdict, the five most evident candidates, the after."""
    lines = [f"{title}: verdict **{d.get('verdict', '?')}**, χ²/dof {d['chi2_per_dof']:.2f}", "",
             "| rank | effect | statistic | dof | log10 p | estimate | ±1σ | refit χ²/dof | recommended |",
             "|---|---|---|---|---|---|---|---|---|"]
    for i, e in enumerate(d["effects"][:5], 1):
        lp = e.get("log10_p")
        est = ", ".join(f"{v:.4g}" for v in e["estimate"])
        sig = ", ".join(f"{v:.2g}" for v in e["sigma"])
        refit = (e.get("refit") or {}).get("chi2_per_dof")
        lines.append(f"| {i} | {e['name']} | {e['statistic']:.3g} | {e['dof']} | "
                     f"{'—' if lp is None else f'{lp:.1f}'} | {est} | {sig} | "
                     f"{'—' if refit is None else f'{refit:.3g}'} | {'yes' if e.get('recommended') else ''} |")
    if d.get("after"):
        a = d["after"]
        lines += ["", f"After adding {a['added']}: χ²/dof {a['chi2_per_dof']:.3g}, ATE "
                  f"{d.get('ate_m') or float('nan'):.3g} → {a.get('ate_m') or float('nan'):.3g} m."]
    return lines + [""]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scale", type=float, default=1.0)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("docs/results/images_loop.md"))
    ap.add_argument("--work", type=Path, default=None, help="keep the data sets here")
    ap.add_argument("--reuse", action="store_true",
                    help="reuse what an earlier run with the same arguments left in --work (images, runs, diagnoses)")
    ap.add_argument("--max-rounds", type=int, default=len(HIDDEN) + 1, help="diagnosis rounds at most")
    ap.add_argument("--diagnosis", type=Path, action="append", default=[], metavar="DIR",
                    help="also tabulate the diagnosis.json of an earlier `rvio2 diagnose` (e.g. on a smaller "
                         "rendering), labelled with its folder")
    ap.add_argument("--diagnosis-note", default="", help="a line saying how those diagnoses were made")
    args = ap.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="images_loop_"))
    work.mkdir(parents=True, exist_ok=True)

    cfg = SimConfig(duration=args.duration, seed=args.seed, effects=HIDDEN, render=RenderParams(),
                    image_scale=args.scale)
    sim = simulate(cfg)
    W, H = sim.dataset.camera_sensor.resolution
    n_img = len(sim.dataset.images)
    images_ds = work / "images"
    stamp = work / "render_seconds.txt"
    if args.reuse and stamp.exists() and (images_ds / "truth.json").exists():
        render_s = float(stamp.read_text())  # rendered by an earlier run of the same arguments
    else:
        if images_ds.exists():
            shutil.rmtree(images_ds)
        t0 = time.perf_counter()
        write_simulation(sim, images_ds)
        render_s = time.perf_counter() - t0
        stamp.write_text(f"{render_s}")
    print(f"rendered {n_img} images {W}×{H} in {render_s:.0f} s", flush=True)

    # front end, timed on decoded images (as frontend_real.py)
    import cv2

    paths = [images_ds / "mav0" / "cam0" / "data" / f for f in sim.dataset.images.filenames]
    frames = [(int(t), cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)) for t, p in zip(sim.dataset.images.t_ns, paths)]
    t0 = time.perf_counter()
    tracks = track_images(frames, sim.dataset.camera_sensor)
    fe_ms = 1e3 * (time.perf_counter() - t0) / n_img
    write_tracks(images_ds / "mav0" / "cam0" / "tracks.csv", tracks)
    print(f"front end: {fe_ms:.1f} ms/frame", flush=True)

    tt = track_truth(sim, tracks)
    q = tt.quality()
    sources = {"images": images_ds}
    for name, px in (("exact", 0.0), ("exact1px", EXACT_NOISE_PX)):
        ds = work / name
        if ds.exists():
            shutil.rmtree(ds)
        shutil.copytree(images_ds, ds, ignore=shutil.ignore_patterns("*.png"))
        write_tracks(ds / "mav0" / "cam0" / "tracks.csv", tt.exact_tracks(px, np.random.default_rng(args.seed)))
        sources[name] = ds

    runs = {}
    for source, ds in sources.items():
        for label, effects in (("nominal", []), ("+ rolling_shutter + time_offset", list(HIDDEN))):
            key = f"{SOURCE_LABEL[source]}, {label}"
            runs[key] = run_filter(ds, work / f"run_{source}_{len(effects)}", effects, args.reuse)
            print(key, runs[key]["ate_m"], flush=True)

    # the loop as a user runs it: diagnose, add the recommended effect, diagnose again, until consistent
    rounds, model = [], []
    for r in range(args.max_rounds):
        out = work / f"diagnose_{r}"
        argv = ["diagnose", images_ds, "--out", out] + [x for e in model for x in ("--with", e)]
        code, err = (0, "") if args.reuse and (out / "diagnosis.json").exists() else cli(*argv)
        if code != 0:
            rounds.append({"model": list(model), "error": err.strip().splitlines()[-1] if err.strip() else code})
            break
        d = json.loads((out / "diagnosis.json").read_text())  # (reused with --reuse when present)
        rounds.append({"model": list(model), "diag": d})
        print(f"diagnose round {r}: {d.get('verdict')}", flush=True)
        first = next((e["name"] for e in d["effects"] if e.get("recommended")), None)
        if first is None:
            break
        model.append(first)

    lines = [
        "# The loop from pixels: rolling shutter and time offset hidden in rendered images",
        "",
        f"`python benchmarks/images_loop.py --scale {args.scale} --duration {args.duration} --seed {args.seed}`"
        f" ({time.strftime('%Y-%m-%d')}; {os.cpu_count()} cores, shared with other jobs).",
        "",
        f"Rendered: handheld motion, {args.duration:.0f} s, {n_img} images {W}×{H} at 20 Hz (textured room, each "
        f"row from its own pose), hidden `rolling_shutter` t_r = 30 ms and `time_offset` t_d = 10 ms; "
        f"render {1e3 * render_s / n_img:.0f} ms/image (thread pool).",
        "",
        "## Front end against truth",
        "",
        "| features/image (median) | tracked observations | inlier error RMS (px) | inlier median (px) | "
        f"outliers (> {q['inlier_px']:.0f} px or point hidden) | track length median / mean (images) | front end ms/frame |",
        "|---|---|---|---|---|---|---|",
        f"| {q['features_per_image_median']:.0f} | {q['tracked_observations']} | {q['inlier_rms_px']:.2f} | "
        f"{q['inlier_median_px']:.2f} | {100 * q['outlier_fraction']:.1f} % | {q['track_length_median']:.0f} / "
        f"{q['track_length_mean']:.1f} | {fe_ms:.1f} |",
        "",
        "Error of an observation = its distance to the true projection of the room point its track started on "
        "(first observations excluded); \"exact tracks\" below are the same tracks at those true pixels, cut at "
        "their first outlier.",
        "",
        "## Estimator (square-root filter) on the front end's tracks and on exact tracks",
        "",
        "| tracks, model | ATE (m) | ATE (deg) | χ²/dof | pixel σ used (px) | t_r (ms) ±1σ | t_d (ms) ±1σ | filter ms/frame |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for key, s in runs.items():
        eff = s.get("effects", {})

        def ms(name):
            if name not in eff:
                return "—"
            return f"{1e3 * eff[name]['value'][0]:.2f} ± {1e3 * eff[name]['sigma'][0]:.2f}"

        px = (s.get("noise") or {}).get("pixel", {}).get("sigma_px")
        px = None if px is None else float(f"{px:.2g}")
        lines.append(f"| {key} | {s['ate_m']:.3f} | {s['ate_deg']:.2f} | {s['chi2_per_dof']:.2f} | "
                     f"{px if px is not None else '—'} | {ms('rolling_shutter')} | {ms('time_offset')} | "
                     f"{s['ms_per_step']:.1f} |")
    full = "+ rolling_shutter + time_offset"
    from_images = runs[f"{SOURCE_LABEL['images']}, {full}"]
    a = from_images["ate_m"]
    b = runs[f"{SOURCE_LABEL['exact1px']}, {full}"]["ate_m"]
    c = runs[f"{SOURCE_LABEL['exact']}, {full}"]["ate_m"]
    lines += ["", f"ATE from the images / ATE from the same tracks at their true pixels + 1 px noise (the "
              f"simulator's track model), full model: **{a / b:.2f}×**; against noise-free true pixels: "
              f"{a / c:.2f}×. Images → trajectory: {fe_ms + from_images['ms_per_step']:.0f} "
              "ms/frame (front end + filter).", ""]
    lines += ["## The diagnosis loop on the images", "",
              "`rvio2 diagnose` (square-root filter, noise measured), then the recommended effect added with "
              "`--with` and diagnosed again, until no effect is recommended.", ""]
    for r, rd in enumerate(rounds):
        model_txt = " + ".join(rd["model"]) or "nominal"
        if "diag" not in rd:
            lines += [f"Round {r} (model: {model_txt}): `rvio2 diagnose` failed: {rd['error']}", ""]
            continue
        lines += diagnosis_table(rd["diag"], f"Round {r} (model: {model_txt})")
    if args.diagnosis_note:
        lines += [args.diagnosis_note, ""]
    for folder in args.diagnosis:
        d = json.loads((folder / "diagnosis.json").read_text())
        src = (d.get("run") or {}).get("command") or f"rvio2 diagnose (folder {folder})"
        lines += diagnosis_table(d, f"Earlier diagnosis `{folder.name}` (model: {' + '.join(d['model']) or 'nominal'}; "
                                    f"{src})")

    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out} (work folder {work})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
