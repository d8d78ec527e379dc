"""``rvio2 track DATASET [--out DIR] [--gyro]``: the visual front end (an OpenCV KLT
tracker in the style of R-VIO2's) on the images of cam0/data.csv (files under mav0/cam0/data/); writes
cam0/tracks.csv (CONVENTIONS §4: raw distorted pixels, ids never reused). Without ``--out`` into the data
set itself; with ``--out DIR`` a new data set: the mav0 text files (imu0, cam0/data.csv, sensor.yaml files,
ground truth, ...) copied, the tracks added, the images not copied; written whole or not at all."""
from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np

from ..errors import DataError
from .help import HelpFormatter, plain
from .options import add_config_argument, add_out_argument


def add_parser(sub) -> None:
    p = sub.add_parser("track", help="track features on a data set's images (writes cam0/tracks.csv)",
                       description=plain(__doc__), formatter_class=HelpFormatter)
    p.add_argument("dataset", type=Path, help="data set folder with images (cam0/data.csv and mav0/cam0/data/)")
    add_out_argument(p, "write a copy of the data set (text files + tracks, no images) here instead of "
                        "cam0/tracks.csv in the data set itself", required=False)
    p.add_argument("--gyro", action="store_true", help="predict the flow from the gyro (KLT initial guess)")
    add_config_argument(p)


def _copy_text_files(mav0: Path, dest_mav0: Path) -> None:
    """Every file under mav0 except the image folders (cam*/data/) and an old cam0/tracks.csv."""
    for src in sorted(mav0.rglob("*")):
        if not src.is_file():
            continue
        rel = src.relative_to(mav0)
        parts = rel.parts
        if len(parts) >= 3 and parts[0].startswith("cam") and parts[1] == "data":
            continue
        if rel.as_posix() == "cam0/tracks.csv":
            continue
        target = dest_mav0 / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, target)


def run(args) -> int:
    from ..frontend import image_paths, track_images
    from ..io import read_dataset, write_tracks
    from ..io.euroc import mav0_folder
    from ..outputs import atomic_output_dir

    ds = read_dataset(args.dataset)
    mav0 = mav0_folder(args.dataset)
    if ds.images is None or ds.camera_sensor is None:
        raise DataError(mav0 / "cam0" / "data.csv", "file not found (no camera in this data set)")
    own = mav0 / "cam0" / "tracks.csv"
    if args.out is None and own.exists() and not args.force:  # before the tracking
        raise DataError(own, "exists: not replaced (add --force to replace it, or --out DIR to write a copy "
                             "of the data set with the new tracks)")
    paths = image_paths(ds, mav0)
    t0 = time.perf_counter()
    tracks = track_images(list(zip(ds.images.t_ns.tolist(), paths)), ds.camera_sensor,
                          gyro=ds.imu if args.gyro else None)
    dt = time.perf_counter() - t0
    per_image = np.array([np.count_nonzero(tracks.t_ns == t) for t in ds.images.t_ns])
    ids, lengths = np.unique(tracks.feature_id, return_counts=True)
    if args.out is None:
        out = write_tracks(mav0 / "cam0" / "tracks.csv", tracks)
    else:
        with atomic_output_dir(args.out) as tmp:
            _copy_text_files(mav0, tmp / "mav0")
            write_tracks(tmp / "mav0" / "cam0" / "tracks.csv", tracks)
        out = args.out / "mav0" / "cam0" / "tracks.csv"
    n = len(per_image)
    print(f"{n} images, {dt / max(n, 1) * 1e3:.1f} ms/image")
    if n:
        print(f"features per image: mean {per_image.mean():.1f}, min {per_image.min()} "
              f"(image {int(np.argmin(per_image))}), max {per_image.max()}")
        print("  " + " ".join(str(int(c)) for c in per_image))
    if len(ids):
        print(f"{len(ids)} tracks, {len(tracks)} observations, track length median {np.median(lengths):.0f} "
              f"(min {lengths.min()}, max {lengths.max()})")
    else:
        print("0 tracks")
    print(f"wrote {out}")
    return 0
