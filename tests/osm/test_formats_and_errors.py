"""Every supported file format reads; every bad input gives its MapError, and the CLI
turns each into one line on stderr with exit code 2."""

from __future__ import annotations

import bz2
import gzip
import shutil

import pytest

from rho_track.cli import main
from rho_track.errors import MapError
from rho_track.osm import bundled_maps, load_map, parse_osm


def test_bz2_and_gz_read_like_xml(tmp_path) -> None:
    src = bundled_maps()["bavaria_small"]
    raw = src.read_bytes()
    (tmp_path / "b.osm.bz2").write_bytes(bz2.compress(raw))
    (tmp_path / "b.osm.gz").write_bytes(gzip.compress(raw))
    ref = parse_osm(src)
    for name in ("b.osm.bz2", "b.osm.gz"):
        d = parse_osm(tmp_path / name)
        assert d.class_counts() == ref.class_counts()
        assert d.stats == ref.stats
    assert ref.stats["building ways"] == 33 and ref.stats["highway ways"] == 19


def test_all_bundled_maps_load() -> None:
    for name in ("helsinki", "bavaria_small", "south_tyrol_small"):
        m = load_map(name)
        assert m.canvas.any()


def _bad_inputs(tmp_path):
    pbf = bundled_maps()["helsinki"]
    truncated = tmp_path / "trunc.osm.pbf"
    truncated.write_bytes(pbf.read_bytes()[:300_000])
    not_osm = tmp_path / "notes.osm"
    not_osm.write_text("this is not OSM\n")
    empty_file = tmp_path / "empty.osm"
    empty_file.write_bytes(b"")
    empty_extract = tmp_path / "nothing.osm"
    empty_extract.write_text("<?xml version='1.0'?><osm version='0.6'></osm>\n")
    untagged = tmp_path / "untagged.osm"
    untagged.write_text(
        "<?xml version='1.0'?><osm version='0.6'>"
        "<node id='1' version='1' lat='48.1' lon='11.5'/></osm>\n"
    )
    wrong_type = tmp_path / "map.txt"
    shutil.copy(bundled_maps()["bavaria_small"], wrong_type)
    return {
        "missing": (tmp_path / "nope.osm.pbf", "no such file"),
        "truncated": (truncated, "truncated"),
        "not osm": (not_osm, "not a readable OSM file"),
        "empty file": (empty_file, "empty file"),
        "empty extract": (empty_extract, "empty extract"),
        "no features": (untagged, "no mappable features"),
        "wrong type": (wrong_type, "unknown OSM file type"),
    }


@pytest.mark.parametrize(
    "case",
    ["missing", "truncated", "not osm", "empty file", "empty extract", "no features", "wrong type"],
)
def test_bad_maps_raise_map_error_and_exit_2(tmp_path, capsys, case) -> None:
    path, message = _bad_inputs(tmp_path)[case]
    with pytest.raises(MapError, match=message) as info:
        load_map(path)
    assert path.name in str(info.value)
    assert main(["map-info", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err and "Traceback" not in err


def test_tile_centre_outside_the_map_exits_2(tmp_path, capsys) -> None:
    out = tmp_path / "t.png"
    assert main(["rasterize", "bavaria_small", "--out", str(out), "--center", "5000,0"]) == 2
    err = capsys.readouterr().err
    assert "outside the map" in err and err.count("\n") == 1
    assert not out.exists() and not list(tmp_path.iterdir())


def test_rasterize_writes_tile_and_whole_map(tmp_path, capsys) -> None:
    import cv2

    assert (
        main(
            [
                "rasterize",
                "bavaria_small",
                "--out",
                str(tmp_path / "t.png"),
                "--center",
                "0,0",
                "--half-size",
                "32",
                "--no-legend",
            ]
        )
        == 0
    )
    from rho_track.osm.render import CREDIT_BAND_PX

    tile = cv2.imread(str(tmp_path / "t.png"))
    assert tile.shape[0] == 128 + CREDIT_BAND_PX and tile.shape[1] >= 128
    assert (tile[128:] < 200).any()  # the OSM credit is written under the tile
    assert main(["rasterize", "bavaria_small", "--out", str(tmp_path / "m.png")]) == 0
    m = load_map("bavaria_small")
    img = cv2.imread(str(tmp_path / "m.png"))
    assert img.shape[0] >= m.grid.height and img.shape[1] == m.grid.width + 210  # + legend
    assert "wrote" in capsys.readouterr().out


def test_map_info_json(capsys) -> None:
    import json

    assert main(["map-info", "south_tyrol_small", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["elements"]["building ways"] == 9 and s["elements"]["highway ways"] == 8
    assert s["pixels"]["areas"]["building"] > 0


def test_atomic_outputs_get_the_usual_file_mode(tmp_path) -> None:
    import os

    from rho_track.io_utils import atomic_write_text

    p = atomic_write_text(tmp_path / "x.txt", "hi")
    mask = os.umask(0)
    os.umask(mask)
    assert p.read_text() == "hi" and (p.stat().st_mode & 0o777) == (0o666 & ~mask)
    assert [f.name for f in tmp_path.iterdir()] == ["x.txt"]
