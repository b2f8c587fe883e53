"""Triangle meshes of the primitive solids a scene is built from (boxes and cylinders)."""

from __future__ import annotations

import numpy as np
import open3d as o3d

from rebartie.shared.se3 import frame_from_axes, make_transform

CYLINDER_SEGMENTS = 64  # facets around a cylinder: 0.12 % of the radius from a true circle


def box_mesh(size: np.ndarray, pose: np.ndarray) -> o3d.geometry.TriangleMesh:
    """A box of extents `size` `(3,)` m centred on `pose` `(4, 4)`, edges along its axes."""
    size = np.asarray(size, dtype=float)
    mesh = o3d.geometry.TriangleMesh.create_box(*size)
    mesh.translate(-size / 2)
    mesh.transform(pose)  # in place
    return mesh


def cylinder_mesh(radius: float, length: float, pose: np.ndarray) -> o3d.geometry.TriangleMesh:
    """A closed cylinder centred on `pose` `(4, 4)` with its axis along the pose's z, metres."""
    mesh = o3d.geometry.TriangleMesh.create_cylinder(
        radius=radius, height=length, resolution=CYLINDER_SEGMENTS, split=1
    )
    mesh.transform(pose)  # in place
    return mesh


def axis_pose(center: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """A pose `(4, 4)` at `center` whose z axis is `direction` (any x normal to it)."""
    direction = np.asarray(direction, dtype=float)
    hint = np.eye(3)[int(np.argmin(np.abs(direction)))]
    return make_transform(frame_from_axes(direction, hint), center)


def mesh_vertices(meshes: list[o3d.geometry.TriangleMesh]) -> np.ndarray:
    """All vertices `(V, 3)` of several meshes stacked, metres."""
    return np.concatenate([np.asarray(mesh.vertices) for mesh in meshes])
