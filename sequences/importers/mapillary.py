"""Import Mapillary sequences (API v4 image metadata + images) into sequence logs.

Input folder layouts (both may be mixed):

- ``<id>.json`` beside ``<id>.jpg`` for every image (one record per file), or
- one JSON file holding a list of image records, or the API's ``{"data": [...]}`` envelope.

Images are ``<id>.jpg`` / ``.jpeg`` / ``.png`` in the same folder; their bytes are copied
into the log unchanged (no re-encoding). Fields used: ``id``, ``sequence``, ``captured_at``
(ms), ``geometry`` (raw GPS, GeoJSON point [lon, lat]), ``computed_geometry`` (SfM),
``compass_angle``, ``computed_compass_angle``, ``computed_rotation`` (OpenSfM axis-angle,
world -> camera), ``altitude``, ``computed_altitude``, ``camera_type``, ``camera_parameters``
(focal normalized by the larger image side, k1, k2), ``width``, ``height``.

One log per sequence, frames ordered by ``captured_at``, ENU origin at the first frame's raw
GPS position:

- /gps from the raw ``geometry`` and ``altitude`` (0 if absent); Mapillary gives no
  accuracy, so the covariance is ``diag(gps_sigma_m^2, gps_sigma_m^2, gps_sigma_up_m^2)``.
- /ground_truth/pose from ``computed_geometry`` + ``computed_compass_angle`` (or, when that
  is missing, the heading of the camera's optical axis from ``computed_rotation``); frames
  without a computed pose have no ground truth.
- /odom: Mapillary has no odometry, and by default the log has none (images and GPS, as
  Mapillary gives them). With ``simulate_odometry`` (``--simulate-odometry``) it is
  simulated from consecutive computed poses, the same poses the ground truth comes from, so
  the metadata marks it (``odometry_source = simulated_from_ground_truth``) and ``report``
  says so beside every number made with it. The odometry frame starts at (0, 0, 0) and
  each relative motion ``(forward, left, dyaw)`` =
  ``between(gt[i-1], gt[i])`` gets optional noise from the one simulated-odometry model of
  ``sequences.noise`` (``OdomNoiseModel``, presets ``ODOM_PRESETS``: none, low, high):
  ``sigma_fwd = sigma_left = translation_sigma_m + translation_sigma * |step|``,
  ``sigma_dyaw = sigma_h + heading_sigma_per_deg * |dyaw|``. A frame without a computed
  pose has no odometry; the chain continues across it (the motion is taken between the
  computed poses around the gap). The noise model is stored in the metadata record.
- camera_type perspective -> pinhole (K from the focal, cx, cy = ((w-1)/2, (h-1)/2), D =
  (k1, k2, 0, 0)); spherical / equirectangular -> equirectangular panorama (its centre
  column is the compass heading, matching rho-track's convention); fisheye -> undistorted
  to a pinhole image of the same size through OpenCV's fisheye model (OpenSfM's fisheye
  ``theta_d = theta (1 + k1 theta^2 + k2 theta^4)`` is OpenCV's with k3 = k4 = 0; the new
  K keeps only valid pixels, ``balance`` 0) and re-encoded as JPEG; the log then holds
  the undistorted K and no distortion.

Nothing is dropped silently: every skipped image is counted by reason in the report.
"""

from __future__ import annotations

import json
import math
import re
from collections import Counter, defaultdict
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from rho_track._logger import logger
from rho_track.errors import ConfigError, LogError
from rho_track.geo import LocalFrame, between, compose, wrap_yaw
from sequences.frame import CameraInfo, CameraModel, Frame, GpsFix, SequenceMeta
from sequences.log.schema import image_size
from sequences.log.writer import LogWriter
from sequences.noise import (
    ODOM_PRESETS,
    OdomNoiseModel,
    draw_odometry_errors,
    perturb_increments,
)

CAMERA_MODELS: dict[str, CameraModel] = {
    "perspective": "pinhole",
    "spherical": "equirectangular",
    "equirectangular": "equirectangular",
    "fisheye": "pinhole",  # undistorted on import
}
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")


@dataclass(frozen=True)
class _Image:
    id: str
    sequence: str
    t_ms: int
    lat: float
    lon: float
    alt: float
    computed: tuple[float, float] | None  # (lat, lon)
    computed_yaw: float | None
    model: CameraModel
    params: tuple[float, ...]
    path: Path
    fisheye: bool = False


