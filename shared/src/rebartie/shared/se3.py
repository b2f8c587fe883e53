"""SE(3) maths on NumPy arrays, batched over leading dimensions, in float64.

Conventions: quaternions are `[x, y, z, w]` (ROS / SciPy / Rerun order) with `w >= 0`
after conversion from a matrix; a rigid transform is a `(..., 4, 4)` matrix; a twist
is `(..., 6)` ordered `[omega, v]` (angular, then linear), so that
`se3_exp(xi) = [[so3_exp(omega), V(omega) v], [0, 1]]`.
"""

from __future__ import annotations

import numpy as np

_SMALL = 1e-8


def hat(omega: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrices `(..., 3, 3)` of vectors `(..., 3)`: hat(a) @ b = a x b."""
    omega = np.asarray(omega, dtype=float)
    x, y, z = omega[..., 0], omega[..., 1], omega[..., 2]
    zero = np.zeros_like(x)
    rows = [
        np.stack([zero, -z, y], -1),
        np.stack([z, zero, -x], -1),
        np.stack([-y, x, zero], -1),
    ]
    return np.stack(rows, -2)


def vee(matrix: np.ndarray) -> np.ndarray:
    """Inverse of `hat`: `(..., 3, 3)` skew matrices to `(..., 3)` vectors."""
    m = np.asarray(matrix, dtype=float)
    return np.stack([m[..., 2, 1], m[..., 0, 2], m[..., 1, 0]], -1)


def _exp_coefficients(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """sin(t)/t, (1-cos t)/t^2, (t - sin t)/t^3 with Taylor series near zero."""
    small = theta < 1e-4
    t = np.where(small, 1.0, theta)
    t2 = theta * theta
    a = np.where(small, 1 - t2 / 6, np.sin(t) / t)
    b = np.where(small, 0.5 - t2 / 24, 2 * np.sin(t / 2) ** 2 / (t * t))  # no cancellation
    c = np.where(small, 1 / 6 - t2 / 120, (t - np.sin(t)) / (t * t * t))
    return a, b, c


def so3_exp(omega: np.ndarray) -> np.ndarray:
    """Rotation matrices `(..., 3, 3)` of rotation vectors `(..., 3)` (Rodrigues)."""
    omega = np.asarray(omega, dtype=float)
    theta = np.linalg.norm(omega, axis=-1)
    a, b, _ = _exp_coefficients(theta)
    k = hat(omega)
    eye = np.broadcast_to(np.eye(3), k.shape)
    return eye + a[..., None, None] * k + b[..., None, None] * (k @ k)


def so3_log(rotation: np.ndarray) -> np.ndarray:
    """Rotation vectors `(..., 3)` (angle in [0, pi]) of rotation matrices `(..., 3, 3)`.

    Goes through the quaternion, which is stable near both 0 and pi.
    """
    q = matrix_to_quat(rotation)
    sin_half = np.linalg.norm(q[..., :3], axis=-1)
    angle = 2 * np.arctan2(sin_half, q[..., 3])
    scale = np.where(sin_half < _SMALL, 2.0, angle / np.maximum(sin_half, _SMALL))
    return q[..., :3] * scale[..., None]


def _left_jacobian(omega: np.ndarray) -> np.ndarray:
    """SO(3) left Jacobian V(omega) `(..., 3, 3)`: translation part of se3_exp."""
    theta = np.linalg.norm(omega, axis=-1)
    _, b, c = _exp_coefficients(theta)
    k = hat(omega)
    eye = np.broadcast_to(np.eye(3), k.shape)
    return eye + b[..., None, None] * k + c[..., None, None] * (k @ k)


def se3_exp(twist: np.ndarray) -> np.ndarray:
    """Rigid transforms `(..., 4, 4)` of twists `(..., 6)` ordered `[omega, v]`."""
    twist = np.asarray(twist, dtype=float)
    omega, v = twist[..., :3], twist[..., 3:]
    translation = (_left_jacobian(omega) @ v[..., None])[..., 0]
    return make_transform(so3_exp(omega), translation)


def se3_log(transform: np.ndarray) -> np.ndarray:
    """Twists `(..., 6)` `[omega, v]` of rigid transforms `(..., 4, 4)`."""
    transform = np.asarray(transform, dtype=float)
    omega = so3_log(transform[..., :3, :3])
    v = np.linalg.solve(_left_jacobian(omega), transform[..., :3, 3:4])[..., 0]
    return np.concatenate([omega, v], -1)


def make_transform(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """Rigid transforms `(..., 4, 4)` from rotations `(..., 3, 3)` and translations `(..., 3)`."""
    rotation = np.asarray(rotation, dtype=float)
    translation = np.asarray(translation, dtype=float)
    shape = np.broadcast_shapes(rotation.shape[:-2], translation.shape[:-1])
    out = np.zeros((*shape, 4, 4))
    out[..., :3, :3] = rotation
    out[..., :3, 3] = translation
    out[..., 3, 3] = 1.0
    return out


def invert(transform: np.ndarray) -> np.ndarray:
    """Inverse rigid transforms `(..., 4, 4)`, using R^T rather than a general inverse."""
    transform = np.asarray(transform, dtype=float)
    rotation_t = np.swapaxes(transform[..., :3, :3], -1, -2)
    translation = -(rotation_t @ transform[..., :3, 3:4])[..., 0]
    return make_transform(rotation_t, translation)


def compose(*transforms: np.ndarray) -> np.ndarray:
    """Product T1 @ T2 @ ... of rigid transforms (apply the last one first)."""
    out = np.asarray(transforms[0], dtype=float)
    for transform in transforms[1:]:
        out = out @ np.asarray(transform, dtype=float)
    return out


def transform_points(transform: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply one rigid transform `(4, 4)` to points `(N, 3)`; returns `(N, 3)`."""
    transform = np.asarray(transform, dtype=float)
    return np.asarray(points, dtype=float) @ transform[:3, :3].T + transform[:3, 3]


def quat_to_matrix(quat_xyzw: np.ndarray) -> np.ndarray:
    """Rotation matrices `(..., 3, 3)` of quaternions `(..., 4)` in xyzw (normalised here)."""
    q = np.asarray(quat_xyzw, dtype=float)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm < _SMALL):
        raise ValueError("quaternion of zero length")
    x, y, z, w = np.moveaxis(q / norm, -1, 0)
    rows = [
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ]
    return np.stack(rows, -2)


