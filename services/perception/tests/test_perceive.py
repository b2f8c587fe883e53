"""End-to-end checks of `perceive` on synthetic crossings (tolerances in metres)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from rebartie.perception import PerceptionParams, perceive
from rebartie.perception.nodes import CheckedNode, NodeCandidate
from rebartie.perception.pipeline import _Detection, _leader, replaces
from rebartie.shared.errors import ScanError
from rebartie.shared.se3 import random_transform, transform_points


def _matched(detected: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Distance `(K,)` from each true center to the nearest detected one."""
    return np.linalg.norm(truth[:, None] - detected[None], axis=2).min(axis=1)


def test_single_cross_gives_one_node_at_the_axes_contact(make_grid):
    scene = make_grid(rows=1, columns=1, diameter=0.016, seed=1)
    result = perceive(scene.points)
    assert len(result.nodes) == 1
    # the center is refined to the bars' contact point, not the visible surface (8 mm off)
    assert np.linalg.norm(result.nodes[0].center - scene.centers[0]) < 0.001
    assert result.t_prev_source.startswith("fallback")
    assert abs(result.bar_diameter_m - 0.016) < 0.0005  # measured by the bar fits


@pytest.mark.parametrize(("angle", "gap"), [(55.0, 0.0), (70.0, 0.003), (80.0, 0.005)])
def test_skewed_and_gapped_crossings_are_found(make_skewed, angle, gap):
    scene = make_skewed(angle, gap=gap, diameter=0.014, seed=8)
    result = perceive(scene.points)
    assert len(result.nodes) == 1
    assert np.linalg.norm(result.nodes[0].center - scene.centers[0]) < 0.0015


@pytest.mark.parametrize("seed", [3, 8, 9])
def test_the_papers_filter_alone_sees_little_of_a_skewed_crossing(make_skewed, seed):
    scene = make_skewed(60.0, diameter=0.016, seed=seed)
    near = np.linalg.norm(scene.points - scene.centers[0], axis=1) < 0.03
    paper = perceive(scene.points, params=PerceptionParams(skewed_crossings=False))
    ours = perceive(scene.points)
    assert len(ours.nodes) == 1
    assert (ours.filter_mask & near).sum() > 4 * max((paper.filter_mask & near).sum(), 10)


def test_grid_nodes_come_in_the_papers_order(make_grid):
    scene = make_grid(rows=3, columns=3, spacing=0.18, diameter=0.012, seed=2)
    result = perceive(scene.points)
    assert len(result.nodes) == 9
    # paper order in the default frame: bottom row first, each row left to right (+x)
    np.testing.assert_allclose(result.centers, scene.centers, atol=0.002)
    assert [n.index for n in result.nodes] == list(range(9))


def test_noisy_grid_centers_stay_within_a_few_millimetres(make_grid):
    scene = make_grid(rows=2, columns=3, diameter=0.02, noise=0.002, seed=3)
    result = perceive(scene.points)
    assert len(result.nodes) == 6
    assert _matched(result.centers, scene.centers).max() < 0.004


def test_result_is_unchanged_under_a_rigid_transform(make_grid):
    scene = make_grid(rows=2, columns=2, diameter=0.016, seed=4)
    transform = random_transform(np.random.default_rng(5), translation_scale=0.5)
    base = perceive(scene.points)
    moved = perceive(
        transform_points(transform, scene.points), up=transform[:3, :3] @ [0.0, 0.0, 1.0]
    )
    # same nodes in the same order, up to the transform (1 mm: voxel grids do not move)
    np.testing.assert_allclose(moved.centers, transform_points(transform, base.centers), atol=0.001)
    np.testing.assert_allclose(
        moved.global_frame[:3, :3], transform[:3, :3] @ base.global_frame[:3, :3], atol=0.02
    )


def test_order_is_stable_under_small_noise(make_grid):
    scene = make_grid(rows=2, columns=3, diameter=0.016, seed=6)
    base = perceive(scene.points).centers
    for seed in range(3):
        noisy = scene.points + 0.0005 * np.random.default_rng(seed).standard_normal(
            scene.points.shape
        )
        np.testing.assert_allclose(perceive(noisy).centers, base, atol=0.002)


