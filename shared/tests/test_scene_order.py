"""The ground-truth tying order on layered meshes: far layer, bottom row, left to right."""

from __future__ import annotations

import numpy as np
import pytest

from rebartie.shared.scene import generate_scene, paper_order, suite_specs


@pytest.mark.parametrize("suite", ["test-8", "test-10"])
def test_truth_goes_far_layer_first_then_bottom_row_then_left_to_right(suite):
    for spec in suite_specs(suite, count=3):
        scene = generate_scene(spec)
        frame = scene.mesh_pose[:3, :3]
        local = np.array([n.center for n in scene.nodes]) @ frame
        layers = np.array([n.layer for n in scene.nodes])
        rows = np.array([n.row for n in scene.nodes])
        # layers appear in one block each, the far one (largest y) first
        changes = np.flatnonzero(np.diff(layers)) + 1
        assert len(changes) == len(np.unique(layers)) - 1
        blocks = np.split(np.arange(len(layers)), changes)
        depths = [local[block, 1].mean() for block in blocks]
        assert depths == sorted(depths, reverse=True)
        for block in blocks:  # within a layer: rows upward, then x increasing
            heights = local[block, 2]
            same_row = rows[block][1:] == rows[block][:-1]
            assert np.all(np.diff(heights)[~same_row] > 0)
            assert np.all(np.diff(local[block, 0])[same_row] > 0)


@pytest.mark.parametrize("suite", ["test-8", "test-10", "test-11"])
def test_paper_order_from_coordinates_recovers_the_truth_order(suite):
    for spec in suite_specs(suite, count=3):
        scene = generate_scene(spec)
        centers = np.array([n.center for n in scene.nodes])
        frame = scene.mesh_pose[:3, :3]
        order = paper_order(centers, frame, spec.spacing_m / 2, spec.layer_gap_m / 2)
        np.testing.assert_array_equal(order, np.arange(len(centers)))