def matrix_to_quat(rotation: np.ndarray) -> np.ndarray:
    """Quaternions `(..., 4)` xyzw with w >= 0 of rotation matrices `(..., 3, 3)`.

    Shepperd's method: build from the largest of the four diagonal combinations.
    """
    m = np.asarray(rotation, dtype=float)
    trace = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    candidates = np.stack(
        [
            np.stack(
                [
                    1 + 2 * m[..., 0, 0] - trace,
                    m[..., 0, 1] + m[..., 1, 0],
                    m[..., 0, 2] + m[..., 2, 0],
                    m[..., 2, 1] - m[..., 1, 2],
                ],
                -1,
            ),
            np.stack(
                [
                    m[..., 0, 1] + m[..., 1, 0],
                    1 + 2 * m[..., 1, 1] - trace,
                    m[..., 1, 2] + m[..., 2, 1],
                    m[..., 0, 2] - m[..., 2, 0],
                ],
                -1,
            ),
            np.stack(
                [
                    m[..., 0, 2] + m[..., 2, 0],
                    m[..., 1, 2] + m[..., 2, 1],
                    1 + 2 * m[..., 2, 2] - trace,
                    m[..., 1, 0] - m[..., 0, 1],
                ],
                -1,
            ),
            np.stack(
                [
                    m[..., 2, 1] - m[..., 1, 2],
                    m[..., 0, 2] - m[..., 2, 0],
                    m[..., 1, 0] - m[..., 0, 1],
                    1 + trace,
                ],
                -1,
            ),
        ],
        -2,
    )
    diagonal = np.stack(
        [m[..., 0, 0], m[..., 1, 1], m[..., 2, 2], trace], -1
    )  # the largest picks the candidate with the largest component
    best = np.argmax(diagonal, axis=-1)
    q = np.take_along_axis(candidates, best[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., 3:4] < 0, -q, q)


