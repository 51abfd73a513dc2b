"""``log-info`` and ``import-mapillary``: what a sequence log holds, and logs from
Mapillary downloads."""

from __future__ import annotations

import argparse
import json

from rho_track.cli._args import COUNT, SEED, add_log_input_args, default


def _log_info(args: argparse.Namespace) -> int:
    from sequences.log.info import format_log_info, log_info

    info = log_info(args.log, topics=dict(args.topic) or None, origin=args.origin)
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
        simulate_odometry=args.simulate_odometry,
        gps_sigma_m=args.gps_sigma,
        camera_height_m=args.camera_height,
    )
    for line in report.lines():
        print(line)
    return 0


def _dataset(args: argparse.Namespace) -> int:
    from sequences.log_dataset import LogDatasetConfig, build_log_dataset

    cfg = LogDatasetConfig(
        stride=args.stride, val_fraction=args.val_fraction, width=args.width,
        height=args.height, seed=args.seed,
    )  # fmt: skip
    out = build_log_dataset(
        args.logs, args.osm, args.out, cfg, progress=True,
        topics=dict(args.topic) or None, origin=args.origin,
    )  # fmt: skip
    info = json.loads((out / "dataset.json").read_text())
    n = {s: v["frames"] for s, v in info["splits"].items()}
    print(f"wrote {out} (train {n['train']} frames, val {n['val']} frames, "
          f"{len(info['sequences'])} logs)")  # fmt: skip
    return 0


def _odometry(args: argparse.Namespace) -> int:
    from rho_track._progress import progress_bar
    from rho_track.config import override
    from sequences import open_log
    from sequences.visual_odometry import VoConfig, write_vo_log

    cfg = override(VoConfig(), args.set or ())
    n = len(open_log(args.log, decode_images=False, topics=dict(args.topic) or None,
                     origin=args.origin))  # fmt: skip
    with progress_bar(n, "odometry") as bar:
        out, stats = write_vo_log(args.log, args.out, cfg, bar.update,
                                  dict(args.topic) or None, args.origin)  # fmt: skip
    kept = stats.get("increments", 0)
    dropped = {k: v for k, v in sorted(stats.items()) if k not in ("increments", "first frame")}
    print(f"wrote {out} ({n} frames, {kept} visual-odometry increments"
          + (f"; no increment: {dropped}" if dropped else "") + ")")  # fmt: skip
    return 0


def register(name: str, sp: argparse.ArgumentParser) -> None:
    if name == "log-info":
        sp.set_defaults(handler=_log_info)
        sp.add_argument(
            "log", help="sequence log: MCAP file (Foxglove protobuf or ROS 2) or rosbag2 folder"
        )
        sp.add_argument("--json", action="store_true", help="print JSON")
        add_log_input_args(sp)
    elif name == "dataset":
        from sequences.log_dataset import LogDatasetConfig

        c = LogDatasetConfig()
        sp.set_defaults(handler=_dataset)
        sp.add_argument("--logs", nargs="+", required=True, metavar="LOG",
                        help="logs with ground truth (MCAP files or rosbag2 folders)")  # fmt: skip
        sp.add_argument("--osm", required=True, help="OSM file or a bundled map name")
        sp.add_argument("--out", required=True, help="dataset folder (must not exist)")
        sp.add_argument("--stride", type=COUNT, default=c.stride,
                        help=f"every N-th frame with ground truth ({c.stride})")  # fmt: skip
        sp.add_argument("--val-fraction", type=float, default=c.val_fraction,
                        help=f"share of the logs for validation ({c.val_fraction})")  # fmt: skip
        sp.add_argument("--width", type=int, default=c.width,
                        help=f"panorama width in the dataset ({c.width})")  # fmt: skip
        sp.add_argument("--height", type=int, default=c.height,
                        help=f"panorama height ({c.height})")  # fmt: skip
        sp.add_argument("--seed", type=SEED, default=c.seed, help=f"train/val draw ({c.seed})")
        add_log_input_args(sp)
    elif name == "odometry":
        sp.set_defaults(handler=_odometry)
        sp.add_argument("log", help="sequence log with images (MCAP file or rosbag2 folder)")
        sp.add_argument("--out", required=True, help="output .mcap")
        sp.add_argument("--set", action="append", metavar="KEY=VALUE",
                        help="a VoConfig field (sequences/visual_odometry.py), e.g. "
                        "hfov_deg=90; repeatable")  # fmt: skip
        add_log_input_args(sp)
    elif name == "import-mapillary":
        from sequences.importers.mapillary import import_mapillary
        from sequences.noise import ODOM_PRESETS

        gps_sigma = default(import_mapillary, "gps_sigma_m")
        height = default(import_mapillary, "camera_height_m")
        sp.set_defaults(handler=_import_mapillary)
        sp.add_argument("dir", help="folder of images and their Mapillary API v4 metadata (JSON)")
        sp.add_argument("--out", required=True, help="output .mcap (one sequence) or name stem")
        sp.add_argument(
            "--simulate-odometry",
            action="store_true",
            help="write an /odom simulated from the computed (SfM) poses, the ground truth's "
            "source; the log is marked so (default: no /odom, as Mapillary gives none)",
        )
        sp.add_argument(
            "--odom-noise",
            default="none",
            choices=list(ODOM_PRESETS),
            help="noise on the simulated odometry (default: none; needs --simulate-odometry)",
        )
        sp.add_argument("--seed", type=SEED, default=0, help="seed of the odometry noise (0)")
        sp.add_argument(
            "--gps-sigma", type=float, default=gps_sigma, help=f"assumed GPS sigma, m ({gps_sigma})"
        )
        sp.add_argument(
            "--camera-height", type=float, default=height, help=f"camera height, m ({height})"
        )
