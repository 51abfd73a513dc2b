"""``train``, ``evaluate``, ``calibrate`` and ``checkpoint``: a RHO model from a rendered
dataset, its single-frame recall, its volume temperature, what a model file is."""

from __future__ import annotations

import argparse
from pathlib import Path

from rho_track.cli._args import COUNT, FOV_RANGE, HEIGHT_RANGE, SEED, THREADS, default

DATASET_HELP = "folder written by synth-dataset or dataset"


def _train(args: argparse.Namespace) -> int:
    from rho_track.learn.train import TrainConfig, export_run, train

    if args.export_only:
        print(f"wrote {export_run(args.out, dataset=args.dataset)}")
        return 0
    cfg = TrainConfig(
        dataset=args.dataset,
        out=args.out,
        preset=args.preset,
        overrides=tuple(args.set or ()),
        variations=args.variations,
        batch_size=args.batch_size,
        lr=args.lr,
        lr_schedule=args.lr_schedule,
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
        pinhole_fraction=args.pinhole_fraction,
        pinhole_hfov_deg=args.pinhole_hfov,
    )
    path = train(cfg)
    print(f"wrote {path}")
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from rho_track.learn.evaluate import evaluate, write_report
    from rho_track.metrics import markdown_table
    from sequences.variations import parse_names

    res = evaluate(
        args.checkpoint,
        args.dataset,
        tuple(s for s in args.splits.split(",") if s),
        parse_names(args.variations),
        args.max_frames,
        args.num_rotations,
        camera=args.camera,
        hfov_deg=args.hfov,
        camera_heights=args.camera_heights,
    )
    j, m = write_report(res, Path(args.out))
    for split, rows in res["results"].items():
        print(f"{split}:\n{markdown_table(rows)}")
    print(f"wrote {j} and {m}")
    return 0


def _calibrate(args: argparse.Namespace) -> int:
    from rho_track.learn.calibrate import calibrate
    from sequences.variations import parse_names

    rep = calibrate(
        args.checkpoint, args.dataset, args.out, parse_names(args.variations), args.max_frames,
        camera=args.camera,
    )  # fmt: skip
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


def _train_args(sp: argparse.ArgumentParser) -> None:
    from rho_track.learn.train import TrainConfig

    def d(name: str) -> object:
        return default(TrainConfig, name)

    sp.add_argument("--dataset", required=True, help=DATASET_HELP)
    sp.add_argument("--out", default=d("out"),
                    help="run folder (checkpoints, logs, model.safetensors)")  # fmt: skip
    sp.add_argument("--preset", default=d("preset"), help="tiny, paper, orienternet_90/120/raw360")
    sp.add_argument("--set", action="append", metavar="KEY=VALUE", help="model config override")
    sp.add_argument("--variations", default=d("variations"), help="clean, all, or a comma list")
    sp.add_argument("--batch-size", type=COUNT, default=d("batch_size"))
    sp.add_argument("--lr", type=float, default=d("lr"))
    sp.add_argument("--lr-schedule", choices=("plateau", "cosine"), default=d("lr_schedule"),
                    help="plateau: halve after an epoch without progress (early stopping "
                    "after --patience); cosine: anneal toward lr/100 over --max-epochs, "
                    "no early stopping")  # fmt: skip
    sp.add_argument("--max-epochs", type=COUNT, default=d("max_epochs"))
    sp.add_argument("--max-time-min", type=float, default=d("max_time_min"),
                    help="stop after this many minutes")  # fmt: skip
    sp.add_argument("--max-steps", type=int, default=d("max_steps"))
    sp.add_argument("--patience", type=int, default=d("patience"),
                    help="early stopping patience (epochs)")  # fmt: skip
    sp.add_argument("--val-frames", type=int, default=d("val_frames"),
                    help="validation frames per epoch")  # fmt: skip
    sp.add_argument("--seed", type=SEED, default=d("seed"))
    sp.add_argument("--workers", type=SEED, default=d("num_workers"), help="data loader workers")
    sp.add_argument("--accelerator", default=d("accelerator"), help="auto, cpu, gpu")
    sp.add_argument("--devices", default=d("devices"), help="auto or a number")
    sp.add_argument("--strategy", default=d("strategy"), help="auto, ddp, ...")
    sp.add_argument("--resume", action="store_true",
                    help="continue from <out>/checkpoints/last.ckpt")  # fmt: skip
    sp.add_argument("--init-from", "--init", dest="init_from", default=d("init_from"),
                    metavar="CHECKPOINT", help="warm start (fine-tune) from a rho-track "
                    "checkpoint's weights ('shipped' / 'shipped-pinhole': a bundled "
                    "model)")  # fmt: skip
    sp.add_argument("--threads", type=THREADS, default=d("threads"),
                    help="torch threads (default: all)")  # fmt: skip
    sp.add_argument("--val-seed", type=SEED, default=d("val_seed"),
                    help="validation draws (default: seed + 1)")  # fmt: skip
    sp.add_argument("--limit-train-batches", type=int, default=d("limit_train_batches"),
                    help="batches per epoch")  # fmt: skip
    sp.add_argument("--pinhole-fraction", type=float, default=d("pinhole_fraction"),
                    help="share of batches of pinhole views cut from the panoramas")  # fmt: skip
    sp.add_argument("--pinhole-hfov", type=FOV_RANGE, default=d("pinhole_hfov_deg"),
                    metavar="LO,HI", help="their horizontal FoV range in deg (60,120)")  # fmt: skip
    sp.add_argument("--export-only", action="store_true",
                    help="only export <out>'s best checkpoint to model.safetensors")  # fmt: skip


