"""``rho_track.pipeline.global_search``: the whole-map search without GPS.

Synthetic likelihoods on a large map check the filter's logic (two look-alike places stay
two hypotheses until a frame tells them apart; the prior keeps the belief out of
buildings); a planted template checks the coarse matching; a rendered walk without GPS
checks the whole chain with the shipped model."""

from __future__ import annotations

import logging
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from filters.likelihood import cell_poses
from rho_track.config import override
from rho_track.errors import ConfigError
from rho_track.geo import compose, yaw_difference
from rho_track.osm.classes import AREAS, WAYS
from rho_track.osm.raster import RasterGrid
from rho_track.pipeline.global_search import (
    GlobalSearch,
    LockWatch,
    MapFeatures,
    SearchConfig,
    walkable_prior,
)
from rho_track.pipeline.localize import LocalizeConfig, localize
from rho_track.pipeline.report_metrics import lock_summary
from rho_track.pipeline.results import read_result
from rho_track.pipeline.sequential import SequentialConfig
from rho_track.pipeline.tiles import TileConfig
from sequences import open_log
from sequences.synth import write_synth_log
from tests.conftest import rewrite, shift_gps

K = 16


def _search(h: int = 400, w: int = 600, prior: np.ndarray | None = None, **cfg) -> GlobalSearch:
    """A search over an ``h`` x ``w`` map of 2 m cells (0.8 x 1.2 km by default)."""
    grid = RasterGrid(0.0, 0.0, 2.0, w, h)
    lp = np.zeros((h, w)) if prior is None else prior
    feats = MapFeatures(torch.zeros(1, 8, h, w), grid, lp)
    conf = SearchConfig(num_rotations=K, **cfg)
    return GlobalSearch(feats, None, 1.0, conf)  # type: ignore[arg-type]


def _peaks(s: GlobalSearch, poses: list[np.ndarray], heights: list[float]) -> np.ndarray:
    """A log-likelihood ``[K, H, W]``: a Gaussian bump (4 m, 20 deg) of ``heights`` nats
    at each of ``poses``, 0 elsewhere."""
    g = s.feats.grid
    cells = cell_poses(g, K)
    ll = np.zeros(cells.shape[:3])
    for p, a in zip(poses, heights, strict=True):
        d2 = ((cells[..., :2] - p[:2]) ** 2).sum(-1) / 4.0**2
        dy = yaw_difference(cells[..., 2], p[2]) / 20.0
        ll = np.maximum(ll, a * np.exp(-0.5 * (d2 + dy**2)))
    return ll


def test_two_look_alike_places_stay_searching_until_a_frame_separates_them() -> None:
    """Two places 600 m apart explain frames 0-5 equally: the search keeps both (each
    about half the belief) and says ``searching``; from frame 6 on only the first explains
    the images, and the search localizes there, within a few frames."""
    s = _search()
    a = np.array([300.0, -200.0, 90.0])
    b = np.array([900.0, -500.0, 90.0])
    step = np.array([4.0, 0.0, 0.0])  # 4 m forward per frame, odometry given
    states, masses = [], []
    for i in range(12):
        if i:
            a, b = compose(a, step), compose(b, step)
        ll = _peaks(s, [a, b], [6.0, 6.0 if i < 6 else 0.0])
        s.log_likelihood = lambda enc, t=None, ll=ll: ll  # type: ignore[method-assign]
        est = s.step(object(), step if i else None, 1.0)  # type: ignore[arg-type]
        states.append(s.localized)
        _, m = s.mode()
        masses.append(m)
        if i == 5:
            prob = np.exp(s.filter.log_belief).sum(0)
            ga, gb = (np.round(s.feats.grid.world_to_pixel(p[:2])).astype(int) for p in (a, b))
            near_a = prob[ga[1] - 3 : ga[1] + 4, ga[0] - 3 : ga[0] + 4].sum()
            near_b = prob[gb[1] - 3 : gb[1] + 4, gb[0] - 3 : gb[0] + 4].sum()
            assert 0.35 < near_a < 0.65 and 0.35 < near_b < 0.65, (near_a, near_b)
            assert np.sqrt(est.covariance[0, 0]) > 100.0  # the spread, not a point
    assert not any(states[:6]), states
    first = states.index(True)
    assert first <= 11, states
    assert all(states[first:])
    assert np.hypot(*(est.pose[:2] - a[:2])) < 3.0
    assert abs(yaw_difference(est.pose[2], a[2])) < 15.0


