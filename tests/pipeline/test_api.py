"""The Python API: the README's example runs as written, and ``rho_track``'s names are the
pipeline's own objects, imported on first use."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _readme_example() -> str:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Python API", 1)[1]
    m = re.search(r"```python\n(.*?)```", section, re.S)
    assert m, "README: no python block under 'Python API'"
    return m.group(1)


def test_readme_example_runs(
    seq_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "rho-demo").mkdir()
    (tmp_path / "rho-demo" / "sequence.mcap").symlink_to(seq_log)
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        exec(compile(_readme_example(), "README.md", "exec"), {})
    finally:
        os.chdir(cwd)
    pr5, ape = capsys.readouterr().out.split()
    assert 0.0 <= float(pr5) <= 100.0 and float(ape) > 0.0
    out = tmp_path / "api-out"
    for name in ("drive.rho.mcap", "drive.geojson", "report/report.html", "report/report.json"):
        assert (out / name).is_file(), name


def test_api_names_are_the_pipeline_objects_and_import_lazily() -> None:
    import rho_track
    from rho_track.pipeline.localize import Localizer
    from sequences import open_log

    assert rho_track.Localizer is Localizer and rho_track.open_log is open_log
    assert set(rho_track.__all__) == {*rho_track._API, "RhoTrackError", "__version__"}
    assert set(rho_track.__all__) <= set(dir(rho_track))
    with pytest.raises(AttributeError):
        rho_track.nope  # noqa: B018
    # a bare import loads neither torch nor the pipeline
    code = (
        "import sys, rho_track; print('torch' in sys.modules, 'rho_track.pipeline' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]
