"""Real-site scenes: skewed, gapped, bowed and ribbed bars, cages, walls, oblique views.

Tolerances: straight axes are exact to float64 rounding (1e-9 m); a curved axis is a
polyline sampled along a smooth curve and the truth sits on the smooth curve, so distances
to the polyline are within its sagitta (0.05 mm); angles to 1e-6 degrees.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math

import numpy as np
import pytest

from rebartie.shared.scene import (
    LABEL_OBSTACLE,
    LABEL_REBAR,
    SceneSpec,
    SceneSpecError,
    TruthNode,
    generate_scene,
)
from rebartie.shared.scene.bars import bar_mesh, build_mesh, distance_to_axis
from rebartie.shared.scene.camera import cast_rays, fit_camera
from rebartie.shared.scene.files import load_truth, write_scene
from rebartie.shared.scene.real_suites import REAL_SUITES, view_spill
from rebartie.shared.scene.ribs import rib_height
from rebartie.shared.scene.simulate import hidden_crossings
from rebartie.shared.scene.suites import suite_specs
from rebartie.shared.scene.truth import MAX_INCIDENCE_DEG
from rebartie.shared.scene.visibility import outside_view
from rebartie.shared.se3 import random_transform, transform_points

SMALL = (320, 240)
CURVED_TOLERANCE_M = 5e-5


def _contact_distance(spec: SceneSpec, first, second) -> float:
    """Distance (m) a node center should keep from each of its two bars' axes."""
    return (first.radius + second.radius + spec.bar_gap_m) / 2


def _assert_centers_between_axes(scene, tolerance: float) -> None:
    """Every node center lies (r1 + r2 + gap) / 2 from both of its bars' axes."""
    for node in scene.nodes:
        first, second = (scene.bars[b] for b in node.bars)
        want = _contact_distance(scene.spec, first, second)
        for bar in (first, second):
            assert distance_to_axis(node.center[None], bar)[0] == pytest.approx(want, abs=tolerance)


def _assert_proper_pose(scene, node) -> None:
    """A right-handed frame at the center, z away from the camera, y = z x x."""
    rotation = node.pose[:3, :3]
    np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-12)
    assert np.linalg.det(rotation) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(node.pose[:3, 3], node.center, atol=1e-12)
    x, y, z = rotation.T
    assert z @ (node.center - scene.camera.pose[:3, 3]) > 0
    np.testing.assert_allclose(y, np.cross(z, x), atol=1e-12)


# --- the paper's suites stay as they were -------------------------------------------------

LEGACY_KEYS = [
    *("name", "suite", "seed", "rows", "columns", "layers", "diameter_m", "cross_diameter_m"),
    *("spacing_m", "layer_gap_m", "overhang", "horizontal_in_front", "tilt_deg", "offset_m"),
    *("camera_distance_m", "fov_deg", "image_size", "target_points", "obstacles"),
    *("noise_std_m", "outlier_fraction", "transform"),
]


def test_legacy_suite_draws_are_unchanged():
    """Golden hash of the first 10 specs of test-8 and test-11 (fields before real sites)."""
    digest = hashlib.sha256()
    for name in ("test-8", "test-11"):
        for spec in suite_specs(name, 10):
            data = spec.to_dict()
            digest.update(json.dumps([data[k] for k in LEGACY_KEYS]).encode())
    assert digest.hexdigest()[:16] == "777980374d116ed7"


GOLDEN_REL = 1e-7  # golden sums across CPUs (rounding differs in the last digits)
GOLDEN_ATOL_M = 1e-7  # golden coordinates: a tenth of a micrometre


def test_legacy_test_8_scene_is_unchanged():
    """Golden point count, checksums and a pose of test-8-000 at 320x240 (before real sites)."""
    scene = generate_scene(suite_specs("test-8", 1, image_size=SMALL)[0])
    assert len(scene.points) == 15258
    # raycasts and sums round differently on other CPUs' vector units (seen: 5e-9 relative);
    # a changed scene moves them by far more
    assert float(scene.points.mean()) == pytest.approx(0.36522377304349574, rel=GOLDEN_REL)
    assert float(np.abs(scene.points).sum()) == pytest.approx(21569.54355791449, rel=GOLDEN_REL)
    assert hashlib.sha256(scene.labels.tobytes()).hexdigest()[:16] == "21ce19066492356b"
    expected = [-0.031370447491, 1.059500016794, 0.156232413242]
    np.testing.assert_allclose(scene.nodes[5].pose[:3, 3], expected, atol=GOLDEN_ATOL_M)
    assert all(node.visible for node in scene.nodes)


