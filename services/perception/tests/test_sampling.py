"""The camera's sampling distance from the scan, nodes far sparser than their range allows, and
the side a node frame faces in the camera's own frame."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from rebartie.perception.crossing import BarFit, CrossingFit
from rebartie.perception.frames import node_frame
from rebartie.perception.nodes import CheckedNode, NodeCandidate, reject_thin_nodes
from rebartie.perception.sampling import angular_pitch, sample_spacing

Y = np.array([0.0, 1.0, 0.0])


def _pixel_rays_on_a_wall(pitch: float, distance: float) -> np.ndarray:
    """A camera's samples (one per pixel, rays `pitch` apart) on a wall `distance` ahead."""
    angles = pitch * np.arange(-100, 101)
    u, v = np.meshgrid(np.tan(angles), np.tan(angles))
    return np.column_stack([u.ravel(), np.ones(u.size), v.ravel()]) * distance


def test_the_angular_pitch_of_a_camera_is_read_from_its_samples():
    wall = _pixel_rays_on_a_wall(pitch=0.003, distance=1.5)  # 4.5 mm between samples
    pitch = angular_pitch(wall, cKDTree(wall), voxel_m=0.003)
    assert abs(pitch - 0.003) < 0.0003


def test_samples_merged_by_the_voxel_grid_leave_the_voxel_as_spacing():
    wall = _pixel_rays_on_a_wall(pitch=0.001, distance=1.0)  # 1 mm: under the 3 mm voxels
    pitch = angular_pitch(wall, cKDTree(wall), voxel_m=0.003)
    spacing = sample_spacing(pitch, 0.003)
    assert pitch == 0.0 and spacing(1.0) == 0.003 and spacing(3.0) == 0.003


def _node(range_m: float, count: int) -> CheckedNode:
    center = range_m * Y
    bar = BarFit(center, np.array([1.0, 0, 0]), 0.008, 1e-4, 1.0, count, 2)
    other = BarFit(center, np.array([0, 0, 1.0]), 0.008, 1e-4, 1.0, count, 2)
    fit = CrossingFit(center, Y, (bar, other), 0.016, 1.0)
    return CheckedNode(NodeCandidate(0, center, 10), center, fit, "", ())


def test_a_speck_far_sparser_than_its_range_allows_is_rejected():
    spacing = sample_spacing(0.003, 0.003)
    # real nodes: points per bar fall with the square of the range (200 at 1 m, 50 at 2 m)
    real = [_node(1.0, 200), _node(1.5, 90), _node(2.0, 50), _node(1.2, 140)]
    speck = _node(1.0, 40)  # as many points as a bar at 2 m, but at 1 m: stray returns
    checked = reject_thin_nodes([*real, speck], spacing)
    assert all(node.accepted for node in checked[:4])
    assert checked[4].reason == "far fewer points than its range gives"


def test_in_the_cameras_frame_a_node_frame_faces_away_from_the_camera():
    # a fit whose side was read wrong (its normal toward the camera at the origin)
    node = _node(1.0, 200)
    wrong_side = CrossingFit(node.center, -Y, node.fit.bars, 0.016, 1.0)
    frame = np.eye(3)
    assert node_frame(wrong_side, node.center, frame)[:3, 2] @ Y < 0  # the fit's side kept
    tying = node_frame(wrong_side, node.center, frame, camera_frame=True)
    assert tying[:3, 2] @ Y > 0.99
    assert abs(np.linalg.det(tying[:3, :3]) - 1) < 1e-9
