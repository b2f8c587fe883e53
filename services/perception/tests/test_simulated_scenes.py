"""Perception on the shared simulator's scenes: obstacles, layers, noise (1 cm matching)."""

from __future__ import annotations

import numpy as np
import pytest

from rebartie.perception import perceive
from rebartie.shared.metrics import match_nodes
from rebartie.shared.scene import generate_scene
from rebartie.shared.scene.suites import suite_specs


@pytest.mark.parametrize(("suite", "index"), [("test-5", 0), ("test-8", 1), ("test-9", 2)])
def test_every_node_of_a_simulated_scene_is_found(suite, index):
    scene = generate_scene(suite_specs(suite, index + 1)[index])
    result = perceive(scene.points, up=scene.up)
    match = match_nodes(np.array([n.center for n in scene.nodes]), result.centers)
    assert match.recall == 1.0 and match.precision == 1.0
    # centers: sub-millimetre without noise, a few millimetres with it
    assert np.median(match.distance_m) < (0.004 if scene.spec.noise_std_m else 0.001)


def test_a_rigidly_moved_simulated_scene_gives_the_same_nodes():
    spec = suite_specs("test-4", 2)[1]
    transform = np.array(
        [[0.0, 0.0, 1.0, 0.2], [1.0, 0.0, 0.0, -0.1], [0.0, 1.0, 0.0, 0.3], [0, 0, 0, 1.0]]
    )
    moved_spec = type(spec)(**{**spec.to_dict(), "transform": transform.tolist()})
    base, moved = generate_scene(spec), generate_scene(moved_spec)
    first = perceive(base.points, up=base.up).centers
    second = perceive(moved.points, up=moved.up).centers
    np.testing.assert_allclose(second, first @ transform[:3, :3].T + transform[:3, 3], atol=0.002)
