"""The image variations: one interface, seeded, the paper's exact ones exact, and
structure kept (edge overlap with the clean image above a justified threshold)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from rho_track.errors import ConfigError
from sequences import variations as V
from sequences.synth.render import render_panorama, sample_appearance

# Edge-overlap threshold. The chance level of the boundary F-measure (2 px tolerance) is
# measured on the same panorama turned by 90 degrees (np.roll by W/4: the same image
# statistics, horizon and road edges, unrelated structure) and on a panorama from another
# place: 0.3-0.4 on this town, since every street panorama shares a horizon and kerb lines.
# A variation keeps structure when its F-measure is >= 0.5 and beats the chance level by
# >= 0.15. On these scenes the variations score 0.55-1.0 (snow lowest: it whitens the ground
# and veils the distance; the paper's exact oe/mb ~0.8-0.9; unrelated images <= 0.41).
MIN_OVERLAP = 0.5
MIN_ABOVE_CHANCE = 0.15


@pytest.fixture(scope="module")
def scenes(town_scene):
    rng = np.random.default_rng(0)
    w = town_scene.world
    a = render_panorama(w, (30.0, 1.5, 90.0), 2.3, sample_appearance(rng), rng, 512, 256)
    b = render_panorama(w, (-100.0, 50.0, 0.0), 2.3, sample_appearance(rng), rng, 512, 256)
    return a, b


def test_names_and_unknown() -> None:
    assert V.names() == V.NAMES == ("clean", "rain", "snow", "fog", "night", "oe", "ue", "mb")
    with pytest.raises(ConfigError, match="unknown variation"):
        V.get("hail")


def test_exact_paper_variations(scenes) -> None:
    img = scenes[0].image
    rng = np.random.default_rng(0)
    x = img.astype(np.float32)
    np.testing.assert_array_equal(
        V.apply("oe", img, rng), np.clip(x * 2.5, 0, 255).astype(np.uint8)
    )
    np.testing.assert_array_equal(V.apply("ue", img, rng), (x * 0.25).astype(np.uint8))
    k = np.zeros((10, 10), np.float32)
    k[5, :] = 0.1
    want = cv2.filter2D(img, -1, k, borderType=cv2.BORDER_REFLECT)
    np.testing.assert_array_equal(V.apply("mb", img, rng), want)
    np.testing.assert_array_equal(V.apply("clean", img, rng), img)


@pytest.mark.parametrize("name", V.NAMES)
def test_deterministic_shape_and_input_untouched(scenes, name: str) -> None:
    pano = scenes[0]
    before = pano.image.copy()
    a = V.apply(name, pano.image, np.random.default_rng(5), pano.depth)
    b = V.apply(name, pano.image, np.random.default_rng(5), pano.depth)
    assert a.dtype == np.uint8 and a.shape == pano.image.shape
    assert a.tobytes() == b.tobytes()
    np.testing.assert_array_equal(pano.image, before)
    if name in ("rain", "snow", "fog", "night"):
        c = V.apply(name, pano.image, np.random.default_rng(6), pano.depth)
        assert a.tobytes() != c.tobytes()
        assert V.apply(name, pano.image, np.random.default_rng(5)).shape == a.shape  # no depth


@pytest.mark.parametrize("name", V.NAMES)
def test_structure_kept(scenes, name: str) -> None:
    clean, other = scenes
    turned = np.roll(clean.image, clean.image.shape[1] // 4, axis=1)
    chance = max(V.edge_overlap(clean.image, turned), V.edge_overlap(clean.image, other.image))
    assert chance < 0.45
    out = V.apply(name, clean.image, np.random.default_rng(1), clean.depth)
    f = V.edge_overlap(clean.image, out)
    assert f >= MIN_OVERLAP and f >= chance + MIN_ABOVE_CHANCE, (name, f, chance)


def test_fog_follows_koschmieder(scenes) -> None:
    pano = scenes[0]
    out = V.apply("fog", pano.image, np.random.default_rng(2), pano.depth).astype(np.float32)
    img = pano.image.astype(np.float32)
    finite = np.isfinite(pano.depth)
    near = finite & (pano.depth < 5.0)
    far = finite & (pano.depth > 60.0)
    assert near.sum() > 100 and far.sum() > 100
    diff = np.abs(out - img).mean(axis=2)
    assert diff[near].mean() < diff[far].mean()
    sky = out[~finite]
    assert sky.std(axis=0).max() < 1.0  # sky is pure airlight
