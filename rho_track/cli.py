"""``rho-track`` command line (DESIGN.md section 6). Subcommands are thin: parse the
arguments, call one typed function, print where the result went.

Exit codes: 0 success, 2 bad input (a RhoTrackError: one line on stderr, no traceback),
1 internal failure.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from rho_track import __version__
from rho_track.errors import RhoTrackError

Handler = Callable[[argparse.Namespace], int]


def _parse_xy(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 'x,y' in metres, got {text!r}") from None
    return x, y


# ---------------------------------------------------------------- commands


def _cmd_demo(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from rho_track.metrics import markdown_table
    from rho_track.pipeline.demo import DemoConfig, fresh_dir, run_demo

    out = Path(args.out) if args.out else fresh_dir("rho-demo")
    bars: dict[str, tqdm] = {}

    def progress(stage: str, done: int, total: int) -> None:
        if stage not in bars:
            for b in bars.values():
                b.close()
            bars[stage] = tqdm(total=total, unit="frame", desc=stage)
        bars[stage].update(done - bars[stage].n)

    cfg = DemoConfig(frames=args.frames)
    try:
        s = run_demo(out, cfg, args.checkpoint, progress)
    finally:
        for b in bars.values():
            b.close()
    seq, t, o, rep = s["sequence"], s["timings_s"], s["outputs"], s["report"]
    print(f"sequence: {seq['name']} ({rep['frames']} frames, {seq['mode']}, "
          f"{seq['length_m']} m, held-out region x >= {seq['heldout_x_min_m']} m)")  # fmt: skip
    rows = {k: rep[k] for k in ("per_frame", "filtered", "smoothed") if k in rep}
    keys = ["PR@1m", "PR@3m", "PR@5m", "OR@1deg", "OR@3deg", "OR@5deg", "ate_m"]
    print(markdown_table(rows, keys), end="")
    print(f"time to localize (frames): {rep['time_to_localize_frames']}")
    print(f"time: render {t['render']:.1f} s, localize {t['localize']:.1f} s "
          f"({t['localize_frames_per_s']:.2f} frames/s), report {t['report']:.1f} s, "
          f"total {t['total']:.1f} s")  # fmt: skip
    print(f"wrote {o['folder']}/: report.md, report.json, {', '.join(o['plots'])}, "
          f"sequence.mcap (input), result.mcap (localized), demo.json")  # fmt: skip
    return 0


def _cmd_map_info(args: argparse.Namespace) -> int:
    from rho_track.osm import load_map
    from rho_track.osm.summary import format_summary, map_summary

    s = map_summary(load_map(args.map))
    print(json.dumps(s, indent=2) if args.json else format_summary(s))
    return 0


def _cmd_rasterize(args: argparse.Namespace) -> int:
    from rho_track.osm import load_map
    from rho_track.osm.render import colourize, with_legend, write_png

    m = load_map(args.map)
    if args.center is None:
        raster = m.canvas
        what = f"whole map, {m.grid.width} x {m.grid.height} px"
    else:
        t = m.tile(args.center[0], args.center[1], args.half_size)
        raster = t.raster
        what = f"tile at ({args.center[0]:.1f}, {args.center[1]:.1f}) m, {t.size} x {t.size} px"
    rgb = colourize(raster, node_radius=args.node_radius)
    out = write_png(args.out, rgb if args.no_legend else with_legend(rgb, raster))
    print(f"wrote {out} ({what}, {m.grid.resolution} m/px)")
    return 0


# ---- handlers: sequence logs (issue 3) ----


def _parse_topic(text: str) -> tuple[str, str]:
    role, sep, topic = text.partition("=")
    if not sep or not role or not topic:
        raise argparse.ArgumentTypeError(f"expected ROLE=TOPIC, got {text!r}")
    return role, topic


def _cmd_log_info(args: argparse.Namespace) -> int:
    from sequences.log.info import format_log_info, log_info

    info = log_info(args.log, topics=dict(args.topic) or None)
    print(json.dumps(info.to_json(), indent=2) if args.json else format_log_info(info))
    return 0


def _cmd_import_mapillary(args: argparse.Namespace) -> int:
    from sequences.importers.mapillary import OdomNoise, import_mapillary

    report = import_mapillary(
        args.dir,
        args.out,
        odom_noise=OdomNoise.preset(args.odom_noise, seed=args.seed),
        gps_sigma_m=args.gps_sigma,
        camera_height_m=args.camera_height,
    )
    for line in report.lines():
        print(line)
    return 0


# ---- handlers: synthetic sequences (issue 4) ----


def _cmd_synth(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from rho_track.errors import ConfigError
    from sequences.synth import SynthConfig, write_synth_log

    if args.frames < 1:
        raise ConfigError(f"--frames must be at least 1, got {args.frames}")
    if args.width < 16 or args.height < 8:
        raise ConfigError(f"panorama size {args.width} x {args.height} is too small")
    cfg = SynthConfig(width=args.width, height=args.height)
    with tqdm(total=args.frames, unit="frame", desc="synth", delay=1.0) as bar:
        out = write_synth_log(
            args.osm, args.out, args.frames, args.seed, args.variation, cfg, bar.update
        )
    print(f"wrote {out} ({args.frames} frames, {args.variation}, seed {args.seed})")
    return 0


def _cmd_synth_dataset(args: argparse.Namespace) -> int:
    from rho_track.errors import ConfigError
    from sequences.synth import DatasetConfig, build_dataset

    names = tuple(v for v in args.variations.split(",") if v)
    if args.frames < 1 or args.sequences < 2 or args.heldout < 0:
        raise ConfigError("need --frames >= 1, --sequences >= 2 and --heldout >= 0")
    cfg = DatasetConfig(
        sequences=args.sequences,
        heldout_sequences=args.heldout,
        frames_per_sequence=args.frames,
        width=args.width,
        height=args.height,
        variations=names,
        store_depth=args.depth,
    )
    out = build_dataset(args.osm, args.out, args.seed, cfg, progress=True)
    print(f"wrote {out} (load it with sequences.synth.SynthDataset)")
    return 0


# ---- handlers: model, training, evaluation (issues 5, 6) ----


def _cmd_train(args: argparse.Namespace) -> int:
    from rho_track.learn.train import TrainConfig, export_run, train

    if args.export_only:
        print(f"wrote {export_run(args.out)}")
        return 0
    cfg = TrainConfig(
        dataset=args.dataset,
        out=args.out,
        preset=args.preset,
        overrides=tuple(args.set or ()),
        variations=args.variations,
        batch_size=args.batch_size,
        lr=args.lr,
        max_epochs=args.max_epochs,
        max_time_min=args.max_time_min,
        max_steps=args.max_steps,
        patience=args.patience,
        val_frames=args.val_frames,
        seed=args.seed,
        num_workers=args.workers,
        accelerator=args.accelerator,
        devices=args.devices,
        strategy=args.strategy,
        resume=args.resume,
        init_from=args.init_from,
        val_seed=args.val_seed,
        threads=args.threads,
        limit_train_batches=args.limit_train_batches,
    )
    path = train(cfg)
    print(f"wrote {path}")
    return 0


def _split_list(text: str) -> tuple[str, ...]:
    from rho_track.learn.train import variation_list

    return variation_list(text)


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from rho_track.learn.evaluate import evaluate, write_report
    from rho_track.metrics import markdown_table

    res = evaluate(
        args.checkpoint,
        args.dataset,
        tuple(s for s in args.splits.split(",") if s),
        _split_list(args.variations),
        args.max_frames,
        args.num_rotations,
    )
    j, m = write_report(res, Path(args.out))
    for split, rows in res["results"].items():
        print(f"{split}:\n{markdown_table(rows)}")
    print(f"wrote {j} and {m}")
    return 0


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from rho_track.learn.calibrate import calibrate

    rep = calibrate(
        args.checkpoint, args.dataset, args.out, _split_list(args.variations), args.max_frames
    )
    b, a = rep["before"], rep["after"]
    print(f"frames: {rep['frames']} ({', '.join(rep['variations'])})")
    print("| | temperature | NLL | HDR50 coverage % | HDR90 coverage % |\n|---|---|---|---|---|")
    for name, r in (("before", b), ("after", a)):
        print(
            f"| {name} | {r['temperature']:.3f} | {r['nll']:.3f} | "
            f"{r['HDR50']:.1f} | {r['HDR90']:.1f} |"
        )
    print(f"wrote {rep['checkpoint']}")
    return 0


# ---- handlers: localize, report (issue 7) ----


def _cmd_localize(args: argparse.Namespace) -> int:
    from rho_track.pipeline.localize import LocalizeConfig, localize_logs
    from rho_track.pipeline.sequence_tracker import TrackingConfig

    cfg = LocalizeConfig(
        filter=args.filter,
        smooth=args.smooth,
        num_rotations=args.rotations,
        num_particles=args.particles,
        particles_topic=args.particles_topic,
        likelihood_topic=args.likelihood_topic,
        seed=args.seed,
        threads=args.threads,
        tracking=TrackingConfig(adaptive_tile=not args.fixed_tile, initial_xy=args.initial_xy),
    )
    results = localize_logs(
        args.logs, args.osm, args.out, cfg, args.checkpoint, args.workers, progress=True
    )
    for r in results:
        for line in r.lines():
            print(line)
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from rho_track.pipeline.report import recall_table, report

    rep = report(args.results, args.out, osm=args.osm)
    print(recall_table(rep), end="")
    print(f"time to localize (frames): {rep['time_to_localize_frames']}")
    print(f"wrote {Path(args.out) / 'report.json'}, report.md and the PNG plots")
    return 0


# ---------------------------------------------------------------- parser


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="rho-track",
        description="Localize cameras on OpenStreetMap over image sequences (RHO model, "
        "particle filter, GTSAM smoother).",
    )
    p.add_argument("--version", action="version", version=f"rho-track {__version__}")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def add(name: str, handler: Handler, help_: str) -> argparse.ArgumentParser:
        sp = sub.add_parser(name, help=help_, description=help_)
        sp.set_defaults(handler=handler)
        return sp

    sp = add("demo", _cmd_demo, "run the main job on the bundled defaults")
    sp.add_argument(
        "--out", help="output folder (default: ./rho-demo, or rho-demo-2, ... if it is taken)"
    )
    sp.add_argument("--frames", type=int, default=150, help="frames of the sequence (150)")
    sp.add_argument("--checkpoint", help="rho-track checkpoint (default: the shipped one)")

    sp = add("map-info", _cmd_map_info, "bounds, origin and class counts of an OSM extract")
    sp.add_argument("map", help="OSM file (.osm, .osm.pbf, .osm.bz2) or a bundled map name")
    sp.add_argument("--json", action="store_true", help="print JSON")

    sp = add("rasterize", _cmd_rasterize, "draw an OSM extract (or one tile) as a PNG")
    sp.add_argument("map", help="OSM file or a bundled map name")
    sp.add_argument("--out", required=True, help="output .png")
    sp.add_argument("--center", type=_parse_xy, help="tile centre 'x,y' in the map's ENU metres")
    sp.add_argument("--half-size", type=float, default=32.0, help="tile half-size in m (32)")
    sp.add_argument("--node-radius", type=int, default=0, help="draw nodes as discs (px)")
    sp.add_argument("--no-legend", action="store_true", help="omit the legend panel")

    # ---- parsers: sequence logs (issue 3) ----
    sp = add("log-info", _cmd_log_info, "family, topics, frames, duration, extent of a log")
    sp.add_argument("log", help="MCAP sequence log (Foxglove protobuf or ROS 2)")
    sp.add_argument("--json", action="store_true", help="print JSON")
    sp.add_argument(
        "--topic",
        type=_parse_topic,
        action="append",
        default=[],
        metavar="ROLE=TOPIC",
        help="topic of a role (image, calibration, gps, odom, ground_truth); repeatable",
    )

    sp = add("import-mapillary", _cmd_import_mapillary, "Mapillary images + JSON -> MCAP logs")
    sp.add_argument("dir", help="folder of images and their Mapillary API v4 metadata (JSON)")
    sp.add_argument("--out", required=True, help="output .mcap (one sequence) or name stem")
    sp.add_argument(
        "--odom-noise",
        default="none",
        choices=["none", "low", "high"],
        help="noise on the odometry simulated from computed poses (default: none)",
    )
    sp.add_argument("--seed", type=int, default=0, help="seed of the odometry noise (0)")
    sp.add_argument("--gps-sigma", type=float, default=5.0, help="assumed GPS sigma, m (5)")
    sp.add_argument("--camera-height", type=float, default=1.5, help="camera height, m (1.5)")

    # ---- parsers: synthetic sequences (issue 4) ----
    from sequences.variations import NAMES as _VARIATIONS

    sp = add("synth", _cmd_synth, "render a synthetic sequence log from an OSM extract")
    sp.add_argument("--osm", required=True, help="OSM file or a bundled map name (helsinki)")
    sp.add_argument("--out", required=True, help="output .mcap")
    sp.add_argument("--frames", type=int, default=100, help="number of frames (100)")
    sp.add_argument("--seed", type=int, default=0, help="seed of world, path, noise (0)")
    sp.add_argument("--variation", choices=_VARIATIONS, default="clean", help="image variation")
    sp.add_argument("--width", type=int, default=1024, help="panorama width (1024)")
    sp.add_argument("--height", type=int, default=512, help="panorama height (512)")

    sp = add("synth-dataset", _cmd_synth_dataset, "render a training dataset from an OSM extract")
    sp.add_argument("--osm", required=True, help="OSM file or a bundled map name")
    sp.add_argument("--out", required=True, help="output folder (must not exist)")
    sp.add_argument("--sequences", type=int, default=24, help="train + val sequences (24)")
    sp.add_argument("--heldout", type=int, default=6, help="held-out region sequences (6)")
    sp.add_argument("--frames", type=int, default=30, help="frames per sequence (30)")
    sp.add_argument("--seed", type=int, default=0, help="seed (0)")
    sp.add_argument("--width", type=int, default=512, help="panorama width (512)")
    sp.add_argument("--height", type=int, default=256, help="panorama height (256)")
    sp.add_argument(
        "--variations", default=",".join(_VARIATIONS), help="comma-separated (all eight)"
    )
    sp.add_argument("--depth", action="store_true", help="also store depth maps (float16)")

    # ---- parsers: model, training, evaluation (issues 5, 6) ----
    sp = add("train", _cmd_train, "train a RHO model (PyTorch Lightning) on a synthetic dataset")
    sp.add_argument("--dataset", required=True, help="folder written by synth-dataset")
    sp.add_argument("--out", default="runs/tiny", help="run folder (checkpoints, logs, model.pt)")
    sp.add_argument("--preset", default="tiny", help="tiny, paper, orienternet_90/120/raw360")
    sp.add_argument("--set", action="append", metavar="KEY=VALUE", help="model config override")
    sp.add_argument("--variations", default="all", help="clean, all, or a comma list")
    sp.add_argument("--batch-size", type=int, default=4)
    sp.add_argument("--lr", type=float, default=1e-3)
    sp.add_argument("--max-epochs", type=int, default=30)
    sp.add_argument("--max-time-min", type=float, default=None, help="stop after this many minutes")
    sp.add_argument("--max-steps", type=int, default=-1)
    sp.add_argument("--patience", type=int, default=4, help="early stopping patience (epochs)")
    sp.add_argument("--val-frames", type=int, default=160, help="validation frames per epoch")
    sp.add_argument("--seed", type=int, default=0)
    sp.add_argument("--workers", type=int, default=0, help="data loader workers")
    sp.add_argument("--accelerator", default="auto", help="auto, cpu, gpu")
    sp.add_argument("--devices", default="auto", help="auto or a number")
    sp.add_argument("--strategy", default="auto", help="auto, ddp, ...")
    sp.add_argument(
        "--resume", action="store_true", help="continue from <out>/checkpoints/last.ckpt"
    )
    sp.add_argument(
        "--init-from", default=None, help="warm start from a rho-track checkpoint's weights"
    )
    sp.add_argument("--threads", type=int, default=None, help="torch threads (default: all)")
    sp.add_argument(
        "--val-seed", type=int, default=None, help="validation draws (default: seed + 1)"
    )
    sp.add_argument("--limit-train-batches", type=int, default=None, help="batches per epoch")
    sp.add_argument(
        "--export-only", action="store_true", help="only export <out>'s best checkpoint to model.pt"
    )

    sp = add("evaluate", _cmd_evaluate, "single-frame recall per variation and split (JSON + MD)")
    sp.add_argument("--checkpoint", default=None, help="model .pt (default: the shipped one)")
    sp.add_argument("--dataset", required=True, help="folder written by synth-dataset")
    sp.add_argument("--splits", default="val", help="comma list of val, heldout, train")
    sp.add_argument("--variations", default="clean", help="clean, all, or a comma list")
    sp.add_argument("--max-frames", type=int, default=None, help="frames per split/variation")
    sp.add_argument("--num-rotations", type=int, default=None, help="K (default: the config's)")
    sp.add_argument("--out", required=True, help="output folder")

    sp = add("calibrate", _cmd_calibrate, "fit the volume temperature on validation data")
    sp.add_argument("--checkpoint", default=None, help="model .pt (default: the shipped one)")
    sp.add_argument("--dataset", required=True, help="folder written by synth-dataset")
    sp.add_argument("--out", default=None, help="calibrated .pt (default: overwrite --checkpoint)")
    sp.add_argument("--variations", default="clean", help="clean, all, or a comma list")
    sp.add_argument("--max-frames", type=int, default=120, help="validation frames used")

    # ---- parsers: localize, report (issue 7) ----
    sp = add("localize", _cmd_localize, "localize sequence logs on OSM (RHO, filter, smoother)")
    sp.add_argument("logs", nargs="+", metavar="LOG", help="MCAP sequence logs")
    sp.add_argument("--osm", required=True, help="OSM file or a bundled map name")
    sp.add_argument("--out", required=True, help="output .mcap (one log) or folder")
    sp.add_argument("--checkpoint", help="rho-track checkpoint (default: the shipped one)")
    sp.add_argument("--filter", default="particle", choices=["particle", "grid", "none"])
    sp.add_argument("--smooth", default="gtsam", choices=["gtsam", "none"])
    sp.add_argument("--workers", type=int, default=1, help="logs localized in parallel (1)")
    sp.add_argument("--rotations", type=int, default=64, help="yaw bins per volume (64)")
    sp.add_argument("--particles", type=int, default=5000, help="particle filter size (5000)")
    sp.add_argument("--particles-topic", type=int, default=0, metavar="N",
                    help="write N particles per frame to /rho/particles (0: off)")  # fmt: skip
    sp.add_argument("--likelihood-topic", action="store_true", help="write /rho/likelihood")
    sp.add_argument("--fixed-tile", action="store_true",
                    help="filter tiles always of the model's size (no adaptive size)")  # fmt: skip
    sp.add_argument("--initial-xy", type=_parse_xy, metavar="X,Y",
                    help="prior position (log ENU metres) for a log without GPS")  # fmt: skip
    sp.add_argument("--seed", type=int, default=0, help="seed of the filter (0)")
    sp.add_argument("--threads", type=int, default=1, help="torch threads per worker (1)")

    sp = add("report", _cmd_report, "recall table, report.json and plots of localized logs")
    sp.add_argument("results", nargs="+", metavar="RESULT", help="logs written by localize")
    sp.add_argument("--out", required=True, help="output folder")
    sp.add_argument("--osm", help="map for the plots (default: the one localize used)")

    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
    )
    try:
        return int(args.handler(args))
    except RhoTrackError as e:
        print(f"rho-track: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("rho-track: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
