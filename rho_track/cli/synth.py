"""``synth`` and ``synth-dataset``: sequence logs and training datasets rendered from
real OSM extracts."""

from __future__ import annotations

import argparse

from rho_track.cli._args import COUNT, DISTORTION, HEIGHT_RANGE, SEED, default


def _camera_heights(lo: float, hi: float) -> tuple[float, float]:
    """The rendered camera's height range, within what the renderer is made for."""
    from rho_track.errors import ConfigError

    if not 0.3 <= lo <= hi <= 5.0:
        raise ConfigError(f"camera heights must be in [0.3, 5] m, got {lo:g}-{hi:g}")
    return lo, hi


def _synth(args: argparse.Namespace) -> int:
    import dataclasses

    from rho_track._progress import progress_bar
    from rho_track.errors import ConfigError
    from sequences.synth import SynthConfig, write_synth_log
    from sequences.synth.render import PinholeCamera

    if args.frames < 1:
        raise ConfigError(f"--frames must be at least 1, got {args.frames}")
    cfg = SynthConfig()
    if args.camera == "pinhole":
        cam = PinholeCamera(
            width=args.width or PinholeCamera.width,
            height=args.height or PinholeCamera.height,
            hfov_deg=args.hfov,
            pitch_deg=args.pitch,
            roll_deg=args.roll,
            D=tuple(args.distortion or ()),
        )
        cfg = dataclasses.replace(cfg, pinhole=cam)
    else:
        w, h = args.width or cfg.width, args.height or cfg.height
        if w < 16 or h < 8:
            raise ConfigError(f"panorama size {w} x {h} is too small")
        cfg = dataclasses.replace(cfg, width=w, height=h)
    if args.camera_height is not None:
        heights = _camera_heights(args.camera_height, args.camera_height)
        tr = dataclasses.replace(cfg.trajectory, camera_height_m=heights)
        cfg = dataclasses.replace(cfg, trajectory=tr)
    with progress_bar(args.frames, "synth", delay=1.0) as bar:
        out = write_synth_log(
            args.osm, args.out, args.frames, args.seed, args.variation, cfg, bar.update
        )
    print(f"wrote {out} ({args.frames} frames, {args.variation}, seed {args.seed})")
    return 0


def _synth_dataset(args: argparse.Namespace) -> int:
    import dataclasses

    from rho_track.errors import ConfigError
    from sequences.synth import DatasetConfig, SynthConfig, build_dataset
    from sequences.variations import parse_names

    if args.frames < 1 or args.sequences < 2 or args.heldout < 0:
        raise ConfigError("need --frames >= 1, --sequences >= 2 and --heldout >= 0")
    synth = SynthConfig()
    if args.camera_heights is not None:
        tr = dataclasses.replace(
            synth.trajectory, camera_height_m=_camera_heights(*args.camera_heights)
        )
        synth = dataclasses.replace(synth, trajectory=tr)
    cfg = DatasetConfig(
        sequences=args.sequences,
        heldout_sequences=args.heldout,
        frames_per_sequence=args.frames,
        width=args.width,
        height=args.height,
        variations=parse_names(args.variations),
        store_depth=args.depth,
        synth=synth,
    )
    out = build_dataset(args.osm, args.out, args.seed, cfg, progress=True)
    print(f"wrote {out} (load it with sequences.synth.SynthDataset)")
    return 0


def register(name: str, sp: argparse.ArgumentParser) -> None:
    from sequences.variations import NAMES

    if name == "synth":
        from sequences.synth import SynthConfig, write_synth_log

        frames = default(write_synth_log, "n_frames")
        w, h = default(SynthConfig, "width"), default(SynthConfig, "height")
        sp.set_defaults(handler=_synth)
        sp.add_argument("--osm", required=True, help="OSM file or a bundled map name (helsinki)")
        sp.add_argument("--out", required=True, help="output .mcap")
        sp.add_argument("--frames", type=COUNT, default=frames, help=f"number of frames ({frames})")
        sp.add_argument("--seed", type=SEED, default=0, help="seed of world, path, noise (0)")
        sp.add_argument("--variation", choices=NAMES, default="clean", help="image variation")
        sp.add_argument("--camera", choices=("panorama", "pinhole"), default="panorama",
                        help="360-degree panoramas, or a pinhole (a dashcam, a phone)")  # fmt: skip
        sp.add_argument("--width", type=int, default=None,
                        help=f"image width (panorama {w}, pinhole 640)")  # fmt: skip
        sp.add_argument("--height", type=int, default=None,
                        help=f"image height (panorama {h}, pinhole 480)")  # fmt: skip
        sp.add_argument("--hfov", type=float, default=90.0, help="pinhole horizontal FoV (90)")
        sp.add_argument("--pitch", type=float, default=0.0, help="pinhole pitch up, deg (0)")
        sp.add_argument("--roll", type=float, default=0.0,
                        help="pinhole roll, deg, clockwise seen from behind (0)")  # fmt: skip
        sp.add_argument("--distortion", type=DISTORTION, default=None, metavar="K1,K2,P1,P2[,K3]",
                        help="plumb_bob distortion, as --distortion=-0.1,0.01,0,0")  # fmt: skip
        sp.add_argument("--camera-height", type=float, default=None,
                        help="camera height above the ground in m (a car 1.4-1.6, a roof rig "
                        "2.4; default: drawn per sequence, 2.0-2.6)")  # fmt: skip
    elif name == "synth-dataset":
        from sequences.synth import DatasetConfig

        d = DatasetConfig()
        sp.set_defaults(handler=_synth_dataset)
        sp.add_argument("--osm", required=True, help="OSM file or a bundled map name")
        sp.add_argument("--out", required=True, help="output folder (must not exist)")
        sp.add_argument("--sequences", type=COUNT, default=d.sequences,
                        help=f"train + val sequences ({d.sequences})")  # fmt: skip
        sp.add_argument("--heldout", type=int, default=d.heldout_sequences,
                        help=f"held-out region sequences ({d.heldout_sequences})")  # fmt: skip
        sp.add_argument("--frames", type=COUNT, default=d.frames_per_sequence,
                        help=f"frames per sequence ({d.frames_per_sequence})")  # fmt: skip
        sp.add_argument("--seed", type=SEED, default=0, help="seed (0)")
        sp.add_argument("--width", type=int, default=d.width, help=f"panorama width ({d.width})")
        sp.add_argument("--height", type=int, default=d.height,
                        help=f"panorama height ({d.height})")  # fmt: skip
        sp.add_argument("--variations", default=",".join(d.variations),
                        help="comma-separated, or all (all eight)")  # fmt: skip
        sp.add_argument("--depth", action="store_true", help="also store depth maps (float16)")
        lo, hi = d.synth.trajectory.camera_height_m
        sp.add_argument("--camera-heights", type=HEIGHT_RANGE, default=None, metavar="LO,HI",
                        help="camera height above the ground in m, drawn per sequence (default "
                        f"{lo:g},{hi:g}: roof rigs; a pinhole model for dashcams and phones "
                        "wants 1.2,2.6; one value: all at that height)")  # fmt: skip
