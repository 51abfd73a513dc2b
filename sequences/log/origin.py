"""Where a log's ENU frame is (docs/ARCHITECTURE.md, Sequence logs): the origin in its
``rho_track.sequence`` metadata record; without one, ``origin`` as given (``--origin
LAT,LON``); else the first GPS fix, with a warning. ``SequenceMeta.extra["origin_source"]``
says which of the last two (``given`` or ``first_gps_fix``); log-info and the report
repeat it.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path

from rho_track._logger import logger
from rho_track.errors import LogError
from sequences.frame import CameraModel, SequenceMeta
from sequences.log.schema import METADATA_NAME, AuxMsg, Family, FixMsg, ImageMsg, meta_from_record


def log_meta(
    path: Path,
    record: Mapping[str, str] | None,
    origin: tuple[float, float] | None,
    family: Family,
    has_calibration: bool,
    gps: Iterable[ImageMsg | AuxMsg],
) -> SequenceMeta:
    """The SequenceMeta of the log at ``path``: its metadata ``record`` (``origin`` is then
    ignored, with a warning where it differs), else a meta placed at ``origin`` or at the
    first fix with a position among the log's ``gps`` records (read only then), with the
    camera model the presence of a calibration topic implies. Raises LogError for a bad
    record, or when nothing places the log."""
    if record is not None:
        try:
            meta = meta_from_record(record)
        except ValueError as e:
            raise LogError(f"{path}: {e}") from None
        if origin is not None and tuple(origin) != (meta.origin_lat, meta.origin_lon):
            logger.warning(
                "%s: --origin ignored: the log's %s metadata places its ENU frame at "
                "%.7f, %.7f", path, METADATA_NAME, meta.origin_lat, meta.origin_lon,
            )  # fmt: skip
        return meta
    model: CameraModel = "pinhole" if has_calibration else "equirectangular"
    cam = "a calibration topic is present" if has_calibration else "no calibration topic"
    if origin is not None:
        lat, lon, source = float(origin[0]), float(origin[1]), "given"
        logger.info("%s: no %s metadata; origin %.7f, %.7f as given", path,
                    METADATA_NAME, lat, lon)  # fmt: skip
    else:
        fix = next((m for m in gps if isinstance(m, FixMsg) and m.has_position), None)
        if fix is None:
            raise LogError(
                f"{path}: no {METADATA_NAME!r} metadata record and no GPS fix: cannot place "
                "the log (give its ENU origin with --origin LAT,LON)"
            )
        lat, lon, source = float(fix.lat), float(fix.lon), "first_gps_fix"
        logger.warning(
            "%s: no %s metadata and no --origin; origin at the first GPS fix "
            "(%.7f, %.7f), camera model %s (%s)",
            path, METADATA_NAME, lat, lon, model, cam,
        )  # fmt: skip
    return SequenceMeta(
        origin_lat=lat,
        origin_lon=lon,
        camera_model=model,
        camera_height_m=float("nan"),
        source=family,
        name=path.name.removesuffix(".mcap"),
        extra={"origin_source": source},
    )
