"""Depth-sensor profiles against their definitions: noise, edges, organised output, legacy."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math

import numpy as np
import open3d as o3d
import pytest

from rebartie.shared.cli import main
from rebartie.shared.scan_io import read_scan
from rebartie.shared.scene import SceneSpec, generate_scene, suite_specs
from rebartie.shared.scene.camera import OPTICAL_ROTATION, cast_rays, pixel_rays
from rebartie.shared.scene.depth_effects import edge_jump, image_depth
from rebartie.shared.scene.files import load_labels, load_scan, load_truth, write_scene
from rebartie.shared.scene.sensors import (
    RETURN_FATTENED,
    RETURN_MIXED,
    RETURN_MULTIPATH,
    RETURN_STRAY,
    SENSOR_PROFILES,
    sense_depth,
    sensor_profile,
)
from rebartie.shared.scene.spec import SENSOR_NAMES
from rebartie.shared.scene.truth import LABEL_NOISE, LABEL_REBAR

RAY_TOLERANCE_M = 1e-9  # a point's distance from its pixel's ray (float64 arithmetic)
FLOAT32_M = 2e-7  # float32 rounding of coordinates up to ~2 m
NOISE_SIGMAS = 6.0  # a noisy depth lies this many sigmas from its noiseless one, at most


def _looking_camera_pose() -> np.ndarray:
    """The default camera pose: at the origin looking along +y (optical axes)."""
    pose = np.eye(4)
    pose[:3, :3] = OPTICAL_ROTATION
    return pose


def _wall(distance: float, half_size: float = 5.0) -> o3d.geometry.TriangleMesh:
    """A flat target facing the camera, its front face `distance` m away, wider than any view."""
    wall = o3d.geometry.TriangleMesh.create_box(2 * half_size, 0.02, 2 * half_size)
    return wall.translate((-half_size, distance, -half_size))


def _bar(x: float, distance: float, horizontal: bool = False) -> o3d.geometry.TriangleMesh:
    """A 16 mm bar, 1.2 m long, its axis `distance` m in front of the camera."""
    bar = o3d.geometry.TriangleMesh.create_cylinder(0.008, 1.2, resolution=48)
    if horizontal:
        bar.rotate(o3d.geometry.get_rotation_matrix_from_xyz((0.0, math.pi / 2, 0.0)), (0, 0, 0))
    return bar.translate((x, distance, 0.05 if horizontal else 0.0))


def _sense(name: str, meshes: list, seed: int = 0):
    """The profile's camera, the ideal depth image and what the profile returns."""
    profile = sensor_profile(name)
    camera = profile.camera(_looking_camera_pose())
    hits = cast_rays(camera, meshes)
    ideal, _ = image_depth(camera, hits)
    return profile, ideal, sense_depth(np.random.default_rng(seed), profile, camera, hits)


# ----------------------------------------------------------------------------- profiles


def test_every_sensor_name_but_legacy_has_a_profile():
    assert {"legacy", *SENSOR_PROFILES} == set(SENSOR_NAMES)
    assert sensor_profile("legacy") is None


@pytest.mark.parametrize("name", sorted(SENSOR_PROFILES))
def test_profile_camera_has_the_datasheet_resolution_and_view(name):
    profile = SENSOR_PROFILES[name]
    camera = profile.camera(_looking_camera_pose())
    assert (camera.width, camera.height) == (profile.width, profile.height)
    hfov = 2 * math.degrees(math.atan(camera.width / 2 / camera.fx))
    vfov = 2 * math.degrees(math.atan(camera.height / 2 / camera.fy))
    np.testing.assert_allclose([hfov, vfov], profile.fov_deg, atol=1e-9)


def test_stereo_noise_follows_the_disparity_formula():
    profile = SENSOR_PROFILES["stereo"]
    stereo = profile.stereo
    focal = profile.focal_px[0]
    for z in (0.5, 1.0, 2.0):
        expected = z**2 * stereo.subpixel / (focal * stereo.baseline_m)
        assert math.isclose(float(profile.noise.sigma(z)), expected, rel_tol=1e-12)
    assert 3.0e-3 < float(profile.noise.sigma(1.0)) < 4.0e-3  # D435: ~3.6 mm at 1 m


