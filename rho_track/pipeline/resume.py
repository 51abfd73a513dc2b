"""Checkpointed long logs: ``localize`` resumes a log from its last checkpoint after an
interruption (``kill -9``, a lost machine) and gives the result an uninterrupted run gives.

Beside the output, ``<out>.resume/`` holds, while the log is being localized:

- ``frames.bin``: what was written per frame (``FrameOutputs``: the odometry the filter
  used, each track's pose and covariance, the particles and likelihood drawn), appended
  frame after frame, each a record of its byte length (8 bytes, little-endian) and a
  state file (``rho_track.statefile``);
- ``state.npz`` (written atomically every ``every`` frames): the frame count and the byte
  length of ``frames.bin`` it covers, the estimator's whole state (the filter and its
  random streams, the GPS hypothesis, the smoother's records, the counts), the visual
  odometry's, and a fingerprint of the run (the log's path, size and time, the map, the
  checkpoint, the config): a checkpoint of another run is ignored, never resumed.

Both are arrays and JSON, never pickles: for fleets the folder lives on shared storage
that other jobs write, so a planted or damaged file can at worst be refused (the log is
then localized from the start), never executed. Only the classes of ``STATE_TYPES`` can
be built from them.

On resume the output is written anew: the first frames' input messages copied again and
their outputs replayed from ``frames.bin`` (no model needed), then the estimator restored
and the log continued live from the checkpoint's frame. The folder is removed when the
result is written. Timings in ``/rho/log`` differ from an uninterrupted run's (wall time);
everything else is the same.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from numpy.typing import NDArray

from filters.estimates import Estimate
from filters.gps_motion import GpsMotion, GpsMotionConfig
from filters.grid import GridFilter, GridFilterConfig
from filters.likelihood import LikelihoodConfig, VolumeMode
from filters.motion import OdometryNoise, SensorNoise, VelocityNoise
from filters.particle import ParticleFilter, ParticleFilterConfig
from filters.trackers import GridTracker
from rho_track import statefile
from rho_track._logger import logger
from rho_track.io_utils import atomic_write_bytes
from rho_track.osm.raster import RasterGrid
from rho_track.pipeline.global_search import LockWatch, SearchConfig
from rho_track.pipeline.outputs import FrameOutputs
from rho_track.pipeline.relocalize import GpsHypothesis, RelocalizeConfig, Relocalizer
from rho_track.pipeline.sensors import SensorReader
from rho_track.pipeline.smoothing import FrameRecord
from sequences.visual_odometry import VisualOdometry, VoConfig, VoIncrement, _Prev

F64 = NDArray[np.float64]
STATE = "state.npz"
FRAMES = "frames.bin"
_LEN = 8  # bytes of a frame record's length


# the classes a resume state may hold: the estimator's, the filters', the visual odometry's
STATE_TYPES: tuple[type, ...] = (
    FrameOutputs, RasterGrid, FrameRecord, GpsHypothesis, Relocalizer, RelocalizeConfig,
    SensorReader, GpsMotion, GpsMotionConfig, GridFilter, GridFilterConfig, GridTracker,
    LikelihoodConfig, VolumeMode, OdometryNoise, SensorNoise, VelocityNoise, Estimate,
    ParticleFilter, ParticleFilterConfig, VisualOdometry, VoConfig, VoIncrement, _Prev,
    LockWatch, SearchConfig,
)  # fmt: skip


def resume_folder(out: str | os.PathLike[str]) -> Path:
    o = Path(out)
    return o.with_name(o.name + ".resume")


def fingerprint(log: str | os.PathLike[str], settings: dict[str, Any]) -> str:
    """The run a checkpoint belongs to: the input (path, size, time) and the settings."""
    p = Path(log)
    files = sorted(p.rglob("*")) if p.is_dir() else [p]
    stat = [
        (str(f.resolve()), f.stat().st_size, f.stat().st_mtime_ns) for f in files if f.is_file()
    ]
    text = json.dumps({"input": stat, "settings": settings}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


class ResumeState:
    """The ``<out>.resume`` folder of one run (module docstring)."""

    def __init__(self, out: str | os.PathLike[str], key: str, every: int) -> None:
        self.folder = resume_folder(out)
        self.key = key
        self.every = every
        self.replay: list[FrameOutputs] = []
        self.saved: dict[str, Any] | None = None
        self._frames: BinaryIO | None = None
        self._count = 0

    def load(self) -> dict[str, Any] | None:
        """The saved state of this run, with ``replay`` filled; None to start afresh."""
        try:
            data = (self.folder / STATE).read_bytes()
        except OSError:
            return None
        try:
            state = statefile.loads(data, STATE_TYPES)
        except statefile.StateFileError as e:
            logger.warning("%s: refused its checkpoint (%s); starting afresh", self.folder, e)
            return None
        if not isinstance(state, dict) or state.get("key") != self.key:
            logger.info("%s: a checkpoint of another run; starting afresh", self.folder)
            return None
        replay: list[FrameOutputs] = []
        try:
            with open(self.folder / FRAMES, "rb") as f:
                end = int(state["frames_bytes"])
                while f.tell() < end:
                    n = int.from_bytes(f.read(_LEN), "little")
                    o = statefile.loads(f.read(n), STATE_TYPES)
                    if not isinstance(o, FrameOutputs):
                        raise statefile.StateFileError("a frame record of another kind")
                    replay.append(o)
        except (OSError, KeyError, TypeError, ValueError, statefile.StateFileError) as e:
            logger.warning("%s: refused its frames (%s); starting afresh", self.folder, e)
            return None
        if len(replay) != state.get("frames"):
            return None
        self.replay, self.saved = replay, state
        return state

    def open(self) -> None:
        """Start appending: after the replayed frames, or from nothing."""
        self.folder.mkdir(parents=True, exist_ok=True)
        f = open(self.folder / FRAMES, "ab" if self.saved else "wb")
        if self.saved:
            f.truncate(self.saved["frames_bytes"])  # frames written after the checkpoint
            f.seek(self.saved["frames_bytes"])
        self._frames = f
        self._count = len(self.replay)

    def append(self, outputs: FrameOutputs) -> None:
        assert self._frames is not None
        data = statefile.dumps(outputs, STATE_TYPES)
        self._frames.write(len(data).to_bytes(_LEN, "little") + data)
        self._count += 1

    def due(self) -> bool:
        return self.every > 0 and self._count % self.every == 0

    def save(self, state: dict[str, Any]) -> None:
        """A checkpoint after the frames appended so far."""
        assert self._frames is not None
        self._frames.flush()
        os.fsync(self._frames.fileno())
        blob = {
            **state,
            "key": self.key,
            "frames": self._count,
            "frames_bytes": self._frames.tell(),
        }
        try:
            data = statefile.dumps(blob, STATE_TYPES)
        except TypeError as e:  # a class missing from STATE_TYPES: a bug, not the user's
            logger.warning(
                "%s: cannot checkpoint this run (%s); it goes on without", self.folder, e
            )
            self.every = 0
            return
        atomic_write_bytes(self.folder / STATE, data)

    def close(self, done: bool) -> None:
        if self._frames is not None:
            self._frames.close()
            self._frames = None
        if done:
            shutil.rmtree(self.folder, ignore_errors=True)
