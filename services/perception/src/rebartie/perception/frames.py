"""PCA frames of the rebar cloud (Section III-D) and each node's tying frame."""

from __future__ import annotations

import numpy as np

from rebartie.perception.crossing import CrossingFit
from rebartie.perception.geometry import principal_axes
from rebartie.shared.se3 import make_transform


def _unit(vector: np.ndarray) -> np.ndarray:
    """`vector` `(3,)` scaled to length 1."""
    return vector / np.linalg.norm(vector)


def ordering_frame(
    rebar_points: np.ndarray,
    node_normals: np.ndarray,
    up: np.ndarray,
    away: np.ndarray,
) -> np.ndarray:
    """Rotation `(3, 3)`, columns x, y, z: y = mesh normal away from the camera, z = up.

    y is the rebar cloud's principal axis most aligned with `away` `(3,)` (the paper's
    direction from pose-prev to the cloud), refined by averaging it with the nodes' own
    normals `(K, 3)` (the paper's per-crop PCA). z is `up` made normal to y: the in-plane
    direction closest to vertical (a PCA axis of a square grid could point anywhere in
    the plane). x = y cross z makes the frame right-handed.
    """
    axes = principal_axes(rebar_points)[2] if len(rebar_points) >= 3 else np.eye(3)
    pick = int(np.argmax(np.abs(axes.T @ away)))
    y = axes[:, pick] * np.sign(axes[:, pick] @ away or 1.0)
    if len(node_normals):
        aligned = node_normals * np.sign(node_normals @ y)[:, None]
        y = _unit(y + aligned.sum(axis=0)) if len(aligned) else y
    z = up - (up @ y) * y
    if np.linalg.norm(z) < 0.2:  # the mesh lies flat: take the in-plane principal axis
        others = [k for k in range(3) if k != pick]
        z = axes[:, others[0]] - (axes[:, others[0]] @ y) * y
    z = _unit(z)
    return np.stack([np.cross(y, z), y, z], axis=1)


def node_frame(
    fit: CrossingFit, center: np.ndarray, frame: np.ndarray, camera_frame: bool = False
) -> np.ndarray:
    """Tying frame `(4, 4)` of a node: origin `center`, z = normal to both bar directions,
    away from the camera, x = their bisector, y = z cross x.

    The bar directions take canonical signs first (the one nearer the frame's x toward +x,
    the other toward +z), as the ground-truth poses do; a quarter turn about z gives an
    equivalent pose. z takes the fit's side (its normal); in the camera's own frame
    (`camera_frame`: the camera at the origin) the node's own ray says the side for certain:
    the gun comes from where the camera saw the node, never from behind the mesh.
    """
    first, second = (bar.direction for bar in fit.bars)
    # the plane of the two bars' own axes: on a cage or a bent mesh the points' plane tilts
    z = _unit(np.cross(first, second))
    z *= np.sign(z @ fit.normal) or 1.0
    if camera_frame and z @ center < 0:
        z = -z  # a scan-wide side read off noisy bars' bulge can be wrong at one node
    if abs(first @ frame[:, 0]) < abs(second @ frame[:, 0]):
        first, second = second, first
    horizontal = first * np.sign(first @ frame[:, 0] or 1.0)
    vertical = second * np.sign(second @ frame[:, 2] or 1.0)
    bisector = horizontal + vertical
    x = _unit(bisector - (bisector @ z) * z)
    return make_transform(np.stack([x, np.cross(z, x), z], axis=1), center)
