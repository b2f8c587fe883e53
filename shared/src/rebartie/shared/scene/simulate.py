"""`generate_scene`: a rebar mesh with obstacles, seen by a depth camera, with ground truth."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import open3d as o3d

from rebartie.shared.scene.appearance import obstacle_colors, rust_colors, shade
from rebartie.shared.scene.bars import Bar, Crossing, axis_contact, bar_mesh, build_mesh
from rebartie.shared.scene.camera import Camera, RayHits, cast_rays, fit_camera, pixel_rays
from rebartie.shared.scene.obstacles import Obstacle, View, draw_obstacles
from rebartie.shared.scene.sensor import (
    flying_pixels,
    gaussian_noise,
    grazing_keep_mask,
    stray_returns,
)
from rebartie.shared.scene.shapes import mesh_vertices
from rebartie.shared.scene.spec import SceneSpec
from rebartie.shared.scene.truth import (
    LABEL_NOISE,
    LABEL_OBSTACLE,
    LABEL_REBAR,
    TruthNode,
    structural_order,
    tying_pose,
    visible_point_counts,
)
from rebartie.shared.se3 import make_transform, so3_exp, transform_points

STRAY_GREY = (0.2, 0.8)  # stray returns take a random grey
PROBE_GAP_M = 0.004  # visibility probes sit this far beside the crossing bar's silhouette
PROBE_TOLERANCE_M = 0.001  # a probe is seen when its ray stops within this of it


@dataclass(frozen=True)
class Scene:
    """A synthetic scan and its ground truth, all in the scan frame (metres).

    `points (N, 3)` float64, `colors (N, 3)` float32 in [0, 1], `labels (N,)` uint8
    (LABEL_REBAR / LABEL_OBSTACLE / LABEL_NOISE), `bar_index (N,)` int16 (the bar a rebar
    point lies on, -1 otherwise), `nodes` in tying order, `bars`, `obstacles`, `up (3,)`,
    `camera` (intrinsics, camera-to-scan pose in optical axes: x right, y down, z forward),
    `mesh_pose (4, 4)` (mesh frame: x right, y normal away from the camera, z up).
    """

    spec: SceneSpec
    points: np.ndarray
    colors: np.ndarray
    labels: np.ndarray
    bar_index: np.ndarray
    nodes: list[TruthNode]
    bars: list[Bar]
    obstacles: list[Obstacle]
    up: np.ndarray
    camera: Camera
    mesh_pose: np.ndarray

    @property
    def name(self) -> str:
        """The scene's name (from its spec)."""
        return self.spec.name

    @property
    def camera_pose(self) -> np.ndarray:
        """Camera-to-scan transform `(4, 4)` (optical axes: x right, y down, z forward)."""
        return self.camera.pose


def generate_scene(spec: SceneSpec) -> Scene:
    """Build, place and scan the scene `spec` describes; same spec, same arrays."""
    obstacle_rng, color_rng, sensor_rng = (
        np.random.default_rng(s) for s in np.random.SeedSequence(spec.seed).spawn(3)
    )
    crossings, bars, obstacles, camera, mesh_pose = _lay_out(spec, obstacle_rng)
    meshes = [bar_mesh(bar) for bar in bars] + [obstacle.mesh() for obstacle in obstacles]
    if spec.target_points is not None:
        camera = camera_for_budget(camera, meshes, spec.target_points)
    hits = cast_rays(camera, meshes)
    base_colors = _base_colors(color_rng, len(bars), len(obstacles))
    points, colors, labels, bar_index = _sense(
        sensor_rng, spec, camera, hits, base_colors, len(bars)
    )
    # the whole scene moves as one: points, bars, obstacles, camera and truth
    transform = spec.transform_matrix()
    points = transform_points(transform, points)
    bars = [bar.moved(transform) for bar in bars]
    mesh_pose = transform @ mesh_pose
    return Scene(
        spec=spec,
        points=points,
        colors=colors,
        labels=labels,
        bar_index=bar_index,
        nodes=_truth_nodes(spec, crossings, bars, mesh_pose, points, labels),
        bars=bars,
        obstacles=[obstacle.moved(transform) for obstacle in obstacles],
        up=transform[:3, :3] @ np.array([0.0, 0.0, 1.0]),
        camera=dataclasses.replace(camera, pose=transform @ camera.pose),
        mesh_pose=mesh_pose,
    )


