"""``localize``, ``report`` and ``demo``: sequence logs localized on OSM, their reports,
and the whole job on the bundled defaults."""

from __future__ import annotations

import argparse
from pathlib import Path

from rho_track.cli._args import (
    COUNT,
    SEED,
    THREADS,
    add_log_input_args,
    default,
    parse_area,
    parse_xy,
)

CHECKPOINT_HELP = "rho-track checkpoint (default: the shipped one of each log's camera model)"


def _demo(args: argparse.Namespace) -> int:
    from rho_track._progress import Bar, progress_bar
    from rho_track.metrics import markdown_table
    from rho_track.pipeline.demo import DemoConfig, fresh_dir, run_demo
    from rho_track.pipeline.keys import RECALL_KEYS, TRACKS

    cfg = DemoConfig(frames=args.frames)  # checked before any folder is made
    out = Path(args.out) if args.out else fresh_dir("rho-demo")
    bars: dict[str, Bar] = {}

    def progress(stage: str, done: int, total: int) -> None:
        if stage not in bars:
            for b in bars.values():
                b.close()
            bars[stage] = progress_bar(total, stage)
        bars[stage].update(done - bars[stage].n)

    try:
        s = run_demo(out, cfg, args.checkpoint, progress)
    finally:
        for b in bars.values():
            b.close()
    seq, t, o, rep = s["sequence"], s["timings_s"], s["outputs"], s["report"]
    print(f"sequence: {seq['name']} ({rep['frames']} frames, {seq['travel_mode']}, "
          f"{seq['length_m']} m, held-out region x >= {seq['heldout_x_min_m']} m)")  # fmt: skip
    rows = {k: rep[k] for k in TRACKS if k in rep}
    keys = [*RECALL_KEYS, "ate_m"]
    print(markdown_table(rows, keys), end="")
    ttl = rep["time_to_localize_frames"]
    print("time to localize (frames): " + ", ".join(f"{k} {v}" for k, v in ttl.items()))
    print(f"time: render {t['render']:.1f} s, localize {t['localize']:.1f} s "
          f"({t['localize_frames_per_s']:.2f} frames/s), report {t['report']:.1f} s, "
          f"total {t['total']:.1f} s")  # fmt: skip
    print(f"wrote {o['folder']}/: report.html, report.md, report.json, {', '.join(o['plots'])}, "
          f"sequence.mcap (input), result.mcap (localized), demo.json")  # fmt: skip
    return 0


def _localize(args: argparse.Namespace) -> int:
    import sys

    from rho_track.config import override
    from rho_track.pipeline.batch import expand_logs, localize_batch
    from rho_track.pipeline.localize import LocalizeConfig

    options = {
        "filter": args.filter,
        "smooth": args.smooth,
        "num_rotations": args.rotations,
        "tracking.filter.num_particles": args.particles,
        "particles_topic": args.particles_topic,
        "likelihood_topic": args.likelihood_topic,
        "seed": args.seed,
        "threads": args.threads,
        "output_format": args.output_format,
        "odometry": args.odometry,
        "tracking.tiles.adaptive": not args.fixed_tile,
        "tracking.initial_xy": args.initial_xy,
        "tracking.use_gps": args.gps == "on",
    }
    if args.search_area is not False:  # given: search first, GPS or not
        options |= {"tracking.search.always": True, "tracking.search.area": args.search_area}
    cfg = override(override(LocalizeConfig(), options), args.set or ())  # --set applies last
    logs = expand_logs(args.logs, args.manifest or ())
    b = localize_batch(
        logs, args.osm, args.out, cfg, args.checkpoint, args.workers, progress=True,
        topics=dict(args.topic) or None, origin=args.origin, skip_done=args.skip_done,
        engine=args.engine, ray_address=args.ray_address,
    )  # fmt: skip
    if len(logs) == 1 and b.failed:
        raise b.failed[0][1]  # one log: its error is the command's one line
    for r in b.results:
        for line in r.lines():
            print(line)
    for log, res in b.skipped:
        print(f"skipped {log}: {res} is complete (--skip-done)")
    for _, e in b.failed:
        print(f"rho-track: error: {e}", file=sys.stderr)
    if len(logs) > 1:
        print(f"batch: {len(b.results)} localized, {len(b.skipped)} skipped as done, "
              f"{len(b.failed)} failed, of {len(logs)} logs")  # fmt: skip
    if args.report and b.outputs:
        from rho_track.pipeline.report import recall_table, report

        rep = report(b.outputs, args.report, plots=True)
        if rep["sequences"]:
            print(recall_table(rep), end="")
        print(f"wrote {args.report}/report.json, report.md, report.html over "
              f"{len(b.outputs)} results")  # fmt: skip
    return 2 if b.failed else 0


