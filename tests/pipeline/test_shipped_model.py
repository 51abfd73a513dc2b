"""The shipped checkpoint against its model card: on the pipeline tests' seeded
mini-sequence, every recall is at most two frames (12.5 points of 16) below the card's
regression table (docs/MODEL_CARD.md, "Regression check")."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from rho_track.pipeline.localize import LocalizeResult
from rho_track.pipeline.report import build_report, read_result
from tests.conftest import FRAMES

CARD = Path(__file__).resolve().parents[2] / "docs" / "MODEL_CARD.md"
TOLERANCE = 2 * 100.0 / FRAMES  # two frames of the mini-sequence, in recall points


def card_table() -> dict[str, dict[str, float]]:
    """The rows of the card's regression table: ``{track: {metric: recall}}``."""
    lines = CARD.read_text().splitlines()
    start = lines.index("<!-- regression-table -->") + 1
    header = [c.strip() for c in lines[start].strip("|").split("|")]
    rows: dict[str, dict[str, float]] = {}
    for line in lines[start + 2 :]:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in line.strip("|").split("|")]
        rows[cells[0]] = {k: float(v) for k, v in zip(header[1:], cells[1:], strict=True)}
    return rows


@pytest.mark.skipif(
    bool(os.environ.get("RHO_TRACK_TEST_CHECKPOINT")), reason="the card is the shipped model's"
)
def test_shipped_checkpoint_is_no_worse_than_its_model_card(localized: LocalizeResult) -> None:
    card = card_table()
    assert set(card) == {"per_frame", "filtered", "smoothed"} and FRAMES == 16
    rep = build_report([read_result(localized.path)])
    worse = {
        (track, k): (rep[track][k], want)
        for track, row in card.items()
        for k, want in row.items()
        if rep[track][k] < want - TOLERANCE
    }
    assert not worse, f"recalls below the model card (got, card): {worse}"
