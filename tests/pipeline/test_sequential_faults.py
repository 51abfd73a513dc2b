"""The sequential layer under faults, on synthetic volumes with a known truth.

``rho_track.pipeline.sequential.SequentialEstimator`` runs as ``localize`` runs it (tiles,
the GPS gate, the GPS-tile hypothesis, the particle filter), with a stand-in for the model:
each frame's unnormalized log-score over poses is a blob at the truth (its centre jittered
per frame, the same on every tile of that frame) over a floor, optionally with a pull toward
the tile centre like the one the shipped model has (docs/ARCHITECTURE.md, "tile-centre
bias"). Volumes are that score log-normalized per tile, and the log-evidence is its
log-sum-exp, exactly the contract of ``VolumeMatcher.scored_volume``."""

from __future__ import annotations

from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from filters import ParticleFilterConfig, VolumeLikelihood, simulate
from filters.gps_motion import GpsMotionConfig
from filters.particle import ParticleFilter
from filters.trackers import GridTracker, make_tracker
from rho_track.config import override
from rho_track.errors import TileError
from rho_track.geo import between, yaw_difference
from rho_track.osm.map import Tile, map_tile
from rho_track.pipeline.sequential import SequentialConfig, SequentialEstimator
from rho_track.pipeline.tiles import TileConfig
from rho_track.pipeline.volumes import crop_volume
from sequences.frame import CameraInfo, Frame, GpsFix

K = 32
DT_NS = 500_000_000  # 2 frames/s
GPS_SD = 4.0


class FakeMap:
    """Every tile holds map data (except where ``empty(x, y)`` of the tile centre is true:
    no data, as off the map); the tile lattice of ``OsmMap.tile``."""

    path = "fake"

    def __init__(self, empty: Any = None) -> None:
        self.empty = empty

    def tile(self, x: float, y: float, half: float) -> Tile:
        g = simulate.tile_grid((x, y), half)
        fill = 0 if self.empty is not None and self.empty(x, y) else 1
        return Tile(np.full((3, g.height, g.width), fill, np.uint8), g, (float(x), float(y)))


@dataclass
class FakeMatcher:
    """A volume per (frame, tile): blob at the frame's truth + floor (+ tile-centre pull)."""

    centre_pull: float = 0.0  # nats per (8 m)^2 / 2 toward the tile centre
    border_band_m: float = 0.0  # poses this close to the tile border lose up to ...
    border_nats: float = 6.0  # ... this much (the shipped model's measured border band)
    blob_sd_m: float = 1.0
    blob_sd_deg: float = 8.0
    meas_sd_m: float = 0.3
    seed: int = 0

    def __post_init__(self) -> None:
        self.cfg = SimpleNamespace(tile_half_size_m=32.0)

    blind: frozenset[int] = frozenset()  # frames whose volume is noise (no blob at all)
    reverse: bool = False  # a second blob at the truth turned by 180 deg (a street that
    reverse_lead: dict[int, float] = field(default_factory=dict)  # looks alike both ways)
    along_sd_m: float = 12.0  # ... whose blob is this long along the street
    twin: tuple[float, float] | None = None  # the blob again this far away (a street that
    twin_lead: float = 0.0  # looks alike elsewhere), scoring this much higher
    flat_east_m: float | None = None  # tiles centred this far east of the camera are
    flat_level: float = 0.0  # featureless: this score everywhere (a brighter tile)

    def encode(self, frame: Frame) -> Any:
        rng = np.random.default_rng([self.seed, frame.index])
        gt = np.asarray(frame.ground_truth, np.float64)
        return np.array([*(gt[:2] + rng.normal(0, self.meas_sd_m, 2)), gt[2], frame.index])

    def evidence_scale(self, enc: Any) -> float:
        return 1.0  # panorama-like volumes (VolumeMatcher.evidence_scale)

    def temperature_of(self, enc: Any) -> float:
        return 1.0

    def scored_volume(self, enc: Any, tile: Tile) -> tuple[np.ndarray, float]:
        g = tile.grid
        xs = g.x0 + np.arange(g.width) * g.resolution
        ys = g.y0 - np.arange(g.height) * g.resolution
        yaws = np.arange(K) * 360.0 / K
        gx = -0.5 * ((xs - enc[0]) / self.blob_sd_m) ** 2
        gy = -0.5 * ((ys - enc[1]) / self.blob_sd_m) ** 2
        gk = -0.5 * (yaw_difference(yaws, enc[2]) / self.blob_sd_deg) ** 2
        score = np.logaddexp(gk[:, None, None] + gy[None, :, None] + gx[None, None, :] + 15.0, 0.0)
        if self.twin is not None:
            tx = -0.5 * ((xs - enc[0] - self.twin[0]) / self.blob_sd_m) ** 2
            ty = -0.5 * ((ys - enc[1] - self.twin[1]) / self.blob_sd_m) ** 2
            twin = gk[:, None, None] + ty[None, :, None] + tx[None, None, :] + 15.0
            score = np.logaddexp(score, twin + self.twin_lead)
        if self.reverse:  # a street: long along the heading, alike turned around, and the
            # reverse leading on reverse_lead's frames
            h = np.radians(enc[2])
            dx, dy = xs[None, :] - enc[0], ys[:, None] - enc[1]
            along, cross = dx * np.sin(h) + dy * np.cos(h), dx * np.cos(h) - dy * np.sin(h)
            street = -0.5 * (along / self.along_sd_m) ** 2 - 0.5 * (cross / self.blob_sd_m) ** 2
            gr = -0.5 * (yaw_difference(yaws, enc[2] + 180.0) / self.blob_sd_deg) ** 2
            lead = self.reverse_lead.get(int(enc[3]), 0.0)
            score = np.logaddexp(gk[:, None, None] + street[None] + 8.0, 0.0)
            score = np.logaddexp(score, gr[:, None, None] + street[None] + 8.0 + lead)
        if int(enc[3]) in self.blind:  # a few random bumps, the same on every tile
            score = np.zeros_like(score)
            rng = np.random.default_rng([self.seed, int(enc[3]), 1])
            centres = rng.uniform([-40, -40, 0], [40, 40, 360], (6, 3))
            for bx, by, byaw in centres + np.array([enc[0], enc[1], 0.0]):
                bump = -0.5 * (((xs - bx) / 2.0) ** 2)[None, None, :]
                bump = bump - 0.5 * (((ys - by) / 2.0) ** 2)[None, :, None]
                bump = bump - 0.5 * (yaw_difference(yaws, byaw) / 20.0)[:, None, None] ** 2
                score = np.logaddexp(score, bump + 2.0)
        cx, cy = tile.center_xy
        if self.flat_east_m is not None and cx - enc[0] > self.flat_east_m:
            score = np.full_like(score, self.flat_level)
        pull = ((xs - cx) ** 2)[None, None, :] + ((ys - cy) ** 2)[None, :, None]
        score = score - self.centre_pull * 0.5 * pull / 64.0
        if self.border_band_m > 0:
            half = 0.5 * (g.width - 1) * g.resolution
            dx = half - np.abs(xs - cx)[None, None, :]
            dy = half - np.abs(ys - cy)[None, :, None]
            ramp = np.clip(1.0 - np.minimum(dx, dy) / self.border_band_m, 0.0, 1.0)
            score = score - self.border_nats * ramp
        m = float(score.max())
        lse = m + float(np.log(np.exp(score - m).sum()))
        return (score - lse).astype(np.float32), lse


