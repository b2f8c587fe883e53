"""`generate_scene`: a rebar mesh with obstacles, seen by a depth camera, with ground truth."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from rebartie.shared.scene.appearance import obstacle_colors, rust_colors, shade
from rebartie.shared.scene.bars import Bar, Crossing, bar_mesh, build_mesh
from rebartie.shared.scene.camera import (
    Camera,
    RayHits,
    cast_rays,
    fit_camera,
    fit_distance,
    pixel_rays,
)
from rebartie.shared.scene.obstacles import Obstacle, View, draw_obstacles, formwork
from rebartie.shared.scene.sensor import (
    flying_pixels,
    gaussian_noise,
    grazing_keep_mask,
    stray_returns,
)
from rebartie.shared.scene.sensors import layout_spec, sensor_profile, sensor_scan
from rebartie.shared.scene.shapes import mesh_vertices
from rebartie.shared.scene.spec import SceneSpec, SceneSpecError
from rebartie.shared.scene.truth import (
    LABEL_NOISE,
    LABEL_OBSTACLE,
    LABEL_REBAR,
    MAX_INCIDENCE_DEG,
    TruthNode,
    incidence_deg,
    node_frames,
    structural_order,
    visible_point_counts,
)
from rebartie.shared.scene.visibility import hidden_mask, outside_view
from rebartie.shared.se3 import make_transform, so3_exp, transform_points

STRAY_GREY = (0.2, 0.8)  # stray returns take a random grey
MIN_DEPTH_M = 0.1  # every bar stays at least this far in front of the camera


@dataclass(frozen=True)
class Scene:
    """A synthetic scan and its ground truth, all in the scan frame (metres).

    `points (N, 3)` float64, `colors (N, 3)` float32 in [0, 1], `labels (N,)` uint8
    (LABEL_REBAR / LABEL_OBSTACLE / LABEL_NOISE), `bar_index (N,)` int16 (the bar a rebar
    point lies on, -1 otherwise), `nodes` in tying order, `bars`, `obstacles`, `up (3,)`,
    `camera` (intrinsics, camera-to-scan pose in optical axes: x right, y down, z forward),
    `mesh_pose (4, 4)` (mesh frame: x right, y normal away from the camera, z up).
    With a depth-sensor profile (`spec.sensor` not `legacy`) the scan is organised: `pixel
    (N,)` int64 is each point's row-major index in the camera's width x height image, points
    in pixel order, at most one per pixel; None for the legacy camera's unorganised scan.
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
    pixel: np.ndarray | None = None

    @property
    def name(self) -> str:
        """The scene's name (from its spec)."""
        return self.spec.name

    @property
    def camera_pose(self) -> np.ndarray:
        """Camera-to-scan transform `(4, 4)` (optical axes: x right, y down, z forward)."""
        return self.camera.pose


def generate_scene(spec: SceneSpec, placed: tuple[Obstacle, ...] = ()) -> Scene:
    """Build, place and scan the scene `spec` describes; same spec, same arrays.

    `placed`: obstacles given in the mesh frame (a wall or a pipe beside a node, as the
    demonstration scenarios set them), added to those the spec draws."""
    obstacle_rng, color_rng, sensor_rng = (
        np.random.default_rng(s) for s in np.random.SeedSequence(spec.seed).spawn(3)
    )
    crossings, bars, obstacles, camera, mesh_pose = _lay_out(layout_spec(spec), obstacle_rng)
    obstacles = obstacles + [obstacle.moved(mesh_pose) for obstacle in placed]
    meshes = [bar_mesh(bar) for bar in bars] + [obstacle.mesh() for obstacle in obstacles]
    profile = sensor_profile(spec.sensor)
    if profile is not None:  # a real sensor's pixels, whatever the view was fitted with
        camera = profile.camera(camera.pose)
    elif spec.target_points is not None:
        camera = camera_for_budget(camera, meshes, spec.target_points)
    hits = cast_rays(camera, meshes)
    base_colors = _base_colors(color_rng, len(bars), len(obstacles))
    points, colors, labels, bar_index, pixel = _sense(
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
        pixel=pixel,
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
        mesh_rotation(spec), np.array([spec.offset_m[0], distance, spec.offset_m[1]])
    )
    bars = [bar.moved(mesh_pose) for bar in mesh_bars]
    view = View(camera.width / 2 / camera.fx, camera.height / 2 / camera.fy)
    # ribs (a millimetre or two) change neither what hides what nor where obstacles go
    bar_meshes = [bar_mesh(dataclasses.replace(bar, ribbed=False)) for bar in bars]
    bar_vertices = mesh_vertices(bar_meshes)
    origin = camera.pose[:3, 3]
    centers, poses, contacts = node_frames(crossings, bars, mesh_pose, origin)
    hidden = hidden_mask(crossings, bars, bar_meshes, mesh_pose, origin, contacts)
    hidden |= incidence_deg(poses, origin) > MAX_INCIDENCE_DEG  # seen edge-on
    profile = sensor_profile(spec.sensor)  # a sensor's own pixels and range, if it has them
    sensed = camera if profile is None else profile.camera(camera.pose)
    hidden |= outside_view(sensed, centers, None if profile is None else profile.range_m)
    crossings = [
        dataclasses.replace(c, hidden=bool(h)) for c, h in zip(crossings, hidden, strict=True)
    ]
    slabs = formwork(spec.wall_gap_m, spec.floor_gap_m, bar_vertices, mesh_pose, origin)
    taken = tuple(slab.side for slab in slabs)
    obstacles = draw_obstacles(rng, spec.obstacles, bar_vertices, view, taken) + slabs
    return crossings, bars, obstacles, camera, mesh_pose