def test_serpentine_order_reverses_every_other_row(make_grid):
    scene = make_grid(rows=2, columns=3, diameter=0.016, seed=7)
    paper = perceive(scene.points).centers
    serpentine = perceive(scene.points, order="serpentine").centers
    np.testing.assert_allclose(serpentine, paper[[0, 1, 2, 5, 4, 3]], atol=1e-9)


def test_crops_are_rebar_points_near_their_node(make_grid):
    scene = make_grid(rows=2, columns=2, diameter=0.016, seed=8)
    params = PerceptionParams(crop_radius_m=0.05)
    result = perceive(scene.points, params=params)
    for node in result.nodes:
        assert len(node.crop) > 100
        assert np.linalg.norm(node.crop - node.center, axis=1).max() <= 0.05
    assert result.rebar_mask.shape == (len(scene.points),)
    assert result.filter_mask.any() and result.node_labels.max() == len(result.nodes) - 1


def test_node_frames_are_tying_frames(make_grid):
    scene = make_grid(rows=1, columns=2, diameter=0.016, seed=9)
    for node in perceive(scene.points).nodes:
        rotation = node.frame[:3, :3]
        np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-9)
        assert rotation[:, 2] @ [0.0, 1.0, 0.0] > 0.99  # z: away from the camera at the origin
        # x along the bisector of the bars (here x and z of the scan): 45 degrees
        assert abs(abs(rotation[:, 0] @ [1.0, 0.0, 0.0]) - np.sqrt(0.5)) < 0.02


def test_t_prev_picks_the_reference_cluster_and_is_reported(make_grid):
    scene = make_grid(rows=1, columns=2, diameter=0.016, seed=10)
    t_prev = np.eye(4)
    t_prev[:3, 3] = scene.centers[0]
    t_prev[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]  # z along +y: into the mesh
    result = perceive(scene.points, t_prev=t_prev)
    assert result.t_prev_source == "given"
    assert len(result.nodes) == 2


@pytest.mark.parametrize("seed", [11, 12, 13])
def test_a_wrong_t_prev_changes_no_node(make_grid, seed):
    scene = make_grid(rows=2, columns=2, diameter=0.016, noise=0.0005, seed=seed)
    rng = np.random.default_rng(seed)
    alone = perceive(scene.points)
    flipped = np.eye(4)
    flipped[:3, 3] = scene.centers[0]
    flipped[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]  # z toward the camera: from behind
    for t_prev in (flipped, random_transform(rng, translation_scale=1.0)):
        result = perceive(scene.points, t_prev=t_prev)
        np.testing.assert_array_equal(result.centers, alone.centers)
        for node, reference in zip(result.nodes, alone.nodes, strict=True):
            np.testing.assert_array_equal(node.frame, reference.frame)
            assert node.frame[:3, 2] @ [0.0, 1.0, 0.0] > 0.99  # away from the camera


def test_t_prev_on_an_obstacle_falls_back_to_every_node_cluster(make_grid, make_plane):
    scene = make_grid(rows=1, columns=2, diameter=0.016, seed=10)
    box = make_plane((0.6, 1.2, 0.0), (0.0, 1.0, 0.0), 0.2, np.random.default_rng(3))
    t_prev = np.eye(4)
    t_prev[:3, 3] = (0.6, 1.2, 0.0)  # on the obstacle, far from the mesh
    t_prev[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]
    result = perceive(np.vstack([scene.points, box]), t_prev=t_prev)
    assert result.t_prev_source == "given:missed-mesh"
    assert len(result.nodes) == 2
    assert not result.rebar_mask[len(scene.points) :].any()  # the obstacle is not rebar


@pytest.mark.parametrize("count", [0, 5])
def test_empty_or_tiny_scans_give_no_nodes(count):
    points = np.random.default_rng(0).uniform(-1, 1, (count, 3))
    result = perceive(points)
    assert result.nodes == [] and result.rebar_mask.shape == (count,)


def test_a_straight_bar_alone_has_no_node(make_bar):
    points = make_bar((-0.3, 1.0, 0.0), (0.3, 1.0, 0.0), 0.008, np.random.default_rng(1), 3e5)
    assert perceive(points).nodes == []


