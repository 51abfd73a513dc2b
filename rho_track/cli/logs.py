"""``log-info`` and ``import-mapillary``: what a sequence log holds, and logs from
Mapillary downloads."""

from __future__ import annotations

import argparse
import json

from rho_track.cli._args import default, parse_topic


def _log_info(args: argparse.Namespace) -> int:
    from sequences.log.info import format_log_info, log_info

    info = log_info(args.log, topics=dict(args.topic) or None)
    print(json.dumps(info.to_json(), indent=2) if args.json else format_log_info(info))
    return 0


def _import_mapillary(args: argparse.Namespace) -> int:
    from sequences.importers.mapillary import import_mapillary
    from sequences.noise import ODOM_PRESETS

    report = import_mapillary(
        args.dir,
        args.out,
        odom_noise=ODOM_PRESETS[args.odom_noise],
        odom_seed=args.seed,
        gps_sigma_m=args.gps_sigma,
        camera_height_m=args.camera_height,
    )
    for line in report.lines():
        print(line)
    return 0


def register(name: str, sp: argparse.ArgumentParser) -> None:
    if name == "log-info":
        sp.set_defaults(handler=_log_info)
        sp.add_argument("log", help="MCAP sequence log (Foxglove protobuf or ROS 2)")
        sp.add_argument("--json", action="store_true", help="print JSON")
        sp.add_argument(
            "--topic",
            type=parse_topic,
            action="append",
            default=[],
            metavar="ROLE=TOPIC",
            help="topic of a role (image, calibration, gps, odom, ground_truth); repeatable",
        )
    elif name == "import-mapillary":
        from sequences.importers.mapillary import import_mapillary
        from sequences.noise import ODOM_PRESETS

        gps_sigma = default(import_mapillary, "gps_sigma_m")
        height = default(import_mapillary, "camera_height_m")
        sp.set_defaults(handler=_import_mapillary)
        sp.add_argument("dir", help="folder of images and their Mapillary API v4 metadata (JSON)")
        sp.add_argument("--out", required=True, help="output .mcap (one sequence) or name stem")
        sp.add_argument(
            "--odom-noise",
            default="none",
            choices=list(ODOM_PRESETS),
            help="noise on the odometry simulated from computed poses (default: none)",
        )
        sp.add_argument("--seed", type=int, default=0, help="seed of the odometry noise (0)")
        sp.add_argument(
            "--gps-sigma", type=float, default=gps_sigma, help=f"assumed GPS sigma, m ({gps_sigma})"
        )
        sp.add_argument(
            "--camera-height", type=float, default=height, help=f"camera height, m ({height})"
        )