def test_a_search_favoured_near_a_lost_filter_relocks_there_first() -> None:
    """After a lost lock the search starts with half its belief within 100 m of the lost
    filter (``favour``): exactly half of the mass lands in that disc, the rest keeps its
    shape. Two look-alike places 600 m apart then explain every frame equally: the
    favoured search localizes on the one near the lost filter within lock_frames + 2 frames;
    the uniform one stays ``searching``, both places alive."""
    a = np.array([300.0, -200.0, 90.0])
    b = np.array([900.0, -500.0, 90.0])
    step = np.array([4.0, 0.0, 0.0])
    favoured, uniform = _search(), _search()
    favoured.favour(a[:2] + np.array([30.0, 20.0]), 100.0, 0.5)
    g = favoured.feats.grid
    xs = g.x0 + np.arange(g.width) * g.resolution
    ys = g.y0 - np.arange(g.height) * g.resolution
    disc = (xs[None] - a[0] - 30.0) ** 2 + (ys[:, None] - a[1] - 20.0) ** 2 <= 100.0**2
    pos = np.exp(favoured.filter.log_belief).sum(0)
    assert pos[disc].sum() == pytest.approx(0.5, abs=1e-9)
    inside, outside = pos[disc], pos[~disc]
    assert np.ptp(inside) < 1e-12 and np.ptp(outside) < 1e-12  # uniform within each part
    states: dict[str, list[bool]] = {"favoured": [], "uniform": []}
    for i in range(10):
        if i:
            a, b = compose(a, step), compose(b, step)
        for name, s in (("favoured", favoured), ("uniform", uniform)):
            ll = _peaks(s, [a, b], [6.0, 6.0])
            s.log_likelihood = lambda enc, t=None, ll=ll: ll  # type: ignore[method-assign]
            est = s.step(object(), step if i else None, 1.0)  # type: ignore[arg-type]
            states[name].append(s.localized)
            if name == "favoured" and s.localized:
                assert np.hypot(*(est.pose[:2] - a[:2])) < 3.0
    # the mode holds 95 % within 8 m from the second frame on, then lock_frames in a row
    assert states["favoured"].index(True) <= favoured.config.lock_frames + 1, states
    assert all(states["favoured"][states["favoured"].index(True) :]), states
    assert not any(states["uniform"]), states
    unchanged = _search()
    unchanged.favour(a[:2], 100.0, 0.0)  # a share of 0: the belief as it was
    np.testing.assert_array_equal(unchanged.filter.log_belief, _search().filter.log_belief)


@pytest.mark.parametrize("kind", ["particle", "grid"])
def test_the_filter_starts_with_the_heading_of_the_search(kind: str) -> None:
    """At the lock the filter starts from poses drawn from the search's mode
    (``mode_poses``): within its radius, with its heading. On a straight street whose
    frame prefers the heading 180 deg away (3x), the filter so started keeps the search's
    heading; started as from a GPS fix (the mode's mean, uniform headings) it turns
    around (``bench_global``: walk204 without odometry)."""
    from filters import ParticleFilter, ParticleFilterConfig, simulate
    from filters.likelihood import VolumeLikelihood
    from filters.trackers import GridTracker
    from rho_track.geo import yaw_error

    s = _search()
    a = np.array([300.0, -200.0, 90.0])
    step = np.array([4.0, 0.0, 0.0])
    for i in range(8):
        a = compose(a, step) if i else a
        ll = _peaks(s, [a], [6.0])
        s.log_likelihood = lambda enc, t=None, ll=ll: ll  # type: ignore[method-assign]
        s.step(object(), step if i else None, 1.0)  # type: ignore[arg-type]
    assert s.localized
    poses = s.mode_poses(4000, np.random.default_rng(0))
    assert np.hypot(*(poses[:, :2] - a[:2]).T).max() <= s.config.lock_radius_m + 2.0
    assert np.percentile(yaw_error(poses[:, 2], a[2]), 95) < 25.0
    grid = simulate.tile_grid(a[:2], 32.0)
    street = [
        simulate.Blob((a[0], a[1], 90.0), 2.0, 10.0),
        simulate.Blob((a[0], a[1], 270.0), 2.0, 10.0, 3.0),
    ]
    lik = VolumeLikelihood(simulate.blob_volume(grid, 32, street), grid)

    def started(**prior: object) -> float:
        tr = (ParticleFilter(ParticleFilterConfig(num_particles=2000), np.random.default_rng(1))
              if kind == "particle" else GridTracker())  # fmt: skip
        tr.initialize(lik, **prior)  # type: ignore[arg-type]
        return float(yaw_error(tr.update(lik, None, None).pose[2], a[2]))

    assert started(gps_xy=None, gps_cov=None, poses=poses) < 15.0
    est, _ = s.mode()
    assert started(gps_xy=est.pose[:2], gps_cov=est.covariance[:2, :2]) > 165.0
    # the default start: that prior and the volume, weighed by the mode's heading (20 %
    # of it uniform), keeps the search's heading too
    heading = s.mode_heading(0.2)
    assert heading.shape == (K,) and heading.sum() == pytest.approx(1.0)
    assert heading.min() >= 0.2 / K - 1e-12
    kept = started(gps_xy=est.pose[:2], gps_cov=est.covariance[:2, :2], heading_prior=heading)
    assert kept < 15.0


