"""The training curve of the shipped model, all runs and sittings joined:
validation NLL and recall against optimizer steps, written to docs/training_curve.png.

    .venv/bin/python training/plot_curve.py

Runs, in order: the first run (docs/train_tiny_metrics.csv, steps 0-1186, validated on the
first machine's render of the dataset) and the continued run training/tiny_v2 (one
metrics_<date>.csv per sitting, its steps counted on from 1,187; validated on this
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

from matplotlib.figure import Figure

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rho_track.pipeline.plots import save_png  # noqa: E402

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
    for p in sorted(RUN.glob("metrics_*.csv")):
        cont += val_rows(p, OFFSET)
    cont.sort(key=lambda r: r["step"])
    third = []
    if (RUN3 / "init_val.json").exists():
        third = [{"step": OFFSET3, **json.loads((RUN3 / "init_val.json").read_text())}]
        for p in sorted(RUN3.glob("metrics_*.csv")):
            third += val_rows(p, OFFSET3)
        third.sort(key=lambda r: r["step"])

    runs = [("first run (render 1)", first, "#c87828"),
            ("continued run tiny_v2 (render 2)", cont, "#2828c8"),
            ("tiny_v3, per-frame normalization", third, "#28a028")]  # fmt: skip
    fig = Figure(figsize=(9.0, 7.5), layout="constrained")
    ax0, ax1 = fig.subplots(2, 1, sharex=True)
    for name, rows, colour in runs:
        if not rows:
            continue
        steps = [r["step"] for r in rows]
        ax0.plot(steps, [r["val/loss"] for r in rows], "-o", color=colour, markersize=3,
                 label=name)  # fmt: skip
        ax1.plot(steps, [r["val/PR@5m"] for r in rows], "-o", color=colour, markersize=3,
                 label=f"PR@5m {name.split(',')[0]}")  # fmt: skip
        ax1.plot(steps, [r["val/OR@5deg"] for r in rows], ":s", color=colour, markersize=3,
                 label=f"OR@5deg {name.split(',')[0]}")  # fmt: skip
    ax0.set(ylabel="NLL (nats)",
            title="validation NLL of the true pose (120 frames, all variations)")  # fmt: skip
    ax1.set(ylabel="recall (%)", ylim=(0, 100), xlabel="optimizer steps (batch 4)",
            title="validation recall")  # fmt: skip
    for ax in (ax0, ax1):
        ax.grid(True, color="#e0e0e0")
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    out = save_png(fig, ROOT / "docs" / "training_curve.png")
    print("wrote", out, "last:", (third or cont)[-1])


if __name__ == "__main__":
    main()