@dataclass
class ImportReport:
    outputs: list[tuple[Path, str, int]] = field(default_factory=list)  # (log, sequence, frames)
    skipped: Counter[str] = field(default_factory=Counter)  # reason -> images
    notes: Counter[str] = field(default_factory=Counter)  # kept, but with something missing
    ignored_files: list[str] = field(default_factory=list)  # JSON files that hold no records

    def lines(self) -> list[str]:
        out = [f"wrote {p} (sequence {s}, {n} frames)" for p, s, n in self.outputs]
        out += [f"skipped {n} image(s): {why}" for why, n in sorted(self.skipped.items())]
        out += [f"note: {n} frame(s) {what}" for what, n in sorted(self.notes.items())]
        out += [f"ignored {name}: not a JSON image record or list" for name in self.ignored_files]
        return out


def _finite(*v: Any) -> bool:
    return all(isinstance(x, int | float) and math.isfinite(x) for x in v)


def _num(v: Any) -> float | None:
    """A finite JSON number as float, else None (bool is not a number here)."""
    if isinstance(v, bool) or not _finite(v):
        return None
    return float(v)


def _point(g: Any) -> tuple[float, float] | None:
    """GeoJSON point -> (lat, lon), None when absent or invalid."""
    if not isinstance(g, dict) or not isinstance(g.get("coordinates"), list | tuple):
        return None
    c = g["coordinates"]
    if len(c) < 2 or not _finite(c[0], c[1]) or abs(c[1]) > 90 or abs(c[0]) > 180:
        return None
    return float(c[1]), float(c[0])


def yaw_from_rotation(rvec: Any) -> float | None:
    """Compass heading of the optical axis of an OpenSfM camera (axis-angle, world ENU ->
    camera x right, y down, z forward), or None."""
    if not isinstance(rvec, list | tuple) or len(rvec) != 3 or not _finite(*rvec):
        return None
    R, _ = cv2.Rodrigues(np.asarray(rvec, np.float64).reshape(3, 1))
    z = R[2]  # optical axis in the world frame (row 3 of world->camera)
    if math.hypot(z[0], z[1]) < 1e-6:
        return None
    return float(wrap_yaw(math.degrees(math.atan2(z[0], z[1]))))


def _load_records(folder: Path, report: ImportReport) -> list[dict[str, Any]]:
    records: list[dict[str, Any]] = []
    for p in sorted(folder.glob("*.json")):
        try:
            obj = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            logger.warning("%s: not readable JSON (%s); ignored", p, e)
            report.ignored_files.append(p.name)
            continue
        if isinstance(obj, dict) and isinstance(obj.get("data"), list):
            items = obj["data"]
        elif isinstance(obj, list):
            items = obj
        elif isinstance(obj, dict) and "id" in obj:
            items = [obj]
        else:
            logger.warning("%s: neither an image record, a list, nor {'data': [...]}; ignored", p)
            report.ignored_files.append(p.name)
            continue
        bad = [r for r in items if not isinstance(r, dict)]
        report.skipped["metadata entry is not a JSON object"] += len(bad)
        records.extend(r for r in items if isinstance(r, dict))
    return records


def _parse(rec: dict[str, Any], images: dict[str, Path], report: ImportReport) -> _Image | None:
    sid = rec.get("id")
    if not isinstance(sid, str | int) or isinstance(sid, bool):
        report.skipped["metadata without id"] += 1
        return None
    sid = str(sid)
    seq = rec.get("sequence")
    if isinstance(seq, dict):  # the API can expand the field to {"id": ...}
        seq = seq.get("id")
    if not isinstance(seq, str | int) or not str(seq):
        report.skipped["metadata without sequence"] += 1
        return None
    t = _num(rec.get("captured_at"))
    if t is None or t < 0:
        report.skipped["metadata without a valid captured_at"] += 1
        return None
    raw = _point(rec.get("geometry"))
    if raw is None:
        report.skipped["metadata without valid raw geometry (NaN or missing coordinates)"] += 1
        return None
    cam = rec.get("camera_type", "perspective")
    if cam not in CAMERA_MODELS:
        report.skipped[f"unknown camera_type {cam!r}"] += 1
        return None
    model = CAMERA_MODELS[cam]
    params: tuple[float, ...] = ()
    if model == "pinhole":
        cp = rec.get("camera_parameters")
        if not isinstance(cp, list | tuple) or not cp or not _finite(*cp) or cp[0] <= 0:
            report.skipped[f"{cam} camera without valid camera_parameters"] += 1
            return None
        params = tuple(float(v) for v in cp) + (0.0,) * max(0, 3 - len(cp))
    path = images.get(sid)
    if path is None:
        report.skipped["image file missing"] += 1
        return None
    computed = _point(rec.get("computed_geometry"))
    yaw = _num(rec.get("computed_compass_angle"))
    if yaw is None:
        yaw = yaw_from_rotation(rec.get("computed_rotation"))
    alt = _num(rec.get("altitude"))
    return _Image(
        id=sid,
        sequence=str(seq),
        t_ms=int(t),
        lat=raw[0],
        lon=raw[1],
        alt=0.0 if alt is None else alt,
        computed=computed,
        computed_yaw=None if yaw is None else float(wrap_yaw(yaw)),
        model=model,
        params=params,
        path=path,
        fisheye=cam == "fisheye",
    )


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", name)


