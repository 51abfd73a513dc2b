"""The documents of ``rho-track report`` (rho_track.pipeline.report): the report dict as a
list of blocks (headings, paragraphs, the tables of rho_track.pipeline.report_metrics, lists,
pictures), rendered from the same blocks as report.md and as report.html. The HTML page is
self-contained: inline style, pictures embedded as data URIs, links only to the files
beside it."""

from __future__ import annotations

import base64
import html
from pathlib import Path
from typing import Any

from rho_track._version import __version__
from rho_track.metrics import markdown_table
from rho_track.osm.render import OSM_CREDIT
from rho_track.pipeline.keys import REPORT_TRACKS
from rho_track.pipeline.report_metrics import (
    FALSE_LOCK_M,
    KEYS,
    consistency_table,
    evo_table,
    lock_table,
    no_truth_table,
    odometry_scale_table,
    recall_table,
)

# a document is a list of blocks, rendered as Markdown and as HTML from the same content:
# ("h1" | "h2" | "h3" | "p", text), ("table", markdown table), ("ul", [items]), ("img", png)
Block = tuple[str, Any]


def report_blocks(rep: dict[str, Any], pngs: list[str]) -> list[Block]:
    """The document of the report dict ``rep`` (rho_track.pipeline.report.build_report)
    with the pictures ``pngs`` (file names beside the document)."""
    b: list[Block] = [("h1", "rho-track report")]
    if rep["sequences"]:
        ttl = rep["time_to_localize_frames"]
        b += [
            ("p", f"Sequences with ground truth: {', '.join(rep['sequences'])} "
                  f"({rep['frames']} frames)."),
            ("p", "Recall in % (error strictly below the threshold; a frame without an "
                  "estimate is a failure); median position error and ATE (RMSE, no "
                  "alignment) in metres. gps: the raw fixes, what the localizer gains over "
                  "them (they have no heading)."),
            ("table", recall_table(rep)),
            ("p", "Time to localize (first frame after which the position error stays "
                  "below 5 m, the worst of the sequences that localized; -1: none did): "
                  + ", ".join(f"{k} {v}" for k, v in ttl.items()) + "."
                  + _never_text(rep.get("never_localized", {}))),
            ("h2", "Trajectory metrics (evo)"),
            ("p", "Absolute (APE) and relative pose errors (RPE between frames 10 m apart "
                  "along the ground truth, and between consecutive frames), computed with "
                  "evo on the SE(2) tracks as SE(3) trajectories, over the frames each "
                  "track estimated; "
                  + ("aligned to the truth (Umeyama, no scale)." if _aligned(rep)
                     else "no alignment (the map fixes the frame).")),
            ("table", evo_table(rep["evo"])),
            ("h2", "Covariance consistency"),
            ("p", "NEES = e^T P^-1 e of the position error e with the track's own "
                  "covariance P (gps: the covariance the fixes state). A consistent "
                  "estimate has 95 % of its errors inside its 95 % ellipse and a mean NEES "
                  "of 2; more means over-confident, less under-confident."),
            ("table", consistency_table(rep["consistency"])),
        ]  # fmt: skip
        if len(rep["per_sequence"]) > 1:
            b.append(("h2", "Per sequence"))
            for name, e in rep["per_sequence"].items():
                rows = {k: e[k] for k in REPORT_TRACKS if k in e}
                b += [("h3", name), ("table", markdown_table(rows, [*KEYS, "ate_m"])),
                      ("table", evo_table(e["evo"]))]  # fmt: skip
    if rep.get("global_search"):
        b += [("h2", "Global search (no GPS)"),
              ("p", "Logs localized without a prior position: per log the frames the search "
                    "reported searching (the published covariance then is the spread of its "
                    "hypotheses) and localized, the first localized frame (-1: never), the "
                    f"false locks (frames reported localized more than {FALSE_LOCK_M:g} m "
                    "off) and the filtered track's PR@5m over the localized frames."),
              ("table", lock_table(rep["global_search"]))]  # fmt: skip
    no_gt = rep.get("without_ground_truth", {})
    if no_gt:
        b += [("h2", "Without ground truth"),
              ("p", "No recall for these logs: what they show is how far each track is from "
                    "the GPS fixes (which have their own errors) and how confident the "
                    "localizer was (the 1-sigma of its position).")]  # fmt: skip
        for name, e in no_gt.items():
            b += [("h3", name), ("p", f"{e['frames']} frames, {e['frames_with_gps']} with a "
                                      "GPS fix."), ("table", no_truth_table(e))]  # fmt: skip
    if rep.get("odometry_scale"):
        b += [("h2", "Odometry scale"),
              ("p", "The factor each log's odometry distances were multiplied by: the "
                    "particle filter's final estimate and the smoother's own (1.02: the "
                    "odometry reads 2 % short)."),
              ("table", odometry_scale_table(rep["odometry_scale"]))]  # fmt: skip
    if rep.get("notes"):
        items = [f"{name}: {n}" for name, notes in rep["notes"].items() for n in notes]
        b += [("h2", "Notes"), ("ul", items)]
    if pngs:
        b.append(("h2", "Plots"))
        b += [("img", p) for p in pngs]
    b.append(("p", f"rho-track {__version__}. Map pictures: map data {OSM_CREDIT} (ODbL)."))
    return b