def hidden_crossings(spec: SceneSpec) -> np.ndarray:
    """Indices (into `build_mesh` crossings) of the crossings the camera does not see: front
    bars hide them (`rebartie.shared.scene.visibility`), it sees them more obliquely than
    MAX_INCIDENCE_DEG, or they lie outside its image or its sensor's range. Obstacles never
    hide bars."""
    crossings, *_ = _lay_out(
        layout_spec(dataclasses.replace(spec, obstacles=0)), np.random.default_rng(0)
    )
    return np.flatnonzero([crossing.hidden for crossing in crossings])


def tilt_rotation(tilt_deg: tuple[float, float, float]) -> np.ndarray:
    """Rotation `(3, 3)` of small tilts about x, then y, then z (degrees)."""
    about_x, about_y, about_z = np.diag(np.radians(tilt_deg))  # rotation vectors (3,)
    return so3_exp(about_z) @ so3_exp(about_y) @ so3_exp(about_x)


def mesh_rotation(spec: SceneSpec) -> np.ndarray:
    """Rotation `(3, 3)` of the mesh in front of the camera: its tilts, then the view."""
    if spec.view_deg == (0.0, 0.0):
        return tilt_rotation(spec.tilt_deg)
    return spec.view_rotation() @ tilt_rotation(spec.tilt_deg)


def view_half_extent(spec: SceneSpec) -> np.ndarray:
    """How far `spec`'s placed mesh reaches from the optical axis in x and z `(2,)`, metres.

    A flat mesh seen square-on is measured as it stands; a cage or an oblique view, whose
    near parts come closer, by the tangents it spans times the camera distance.
    """
    bars, _ = build_mesh(spec)
    ends = np.concatenate([bar.axis_points() for bar in bars])
    ends = ends @ mesh_rotation(spec).T + np.array([spec.offset_m[0], 0, spec.offset_m[1]])
    widest = max(bar.radius for bar in bars)
    flat = np.abs(ends[:, [0, 2]]).max(axis=0) + widest
    if spec.view_deg == (0.0, 0.0) and spec.structure == "mesh":
        return flat
    if spec.camera_distance_m is not None:
        return _spanned(ends, spec.camera_distance_m) + widest
    for _ in range(2):  # the fitted distance, with the near parts counted
        flat = _spanned(ends, fit_distance(flat, spec.fov_deg, spec.image_size)) + widest
    return flat


def _spanned(points: np.ndarray, distance: float) -> np.ndarray:
    """Half extent `(2,)` in x and z at `distance` m spanning the same tangents as `points`
    `(N, 3)` (placed, y relative to the mesh origin at `distance` from the camera)."""
    depth = distance + points[:, 1]
    if depth.min() < MIN_DEPTH_M:
        raise SceneSpecError(
            f"camera_distance_m {distance:.2f} puts the camera within {MIN_DEPTH_M} m of a bar"
        )
    return (np.abs(points[:, [0, 2]]) * (distance / depth)[:, None]).max(axis=0)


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
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """Points, colours, labels, bar indices and pixel indices (None: unorganised, the
    legacy camera) as the sensor returns them, in pixel order."""
    profile = sensor_profile(spec.sensor)
    if profile is not None:
        return sensor_scan(rng, profile, camera, hits, base_colors, n_bars)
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
        None,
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
    camera = spec.transform_matrix()[:3, 3]  # the camera sits at the origin before it
    centers, poses, _ = node_frames(crossings, bars, mesh_pose, camera)
    layers = np.array([c.layer for c in crossings])
    rows = np.array([c.row for c in crossings])
    order = structural_order(centers, mesh_pose[:3, :3], layers, rows)
    visible = visible_point_counts(points, labels, centers)
    nodes = []
    for index, k in enumerate(order):
        crossing = crossings[k]
        nodes.append(
            TruthNode(
                index,
                centers[k],
                poses[k],
                crossing.bars,
                crossing.layer,
                crossing.row,
                crossing.column,
                int(visible[k]),
                not crossing.hidden,
            )
        )
    return nodes