def test_new_fields_default_to_the_paper_scene():
    """A spec that spells out every real-site default is the same spec, and scene."""
    plain = SceneSpec(rows=2, columns=2, seed=4, image_size=(160, 120))
    spelled = SceneSpec(
        **{
            **plain.to_dict(),
            "structure": "mesh",
            "crossing_angle_deg": 90.0,
            "bar_gap_m": 0.0,
            "bow_m": 0.0,
            "sag_m": 0.0,
            "ribbed": False,
            "view_deg": (0.0, 0.0),
            "wall_gap_m": None,
            "floor_gap_m": None,
        }
    )
    assert spelled == plain
    np.testing.assert_array_equal(generate_scene(spelled).points, generate_scene(plain).points)


# --- specs ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"crossing_angle_deg": 40.0}, "crossing_angle_deg must be 45-90, got 40.0"),
        ({"bar_gap_m": 0.02}, "bar_gap_m must be 0-10 mm, got 0.02"),
        ({"bow_m": 0.08}, "bow_m must be 0-50 mm, got 0.08"),
        ({"sag_m": -0.06}, "sag_m must be within 50 mm, got -0.06"),
        ({"spacing_m": 0.1, "bow_m": 0.04}, "bow_m 0.04 brings parallel"),
        ({"view_deg": (40.0, 30.0)}, r"view_deg \(40.0, 30.0\) looks 48.4 deg"),
        ({"wall_gap_m": 0.01}, "wall_gap_m must be 0.05-0.5 m, got 0.01"),
        ({"floor_gap_m": -0.1}, "floor_gap_m must be 0-1 m, got -0.1"),
        ({"structure": "dome"}, "structure must be one of .*'dome'"),
        ({"structure": "cage-round", "columns": 2}, "cage-round: columns .* got 2 x"),
        ({"structure": "cage-round", "columns": 8, "layers": 2}, "cage-round: layers must be 1"),
        ({"structure": "cage-rect", "columns": 3, "layer_gap_m": 0.05}, "got 0.05"),
        ({"structure": "cage-rect", "columns": 3, "bow_m": 0.01}, "are for meshes"),
    ],
)
def test_bad_real_site_values_are_refused_by_name(fields, message):
    with pytest.raises(SceneSpecError, match=message):
        SceneSpec(**fields)


def test_real_site_specs_round_trip_through_a_dict():
    spec = SceneSpec(
        rows=2,
        columns=3,
        crossing_angle_deg=62.5,
        bar_gap_m=0.003,
        bow_m=0.02,
        sag_m=-0.015,
        ribbed=True,
        view_deg=(30.0, 10.0),
        wall_gap_m=0.12,
        floor_gap_m=0.2,
        sensor="tof",
        transform=random_transform(np.random.default_rng(3)),
    )
    again = SceneSpec.from_dict(json.loads(json.dumps(spec.to_dict())))
    assert again == spec and isinstance(again.view_deg, tuple)
    cage = SceneSpec(structure="cage-rect", rows=3, columns=3, layer_gap_m=0.3)
    assert SceneSpec.from_dict(cage.to_dict()) == cage
    assert cage.layout == "cage-rect" and cage.node_count == 18


def test_truth_nodes_without_visibility_read_as_visible():
    """Truth files written before visibility was recorded: every node counts as seen."""
    node = generate_scene(SceneSpec(seed=1, image_size=(160, 120))).nodes[0]
    data = node.to_dict()
    assert data["visible"] is True
    del data["visible"]
    assert TruthNode.from_dict(data).visible


# --- skewed and gapped crossings -----------------------------------------------------------