def _report(args: argparse.Namespace) -> int:
    from rho_track.pipeline.batch import expand_logs
    from rho_track.pipeline.keys import TRACKS
    from rho_track.pipeline.report import recall_table, report

    results = expand_logs(args.results)
    rep = report(results, args.out, osm=args.osm, topics=dict(args.topic) or None,
                 align=args.align)  # fmt: skip
    if rep["sequences"]:
        print(recall_table(rep), end="")
        ttl = rep["time_to_localize_frames"]
        print("time to localize (frames): " + ", ".join(f"{k} {v}" for k, v in ttl.items()))
    for name, e in rep.get("without_ground_truth", {}).items():
        parts = []
        for k in (k for k in TRACKS if k in e):
            off = e[k]["offset_to_gps_m"]
            med = "-" if off is None else f"{off['median']:.2f} m"
            parts.append(
                f"{k} {e[k]['frames_estimated']}/{e['frames']} frames, offset to GPS {med}"
            )
        print(f"{name}: no ground truth; " + "; ".join(parts))
    for name, notes in rep.get("notes", {}).items():
        for n in notes:
            print(f"note: {name}: {n}")
    print(f"wrote {Path(args.out) / 'report.json'}, report.md, report.html and the PNG plots")
    return 0


def _export(args: argparse.Namespace) -> int:
    from rho_track.pipeline.export import export

    tracks = [t.strip() for t in args.track.split(",") if t.strip()]
    for p in export(args.result, args.out, args.format, tracks):
        print(f"wrote {p}")
    return 0


