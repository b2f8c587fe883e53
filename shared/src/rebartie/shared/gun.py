"""A rebar tying gun in its own frame: points for the pose sampler, a mesh for drawing.

Gun frame = tying-pose frame: the origin is the tying point (the node center), +z the approach
direction from the gun into the node, x the bisector of the two bar directions (the bars run
along the diagonals x = +-y), the body at z < 0. Dimensions (metres):

- body: a box 60 (x) x 50 (y) x 200 (z) mm from z = -0.275 to z = -0.075, so it ends 7.5 cm
  before the tying point; a handle 30 x 110 x 35 mm hangs from its rear along -y.
- jaws: two curved strips, mirror images in the x-z plane at x > 0 and x < 0 (diagonally
  between the crossing bars), 16 mm wide along y and 6 mm thick. Each centerline is a cubic
  Bezier curve from the body's front face (x = +-28 mm, z = -75 mm) bulging out to
  x = +-51 mm at the node's depth and hooking in to x = +-12 mm at z = +52 mm, behind the
  bars: it wraps a crossing of two touching bars up to 32 mm (their back surface at
  z <= 32 mm) with at least 10 mm of air between jaw and bar (a tested property).
"""

from __future__ import annotations

import itertools

import numpy as np
from scipy.spatial import cKDTree

from rebartie.shared.se3 import transform_points

BODY_SIZE_M = np.array([0.060, 0.050, 0.200])
BODY_FRONT_Z_M = -0.075
HANDLE_SIZE_M = np.array([0.030, 0.110, 0.035])
JAW_WIDTH_M, JAW_THICKNESS_M = 0.016, 0.006
# control points (x, z) of the +x jaw's centerline, from its root at the body to its tip
JAW_CONTROL_XZ_M = np.array([[0.028, -0.075], [0.060, -0.045], [0.062, 0.065], [0.012, 0.052]])
BODY_SPACING_FACTOR = 3.0  # the body is sampled this much coarser than the jaws


def _bezier(t: np.ndarray, control: np.ndarray = JAW_CONTROL_XZ_M) -> tuple[np.ndarray, np.ndarray]:
    """Points `(T, 2)` and unit tangents `(T, 2)` (x, z) of the +x jaw centerline at `t`
    (cubic Bezier curve of the `control (4, 2)` points)."""
    p0, p1, p2, p3 = control
    s = t[:, None]
    point = (1 - s) ** 3 * p0 + 3 * (1 - s) ** 2 * s * p1 + 3 * (1 - s) * s**2 * p2 + s**3 * p3
    tangent = 3 * (1 - s) ** 2 * (p1 - p0) + 6 * (1 - s) * s * (p2 - p1) + 3 * s**2 * (p3 - p2)
    return point, tangent / np.linalg.norm(tangent, axis=1, keepdims=True)


def jaw_stations(
    spacing: float, control: np.ndarray = JAW_CONTROL_XZ_M
) -> tuple[np.ndarray, np.ndarray]:
    """Centerline points and tangents `(S, 2)` (x, z) about `spacing` metres apart along
    the +x jaw of centerline `control (4, 2)`."""
    fine, _ = _bezier(np.linspace(0.0, 1.0, 512), control)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(fine, axis=0), axis=1))])
    count = max(2, int(np.ceil(arc[-1] / spacing)) + 1)
    t = np.interp(np.linspace(0.0, arc[-1], count), arc, np.linspace(0.0, 1.0, 512))
    return _bezier(t, control)


def _rectangle_outline(width: float, thickness: float, spacing: float) -> np.ndarray:
    """Points `(P, 2)` (along the curve normal, along y) around a jaw's cross-section."""
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1], [-1, -1]]) * [thickness / 2, width / 2]
    outline = []
    for start, end in itertools.pairwise(corners):
        count = max(1, int(np.ceil(np.linalg.norm(end - start) / spacing)))
        outline.append(start + np.linspace(0, 1, count, endpoint=False)[:, None] * (end - start))
    return np.concatenate(outline)


def _sweep(outline: np.ndarray, points: np.ndarray, tangents: np.ndarray, side: float):
    """The outline swept along a centerline: `(S, P, 3)` for the jaw on `side` (+1 or -1)."""
    normal = np.stack([tangents[:, 1], -tangents[:, 0]], axis=1)  # in-plane normal (x, z)
    x = side * (points[:, None, 0] + outline[None, :, 0] * normal[:, None, 0])
    z = points[:, None, 1] + outline[None, :, 0] * normal[:, None, 1]
    y = np.broadcast_to(outline[None, :, 1], x.shape)
    return np.stack([x, y, z], axis=-1)


def jaw_points(
    spacing_m: float = 0.004,
    control: np.ndarray = JAW_CONTROL_XZ_M,
    width_m: float = JAW_WIDTH_M,
    thickness_m: float = JAW_THICKNESS_M,
) -> np.ndarray:
    """Surface points `(J, 3)` of both jaws in the gun frame, about `spacing_m` apart (the
    jaws of centerline `control (4, 2)`, `width_m` along y, `thickness_m`)."""
    points, tangents = jaw_stations(spacing_m, control)
    outline = _rectangle_outline(width_m, thickness_m, spacing_m)
    return np.concatenate(
        [_sweep(outline, points, tangents, side).reshape(-1, 3) for side in (1.0, -1.0)]
    )