def test_a_search_area_keeps_only_its_own_place() -> None:
    """The two look-alike places of the test above, the search confined to a box around the
    first (``MapFeatures.window``): the belief is the box's cells alone, none outside the
    box, and it localizes on the first place after ``lock_frames`` frames instead of
    waiting for a frame that separates them. A box off the map is a ValueError."""
    full = _search()
    a = np.array([300.0, -200.0, 90.0])
    b = np.array([900.0, -500.0, 90.0])
    box = (250.0, -260.0, 380.0, -150.0)
    feats = full.feats.window(box, reach_m=16.0)
    g = feats.grid
    assert g.width * g.height < full.feats.grid.width * full.feats.grid.height / 20
    x0, y0, x1, y1 = g.extent
    assert (
        x0 <= box[0] - 14.0 and x1 >= box[2] + 14.0 and y0 <= box[1] - 14.0 and y1 >= box[3] + 14.0
    )
    s = GlobalSearch(feats, None, 1.0, SearchConfig(num_rotations=K))  # type: ignore[arg-type]
    step = np.array([4.0, 0.0, 0.0])
    inside = np.isfinite(feats.log_prior)
    states, whole = [], []
    for i in range(10):
        if i:
            a, b = compose(a, step), compose(b, step)
        for search, out in ((s, states), (full, whole)):
            ll = _peaks(search, [a, b], [6.0, 6.0])  # b is off the box: it cannot compete
            search.log_likelihood = lambda enc, t=None, ll=ll: ll  # type: ignore[method-assign]
            est = search.step(object(), step if i else None, 1.0)  # type: ignore[arg-type]
            out.append(search.localized)
        assert np.exp(s.filter.log_belief).sum(0)[~inside].sum() == 0.0
    assert not any(whole), whole  # the whole map: two places, still searching
    first = states.index(True)
    assert 5 <= first <= 7 and all(states[first:]), states  # lock_frames = 5 in a row
    est = s.mode()[0]
    assert np.hypot(*(est.pose[:2] - a[:2])) < 3.0
    with pytest.raises(ValueError, match="outside the map"):
        full.feats.window((5000.0, 0.0, 5100.0, 100.0), reach_m=16.0)
    with pytest.raises(ConfigError, match="x0 < x1"):
        SearchConfig(area=(10.0, 0.0, 5.0, 20.0))
    assert SearchConfig(hint_radius_m=50.0).area_for((10.0, 20.0)) == (-40.0, -30.0, 60.0, 70.0)
    assert SearchConfig(area=box).area_for((10.0, 20.0)) == box  # the area wins


def test_visual_odometry_without_a_scale_gives_direction_and_turn() -> None:
    """A camera turning 8 deg and moving 3 m per 2 s frame; its increments reach the
    search as VO without a scale does (1 m long, the right direction and turn), the images
    as weak bumps (2 nats) at the truth and, for three frames, at a distractor 300 m
    away. Taken as metres (as ``delta``) the increments lag the camera by 2 m a frame and
    the belief spreads; as ``unscaled`` the search moves at its walking speed along VO's
    direction and its mode follows the camera."""
    truth = [np.array([300.0, -300.0, 0.0])]
    inc = np.array([3.0, 0.0, 8.0])
    for _ in range(11):
        truth.append(compose(truth[-1], inc))
    off = np.array([300.0, 0.0, 0.0])
    errs = {}
    for scaled in (False, True):
        s = _search()
        for i, p in enumerate(truth):
            ll = _peaks(s, [p, p + off], [2.0, 2.0 if i < 3 else 0.0])
            s.log_likelihood = lambda enc, t=None, ll=ll: ll  # type: ignore[method-assign]
            unit = np.array([1.0, 0.0, 8.0]) if i else None  # VO: direction and turn only
            if scaled:
                s.step(object(), unit, 2.0)  # type: ignore[arg-type]
            else:
                s.step(object(), None, 2.0, unscaled=unit)  # type: ignore[arg-type]
        est, mass = s.mode()
        errs[scaled] = (float(np.hypot(*(est.pose[:2] - truth[-1][:2]))), mass)
    (e_dir, m_dir), (e_m, m_m) = errs[False], errs[True]
    assert e_dir < 2.0 and m_dir > 0.9, errs  # one mode, on the camera
    assert e_m > 5.0 and m_m < 0.5, errs  # 1 m steps as metres: spread out, behind it


@pytest.mark.parametrize(
    ("answers", "lock"),
    [
        ([True] * 10, 5),  # every frame agrees: the lock of the coarse belief alone
        ([False] * 10, None),  # the fine matching never agrees: searching to the end
        ([True, False, True, False, True, False, True, False, False, False], 5),  # 3 of 5
        ([False, True, False, False, True, False, False, True, False, False], None),  # 2 of 5
    ],
)
def test_the_lock_waits_for_the_fine_matching_to_agree(answers: list[bool], lock) -> None:
    """One place explains every frame (the coarse belief holds 95 % of it from the second
    frame on); the search localizes only when the fine check agreed in at least 3 of the 5
    frames of the run (``verify_share`` 0.6 of ``lock_frames`` 5), and asks it about the
    mode it would lock on, on every frame of the run."""
    a = np.array([300.0, -200.0, 90.0])
    asked: list[np.ndarray] = []
    it = iter(answers)

    def check(enc, est) -> bool:
        asked.append(est.pose)
        return next(it)

    s = _search()
    s.check = check
    step = np.array([4.0, 0.0, 0.0])
    states = []
    for i in range(len(answers)):
        if i:
            a = compose(a, step)
        ll = _peaks(s, [a], [12.0])
        s.log_likelihood = lambda enc, t=None, ll=ll: ll  # type: ignore[method-assign]
        s.step(object(), step if i else None, 1.0)  # type: ignore[arg-type]
        states.append(s.localized)
    assert len(asked) == len(answers) - 1  # every frame but the first (mass below 95 %)
    assert (states.index(True) if any(states) else None) == lock, states
    assert np.hypot(*(asked[-1][:2] - a[:2])) < 3.0  # about the mode it would lock on


def test_hypotheses_never_start_or_stay_inside_buildings() -> None:
    """A raster with a building block beside a road: the prior is -inf in the block's
    interior and 0 along the road; after frames of a random walk (no odometry) and flat
    likelihoods no belief leaks into the building."""
    canvas = np.zeros((3, 200, 200), np.uint8)
    canvas[0, 40:160, 100:180] = AREAS.index("building") + 1
    canvas[1, 100, :] = WAYS.index("road") + 1
    lp = walkable_prior(canvas, 0.5, 4, 6.0, 1e-3)
    assert lp.shape == (50, 50)
    assert np.all(np.isneginf(lp[12:38, 27:43]))  # inside the building
    assert np.all(lp[25, :20] == 0.0)  # on the road, off the building
    s = _search(50, 50, prior=lp)
    s.log_likelihood = lambda enc, t=None: np.zeros((K, 50, 50))  # type: ignore[method-assign]
    for _ in range(4):
        s.step(object(), None, 2.0)  # type: ignore[arg-type]
        prob = np.exp(s.filter.log_belief).sum(0)
        assert prob[np.isneginf(lp)].sum() == 0.0
        assert prob[lp == 0.0].sum() > 0.99


