"""Trajectories on the road graph: on road surfaces, within the configured ranges."""

from __future__ import annotations

import numpy as np
import pytest

from rho_track.geo import yaw_difference
from sequences.synth.sequence import plan_sequence
from sequences.synth.trajectory import RoadGraph, TrajectoryConfig, sample_trajectory
from sequences.synth.world import TRAVERSABLE


@pytest.mark.parametrize("travel_mode", ["drive", "walk"])
def test_trajectories_stay_on_road_surfaces(town_scene, travel_mode: str) -> None:
    w = town_scene.world
    graph = town_scene.graph(travel_mode)
    cfg = TrajectoryConfig()
    for seed in range(6):
        t = sample_trajectory(graph, 60, np.random.default_rng(seed), cfg, travel_mode, w)
        xy = t.poses[:, :2]
        assert np.isin(w.material_at(xy), TRAVERSABLE).all()
        assert (w.height_at(xy) < 0.3).all()
        # a frame every 2-5 m along the way (chords are shorter at corners), at 1-15 m/s
        assert cfg.spacing_m[0] <= t.spacing_m <= cfg.spacing_m[1]
        step = np.hypot(*np.diff(xy, axis=0).T)
        jit = 1.0 + cfg.spacing_jitter
        assert np.all(step < jit * t.spacing_m + 2 * cfg.lateral_step_m * 4)
        assert np.quantile(step, 0.9) > t.spacing_m / jit * 0.9
        lo, hi = cfg.drive_speed_mps if travel_mode == "drive" else cfg.walk_speed_mps
        assert lo <= t.speed_mps <= hi
        dt = np.diff(t.timestamps_ns) * 1e-9
        assert np.all(dt > 0)
        assert np.median(step / dt) == pytest.approx(t.speed_mps, rel=0.15)
        assert cfg.camera_height_m[0] <= t.camera_height_m <= cfg.camera_height_m[1]
        # heading along the motion, up to jitter and corner smoothing
        motion = np.degrees(np.arctan2(*np.diff(xy, axis=0).T))
        dev = np.abs(yaw_difference(t.poses[:-1, 2], motion))
        assert np.median(dev) < 6.0


def test_graph_is_the_street_grid(town_map) -> None:
    g = RoadGraph.from_map(town_map, "drive")
    assert len(g.edges) == 12  # 3 x 3 junctions, 2 edges per street, 6 streets
    assert len(set(g.component.tolist())) == 1
    assert abs(sum(e.length_m for e in g.edges) - 1200.0) < 1.0


def test_plans_are_seeded(town_scene) -> None:
    a = plan_sequence(town_scene, 3, 20)
    b = plan_sequence(town_scene, 3, 20)
    c = plan_sequence(town_scene, 4, 20)
    np.testing.assert_array_equal(a.trajectory.poses, b.trajectory.poses)
    np.testing.assert_array_equal(a.gps.errors, b.gps.errors)
    assert not np.array_equal(a.trajectory.poses, c.trajectory.poses)