def gun_boxes(
    body: np.ndarray = BODY_SIZE_M,
    front_z: float = BODY_FRONT_Z_M,
    handle: np.ndarray = HANDLE_SIZE_M,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Center `(3,)` and size `(3,)` of the `body` box (its front face at `front_z`) and
    the `handle` box hanging from its rear along -y, gun frame."""
    body_center = np.array([0.0, 0.0, front_z - body[2] / 2])
    handle_center = np.array([0.0, -(body[1] + handle[1]) / 2, front_z - body[2] + handle[2] / 2])
    return [(body_center, np.asarray(body)), (handle_center, np.asarray(handle))]


def box_surface_points(center: np.ndarray, size: np.ndarray, spacing: float) -> np.ndarray:
    """Grid points `(B, 3)` on the six faces of an axis-aligned box, about `spacing` apart."""
    faces = []
    for axis in range(3):
        u, v = [a for a in range(3) if a != axis]
        grid_u = np.linspace(-0.5, 0.5, max(2, int(np.ceil(size[u] / spacing)) + 1)) * size[u]
        grid_v = np.linspace(-0.5, 0.5, max(2, int(np.ceil(size[v] / spacing)) + 1)) * size[v]
        gu, gv = (g.ravel() for g in np.meshgrid(grid_u, grid_v))
        for sign in (-0.5, 0.5):
            face = np.zeros((gu.size, 3))
            face[:, axis], face[:, u], face[:, v] = sign * size[axis], gu, gv
            faces.append(face + center)
    return np.unique(np.round(np.concatenate(faces), 9), axis=0)


def body_points(spacing_m: float = 0.01) -> np.ndarray:
    """Surface points `(B, 3)` of the body and handle in the gun frame."""
    return np.concatenate([box_surface_points(c, s, spacing_m) for c, s in gun_boxes()])


def gun_points(spacing_m: float = 0.004) -> np.ndarray:
    """The gun as points `(M, 3)` in its frame: jaws at `spacing_m`, the body coarser."""
    return np.concatenate([jaw_points(spacing_m), body_points(BODY_SPACING_FACTOR * spacing_m)])


def gun_clearance(
    points: np.ndarray, pose: np.ndarray, spacing_m: float = 0.002, jaws_only: bool = False
) -> float:
    """Smallest distance (m) between scene points `(N, 3)` and the gun placed at `pose` `(4, 4)`.

    The gun is sampled at `spacing_m`, so the answer is within about half of it of the
    distance to the gun's surface.
    """
    gun = jaw_points(spacing_m) if jaws_only else gun_points(spacing_m)
    if len(points) == 0:
        return float("inf")
    distances, _ = cKDTree(np.asarray(points, dtype=float)).query(transform_points(pose, gun))
    return float(distances.min())


def gun_mesh() -> tuple[np.ndarray, np.ndarray]:
    """Vertices `(V, 3)` float64 and triangles `(T, 3)` int64 of the gun, for drawing."""
    parts = [_jaw_mesh(side) for side in (1.0, -1.0)] + [_box_mesh(c, s) for c, s in gun_boxes()]
    vertices, triangles, offset = [], [], 0
    for part_vertices, part_triangles in parts:
        vertices.append(part_vertices)
        triangles.append(part_triangles + offset)
        offset += len(part_vertices)
    return np.concatenate(vertices), np.concatenate(triangles)


def _jaw_mesh(side: float) -> tuple[np.ndarray, np.ndarray]:
    """A closed-sided tube of rectangles along one jaw: vertices `(S*4, 3)`, triangles."""
    points, tangents = jaw_stations(0.004)
    corners = _rectangle_outline(JAW_WIDTH_M, JAW_THICKNESS_M, np.inf)  # the 4 corners
    rings = _sweep(corners, points, tangents, side)
    count, width = rings.shape[:2]
    ring, corner = np.meshgrid(np.arange(count - 1), np.arange(width), indexing="ij")
    a = ring * width + corner
    b = ring * width + (corner + 1) % width
    quads = np.stack([a, b, b + width, a + width], axis=-1).reshape(-1, 4)
    caps = np.array([[0, 1, 2, 3], np.arange(width) + (count - 1) * width])
    triangles = np.concatenate(
        [quads[:, [0, 1, 2]], quads[:, [0, 2, 3]], caps[:, [0, 1, 2]], caps[:, [0, 2, 3]]]
    )
    return rings.reshape(-1, 3), triangles.astype(np.int64)


def _box_mesh(center: np.ndarray, size: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The 8 corners and 12 triangles of an axis-aligned box."""
    corners = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
    faces = np.array(
        [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
    )
    triangles = np.concatenate([faces[:, [0, 1, 2]], faces[:, [0, 2, 3]]])
    return corners * size + center, triangles.astype(np.int64)
