"""The OpenCV front end (rvio2_gtsam.frontend, R-VIO2-style KLT) on the 95 real images of EuRoC V1_01_easy
in ../shared/data/euroc_v101_start (the MAV at rest, rotors on), next to EqVIO's tracks of the same frames
(the first 95 frames of gtsam's eqvio_processed_30s.csv, normalized undistorted, distorted here into raw
pixels with cam0/sensor.yaml by cv2.projectPoints).

    python benchmarks/frontend_real.py [--out docs/results/frontend_real.md]

Jitter at rest: per track with >= 5 observations, the RMS distance of its points to the track's mean
(the 2-D standard deviation, px); the scene and the camera do not move in these 4.75 s (ground truth
~2 mm), so this is tracker noise + drift. ms/frame: the tracker alone (images already decoded), OpenCV on
one thread, median of 3 runs, while other jobs share the machine.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rvio2_gtsam.frontend import TrackerParams, load_image, track_images  # noqa: E402
from rvio2_gtsam.io import read_dataset  # noqa: E402
from rvio2_gtsam.io.eqvio import read_eqvio_csv  # noqa: E402

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "euroc_v101_start"


def track_stats(t_ns, fid, uv, stamps):
    per_image = np.array([np.count_nonzero(t_ns == t) for t in stamps])
    ids, lengths = np.unique(fid, return_counts=True)
    jitter, dstd = [], []
    for i, n in zip(ids, lengths):
        if n >= 5:
            p = uv[fid == i]
            d = np.linalg.norm(p - p.mean(axis=0), axis=1)
            jitter.append(np.sqrt(np.mean(d ** 2)))
            dstd.append(np.std(d))
    jitter = np.array(jitter)
    return dict(per_mean=per_image.mean(), per_min=int(per_image.min()), tracks=len(ids),
                life_median=float(np.median(lengths)), lengths=lengths,
                jit_med=float(np.median(jitter)), jit_p90=float(np.percentile(jitter, 90)), n_jit=len(jitter),
                dstd_med=float(np.median(dstd)))


def timed(images, camera, gyro, params, repeats=3):
    track_images(images[:10], camera, gyro=gyro, params=params)  # warm-up
    ms, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = track_images(images, camera, gyro=gyro, params=params)
        ms.append((time.perf_counter() - t0) / len(images) * 1e3)
    return out, float(np.median(ms))


def lifetime_histogram(lengths, edges=(2, 3, 5, 10, 15, 16, 96)):
    parts = []
    for a, b in zip(edges[:-1], edges[1:]):
        n = int(np.count_nonzero((lengths >= a) & (lengths < b)))
        parts.append(f"{a}" + (f"–{b - 1}" if b - 1 > a else "") + f": {n}")
    return ", ".join(parts)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("docs/results/frontend_real.md"))
    ap.add_argument("--data", type=Path, default=DATA)
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    ds = read_dataset(args.data)
    cam = ds.camera_sensor
    folder = args.data / "mav0" / "cam0" / "data"
    stamps = ds.images.t_ns
    images = [(int(t), load_image(folder / f)) for t, f in zip(stamps, ds.images.filenames)]
    W, H = cam.resolution

    rows = []
    variants = [("this tracker (R-VIO2 style: CLAHE, grid, KLT 21×21 + back-check, F-RANSAC, cap 15)",
                 None, TrackerParams()),
                ("same, no length cap", None, TrackerParams(max_track_length=10 ** 6)),
                ("same + gyro-predicted KLT guess", ds.imu, TrackerParams()),
                ("same, equalizeHist instead of CLAHE", None, TrackerParams(equalize="hist"))]
    ours = None
    for name, gyro, params in variants:
        tr, ms = timed(images, cam, gyro, params)
        st = track_stats(tr.t_ns, tr.feature_id, tr.uv, stamps)
        rows.append((name, st, f"{ms:.1f}"))
        if ours is None:
            ours = tr
        print(name, {k: v for k, v in st.items() if k != "lengths"}, f"{ms:.1f} ms/frame", flush=True)

    # EqVIO's tracks of the same frames, in raw pixels
    rec = read_eqvio_csv()
    n = len(stamps)
    dt_max = float(np.max(np.abs(rec.frames_t[:n] - stamps * 1e-9)))
    sel = rec.obs_frame < n
    xy = rec.obs_xy[sel]
    fu, fv, cu, cv = cam.intrinsics
    K = np.array([[fu, 0, cu], [0, fv, cv], [0, 0, 1.0]])
    uv_eq, _ = cv2.projectPoints(np.column_stack([xy, np.ones(len(xy))]).reshape(-1, 1, 3), np.zeros(3),
                                 np.zeros(3), K, np.asarray(cam.distortion_coefficients, float))
    uv_eq = uv_eq.reshape(-1, 2)
    t_eq = stamps[rec.obs_frame[sel]]
    st = track_stats(t_eq, rec.obs_id[sel], uv_eq, stamps)
    rows.append(("EqVIO (gtsam's eqvio_processed_30s.csv, first 95 frames)", st, "–"))
    print("eqvio", {k: v for k, v in st.items() if k != "lengths"}, flush=True)
    inside = np.mean((uv_eq[:, 0] >= 0) & (uv_eq[:, 0] <= W - 1) & (uv_eq[:, 1] >= 0) & (uv_eq[:, 1] <= H - 1))

    # matching, per image, EqVIO feature -> nearest of ours within 2 px
    offsets, matched_ids = [], set()
    for t in stamps:
        a = uv_eq[t_eq == t]
        b = ours.uv[ours.t_ns == t]
        if len(a) == 0 or len(b) == 0:
            continue
        d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
        j = np.argmin(d, axis=1)
        ok = d[np.arange(len(a)), j] <= 2.0
        offsets.append(b[j[ok]] - a[ok])
        matched_ids.update(rec.obs_id[sel][t_eq == t][ok].tolist())
    off = np.vstack(offsets) if offsets else np.zeros((0, 2))
    frac = len(off) / len(uv_eq)
    # nearest of ours at any distance, and: are EqVIO's points at Shi-Tomasi corners of the raw image?
    near = []
    for t in stamps:
        a, b = uv_eq[t_eq == t], ours.uv[ours.t_ns == t]
        if len(a) and len(b):
            near.append(np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2).min(axis=1))
    near = np.concatenate(near)
    # every Shi-Tomasi corner of each image (same detector, 2000 corners, min distance 3 px, no tracking)
    dense = track_images(images, cam, params=TrackerParams(max_features=2000, min_distance=3.0, quality_level=0.001,
                                                           max_track_length=1, min_track_length=1))
    doff = []
    for t in stamps:
        a, b = uv_eq[t_eq == t], dense.uv[dense.t_ns == t]
        if len(a) and len(b):
            d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
            j = np.argmin(d, axis=1)
            ok = d[np.arange(len(a)), j] <= 2.0
            doff.append(b[j[ok]] - a[ok])
    doff = np.vstack(doff)

    lines = ["# Visual front end on real images: EuRoC V1_01_easy, first 95 frames (at rest)", "",
             f"Command: `python benchmarks/frontend_real.py` (one run, 2-core machine shared with other jobs). "
             f"Data: `../shared/data/euroc_v101_start` ({n} images, {W}×{H}, 20 Hz; the MAV stands with its "
             f"rotors on). Tracker: `rvio2_gtsam/frontend/tracker.py` (`rvio2 track`), defaults = R-VIO2's "
             f"EuRoC configuration (200 features, quality 0.01, min distance 15 px, 150×120 px blocks, "
             f"max track length 15), KLT 21×21 maxLevel 3, forward–backward ≤ 1 px, RANSAC F on "
             f"undistorted points with 1 px.", "",
             "Jitter at rest: per track with ≥ 5 observations, the RMS distance of its points to the track's mean "
             "(px; noise + drift, nothing moves); 'std of the distance' is np.std of those distances (their "
             "spread around their own mean: smaller; ../shared/NOTES.md's 0.30 px for plain KLT over 95 frames "
             "reads like this one). Lifetime: observations per track (capped at 15; the last "
             "5 images end every window early). ms/frame: tracker only, decoded images, OpenCV on 1 thread, "
             "median of 3 runs.", "",
             "| front end | features/image mean | min | tracks | lifetime median | jitter median [px] | "
             "jitter p90 [px] | median std of the distance [px] | ms/frame |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, s, ms in rows:
        lines.append(f"| {name} | {s['per_mean']:.1f} | {s['per_min']} | {s['tracks']} | {s['life_median']:.0f} | "
                     f"{s['jit_med']:.3f} | {s['jit_p90']:.3f} | {s['dstd_med']:.3f} | {ms} |")
    lines += ["", "Lifetime distribution (observations: tracks):", ""]
    for name, s, _ in rows:
        lines.append(f"- {name.split(' (')[0]}: {lifetime_histogram(s['lengths'])}")
    lines += ["", f"EqVIO vs this tracker (default row), same frames (EqVIO's frame times match the image stamps "
              f"within {dt_max * 1e6:.1f} µs; {inside * 100:.1f} % of EqVIO's points fall inside the image "
              f"once distorted): {frac * 100:.1f} % of EqVIO's {len(uv_eq)} observations "
              f"({len(matched_ids)} of its {st['tracks']} tracks) have one of ours within 2 px; over those, "
              f"mean offset (ours − EqVIO) = [{off[:, 0].mean():+.3f}, {off[:, 1].mean():+.3f}] px, "
              f"mean |offset| {np.linalg.norm(off, axis=1).mean():.3f} px, median "
              f"{np.median(np.linalg.norm(off, axis=1)):.3f} px." if len(off) else
              "EqVIO vs this tracker: no EqVIO feature has one of ours within 2 px.",
              "", f"Distance from each EqVIO observation to the nearest of ours: median {np.median(near):.2f} px, "
              f"{np.mean(near <= 5) * 100:.1f} % within 5 px: EqVIO keeps other corners than the 200 this tracker "
              f"selects. Against every Shi–Tomasi corner of the same images (same detector: 2000 corners, quality "
              f"0.001, min distance 3 px, cornerSubPix, no tracking): {len(doff) / len(uv_eq) * 100:.1f} % of "
              f"EqVIO's observations have one within 2 px, mean offset (corner − EqVIO) = "
              f"[{doff[:, 0].mean():+.3f}, {doff[:, 1].mean():+.3f}] px, median |offset| "
              f"{np.median(np.linalg.norm(doff, axis=1)):.3f} px."]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
