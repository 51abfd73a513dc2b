"""``rho-track log-info``: what a sequence log holds, read without decoding images."""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

from sequences.log.reader import open_log
from sequences.log.schema import LogTopics

ORIGIN_SOURCES = {
    "metadata": "from the log's metadata",
    "given": "as given (--origin)",
    "first_gps_fix": "WARNING: the first GPS fix (no metadata, no --origin)",
}


@dataclass(frozen=True)
class LogInfo:
    path: str
    family: str  # foxglove | ros2
    profile: str  # the MCAP header's profile
    topics: list[dict[str, Any]]  # topic, schema, encoding, messages (None when unknown)
    frames: int
    start_ns: int | None
    end_ns: int | None
    duration_s: float
    camera_model: str
    image_size: tuple[int, int] | None  # (width, height) of the first frame
    origin: tuple[float, float]  # (lat, lon) of the ENU frame
    origin_source: str  # metadata | given | first_gps_fix
    files: list[str]  # the MCAP files (several for a split rosbag2)
    ground_truth_refused: str | None  # why the ground truth was left out, when it was
    bbox_latlon: (
        tuple[float, float, float, float] | None
    )  # GPS (lat_min, lon_min, lat_max, lon_max)
    bbox_enu_m: tuple[float, float, float, float] | None  # GPS (x_min, y_min, x_max, y_max)
    gps_fixes: int
    has_odometry: bool
    has_ground_truth: bool
    truncated: bool
    meta: dict[str, Any]

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def log_info(
    path: str | os.PathLike[str],
    topics: LogTopics | Mapping[str, str] | None = None,
    origin: tuple[float, float] | None = None,
) -> LogInfo:
    """One streaming pass over the log without decoding images (image sizes come from the
    JPEG/PNG headers or the raw layout)."""
    reader = open_log(path, decode_images=False, topics=topics, origin=origin)
    n = fixes = 0
    start = end = None
    size = None
    has_gt = has_odom = False
    lat_lo = lon_lo = x_lo = y_lo = math.inf
    lat_hi = lon_hi = x_hi = y_hi = -math.inf
    last_fix_t = None
    for fr in reader:
        n += 1
        start = fr.timestamp_ns if start is None else start
        end = fr.timestamp_ns
        if size is None:
            size = (fr.camera.width, fr.camera.height)
        has_gt |= fr.ground_truth is not None
        has_odom |= fr.odom is not None
        g = fr.gps
        if g is not None and g.timestamp_ns != last_fix_t:
            last_fix_t = g.timestamp_ns
            fixes += 1
            lat_lo, lat_hi = min(lat_lo, g.lat), max(lat_hi, g.lat)
            lon_lo, lon_hi = min(lon_lo, g.lon), max(lon_hi, g.lon)
            x_lo, x_hi = min(x_lo, g.xy[0]), max(x_hi, g.xy[0])
            y_lo, y_hi = min(y_lo, g.xy[1]), max(y_hi, g.xy[1])
    channels = [
        {"topic": t, "schema": s, "encoding": e, "messages": c} for t, s, e, c in reader.channels()
    ]
    m = reader.meta
    return LogInfo(
        path=str(path),
        family=reader.family,
        profile=reader.header_profile,
        topics=channels,
        frames=n,
        start_ns=start,
        end_ns=end,
        duration_s=0.0 if start is None or end is None else (end - start) / 1e9,
        camera_model=m.camera_model,
        image_size=size,
        origin=(m.origin_lat, m.origin_lon),
        origin_source=reader.origin_source,
        files=[str(f) for f in reader.files],
        ground_truth_refused=reader.ground_truth_refused,
        bbox_latlon=(lat_lo, lon_lo, lat_hi, lon_hi) if fixes else None,
        bbox_enu_m=(x_lo, y_lo, x_hi, y_hi) if fixes else None,
        gps_fixes=fixes,
        has_odometry=has_odom,
        has_ground_truth=has_gt,
        truncated=reader.truncated,
        meta={
            "source": m.source,
            "name": m.name,
            "camera_height_m": m.camera_height_m,
            **m.extra,
        },
    )


def format_log_info(info: LogInfo) -> str:
    lines = [
        f"log:          {info.path}",
        f"family:       {info.family} (profile {info.profile or '-'})"
        + ("  [TRUNCATED: valid prefix only]" if info.truncated else ""),
        f"frames:       {info.frames}, duration {info.duration_s:.2f} s",
        f"camera:       {info.camera_model}"
        + (f", {info.image_size[0]} x {info.image_size[1]} px" if info.image_size else ""),
        f"origin:       {info.origin[0]:.7f}, {info.origin[1]:.7f} (lat, lon), "
        + ORIGIN_SOURCES.get(info.origin_source, info.origin_source),
    ]
    if len(info.files) > 1:
        lines.insert(1, f"files:        {len(info.files)} ({', '.join(info.files)})")
    if info.bbox_latlon and info.bbox_enu_m:
        a, b, c, d = info.bbox_latlon
        x0, y0, x1, y1 = info.bbox_enu_m
        lines.append(f"GPS bbox:     lat {a:.7f}..{c:.7f}, lon {b:.7f}..{d:.7f}")
        lines.append(
            f"              ENU x {x0:.1f}..{x1:.1f} m, y {y0:.1f}..{y1:.1f} m "
            f"({info.gps_fixes} fixes)"
        )
    else:
        lines.append("GPS bbox:     no GPS fixes")
    odom = "yes" if info.has_odometry else "no"
    if info.has_odometry and info.meta.get("odometry_source"):
        odom += f" ({info.meta['odometry_source'].replace('_', ' ')})"
    lines.append(f"odometry:     {odom}")
    gt = "yes" if info.has_ground_truth else "no"
    if info.ground_truth_refused:
        gt = f"REFUSED: {info.ground_truth_refused}"
    lines.append(f"ground truth: {gt}")
    lines.append(
        f"source:       {info.meta.get('source', '')} {info.meta.get('name', '')}".rstrip()
    )
    lines.append("topics:")
    for t in info.topics:
        count = "?" if t["messages"] is None else str(t["messages"])
        lines.append(f"  {t['topic']:<28} {t['schema']:<34} {t['encoding']:<9} {count:>7} msgs")
    return "\n".join(lines)
