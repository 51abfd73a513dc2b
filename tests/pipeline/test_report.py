"""``rho-track report`` and the end-to-end chain localize -> report (shipped checkpoint)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from rho_track.metrics import time_to_localize
from rho_track.osm.render import OSM_CREDIT
from rho_track.pipeline.localize import LocalizeResult
from rho_track.pipeline.plots import errors_figure, save_png, trajectory_figure
from rho_track.pipeline.report import build_report, read_result, report, track_summary
from sequences import open_log

KEYS = {"PR@1m", "PR@3m", "PR@5m", "OR@1deg", "OR@3deg", "OR@5deg", "median_position_error_m",
        "ate_m"}  # fmt: skip


def test_report_json_has_the_design_shape(localized: LocalizeResult, tmp_path: Path) -> None:
    rep = report([localized.path], tmp_path)
    on_disk = json.loads((tmp_path / "report.json").read_text())
    assert on_disk == json.loads(json.dumps(rep))
    assert on_disk["frames"] == 16 and len(on_disk["sequences"]) == 1
    for track in ("per_frame", "filtered", "smoothed"):
        assert KEYS <= set(on_disk[track]), track
        assert all(isinstance(on_disk[track][k], float) for k in KEYS)
    ttl = on_disk["time_to_localize_frames"]
    assert set(ttl) == {"per_frame", "filtered", "smoothed", "gps"}
    # the raw-GPS row: the recall of the fixes themselves, computed here by hand
    fixes = {f.timestamp_ns: f.gps.xy for f in open_log(localized.log, decode_images=False)}
    res = read_result(localized.path)
    gxy = np.array([fixes[int(t)] for t in res.timestamps_ns])
    err = np.hypot(*(gxy - res.truth[:, :2]).T)
    for x in (1, 3, 5):
        assert on_disk["gps"][f"PR@{x}m"] == pytest.approx(100 * np.mean(err < x))
    assert on_disk["gps"]["OR@5deg"] is None  # a fix has no heading
    md = (tmp_path / "report.md").read_text()
    assert "| smoothed |" in md and "| gps |" in md and "PR@5m" in md
    for png in ("recall.png", *(p.name for p in tmp_path.glob("trajectory_*.png"))):
        img = cv2.imread(str(tmp_path / png))
        assert img is not None and img.shape[0] > 200 and img.shape[1] > 200
    assert len(list(tmp_path.glob("*.png"))) == 3
    assert set(on_disk["evo"]) == set(on_disk["consistency"]) == set(ttl)


def test_smoothed_is_at_least_per_frame_on_pr5(localized: LocalizeResult) -> None:
    rep = build_report([read_result(localized.path)])
    assert rep["smoothed"]["PR@5m"] >= rep["per_frame"]["PR@5m"]


def test_metrics_agree_with_the_errors_computed_by_hand(localized: LocalizeResult) -> None:
    r = read_result(localized.path)
    rep = build_report([r])
    est, gt = r.tracks["filtered"], r.truth
    err = np.hypot(*(est[:, :2] - gt[:, :2]).T)
    assert rep["filtered"]["PR@3m"] == 100.0 * np.mean(err < 3.0)
    assert np.isclose(rep["filtered"]["ate_m"], np.sqrt(np.mean(err**2)))
    assert rep["time_to_localize_frames"]["filtered"] == time_to_localize(err)


def test_missing_poses_count_as_failures() -> None:
    gt = np.zeros((4, 3))
    est = np.zeros((4, 3))
    est[1] = np.nan
    s = track_summary(est, gt)
    assert s["PR@1m"] == 75.0 and s["frames_estimated"] == 3
    assert s["median_position_error_m"] == 0.0


def test_two_logs_are_aggregated_frame_by_frame(localized: LocalizeResult, tmp_path: Path) -> None:
    r1, r2 = read_result(localized.path), read_result(localized.path)
    r2.name = "copy"
    one, two = build_report([r1]), build_report([r1, r2])
    assert two["frames"] == 2 * one["frames"]
    assert two["sequences"] == [r1.name, "copy"]
    for k in KEYS:
        assert np.isclose(two["filtered"][k], one["filtered"][k])


def test_logs_without_ground_truth_are_described_not_scored(localized: LocalizeResult) -> None:
    r = read_result(localized.path)
    r.truth[:] = np.nan
    rep = build_report([r])
    assert rep["sequences"] == [] and rep["frames"] == 0 and "per_frame" not in rep
    e = rep["without_ground_truth"][r.name]
    d = np.hypot(*(r.tracks["filtered"][:, :2] - r.tracks["gps"][:, :2]).T)
    assert e["filtered"]["offset_to_gps_m"]["p90"] == pytest.approx(np.percentile(d, 90), abs=1e-3)


def test_plots_without_a_map_and_with_gaps(tmp_path: Path) -> None:
    xy = np.column_stack([np.linspace(0, 100, 20), np.linspace(0, 40, 20), np.full(20, 70.0)])
    gappy = xy.copy()
    gappy[5:8] = np.nan
    fig = trajectory_figure({"truth": xy, "filtered": gappy, "gps": xy[:, :2] + 3}, "t")
    ax = fig.axes[0]
    filtered = [ln for ln in ax.lines if ln.get_label() == "filtered"]
    assert len(filtered) == 1  # the first run carries the label ...
    runs = [ln for ln in ax.lines if ln.get_color() == "#1e5ae6" and len(ln.get_xdata()) > 2]
    assert sorted(len(ln.get_xdata()) for ln in runs) == [5, 12]  # ... the gap splits it
    assert OSM_CREDIT not in [t.get_text() for t in ax.texts]  # no map, no credit
    img = cv2.imread(str(save_png(fig, tmp_path / "t.png")))
    assert img is not None and min(img.shape[:2]) > 500


def test_error_chart_marks_values_beyond_its_range() -> None:
    t = np.arange(10.0)
    err = np.full(10, 2.0)
    err[[3, 7]] = [45.0, 80.0]
    fig = errors_figure(t, {"filtered": err}, {"filtered": np.zeros(10)}, "x", (20.0, 30.0))
    ax = fig.axes[0]
    assert ax.get_ylim() == (0.0, 20.0)
    labels = [ln.get_label() for ln in ax.lines]
    assert "filtered (2 above 20, max 80)" in labels
    tri = [ln for ln in ax.lines if ln.get_marker() == "^"]
    assert len(tri) == 1 and list(tri[0].get_xdata()) == [3.0, 7.0]
    assert ax.get_xlabel() == "" and "time" in fig.axes[1].get_xlabel()


def test_plots_show_the_frames_of_the_search_apart() -> None:
    """Frames 0-5 searching: the trajectory draws their filtered estimate (the belief's
    mean) as its own grey dotted line, the filtered line only the localized frames, and
    the error chart shades the search's time span."""
    xy = np.column_stack([np.linspace(0, 100, 20), np.zeros(20), np.full(20, 90.0)])
    f = xy.copy()
    f[:6, :2] += 300.0  # the belief's mean, far off
    searching = np.arange(20) < 6
    fig = trajectory_figure({"truth": xy, "filtered": f}, "t", searching=searching)
    ax = fig.axes[0]
    (mean,) = [ln for ln in ax.lines if ln.get_label().startswith("filtered while searching")]
    assert np.isfinite(np.asarray(mean.get_xdata(), float)).sum() == 6
    runs = [ln for ln in ax.lines if ln.get_color() == "#1e5ae6" and len(ln.get_xdata()) > 2]
    assert [len(ln.get_xdata()) for ln in runs] == [14]  # only the localized frames
    assert ax.get_xlim()[1] < 250.0  # the view is the truth's, not the far belief mean
    t = np.arange(20.0)
    fig = errors_figure(t, {"filtered": np.ones(20)}, {"filtered": np.ones(20)}, "x",
                        searching=searching)  # fmt: skip
    (span,) = [p for p in fig.axes[0].patches if p.get_label().startswith("searching")]
    x0, x1 = span.get_x(), span.get_x() + span.get_width()  # a Rectangle over [t0, t6]
    assert (x0, x1) == (0.0, 6.0)


