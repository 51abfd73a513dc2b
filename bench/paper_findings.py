"""Reproduce the RHO paper's findings on our synthetic data, one training budget for all.

Every row is a real run of the two public commands (``rho-track train`` then
``rho-track evaluate``) with the same data, seed, batch size, learning rate and number of
optimizer steps; only the model (preset / ``--set`` override) or the training variations
change. Rows run in a queue over ``--workers`` processes of one thread each; a row whose
outputs exist is skipped, so an interrupted study resumes where it stopped. The tables go
to ``docs/PAPER_FINDINGS.md`` next to the numbers the RHO paper reports.

    python -m bench.paper_findings --dataset /work/data/helsinki_synth_v1 \
        --runs /work/data/paper_findings --steps 360
    python -m bench.paper_findings ... --report-only   # tables from finished rows only
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rho_track.io_utils import atomic_write_text
from sequences.variations import NAMES as ALL_VARIATIONS


@dataclass(frozen=True)
class Row:
    name: str
    label: str
    preset: str
    overrides: tuple[str, ...] = ()
    train_variations: str = "clean"
    eval_all: bool = False  # evaluate every variation (robustness rows)


# queue order = priority: the rows most tables need come first
ROWS = (
    Row("rho_clean", "RHO (SUM 3 x 120 deg + front pinhole, POF)", "tiny", eval_all=True),
    Row("orienternet_120", "OrienterNet, 120 deg pinhole", "orienternet_120"),
    Row("rho_all", "RHO trained on all variations", "tiny", train_variations="all", eval_all=True),
    Row("fusion_none", "RHO, no fusion (panorama branch alone)", "tiny", ("fusion=none",)),
    Row("orienternet_90", "OrienterNet, 90 deg pinhole", "orienternet_90"),
    Row("orienternet_raw360", "OrienterNet, raw 360 deg panorama", "orienternet_raw360"),
    Row("fusion_prior_theta", "RHO, Prior_theta fusion", "tiny", ("fusion=prior_theta",)),
    Row("fusion_prior_uv", "RHO, Prior_uv fusion", "tiny", ("fusion=prior_uv",)),
    Row("views_4", "RHO, merge of 4 x 90 deg", "tiny", ("num_views=4",)),
    Row("views_6", "RHO, merge of 6 x 60 deg", "tiny", ("num_views=6",)),
    Row("views_9", "RHO, merge of 9 x 40 deg", "tiny", ("num_views=9",)),
)

PAPER = {  # the RHO paper's table: PR@1/3/5 m | OR@1/3/5 deg (CV-RHO clean; Washington)
    "orienternet_90": "18.02 / 58.37 / 71.04 \\| 27.72 / 63.86 / 77.50",
    "orienternet_120": "21.83 / 66.16 / 78.03 \\| 35.02 / 74.89 / 85.62",
    "orienternet_raw360": "3.79 / 19.35 / 28.78 \\| 10.29 / 28.43 / 36.87",
    "rho_clean": "24.59 / 73.55 / 84.36 \\| 43.46 / 83.61 / 90.44",
    "fusion_none": "14.44 / 68.14 / 80.60 \\| 18.61 / 51.47 / 69.87",
    "fusion_prior_uv": "11.93 / 59.47 / 77.38 \\| 30.29 / 73.13 / 85.14",
    "fusion_prior_theta": "13.66 / 68.63 / 81.76 \\| 32.15 / 78.21 / 88.69",
    "fusion_pof": "14.53 / 70.33 / 83.16 \\| 37.39 / 82.96 / 91.21",
    "views_9": "PR@5 6.39",
    "views_6": "PR@5 7.34",
    "views_4": "PR@5 34.22",
    "views_3": "PR@5 80.60",
}


@dataclass(frozen=True)
class Study:
    dataset: str
    runs: Path
    steps: int
    epochs: int
    batch_size: int
    lr: float
    seed: int
    val_frames: int
    eval_frames: int
    eval_frames_variations: int

    def train_cmd(self, row: Row) -> list[str]:
        cmd = [
            *_cli(),
            "train",
            "--dataset",
            self.dataset,
            "--out",
            str(self.runs / row.name),
            "--preset",
            row.preset,
            "--variations",
            row.train_variations,
            "--batch-size",
            str(self.batch_size),
            "--lr",
            str(self.lr),
            "--max-steps",
            str(self.steps),
            "--max-epochs",
            str(self.epochs),
            "--limit-train-batches",
            str(self.steps // self.epochs),
            "--patience",
            str(self.epochs),  # the budget, not early stopping, ends every run
            "--val-frames",
            str(self.val_frames),
            "--seed",
            str(self.seed),
            "--accelerator",
            "cpu",
        ]
        for o in row.overrides:
            cmd += ["--set", o]
        return cmd

    def eval_cmds(self, row: Row) -> list[tuple[Path, list[str]]]:
        model = str(self.runs / row.name / "model.safetensors")
        out = [(self.runs / row.name / "eval_clean", "clean", self.eval_frames)]
        if row.eval_all:
            out.append((self.runs / row.name / "eval_all", "all", self.eval_frames_variations))
        return [
            (
                d,
                [
                    *_cli(),
                    "evaluate",
                    "--checkpoint",
                    model,
                    "--dataset",
                    self.dataset,
                    "--splits",
                    "val",
                    "--variations",
                    v,
                    "--max-frames",
                    str(n),
                    "--out",
                    str(d),
                ],
            )
            for d, v, n in out
        ]


def _cli() -> list[str]:
    return [sys.executable, "-m", "rho_track.cli"]


def _run(cmd: list[str], log: Path) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    with open(log, "a") as f:
        f.write("$ " + " ".join(cmd) + "\n")
        f.flush()
        rc = subprocess.call(cmd, stdout=f, stderr=subprocess.STDOUT, env=env)
    if rc:
        raise RuntimeError(f"{' '.join(cmd[2:5])} failed (exit {rc}); see {log}")


def run_row(study: Study, row: Row) -> str:
    d = study.runs / row.name
    d.mkdir(parents=True, exist_ok=True)
    log = d / "study.log"
    t0 = time.time()
    info = d / "train_info.json"
    if not (info.exists() and json.loads(info.read_text()).get("global_steps") == study.steps):
        _run(study.train_cmd(row), log)
    t1 = time.time()
    for out, cmd in study.eval_cmds(row):
        if not (out / "evaluation.json").exists():
            _run(cmd, log)
    return f"{row.name}: train {(t1 - t0) / 60:.1f} min, eval {(time.time() - t1) / 60:.1f} min"


# ---------------------------------------------------------------- report


def _load(runs: Path, name: str, which: str = "eval_clean") -> dict[str, Any] | None:
    p = runs / name / which / "evaluation.json"
    return json.loads(p.read_text())["results"]["val"] if p.exists() else None


def _info(runs: Path, name: str) -> dict[str, Any]:
    p = runs / name / "train_info.json"
    return json.loads(p.read_text()) if p.exists() else {}


def _loss(info: dict[str, Any]) -> str:
    loss = info.get("best_val_loss")
    return f"{loss:.2f}" if loss is not None else "?"


def _fmt(m: dict[str, float], keys: tuple[str, ...]) -> str:
    return " / ".join(f"{m[k]:.2f}" for k in keys)


PR = ("PR@1m", "PR@3m", "PR@5m")
OR = ("OR@1deg", "OR@3deg", "OR@5deg")


def _main_rows(runs: Path, names: list[tuple[str, str, str]]) -> list[str]:
    lines = [
        "| row | ours: PR@1/3/5 m | ours: OR@1/3/5 deg | val NLL | train min | paper: PR \\| OR |",
        "|---|---|---|---|---|---|",
    ]
    for name, label, paper_key in names:
        r = _load(runs, name)
        info = _info(runs, name)
        if r is None:
            lines.append(f"| {label} | not run | | | | {PAPER.get(paper_key, '')} |")
            continue
        c = r["clean"]
        lines.append(
            f"| {label} | {_fmt(c, PR)} | {_fmt(c, OR)} | {_loss(info)} "
            f"| {info.get('train_minutes', '?')} | {PAPER.get(paper_key, '')} |"
        )
    return lines


def budget_table(runs_dirs: list[Path]) -> list[str]:
    """Rows trained in several studies of different budgets: recall against steps."""
    lines = [
        "| row | steps | PR@1/3/5 m | OR@1/3/5 deg | val NLL | train min |",
        "|---|---|---|---|---|---|",
    ]
    for row in ROWS:
        found = []
        for runs in runs_dirs:
            r, info = _load(runs, row.name), _info(runs, row.name)
            if r is not None:
                found.append((info.get("global_steps", 0), r["clean"], info))
        if len(found) < 2:
            continue
        for steps, c, info in sorted(found, key=lambda f: f[0]):
            lines.append(
                f"| {row.label} | {steps} | {_fmt(c, PR)} | {_fmt(c, OR)} | {_loss(info)} "
                f"| {info.get('train_minutes', '?')} |"
            )
    return lines


# the clean-evaluation tables: (title, [(row, label or None for the row's, paper key or None)])
SECTIONS: tuple[tuple[str, tuple[tuple[str, str | None, str | None], ...]], ...] = (
    (
        "Approaches",
        tuple(
            (n, None, None)
            for n in ("orienternet_90", "orienternet_120", "orienternet_raw360", "rho_clean")
        ),
    ),
    (
        "Fusion ablation",
        (
            ("fusion_none", "no fusion (panorama branch alone)", None),
            ("fusion_prior_uv", "Prior_uv", None),
            ("fusion_prior_theta", "Prior_theta", None),
            ("rho_clean", "POF (RHO)", "fusion_pof"),
        ),
    ),
    (
        "Merge shapes of the SUM panorama branch",
        (
            ("views_9", "9 x 40 deg", None),
            ("views_6", "6 x 60 deg", None),
            ("views_4", "4 x 90 deg", None),
            ("rho_clean", "3 x 120 deg (RHO)", "views_3"),
        ),
    ),
)


def report(study: Study, also: list[Path] | None = None) -> str:
    runs = study.runs
    by = {r.name: r for r in ROWS}
    first = _info(runs, "rho_clean")
    hw = first.get("hardware", "?")
    meta_path = Path(study.dataset, "dataset.json")
    samples = study.steps * study.batch_size
    passes = ""
    if meta_path.exists():  # absent when the tables are rebuilt from copied runs
        n_train = int(json.loads(meta_path.read_text())["splits"]["train"]["frames"])
        passes = f", {samples / n_train:.2f} passes over the {n_train} training frames"
    lines = [
        "# The paper's findings, reproduced on our synthetic data",
        "",
        "Every row is one `rho-track train` run of the **same budget** — "
        f"{study.steps} optimizer steps of batch {study.batch_size} "
        f"(= {samples} samples{passes}), Adam lr {study.lr}, seed {study.seed}, "
        "validation-best checkpoint — followed by `rho-track evaluate` on the validation split "
        f"(K = 256 rotations; {study.eval_frames} clean frames per row, "
        f"{study.eval_frames_variations} frames per variation in the robustness table; the "
        "GPS-prior offsets are the same frames and offsets for every model). Data: "
        "`helsinki_synth_v1` (docs/MODEL_CARD.md). Hardware: "
        f"{hw}; rows run in parallel, one thread each. Recall in %; the paper's numbers "
        "(RHO's own) are on CV-RHO / Washington and a far larger budget, so only the "
        "*ordering* of the rows is comparable, not the values. `val NLL`: the best "
        f"validation loss of the run (nats, {study.val_frames} validation frames at K = 64; "
        "chance is ln(64 x 128 x 128) = 13.86). With "
        f"{study.eval_frames} frames a recall near 30 % has a binomial standard error of "
        f"{100 * (0.3 * 0.7 / study.eval_frames) ** 0.5:.1f} points: differences below ~10 "
        "points are within noise.",
        "",
        "Produced by",
        "",
        "```",
        f"python -m bench.paper_findings --dataset DATASET --runs RUNS --steps {study.steps}",
        "```",
    ]
    for title, entries in SECTIONS:
        rows = [(n, label or by[n].label, key or n) for n, label, key in entries]
        lines += ["", f"## {title} (train clean, evaluate clean)", "", *_main_rows(runs, rows)]
    lines += ["", "## Robustness (evaluate each variation)", ""]
    tables = {n: _load(runs, n, "eval_all") for n in ("rho_clean", "rho_all")}
    if any(t is not None for t in tables.values()):
        lines += [
            "| variation | train clean: PR@1/3/5 m | OR@1/3/5 deg "
            "| train all: PR@1/3/5 m | OR@1/3/5 deg |",
            "|---|---|---|---|---|",
        ]
        noisy = [v for v in ALL_VARIATIONS if v != "clean"]
        for t in tables.values():
            if t is not None and all(v in t for v in noisy):
                t["mean of the noisy variations"] = {
                    k: sum(t[v][k] for v in noisy) / len(noisy) for k in (*PR, *OR)
                }
        for v in (*ALL_VARIATIONS, "mean of the noisy variations", "average degradation"):
            cells = []
            for t in tables.values():
                cells += [_fmt(t[v], PR), _fmt(t[v], OR)] if t and v in t else ["not run", ""]
            lines.append(f"| {v} | " + " | ".join(cells) + " |")
        lines += [
            "",
            "Paper, RHO trained clean, average degradation PR@1/3/5: -5.97 / -12.01 / -10.69.",
        ]
    else:
        lines.append("not run")
    if also:
        lines += [
            "",
            "## Recall against the training budget",
            "",
            "Train clean, evaluate clean; the same rows trained from scratch with other "
            "`--steps` (same validation cadence of "
            f"{study.steps // study.epochs} steps, same seed).",
            "",
            *budget_table([runs, *also]),
        ]
    return "\n".join(lines) + "\n"


NOTES_MARKER = "<!-- notes: written by hand, kept when the tables are regenerated -->"


def write_report(study: Study, out: str, also: list[Path] | None = None) -> None:
    """The tables, followed by the hand-written notes of an existing file (if any)."""
    text = report(study, also)
    old = Path(out).read_text() if Path(out).exists() else ""
    if NOTES_MARKER in old:
        text += "\n" + NOTES_MARKER + old.split(NOTES_MARKER, 1)[1]
    atomic_write_text(out, text)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--runs", required=True, help="folder of the run folders")
    ap.add_argument("--steps", type=int, default=360)
    ap.add_argument("--epochs", type=int, default=3, help="validations within the budget")
    ap.add_argument("--batch-size", type=int, default=4)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--val-frames", type=int, default=48)
    ap.add_argument("--eval-frames", type=int, default=80)
    ap.add_argument("--eval-frames-variations", type=int, default=48)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--only", default="", help="comma list of row names")
    ap.add_argument("--report-only", action="store_true")
    ap.add_argument(
        "--also-runs",
        action="append",
        default=[],
        help="runs folder of a study of another budget (report: recall against steps)",
    )
    ap.add_argument("--out", default="docs/PAPER_FINDINGS.md")
    a = ap.parse_args(argv)
    if not a.report_only and not Path(a.dataset, "dataset.json").exists():
        print(f"error: {a.dataset}: not a synth-dataset folder (no dataset.json)", file=sys.stderr)
        return 2
    study = Study(
        a.dataset,
        Path(a.runs),
        a.steps,
        a.epochs,
        a.batch_size,
        a.lr,
        a.seed,
        a.val_frames,
        a.eval_frames,
        a.eval_frames_variations,
    )
    rows = [r for r in ROWS if not a.only or r.name in a.only.split(",")]
    if not a.report_only:
        study.runs.mkdir(parents=True, exist_ok=True)
        with ThreadPoolExecutor(a.workers) as pool:
            futures = [pool.submit(run_row, study, r) for r in rows]
            for f in futures:
                try:
                    print(f.result(), flush=True)
                except RuntimeError as e:
                    print(f"error: {e}", file=sys.stderr, flush=True)
                write_report(study, a.out, [Path(p) for p in a.also_runs])
    write_report(study, a.out, [Path(p) for p in a.also_runs])
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
