"""``rho-track export``: files other tools read back into the same tracks and numbers
(evo's own TUM and KITTI readers, the geojson library, GPX through ElementTree)."""

from __future__ import annotations

import csv
import json
import xml.etree.ElementTree as ET
from pathlib import Path

import geojson
import numpy as np
import pytest
from evo.core import metrics as evo_metrics
from evo.tools import file_interface

from rho_track.cli import main
from rho_track.geo import LocalFrame
from rho_track.pipeline.export import GPX_NS, export
from rho_track.pipeline.localize import LocalizeResult
from rho_track.pipeline.report import build_report, read_result


def test_tum_and_kitti_read_by_evo_give_the_apes_of_the_report(
    localized: LocalizeResult, tmp_path: Path
) -> None:
    r = read_result(localized.path)
    rep = build_report([r])
    tum = export(localized.path, tmp_path / "t.tum", "tum", ["all"])
    assert {p.name for p in tum} >= {"t_smoothed.tum", "t_truth.tum", "t_gps.tum"}
    ref = file_interface.read_tum_trajectory_file(tmp_path / "t_truth.tum")
    np.testing.assert_allclose(ref.timestamps, r.timestamps_ns * 1e-9, atol=1e-6)
    np.testing.assert_allclose(ref.positions_xyz[:, :2], r.truth[:, :2], atol=1e-5)
    for track in ("per_frame", "filtered", "smoothed", "gps"):
        est = file_interface.read_tum_trajectory_file(tmp_path / f"t_{track}.tum")
        ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
        ape.process_data((ref, est))
        s = ape.get_all_statistics()
        assert s["rmse"] == pytest.approx(rep["evo"][track]["ape_translation_m"]["rmse"], abs=1e-4)
        assert s["rmse"] == pytest.approx(rep[track]["ate_m"], abs=1e-4)  # the report's own ATE
        if track != "gps":
            rot = evo_metrics.APE(evo_metrics.PoseRelation.rotation_angle_deg)
            rot.process_data((ref, est))
            want = rep["evo"][track]["ape_rotation_deg"]["rmse"]
            assert rot.get_statistic(evo_metrics.StatisticsType.rmse) == pytest.approx(
                want, abs=1e-4
            )
    # KITTI: the rows every exported track has, in the same order
    kitti = export(localized.path, tmp_path / "k.txt", "kitti", ["smoothed", "truth"])
    est = file_interface.read_kitti_poses_file(kitti[0])
    ref_k = file_interface.read_kitti_poses_file(kitti[1])
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((ref_k, est))
    want = rep["evo"]["smoothed"]["ape_translation_m"]["rmse"]
    assert ape.get_statistic(evo_metrics.StatisticsType.rmse) == pytest.approx(want, abs=1e-4)


def test_geojson_validates_and_round_trips_to_the_enu_track(
    localized: LocalizeResult, tmp_path: Path
) -> None:
    r = read_result(localized.path)
    (path,) = export(localized.path, tmp_path / "t.geojson", "geojson", ["all"])
    fc = geojson.loads(path.read_text())
    assert isinstance(fc, geojson.FeatureCollection) and fc.is_valid, fc.errors()
    # the coordinates as written (the geojson library rounds to 6 decimals, ~10 cm, on
    # reading; the file keeps 9)
    enu = LocalFrame(*r.origin)
    by_track = {f["properties"]["track"]: f for f in json.loads(path.read_text())["features"]}
    assert len(by_track) == len(fc["features"])
    assert set(by_track) == {"per_frame", "filtered", "smoothed", "gps", "truth"}
    for track, feat in by_track.items():
        assert feat["geometry"]["type"] == "LineString"
        lon, lat = np.array(feat["geometry"]["coordinates"]).T
        xy = enu.to_enu_xy(lat, lon)
        want = (r.truth if track == "truth" else r.tracks[track])[:, :2]
        ok = np.isfinite(want).all(axis=1)
        assert len(feat["properties"]["coordTimes"]) == len(lon) == ok.sum()
        np.testing.assert_allclose(np.asarray(xy).reshape(-1, 2), want[ok], atol=0.01)
        assert feat["properties"]["timestamps_ns"] == [int(t) for t in r.timestamps_ns[ok]]


def test_gpx_and_csv_hold_every_frame_of_each_track(
    localized: LocalizeResult, tmp_path: Path
) -> None:
    r = read_result(localized.path)
    enu = LocalFrame(*r.origin)
    (gpx,) = export(localized.path, tmp_path / "t.gpx", "gpx", ["smoothed", "gps"])
    root = ET.parse(gpx).getroot()
    assert root.tag == f"{{{GPX_NS}}}gpx" and root.get("version") == "1.1"
    trks = root.findall(f"{{{GPX_NS}}}trk")
    assert [t.find(f"{{{GPX_NS}}}name").text.split()[-1] for t in trks] == ["smoothed", "gps"]
    pts = trks[0].findall(f".//{{{GPX_NS}}}trkpt")
    lat = np.array([float(p.get("lat")) for p in pts])
    lon = np.array([float(p.get("lon")) for p in pts])
    np.testing.assert_allclose(np.asarray(enu.to_enu_xy(lat, lon)).reshape(-1, 2),
                               r.tracks["smoothed"][:, :2], atol=0.01)  # fmt: skip
    assert pts[0].find(f"{{{GPX_NS}}}time").text.endswith("Z")
    (c,) = export(localized.path, tmp_path / "t.csv", "csv", ["filtered"])
    rows = list(csv.DictReader(c.open()))
    assert len(rows) == len(r.timestamps_ns)
    got = np.array([[float(x["x_m"]), float(x["y_m"]), float(x["heading_deg"])] for x in rows])
    np.testing.assert_allclose(got, r.tracks["filtered"], atol=1e-3)
    cov = np.array([[float(x["cov_ee_m2"]), float(x["cov_en_m2"]), float(x["cov_nn_m2"])]
                    for x in rows])  # fmt: skip
    want = r.covariance["filtered"]
    np.testing.assert_allclose(cov, np.stack([want[:, 0, 0], want[:, 0, 1], want[:, 1, 1]], 1),
                               rtol=1e-5)  # fmt: skip


def test_export_cli_and_its_errors(
    localized: LocalizeResult, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "s.tum"
    assert main(["export", str(localized.path), "--format", "tum", "--out", str(out)]) == 0
    assert out.read_text().count("\n") == 1 + len(read_result(localized.path).timestamps_ns)
    assert "wrote" in capsys.readouterr().out
    for argv, msg in [
        (["--track", "nope"], "track 'nope' not in"),
        (["--out", str(tmp_path)], "is a folder"),
    ]:
        args = ["export", str(localized.path), "--format", "tum", "--out", str(out), *argv]
        assert main(args) == 2
        err = capsys.readouterr().err
        assert msg in err and err.count("\n") == 1 and "Traceback" not in err
    assert main(["export", str(tmp_path / "none.mcap"), "--format", "csv", "--out",
                 str(tmp_path / "x.csv")]) == 2  # fmt: skip
    assert not (tmp_path / "x.csv").exists()
    assert capsys.readouterr().err.count("\n") == 1