def test_report_html_links_only_files_that_exist_and_maps_carry_the_credit(
    localized: LocalizeResult, tmp_path: Path
) -> None:
    import re

    from PIL import Image

    report([localized.path], tmp_path)
    page = (tmp_path / "report.html").read_text()
    refs = re.findall(r'(?:href|src)="([^"]+)"', page)
    local = [r for r in refs if not r.startswith("data:")]
    assert local and all((tmp_path / r).is_file() for r in local), local
    assert "report.json" in local and "recall.png" in local
    assert len([r for r in refs if r.startswith("data:image/png;base64,")]) == 3
    for table in ("| smoothed |", "| gps |"):
        assert table in (tmp_path / "report.md").read_text()
    assert "<td>gps</td>" in page and "APE rmse (m)" in page
    maps = list(tmp_path.glob("trajectory_*.png"))
    assert maps
    for png in tmp_path.glob("*.png"):
        meta = Image.open(png).text
        assert (meta.get("Copyright") == OSM_CREDIT) == (png in maps), png.name


def test_time_to_localize_of_a_batch_with_a_log_that_never_localizes(
    localized: LocalizeResult,
) -> None:
    good, bad = read_result(localized.path), read_result(localized.path)
    bad.name = "lost"
    bad.tracks["filtered"][:, 0] += 50.0  # 50 m off on every frame: never localized
    one = build_report([good])
    both = build_report([good, bad])
    assert both["per_sequence"]["lost"]["time_to_localize_frames"]["filtered"] == -1
    # the worst of the logs that localized, not -1 for the whole batch
    assert both["time_to_localize_frames"]["filtered"] == one["time_to_localize_frames"]["filtered"]
    assert both["never_localized"]["filtered"] == ["lost"]
    assert both["never_localized"]["smoothed"] == []


def test_the_report_gives_each_logs_odometry_scale(
    localized: LocalizeResult, tmp_path: Path
) -> None:
    """The filter's and the smoother's estimates of the odometry's scale factor, as the
    result's summary has them, in report.json and as a table in report.md."""
    est = read_result(localized.path).summary["estimates"]
    assert set(est) == {"odometry_scale", "smoothed_odometry_scale"}
    assert all(0.8 < v < 1.2 for v in est.values())
    rep = report([localized.path], tmp_path, plots=False)
    (name,) = rep["sequences"]
    assert rep["odometry_scale"] == {name: est}
    md = (tmp_path / "report.md").read_text()
    row = f"| {name} | {est['odometry_scale']:.4f} | {est['smoothed_odometry_scale']:.4f} |"
    assert "## Odometry scale" in md and row in md