@pytest.mark.parametrize(
    ("name", "distances"),
    [
        ("structured", (0.5, 1.0, 1.8)),
        ("stereo", (0.5, 1.0, 2.0)),
        ("tof", (0.7, 1.2, 2.0)),
    ],
)
def test_depth_noise_on_a_flat_target_matches_the_model_within_10_percent(name, distances):
    for seed, distance in enumerate(distances):
        profile, _, sensed = _sense(name, [_wall(distance)], seed)
        surface = sensed.kind != RETURN_STRAY
        assert surface.sum() > 0.9 * profile.width * profile.height
        measured = float(np.std(sensed.depth[surface] - distance))
        model = float(profile.noise.sigma(distance))
        assert abs(measured / model - 1) < 0.10, (distance, measured, model)
        assert abs(float(np.mean(sensed.depth[surface])) - distance) < 0.1 * model
        assert not np.isin(sensed.kind, [RETURN_MIXED, RETURN_FATTENED, RETURN_MULTIPATH]).any()


def test_ideal_returns_every_hit_at_its_exact_depth():
    _, ideal, sensed = _sense("ideal", [_wall(1.5), _bar(0.0, 1.0)])
    np.testing.assert_array_equal(sensed.pixel, np.flatnonzero(np.isfinite(ideal)))
    np.testing.assert_array_equal(sensed.depth, ideal.ravel()[sensed.pixel])
    assert (sensed.kind == 0).all()


@pytest.mark.parametrize("name", sorted(SENSOR_PROFILES))
def test_nothing_returns_outside_the_range(name):
    profile = SENSOR_PROFILES[name]
    near, far = profile.range_m
    for distance in (0.6 * near, 0.5 * (near + far), 1.2 * far):
        _, _, sensed = _sense(name, [_wall(distance, half_size=3 * distance)])
        assert ((sensed.depth >= near) & (sensed.depth <= far)).all()
        inside = near + 0.01 < distance < far - 0.01
        assert (len(sensed.pixel) > 0.5 * profile.width * profile.height) == inside


# ----------------------------------------------------------------------------- edges