def _frames(
    truth: np.ndarray,
    odom_inc: np.ndarray | None,
    gps: np.ndarray,
    gps_ok: np.ndarray | None = None,
) -> list[Frame]:
    cam = CameraInfo("equirectangular", 64, 32)
    odom = None
    if odom_inc is not None:
        odom = simulate.dead_reckoning(np.zeros(3), odom_inc)
    out = []
    for k in range(len(truth)):
        t = 1_000_000_000 + k * DT_NS
        fix = None
        if gps_ok is None or gps_ok[k]:
            xy = (float(gps[k, 0]), float(gps[k, 1]))
            fix = GpsFix(t, 0.0, 0.0, 0.0, xy, np.diag([GPS_SD**2, GPS_SD**2, 25.0]))
        od = None if odom is None else odom[k].copy()
        out.append(Frame(k, t, None, cam, fix, od, truth[k].copy()))
    return out


def _tracker(rng: np.random.Generator, **pf: Any) -> ParticleFilter:
    return ParticleFilter(ParticleFilterConfig(num_particles=2000, **pf), rng)


def _run(
    frames: list[Frame],
    matcher: FakeMatcher,
    seed: int = 0,
    pf: dict | None = None,
    osm: FakeMap | None = None,
    smooth: bool = False,
    **cfg: Any,
) -> dict:
    """``cfg``: SequentialConfig overrides, dotted keys reaching nested configs."""
    rng = np.random.default_rng(seed)
    spawn_rng = np.random.default_rng(seed + 100)
    conf = override(SequentialConfig(tiles=TileConfig(per_frame_half_size_m=32.0)), cfg)
    seq = SequentialEstimator(
        osm or FakeMap(), matcher, _tracker(rng, **(pf or {})), conf,  # type: ignore[arg-type]
        lambda: _tracker(spawn_rng, **(pf or {})), np.random.default_rng(seed + 7),
        smooth_records=smooth,
    )  # fmt: skip
    filt, single = [], []
    for f in frames:
        r = seq.step(f)
        filt.append(r.filtered.pose if r.filtered is not None else np.full(3, np.nan))
        single.append(r.per_frame if r.per_frame is not None else np.full(3, np.nan))
    out = {"filtered": np.stack(filt), "per_frame": np.stack(single), "counts": seq.counts}
    out["odometry_scale"] = seq.tracker.odometry_scale() if seq.tracker is not None else None
    if smooth:
        sm = seq.smooth()
        assert sm is not None and len(sm.poses) == len(frames)
        out["smoothed"] = sm.poses
        out["smoothed_odometry_scale"] = sm.odometry_scale
    return out


