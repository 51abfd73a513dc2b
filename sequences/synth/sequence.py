"""Synthetic sequences: a scene (map + world + road graphs), sequence plans, Frames, logs.

Seeding: everything derives from one integer ``seed`` through ``numpy.random.SeedSequence``
entropy lists, so each stream is independent and reproducible on its own:
``[seed, 0]`` builds the world, ``[seed, 1, i]`` plans sequence ``i`` (travel mode, trajectory,
appearance, GPS and odometry noise), ``[seed, 2, i, k]`` is frame ``k``'s sensor noise and
``[seed, 3, i, k, v]`` its variation ``v``. Same seed, same bytes.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from rho_track.config import check
from rho_track.errors import ConfigError
from rho_track.osm.map import OsmMap, load_map
from sequences import variations
from sequences.frame import CameraInfo, Frame, GpsFix, SequenceMeta
from sequences.noise import (
    GpsDraw,
    GpsNoise,
    OdomDraw,
    OdomNoiseModel,
    gps_errors,
    noise_metadata,
    odometry,
)
from sequences.synth.osm_world import build_world
from sequences.synth.render import (
    DEFAULT_HEIGHT,
    DEFAULT_MAX_DISTANCE_M,
    DEFAULT_WIDTH,
    Appearance,
    Panorama,
    PinholeCamera,
    render_panorama,
    render_pinhole,
    sample_appearance,
)
from sequences.synth.trajectory import (
    RoadGraph,
    Trajectory,
    TrajectoryConfig,
    pick_travel_mode,
    sample_trajectory,
)
from sequences.synth.world import World
from sequences.synth.world_config import WorldConfig

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class SynthConfig:
    """Everything that shapes a synthetic sequence except the map and the seed; ``pinhole``:
    the sequence of a pinhole camera (a dashcam, a phone) instead of panoramas of
    ``width`` x ``height``."""

    width: int = DEFAULT_WIDTH
    height: int = DEFAULT_HEIGHT
    max_distance_m: float = DEFAULT_MAX_DISTANCE_M
    world: WorldConfig = field(default_factory=WorldConfig)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    gps: GpsNoise = field(default_factory=GpsNoise)
    odom: OdomNoiseModel = field(default_factory=OdomNoiseModel)
    pinhole: PinholeCamera | None = None

    def __post_init__(self) -> None:
        # the panorama sizes ``rho-track synth`` renders; the nested configs check themselves
        check(self, positive=("max_distance_m",), at_least={"width": 16, "height": 8})


def rng_for(*key: int) -> np.random.Generator:
    """The Generator of one seeded stream (see the module docstring)."""
    return np.random.default_rng(np.random.SeedSequence([int(k) for k in key]))


@dataclass
class SynthScene:
    """A map, its world and its road graphs, built once for many sequences."""

    map: OsmMap
    world: World
    seed: int
    config: SynthConfig
    graphs: dict[str, RoadGraph] = field(default_factory=dict)
    keep: Callable[[F64], NDArray[np.bool_]] | None = None

    @classmethod
    def build(
        cls, osm: str | os.PathLike[str] | OsmMap, seed: int = 0, config: SynthConfig | None = None
    ) -> SynthScene:
        """Load (if a path or bundled name) and build the world of ``osm``."""
        m = osm if isinstance(osm, OsmMap) else load_map(osm)
        cfg = config or SynthConfig()
        w = build_world(m, cfg.world, seed=int(rng_for(seed, 0).integers(2**31)))
        return cls(m, w, seed, cfg)

    def graph(self, travel_mode: str) -> RoadGraph:
        if travel_mode not in self.graphs:
            self.graphs[travel_mode] = RoadGraph.from_map(
                self.map, travel_mode, self.world, self.keep
            )
        return self.graphs[travel_mode]

    def restricted(self, keep: Callable[[F64], NDArray[np.bool_]]) -> SynthScene:
        """The same world whose trajectories stay where ``keep(points)`` holds."""
        return SynthScene(self.map, self.world, self.seed, self.config, {}, keep)


@dataclass(frozen=True)
class SequencePlan:
    """One sequence before rendering: poses, sensors, appearance."""

    index: int
    trajectory: Trajectory
    appearance: Appearance
    gps: GpsDraw
    odom: OdomDraw

    @property
    def n_frames(self) -> int:
        return len(self.trajectory.poses)


def plan_sequence(scene: SynthScene, index: int, n_frames: int) -> SequencePlan:
    """Plan sequence ``index`` of ``scene`` (seeded by the scene's seed and the index)."""
    cfg = scene.config
    rng = rng_for(scene.seed, 1, index)
    travel_mode = pick_travel_mode(cfg.trajectory, rng)
    try:
        traj = sample_trajectory(
            scene.graph(travel_mode), n_frames, rng, cfg.trajectory, travel_mode, scene.world
        )
    except ConfigError as e:
        raise ConfigError(f"{scene.map.path}: {e} ({travel_mode} travel mode)") from None
    app = sample_appearance(rng)
    g = gps_errors(traj.timestamps_ns, cfg.gps, rng)
    o = odometry(traj.poses, cfg.odom, rng)
    return SequencePlan(index, traj, app, g, o)


def render_frame(scene: SynthScene, plan: SequencePlan, k: int) -> Panorama:
    """The clean panorama (or pinhole view) of frame ``k``, with its seeded sensor noise."""
    cfg = scene.config
    if cfg.pinhole is not None:
        return render_pinhole(
            scene.world,
            plan.trajectory.poses[k],
            plan.trajectory.camera_height_m,
            cfg.pinhole,
            plan.appearance,
            rng_for(scene.seed, 2, plan.index, k),
            cfg.max_distance_m,
        )
    return render_panorama(
        scene.world,
        plan.trajectory.poses[k],
        plan.trajectory.camera_height_m,
        plan.appearance,
        rng_for(scene.seed, 2, plan.index, k),
        cfg.width,
        cfg.height,
        cfg.max_distance_m,
    )


def apply_variation(
    scene: SynthScene, plan: SequencePlan, k: int, name: str, pano: Panorama
) -> NDArray[np.uint8]:
    """Variation ``name`` of frame ``k``'s panorama, seeded per frame and variation."""
    v_id = variations.NAMES.index(name) if name in variations.NAMES else 99
    rng = rng_for(scene.seed, 3, plan.index, k, v_id)
    return variations.apply(name, pano.image, rng, pano.depth)


def sequence_meta(scene: SynthScene, plan: SequencePlan, variation: str, name: str) -> SequenceMeta:
    fr = scene.map.frame
    tr = plan.trajectory
    synth = {
        "map": str(scene.map.path.name),
        "seed": scene.seed,
        "sequence": plan.index,
        "variation": variation,
        "travel_mode": tr.travel_mode,
        "speed_mps": tr.speed_mps,
        "spacing_m": tr.spacing_m,
        "width": scene.config.width,
        "height": scene.config.height,
        "appearance": asdict(plan.appearance),
        "world": {k: int(v) for k, v in sorted(scene.world.stats.items())},
    }
    if scene.config.pinhole is not None:
        synth["pinhole"] = asdict(scene.config.pinhole)
    return SequenceMeta(
        origin_lat=fr.origin_lat,
        origin_lon=fr.origin_lon,
        camera_model="pinhole" if scene.config.pinhole else "equirectangular",
        camera_height_m=tr.camera_height_m,
        source="synthetic",
        name=name,
        extra={
            "noise": noise_metadata(scene.config.gps, scene.config.odom, plan.gps, plan.odom),
            "synth": json.dumps(synth, sort_keys=True),
        },
    )


def make_frame(scene: SynthScene, plan: SequencePlan, k: int, variation: str = "clean") -> Frame:
    """Frame ``k`` of a plan (panorama in ``variation``, GPS fix, odometry, ground truth)."""
    cfg = scene.config
    p = cfg.pinhole
    cam = (
        CameraInfo("pinhole", p.width, p.height, p.K, tuple(p.D))
        if p is not None
        else CameraInfo("equirectangular", cfg.width, cfg.height)
    )
    tr = plan.trajectory
    pano = render_frame(scene, plan, k)
    img = pano.image if variation == "clean" else apply_variation(scene, plan, k, variation, pano)
    t = int(tr.timestamps_ns[k])
    gxy = tr.poses[k, :2] + plan.gps.errors[k]
    lat, lon, alt = scene.map.frame.from_enu(gxy[0], gxy[1], 0.0)
    fix = GpsFix(
        t,
        float(lat),
        float(lon),
        float(alt),
        (float(gxy[0]), float(gxy[1])),
        plan.gps.covariance_enu.copy(),
    )
    return Frame(
        index=k,
        timestamp_ns=t,
        image=img,
        camera=cam,
        gps=fix,
        odom=plan.odom.poses[k].copy(),
        ground_truth=tr.poses[k].copy(),
        extra={"gps_outlier": bool(plan.gps.outlier[k])},
    )


def frames(scene: SynthScene, plan: SequencePlan, variation: str = "clean") -> Iterator[Frame]:
    """Render the Frames of a plan (panorama, GPS fix, odometry, ground truth)."""
    variations.get(variation)  # fail early on an unknown name
    for k in range(plan.n_frames):
        yield make_frame(scene, plan, k, variation)


def write_synth_log(
    osm: str | os.PathLike[str] | OsmMap,
    out: str | os.PathLike[str],
    n_frames: int = 100,
    seed: int = 0,
    variation: str = "clean",
    config: SynthConfig | None = None,
    progress: Callable[[int], None] | None = None,
) -> Path:
    """Render one synthetic sequence of ``n_frames`` from ``osm`` and write it as an MCAP
    log (docs/ARCHITECTURE.md, Sequence logs, with /ground_truth/pose); returns the path written."""
    from sequences import LogWriter

    variations.get(variation)
    scene = SynthScene.build(osm, seed, config)
    plan = plan_sequence(scene, 0, n_frames)
    name = f"synth-{Path(scene.map.path).name.split('.')[0]}-s{seed}-{variation}"
    meta = sequence_meta(scene, plan, variation, name)
    with LogWriter(out, meta) as w:
        for f in frames(scene, plan, variation):
            w.write(f)
            if progress is not None:
                progress(1)
    return Path(out)