@pytest.mark.parametrize(("pool", "k"), [(1, 0), (1, 4), (2, 0), (2, 12)])
def test_the_coarse_match_finds_a_planted_place_anywhere(pool: int, k: int) -> None:
    """Map features with the frame's BEV planted at a random place and heading (yaw bin
    ``k``; a quarter turn is an exact rot90): the coarse log-likelihood peaks there."""
    rng = np.random.default_rng(pool * 10 + k)
    h, w, r = 90, 120, 8
    fmap = torch.from_numpy(rng.normal(size=(1, 4, h, w))).float()
    v0, u0 = int(rng.integers(r + 2, h - r - 2)), int(rng.integers(r + 2, w - r - 2))
    crop = fmap[0, :, v0 - r : v0 + r + 1, u0 - r : u0 + r + 1]
    # the camera heading k * 360 / K sees the map turned by that much: east up for 90 deg
    bev = torch.rot90(crop, k * 4 // K, dims=(-2, -1))
    valid = torch.ones(1, 2 * r + 1, 2 * r + 1, dtype=torch.bool)
    enc = SimpleNamespace(templates=SimpleNamespace(merged=bev[None], merged_valid=valid))
    model = SimpleNamespace(radius=r, log_temperature=torch.tensor(0.0))
    pooled = torch.nn.functional.avg_pool2d(fmap, pool)
    grid = RasterGrid(0.0, 0.0, 0.5 * pool, pooled.shape[-1], pooled.shape[-2])
    feats = MapFeatures(pooled, grid, np.zeros(pooled.shape[-2:]))
    s = GlobalSearch(feats, model, 1.0, SearchConfig(pool=pool, num_rotations=K))  # type: ignore[arg-type]
    ll = s.log_likelihood(enc)  # type: ignore[arg-type]
    kb, vb, ub = np.unravel_index(int(np.argmax(ll)), ll.shape)
    assert abs(vb - v0 / pool) <= 1 and abs(ub - u0 / pool) <= 1, ((vb, ub), (v0, u0))
    assert (kb - k) % K in (0, 1, K - 1), (kb, k)


@pytest.fixture(scope="module")
def feature_cache(tmp_path_factory: pytest.TempPathFactory) -> str:
    """One map-feature cache for the rendered tests of this module (bavaria_small's
    features are made once)."""
    return str(tmp_path_factory.mktemp("map_features"))


def test_a_rendered_walk_without_gps_is_found_on_the_map(
    tmp_path, checkpoint, feature_cache
) -> None:
    """30 frames of a rendered walk on a map the model never saw (bavaria_small), its GPS
    ignored: the search localizes within 10 frames and every frame from then on is within
    5 m of the truth (no frame reported localized far off); before it the track is the
    belief's spread (tens of metres)."""
    log = write_synth_log("bavaria_small", tmp_path / "walk.mcap", 30, seed=11)
    cfg = LocalizeConfig(cache_dir=feature_cache, tracking=SequentialConfig(use_gps=False))
    res = localize(log, "bavaria_small", tmp_path / "walk.rho.mcap", cfg, checkpoint)
    lock = res.counts["localized_at_frame"]
    assert lock <= 10 and res.counts["searching"] == lock and res.counts["gps_off"] == 30
    r = read_result(res.path)
    err = np.hypot(*(r.tracks["filtered"][:, :2] - r.truth[:, :2]).T)
    assert np.all(err[lock:] < 5.0), err
    assert np.median(err[lock:]) < 2.0
    sd = r.sigma_m("filtered")
    assert np.all(sd[: max(lock - 2, 1)] > 5.0), sd[:lock]  # searching: no confident point
    assert r.states == ["searching"] * lock + ["localized"] * (30 - lock)  # /rho/state
    rep = lock_summary(r)
    assert rep is not None and rep["time_to_localize_frames"] == lock
    assert rep["false_lock_frames"] == 0 and rep["PR@5m_localized"] == 100.0
    assert list(Path(feature_cache).glob("*.npy"))  # the map's features were cached


def test_a_gps_500_m_off_is_recovered_by_searching_first(
    tmp_path, checkpoint, feature_cache
) -> None:
    """The walk above with every GPS fix 500 m east of the camera (a wrong origin), run
    with ``search.always`` (``--search-area whole``): the search ignores the fixes until it
    localizes, then the filter's gate rejects them, and every localized frame is within 5 m
    of the truth."""
    log = write_synth_log("bavaria_small", tmp_path / "walk.mcap", 30, seed=11)
    meta = open_log(log, decode_images=False).meta
    off = rewrite(
        log, tmp_path / "off.mcap", shift_gps(0, 500.0, (meta.origin_lat, meta.origin_lon))
    )
    tracking = override(SequentialConfig(), {"search.always": True})
    cfg = LocalizeConfig(cache_dir=feature_cache, tracking=tracking)
    res = localize(off, "bavaria_small", tmp_path / "off.rho.mcap", cfg, checkpoint)
    lock = res.counts["localized_at_frame"]
    assert lock <= 10 and res.counts["searching"] == lock
    r = read_result(res.path)
    err = np.hypot(*(r.tracks["filtered"][:, :2] - r.truth[:, :2]).T)
    assert np.all(err[lock:] < 5.0), err
    assert res.counts["gps_gated"] >= 30 - lock - 1  # the wrong fixes never reached it


def test_fixes_all_off_the_map_are_searched(tmp_path, checkpoint, feature_cache, caplog) -> None:
    """Every fix 5 km east of a walk on bavaria_small, off the map (a wrong origin): the
    map is searched instead of failing, the walk is localized, and the warnings say
    why."""
    log = write_synth_log("bavaria_small", tmp_path / "walk.mcap", 20, seed=11)
    meta = open_log(log, decode_images=False).meta
    far = rewrite(
        log, tmp_path / "far.mcap", shift_gps(0, 5000.0, (meta.origin_lat, meta.origin_lon))
    )
    cfg = LocalizeConfig(cache_dir=feature_cache)
    with caplog.at_level(logging.WARNING, logger="rho_track"):
        res = localize(far, "bavaria_small", tmp_path / "far.rho.mcap", cfg, checkpoint)
    lock = res.counts["localized_at_frame"]
    assert lock <= 10 and res.counts["gps_off_map"] == 20
    r = read_result(res.path)
    err = np.hypot(*(r.tracks["filtered"][:, :2] - r.truth[:, :2]).T)
    assert np.all(err[lock:] < 5.0), err
    assert "20 of 20 frame(s) have a GPS fix off the map" in caplog.text


def _searching_estimator(fake_map, matcher_seed: int, cfg: SequentialConfig):
    """A sequential estimator without GPS whose (fake) search peaks at each frame's truth,
    on particle filters of 2000 particles."""
    from filters import ParticleFilter, ParticleFilterConfig
    from rho_track.pipeline.sequential import SequentialEstimator
    from tests.pipeline.test_sequential_faults import FakeMatcher

    prng = np.random.default_rng(5)

    def searcher() -> GlobalSearch:
        s = _search(300, 300)
        s.feats.grid = RasterGrid(-200.0, 300.0, 2.0, 300, 300)
        s.filter.region = s.feats.grid
        s.log_likelihood = lambda enc, t=None: _peaks(s, [enc[:3]], [6.0])  # type: ignore[method-assign]
        return s

    def tracker() -> ParticleFilter:
        return ParticleFilter(ParticleFilterConfig(num_particles=2000), prng)

    return SequentialEstimator(
        fake_map, FakeMatcher(seed=matcher_seed), tracker(), cfg, tracker,
        np.random.default_rng(1), smooth_records=False, searcher=searcher,
    )  # fmt: skip


def _states_and_errors(seq, frames) -> tuple[list[str], list[float]]:
    """Each frame's state and filtered position error."""
    states, err = [], []
    for f in frames:
        r = seq.step(f)
        states.append(r.state)
        err.append(float(np.hypot(*(r.filtered.pose[:2] - f.ground_truth[:2]))))
    return states, err


def _kidnapped_walk(n: int = 60, at: int = 30) -> list:
    """Frames of a seeded walk without GPS whose camera is carried 150 m east at frame
    ``at`` while the odometry sees an ordinary step."""
    from filters import simulate
    from tests.pipeline.test_sequential_faults import _frames

    rng = np.random.default_rng(3)
    truth = simulate.trajectory(n, rng, step_m=1.5, turn_sd_deg=2.0)
    inc = simulate.drifting_odometry(truth, rng)
    truth[at:, 0] += 150.0
    return _frames(truth, inc, truth[:, :2], gps_ok=np.zeros(n, bool))


@pytest.mark.parametrize("veto_m", [0.0, 5.0])
def test_a_kidnapped_filter_searches_again_and_relocks(veto_m: float) -> None:
    """No GPS. A search (here a fake one: a peak at each frame's truth) localizes and the
    filter tracks on its own tiles; at frame 30 the camera is carried 150 m east while the
    odometry sees an ordinary step. The filter's evidence falls, it is found lost within a
    few frames, the state is ``searching`` again, and it relocks at the new place; with
    ``search.lost_veto_m`` too (the volume on the old tile peaks nowhere near the
    prediction, so nothing is forgiven)."""
    from tests.pipeline.test_sequential_faults import FakeMap

    frames = _kidnapped_walk()
    cfg = SequentialConfig(tiles=TileConfig(per_frame_half_size_m=32.0))
    cfg = override(cfg, {"search.lost_drop_nats": 3.0, "search.lost_veto_m": veto_m})
    seq = _searching_estimator(FakeMap(), 3, cfg)
    states, err = _states_and_errors(seq, frames)
    first = states.index("localized")
    assert first <= 8 and all(s == "localized" for s in states[first:30]), states
    assert max(err[first:30]) < 5.0, err
    again = states.index("searching", 30)
    assert again <= 36, states  # found lost within a few frames of the jump
    assert seq.counts["lost_lock"] == 1 and not seq.counts["lost_vetoed"]
    relock = states.index("localized", again)
    assert relock <= again + 8 and all(s == "localized" for s in states[relock:]), states
    assert max(err[relock:]) < 5.0, err[relock:]


def test_the_locked_filter_injects_at_most_its_cap() -> None:
    """The kidnapping above with ``search.inject_max_after_lock`` 0.01: each filter a lock
    starts (the first, and the one after the relock) replaces at most 1 % of its 2000
    particles by volume samples per frame, where the filter's own cap is 30 %; the
    kidnapped filter is still found lost by its evidence and relocks at the new place."""
    from tests.pipeline.test_sequential_faults import FakeMap

    frames = _kidnapped_walk()
    cfg = SequentialConfig(tiles=TileConfig(per_frame_half_size_m=32.0))
    cfg = override(cfg, {"search.lost_drop_nats": 3.0, "search.inject_max_after_lock": 0.01})
    seq = _searching_estimator(FakeMap(), 3, cfg)
    assert seq.tracker.config.inject_max == 0.3
    states, err, injected = [], [], []
    for f in frames:
        r = seq.step(f)
        states.append(r.state)
        err.append(float(np.hypot(*(r.filtered.pose[:2] - f.ground_truth[:2]))))
        if r.state == "localized" and seq.watch is not None:  # (not the frame found lost)
            assert seq.tracker.config.inject_max == 0.01
            injected.append(seq.tracker.injected)
    assert max(injected) <= 20 and seq.counts["lost_lock"] == 1, injected
    relock = states.index("localized", states.index("searching", 30))
    assert all(s == "localized" for s in states[relock:]) and max(err[relock:]) < 5.0, err


def _missed_turn_walk(n: int = 50, at: int = 30, turn_deg: float = 30.0) -> list:
    """Frames of a straight 1.5 m-a-step walk without GPS whose camera turns by
    ``turn_deg`` at each of frames ``at`` and ``at + 1`` while the odometry reports no
    turn (visual odometry that lost its pair in a sharp turn)."""
    from filters import simulate
    from tests.pipeline.test_sequential_faults import _frames

    inc = np.tile([1.5, 0.0, 0.0], (n - 1, 1))
    inc[at - 1 : at + 1, 2] = turn_deg
    truth = simulate.dead_reckoning(np.array([0.0, 0.0, 30.0]), inc)
    odom = inc.copy()
    odom[at - 1 : at + 1, 2] = 0.0
    return _frames(truth, odom, truth[:, :2], gps_ok=np.zeros(n, bool))


@pytest.mark.parametrize("veto_m", [5.0, 0.0])
def test_a_turn_the_odometry_missed_is_no_lost_lock(veto_m: float) -> None:
    """The camera turns 60 deg over two frames that the odometry sees as straight: the
    filter's prediction heads 30-60 deg off, its evidence falls and the watch (3 nats
    here) fires. With the veto (``search.lost_veto_m`` 5 m; off by default) the frame's own
    volume still peaks within 5 m of the prediction: the drop is forgiven, the filter
    recovers its heading from the volume and every frame after the lock stays localized
    within 2 m. Without it the lock is lost and the search starts again, the track tens
    of metres off while it searches (the kidnapping above is found lost with the veto
    on as well)."""
    from tests.pipeline.test_sequential_faults import FakeMap

    assert SearchConfig().lost_veto_m == 0.0
    cfg = SequentialConfig(tiles=TileConfig(per_frame_half_size_m=32.0))
    cfg = override(cfg, {"search.lost_drop_nats": 3.0, "search.lost_veto_m": veto_m})
    seq = _searching_estimator(FakeMap(), 3, cfg)
    states, err = _states_and_errors(seq, _missed_turn_walk())
    first = states.index("localized")
    assert first <= 8 and max(err[first:30]) < 2.0, err
    if veto_m:
        assert seq.counts["lost_lock"] == 0 and seq.counts["lost_vetoed"] >= 1, seq.counts
        assert all(s == "localized" for s in states[first:]), states
        assert max(err[first:]) < 2.0, err[30:]
    else:
        assert seq.counts["lost_lock"] == 1 and not seq.counts["lost_vetoed"], seq.counts
        again = states.index("searching", first)
        assert 30 <= again <= 34 and max(err[again : again + 3]) > 10.0, err[30:]


def _gps_free_walk(n: int = 25) -> tuple[list, SequentialConfig]:
    """Frames of a seeded 1.5 m-a-step walk with drifting odometry and no GPS, and the
    default sequential config on 32 m per-frame tiles."""
    from filters import simulate
    from tests.pipeline.test_sequential_faults import _frames

    rng = np.random.default_rng(3)
    truth = simulate.trajectory(n, rng, step_m=1.5, turn_sd_deg=2.0)
    frames = _frames(truth, simulate.drifting_odometry(truth, rng), truth[:, :2],
                     gps_ok=np.zeros(n, bool))  # fmt: skip
    return frames, SequentialConfig(tiles=TileConfig(per_frame_half_size_m=32.0))


@pytest.mark.parametrize(("check", "yaw_deg"), [(True, 45.0), (True, 1e-6), (False, 1e-6)])
def test_the_hand_off_needs_the_filter_to_agree_with_the_mode(check: bool, yaw_deg: float) -> None:
    """``search.handoff_check`` (on by default): the filter the lock starts must come out
    within the lock radius and ``handoff_yaw_deg`` of the mode. At 45 deg the fake
    search's mode (a peak at the truth) hands off and the track stays within 5 m; at
    1e-6 deg no first estimate agrees, so every frame after the mode's lock stays
    ``searching`` and each is counted as a refused hand-off, with a fresh filter each
    time; with the check off, 1e-6 deg hands off as 45 deg does."""
    from tests.pipeline.test_sequential_faults import FakeMap

    frames, cfg = _gps_free_walk()
    n = len(frames)
    assert cfg.search.handoff_check
    cfg = override(cfg, {"search.handoff_check": check, "search.handoff_yaw_deg": yaw_deg})
    seq = _searching_estimator(FakeMap(), 3, cfg)
    states, err = _states_and_errors(seq, frames)
    if yaw_deg > 1.0 or not check:
        first = states.index("localized")
        assert first <= 8 and all(s == "localized" for s in states[first:]), states
        assert max(err[first:]) < 5.0 and seq.counts["handoff_rejected"] == 0
    else:
        assert set(states) == {"searching"} and seq.counts["handoff_rejected"] >= n - 8
        assert not seq.tracker.initialized


@pytest.mark.parametrize("bound_m", [0.0, 50.0, 1e-6])
def test_a_spread_filter_after_the_lock_is_reported_searching(bound_m: float) -> None:
    """``search.settled_sd_m``: after the lock a frame is ``localized`` only while the
    filter's position spread is within the bound. Off (0) and at 50 m the fake search
    hands off and stays localized; at 1e-6 m no filter is that tight, so every frame
    after the lock is ``searching``, counted ``unsettled``, while the same filter tracks
    on (its estimates within 5 m of the truth as with the bound off)."""
    from tests.pipeline.test_sequential_faults import FakeMap

    frames, cfg = _gps_free_walk()
    n = len(frames)
    assert cfg.search.settled_sd_m == 4.0
    seq = _searching_estimator(FakeMap(), 3, override(cfg, {"search.settled_sd_m": bound_m}))
    states, err = _states_and_errors(seq, frames)
    lock = seq.counts["localized_at_frame"]
    assert lock <= 8 and seq.tracker.initialized and seq.watch is not None
    assert max(err[lock:]) < 5.0, err
    if bound_m == 0.0 or bound_m > 1.0:
        assert all(s == "localized" for s in states[lock:]) and not seq.counts["unsettled"]
    else:
        assert set(states) == {"searching"} and seq.counts["unsettled"] == n - lock


@pytest.mark.parametrize("astray", [5, 12, 40])
def test_the_lock_watch_finds_a_filter_astray_soon_after_its_lock(astray: int) -> None:
    """Evidence 0 nats after the lock, -10 from frame ``astray`` on (the filter left the
    camera): the watch (6 nats over 3 frames) fires once the recent mean is -10 * 2/3
    (its third bad frame: -20/3 < -6), also when that is within the 10 level frames; a
    level that never saw the drop stays high. Without the drop it never fires."""
    cfg = SearchConfig()
    assert (cfg.lost_drop_nats, cfg.lost_frames, cfg.level_frames) == (6.0, 3, 10)
    watch = LockWatch(cfg)
    fired = [watch.lost(0.0 if i < astray else -10.0) for i in range(astray + 6)]
    assert fired.index(True) == astray + 1, fired  # recent: [0, -10, -10]
    steady = LockWatch(cfg)
    rng = np.random.default_rng(0)
    assert not any(steady.lost(float(v)) for v in rng.normal(0.0, 1.5, 200))
    # half the scale of a panorama's nats: the same drop is twice the evidence
    assert LockWatch(cfg).lost(0.0) is False
    drops = [0.0] * 3 + [-4.0] * 3  # from the sixth frame on: level 0, recent -4
    half, full = LockWatch(cfg), LockWatch(cfg)
    assert [half.lost(v, 0.5) for v in drops] == [False] * 5 + [True]
    assert not any(full.lost(v, 1.0) for v in drops)


def test_the_lock_watch_is_not_fooled_by_a_change_of_temperature() -> None:
    """The same untempered evidence, 45 nats a frame, tempered by 2 for 8 frames (22.5)
    and by 3 after (15: visual odometry that gains its scale after the lock): no drop,
    though the tempered values fall by 7.5 (> 6). A real drop at the new temperature,
    45 -> 15 untempered (5 tempered), is found at its second frame: the recent mean (45, 15,
    15: 25) is 20 nats below the level, over 6 nats at temperature 3 (18)."""
    temps = [2.0] * 8 + [3.0] * 12
    steady = LockWatch(SearchConfig())
    assert not any(steady.lost(45.0 / t, 1.0, t) for t in temps)
    naive = LockWatch(SearchConfig())  # what the tempered values alone would say
    assert any(naive.lost(45.0 / t) for t in temps)
    astray = LockWatch(SearchConfig())
    untempered = [45.0] * 12 + [15.0] * 8
    fired = [astray.lost(u / t, 1.0, t) for u, t in zip(untempered, temps, strict=True)]
    assert fired.index(True) == 13, fired


def test_the_lock_watch_level_follows_the_track() -> None:
    """Evidence 10 nats a frame for 10 frames after the lock, 16 for 30 frames, then 5 (a
    filter drifting off its camera, as bench_global walk204 with visual odometry): the
    level is the 10 frames before the recent three, so the drop is found at its second
    frame (recent 16, 5, 5: 7.3 below 16); against the first frames after the lock (10)
    it would be at most 5 nats, under the 6 of lost_drop_nats."""
    seq = [10.0] * 10 + [16.0] * 30 + [5.0] * 10
    watch = LockWatch(SearchConfig())
    fired = [watch.lost(v) for v in seq]
    assert fired.index(True) == 41, fired
    at = LockWatch(SearchConfig())
    assert [at.lost(v) for v in seq[:42]][-1] and at.level == [16.0] * 10


def test_a_forgiven_drop_is_judged_afresh() -> None:
    """Evidence 0 nats for 10 frames, then -10: the watch fires at the drop's second
    frame (recent 0, -10, -10). Forgiven there (the frame's volume agreed with the
    filter), the recent frames are forgotten: a drop that goes on fires again once three
    new frames are in (-10 mean, 10 below the level of 0), one that ends never does."""
    watch, healed = LockWatch(SearchConfig()), LockWatch(SearchConfig())
    for w in (watch, healed):
        assert [w.lost(0.0) for _ in range(10)] == [False] * 10
        assert [w.lost(-10.0), w.lost(-10.0)] == [False, True]
        w.forgive()
        assert w.recent == []
    assert [watch.lost(-10.0) for _ in range(3)] == [False, False, True]
    assert not any(healed.lost(0.0) for _ in range(20))


def test_a_search_that_never_localizes_still_writes_its_track() -> None:
    """A log the search never localizes (flat evidence: a fake search over a featureless
    map) is no error: every frame is ``searching`` with the belief's spread, and counted
    as a frame with image evidence."""
    from filters import ParticleFilter, ParticleFilterConfig, simulate
    from rho_track.pipeline.sequential import SequentialEstimator
    from tests.pipeline.test_sequential_faults import FakeMap, FakeMatcher, _frames

    rng = np.random.default_rng(4)
    truth = simulate.trajectory(12, rng, step_m=1.5, turn_sd_deg=2.0)
    frames = _frames(truth, None, truth[:, :2], gps_ok=np.zeros(12, bool))

    def searcher() -> GlobalSearch:
        s = _search(100, 100)
        s.log_likelihood = lambda enc, t=None: np.zeros((K, 100, 100))  # type: ignore[method-assign]
        return s

    pf = ParticleFilter(ParticleFilterConfig(num_particles=500), np.random.default_rng(0))
    seq = SequentialEstimator(
        FakeMap(), FakeMatcher(), pf, SequentialConfig(), None,  # type: ignore[arg-type]
        smooth_records=False, searcher=searcher,
    )  # fmt: skip
    states = [seq.step(f).state for f in frames]
    assert states == ["searching"] * 12
    assert seq.counts["with_volume"] == 12 and seq.counts["searching"] == 12
    assert seq.smooth() is None  # nothing localized: nothing to smooth


def test_a_filter_that_leaves_the_map_searches_again_and_relocks() -> None:
    """No GPS; the map holds data only within 60 m of the walk. A (fake) search localizes;
    at frame 31 the odometry reports a 200 m step that the camera never took, and the
    filter follows it off the map, where it gets no volume and its evidence cannot fall:
    the watch finds it lost at its third frame off the map, the state is ``searching``
    again, and the search relocks on the camera. That is the watch alone; with the
    settled check (``search.settled_sd_m``, the default) the filter the false step spread
    out is reported searching from frame 31, its first frame off the map."""
    from filters import simulate
    from tests.pipeline.test_sequential_faults import FakeMap, _frames

    rng = np.random.default_rng(4)
    n = 50
    truth = simulate.trajectory(n, rng, step_m=1.5, turn_sd_deg=2.0)
    inc = simulate.drifting_odometry(truth, rng)
    inc[30, 0] += 200.0  # a forward step the camera never took (frame 30 to 31)
    frames = _frames(truth, inc, truth[:, :2], gps_ok=np.zeros(n, bool))

    def off_map(x: float, y: float) -> bool:
        return bool(np.min(np.hypot(truth[:, 0] - x, truth[:, 1] - y)) > 60.0)

    cfg = SequentialConfig(tiles=TileConfig(per_frame_half_size_m=32.0))
    seq = _searching_estimator(FakeMap(off_map), 4, override(cfg, {"search.settled_sd_m": 0.0}))
    states, err = _states_and_errors(seq, frames)
    first = states.index("localized")
    assert first <= 8 and max(err[first:30]) < 5.0, err
    again = states.index("searching", 30)
    assert again == 34, states  # frames 31, 32, 33 off the map, then the search
    assert seq.counts["filter_off_map"] == 3
    assert seq.counts["lost_lock"] == 1 and not seq.counts["lost_vetoed"]
    relock = states.index("localized", again)
    assert relock <= again + 8 and all(s == "localized" for s in states[relock:]), states
    assert max(err[relock:]) < 5.0, err[relock:]
    false_off = int(((np.array(states) == "localized") & (np.array(err) > 10.0)).sum())
    assert false_off <= 3  # false-lock frames: those off the map before the watch fires
    on = _searching_estimator(FakeMap(off_map), 4, cfg)  # the default: the settled check on
    states_on, err_on = _states_and_errors(on, frames)
    assert states_on.index("searching", 30) == 31 and on.counts["unsettled"] >= 2, states_on
    assert on.counts["lost_lock"] == 1 and states_on[-1] == "localized"
    false_on = int(((np.array(states_on) == "localized") & (np.array(err_on) > 10.0)).sum())
    assert false_on < false_off, (false_on, false_off)


def test_the_lock_watch_counts_frames_off_the_map_in_a_row() -> None:
    """Three frames off the map in a row: lost; a frame with a volume between resets the
    count; lost_drop_nats 0 turns it off as it turns off the evidence watch."""
    watch = LockWatch(SearchConfig())
    assert [watch.off_map(), watch.off_map()] == [False, False]
    watch.lost(0.0)
    assert [watch.off_map(), watch.off_map(), watch.off_map()] == [False, False, True]
    never = LockWatch(SearchConfig(lost_drop_nats=0.0))
    assert not any(never.off_map() for _ in range(10))