def test_a_flat_wall_has_no_node(make_plane):
    points = make_plane((0.0, 1.2, 0.0), (0.0, 1.0, 0.0), 0.5, np.random.default_rng(2))
    assert perceive(points).nodes == []


def test_collinear_points_give_no_node_and_no_crash():
    points = np.outer(np.linspace(0, 1, 2000), [1.0, 2.0, 0.5])
    assert perceive(points).nodes == []


@pytest.mark.parametrize(
    ("points", "message"),
    [(np.zeros((4, 2)), "shape"), (np.array([[0.0, np.nan, 1.0]]), "NaN")],
)
def test_bad_points_are_refused_clearly(points, message):
    with pytest.raises(ScanError, match=message):
        perceive(points)


def test_a_bad_t_prev_is_refused(make_grid):
    scene = make_grid(rows=1, columns=1, seed=11)
    with pytest.raises(ScanError, match="t_prev"):
        perceive(scene.points, t_prev=np.ones((4, 4)))


def test_voxel_crops_equal_the_plain_ball_crops(make_grid):
    from scipy.spatial import cKDTree

    from rebartie.perception.crops import node_crops, voxel_crops
    from rebartie.perception.voxels import voxel_grid

    scene = make_grid(rows=1, columns=2, diameter=0.016, seed=13)
    grid = voxel_grid(scene.points, 0.003)
    ids = np.arange(len(grid.centroids))
    fast = voxel_crops(
        scene.points, grid, cKDTree(grid.centroids), ids, scene.centers, 0.06, np.sqrt(3) * 0.003
    )
    plain = node_crops(scene.points, scene.centers, 0.06)
    for a, b in zip(fast, plain, strict=True):
        np.testing.assert_array_equal(a, b)


def _run(fits: int, accepted: int, clean: int, fitted_m: float = 0.02, searched_m: float = 0.02):
    """A size search at `searched_m`: `fits` fitted candidates, `accepted` of them accepted,
    `clean` of those without a quality flag, their bars fitted `fitted_m` thick."""
    bar = SimpleNamespace(radius=fitted_m / 2, count=50)
    fit = SimpleNamespace(bars=(bar, bar))

    def node(k: int) -> CheckedNode:
        reason = "" if k < accepted else "not round bars"
        flags = () if k < clean else ("noisy",)
        return CheckedNode(NodeCandidate(k, np.zeros(3), 20), np.zeros(3), fit, reason, flags)

    return _Detection(searched_m, None, [node(k) for k in range(fits)], None, 0.0)


@pytest.mark.parametrize(
    ("stock", "leader", "wins"),
    [
        ((22, 7, 6), (64, 4, 4), True),  # a far better share of its fits (ToF at 2x the size)
        ((39, 14, 8, 0.032), (73, 8, 6), False),  # the same, but its bars are not its size
        ((20, 7, 7), (20, 4, 4), True),  # 1.5 times the clean nodes
        ((60, 5, 5), (60, 4, 4), False),  # a few more, by neither margin
        ((22, 7, 4), (64, 4, 4), False),  # no more clean nodes
        # the estimate's bars are not its size: more clean and accepted nodes suffice
        ((252, 26, 13, 0.0195, 0.012), (120, 12, 10, 0.0318, 0.0223), True),
        ((252, 11, 11, 0.0195, 0.012), (120, 12, 10, 0.0318, 0.0223), False),  # fewer accepted
    ],
)
def test_a_stock_size_replaces_the_estimate_only_clearly(stock, leader, wins):
    assert replaces(_run(*stock), _run(*leader)) is wins


@pytest.mark.parametrize(
    ("first", "rerun", "rerun_wins"),
    [
        ((35, 13, 10, 0.031, 0.0185), (14, 12, 12, 0.032, 0.031), True),  # its size, as clean
        ((14, 12, 12, 0.0157, 0.030), (17, 9, 9, 0.0157, 0.0157), False),  # fewer clean nodes
        ((30, 13, 10, 0.030, 0.030), (14, 12, 12, 0.031, 0.030), False),  # both their size
    ],
)
def test_the_rerun_at_the_fitted_size_leads_when_its_bars_are_its_size(first, rerun, rerun_wins):
    runs = [_run(*first), _run(*rerun)]
    assert (_leader(runs) is runs[1]) is rerun_wins