def quat_multiply(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Hamilton product `(..., 4)` of xyzw quaternions: rotation q1 after q2."""
    x1, y1, z1, w1 = np.moveaxis(np.asarray(q1, dtype=float), -1, 0)
    x2, y2, z2, w2 = np.moveaxis(np.asarray(q2, dtype=float), -1, 0)
    return np.stack(
        [
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        ],
        -1,
    )


def quat_conjugate(quat_xyzw: np.ndarray) -> np.ndarray:
    """Conjugate (the inverse of a unit quaternion), `(..., 4)`."""
    q = np.asarray(quat_xyzw, dtype=float)
    return np.concatenate([-q[..., :3], q[..., 3:]], -1)


def quat_angle(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Angle in radians between the rotations of unit quaternions: 2 acos |<q1, q2>|."""
    dot = np.abs(np.sum(np.asarray(q1, float) * np.asarray(q2, float), axis=-1))
    return 2 * np.arccos(np.clip(dot, 0.0, 1.0))


def rotation_angle(r1: np.ndarray, r2: np.ndarray) -> np.ndarray:
    """Angle in radians of the relative rotation r1^T r2, `(...)`."""
    relative = np.swapaxes(np.asarray(r1, float), -1, -2) @ np.asarray(r2, float)
    return np.linalg.norm(so3_log(relative), axis=-1)


def pose_to_matrix(position: np.ndarray, quat_xyzw: np.ndarray) -> np.ndarray:
    """Rigid transform `(..., 4, 4)` of a position `(..., 3)` and an xyzw quaternion."""
    return make_transform(quat_to_matrix(quat_xyzw), position)


def matrix_to_pose(transform: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position `(..., 3)` and xyzw quaternion `(..., 4)` of a rigid transform."""
    transform = np.asarray(transform, dtype=float)
    return transform[..., :3, 3].copy(), matrix_to_quat(transform[..., :3, :3])


def random_rotation(rng: np.random.Generator, size: int | None = None) -> np.ndarray:
    """Uniform (Haar) random rotations: `(3, 3)`, or `(size, 3, 3)` when size is given."""
    shape = (4,) if size is None else (size, 4)
    q = rng.standard_normal(shape)
    return quat_to_matrix(q / np.linalg.norm(q, axis=-1, keepdims=True))


def random_transform(
    rng: np.random.Generator, size: int | None = None, translation_scale: float = 1.0
) -> np.ndarray:
    """Random rigid transforms: uniform rotation, Gaussian translation (std in metres)."""
    rotation = random_rotation(rng, size)
    shape = (3,) if size is None else (size, 3)
    return make_transform(rotation, translation_scale * rng.standard_normal(shape))


def orthonormalize(rotation: np.ndarray) -> np.ndarray:
    """Nearest rotation matrix (SVD projection, det +1) to each `(..., 3, 3)` matrix."""
    u, _, vt = np.linalg.svd(np.asarray(rotation, dtype=float))
    det = np.linalg.det(u @ vt)
    fix = np.ones(u.shape[:-1])
    fix[..., -1] = det
    return (u * fix[..., None, :]) @ vt


def frame_from_axes(z_axis: np.ndarray, x_hint: np.ndarray) -> np.ndarray:
    """Right-handed rotation `(3, 3)`, columns x, y, z: z given, x from x_hint made normal to z."""
    z = np.asarray(z_axis, dtype=float)
    z = z / np.linalg.norm(z)
    x = np.asarray(x_hint, dtype=float) - np.dot(x_hint, z) * z
    norm = np.linalg.norm(x)
    if norm < 1e-9:
        raise ValueError("x_hint is parallel to z_axis")
    x = x / norm
    return np.stack([x, np.cross(z, x), z], -1)
