"""``rho-track`` command line. Subcommands are thin: parse the arguments, call one typed
function, print where the result went. Each command's arguments are defined next to its
handler, in the module of its group (``maps``, ``logs``, ``synth``, ``learn``,
``localize``); defaults come from the configs they fill, never repeated here.

Only the invoked command's module is imported (``rho-track map-info`` does not load torch);
``build_parser()`` without a command builds them all.

Exit codes: 0 success; 2 bad input: a RhoTrackError, a bad argument (argparse's
message, on one line), an output that cannot be written or a request too big for memory,
each one line on stderr, no traceback; 1 an internal failure (a bug: one line, and the
traceback with ``-v``); 130 interrupted. ``-q`` / ``--quiet``: warnings and errors only,
no progress (``TQDM_DISABLE=1`` also turns progress off).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
import traceback
from collections.abc import Sequence
from typing import NoReturn

from rho_track._version import __version__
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
    "checkpoint": ("learn", "what a model file is (info), or an old .pt converted (convert)"),
    "localize": ("localize", "localize sequence logs on OSM (RHO, filter, smoother)"),
    "report": ("localize", "recall, evo metrics, report.json/md/html and plots of localized logs"),
    "export": ("localize", "tracks of a localized log as TUM, KITTI, CSV, GeoJSON or GPX"),
}


class _Parser(argparse.ArgumentParser):
    """argparse with its errors on one line (the usage is one ``--help`` away)."""

    def error(self, message: str) -> NoReturn:
        print(f"{self.prog}: error: {message} (see {self.prog} --help)", file=sys.stderr)
        sys.exit(2)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser; with ``command``, only that command gets its arguments (and its
    module is imported), the others are listed by name and help."""
    p = _Parser(
        prog="rho-track",
        description="Localize cameras on OpenStreetMap over image sequences (RHO model, "
        "particle filter, GTSAM smoother).",
    )
    p.add_argument("--version", action="version", version=f"rho-track {__version__}")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging, tracebacks")
    p.add_argument("-q", "--quiet", action="store_true",
                   help="warnings and errors only, no progress bars")  # fmt: skip
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module, help_) in COMMANDS.items():
        sp = sub.add_parser(name, help=help_, description=help_)
        sp.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                        help="warnings and errors only, no progress bars")  # fmt: skip
        if command is None or name == command:
            importlib.import_module(f"rho_track.cli.{module}").register(name, sp)
    return p


def _command_of(argv: Sequence[str]) -> str | None:
    """The subcommand named in ``argv`` (the first word that is one), if any."""
    return next((a for a in argv if a in COMMANDS), None)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(_command_of(argv))
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help, --version (0) or a bad argument (2, one line printed)
        return int(e.code or 0) if not isinstance(e.code, str) else 2
    level = logging.DEBUG if args.verbose else logging.WARNING if args.quiet else logging.INFO
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
    from rho_track._progress import set_quiet

    set_quiet(args.quiet)
    try:
        return int(args.handler(args))
    except RhoTrackError as e:
        return _fail(f"{e}", 2)
    except MemoryError:
        return _fail("out of memory (a request too big for this machine: a smaller tile, "
                     "fewer frames or particles)", 2)  # fmt: skip
    except OSError as e:  # the machine, not a bug: a full disk, a file that vanished, ...
        where = f"{e.filename}: " if e.filename else ""
        return _fail(f"{where}{e.strerror or e}", 2)
    except KeyboardInterrupt:
        print("rho-track: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # a bug: one line, the traceback with -v
        if args.verbose:
            traceback.print_exc()
        return _fail(f"internal error ({type(e).__name__}: {e}); please report it with the "
                     "output of the same command with -v", 1)  # fmt: skip


def _fail(message: str, code: int) -> int:
    print(f"rho-track: error: {' '.join(message.split())}", file=sys.stderr)
    return code


__all__ = ["COMMANDS", "build_parser", "main"]
