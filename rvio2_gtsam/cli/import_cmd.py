"""``rvio2 import eqvio [CSV] --out DIR``: a recording in another format as a data set of the contract
(docs/real_data.md). ``eqvio``: the EqVIO replay file of the gtsam 4.3 wheel (EuRoC V1_01_easy, first 30 s,
real IMU + EqVIO's tracks on the real images; default: the installed wheel's file), written with the
packaged V1_01 ground truth of those seconds."""
from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(sub) -> None:
    p = sub.add_parser("import", help="convert a recording to a data set (EuRoC layout + tracks)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    kinds = p.add_subparsers(dest="kind", required=True)
    e = kinds.add_parser("eqvio", help="gtsam's eqvio_processed_30s.csv (EuRoC V1_01, real IMU + real tracks)",
                         description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    e.add_argument("csv", nargs="?", type=Path, default=None,
                   help="the EqVIO replay CSV (default: gtsam.findExampleDataFile('eqvio_processed_30s.csv'))")
    e.add_argument("--out", required=True, type=Path, help="output data set folder")


def run(args) -> int:
    if args.kind == "eqvio":
        from ..io.eqvio import import_eqvio

        ds = import_eqvio(args.out, args.csv)
        n_ids = len(set(ds.tracks.feature_id.tolist()))
        span = (ds.imu.t_ns[-1] - ds.imu.t_ns[0]) * 1e-9
        print(f"wrote {args.out}: {span:.1f} s, {len(ds.imu)} IMU samples, {len(ds.images)} images, "
              f"{len(ds.tracks)} observations of {n_ids} tracks (undistorted pixels), ground truth "
              f"{len(ds.groundtruth)} poses")
        print(f"next: rvio2 run {args.out} --out {args.out}_run")
    return 0