@pytest.fixture(scope="module")
def skew_scene():
    spec = SceneSpec(
        rows=2,
        columns=3,
        layers=2,
        crossing_angle_deg=58.0,
        bar_gap_m=0.004,
        diameter_m=0.016,
        cross_diameter_m=0.012,
        spacing_m=0.2,
        seed=5,
        image_size=SMALL,
    )
    return generate_scene(spec)


def test_skewed_gapped_centers_lie_halfway_between_the_axes(skew_scene):
    """Axes (r1 + r2 + gap) apart along the normal, the center halfway: exact to 1e-9 m."""
    _assert_centers_between_axes(skew_scene, 1e-9)
    normal = skew_scene.mesh_pose[:3, 1]
    for node in skew_scene.nodes:
        first, second = (skew_scene.bars[b] for b in node.bars)
        assert first.direction @ normal == pytest.approx(0.0, abs=1e-12)
        assert second.direction @ normal == pytest.approx(0.0, abs=1e-12)


def test_crossings_meet_at_the_asked_angle(skew_scene):
    """The vertical bars lean in the mesh plane; the tying x bisects the two bars."""
    for node in skew_scene.nodes:
        first, second = (skew_scene.bars[b] for b in node.bars)
        angle = math.degrees(math.acos(first.direction @ second.direction))
        assert angle == pytest.approx(58.0, abs=1e-6)
        _assert_proper_pose(skew_scene, node)
        np.testing.assert_allclose(node.pose[:3, 2], skew_scene.mesh_pose[:3, 1], atol=1e-12)
        x = node.pose[:3, 0]
        assert x @ first.direction == pytest.approx(x @ second.direction, abs=1e-12)
        assert node.visible_points > 0 or not node.visible


# --- bowed, sagging and ribbed bars --------------------------------------------------------


@pytest.fixture(scope="module")
def bent_scene():
    spec = SceneSpec(
        rows=3,
        columns=3,
        bow_m=0.03,
        sag_m=0.025,
        bar_gap_m=0.002,
        spacing_m=0.22,
        seed=7,
        image_size=SMALL,
    )
    return generate_scene(spec)


def test_bent_bars_bow_and_sag_up_to_what_was_asked(bent_scene):
    """In-plane bows reach up to 3 cm off the chord; the mesh middle sags by 2.5 cm."""
    bows = []
    for bar in bent_scene.bars:
        axis = bar.axis_points()
        chord = axis[-1] - axis[0]
        chord /= np.linalg.norm(chord)
        off = axis - axis[0] - ((axis - axis[0]) @ chord)[:, None] * chord
        bows.append(np.linalg.norm(off, axis=1).max())
    assert max(bows) <= 0.03 + 0.025 + 1e-6 and max(bows) > 0.015
    spec = dataclasses.replace(bent_scene.spec, bow_m=0.0)
    flat_bars, _ = build_mesh(dataclasses.replace(spec, sag_m=0.0))
    sag_bars, _ = build_mesh(spec)
    pairs = zip(sag_bars, flat_bars, strict=True)
    depth = [s.point[1] - f.point[1] for s, f in pairs if np.abs(f.point[[0, 2]]).max() < 1e-9]
    assert depth and np.allclose(depth, 0.025, atol=1e-4)


def test_bent_centers_are_the_midpoints_of_the_closest_points(bent_scene):
    """Within the polyline's sagitta of (r1 + r2 + gap) / 2 from both curved axes."""
    _assert_centers_between_axes(bent_scene, CURVED_TOLERANCE_M)
    assert all(bar.curved for bar in bent_scene.bars)


def test_bent_tying_pose_follows_the_local_tangents(bent_scene):
    """z normal to both local tangents, x their bisector, all seen."""
    for node in bent_scene.nodes:
        _assert_proper_pose(bent_scene, node)
        tangents = []
        for bar in (bent_scene.bars[b] for b in node.bars):
            axis = bar.axis_points()
            k = int(np.argmin(np.linalg.norm(axis - node.center, axis=1)))
            tangent = axis[min(k + 1, len(axis) - 1)] - axis[max(k - 1, 0)]
            tangents.append(tangent / np.linalg.norm(tangent))
        x, _, z = node.pose[:3, :3].T
        assert np.abs(z @ np.array(tangents).T).max() < 2e-3  # finite-difference tangents
        assert abs(abs(x @ tangents[0]) - abs(x @ tangents[1])) < 2e-3
        assert node.visible and node.visible_points > 0