def _camera(img: _Image, w: int, h: int) -> CameraInfo:
    if img.model == "equirectangular":
        return CameraInfo("equirectangular", w, h)
    f = img.params[0] * max(w, h)
    K = np.array([[f, 0.0, (w - 1) / 2], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]])
    return CameraInfo("pinhole", w, h, K, (img.params[1], img.params[2], 0.0, 0.0))


def undistort_fisheye(
    rgb: np.ndarray, K: np.ndarray, k1: float, k2: float
) -> tuple[np.ndarray, np.ndarray]:
    """A fisheye image (OpenCV's model, D = (k1, k2, 0, 0)) -> the pinhole image of the
    same size and its K (only valid pixels: ``balance`` 0)."""
    h, w = rgb.shape[:2]
    D = np.array([k1, k2, 0.0, 0.0])
    K_new = cv2.fisheye.estimateNewCameraMatrixForUndistortRectify(
        K, D, (w, h), np.eye(3), balance=0.0
    )
    m1, m2 = cv2.fisheye.initUndistortRectifyMap(K, D, np.eye(3), K_new, (w, h), cv2.CV_16SC2)
    out = cv2.remap(rgb, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    return np.ascontiguousarray(out), np.asarray(K_new, np.float64)


def _meta(
    seq: str,
    imgs: list[_Image],
    noise: OdomNoiseModel,
    seed: int,
    gps_sigma: tuple[float, float],
    camera_height_m: float,
    simulate_odometry: bool,
) -> SequenceMeta:
    extra = {"gps_sigma_m": json.dumps(list(gps_sigma))}
    if simulate_odometry:
        extra.update({
            "odometry_source": "simulated_from_ground_truth",
            "odom_noise": json.dumps({**asdict(noise), "seed": seed}),
            "odom_model": "between consecutive computed poses, odom frame starts at (0, 0, 0)",
        })  # fmt: skip
    if any(i.fisheye for i in imgs):
        extra["fisheye"] = "undistorted to pinhole on import (OpenCV fisheye model, balance 0)"
    return SequenceMeta(
        origin_lat=imgs[0].lat,
        origin_lon=imgs[0].lon,
        camera_model=imgs[0].model,
        camera_height_m=camera_height_m,
        source="mapillary",
        name=seq,
        extra=extra,
    )


def _write_sequence(
    seq: str,
    imgs: list[_Image],
    out: Path,
    noise: OdomNoiseModel,
    seed: int,
    gps_sigma: tuple[float, float],
    camera_height_m: float,
    simulate_odometry: bool,
    report: ImportReport,
) -> int:
    enu = LocalFrame(imgs[0].lat, imgs[0].lon)
    cov = np.diag([gps_sigma[0] ** 2, gps_sigma[0] ** 2, gps_sigma[1] ** 2])
    meta = _meta(seq, imgs, noise, seed, gps_sigma, camera_height_m, simulate_odometry)
    rng = np.random.default_rng(seed)
    s, sh = draw_odometry_errors(noise, rng)
    prev_gt: np.ndarray | None = None
    odom: np.ndarray = np.zeros(3)
    n = 0
    missing = "without computed pose (no ground truth" + (
        ", no odometry)" if simulate_odometry else ")"
    )
    with LogWriter(out, meta) as w:
        for img in imgs:
            try:
                data = img.path.read_bytes()
            except OSError:
                report.skipped["image file unreadable"] += 1
                continue
            size = image_size(data)
            flag = cv2.IMREAD_COLOR if img.fisheye else cv2.IMREAD_REDUCED_GRAYSCALE_8
            decoded = cv2.imdecode(np.frombuffer(data, np.uint8), flag)
            if size is None or decoded is None:
                report.skipped["image does not decode"] += 1
                continue
            t_ns = img.t_ms * 1_000_000
            gt = None
            if img.computed is not None and img.computed_yaw is not None:
                xy = enu.to_enu_xy(*img.computed)
                gt = np.array([xy[0], xy[1], img.computed_yaw])
            odom_i = None
            if gt is not None:
                if prev_gt is not None:
                    d = between(prev_gt, gt)
                    if not noise.is_zero:
                        d = perturb_increments(d, s, sh, noise, rng)[0]
                    odom = compose(odom, d)
                prev_gt = gt
                odom_i = odom.copy() if simulate_odometry else None
            else:
                report.notes[missing] += 1
            gxy = enu.to_enu_xy(img.lat, img.lon)
            gps = GpsFix(t_ns, img.lat, img.lon, img.alt, (float(gxy[0]), float(gxy[1])), cov)
            camera = _camera(img, *size)
            if img.fisheye:
                assert camera.K is not None
                rgb, K = undistort_fisheye(decoded[:, :, ::-1], camera.K, *camera.D[:2])
                camera = CameraInfo("pinhole", size[0], size[1], K, ())
                w.write(Frame(n, t_ns, rgb, camera, gps, odom_i, gt))
                report.notes["fisheye, undistorted to pinhole"] += 1
            else:
                frame = Frame(n, t_ns, None, camera, gps, odom_i, gt)
                fmt = "png" if data[:4] == b"\x89PNG" else "jpeg"
                w.write(frame, image_bytes=data, image_format=fmt)
            n += 1
        if n == 0:
            w.abort()
    return n


def import_mapillary(
    folder: str | Path,
    out: str | Path,
    *,
    odom_noise: OdomNoiseModel | None = None,
    odom_seed: int = 0,
    simulate_odometry: bool = False,
    gps_sigma_m: float = 5.0,
    gps_sigma_up_m: float = 10.0,
    camera_height_m: float = 1.5,
) -> ImportReport:
    """Import every sequence in ``folder``. A single sequence goes to ``out``; several go
    to ``<out stem>_<sequence id><suffix>`` beside it. No /odom unless
    ``simulate_odometry`` (then with ``odom_noise``, seeded by ``odom_seed``). Raises
    LogError if nothing usable."""
    if odom_noise is not None and not odom_noise.is_zero and not simulate_odometry:
        raise ConfigError("odometry noise needs simulated odometry (--simulate-odometry)")
    d = Path(folder)
    if not d.is_dir():
        raise LogError(f"{d}: not a folder")
    out = Path(out)
    report = ImportReport()
    files = [p for p in sorted(d.iterdir()) if p.suffix.lower() in IMAGE_SUFFIXES]
    images = {p.stem: p for p in files}
    records = _load_records(d, report)
    if not records:
        raise LogError(f"{d}: no Mapillary image metadata (*.json) found")
    parsed: dict[str, _Image] = {}
    for rec in records:
        img = _parse(rec, images, report)
        if img is None:
            continue
        if img.id in parsed:
            report.skipped["duplicate metadata for an id"] += 1
            continue
        parsed[img.id] = img
    unused = len(set(images) - {str(r.get("id")) for r in records})
    report.skipped["image file without metadata"] += unused
    by_seq: dict[str, list[_Image]] = defaultdict(list)
    for img in parsed.values():
        by_seq[img.sequence].append(img)
    if not by_seq:
        raise LogError(f"{d}: no usable images ({'; '.join(report.lines()) or 'none found'})")
    for seq in sorted(by_seq):
        imgs = sorted(by_seq[seq], key=lambda i: (i.t_ms, i.id))
        models = Counter(i.model for i in imgs)
        model = models.most_common(1)[0][0]
        kept, last_t = [], None
        for i in imgs:
            if i.model != model:
                report.skipped[f"camera model differs from the rest of sequence {seq}"] += 1
            elif i.t_ms == last_t:
                report.skipped["same captured_at as the previous image of its sequence"] += 1
            else:
                kept.append(i)
                last_t = i.t_ms
        target = out if len(by_seq) == 1 else out.with_name(f"{out.stem}_{_safe(seq)}{out.suffix}")
        n = _write_sequence(
            seq, kept, target, odom_noise or ODOM_PRESETS["none"], odom_seed,
            (gps_sigma_m, gps_sigma_up_m), camera_height_m, simulate_odometry, report,
        )  # fmt: skip
        if n:
            report.outputs.append((target, seq, n))
    report.skipped = Counter({k: v for k, v in report.skipped.items() if v})
    if not report.outputs:
        raise LogError(f"{d}: no usable images ({'; '.join(report.lines())})")
    for line in report.lines()[len(report.outputs) :]:
        logger.warning("%s: %s", d, line)
    return report
