"""Hidden crossings: front bars can hide back-layer nodes by parallax; suites avoid it."""

from __future__ import annotations

import numpy as np

from rebartie.shared.scene import SceneSpec, generate_scene
from rebartie.shared.scene.bars import build_mesh
from rebartie.shared.scene.simulate import hidden_crossings
from rebartie.shared.scene.suites import suite_specs


def test_parallax_hides_back_nodes_near_the_edge_of_the_view():
    """Close camera, deep gap, dense bars: edge nodes of the back layer are flagged hidden,
    and they are the nodes with the fewest visible rebar points."""
    spec = SceneSpec(
        rows=2,
        columns=6,
        layers=2,
        spacing_m=0.1,
        layer_gap_m=0.2,
        diameter_m=0.025,
        camera_distance_m=0.6,
        image_size=(320, 240),
        seed=1,
    )
    _, crossings = build_mesh(spec)
    hidden = {
        (crossings[i].layer, crossings[i].row, crossings[i].column) for i in hidden_crossings(spec)
    }
    assert hidden and all(layer == 1 for layer, _, _ in hidden)
    visible = {(n.layer, n.row, n.column): n.visible_points for n in generate_scene(spec).nodes}
    seen = [v for key, v in visible.items() if key not in hidden]
    assert max(visible[key] for key in hidden) < np.median(seen) / 2


def test_one_layer_and_a_far_camera_hide_nothing():
    assert len(hidden_crossings(SceneSpec(rows=3, columns=3, spacing_m=0.12))) == 0


def test_layered_suite_scenes_show_every_node():
    for name in ("test-8", "test-10"):
        for spec in suite_specs(name, 10):
            assert len(hidden_crossings(spec)) == 0, spec.name