def _lay_out(
    spec: SceneSpec, rng: np.random.Generator
) -> tuple[list[Crossing], list[Bar], list[Obstacle], Camera, np.ndarray]:
    """Crossings, bars, obstacles, camera and mesh pose `(4, 4)` before the scene transform."""
    mesh_bars, crossings = build_mesh(spec)
    camera, distance = fit_camera(
        view_half_extent(spec), spec.fov_deg, spec.image_size, spec.camera_distance_m
    )
    mesh_pose = make_transform(
        tilt_rotation(spec.tilt_deg), np.array([spec.offset_m[0], distance, spec.offset_m[1]])
    )
    bars = [bar.moved(mesh_pose) for bar in mesh_bars]
    view = View(camera.width / 2 / camera.fx, camera.height / 2 / camera.fy)
    bar_vertices = mesh_vertices([bar_mesh(bar) for bar in bars])
    obstacles = draw_obstacles(rng, spec.obstacles, bar_vertices, view)
    return crossings, bars, obstacles, camera, mesh_pose


def hidden_crossings(spec: SceneSpec) -> np.ndarray:
    """Indices (into `build_mesh` crossings) of the crossings that front bars hide.

    Two probe points sit on the camera-facing surface of each of a crossing's bars, one on
    either side just beside the other bar; a crossing is hidden unless the camera sees a
    probe on each bar (it sees the cross). Obstacles never hide bars, so they are left out.
    """
    crossings, bars, _, camera, mesh_pose = _lay_out(
        dataclasses.replace(spec, obstacles=0), np.random.default_rng(0)
    )
    probes, owners = _crossing_probes(crossings, bars, mesh_pose[:3, 1])
    origin = camera.pose[:3, 3]
    offsets = probes.reshape(-1, 3) - origin
    distance = np.linalg.norm(offsets, axis=1)
    rays = np.concatenate([np.broadcast_to(origin, offsets.shape), offsets / distance[:, None]], 1)
    raycaster = o3d.t.geometry.RaycastingScene()
    for bar in bars:
        raycaster.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(bar_mesh(bar)))
    # open3d's stubs drop the dtype and device defaults of Tensor(np_array)
    ray_tensor = o3d.core.Tensor(rays.astype(np.float32))  # type: ignore[call-overload]
    result = raycaster.cast_rays(ray_tensor)
    hit = result["geometry_ids"].numpy().astype(np.int64) == owners.ravel()
    hit &= np.abs(result["t_hit"].numpy() - distance) < PROBE_TOLERANCE_M
    both_bars_seen = hit.reshape(-1, 2, 2).any(axis=2).all(axis=1)
    return np.flatnonzero(~both_bars_seen)


def _crossing_probes(
    crossings: list[Crossing], bars: list[Bar], away: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Probe points `(C, 4, 3)` beside each crossing on its bars' camera-facing surfaces (two
    per bar), and the bar `(C, 4)` each lies on; `away` `(3,)`: the normal away from the camera."""
    probes, owners = [], []
    for crossing in crossings:
        pair = [bars[b] for b in crossing.bars]
        center = axis_contact(*pair)
        for (index, bar), other in zip(
            zip(crossing.bars, pair, strict=True), pair[::-1], strict=True
        ):
            on_axis = bar.point + ((center - bar.point) @ bar.direction) * bar.direction
            front = on_axis - bar.radius * away
            for sign in (-1.0, 1.0):
                probes.append(front + sign * (other.radius + PROBE_GAP_M) * bar.direction)
                owners.append(index)
    return np.reshape(probes, (-1, 4, 3)), np.reshape(owners, (-1, 4))


def tilt_rotation(tilt_deg: tuple[float, float, float]) -> np.ndarray:
    """Rotation `(3, 3)` of small tilts about x, then y, then z (degrees)."""
    about_x, about_y, about_z = np.diag(np.radians(tilt_deg))  # rotation vectors (3,)
    return so3_exp(about_z) @ so3_exp(about_y) @ so3_exp(about_x)


def view_half_extent(spec: SceneSpec) -> np.ndarray:
    """How far `spec`'s placed mesh reaches from the optical axis in x and z `(2,)`, metres."""
    bars, _ = build_mesh(spec)
    ends = np.concatenate(
        [[bar.point + s * bar.length / 2 * bar.direction for s in (-1, 1)] for bar in bars]
    )
    ends = ends @ tilt_rotation(spec.tilt_deg).T + np.array([spec.offset_m[0], 0, spec.offset_m[1]])
    widest = max(bar.radius for bar in bars)
    return np.abs(ends[:, [0, 2]]).max(axis=0) + widest