def _never_text(never: dict[str, list[str]]) -> str:
    parts = [f"{k}: {', '.join(v)}" for k, v in never.items() if v]
    return (
        (" Never localized (error never stays below 5 m): " + "; ".join(parts) + ".")
        if parts
        else ""
    )


def _aligned(rep: dict[str, Any]) -> bool:
    return any(bool(s and s.get("aligned")) for s in rep.get("evo", {}).values())


def to_markdown(blocks: list[Block]) -> str:
    """The document as Markdown (report.md)."""
    out: list[str] = []
    for kind, v in blocks:
        if kind in ("h1", "h2", "h3"):
            out += ["#" * int(kind[1]) + " " + v, ""]
        elif kind == "p":
            out += [v, ""]
        elif kind == "table":
            out += [v]
        elif kind == "ul":
            out += [f"- {i}" for i in v] + [""]
        elif kind == "img":
            out += [f"![{v}]({v})", ""]
    return "\n".join(out)


def _html_table(md: str) -> str:
    rows = [ln.strip().strip("|").split("|") for ln in md.strip().splitlines()]
    head, body = rows[0], rows[2:]
    th = "".join(f"<th>{html.escape(c.strip())}</th>" for c in head)
    trs = "".join("<tr>" + "".join(f"<td>{html.escape(c.strip())}</td>" for c in r) + "</tr>"
                  for r in body)  # fmt: skip
    return f"<table><thead><tr>{th}</tr></thead><tbody>{trs}</tbody></table>"


_STYLE = """body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;
color:#222}table{border-collapse:collapse;margin:.6em 0 1.2em}th,td{border:1px solid #ccc;
padding:.25em .6em;text-align:right}td:first-child,th:first-child{text-align:left}
th{background:#f3f3f3}img{max-width:100%;border:1px solid #ddd}figure{margin:1em 0}
figcaption{font-size:.85em;color:#555}"""


def to_html(blocks: list[Block], folder: Path) -> str:
    """The document as a self-contained page (report.html in ``folder``): inline style,
    pictures embedded as data URIs (each also linked to its file beside the page), links
    only to files that exist."""
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>rho-track report</title><style>{_STYLE}</style></head><body>",
    ]
    for kind, v in blocks:
        if kind in ("h1", "h2", "h3"):
            parts.append(f"<{kind}>{html.escape(v)}</{kind}>")
        elif kind == "p":
            parts.append(f"<p>{html.escape(v)}</p>")
        elif kind == "table":
            parts.append(_html_table(v))
        elif kind == "ul":
            parts.append("<ul>" + "".join(f"<li>{html.escape(i)}</li>" for i in v) + "</ul>")
        elif kind == "img":
            data = base64.b64encode((folder / v).read_bytes()).decode("ascii")
            name = html.escape(v)
            parts.append(f'<figure><a href="{name}"><img src="data:image/png;base64,{data}" '
                         f'alt="{name}"></a><figcaption>{name}</figcaption></figure>')  # fmt: skip
    links = [n for n in ("report.json", "report.md") if (folder / n).exists()]
    if links:
        parts.append("<p>" + " | ".join(f'<a href="{n}">{n}</a>' for n in links) + "</p>")
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"