def test_ribbed_bars_stay_within_their_ribs_and_budget():
    """Rebar points lie between the core and the rib tops; a 1 m, 16 mm ribbed bar costs
    under 32k triangles (5 rings of 32 facets per 11.2 mm rib spacing)."""
    spec = SceneSpec(rows=1, columns=2, ribbed=True, seed=2, image_size=(480, 360))
    scene = generate_scene(spec)
    for index, bar in enumerate(scene.bars):
        off = distance_to_axis(scene.points[scene.bar_index == index], bar) - bar.radius
        assert off.min() > -1e-4 and off.max() < rib_height(bar.diameter) + 1e-4
        assert off.max() > 0.5 * rib_height(bar.diameter)  # the ribs are seen
    one_metre = dataclasses.replace(scene.bars[0], length=1.0)
    assert len(bar_mesh(one_metre).triangles) < 32_000


# --- cages ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def round_cage():
    spec = SceneSpec(
        structure="cage-round",
        rows=4,
        columns=7,  # an odd count: the far rods stand behind the gaps between the near ones
        spacing_m=0.12,
        diameter_m=0.02,
        cross_diameter_m=0.01,
        bar_gap_m=0.001,
        camera_distance_m=1.0,
        seed=3,
        image_size=(480, 360),
    )
    return generate_scene(spec)


@pytest.fixture(scope="module")
def rect_cage():
    spec = SceneSpec(
        structure="cage-rect",
        rows=3,
        columns=3,
        spacing_m=0.15,
        layer_gap_m=0.3,
        diameter_m=0.02,
        cross_diameter_m=0.012,
        camera_distance_m=1.0,
        view_deg=(25.0, 10.0),
        seed=4,
        image_size=(480, 360),
    )
    return generate_scene(spec)


@pytest.mark.parametrize("name", ["round_cage", "rect_cage"])
def test_cage_centers_lie_halfway_between_rod_and_spiral(name, request):
    scene = request.getfixturevalue(name)
    assert len(scene.nodes) == scene.spec.node_count
    _assert_centers_between_axes(scene, CURVED_TOLERANCE_M)
    for node in scene.nodes:
        _assert_proper_pose(scene, node)


def test_round_cage_pose_points_along_the_cage_normal(round_cage):
    """z is radial (away from the camera); the rod's tangent is up."""
    scene = round_cage
    centers = np.array([n.center for n in scene.nodes])
    local = transform_points(np.linalg.inv(scene.mesh_pose), centers)
    axis_y = np.mean([b.point[1] for b in build_mesh(scene.spec)[0][1:]])
    for node, center in zip(scene.nodes, local, strict=True):
        radial = np.array([center[0], center[1] - axis_y, 0.0])
        radial = scene.mesh_pose[:3, :3] @ (radial / np.linalg.norm(radial))
        assert abs(node.pose[:3, 2] @ radial) > 0.999
        rod = scene.bars[node.bars[1]]
        assert abs(rod.direction @ scene.mesh_pose[:3, 2]) == pytest.approx(1.0)


@pytest.mark.parametrize("name", ["round_cage", "rect_cage"])
def test_cage_visibility_agrees_with_the_rendered_points(name, request):
    """Visible nodes, far-side ones among them, show both bars near the center; the hidden
    ones show fewer points than the visible ones."""
    scene = request.getfixturevalue(name)
    visible = [n for n in scene.nodes if n.visible]
    hidden = [n for n in scene.nodes if not n.visible]
    assert hidden and any(n.layer == 1 for n in visible)  # the far side shows through
    for node in visible:
        near = np.linalg.norm(scene.points - node.center, axis=1) < 0.025
        assert set(node.bars) <= set(scene.bar_index[near].tolist()), node
    assert np.median([n.visible_points for n in hidden]) < np.median(
        [n.visible_points for n in visible]
    )
    indices = {(n.layer, n.row, n.column) for n in hidden}
    _, crossings = build_mesh(scene.spec)
    flagged = {
        (crossings[i].layer, crossings[i].row, crossings[i].column)
        for i in hidden_crossings(scene.spec)
    }
    assert indices == flagged