def _scene(seed: int, n: int = 60, step_m: float = 1.5):
    rng = np.random.default_rng(seed)
    truth = simulate.trajectory(n, rng, step_m=step_m, turn_sd_deg=2.0)
    inc = simulate.drifting_odometry(truth, rng)
    gps = truth[:, :2] + rng.normal(0, GPS_SD, (n, 2))
    return truth, inc, gps


def _pr5(est: np.ndarray, truth: np.ndarray) -> float:
    return float(100 * np.mean(simulate.position_errors(est, truth) < 5.0))


@pytest.mark.parametrize("seed", [0, 1])
def test_no_odometry_follows_the_camera(seed: int) -> None:
    truth, _, gps = _scene(seed)
    res = _run(_frames(truth, None, gps), FakeMatcher(seed=seed), seed)
    err = simulate.position_errors(res["filtered"], truth)
    assert res["counts"]["no_odometry"] == len(truth)
    assert np.median(err[10:]) < 1.0, err
    assert _pr5(res["filtered"], truth) >= _pr5(res["per_frame"], truth) - 1


def test_gps_jump_is_gated_and_the_gps_hypothesis_loses() -> None:
    truth, inc, gps = _scene(2)
    gps = gps.copy()
    gps[20:46, 0] += 100.0  # 26 frames 100 m east
    res = _run(_frames(truth, inc, gps), FakeMatcher(seed=2), 2)
    f = res["filtered"]
    toward = (f[20:46, 0] - truth[20:46, 0]).max()
    assert toward < 10.0, toward
    assert _pr5(f[20:], truth[20:]) >= 90.0
    assert res["counts"]["gps_gated"] >= 20
    assert res["counts"]["gps_hypotheses"] >= 1
    assert res["counts"].get("relocalized", 0) == 0


@pytest.mark.parametrize("fit_rule", [True, False])
def test_gps_jump_onto_a_look_alike_street(fit_rule: bool) -> None:
    """The fixes jump 100 m east onto a street that the model scores higher than the
    camera's own (6 nats per frame, 2 after tempering): the GPS tile's hypothesis leads
    the image evidence, but the first filter still explains its images as well as while
    the GPS agreed, so it is kept (the 16-frame Helsinki test walk with the epoch-14
    model: relocalized onto such a street, 101-109 m off). With the margin alone
    (``fit_rule`` off) the hypothesis wins and the filter follows the faulty fixes."""
    matcher = FakeMatcher(seed=2, twin=(100.0, 0.0), twin_lead=6.0)
    cfg = {} if fit_rule else {"relocalize.fit_drop_nats": 0.0}
    _check_jump_100m_east(matcher, cfg, "gps_hypotheses_rejected_fit" if fit_rule else None, 90.0)


@pytest.mark.parametrize("waiver", [True, False])
def test_a_filter_turned_around_on_a_street_relocalizes_on_fixes_that_move_unlike_it(
    waiver: bool,
) -> None:
    """A street that looks alike both ways (its reverse leading on the first three frames)
    and a volume that is a ridge along it (20 m long): the filter starts turned around,
    and the odometry carries it backward while the fixes go forward, so the gate rejects
    them. Its images fit its place on the ridge nearly as well as while the GPS agreed,
    so the fit rule alone keeps it lost (bench_faults' feature-poor dashcam walk, seed 1:
    filtered PR@5m 2.5). The fixes' displacement since the streak began is not the
    filter's (a GPS offset would cancel in it): rule 2 is waived, the images decide."""
    rng = np.random.default_rng(6)
    truth = simulate.trajectory(60, rng, step_m=3.0, turn_sd_deg=0.5)
    gps = truth[:, :2] + rng.normal(0, GPS_SD, (60, 2))
    inc = simulate.drifting_odometry(truth, rng)
    matcher = FakeMatcher(
        seed=6, reverse=True, reverse_lead=dict.fromkeys(range(3), 8.0), along_sd_m=20.0
    )
    res = _run(_frames(truth, inc, gps), matcher, 6,
               **{"relocalize.motion_chi2": 13.8 if waiver else 0.0})  # fmt: skip
    err = simulate.position_errors(res["filtered"], truth)
    c = res["counts"]
    assert np.abs(yaw_difference(res["filtered"][5, 2], truth[5, 2])) > 150  # turned around
    assert err[15] > 30.0, err
    if waiver:
        assert c["relocalized"] == 1 and c["relocalized_fit_waived"] == 1, c
        assert np.all(err[30:] < 5.0), err
    else:
        assert c.get("relocalized", 0) == 0 and c["gps_hypotheses_rejected_fit"] >= 5, c
        assert np.all(err[30:] > 50.0), err


