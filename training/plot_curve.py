"""The training curve of the shipped model, all runs and sittings joined:
validation NLL and recall against optimizer steps, written to docs/training_curve.png.

    .venv/bin/python training/plot_curve.py

Runs, in order: the first run (docs/train_tiny_metrics.csv, steps 0-1186, validated on the
first machine's render of the dataset) and the continued run training/tiny_v2 (one
metrics_session*.csv per sitting, its steps counted on from 1,187; validated on this
machine's render, where the starting weights score init_val.json), then training/tiny_v3
(warm-started from tiny_v2's epoch 2 with per-frame input normalization, its steps counted
on from tiny_v2's 2,042). A render change moves the level of the curve (the same weights:
10.34 vs 8.83 nats), so the runs are drawn as separate series.
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rho_track.io_utils import atomic_write_bytes  # noqa: E402
from rho_track.pipeline.plots import Series, line_chart, stack  # noqa: E402

FIRST = ROOT / "docs" / "train_tiny_metrics.csv"
RUN = ROOT / "training" / "tiny_v2"
OFFSET = 1187  # steps of the first run
RUN3 = ROOT / "training" / "tiny_v3"
OFFSET3 = OFFSET + 855  # ... and of tiny_v2 up to the epoch tiny_v3 starts from


def val_rows(path: Path, offset: int) -> list[dict[str, float]]:
    rows = []
    with open(path) as f:
        for r in csv.DictReader(f):
            if r.get("val/loss"):
                rows.append(
                    {k: float(v) for k, v in r.items() if v} | {"step": int(r["step"]) + 1 + offset}
                )
    return rows


def main() -> None:
    first = val_rows(FIRST, 0)
    init = json.loads((RUN / "init_val.json").read_text())
    cont = [{"step": OFFSET, **init}]
    for p in sorted(RUN.glob("metrics_session*.csv")):
        cont += val_rows(p, OFFSET)
    cont.sort(key=lambda r: r["step"])
    third = []
    if (RUN3 / "init_val.json").exists():
        third = [{"step": OFFSET3, **json.loads((RUN3 / "init_val.json").read_text())}]
        for p in sorted(RUN3.glob("metrics_session*.csv")):
            third += val_rows(p, OFFSET3)
        third.sort(key=lambda r: r["step"])

    def series(rows, key, colour, style="line"):
        return Series(
            np.array([r["step"] for r in rows], float),
            np.array([r[key] for r in rows]),
            colour,
            style,
        )

    nll = line_chart(
        {
            "first run (render 1)": series(first, "val/loss", (200, 120, 40)),
            "continued run tiny_v2 (render 2)": series(cont, "val/loss", (40, 40, 200)),
            **(
                {"tiny_v3, per-frame normalization": series(third, "val/loss", (40, 160, 40))}
                if third
                else {}
            ),
        },
        "validation NLL of the true pose (nats, 120 frames, all variations)",
        "optimizer steps (batch 4)",
        "NLL",
        ylim=(6.0, 14.0),
    )
    rec = line_chart(
        {
            "PR@5m first run": series(first, "val/PR@5m", (200, 120, 40)),
            "OR@5deg first run": series(first, "val/OR@5deg", (200, 120, 40), "dots"),
            "PR@5m tiny_v2": series(cont, "val/PR@5m", (40, 40, 200)),
            "OR@5deg tiny_v2": series(cont, "val/OR@5deg", (40, 40, 200), "dots"),
            **(
                {
                    "PR@5m tiny_v3": series(third, "val/PR@5m", (40, 160, 40)),
                    "OR@5deg tiny_v3": series(third, "val/OR@5deg", (40, 160, 40), "dots"),
                }
                if third
                else {}
            ),
        },
        "validation recall (%)",
        "optimizer steps (batch 4)",
        "%",
        ylim=(0.0, 100.0),
    )
    ok, png = cv2.imencode(".png", stack([nll, rec]))
    assert ok
    out = atomic_write_bytes(ROOT / "docs" / "training_curve.png", png.tobytes())
    print("wrote", out, "last:", (third or cont)[-1])


if __name__ == "__main__":
    main()