def _checkpoint_info(args: argparse.Namespace) -> int:
    import json

    from rho_track.model.checkpoint import describe

    d = describe(args.checkpoint)
    if args.json:
        print(json.dumps(d, indent=2))
        return 0
    a, t = d["architecture"], d["training"]
    print(f"{d['file']}: {d['format']}, {d['bytes'] / 1e6:.2f} MB, {d['parameters']:,} parameters")
    print(f"  weights sha256 {d['weights_sha256']} (verified)")
    print(f"  model {a['name']} ({a['architecture']}, fusion {a['fusion']}, encoder "
          f"{a['encoder']}): {a['num_views']} views of {a['view_width']} x "
          f"{a['view_height']}, pinhole hfov {a['pinhole_hfov_deg']} deg, depth to "
          f"{a['depth_max_m']} m, tiles of +-{a['tile_half_size_m']} m, K = "
          f"{a['num_rotations_eval']}, image norm {a['image_norm']}")  # fmt: skip
    tp = d["temperature_pinhole"]
    print(f"  temperature {d['temperature']:.4f}"
          + (f", pinhole frames {tp:.4f}" if tp is not None else ""))  # fmt: skip
    print(
        f"  trained on {t['dataset']} (variations {t['variations']}): epoch {t['epoch']}, "
        f"{t['steps']} steps, best val NLL {_num(t['best_val_loss'])}, {t['hardware']}"
    )
    if t["camera_heights_m"]:
        lo, hi = t["camera_heights_m"]
        print(f"  training cameras {lo:g}-{hi:g} m above the ground")
    c = d["calibration"]
    if c:
        print(
            f"  calibrated on {c['frames']} val frames ({', '.join(c['variations'] or [])}): "
            f"NLL {c['nll_before']:.3f} -> {c['nll_after']:.3f}"
        )
    cp = d["calibration_pinhole"]
    if cp:
        fovs = ", ".join(f"{h:g}" for h in cp.get("hfovs", []))
        print(f"  pinhole frames calibrated on {cp['frames']} val front views ({fovs} deg): "
              f"NLL {cp['before']['nll']:.3f} -> {cp['after']['nll']:.3f}")  # fmt: skip
    if d["note"]:
        print(f"  note: {d['note']}")
    return 0


