"""``docs/foxglove_layout.json``: the Foxglove layout for result logs parses, its panel tree and
its configs name the same panels, and every topic it names is one a result log can hold."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

LAYOUT = Path(__file__).resolve().parents[2] / "docs" / "foxglove_layout.json"
RESULT_TOPICS = {"/camera/image", "/tf", "/rho/map", "/rho/likelihood", "/rho/pose/per_frame",
                 "/rho/pose/filtered", "/rho/pose/smoothed", "/ground_truth/pose",
                 "/rho/particles", "/gps", "/rho/fix/per_frame", "/rho/fix/filtered",
                 "/rho/fix/smoothed", "/rho/log"}  # fmt: skip


@pytest.fixture(scope="module")
def layout() -> dict[str, Any]:
    data = json.loads(LAYOUT.read_text(encoding="utf-8"))
    assert isinstance(data, dict)
    return data


def leaves(node: Any) -> list[str]:
    """The panel ids of a react-mosaic tree: a leaf is an id, a split has first and second."""
    if isinstance(node, str):
        return [node]
    assert isinstance(node, dict) and node["direction"] in ("row", "column"), node
    return leaves(node["first"]) + leaves(node["second"])


def named_topics(configs: dict[str, Any]) -> set[str]:
    """The keys of each panel's ``topics``/``topicColors``/``topicConfig``, its disabled, image
    and follow topics, and the part before the first '.' of each Plot message path."""
    out: set[str] = set()
    for config in configs.values():
        for key in ("topics", "topicColors", "topicConfig"):
            out |= set(config.get(key, {}))
        out |= set(config.get("disabledTopics", []))
        image = config.get("imageMode", {})
        out |= {v for v in (config.get("followTopic"), image.get("imageTopic")) if v}
        out |= {p["value"].split(".", 1)[0] for p in config.get("paths", [])}
    return out


def test_panels_in_tree_match_configs(layout: dict[str, Any]) -> None:
    ids = leaves(layout["layout"])
    assert len(ids) == len(set(ids))
    assert set(ids) == set(layout["configById"])
    assert {i.split("!", 1)[0] for i in ids} == {"Image", "Map", "3D", "Plot"}


def test_every_named_topic_is_a_result_topic(layout: dict[str, Any]) -> None:
    topics = named_topics(layout["configById"])
    assert topics <= RESULT_TOPICS, topics - RESULT_TOPICS
    assert {"/camera/image", "/rho/map", "/rho/pose/filtered", "/rho/fix/filtered"} <= topics


def test_panel_settings(layout: dict[str, Any]) -> None:
    by_kind = {i.split("!", 1)[0]: c for i, c in layout["configById"].items()}
    scene, plot = by_kind["3D"], by_kind["Plot"]
    assert (scene["followTf"], scene["fixedFrame"]) == ("base_link", "map")
    assert scene["topics"]["/rho/map"]["colorMode"] == "rgba-fields"
    assert scene["topics"]["/rho/likelihood"]["colorMap"] == "turbo"
    assert by_kind["Map"]["layer"] == "map"
    assert all(p["timestampMethod"] == "receiveTime" for p in plot["paths"])
