"""``rvio2 export bag DATASET --out FILE.bag|DIR``: a data set (CONVENTIONS §4: imu0/data.csv, cam0/data.csv and
the images under cam0/data/) as a ROS bag (docs/bag.md): a ROS 1 .bag file when --out ends in .bag, else a ROS 2
bag folder; sensor_msgs/Imu and sensor_msgs/Image (PNG as stored: 8-bit grey → mono8), optionally one
sensor_msgs/CameraInfo per image from cam0/sensor.yaml. Stamps: the data set's ns, in the header and as bag
time. The inverse of ``rvio2 import bag``; written whole or not at all, never over an existing path."""
from __future__ import annotations

from pathlib import Path
from .help import HelpFormatter, plain


def add_parser(sub) -> None:
    p = sub.add_parser("export", help="write a data set in another format (a ROS bag)",
                       description=plain(__doc__), formatter_class=HelpFormatter)
    kinds = p.add_subparsers(dest="kind", required=True)
    b = kinds.add_parser("bag", help="a ROS 1 .bag file or a ROS 2 bag folder",
                         description=plain(__doc__), formatter_class=HelpFormatter)
    b.add_argument("dataset", type=Path, help="data set folder (EuRoC ASL layout + cam0/tracks.csv; docs/data_format.md)")
    b.add_argument("--out", required=True, type=Path, help="FILE.bag (ROS 1) or a new folder (ROS 2)")
    b.add_argument("--ros", type=int, choices=(1, 2), default=None,
                   help="ROS version (default: 1 when --out ends in .bag, else 2)")
    b.add_argument("--storage", choices=("sqlite3", "mcap"), default="sqlite3", help="ROS 2 storage (default sqlite3)")
    b.add_argument("--image-topic", default="/cam0/image_raw", help="topic of the sensor_msgs/Image messages")
    b.add_argument("--imu-topic", default="/imu0", help="topic of the sensor_msgs/Imu messages")
    b.add_argument("--camera-info-topic", default=None,
                   help="also write a sensor_msgs/CameraInfo per image from cam0/sensor.yaml")
    b.add_argument("--encoding", default=None, help="send 8-bit grey images as this encoding (mono16, bgr8, ...)")


def run(args) -> int:
    from ..io.bag import write_bag

    ros = args.ros or (1 if args.out.suffix == ".bag" else 2)
    out = write_bag(args.dataset, args.out, args.image_topic, args.imu_topic, ros,
                    camera_info_topic=args.camera_info_topic, encoding=args.encoding, storage=args.storage)
    print(f"wrote {out} (ROS {ros}{'' if ros == 1 else ', ' + args.storage}): {args.imu_topic}, {args.image_topic}"
          + (f", {args.camera_info_topic}" if args.camera_info_topic else ""))
    return 0