def _localize_args(sp: argparse.ArgumentParser) -> None:
    from rho_track.pipeline.batch import ENGINES
    from rho_track.pipeline.localize import FILTERS, ODOMETRY, SMOOTHERS, LocalizeConfig
    from rho_track.pipeline.outputs import OUTPUT_FORMATS

    c = LocalizeConfig()
    n = c.tracking.filter.num_particles

    sp.add_argument("logs", nargs="*", metavar="LOG",
                    help="sequence logs: MCAP files, rosbag2 folders, folders of them, glob "
                    "patterns ('drives/**/*.mcap')")  # fmt: skip
    sp.add_argument("--manifest", action="append", metavar="FILE",
                    help="a file listing logs, one path or pattern per line (relative to "
                    "the file; # comments); repeatable")  # fmt: skip
    sp.add_argument("--skip-done", action="store_true",
                    help="skip logs whose result exists and is complete (checked: a full "
                    "MCAP whose summary counts all the log's frames); redo the others")  # fmt: skip
    sp.add_argument("--engine", default="local", choices=ENGINES,
                    help="local: --workers processes on this machine; ray: one Ray actor "
                    "per worker (pip install 'rho-track[ray]') (local)")  # fmt: skip
    sp.add_argument("--ray-address", metavar="ADDR",
                    help="a running Ray cluster (ray://head:10001, auto); default: a local "
                    "Ray with --workers CPUs")  # fmt: skip
    sp.add_argument("--report", metavar="DIR",
                    help="also write the report of the whole batch (done and skipped logs) "
                    "into DIR")  # fmt: skip
    add_log_input_args(sp)
    sp.add_argument("--osm", required=True, help="OSM file or a bundled map name")
    sp.add_argument("--out", required=True, help="output .mcap (one log) or folder")
    sp.add_argument("--checkpoint", help=CHECKPOINT_HELP)
    sp.add_argument("--filter", default=c.filter, choices=FILTERS)
    sp.add_argument("--smooth", default=c.smooth, choices=SMOOTHERS)
    sp.add_argument("--workers", type=COUNT, default=1, help="logs localized in parallel (1)")
    sp.add_argument("--odometry", default=c.odometry, choices=ODOMETRY,
                    help="log: the log's /odom (else the motion model); vo: visual "
                    "odometry from the images; auto: log if present, else vo; none "
                    f"({c.odometry})")  # fmt: skip
    sp.add_argument("--output-format", default=c.output_format, choices=OUTPUT_FORMATS,
                    help="result MCAP: Foxglove protobuf, or ROS 2 (cdr, with /tf) for "
                    f"ros2 bag play and RViz ({c.output_format})")  # fmt: skip
    sp.add_argument("--rotations", type=int, default=c.num_rotations,
                    help=f"yaw bins per volume ({c.num_rotations})")  # fmt: skip
    sp.add_argument("--particles", type=COUNT, default=n,
                    help=f"particle filter size, tracking.filter.num_particles ({n})")  # fmt: skip
    sp.add_argument("--particles-topic", type=int, default=c.particles_topic, metavar="N",
                    help="write N particles per frame to /rho/particles (0: off)")  # fmt: skip
    sp.add_argument("--likelihood-topic", action="store_true", help="write /rho/likelihood")
    sp.add_argument("--fixed-tile", action="store_true",
                    help="filter tiles always of the model's size (no adaptive size)")  # fmt: skip
    sp.add_argument("--initial-xy", type=parse_xy, metavar="X,Y",
                    help="prior position (log ENU metres) for a log without GPS: the "
                    "search looks within tracking.search.hint_radius_m "
                    f"({c.tracking.search.hint_radius_m:g} m) of it; without it, and "
                    "without GPS, the whole map is searched")  # fmt: skip
    sp.add_argument("--search-area", type=parse_area, default=False, metavar="whole|X0,Y0,X1,Y1",
                    help="search first, GPS or not: the whole map or this ENU box (metres; "
                    "--search-area=-100,-50,200,80 when X0 < 0); the log's fixes are used "
                    "after the lock")  # fmt: skip
    sp.add_argument("--gps", choices=("on", "off"), default="on" if c.tracking.use_gps else "off",
                    help="off: ignore the log's GPS fixes (the whole map is searched)")  # fmt: skip
    sp.add_argument("--seed", type=SEED, default=c.seed, help=f"seed of the filter ({c.seed})")
    sp.add_argument("--threads", type=THREADS, default=c.threads,
                    help=f"torch threads per worker ({c.threads})")  # fmt: skip
    sp.add_argument("--set", action="append", metavar="KEY=VALUE",
                    help="any LocalizeConfig field, e.g. tracking.gps_gate_chi2=20, "
                    "tracking.filter.inject_max=0.2, tracking.smoother.optimizer=gnc or "
                    "tracking.noise.odometry.sigma_scale=0.1 (docs/ARCHITECTURE.md); "
                    "applied last, repeatable")  # fmt: skip


def register(name: str, sp: argparse.ArgumentParser) -> None:
    if name == "demo":
        from rho_track.pipeline.demo import DemoConfig

        frames = default(DemoConfig, "frames")
        sp.set_defaults(handler=_demo)
        sp.add_argument(
            "--out", help="output folder (default: ./rho-demo, or rho-demo-2, ... if it is taken)"
        )
        sp.add_argument("--frames", type=COUNT, default=frames,
                        help=f"frames of the sequence ({frames})")  # fmt: skip
        sp.add_argument("--checkpoint", help=CHECKPOINT_HELP)
    elif name == "localize":
        sp.set_defaults(handler=_localize)
        _localize_args(sp)
    elif name == "report":
        sp.set_defaults(handler=_report)
        sp.add_argument("results", nargs="+", metavar="RESULT",
                        help="logs written by localize: files, folders of them, globs")  # fmt: skip
        sp.add_argument("--out", required=True, help="output folder")
        sp.add_argument("--osm", help="map for the plots (default: the one localize used)")
        sp.add_argument("--align", action="store_true",
                        help="evo's APE / RPE after an SE(3) alignment to the truth (Umeyama, "
                        "no scale); default: none, the map fixes the frame")  # fmt: skip
        add_log_input_args(sp, origin=False)
    elif name == "export":
        from rho_track.pipeline.export import EXPORT_TRACKS, FORMATS

        sp.set_defaults(handler=_export)
        sp.add_argument("result", metavar="RESULT", help="a log written by localize")
        sp.add_argument("--format", required=True, choices=FORMATS)
        sp.add_argument("--track", default="smoothed",
                        help=f"{', '.join(EXPORT_TRACKS)}, a comma list of them, or all "
                        "(smoothed); TUM / KITTI: OUT_<track>.ext per track")  # fmt: skip
        sp.add_argument("--out", required=True, help="output file")