def test_the_fit_rule_waiver_cancels_a_gps_offset() -> None:
    """``Relocalizer.gate``: fixes jumped 100 m east of predictions that follow the camera
    move as the predictions do (the offset cancels: no waiver, however large the jump);
    fixes moving against the predictions count toward it from the second rejected fix
    on; a fix that passes the gate ends the streak. ``displacement_nis`` by hand."""
    from filters import Estimate
    from rho_track.pipeline.relocalize import Relocalizer, displacement_nis

    fix_cov = np.diag([16.0, 16.0])
    pred = [Estimate(np.array([0.0, 3.0 * k, 0.0]), np.diag([4.0, 4.0, 25.0])) for k in range(6)]
    anchor = (np.array([100.0, 0.0]), fix_cov, pred[0])
    assert displacement_nis(anchor, (np.array([100.0, 15.0]), fix_cov), pred[5]) == 0.0
    # the fixes went 15 m north, the prediction 15 m south: 30 m over (16 + 16 + 4 + 4) m^2
    back = Estimate(np.array([0.0, -15.0, 180.0]), np.diag([4.0, 4.0, 25.0]))
    nis = displacement_nis(anchor, (np.array([100.0, 15.0]), fix_cov), back)
    assert nis == pytest.approx(30.0**2 / 40.0)

    r = Relocalizer()
    for k in range(6):  # a 100 m jump: every fix rejected, none moving unlike the filter
        r.gate(False, (np.array([100.0, 3.0 * k + 0.5 * (-1) ** k]), fix_cov), pred[k])
    assert r.gated == 6 and r.unlike == 0
    r.gate(True, (np.array([0.0, 18.0]), fix_cov), pred[5])
    assert r.gated == 0 and r.anchor is None
    turned = [Estimate(np.array([0.0, -3.0 * k, 180.0]), np.diag([4.0, 4.0, 25.0]))
              for k in range(6)]  # fmt: skip
    for k in range(6):  # the fixes go north, the turned-around filter south
        r.gate(False, (np.array([0.0, 3.0 * k]), fix_cov), turned[k])
    # 6k m over sqrt(40) m: 13.8 is passed from k = 4 (24^2 / 40 = 14.4) on
    assert r.unlike == 2
    assert displacement_nis(r.anchor, (np.array([0.0, 9.0]), fix_cov), turned[3]) < 13.8


@pytest.mark.parametrize(
    ("belief", "inherit", "adopted"),
    [
        ((0.93, 0.004), True, (0.93, 0.01)),  # learned: taken, widened to the floor
        ((0.93, 0.02), True, (0.93, 0.02)),
        ((0.96, 0.049), True, None),  # as wide as the prior: nothing was learned
        ((0.93, 0.004), False, None),  # inherit_scale off
    ],
)
def test_the_gps_hypothesis_adopts_a_learned_odometry_scale(
    belief: tuple[float, float], inherit: bool, adopted: tuple[float, float] | None
) -> None:
    """The hypothesis starts with the odometry scale belief the first filter had on its
    last agreeing frame, if that belief is narrower than ``inherit_scale_max_sd``."""
    from collections import Counter

    from rho_track.pipeline.relocalize import RelocalizeConfig, Relocalizer

    grid = simulate.tile_grid((0.0, 0.0), 32.0)
    lik = VolumeLikelihood(
        simulate.frame_volume(grid, K, np.zeros(3), np.random.default_rng(0)), grid
    )
    r = Relocalizer(RelocalizeConfig(inherit_scale=inherit))
    r.agreed(-10.0, belief)
    r.agreed(-10.0)  # a frame without a belief (the grid filter's) keeps the last one
    r.gated = 3
    new = _tracker(np.random.default_rng(1))
    fix = (np.zeros(2), np.diag([16.0, 16.0]))
    r.step(_tracker(np.random.default_rng(2)), lambda: new, 10, True, fix, lik,
           (None, 1.0, None), lambda e: None, 1.0, Counter())  # fmt: skip
    assert r.hypothesis is not None and r.hypothesis.tracker is new
    mean, sd = float(np.mean(new.scale)), float(np.std(new.scale))
    want = adopted or (1.0, 0.05)  # adopted, or the particle filter's prior
    assert mean == pytest.approx(want[0], abs=0.005) and sd == pytest.approx(want[1], rel=0.15)