def camera_for_budget(camera: Camera, meshes: list, target_points: int) -> Camera:
    """The camera at the resolution that gives about `target_points` returns."""
    probe = camera.with_resolution(max(64, camera.width // 4), max(48, camera.height // 4))
    hits = cast_rays(probe, meshes)
    # expected returns per pixel, counting the grazing-angle losses of the sensor model
    cosine = np.abs(np.einsum("ij,ij->i", hits.normal, hits.direction))
    per_pixel = np.clip(cosine / 0.15, 0, 1).sum() / (probe.width * probe.height)
    pixels = target_points / max(per_pixel, 1e-3)
    aspect = camera.width / camera.height
    width = round(float(np.sqrt(pixels * aspect)))
    return camera.with_resolution(width, max(16, round(width / aspect)))


def _base_colors(rng: np.random.Generator, n_bars: int, n_obstacles: int) -> np.ndarray:
    """Base colour `(G, 3)` of every geometry: bars first, then obstacles."""
    return np.concatenate([rust_colors(rng, n_bars), obstacle_colors(rng, n_obstacles)])


def _sense(
    rng: np.random.Generator,
    spec: SceneSpec,
    camera: Camera,
    hits: RayHits,
    base_colors: np.ndarray,
    n_bars: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Points, colours, labels and bar indices as the sensor returns them, in pixel order."""
    keep = grazing_keep_mask(rng, hits)
    geometry = hits.geometry[keep]
    points = gaussian_noise(rng, hits.points[keep], spec.noise_std_m)
    colors = shade(rng, base_colors[geometry], hits.normal[keep], hits.direction[keep])
    labels = np.where(geometry < n_bars, LABEL_REBAR, LABEL_OBSTACLE).astype(np.uint8)
    bar_index = np.where(geometry < n_bars, geometry, -1).astype(np.int16)
    pixel = hits.ray[keep]
    outliers = round(spec.outlier_fraction * len(points))
    flown, moved = flying_pixels(rng, points, hits.direction[keep], outliers // 2)
    points[flown], labels[flown], bar_index[flown] = moved, LABEL_NOISE, -1
    stray = _stray_points(rng, camera, hits, outliers - outliers // 2)
    order = np.argsort(np.concatenate([pixel, stray[0]]), kind="stable")
    return (
        np.concatenate([points, stray[1]])[order],
        np.concatenate([colors, stray[2]])[order],
        np.concatenate([labels, np.full(len(stray[0]), LABEL_NOISE, np.uint8)])[order],
        np.concatenate([bar_index, np.full(len(stray[0]), -1, np.int16)])[order],
    )


def _stray_points(
    rng: np.random.Generator, camera: Camera, hits: RayHits, count: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel indices `(S,)`, points `(S, 3)` and grey colours `(S, 3)` of stray returns."""
    origin, directions = pixel_rays(camera)
    far = float(hits.distance.max()) + 0.3 if len(hits.distance) else 2.0
    pixel = rng.integers(len(directions), size=count)
    points = stray_returns(rng, origin, directions[pixel], count, (0.3, far))
    grey = rng.uniform(*STRAY_GREY, (count, 1)) * np.ones((1, 3))
    return pixel, points, grey.astype(np.float32)


def _truth_nodes(
    spec: SceneSpec,
    crossings: list[Crossing],
    bars: list[Bar],
    mesh_pose: np.ndarray,
    points: np.ndarray,
    labels: np.ndarray,
) -> list[TruthNode]:
    """The ground-truth nodes in the paper's tying order (all in the scan frame)."""
    centers = np.array([axis_contact(bars[c.bars[0]], bars[c.bars[1]]) for c in crossings])
    normal = mesh_pose[:3, 1]
    layers = np.array([c.layer for c in crossings])
    rows = np.array([c.row for c in crossings])
    order = structural_order(centers, mesh_pose[:3, :3], layers, rows)
    visible = visible_point_counts(points, labels, centers)
    nodes = []
    for index, k in enumerate(order):
        crossing = crossings[k]
        horizontal, vertical = (bars[b].direction for b in crossing.bars)
        pose = tying_pose(centers[k], normal, horizontal, vertical)
        nodes.append(
            TruthNode(
                index,
                centers[k],
                pose,
                crossing.bars,
                crossing.layer,
                crossing.row,
                crossing.column,
                int(visible[k]),
            )
        )
    return nodes
