"""Which topics of a log play which role: the family (Foxglove protobuf or ROS 2 cdr)
from the image topic's encoding, each role's topic (defaults, ``ROLE=TOPIC`` remapping,
else found by its schema) and a check of its schema.

A role the user did not name whose default topic is absent is looked up by schema: the
one topic of an image (CompressedImage or raw Image), GNSS-fix or camera-info schema
(for camera info, the one beside the image topic when there are several), and ``/tf``
(tf2_msgs/TFMessage, the ``odom -> base_link`` transform) for odometry. Several image
candidates are an error naming them; several of another role leave it absent with a
warning; odometry and ground truth share a schema and are never guessed from it; topics
under /rho/ (rho-track's outputs) are never candidates.
"""

from __future__ import annotations

import dataclasses
import posixpath
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from rho_track._logger import logger
from rho_track.errors import LogError
from sequences.log.ros2 import ROS2_SCHEMAS
from sequences.log.schema import FOXGLOVE_SCHEMAS, Family, LogTopics, resolve_topics

ENCODING_FAMILY: dict[str, Family] = {"protobuf": "foxglove", "cdr": "ros2"}
_EXPECTED: dict[Family, Mapping[str, tuple[str, ...]]] = {
    "foxglove": FOXGLOVE_SCHEMAS,
    "ros2": ROS2_SCHEMAS,
}
_FAMILIES: tuple[Family, ...] = ("foxglove", "ros2")
_FOUND_BY_SCHEMA = ("image", "gps", "calibration", "odom")


@dataclass(frozen=True)
class ChannelView:
    """A topic of the log (over all its files): schema name, message encoding, count."""

    topic: str
    schema: str
    encoding: str
    messages: int | None = None  # None when unknown (no summary)


def _user_roles(topics: LogTopics | Mapping[str, str] | None) -> set[str]:
    if topics is None:
        return set()
    if isinstance(topics, LogTopics):
        return {f.name for f in dataclasses.fields(topics)}
    return set(topics)


def _of_schema(channels: Sequence[ChannelView], family: Family, role: str) -> list[ChannelView]:
    names = _EXPECTED[family][role]
    return [c for c in channels if c.schema in names and ENCODING_FAMILY.get(c.encoding) == family]


def _found(
    channels: Sequence[ChannelView], family: Family, role: str, near: str, path: Path
) -> str | None:
    """The topic of ``role`` found by schema, None if there is none; LogError naming
    them if there are several. rho-track's own outputs (/rho/...) are never inputs."""
    cands = [c for c in _of_schema(channels, family, role) if not c.topic.startswith("/rho/")]
    if role == "odom":  # only the tf tree; an Odometry topic could be the ground truth
        cands = [c for c in cands if c.topic in ("/tf", "tf")]
    if role == "calibration" and len(cands) > 1:
        beside = posixpath.join(posixpath.dirname(near.rstrip("/")), "camera_info")
        cands = [c for c in cands if c.topic == beside] or cands
    if not cands:
        return None
    if len(cands) > 1:
        names = ", ".join(c.topic for c in cands)
        raise LogError(
            f"{path}: several {role} topics ({names}); choose one with --topic {role}=TOPIC"
        )
    return cands[0].topic


def select_topics(
    channels: Sequence[ChannelView],
    topics: LogTopics | Mapping[str, str] | None,
    path: Path,
) -> tuple[Family, LogTopics]:
    """The log's family and topics: the first family whose image topic (given, default,
    or the one image topic found by schema) is present with that family's encoding;
    LogError naming what was looked for otherwise."""
    by_topic = {c.topic: c for c in channels}
    given = _user_roles(topics)
    tried = []
    for family in _FAMILIES:
        t = resolve_topics(family, topics)
        if t.image not in by_topic and "image" not in given:
            found = _found(channels, family, "image", t.image, path)
            if found is not None:
                t = dataclasses.replace(t, image=found)
        ch = by_topic.get(t.image)
        tried.append(t.image)
        if ch is not None and ENCODING_FAMILY.get(ch.encoding) == family:
            return family, _complete(channels, family, t, given, path)
    for family in _FAMILIES:
        t = resolve_topics(family, topics)
        ch = by_topic.get(t.image)
        if ch is not None:
            raise LogError(
                f"{path}: image topic {t.image} has message encoding {ch.encoding!r} "
                f"(schema {ch.schema!r}); expected protobuf or cdr"
            )
    have = sorted(by_topic) or ["none"]
    raise LogError(
        f"{path}: no image topic (looked for {', '.join(dict.fromkeys(tried))}); "
        f"topics in the log: {', '.join(have)}; name it with --topic image=TOPIC"
    )


def _complete(
    channels: Sequence[ChannelView], family: Family, t: LogTopics, given: set[str], path: Path
) -> LogTopics:
    """``t`` with the roles the user did not name and whose default topic is absent
    found by schema where that is unambiguous."""
    by_topic = {c.topic for c in channels}
    changes = {}
    for role in _FOUND_BY_SCHEMA:
        topic = getattr(t, role)
        if role in given or topic in by_topic:
            continue
        try:
            found = _found(channels, family, role, t.image, path)
        except LogError as e:  # ambiguous: the role stays absent, as without the lookup
            logger.warning("%s; none used", e)
            continue
        if found is not None:
            changes[role] = found
    if changes:
        logger.info(
            "%s: topics found by schema: %s",
            path, ", ".join(f"{r}={tp}" for r, tp in changes.items()),
        )  # fmt: skip
    return dataclasses.replace(t, **changes)


def check_topics(
    channels: Sequence[ChannelView], family: Family, topics: LogTopics, path: Path
) -> dict[str, tuple[str, ...]]:
    """topic -> its roles (one topic may serve two, e.g. odometry read as ground truth),
    after checking every present topic's schema."""
    by_topic = {c.topic: c for c in channels}
    expected = _EXPECTED[family]
    roles: dict[str, tuple[str, ...]] = {}
    for role, topic in topics.roles().items():
        ch = by_topic.get(topic)
        if ch is None:
            if role in ("gps", "odom"):
                logger.warning("%s: no %s topic %s; frames have %s=None", path, role, topic, role)
            continue
        if ENCODING_FAMILY.get(ch.encoding) != family or ch.schema not in expected[role]:
            raise LogError(
                f"{path}: topic {topic} has schema {ch.schema!r} ({ch.encoding}); "
                f"expected {' or '.join(expected[role])} for the {role} of a {family} log"
            )
        roles[topic] = (*roles.get(topic, ()), role)
    return roles