def _check_jump_100m_east(
    matcher: FakeMatcher, cfg: dict[str, Any], rejected_by: str | None, followed_m: float
) -> None:
    """Fixes 20-45 of scene 2 moved 100 m east. ``rejected_by``: the count of the rule
    that must keep the filter on track; None: the filter must follow the faulty fixes
    (median offset east over frames 30-45 above ``followed_m``)."""
    truth, inc, gps = _scene(2)
    gps = gps.copy()
    gps[20:46, 0] += 100.0
    res = _run(_frames(truth, inc, gps), matcher, 2, **cfg)
    f = res["filtered"]
    assert res["counts"]["gps_hypotheses"] >= 1
    if rejected_by is not None:
        assert res["counts"].get("relocalized", 0) == 0
        assert res["counts"][rejected_by] >= 1
        assert _pr5(f[20:], truth[20:]) >= 90.0
    else:
        assert res["counts"]["relocalized"] >= 1
        assert np.median(f[30:46, 0] - truth[30:46, 0]) > followed_m


@pytest.mark.parametrize("contrast_rule", [True, False])
def test_gps_jump_onto_a_brighter_tile_without_a_peak(contrast_rule: bool) -> None:
    """The fixes jump 100 m east onto tiles whose scores are higher everywhere than on
    the camera's own tiles but have no peak (bench_faults' bavaria_small jump with epoch
    17: a uniform guess scored 4-5 nats more there). With the fit rule off, the lead alone
    would move the filter; the hypothesis explains its tiles no better than a uniform
    guess, so it is rejected. Without that rule (``contrast_rule`` off) the filter follows
    the faulty fixes."""
    matcher = FakeMatcher(seed=2, flat_east_m=50.0, flat_level=18.0)
    cfg: dict[str, Any] = {"relocalize.fit_drop_nats": 0.0}
    if not contrast_rule:
        cfg["relocalize.min_contrast_nats"] = 0.0
    _check_jump_100m_east(
        matcher, cfg, "gps_hypotheses_rejected_flat" if contrast_rule else None, 50.0
    )


def test_gps_dropout_keeps_the_track() -> None:
    truth, inc, gps = _scene(3)
    ok = np.ones(len(truth), bool)
    ok[20:45] = False
    res = _run(_frames(truth, inc, gps, ok), FakeMatcher(seed=3), 3)
    assert _pr5(res["filtered"][20:], truth[20:]) >= 95.0


def test_kidnapping_recovers_within_ten_frames() -> None:
    """At frame 30 the camera is 150 m away (odometry sees an ordinary step, GPS is honest):
    the filter's tiles no longer hold the camera, the gate rejects the fixes, the GPS tile's
    hypothesis explains the images and takes over."""
    truth, _, _ = _scene(4)
    truth = simulate.kidnap(truth, 30, (150.0, 0.0), 0.0)
    rng = np.random.default_rng(44)
    gps = truth[:, :2] + rng.normal(0, GPS_SD, (len(truth), 2))
    inc = simulate.drifting_odometry(truth, rng)
    inc[29] = inc[28]  # the odometry does not see the jump
    res = _run(_frames(truth, inc, gps), FakeMatcher(seed=4), 4, smooth=True)
    err = simulate.position_errors(res["filtered"], truth)
    assert np.all(err[20:30] < 5.0)
    back = int(np.nonzero(err[30:] < 5.0)[0][0])
    assert back <= 10, err[30:]
    assert np.all(err[30 + back :] < 5.0)
    assert res["counts"]["relocalized"] == 1
    # the smoother breaks the motion chain where the filter was relocalized: both sides
    # of the jump are smoothed onto the camera, the frames of the test included
    e_s = simulate.position_errors(res["smoothed"], truth)
    assert np.all(e_s[:30] < 3.0) and np.all(e_s[34:] < 3.0), e_s


def test_kidnapping_with_the_lost_filter_off_the_map() -> None:
    """The bavaria_small case of bench_faults: after the jump the lost filter drives off the
    map, so its tiles hold no data and it has no image evidence at all. The hypothesis on
    the GPS tile must still win (a filter without a view of the map is credited a uniform
    guess over the hypothesis's tile), and decide early when the evidence is clear (the
    sequential test)."""
    truth, _, _ = _scene(8)
    fwd = np.array([np.sin(np.radians(truth[29, 2])), np.cos(np.radians(truth[29, 2]))])
    truth = simulate.kidnap(truth, 30, tuple(-150.0 * fwd), 0.0)  # 150 m back along the street
    rng = np.random.default_rng(88)
    gps = truth[:, :2] + rng.normal(0, GPS_SD, (len(truth), 2))
    inc = simulate.drifting_odometry(truth, rng)
    inc[29] = inc[28]
    edge = float(truth[29, :2] @ fwd) + 4.0  # no map 4 m beyond the jump along the street

    def empty(x: float, y: float) -> bool:
        return float(np.array([x, y]) @ fwd) > edge

    res = _run(_frames(truth, inc, gps), FakeMatcher(seed=8), 8, osm=FakeMap(empty))
    err = simulate.position_errors(res["filtered"], truth)
    assert res["counts"]["filter_off_map"] >= 3  # the lost filter did run off the map
    assert res["counts"]["relocalized"] == 1
    back = int(np.nonzero(err[30:] < 5.0)[0][0])
    assert back <= 10, err[30:]
    assert np.all(err[30 + back :] < 5.0)