def test_cage_silhouette_nodes_count_as_unseen(round_cage):
    """Nodes whose approach axis is within 90 - MAX_INCIDENCE_DEG of the view's normal are
    hidden even where the probes see both bars."""
    camera = round_cage.camera.pose[:3, 3]
    for node in round_cage.nodes:
        ray = node.center - camera
        angle = math.degrees(math.acos(ray @ node.pose[:3, 2] / np.linalg.norm(ray)))
        if angle > MAX_INCIDENCE_DEG:
            assert not node.visible


def test_cage_truth_moves_with_the_scene_and_reads_back(round_cage, tmp_path):
    transform = random_transform(np.random.default_rng(9), translation_scale=1.0)
    moved = generate_scene(dataclasses.replace(round_cage.spec, transform=transform))
    for a, b in zip(round_cage.nodes, moved.nodes, strict=True):
        assert (a.bars, a.row, a.column, a.visible) == (b.bars, b.row, b.column, b.visible)
        np.testing.assert_allclose(b.pose, transform @ a.pose, atol=1e-9)
    truth = load_truth(write_scene(moved, tmp_path).truth)
    assert truth.spec == moved.spec
    assert [n.visible for n in truth.nodes] == [n.visible for n in moved.nodes]
    assert len(truth.bars[0]["centerline"]) == len(moved.bars[0].centerline)


def test_nodes_out_of_the_picture_or_the_range_are_unseen():
    camera, _ = fit_camera(np.array([0.2, 0.2]), 70.0, (64, 48), 1.0)
    centers = np.array([[0.0, 1.0, 0.0], [5.0, 1.0, 0.0], [0.0, -1.0, 0.0], [0.1, 3.0, 0.1]])
    assert outside_view(camera, centers).tolist() == [False, True, True, False]
    assert outside_view(camera, centers, (0.3, 2.0)).tolist() == [False, True, True, True]


def test_sensor_scene_visible_nodes_are_in_its_points():
    """Through a depth sensor's own pixels (and holes): every visible node has points."""
    scene = generate_scene(suite_specs("real-stereo", 1)[0])
    assert scene.pixel is not None  # organised: the sensor model made it
    assert all(n.visible and n.visible_points > 0 for n in scene.nodes)


# --- walls, floors and oblique views -------------------------------------------------------


def test_wall_and_floor_stand_where_asked_and_hide_no_bar():
    spec = SceneSpec(
        rows=2, columns=3, layers=2, wall_gap_m=0.12, floor_gap_m=0.1, obstacles=3, seed=6,
        image_size=SMALL, view_deg=(20.0, 8.0),
    )  # fmt: skip
    scene = generate_scene(spec)
    wall = [o for o in scene.obstacles if o.kind == "plane" and o.side == "behind"]
    floor = [o for o in scene.obstacles if o.kind == "plane" and o.side == "below"]
    assert len(wall) == 1 and len(floor) == 1
    assert not any(o.side in ("behind", "below") for o in scene.obstacles if o.kind != "plane")
    to_mesh = np.linalg.inv(scene.mesh_pose)
    bars = [bar_mesh(bar) for bar in scene.bars]
    vertices = transform_points(to_mesh, np.concatenate([np.asarray(m.vertices) for m in bars]))
    wall_face = (to_mesh @ wall[0].pose)[1, 3] - wall[0].size[1] / 2
    floor_top = (to_mesh @ floor[0].pose)[2, 3] + floor[0].size[2] / 2
    assert wall_face - vertices[:, 1].max() == pytest.approx(0.12, abs=1e-9)
    assert vertices[:, 2].min() - floor_top == pytest.approx(0.1, abs=1e-9)
    assert np.mean(scene.labels == LABEL_OBSTACLE) > 0.5  # the formwork fills the view
    alone = cast_rays(scene.camera, bars)
    together = cast_rays(scene.camera, bars + [o.mesh() for o in scene.obstacles])
    slabs = cast_rays(scene.camera, bars + [o.mesh() for o in wall + floor])
    assert np.isin(alone.ray, slabs.ray[slabs.geometry < len(bars)]).all()
    assert np.isin(alone.ray, together.ray[together.geometry < len(bars)]).mean() > 0.99


