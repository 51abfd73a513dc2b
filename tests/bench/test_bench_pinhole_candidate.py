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
    """An out folder bound to the shipped checkpoint and holding every job's full result
    (the records of the shipped checkpoint's weights) runs nothing and compares; those
    records have no run below its inputs."""
    out = tmp_path / "out"
    shipped = shipped_checkpoint("pinhole")
    cand.claim(out, shipped)
    for name in cand.JOBS:
        (out / f"{name}.json").write_bytes((cand.BASELINE / f"{name}.json").read_bytes())
    rc = cand.main([str(shipped), "--out", str(out)])
    assert rc == 0
    assert "7 of 7 jobs done; running none" in capsys.readouterr().err
    c = json.loads((out / "comparison.json").read_text())
    assert c["runs"] == 46 and c["misses"] == 0
    assert c["means"]["baseline"] == c["means"]["candidate"]
    assert c["means"]["candidate"]["smoothed@1m"] == pytest.approx(79.2, abs=0.05)
    assert (out / "against_baseline.txt").read_text().endswith("below their inputs: 0 of 46\n")


def test_an_out_folder_holds_one_candidate(tmp_path, capsys) -> None:
    """Runs of one checkpoint are never reported as another's: a folder bound to another
    file, or holding results nobody bound it to, is refused with one line and exit 2."""
    out = tmp_path / "out"
    cand.claim(out, shipped_checkpoint("pinhole"))
    cand.claim(out, shipped_checkpoint("pinhole"))  # the same file again: fine
    other = shipped_checkpoint("equirectangular")  # calibrated for both cameras too
    assert cand.main([str(other), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "holds the runs of another candidate" in err and len(err.strip().splitlines()) == 1
    loose = tmp_path / "loose"
    loose.mkdir()
    (loose / "P1.json").write_text("{}")
    with pytest.raises(RhoTrackError, match="unknown checkpoint"):
        cand.claim(loose, other)


def test_a_malformed_result_is_one_line_and_exit_2(tmp_path, capsys) -> None:
    out = tmp_path / "out"
    shipped = shipped_checkpoint("pinhole")
    cand.claim(out, shipped)
    for name in cand.JOBS:
        (out / f"{name}.json").write_bytes((cand.BASELINE / f"{name}.json").read_bytes())
    broken = json.loads((out / "P4.json").read_text())
    del broken["cases"]["clean"]["gps"]
    (out / "P4.json").write_text(json.dumps(broken))
    assert cand.main([str(shipped), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("bench_pinhole_candidate: ") and "P4.json" in err[-1]


def test_a_failed_job_is_exit_1_and_the_rest_is_still_reported(tmp_path, monkeypatch) -> None:
    out = tmp_path / "out"
    shipped = shipped_checkpoint("pinhole")
    cand.claim(out, shipped)
    for name in [n for n in cand.JOBS if n != "P7"]:
        (out / f"{name}.json").write_bytes((cand.BASELINE / f"{name}.json").read_bytes())
    ran = []
    monkeypatch.setattr(cand, "run_job", lambda n, *a: ran.append(n) or (n, 1, 0.0))
    assert cand.main([str(shipped), "--out", str(out)]) == 1
    assert ran == ["P7"]
    c = json.loads((out / "comparison.json").read_text())
    assert c["runs"] == 42  # P7's four cases missing


def test_each_job_command_is_one_bench_faults_accepts(tmp_path, monkeypatch) -> None:
    """bench_faults parses every job's arguments and reaches its run with them."""
    seen = []

    def run_region(region, frames, sequence, cases, log, save, cfg, checkpoint, camera,
                   route, height, keep):  # fmt: skip
        seen.append({"region": region, "sequence": sequence, "cases": cases, "route": route,
                     "checkpoint": checkpoint, "camera": camera, "keep": keep,
                     "threads": cfg.threads})  # fmt: skip
        raise RhoTrackError("stop here")

    monkeypatch.setattr(bench_faults, "run_region", run_region)
    for name in cand.JOBS:
        args = cand.job_command(name, tmp_path / "c.safetensors", tmp_path, keep=True)
        assert bench_faults.main(args) == 2
    assert len(seen) == len(cand.JOBS)
    assert all(s["checkpoint"] == tmp_path / "c.safetensors" for s in seen)
    assert all(s["camera"] == "pinhole" and s["threads"] == 1 for s in seen)
    assert [s["cases"] for s in seen] == [cand.job_cases(n) for n in cand.JOBS]
    assert [(s["region"], s["sequence"], s["route"]) for s in seen[2:4]] == [
        ("helsinki", 100, "feature_poor"),
        ("helsinki", 103, "any"),
    ]
    assert seen[-1]["keep"] == tmp_path / "P7"
