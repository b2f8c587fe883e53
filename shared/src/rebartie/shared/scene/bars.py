"""Straight cylindrical bars crossing at right angles: the rebar mesh of a scene.

The mesh is built in its own frame (x right, y along the normal away from the camera, z up).
Within a layer, `rows` horizontal bars cross `columns` vertical bars; the two bars of a
crossing touch, so their axes lie (r1 + r2) apart along the normal and the crossing's center
sits halfway between them on the layer's mid-plane y = layer * layer_gap_m.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from rebartie.shared.scene.shapes import axis_pose, cylinder_mesh
from rebartie.shared.scene.spec import SceneSpec
from rebartie.shared.se3 import transform_points

HORIZONTAL, VERTICAL = "horizontal", "vertical"


@dataclass(frozen=True)
class Bar:
    """One straight bar: axis midpoint `(3,)` and unit direction `(3,)`, sizes in metres."""

    point: np.ndarray
    direction: np.ndarray
    diameter: float
    length: float
    layer: int
    orientation: str  # HORIZONTAL (mesh +x) or VERTICAL (mesh +z, up)

    @property
    def radius(self) -> float:
        """Bar radius in metres."""
        return self.diameter / 2

    def moved(self, transform: np.ndarray) -> Bar:
        """This bar under a rigid transform `(4, 4)`."""
        point = transform_points(transform, self.point[None])[0]
        direction = transform[:3, :3] @ self.direction
        return Bar(point, direction, self.diameter, self.length, self.layer, self.orientation)

    def to_dict(self) -> dict:
        """JSON-ready description of the bar."""
        return {
            "point": self.point.tolist(),
            "direction": self.direction.tolist(),
            "diameter": self.diameter,
            "length": self.length,
            "layer": self.layer,
            "orientation": self.orientation,
        }


@dataclass(frozen=True)
class Crossing:
    """Where horizontal bar `bars[0]` crosses vertical bar `bars[1]` in layer `layer`."""

    layer: int
    row: int
    column: int
    bars: tuple[int, int]


def layer_shift(spec: SceneSpec, layer: int) -> float:
    """In-plane shift (x and z, metres) of a layer so its nodes show between the front bars.

    Layers step by `spacing / layers`, centred so the whole mesh stays centred on its origin.
    """
    return spec.spacing_m * (layer - (spec.layers - 1) / 2) / spec.layers


def grid_coordinates(count: int, spacing: float, shift: float) -> np.ndarray:
    """Centred positions `(count,)` of `count` bars `spacing` apart, plus `shift`, in metres."""
    return (np.arange(count) - (count - 1) / 2) * spacing + shift


def build_mesh(spec: SceneSpec) -> tuple[list[Bar], list[Crossing]]:
    """The bars and crossings of `spec`'s rebar mesh, in the mesh frame."""
    bars: list[Bar] = []
    crossings: list[Crossing] = []
    for layer in range(spec.layers):
        first = len(bars)
        bars += _layer_bars(spec, layer)
        for row in range(spec.rows):
            for column in range(spec.columns):
                pair = (first + row, first + spec.rows + column)
                crossings.append(Crossing(layer, row, column, pair))
    return bars, crossings


def _layer_bars(spec: SceneSpec, layer: int) -> list[Bar]:
    """The horizontal bars (one per row) then the vertical bars (one per column) of a layer."""
    shift = layer_shift(spec, layer)
    mid_y = layer * spec.layer_gap_m
    # touching bars: axes (r1 + r2) apart along the normal, the crossing center halfway
    half_gap = (spec.diameter_m + spec.cross_diameter) / 4
    front_sign = -1.0 if spec.horizontal_in_front else 1.0
    y_horizontal = mid_y + front_sign * half_gap
    y_vertical = mid_y - front_sign * half_gap
    xs = grid_coordinates(spec.columns, spec.spacing_m, shift)
    zs = grid_coordinates(spec.rows, spec.spacing_m, shift)
    horizontal_length = (spec.columns - 1) * spec.spacing_m + 2 * spec.overhang_m
    vertical_length = (spec.rows - 1) * spec.spacing_m + 2 * spec.overhang_m
    x_axis, z_axis = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
    bars = [
        Bar(
            np.array([shift, y_horizontal, z]),
            x_axis,
            spec.diameter_m,
            horizontal_length,
            layer,
            HORIZONTAL,
        )
        for z in zs
    ]
    bars += [
        Bar(
            np.array([x, y_vertical, shift]),
            z_axis,
            spec.cross_diameter,
            vertical_length,
            layer,
            VERTICAL,
        )
        for x in xs
    ]
    return bars


def axis_contact(bar_a: Bar, bar_b: Bar) -> np.ndarray:
    """Midpoint `(3,)` of the shortest segment between two (non-parallel) bar axes, metres."""
    d_a, d_b = bar_a.direction, bar_b.direction
    offset = bar_a.point - bar_b.point
    a_b = d_a @ d_b
    denominator = 1.0 - a_b**2  # directions are unit vectors
    s = (a_b * (d_b @ offset) - d_a @ offset) / denominator
    t = (d_b @ offset - a_b * (d_a @ offset)) / denominator
    return (bar_a.point + s * d_a + bar_b.point + t * d_b) / 2


def distance_to_axis(points: np.ndarray, bar: Bar) -> np.ndarray:
    """Distance `(N,)` in metres of points `(N, 3)` from a bar's (infinite) axis."""
    relative = points - bar.point
    along = relative @ bar.direction
    return np.linalg.norm(relative - along[:, None] * bar.direction, axis=1)


def bar_mesh(bar: Bar) -> o3d.geometry.TriangleMesh:
    """A closed cylinder mesh of `bar`."""
    return cylinder_mesh(bar.radius, bar.length, axis_pose(bar.point, bar.direction))
