"""Which topics of a log play which role: the family (Foxglove protobuf or ROS 2 cdr)
from the image topic's encoding, each role's topic (defaults or ``ROLE=TOPIC``
remapping, ``sequences.log.schema.resolve_topics``) and a check of its schema."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from rho_track._logger import logger
from rho_track.errors import LogError
from sequences.log.index import LogIndex, schema_name
from sequences.log.ros2 import ROS2_SCHEMAS
from sequences.log.schema import FOXGLOVE_SCHEMAS, Family, LogTopics, resolve_topics

ENCODING_FAMILY: dict[str, Family] = {"protobuf": "foxglove", "cdr": "ros2"}
_EXPECTED = {"foxglove": FOXGLOVE_SCHEMAS, "ros2": ROS2_SCHEMAS}
_FAMILIES: tuple[Family, ...] = ("foxglove", "ros2")


def select_topics(
    index: LogIndex, topics: LogTopics | Mapping[str, str] | None, path: Path
) -> tuple[Family, LogTopics]:
    """The log's family and topics: the first family whose image topic is present with
    that family's encoding; LogError naming what was looked for otherwise."""
    by_topic = {c.topic: c for c in index.channels.values()}
    tried = []
    for family in _FAMILIES:
        t = resolve_topics(family, topics)
        ch = by_topic.get(t.image)
        tried.append(t.image)
        if ch is not None and ENCODING_FAMILY.get(ch.message_encoding) == family:
            return family, t
    for family in _FAMILIES:
        t = resolve_topics(family, topics)
        ch = by_topic.get(t.image)
        if ch is not None:
            raise LogError(
                f"{path}: image topic {t.image} has message encoding {ch.message_encoding!r} "
                f"(schema {schema_name(index, ch)!r}); expected protobuf or cdr"
            )
    have = sorted(by_topic) or ["none"]
    raise LogError(
        f"{path}: no image topic (looked for {', '.join(dict.fromkeys(tried))}); "
        f"topics in the log: {', '.join(have)}"
    )


def check_topics(index: LogIndex, family: Family, topics: LogTopics, path: Path) -> dict[int, str]:
    """channel id -> role, after checking every present topic's schema."""
    by_topic = {c.topic: c for c in index.channels.values()}
    expected = _EXPECTED[family]
    roles: dict[int, str] = {}
    for role, topic in topics.roles().items():
        ch = by_topic.get(topic)
        if ch is None:
            if role in ("gps", "odom"):
                logger.warning("%s: no %s topic %s; frames have %s=None", path, role, topic, role)
            continue
        name = schema_name(index, ch)
        if ENCODING_FAMILY.get(ch.message_encoding) != family or name != expected[role]:
            raise LogError(
                f"{path}: topic {topic} has schema {name!r} ({ch.message_encoding}); "
                f"expected {expected[role]} for the {role} of a {family} log"
            )
        roles[ch.id] = role
    return roles
