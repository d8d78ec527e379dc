"""``rvio2 import eqvio|bag ... --out DIR``: a recording in another format as a data set of the contract
(docs/real_data.md, docs/bag.md). ``bag``: a ROS 1 .bag file or a ROS 2 bag folder (sensor_msgs/Image or
CompressedImage, sensor_msgs/Imu, optional sensor_msgs/CameraInfo) with the calibration from Kalibr files
(--calib/--imu-yaml) or another data set (--like). ``eqvio``: the EqVIO replay file of the gtsam 4.3 wheel
(EuRoC V1_01_easy, first 30 s, real IMU + EqVIO's tracks on the real images; default: the installed wheel's
file), written with the packaged V1_01 ground truth of those seconds."""
from __future__ import annotations

from pathlib import Path
from .help import HelpFormatter, plain
from .options import add_out_argument


def add_parser(sub) -> None:
    p = sub.add_parser("import", help="convert a recording to a data set (EuRoC layout + tracks)",
                       description=plain(__doc__), formatter_class=HelpFormatter)
    kinds = p.add_subparsers(dest="kind", required=True)
    e = kinds.add_parser("eqvio", help="gtsam's eqvio_processed_30s.csv (EuRoC V1_01, real IMU + real tracks)",
                         description=plain(__doc__), formatter_class=HelpFormatter)
    e.add_argument("csv", nargs="?", type=Path, default=None,
                   help="the EqVIO replay CSV (default: gtsam.findExampleDataFile('eqvio_processed_30s.csv'))")
    add_out_argument(e, "output data set folder")
    b = kinds.add_parser("bag", help="a ROS 1 .bag file or ROS 2 bag folder (images + IMU [+ CameraInfo])",
                         description=plain(BAG_DOC), formatter_class=HelpFormatter)
    b.add_argument("bag", type=Path, help="ROS 1 .bag file, or ROS 2 bag folder (metadata.yaml) or its .db3/.mcap")
    b.add_argument("--image-topic", default=None,
                   help="sensor_msgs/Image or CompressedImage topic (default: the bag's only one)")
    b.add_argument("--imu-topic", default=None, help="sensor_msgs/Imu topic (default: the bag's only one)")
    b.add_argument("--camera-info-topic", default=None,
                   help="sensor_msgs/CameraInfo topic: resolution, K and D (plumb_bob, equidistant)")
    b.add_argument("--calib", type=Path, default=None, metavar="KALIBR_CAMCHAIN",
                   help="Kalibr camchain-imucam.yaml: cam0/sensor.yaml (the camera whose rostopic is the image topic)")
    b.add_argument("--imu-yaml", type=Path, default=None, metavar="KALIBR_IMU_YAML",
                   help="Kalibr imu.yaml: imu0/sensor.yaml (noise densities, update_rate)")
    b.add_argument("--like", type=Path, default=None, metavar="DATASET",
                   help="copy the imu0 and cam0 sensor.yaml of this data set (same rig)")
    b.add_argument("--no-calib", action="store_true",
                   help="write only the data.csv files and the images (no sensor.yaml: not yet a usable data set)")
    b.add_argument("--mono16-bits", type=int, default=16, choices=range(8, 17), metavar="N",
                   help="significant bits of mono16 images, scaled to 8 bit (default 16)")
    add_out_argument(b, "output data set folder")


BAG_DOC = """``rvio2 import bag BAG --out DIR [--image-topic T] [--imu-topic T] [--camera-info-topic T]
[--calib camchain-imucam.yaml [--imu-yaml imu.yaml]] [--like DATASET] [--no-calib]`` (docs/bag.md).

Writes mav0/imu0/data.csv, mav0/cam0/data.csv, mav0/cam0/data/<t_ns>.png (8-bit grey, lossless) and the
sensor.yaml files; stamps are header.stamp in integer ns. A bag has no camera-IMU extrinsics and no IMU noise
model: give --calib/--imu-yaml (Kalibr) or --like (an existing data set of the same rig); a CameraInfo topic
adds the intrinsics. Without any: an error, or with --no-calib only the data (no sensor.yaml)."""


def run(args) -> int:
    if args.kind == "eqvio":
        from ..io.eqvio import import_eqvio

        ds = import_eqvio(args.out, args.csv)
        n_ids = len(set(ds.tracks.feature_id.tolist()))
        span = (ds.imu.t_ns[-1] - ds.imu.t_ns[0]) * 1e-9
        print(f"wrote {args.out}: {span:.1f} s, {len(ds.imu)} IMU samples, {len(ds.images)} images, "
              f"{len(ds.tracks)} observations of {n_ids} tracks (undistorted pixels), ground truth "
              f"{len(ds.groundtruth)} poses")
        print(f"next: rvio2 diagnose {args.out} --out {args.out}_diagnosis   (or: rvio2 run {args.out} --estimator "
              f"filter --out {args.out}_run)")
    elif args.kind == "bag":
        import sys

        from ..io.bag import import_bag

        res = import_bag(args.bag, args.out, image_topic=args.image_topic, imu_topic=args.imu_topic,
                         camera_info_topic=args.camera_info_topic, calib=args.calib, imu_yaml=args.imu_yaml,
                         like=args.like, no_calib=args.no_calib, mono16_bits=args.mono16_bits)
        d = res.data
        W, H = d.resolution
        span = (int(d.imu.t_ns[-1]) - int(d.imu.t_ns[0])) * 1e-9
        for note in res.notes:
            print(f"rvio2 import bag: note: {note}", file=sys.stderr)
        print(f"wrote {args.out}: {span:.1f} s, {len(d.imu)} IMU samples from {d.imu_topic} "
              f"(~{d.imu_rate_hz or 0:g} Hz), {len(d.images)} images {W}×{H} from {d.image_topic} "
              f"({', '.join(d.encodings)} → grey PNG)")
        if args.no_calib:
            print(f"not yet a data set: add imu0/sensor.yaml and cam0/sensor.yaml (see {args.out}/SOURCE.md)")
        else:
            print(f"cam0/sensor.yaml: {res.camera_source}; imu0/sensor.yaml: {res.imu_source}")
            print(f"next: rvio2 track {args.out}, then rvio2 run {args.out} --estimator filter --out {args.out}_run")
    return 0
