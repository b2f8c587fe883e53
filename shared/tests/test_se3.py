"""SE(3) maths against SciPy and `expm` on seeded float64 inputs, with edge cases near 0 and pi.

Tolerances: 1e-12 absolute on unit-scale quantities (rotations, quaternions, unit
translations) unless a case says otherwise; float64 round-off is ~1e-15 per operation.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from rebartie.shared import se3

ATOL = 1e-12
# Angles at the edges: zero, tiny, both sides of the 1e-4 series switch, near pi and pi.
EDGE_ANGLES = [0.0, 1e-12, 1e-8, 9.9e-5, 1.01e-4, 1e-3, 1.0, np.pi - 1e-6, np.pi - 1e-9, np.pi]


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20250900)


def _rotvecs(rng: np.random.Generator, angle: float, n: int = 64) -> np.ndarray:
    """`n` rotation vectors `(n, 3)` of the given angle about random axes."""
    axes = rng.normal(size=(n, 3))
    return angle * axes / np.linalg.norm(axes, axis=1, keepdims=True)


def _twist_matrix(twist: np.ndarray) -> np.ndarray:
    """The 4x4 Lie-algebra matrix `[[hat(omega), v], [0, 0]]` of a twist `(6,)`."""
    out = np.zeros((4, 4))
    out[:3, :3] = se3.hat(twist[:3])
    out[:3, 3] = twist[3:]
    return out


def _assert_rotation(matrix: np.ndarray, atol: float = ATOL) -> None:
    """Every `(..., 3, 3)` is orthonormal with determinant +1."""
    eye = np.broadcast_to(np.eye(3), matrix.shape)
    np.testing.assert_allclose(np.swapaxes(matrix, -1, -2) @ matrix, eye, atol=atol)
    np.testing.assert_allclose(np.linalg.det(matrix), 1.0, atol=atol)


# ----------------------------------------------------------------------------- hat / vee


def test_hat_is_the_cross_product_and_vee_its_inverse(rng):
    a, b = rng.normal(size=(2, 5, 7, 3))
    k = se3.hat(a)
    assert k.shape == (5, 7, 3, 3)
    np.testing.assert_allclose((k @ b[..., None])[..., 0], np.cross(a, b), atol=ATOL)
    np.testing.assert_array_equal(np.swapaxes(k, -1, -2), -k)
    np.testing.assert_array_equal(se3.vee(k), a)


# ----------------------------------------------------------------------------- SO(3)


@pytest.mark.parametrize("angle", EDGE_ANGLES)
def test_so3_exp_matches_scipy(rng, angle):
    omega = _rotvecs(rng, angle)
    expected = Rotation.from_rotvec(omega).as_matrix()
    np.testing.assert_allclose(se3.so3_exp(omega), expected, atol=ATOL)


@pytest.mark.parametrize("angle", EDGE_ANGLES)
def test_so3_log_inverts_exp(rng, angle):
    omega = _rotvecs(rng, angle)
    rotation = se3.so3_exp(omega)
    log = se3.so3_log(rotation)
    np.testing.assert_allclose(np.linalg.norm(log, axis=-1), angle, atol=ATOL)
    np.testing.assert_allclose(se3.so3_exp(log), rotation, atol=ATOL)
    if angle < np.pi - 1e-3:  # below pi the rotation vector is unique
        np.testing.assert_allclose(log, omega, atol=ATOL)


def test_so3_log_matches_scipy_on_random_rotations(rng):
    rotation = se3.random_rotation(rng, 500)
    expected = Rotation.from_matrix(rotation).as_rotvec()
    np.testing.assert_allclose(se3.so3_log(rotation), expected, atol=ATOL)


def test_so3_log_of_half_turns_about_axes():
    """Exactly pi about x, y, z and a diagonal: each Shepperd branch; angle pi, axis +-a."""
    for axis in (np.eye(3)[0], np.eye(3)[1], np.eye(3)[2], np.ones(3) / np.sqrt(3)):
        rotation = 2 * np.outer(axis, axis) - np.eye(3)  # a half turn, built without exp
        log = se3.so3_log(rotation)
        np.testing.assert_allclose(np.linalg.norm(log), np.pi, atol=ATOL)
        np.testing.assert_allclose(np.abs(log @ axis), np.pi, atol=ATOL)
        np.testing.assert_allclose(se3.so3_exp(log), rotation, atol=ATOL)


# ----------------------------------------------------------------------------- SE(3)


@pytest.mark.parametrize("angle", EDGE_ANGLES)
def test_se3_exp_matches_matrix_exponential(rng, angle):
    twists = np.concatenate([_rotvecs(rng, angle, 16), rng.normal(size=(16, 3))], axis=1)
    expected = np.stack([expm(_twist_matrix(twist)) for twist in twists])
    # (1 - cos t) / t^2 loses ~5e-13 to cancellation just above the 1e-4 series switch
    np.testing.assert_allclose(se3.se3_exp(twists), expected, atol=ATOL)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-5, 0.3, 2.0, np.pi - 1e-3])
def test_se3_log_inverts_exp(rng, angle):
    twists = np.concatenate([_rotvecs(rng, angle, 32), rng.normal(size=(32, 3))], axis=1)
    np.testing.assert_allclose(se3.se3_log(se3.se3_exp(twists)), twists, atol=1e-10)


def test_se3_exp_log_round_trip_on_random_transforms(rng):
    transforms = se3.random_transform(rng, 200)
    np.testing.assert_allclose(se3.se3_exp(se3.se3_log(transforms)), transforms, atol=1e-10)


def test_se3_exp_of_pure_translation_and_batch_shape(rng):
    v = rng.normal(size=(3, 4, 3))
    transforms = se3.se3_exp(np.concatenate([np.zeros((3, 4, 3)), v], axis=-1))
    assert transforms.shape == (3, 4, 4, 4)
    np.testing.assert_array_equal(transforms[..., :3, 3], v)
    np.testing.assert_array_equal(transforms[..., :3, :3], np.broadcast_to(np.eye(3), (3, 4, 3, 3)))


# ----------------------------------------------------------------------------- transforms


def test_make_transform_broadcasts(rng):
    rotation = se3.random_rotation(rng)
    transforms = se3.make_transform(rotation, rng.normal(size=(5, 3)))
    assert transforms.shape == (5, 4, 4)
    np.testing.assert_array_equal(transforms[:, 3], np.tile([0.0, 0, 0, 1], (5, 1)))
    np.testing.assert_array_equal(transforms[:, :3, :3], np.broadcast_to(rotation, (5, 3, 3)))


def test_invert_and_compose(rng):
    a, b, c = se3.random_transform(rng, 3, translation_scale=5.0)
    eye = np.eye(4)
    np.testing.assert_allclose(se3.compose(a, se3.invert(a)), eye, atol=ATOL)
    np.testing.assert_allclose(se3.compose(se3.invert(a), a), eye, atol=ATOL)
    np.testing.assert_allclose(se3.invert(a), np.linalg.inv(a), atol=ATOL)
    np.testing.assert_allclose(se3.compose(a, b, c), a @ b @ c, atol=ATOL)
    np.testing.assert_allclose(
        se3.invert(se3.compose(a, b)), se3.compose(se3.invert(b), se3.invert(a)), atol=ATOL
    )


def test_invert_is_batched(rng):
    transforms = se3.random_transform(rng, 12).reshape(3, 4, 4, 4)
    np.testing.assert_allclose(
        se3.invert(transforms) @ transforms, np.broadcast_to(np.eye(4), transforms.shape), atol=ATOL
    )


def test_transform_points_matches_homogeneous_product(rng):
    transform = se3.random_transform(rng, translation_scale=3.0)
    points = rng.normal(size=(100, 3))
    homogeneous = np.hstack([points, np.ones((100, 1))]) @ transform.T
    np.testing.assert_allclose(
        se3.transform_points(transform, points), homogeneous[:, :3], atol=ATOL
    )


# ----------------------------------------------------------------------------- quaternions


def test_quat_to_matrix_matches_scipy_and_normalises(rng):
    quats = rng.normal(size=(300, 4)) * 3.0  # not unit: normalised inside
    expected = Rotation.from_quat(quats).as_matrix()
    np.testing.assert_allclose(se3.quat_to_matrix(quats), expected, atol=ATOL)


def test_quat_to_matrix_refuses_zero_quaternion():
    with pytest.raises(ValueError, match="zero length"):
        se3.quat_to_matrix(np.zeros(4))


@pytest.mark.parametrize("angle", EDGE_ANGLES)
def test_matrix_to_quat_matches_scipy_with_nonnegative_w(rng, angle):
    rotation = se3.so3_exp(_rotvecs(rng, angle))
    quats = se3.matrix_to_quat(rotation)
    assert np.all(quats[..., 3] >= 0)
    np.testing.assert_allclose(np.linalg.norm(quats, axis=-1), 1.0, atol=ATOL)
    expected = Rotation.from_matrix(rotation).as_quat(canonical=True)
    # q and -q are one rotation: compare up to sign (only differs where w = 0)
    sign = np.where(np.sum(quats * expected, axis=-1) < 0, -1.0, 1.0)[:, None]
    np.testing.assert_allclose(quats, sign * expected, atol=ATOL)
    np.testing.assert_allclose(se3.quat_to_matrix(quats), rotation, atol=ATOL)


def test_quat_multiply_composes_rotations(rng):
    q1, q2 = Rotation.random(2, random_state=3).as_quat()
    product = se3.quat_multiply(q1, q2)
    np.testing.assert_allclose(
        se3.quat_to_matrix(product), se3.quat_to_matrix(q1) @ se3.quat_to_matrix(q2), atol=ATOL
    )
    q = rng.normal(size=(10, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    identity = se3.quat_multiply(q, se3.quat_conjugate(q))
    np.testing.assert_allclose(identity, np.tile([0.0, 0, 0, 1], (10, 1)), atol=ATOL)


def test_quat_angle_and_rotation_angle_agree_with_scipy(rng):
    r1, r2 = se3.random_rotation(rng, 200), se3.random_rotation(rng, 200)
    expected = (Rotation.from_matrix(r1).inv() * Rotation.from_matrix(r2)).magnitude()
    q1, q2 = se3.matrix_to_quat(r1), se3.matrix_to_quat(r2)
    np.testing.assert_allclose(se3.quat_angle(q1, q2), expected, atol=1e-7)  # acos near 1
    np.testing.assert_allclose(se3.quat_angle(q1, -q2), expected, atol=1e-7)  # sign-blind
    np.testing.assert_allclose(se3.rotation_angle(r1, r2), expected, atol=ATOL)
    assert np.all(se3.quat_angle(q1, q1) < 1e-7)


def test_pose_matrix_round_trip(rng):
    transforms = se3.random_transform(rng, 50, translation_scale=2.0)
    position, quat = se3.matrix_to_pose(transforms)
    assert position.shape == (50, 3) and quat.shape == (50, 4)
    np.testing.assert_allclose(se3.pose_to_matrix(position, quat), transforms, atol=ATOL)
    position[0] = 99.0  # a copy, not a view into the transforms
    assert transforms[0, 0, 3] != 99.0


# ----------------------------------------------------------------------------- random, repair


def test_random_rotation_is_seeded_and_haar(rng):
    rotations = se3.random_rotation(np.random.default_rng(1), 20000)
    np.testing.assert_array_equal(rotations, se3.random_rotation(np.random.default_rng(1), 20000))
    _assert_rotation(rotations)
    assert se3.random_rotation(rng).shape == (3, 3)
    # Haar measure: E[trace R] = 1 + 2 E[cos theta] = 0; std of the trace is 1, so 0.05 is 7 SE
    assert abs(np.trace(rotations, axis1=1, axis2=2).mean()) < 0.05


def test_random_transform_shapes_and_scale():
    transforms = se3.random_transform(np.random.default_rng(2), 5000, translation_scale=0.3)
    assert transforms.shape == (5000, 4, 4)
    np.testing.assert_allclose(transforms[:, :3, 3].std(axis=0), 0.3, rtol=0.05)  # 2.5 % is 1 SE
    assert se3.random_transform(np.random.default_rng(2)).shape == (4, 4)


def test_orthonormalize_recovers_the_polar_rotation(rng):
    rotation = se3.random_rotation(rng, 20)
    a = rng.normal(size=(20, 3, 3))
    stretch = a @ np.swapaxes(a, -1, -2) + np.eye(3)  # symmetric positive definite
    repaired = se3.orthonormalize(rotation @ stretch)  # nearest rotation = polar factor
    np.testing.assert_allclose(repaired, rotation, atol=1e-10)
    np.testing.assert_allclose(se3.orthonormalize(rotation), rotation, atol=ATOL)


def test_orthonormalize_never_returns_a_reflection(rng):
    reflected = se3.random_rotation(rng, 50) @ np.diag([1.0, 1.0, -1.0])
    _assert_rotation(se3.orthonormalize(reflected + 0.01 * rng.normal(size=(50, 3, 3))))


def test_frame_from_axes(rng):
    z_axis, x_hint = rng.normal(size=(2, 3))
    frame = se3.frame_from_axes(3.0 * z_axis, x_hint)
    _assert_rotation(frame)
    np.testing.assert_allclose(frame[:, 2], z_axis / np.linalg.norm(z_axis), atol=ATOL)
    # x lies in the plane of the hint and z, on the hint's side
    np.testing.assert_allclose(np.dot(np.cross(x_hint, z_axis), frame[:, 0]), 0.0, atol=ATOL)
    assert np.dot(frame[:, 0], x_hint) > 0
    np.testing.assert_allclose(se3.frame_from_axes([0, 0, 1], [1, 0, 0]), np.eye(3), atol=ATOL)
    with pytest.raises(ValueError, match="parallel"):
        se3.frame_from_axes(z_axis, -2.0 * z_axis)
