"""Synthetic sequences from real OSM: world, renderer, trajectories, noise, datasets.

Stages, one module each: ``world`` (rasters and drawing), ``osm_world`` (the world of an
OSM extract), ``objects`` (trees, posts, clutter), ``textures``, ``render`` (panoramas with
depth), ``trajectory`` (road-graph walks), ``noise`` (GPS and odometry), ``sequence``
(scenes, Frames, logs), ``dataset`` (training datasets). See docs/SYNTHETIC_DATA.md.
"""

from sequences.noise import GpsNoise, OdomNoiseModel
from sequences.synth.dataset import DatasetConfig, build_dataset
from sequences.synth.dataset_reader import SynthDataset
from sequences.synth.osm_world import build_world
from sequences.synth.render import Appearance, Panorama, render_panorama, sample_appearance
from sequences.synth.sequence import SynthConfig, SynthScene, frames, plan_sequence, write_synth_log
from sequences.synth.trajectory import RoadGraph, Trajectory, TrajectoryConfig, sample_trajectory
from sequences.synth.world import World, empty_world
from sequences.synth.world_config import WorldConfig

__all__ = [
    "Appearance",
    "DatasetConfig",
    "GpsNoise",
    "OdomNoiseModel",
    "Panorama",
    "RoadGraph",
    "SynthConfig",
    "SynthDataset",
    "SynthScene",
    "Trajectory",
    "TrajectoryConfig",
    "World",
    "WorldConfig",
    "build_dataset",
    "build_world",
    "empty_world",
    "frames",
    "plan_sequence",
    "render_panorama",
    "sample_appearance",
    "sample_trajectory",
    "write_synth_log",
]