def test_a_floor_above_the_camera_is_refused():
    spec = SceneSpec(rows=2, columns=2, floor_gap_m=0.0, view_deg=(0.0, -40.0), seed=1)
    with pytest.raises(SceneSpecError, match="floor above the camera"):
        generate_scene(spec)


def test_oblique_view_turns_the_mesh_and_keeps_it_in_view():
    spec = SceneSpec(
        rows=2, columns=3, view_deg=(36.0, 12.0), camera_distance_m=1.2, obstacles=2, seed=8,
        image_size=SMALL,
    )  # fmt: skip
    scene = generate_scene(spec)
    cosine = scene.mesh_pose[:3, 1] @ scene.camera.pose[:3, 2]
    want = math.cos(math.radians(36.0)) * math.cos(math.radians(12.0))
    assert cosine == pytest.approx(want, abs=1e-12)
    assert view_spill(spec).max() < 1.0
    assert all(n.visible and n.visible_points > 0 for n in scene.nodes)
    pixels = scene.camera.fx * np.array(
        [n.center[[0, 2]] / n.center[1] for n in scene.nodes]
    ) + np.array([scene.camera.cx, scene.camera.cy])
    assert np.all((pixels > 0) & (pixels < SMALL))


# --- the real-site suites ------------------------------------------------------------------


@pytest.fixture(scope="module")
def real_specs():
    return {name: suite_specs(name) for name in REAL_SUITES}


def test_real_suites_hold_50_reproducible_scenes(real_specs):
    for name, specs in real_specs.items():
        assert len(specs) == 50 and all(s.suite == name for s in specs)
        assert len({s.seed for s in specs}) == 50
        assert all(s.sensor in ("stereo", "tof", "structured") for s in specs)
        assert all(0.4 <= s.camera_distance_m <= 2.0 for s in specs)
        assert all(view_spill(s).max() <= 1.0 for s in specs)
    assert suite_specs("real-cage", 3) == real_specs["real-cage"][:3]
    for sensor in ("stereo", "tof", "structured"):
        assert {s.sensor for s in real_specs[f"real-{sensor}"]} == {sensor}
        assert any(s.wall_gap_m for s in real_specs[f"real-{sensor}"])


def test_real_suites_draw_over_their_ranges(real_specs):
    skew = real_specs["real-skew"]
    assert all(55 <= s.crossing_angle_deg <= 90 and 0 <= s.bar_gap_m <= 0.005 for s in skew)
    assert min(s.crossing_angle_deg for s in skew) < 60 and max(s.bar_gap_m for s in skew) > 0.004
    bent = real_specs["real-bent"]
    assert all(s.ribbed and s.bow_m <= 0.03 and abs(s.sag_m) <= 0.03 for s in bent)
    assert max(s.bow_m for s in bent) > 0.02 and max(abs(s.sag_m) for s in bent) > 0.02
    walls = [s.wall_gap_m for s in real_specs["real-wall"]]
    assert all(w is not None and 0.05 <= w <= 0.30 for w in walls)
    oblique = [
        math.degrees(math.acos(math.cos(math.radians(y)) * math.cos(math.radians(p))))
        for y, p in (s.view_deg for s in real_specs["real-oblique"])
    ]
    assert min(oblique) >= 20 - 1e-6 and max(oblique) <= 45 + 1e-6 and max(oblique) > 40
    assert {s.structure for s in real_specs["real-cage"]} == {"cage-round", "cage-rect"}


@pytest.mark.parametrize("name", sorted(REAL_SUITES))
def test_real_suite_scenes_generate_with_the_legacy_camera(name):
    """With the sensor overridden (the sensor models are tested on their own): the first
    scene builds, flat meshes show every node, cages some far-side ones."""
    spec = suite_specs(name, 1, sensor="legacy", image_size=SMALL)[0]
    scene = generate_scene(spec)
    assert len(scene.nodes) == spec.node_count
    visible = [n for n in scene.nodes if n.visible]
    if spec.structure == "mesh":
        assert len(visible) == len(scene.nodes)
    assert visible and all(n.visible_points > 0 for n in visible)
    assert np.sum(scene.labels == LABEL_REBAR) > 500