def _window_extremes(
    ideal: np.ndarray, radius: int, empty_is_far: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest and farthest ideal depth `(H, W)` in each (2 r + 1)-square window: pixels
    without a return count as infinitely far with `empty_is_far`, else not at all."""
    padded = np.pad(ideal, radius, constant_values=np.inf)
    empty = np.inf if empty_is_far else -np.inf
    for_far = np.pad(np.where(np.isfinite(ideal), ideal, empty), radius, constant_values=-np.inf)
    height, width = ideal.shape
    near = np.full(ideal.shape, np.inf)
    far = np.full(ideal.shape, -np.inf)
    for dy in range(2 * radius + 1):
        for dx in range(2 * radius + 1):
            near = np.minimum(near, padded[dy : dy + height, dx : dx + width])
            far = np.maximum(far, for_far[dy : dy + height, dx : dx + width])
    return near, far


def _edge_meshes() -> list:
    """Two crossing bars before a wall, and a bar before empty space: every kind of edge."""
    return [_bar(0.0, 1.0), _bar(0.0, 1.016, horizontal=True), _wall(1.2, 0.4), _bar(0.6, 0.9)]


def test_tof_mixed_pixels_lie_on_depth_edges_between_their_two_surfaces():
    profile, ideal, sensed = _sense("tof", _edge_meshes())
    mixed = sensed.kind == RETURN_MIXED
    assert mixed.sum() > 100
    near, far = _window_extremes(ideal, 1)  # "within a pixel of a depth discontinuity"
    pixel = sensed.pixel[mixed]
    own = ideal.ravel()[pixel]
    near, far = near.ravel()[pixel], far.ravel()[pixel]
    assert (far - near > edge_jump(near)).all()  # a discontinuity within a pixel
    slack = NOISE_SIGMAS * profile.noise.sigma(far)
    depth = sensed.depth[mixed]
    assert ((depth > near - slack) & (depth < far + slack)).all()  # between the surfaces
    assert np.isfinite(own).all()  # a pixel mixes only where its own ray meets a surface


def test_stereo_fattening_lies_within_three_pixels_of_a_nearer_surface():
    profile, ideal, sensed = _sense("stereo", _edge_meshes())
    fattened = sensed.kind == RETURN_FATTENED
    assert fattened.sum() > 100
    pixel = sensed.pixel[fattened]
    own = ideal.ravel()[pixel]
    depth = sensed.depth[fattened]
    slack = NOISE_SIGMAS * profile.noise.sigma(depth)
    # each took the nearest depth within 1, 2 or 3 px, and that was an edge step nearer
    took_nearest = np.zeros(len(pixel), bool)
    for radius in range(1, profile.stereo.fattening_px + 1):
        near = _window_extremes(ideal, radius)[0].ravel()[pixel]
        with np.errstate(invalid="ignore"):
            nearer = ~np.isfinite(own) | (own - near > edge_jump(near))
        took_nearest |= nearer & (np.abs(depth - near) < slack)
    assert took_nearest.all()


def test_stereo_loses_the_background_left_of_a_bar_and_thin_bars_lose_matches():
    _, ideal, sensed = _sense("stereo", [_bar(0.0, 1.0), _wall(1.2)])
    returned = np.zeros(ideal.size, bool)
    returned[sensed.pixel] = True
    returned = returned.reshape(ideal.shape)
    row = ideal.shape[0] // 2 - 40
    bar_columns = np.flatnonzero(ideal[row] < 1.1)
    # the shadow: f B (1/z_bar - 1/z_wall) is about 3.3 px wide, partly filled by fattening
    left = returned[row - 30 : row + 30, bar_columns[0] - 4 : bar_columns[0]]
    right = returned[row - 30 : row + 30, bar_columns[-1] + 1 : bar_columns[-1] + 5]
    assert left.mean() < right.mean() - 0.2
    # a 16 mm bar at 2.5 m spans under 3 px: its block-matching support is low
    _, thin_ideal, thin = _sense("stereo", [_bar(0.0, 2.5)])
    thin_returned = np.isin(np.flatnonzero(np.isfinite(thin_ideal)), thin.pixel)
    assert 0.05 < thin_returned.mean() < 0.8


def test_no_artefacts_on_flat_interiors():
    for name in ("stereo", "tof"):
        _, ideal, sensed = _sense(name, _edge_meshes())
        near, far = _window_extremes(ideal, 3, empty_is_far=True)
        with np.errstate(invalid="ignore"):
            interior = far - near < edge_jump(near)  # no edge, no empty pixel within 3 px
        off_surface = np.isin(sensed.kind, [RETURN_MIXED, RETURN_FATTENED])
        assert not interior.ravel()[sensed.pixel[off_surface]].any()


def test_tof_multipath_lengthens_depths_beside_a_bar_only():
    profile, ideal, sensed = _sense("tof", [_bar(0.0, 1.05), _wall(1.1)])
    biased = sensed.kind == RETURN_MULTIPATH
    assert biased.sum() > 100
    columns = sensed.pixel % profile.width
    bar_columns = np.flatnonzero(ideal[profile.height // 2] < 1.08)
    radius = profile.time_of_flight.multipath_radius_px
    assert (np.abs(columns[biased] - bar_columns.mean()) < len(bar_columns) / 2 + radius + 1).all()
    on_wall = biased & (ideal.ravel()[sensed.pixel] > 1.09)
    error = sensed.depth[on_wall] - ideal.ravel()[sensed.pixel[on_wall]]
    assert error.mean() > 3 * profile.noise.sigma(1.1) / np.sqrt(on_wall.sum())  # longer


# ----------------------------------------------------------------------------- scenes


def _sensor_scene(name: str, **fields) -> object:
    """A seeded 2 x 2 grid with one obstacle, seen by the `name` profile, moved rigidly."""
    transform = np.eye(4)
    transform[:3, :3] = o3d.geometry.get_rotation_matrix_from_xyz((0.3, -0.2, 0.5))
    transform[:3, 3] = (0.2, -0.1, 0.4)
    spec = SceneSpec(
        rows=2, columns=2, obstacles=1, seed=5, sensor=name, transform=transform, **fields
    )
    return generate_scene(spec)


@pytest.mark.parametrize("name", ["ideal", "stereo", "tof"])
def test_organised_scene_has_one_point_per_pixel_on_its_own_ray(name):
    scene = _sensor_scene(name)
    assert scene.pixel is not None and len(scene.pixel) == len(scene.points) > 1000
    assert (np.diff(scene.pixel) > 0).all()  # pixel order, one return per pixel
    assert scene.pixel[0] >= 0 and scene.pixel[-1] < scene.camera.width * scene.camera.height
    origin, directions = pixel_rays(scene.camera)
    offsets = scene.points - origin
    along = np.einsum("ij,ij->i", offsets, directions[scene.pixel])
    off_ray = np.linalg.norm(offsets - along[:, None] * directions[scene.pixel], axis=1)
    assert off_ray.max() < RAY_TOLERANCE_M and (along > 0).all()
    again = _sensor_scene(name)
    np.testing.assert_array_equal(again.points, scene.points)  # seeded
    np.testing.assert_array_equal(again.labels, scene.labels)


def test_written_organised_scene_reads_back_identical(tmp_path):
    scene = _sensor_scene("stereo")
    files = write_scene(scene, tmp_path, "s")
    assert files.scan.name == "s.pcd"
    data = files.scan.read_bytes()
    body = data[data.index(b"DATA binary\n") + len(b"DATA binary\n") :]
    width, height = scene.camera.width, scene.camera.height
    assert f"WIDTH {width}\nHEIGHT {height}\n".encode() in data[: len(data) - len(body)]
    rows = np.frombuffer(body, "<f4").reshape(width * height, 4)
    absent = np.ones(width * height, bool)
    absent[scene.pixel] = False
    assert np.isnan(rows[absent, :3]).all() and np.isfinite(rows[~absent, :3]).all()
    scan = read_scan(files.scan)
    np.testing.assert_array_equal(scan.points, scene.points.astype(np.float32))
    np.testing.assert_allclose(scan.colors, scene.colors, atol=1 / 255)
    assert scan.dropped == absent.sum()
    np.testing.assert_array_equal(load_labels(files.truth), scene.labels)
    truth = load_truth(files.truth)
    assert truth.spec == scene.spec and truth.scan_units == "m"
    assert truth.num_points == len(scene.points)


def test_scan_in_millimetres_keeps_truth_in_metres(tmp_path):
    for name in ("legacy", "tof"):
        scene = _sensor_scene(name)
        files = write_scene(scene, tmp_path / name, units="mm")
        np.testing.assert_allclose(read_scan(files.scan).points, 1000 * scene.points, atol=2e-4)
        truth = json.loads(files.truth.read_text())
        assert truth["scan_units"] == "mm" and load_truth(files.truth).scan_units == "mm"
        np.testing.assert_allclose(truth["nodes"][0]["center"], scene.nodes[0].center)
        back = load_scan(files.truth)
        np.testing.assert_allclose(back.points, scene.points, atol=FLOAT32_M)
        assert len(back.points) == len(load_labels(files.truth))


@pytest.mark.parametrize("name", ["ideal", "structured", "stereo", "tof"])
def test_camera_distance_places_the_mesh_from_0_4_to_2_m(name):
    profile = SENSOR_PROFILES[name]
    distances = (0.4, 2.0) if name == "structured" else (0.4, 1.0, 2.0)
    for distance in distances:
        spec = SceneSpec(rows=2, columns=2, seed=1, camera_distance_m=distance, sensor=name)
        scene = generate_scene(spec)
        assert (scene.camera.width, scene.camera.height) == (profile.width, profile.height)
        depth = (scene.points - scene.camera.pose[:3, 3]) @ scene.camera.pose[:3, 2]
        assert (depth >= profile.range_m[0]).all() and (depth <= profile.range_m[1]).all()
        rebar = depth[scene.labels == LABEL_REBAR]
        if distance < profile.range_m[0]:
            assert len(rebar) == 0  # the mesh lies nearer than the sensor measures
        else:
            assert len(rebar) > 500 and abs(np.median(rebar) - distance) < 0.03


def test_sensor_artefacts_are_labelled_noise():
    scene = generate_scene(dataclasses.replace(suite_specs("test-8", 1)[0], sensor="stereo"))
    noise = scene.labels == LABEL_NOISE
    assert 0 < noise.mean() < 0.4
    assert (scene.bar_index[noise] == -1).all()
    assert (scene.bar_index[scene.labels == LABEL_REBAR] >= 0).all()


# ----------------------------------------------------------------------------- legacy

# test-8 scene 0 (640 x 480) as generated before the sensor profiles existed
LEGACY_TEST_8 = {
    "points": 61384,
    "labels_sha256": "87a4d7e157ad5c1f",
    "bar_index_sha256": "17d47b926bc861a1",
    "abs_sum_m": 86812.39723901346,
    "color_sum": 48616.736190812546,
    "samples_m": [
        [0.3141481940127697, 1.117260992002421, 0.3312613252041268],
        [0.5076422460677065, 0.9009562865829096, -0.010842844090766544],
        [-0.7404596079000129, 1.2238534979766527, -0.06828831826925978],
    ],
}


def test_legacy_sensor_is_unchanged():
    spec = suite_specs("test-8", 1)[0]
    assert spec.sensor == "legacy"
    scene = generate_scene(spec)
    expected = LEGACY_TEST_8
    assert scene.pixel is None and len(scene.points) == expected["points"]
    for name in ("labels", "bar_index"):
        digest = hashlib.sha256(getattr(scene, name).tobytes()).hexdigest()[:16]
        assert digest == expected[f"{name}_sha256"]
    # raycasts and sums round differently on other CPUs' vector units (seen: 5e-9 relative);
    # a changed scene moves them by far more
    assert math.isclose(float(np.abs(scene.points).sum()), expected["abs_sum_m"], rel_tol=1e-7)
    color_sum = float(scene.colors.astype(float).sum())
    # colours are quantised: a few values on a rounding edge step by a level (seen: 4e-6)
    assert math.isclose(color_sum, expected["color_sum"], rel_tol=1e-5)
    samples = scene.points[[0, len(scene.points) // 2, -1]]
    np.testing.assert_allclose(samples, expected["samples_m"], rtol=0, atol=1e-7)


def test_generate_cli_writes_sensor_scans_in_millimetres(tmp_path, capsys):
    out = tmp_path / "tof"
    argv = ["generate", "--layout", "node", "--sensor", "tof", "--units", "mm", "--out", str(out)]
    assert main(argv) == 0
    assert "scene.pcd" in capsys.readouterr().out
    truth = load_truth(out / "scene.json")
    assert truth.spec.sensor == "tof" and truth.scan_units == "mm"
    assert truth.scan_file == "scene.pcd"
    suite = ["generate", "--suite", "test-1", "--count", "1", "--sensor", "ideal", "--out"]
    assert main([*suite, str(tmp_path / "suite")]) == 0
    assert load_truth(tmp_path / "suite" / "test-1-000.json").spec.sensor == "ideal"
    refused = ["generate", "--sensor", "stereo", "--resolution", "320x240", "--out", str(out)]
    assert main(refused) != 0