def _lag(est: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    e = est[1:-1, :2]
    return {
        name: float(np.median(np.hypot(*(e - g).T)))
        for name, g in (
            ("same", truth[1:-1, :2]),
            ("prev", truth[:-2, :2]),
            ("next", truth[2:, :2]),
        )
    }


def test_no_along_track_lag_with_the_border_band_and_odometry_scale_error() -> None:
    """The regression of the one-frame lag: a model whose scores fall off within 16 m of
    the tile border (where its BEV reaches past the tile; measured on the shipped model at
    two tile sizes, docs/ARCHITECTURE.md), odometry 8 % short. Small tiles centred on the
    prediction with a scale-free odometry model (the earlier code, reproduced by
    its config) lag behind the camera: the band makes the volume favour the prediction.
    Filter volumes cropped by the band and the per-particle odometry scale do not lag."""
    rng = np.random.default_rng(5)
    truth = simulate.trajectory(60, rng, step_m=2.5, turn_sd_deg=1.0)
    inc = between(truth[:-1], truth[1:])
    inc[:, :2] *= 0.92
    gps = truth[:, :2] + rng.normal(0, GPS_SD, (60, 2))
    frames = _frames(truth, inc, gps)
    matcher = FakeMatcher(border_band_m=16.0, blob_sd_m=3.0, seed=5)
    scale_free = {"odometry_scale_sigma": 0.0, "odometry_scale_walk": 0.0}
    old = _run(
        frames, matcher, 5, pf=scale_free,
        **{"tiles.jitter_m": 0.0, "tiles.margin_m": 0.0, "tiles.min_half_size_m": 16.0},
    )  # fmt: skip
    new = _run(frames, matcher, 5, smooth=True)
    lag_old, lag_new = (
        _lag(old["filtered"][20:], truth[20:]),
        _lag(new["filtered"][20:], truth[20:]),
    )
    assert lag_old["prev"] < lag_old["same"], lag_old  # the old behaviour lags
    assert lag_new["same"] < min(lag_new["prev"], lag_new["next"]), lag_new
    # the filter learned the odometry's scale error, and the smoother's own estimate
    # (started from the filter's) is as close
    assert new["odometry_scale"] == pytest.approx(1 / 0.92, abs=0.03)
    assert new["smoothed_odometry_scale"] == pytest.approx(1 / 0.92, abs=0.03)
    assert simulate.position_errors(new["smoothed"], truth).mean() < 1.0


def test_tile_jitter_keeps_tiles_around_the_prediction() -> None:
    truth, inc, gps = _scene(6, n=10)
    seq = SequentialEstimator(
        FakeMap(), FakeMatcher(), make_tracker("particle", np.random.default_rng(0)),  # type: ignore[arg-type]
        SequentialConfig(tiles=TileConfig(per_frame_half_size_m=32.0)), None,
        np.random.default_rng(1), smooth_records=False,
    )  # fmt: skip
    for f in _frames(truth, inc, gps):
        r = seq.step(f)
        assert r.tile is not None and r.filtered is not None
        assert r.tile.grid.contains(r.filtered.pose[:2])


def test_gps_jump_without_odometry_is_no_speed_and_no_pull() -> None:
    """Without odometry the GPS displacement sets the speed: a jumped fix must neither move
    the track nor count as a 100 m/frame speed (only fixes the gate passed are used)."""
    truth, _, gps = _scene(7)
    gps = gps.copy()
    gps[25:45, 0] += 100.0
    res = _run(_frames(truth, None, gps), FakeMatcher(seed=7), 7)
    f = res["filtered"]
    assert (f[25:45, 0] - truth[25:45, 0]).max() < 10.0
    assert _pr5(f[25:], truth[25:]) >= 90.0


def test_crop_keeps_each_pose_score_and_renormalizes() -> None:
    """The filter volume's border band cut off: the unnormalized score (volume + log
    evidence) of every pose left is unchanged, the volume sums to one over what is left,
    and the cropped tile's grid puts every cell where it was."""
    tile = FakeMap().tile(10.0, -4.0, 24.0)
    enc = np.array([14.0, -1.0, 70.0, 0.0])  # x, y, yaw, frame index
    vol, log_ev = FakeMatcher().scored_volume(enc, tile)
    cut, log_ev2, tile2 = crop_volume(vol, log_ev, tile, 32)
    assert cut.shape == (vol.shape[0], vol.shape[1] - 64, vol.shape[2] - 64)
    assert float(np.exp(cut.astype(np.float64)).sum()) == pytest.approx(1.0, abs=1e-5)
    np.testing.assert_allclose(cut + log_ev2, vol[:, 32:-32, 32:-32] + log_ev, atol=1e-4)
    uv = np.array([[3.0, 5.0], [40.0, 17.0]])
    np.testing.assert_allclose(tile2.grid.pixel_to_world(uv), tile.grid.pixel_to_world(uv + 32))
    assert tile2.raster.shape[1:] == cut.shape[1:]


def test_blind_frames_do_not_pull_the_smoother_with_the_null_mode() -> None:
    """``modes.null_mode`` (an option, off by default: pipeline/smoothing.py). Twenty frames
    whose volumes are noise (bumps anywhere, no camera: the night frames of a weak model)
    between good ones, with good odometry. Their top modes are random; max-mixture's null
    hypothesis (the volume's mass outside its modes) keeps them from pulling the smoothed
    track, which follows the odometry through them. Without the null the smoother picks
    the nearest random mode on every blind frame."""
    truth, inc, gps = _scene(9)
    blind = frozenset(range(25, 45))
    frames = _frames(truth, inc, gps)
    matcher = FakeMatcher(seed=9, blind=blind)
    res = _run(frames, matcher, 9, smooth=True, **{"modes.null_mode": True})
    old = _run(frames, matcher, 9, smooth=True, **{"modes.null_mode": False})
    idx = np.array(sorted(blind))
    e_new = simulate.position_errors(res["smoothed"], truth)[idx]
    e_old = simulate.position_errors(old["smoothed"], truth)[idx]
    assert np.median(e_new) < 1.0 and e_new.max() < 2.5, e_new
    assert np.median(e_new) < np.median(e_old), (e_new, e_old)


def test_gps_course_keeps_the_heading_on_a_street_that_looks_alike_both_ways() -> None:
    """Without odometry, on volumes that explain the heading and its reverse equally (and
    the reverse better on frames 20-27), the filter turned around walks away from the
    camera; the GPS course (filters/gps_motion.py) keeps it on the right heading. Both
    runs without the particle filter's turn gate and with recovery samples that carry all
    of the prior (``kidnap_prior_velocity`` 1: as much as the tracked particles; at 0.3
    neither run turns): its defaults hold the heading by themselves (the last check).
    Without the course the filter turned around for 5+ frames while its estimate's
    covariance was cut off by the 5 m mode window (the gate then refused the fixes that
    would have held it); with the mode's honest spread the fixes hold it too, so the
    course-off run is only required to be no better (the course's own effect on the
    particles: tests/filters/test_particle.py)."""
    rng = np.random.default_rng(5)
    n = 60
    truth = simulate.trajectory(n, rng, step_m=3.0, turn_sd_deg=1.0)
    gps = truth[:, :2] + rng.normal(0, GPS_SD, (n, 2))
    frames = _frames(truth, None, gps)
    matcher = FakeMatcher(
        seed=5, reverse=True, reverse_lead=dict.fromkeys(range(20, 28), 3.0), along_sd_m=200.0
    )
    no_gate = {"turn_gate_m": 0.0, "kidnap_prior_velocity": 1.0}
    res = {
        on: _run(frames, matcher, 5, no_gate, gps_motion=GpsMotionConfig(course=on))
        for on in (True, False)
    }
    flipped = {
        on: int((np.abs(yaw_difference(r["filtered"][5:, 2], truth[5:, 2])) > 90).sum())
        for on, r in res.items()
    }
    assert res[True]["counts"]["gps_course"] >= 15
    assert flipped[True] <= 2 and flipped[False] >= flipped[True], flipped
    on, off = _pr5(res[True]["filtered"], truth), _pr5(res[False]["filtered"], truth)
    assert on >= _pr5(res[True]["per_frame"], truth) - 1, on
    assert on >= off, (on, off)
    gated = _run(frames, matcher, 5, gps_motion=GpsMotionConfig(course=False))["filtered"]
    assert (np.abs(yaw_difference(gated[5:, 2], truth[5:, 2])) > 90).sum() <= 2


def test_course_log_likelihood_by_hand() -> None:
    from filters import course_log_likelihood

    sd, eps = 20.0, 0.05
    ll = course_log_likelihood(np.array([10.0, 190.0, 359.0]), 10.0, sd, eps)
    peak = np.log((1 - eps) / (sd * np.sqrt(2 * np.pi)) + eps / 360)
    assert ll[0] == pytest.approx(peak)
    assert ll[1] == pytest.approx(
        np.log((1 - eps) * np.exp(-0.5 * 81.0) / (sd * np.sqrt(2 * np.pi)) + eps / 360)
    )
    # 359 deg is 11 deg from 10 deg across north, not 349
    assert ll[2] == pytest.approx(
        np.log((1 - eps) * np.exp(-0.5 * (11 / sd) ** 2) / (sd * np.sqrt(2 * np.pi)) + eps / 360)
    )


def test_filter_and_smoother_share_the_runs_sensor_noise() -> None:
    """One ``SensorNoise`` (``SequentialConfig.noise``) reaches the particle filter, the
    grid filter and the smoother's motion links, and is defined nowhere else."""
    from dataclasses import fields

    from filters import GridFilterConfig, SmootherConfig
    from filters.factor_graph import _increments
    from filters.motion import OdometryNoise, SensorNoise, scaled_noise

    for conf in (ParticleFilterConfig, GridFilterConfig, SmootherConfig):
        names = {f.name for f in fields(conf)}
        assert not names & {"odometry", "no_odometry_inflation"}, conf
    noise = SensorNoise(OdometryNoise(sigma_xy_m=0.77, sigma_scale=0.2), 4.5, 6.0)
    tracking = SequentialConfig(noise=noise)
    pt = tracking.tracker("particle", np.random.default_rng(0))
    assert isinstance(pt, ParticleFilter) and pt.odometry == noise.odometry
    gt = tracking.tracker("grid", np.random.default_rng(0))
    assert isinstance(gt, GridTracker) and gt.noise == noise
    links = _increments([np.array([1.0, 0.0, 0.0]), None], SmootherConfig(), noise)
    assert links[0][1] == noise.odometry
    assert links[1][1] == scaled_noise(noise.odometry, 4.5)  # a link with no motion at all


class EdgeMap(FakeMap):
    """A map that ends at ``y = edge`` as an ``OsmMap`` does: a tile centred beyond it is
    a TileError (map data everywhere else)."""

    def __init__(self, edge: float) -> None:
        super().__init__()
        self.edge = edge
        self.grid = SimpleNamespace(extent=(-1e4, -1e4, 1e4, edge), resolution=0.5)

    def tile(self, x: float, y: float, half: float) -> Tile:
        if y > self.edge:
            raise TileError(f"tile centre ({x:.1f}, {y:.1f}) m is outside the map")
        return super().tile(x, y, half)


def test_a_tile_centre_just_off_the_map_moves_onto_its_edge() -> None:
    edge = EdgeMap(0.0)
    t = map_tile(edge, 3.0, 5.0, 32.0, reach_m=16.0)  # type: ignore[arg-type]
    assert t is not None and t.center_xy == pytest.approx((3.0, -0.5))  # a cell inside
    assert map_tile(edge, 3.0, 17.0, 32.0, reach_m=16.0) is None  # type: ignore[arg-type]
    assert map_tile(edge, 3.0, 5.0, 32.0) is None  # type: ignore[arg-type]
    inside = map_tile(edge, 3.0, -2.0, 32.0, reach_m=16.0)  # type: ignore[arg-type]
    assert inside is not None and inside.center_xy == (3.0, -2.0)  # on the map: as asked


@pytest.mark.parametrize("seed", [5, 7])
def test_a_camera_along_the_maps_edge_keeps_its_volumes(seed: int) -> None:
    """bench_faults' bavaria_small walk runs along the map's edge, where GPS fixes and
    filter predictions fall off the map: without odometry, frames without any tile had no
    volume (per_frame PR@5m 90.8, the filter coasting through a U-turn to 22 m off, 89.2).
    Here a camera walks north to 1.5 m short of the edge and turns east along it, without
    odometry, GPS +-4 m: the filter's constant velocity carries its prediction off the map
    at the turn. With tiles moved onto the edge every frame has its volume and the filter
    stays on the camera; without, the filter is worse (85-93 % against 100 % over six
    seeds; whether some frames lose their tile entirely, and the filter falls below its own
    frames, depends on the draws: 5 and 4 of those six)."""
    up = np.stack([np.zeros(20), -30.0 + 1.5 * np.arange(20), np.zeros(20)], axis=1)
    east = np.stack([1.5 * np.arange(1, 41), np.full(40, -1.5), np.full(40, 90.0)], axis=1)
    truth = np.concatenate([up, east])
    gps = truth[:, :2] + np.random.default_rng(seed).normal(0, GPS_SD, (len(truth), 2))
    res = _run(_frames(truth, None, gps), FakeMatcher(seed=seed), seed, osm=EdgeMap(0.0))
    assert np.isfinite(res["per_frame"][:, 0]).all()
    assert res["counts"]["gps_off_map"] == 0 and res["counts"]["filter_off_map"] == 0
    assert _pr5(res["filtered"], truth) >= 95.0
    assert _pr5(res["filtered"], truth) >= _pr5(res["per_frame"], truth) - 1
    before = _run(_frames(truth, None, gps), FakeMatcher(seed=seed), seed, osm=EdgeMap(0.0),
                  **{"tiles.edge_reach": 0.0})  # fmt: skip
    assert _pr5(before["filtered"], truth) < _pr5(res["filtered"], truth) - 1
