"""The pinhole shipping benchmark's bookkeeping: its jobs are the 46 dashcam runs of
bench_faults, a candidate must be calibrated for both cameras, a stopped job is run
again, and the comparison's means and "never worse" misses are the hand-computed ones."""

from __future__ import annotations

import json

import pytest
import torch

from bench import bench_faults
from bench import bench_pinhole_candidate as cand
from rho_track.errors import RhoTrackError
from rho_track.model import RhoModel, make_config
from rho_track.model.checkpoint import save_checkpoint, shipped_checkpoint


def _case(pf: float, filt: float, sm: float, gps: float, f1: float = 50.0, s1: float = 60.0,
          ttl: int = 0) -> dict:  # fmt: skip
    return {
        "per_frame": {"PR@5m": pf, "PR@1m": 10.0},
        "filtered": {"PR@5m": filt, "PR@1m": f1, "ttl": ttl},
        "smoothed": {"PR@5m": sm, "PR@1m": s1},
        "gps": {"PR@5m": gps, "PR@1m": 1.0},
    }


def test_the_jobs_are_the_46_dashcam_runs_of_bench_faults() -> None:
    known = set(bench_faults.CASES) | set(bench_faults.EXTRA_CASES)
    runs = 0
    for name in cand.JOBS:
        cases = cand.job_cases(name)
        assert set(cases) <= known and len(set(cases)) == len(cases)
        runs += len(cases)
    assert runs == 46
    assert cand.job_cases("P1") == [*bench_faults.CASES, *bench_faults.EXTRA_CASES]


def test_compare_gives_the_hand_computed_means_and_misses() -> None:
    base = {
        "P1": {"cases": {"clean": _case(60, 100, 100, 20), "night": _case(50, 95, 100, 20)}},
        "P4": {"cases": {"clean": _case(70, 90, 100, 30)}},
    }
    new = {
        # filtered 80 < max(per_frame 82, gps 20) - 1: a miss; smoothed 100 fine
        "P1": {"cases": {"clean": _case(82, 80, 100, 20, f1=70, s1=90, ttl=3),
                         "night": _case(52, 99, 97.5, 20)}},  # smoothed 97.5 < 99 - 1
        "P4": {"cases": {"clean": _case(72, 92, 100, 30), "kidnap": _case(1, 1, 1, 1)}},
        "P9": {"cases": {"clean": _case(0, 0, 0, 0)}},  # not in the baseline: left out
    }  # fmt: skip
    c = cand.compare(base, new)
    assert c["runs"] == 3 and c["misses"] == 2
    by = {(r["job"], r["case"]): r for r in c["rows"]}
    assert by[("P1", "clean")]["misses"] == ["filtered < max(per_frame, gps) - 1"]
    assert by[("P1", "night")]["misses"] == ["smoothed < filtered - 1"]
    assert by[("P4", "clean")]["misses"] == []
    assert by[("P1", "clean")]["candidate"]["ttl"] == 3
    assert c["means"]["baseline"]["per_frame"] == pytest.approx(60.0)  # (60 + 50 + 70) / 3
    assert c["means"]["candidate"]["per_frame"] == pytest.approx(68.7)  # (82 + 52 + 72) / 3
    assert c["means"]["candidate"]["filtered"] == pytest.approx(90.3)  # (80 + 99 + 92) / 3
    assert c["means"]["candidate"]["filtered@1m"] == pytest.approx(56.7)  # (70 + 50 + 50) / 3
    assert c["means"]["candidate"]["smoothed"] == pytest.approx(99.2)  # (100 + 97.5 + 100) / 3
    report = cand.text(c, "B", "C")
    assert report.count("MISS") == 2 and "below their inputs: 2 of 3" in report


def test_a_stopped_job_is_not_done(tmp_path) -> None:
    p = tmp_path / "P4.json"
    assert not cand.done(p, "P4")  # no file
    p.write_text(json.dumps({"cases": {"clean": {}, "no_odom": {}}}))
    assert not cand.done(p, "P4")  # two of its four cases
    p.write_text(json.dumps({"cases": {c: {} for c in cand.job_cases("P4")}}))
    assert cand.done(p, "P4")
    p.write_text('{"cases": {')  # cut off
    assert not cand.done(p, "P4")


def test_an_uncalibrated_candidate_is_refused_with_the_commands(tmp_path, capsys) -> None:
    cand.check_candidate(shipped_checkpoint("pinhole"))  # both calibrations: passes
    torch.manual_seed(0)
    model = RhoModel(make_config("tiny", {"view_width": 48, "view_height": 32}))
    half = save_checkpoint(tmp_path / "half.safetensors", model,
                           info={"calibration_pinhole": {"temperature": 0.8}})  # fmt: skip
    with pytest.raises(RhoTrackError, match="no panorama calibration; calibrate both"):
        cand.check_candidate(half)
    rc = cand.main([str(half), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1
    assert "rho-track calibrate --checkpoint" in err and not (tmp_path / "out").exists()


def test_finished_jobs_are_not_run_again_and_the_report_is_written(tmp_path, capsys) -> None:
    """An out folder holding every job's full result (here: the shipped checkpoint's own
    records) runs nothing and compares; those records have no run below its inputs."""
    out = tmp_path / "out"
    out.mkdir()
    for name in cand.JOBS:
        (out / f"{name}.json").write_bytes((cand.BASELINE / f"{name}.json").read_bytes())
    rc = cand.main([str(shipped_checkpoint("pinhole")), "--out", str(out)])
    assert rc == 0
    assert "7 of 7 jobs done; running none" in capsys.readouterr().err
    c = json.loads((out / "comparison.json").read_text())
    assert c["runs"] == 46 and c["misses"] == 0
    assert c["means"]["baseline"] == c["means"]["candidate"]
    assert c["means"]["candidate"]["smoothed@1m"] == pytest.approx(79.2, abs=0.05)
    assert (out / "against_baseline.txt").read_text().endswith("below their inputs: 0 of 46\n")
