"""Tying order: the paper's keys, per-layer grouping, user orders, serpentine, travel."""

from __future__ import annotations

import numpy as np
import pytest

from rebartie.perception.ordering import (
    OrderError,
    estimate_spacing,
    group_ranks,
    layer_tolerance,
    order_nodes,
    parse_order,
    travel_length,
)


def _grid(rows: int, columns: int, spacing: float, layers: int = 1, gap: float = 0.15):
    """Centers (layer, row, column order) of a mesh in the frame x right, y away, z up."""
    centers = []
    for layer in range(layers):
        shift = spacing * layer / layers  # as the simulator shifts its layers
        for row in range(rows):
            for column in range(columns):
                centers.append((column * spacing + shift, layer * gap, row * spacing + shift))
    return np.array(centers)


def test_group_ranks_chain_close_values():
    np.testing.assert_array_equal(
        group_ranks(np.array([0.0, 0.3, 0.01, 0.29, 1.0]), 0.05), [0, 1, 0, 1, 2]
    )


def test_paper_order_is_far_layer_then_bottom_row_then_left_to_right():
    centers = _grid(2, 3, 0.2, layers=2)
    noisy = centers + np.random.default_rng(0).normal(0, 0.003, centers.shape)
    order = order_nodes(noisy, np.eye(3), 0.1)
    far_layer_first = np.concatenate([np.arange(6, 12), np.arange(0, 6)])
    np.testing.assert_array_equal(order, far_layer_first)


def test_rows_are_grouped_within_each_layer():
    # layers shifted by exactly half the spacing: pooled z values would chain rows together
    centers = _grid(2, 2, 0.2, layers=2)
    order = order_nodes(centers, np.eye(3), 0.1)
    np.testing.assert_array_equal(order, [4, 5, 6, 7, 0, 1, 2, 3])


def test_layers_closer_than_half_the_spacing_stay_apart():
    centers = _grid(2, 2, 0.3, layers=2, gap=0.08)  # half the spacing: 0.15 > the gap
    assert layer_tolerance(0.15, 0.016) == pytest.approx(0.032)
    order = order_nodes(centers, np.eye(3), 0.15, layer_tolerance_m=layer_tolerance(0.15, 0.016))
    np.testing.assert_array_equal(order, [4, 5, 6, 7, 0, 1, 2, 3])


def test_serpentine_reverses_odd_rows_and_travels_less():
    centers = _grid(3, 4, 0.2)
    paper = order_nodes(centers, np.eye(3), 0.1)
    serpentine = order_nodes(centers, np.eye(3), 0.1, serpentine=True)
    np.testing.assert_array_equal(serpentine, [0, 1, 2, 3, 7, 6, 5, 4, 8, 9, 10, 11])
    assert travel_length(centers[serpentine]) < travel_length(centers[paper])
    assert travel_length(centers[serpentine]) == pytest.approx(11 * 0.2)


def test_user_orders_and_their_errors():
    assert parse_order("paper") == (("-y", "+z", "+x"), False)
    assert parse_order("serpentine:-y,+x,+z") == (("-y", "+x", "+z"), True)
    centers = _grid(2, 2, 0.2)
    np.testing.assert_array_equal(
        order_nodes(centers, np.eye(3), 0.1, ("-y", "+x", "+z")), [0, 2, 1, 3]
    )
    for bad in ("zigzag", "-y,+z", "-y,+y,+x", "*y,+z,+x"):
        with pytest.raises(OrderError):
            parse_order(bad)


def test_spacing_is_measured_within_layers():
    assert estimate_spacing(_grid(2, 3, 0.25, layers=2), np.eye(3), 0.05) == pytest.approx(0.25)
    assert estimate_spacing(_grid(1, 1, 0.25), np.eye(3), 0.05) is None