def _num(x: float | None) -> str:
    return "?" if x is None else f"{x:.3f}"


def _checkpoint_convert(args: argparse.Namespace) -> int:
    from rho_track.model.checkpoint import convert_checkpoint, describe

    out = convert_checkpoint(args.old, args.new)
    print(f"wrote {out} (weights sha256 {describe(out)['weights_sha256'][:16]}...)")
    return 0


def _checkpoint_args(sp: argparse.ArgumentParser) -> None:
    from rho_track.cli import _Parser

    sub = sp.add_subparsers(dest="action", required=True, metavar="ACTION",
                            parser_class=_Parser)  # fmt: skip
    info = sub.add_parser("info", help="format, architecture, training data, weights hash")
    info.set_defaults(handler=_checkpoint_info)
    info.add_argument("checkpoint", help="a rho-track checkpoint (.safetensors)")
    info.add_argument("--json", action="store_true", help="print JSON")
    conv = sub.add_parser("convert", help="an old pickle-based .pt -> .safetensors, once")
    conv.set_defaults(handler=_checkpoint_convert)
    conv.add_argument("old", help="rho-track-checkpoint/1 file (torch.save)")
    conv.add_argument("new", help="output .safetensors")


def register(name: str, sp: argparse.ArgumentParser) -> None:
    ckpt_help = "model .safetensors (default: the shipped one)"
    if name == "checkpoint":
        _checkpoint_args(sp)
    elif name == "train":
        sp.set_defaults(handler=_train)
        _train_args(sp)
    elif name == "evaluate":
        from rho_track.learn.evaluate import evaluate

        sp.set_defaults(handler=_evaluate)
        sp.add_argument("--checkpoint", default=None, help=ckpt_help)
        sp.add_argument(
            "--dataset", required=True, help="folder written by synth-dataset or dataset"
        )
        sp.add_argument("--splits", default=",".join(default(evaluate, "splits")),
                        help="comma list of val, heldout, train")  # fmt: skip
        sp.add_argument("--variations", default=",".join(default(evaluate, "variations")),
                        help="clean, all, or a comma list")  # fmt: skip
        sp.add_argument("--max-frames", type=int, default=default(evaluate, "max_frames"),
                        help="frames per split/variation")  # fmt: skip
        sp.add_argument("--num-rotations", type=int, default=None,
                        help="K (default: the config's)")  # fmt: skip
        sp.add_argument("--camera", choices=("panorama", "pinhole"), default="panorama",
                        help="panoramas, or each frame's front pinhole view (--hfov)")  # fmt: skip
        sp.add_argument("--hfov", type=float, default=default(evaluate, "hfov_deg"),
                        help="the pinhole view's horizontal FoV in deg")  # fmt: skip
        sp.add_argument("--camera-heights", type=HEIGHT_RANGE, default=None, metavar="LO,HI",
                        help="only the frames whose camera is LO-HI m above the ground (a "
                        "dashcam's 1.2,1.7; default: all)")  # fmt: skip
        sp.add_argument("--out", required=True, help="output folder")
    elif name == "calibrate":
        from rho_track.learn.calibrate import calibrate

        frames = default(calibrate, "max_frames")
        sp.set_defaults(handler=_calibrate)
        sp.add_argument("--checkpoint", default=None, help=ckpt_help)
        sp.add_argument(
            "--dataset", required=True, help="folder written by synth-dataset or dataset"
        )
        sp.add_argument("--out", default=None,
                        help="calibrated file (default: overwrite --checkpoint)")  # fmt: skip
        sp.add_argument("--variations", default=",".join(default(calibrate, "variations")),
                        help="clean, all, or a comma list")  # fmt: skip
        sp.add_argument("--max-frames", type=int, default=frames,
                        help=f"validation frames used ({frames})")  # fmt: skip
        sp.add_argument("--camera", choices=("panorama", "pinhole"), default="panorama",
                        help="the panoramas' temperature, or the pinhole frames' (front "
                        "views at 60, 90 and 120 deg)")  # fmt: skip
