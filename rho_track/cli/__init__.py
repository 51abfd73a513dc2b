"""``rho-track`` command line. Subcommands are thin: parse the arguments, call one typed
function, print where the result went. Each command's arguments are defined next to its
handler, in the module of its group (``maps``, ``logs``, ``synth``, ``learn``,
``localize``); defaults come from the configs they fill, never repeated here.

Only the invoked command's module is imported (``rho-track map-info`` does not load torch);
``build_parser()`` without a command builds them all.

Exit codes: 0 success, 2 bad input (a RhoTrackError: one line on stderr, no traceback),
1 internal failure.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from rho_track import __version__
from rho_track.errors import RhoTrackError

# command -> (module of rho_track.cli defining it, one-line help); in --help order
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("localize", "run the main job on the bundled defaults"),
    "map-info": ("maps", "bounds, origin and class counts of an OSM extract"),
    "rasterize": ("maps", "draw an OSM extract (or one tile) as a PNG"),
    "log-info": ("logs", "family, topics, frames, duration, extent of a log"),
    "import-mapillary": ("logs", "Mapillary images + JSON -> MCAP logs"),
    "odometry": ("logs", "a log with /odom computed from its images (visual odometry)"),
    "synth": ("synth", "render a synthetic sequence log from an OSM extract"),
    "synth-dataset": ("synth", "render a training dataset from an OSM extract"),
    "dataset": ("logs", "a training dataset from logs with ground truth (imports, bags)"),
    "train": ("learn", "train a RHO model (PyTorch Lightning) on a synthetic dataset"),
    "evaluate": ("learn", "single-frame recall per variation and split (JSON + MD)"),
    "calibrate": ("learn", "fit the volume temperature on validation data"),
    "localize": ("localize", "localize sequence logs on OSM (RHO, filter, smoother)"),
    "report": ("localize", "recall, evo metrics, report.json/md/html and plots of localized logs"),
    "export": ("localize", "tracks of a localized log as TUM, KITTI, CSV, GeoJSON or GPX"),
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser; with ``command``, only that command gets its arguments (and its
    module is imported), the others are listed by name and help."""
    p = argparse.ArgumentParser(
        prog="rho-track",
        description="Localize cameras on OpenStreetMap over image sequences (RHO model, "
        "particle filter, GTSAM smoother).",
    )
    p.add_argument("--version", action="version", version=f"rho-track {__version__}")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module, help_) in COMMANDS.items():
        sp = sub.add_parser(name, help=help_, description=help_)
        if command is None or name == command:
            importlib.import_module(f"rho_track.cli.{module}").register(name, sp)
    return p


def _command_of(argv: Sequence[str]) -> str | None:
    """The subcommand named in ``argv`` (the first word that is one), if any."""
    return next((a for a in argv if a in COMMANDS), None)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(_command_of(argv))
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


__all__ = ["COMMANDS", "build_parser", "main"]
