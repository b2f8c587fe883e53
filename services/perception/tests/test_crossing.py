"""Two-bar fits at a node: circle fits, the axes' common perpendicular, the false-node checks."""

from __future__ import annotations

import inspect
import re

import numpy as np
import pytest

from rebartie.perception import PerceptionParams
from rebartie.perception.crossing import bent_depth, fit_crossing
from rebartie.perception.geometry import common_perpendicular, fit_circle
from rebartie.perception.nodes import CHECK_ORDER, check_fit


def test_fit_circle_recovers_a_noisy_half_circle():
    rng = np.random.default_rng(0)
    angle = rng.uniform(np.pi, 2 * np.pi, 400)  # the lower half: center above the points
    points = np.column_stack([0.01 * np.cos(angle), 0.02 + 0.01 * np.sin(angle)])
    points += 0.0003 * rng.standard_normal(points.shape)
    center, radius, rms, inliers = fit_circle(points, 0.008, side=np.array([0.0, 1.0]))
    np.testing.assert_allclose(center, [0.0, 0.02], atol=3e-4)
    assert abs(radius - 0.01) < 3e-4 and rms < 5e-4 and inliers > 0.9


def test_fit_circle_sets_outliers_aside():
    rng = np.random.default_rng(1)
    angle = rng.uniform(np.pi, 2 * np.pi, 300)
    arc = np.column_stack([0.01 * np.cos(angle), 0.01 * np.sin(angle)])
    outliers = rng.uniform(-0.03, 0.03, (40, 2))
    center, radius, _, inliers = fit_circle(np.vstack([arc, outliers]), 0.01, np.array([0, 1.0]))
    np.testing.assert_allclose(center, [0.0, 0.0], atol=5e-4)
    assert abs(radius - 0.01) < 5e-4 and inliers < 0.95


def test_common_perpendicular_of_two_skew_lines():
    middle, gap = common_perpendicular(
        np.array([0.0, 0.0, 0.0]),
        np.array([1.0, 0, 0]),
        np.array([0.0, 0.02, 5.0]),
        np.array([0, 0, 1.0]),
    )
    np.testing.assert_allclose(middle, [0.0, 0.01, 0.0], atol=1e-12)
    assert gap == pytest.approx(0.02)


@pytest.mark.parametrize(("noise", "tolerance"), [(0.0, 0.0005), (0.001, 0.002)])
def test_crossing_fit_finds_the_contact_point(make_grid, noise, tolerance):
    scene = make_grid(rows=1, columns=1, diameter=0.02, noise=noise, seed=4)
    guess = scene.centers[0] + np.array([0.006, -0.01, -0.004])  # off, as filter means are
    fit = fit_crossing(scene.points, guess, 0.02, away=np.array([0, 1.0, 0]), noise_m=noise)
    assert np.linalg.norm(fit.center - scene.centers[0]) < tolerance
    for bar in fit.bars:
        assert abs(bar.radius - 0.01) < 2 * tolerance
    assert fit.arms == 4 and fit.explained > 0.95
    assert check_fit(fit, guess, 0.02, noise, PerceptionParams()) == ("", ())


@pytest.mark.parametrize(("angle", "gap"), [(55.0, 0.0), (70.0, 0.0), (90.0, 0.005), (60.0, 0.004)])
def test_skewed_and_gapped_crossings_are_fitted_and_accepted(make_skewed, angle, gap):
    scene = make_skewed(angle, gap=gap, diameter=0.016, seed=6)
    guess = scene.centers[0] + np.array([0.004, -0.01, 0.003])
    fit = fit_crossing(scene.points, guess, 0.016, away=np.array([0, 1.0, 0]))
    assert np.linalg.norm(fit.center - scene.centers[0]) < 0.001
    between = np.degrees(np.arccos(abs(fit.bars[0].direction @ fit.bars[1].direction)))
    assert abs(between - angle) < 2.0
    assert fit.gap_m == pytest.approx(0.016 + gap, abs=0.001)
    assert check_fit(fit, guess, 0.016, 0.0, PerceptionParams()) == ("", ())


@pytest.mark.parametrize("angle", [55.0, 62.0])
def test_a_slanted_bar_beside_the_other_is_not_taken_for_a_surface(make_skewed, angle):
    # at 55-65 degrees the crossing bar runs on beside the first stretch of the other's arms
    scene = make_skewed(angle, diameter=0.010, seed=11)
    rng = np.random.default_rng(11)
    noisy = scene.points + np.outer(0.003 * rng.standard_normal(len(scene.points)), [0, 1.0, 0])
    fit = fit_crossing(noisy, scene.centers[0], 0.010, np.array([0, 1.0, 0]), noise_m=0.003)
    assert fit.beside < 0.1
    assert check_fit(fit, scene.centers[0], 0.010, 0.003, PerceptionParams())[0] == ""


def test_a_noisy_curved_surface_is_not_two_free_bars(make_grid):
    rng = np.random.default_rng(9)
    # a large drum (radius 12 cm) seen from the front, with 3 mm depth noise
    angle, height = rng.uniform(-0.6, 0.6, 20000), rng.uniform(-0.1, 0.1, 20000)
    drum = np.column_stack([0.12 * np.sin(angle), 1.0 - 0.12 * np.cos(angle), height])
    drum[:, 1] += 0.003 * rng.standard_normal(len(drum))
    guess = np.array([0.0, 0.88, 0.0])
    fit = fit_crossing(drum, guess, 0.016, away=np.array([0, 1.0, 0]), noise_m=0.003)
    free = make_grid(rows=1, columns=1, diameter=0.016, noise=0.003, seed=9)
    bars = fit_crossing(free.points, free.centers[0], 0.016, np.array([0, 1.0, 0]), noise_m=0.003)
    assert bars.beside < 0.05 and fit.beside > 0.5
    # rejected (its arcs fit as bars far thicker than 16 mm fail the size check first)
    assert check_fit(fit, guess, 0.016, 0.003, PerceptionParams())[0] in (
        "bar size",
        "a surface, not free bars",
    )


def test_bars_a_centimetre_apart_are_not_a_node(make_skewed):
    scene = make_skewed(90.0, gap=0.012, diameter=0.016, seed=7)
    fit = fit_crossing(scene.points, scene.centers[0], 0.016, away=np.array([0, 1.0, 0]))
    assert check_fit(fit, scene.centers[0], 0.016, 0.0, PerceptionParams())[0] != ""


def test_crossing_fit_orients_itself_by_the_bars_curvature(make_grid):
    scene = make_grid(rows=1, columns=1, diameter=0.016, seed=5)
    fit = fit_crossing(scene.points, scene.centers[0], 0.016)
    assert fit.normal @ [0.0, 1.0, 0.0] > 0.99  # away from the camera at the origin


def test_a_flat_patch_is_not_a_crossing(make_plane):
    points = make_plane((0, 1, 0), (0, 1.0, 0), 0.15, np.random.default_rng(6))
    fit = fit_crossing(points, np.array([0, 1.0, 0]), 0.016, away=np.array([0, 1.0, 0]))
    reason, _ = check_fit(fit, np.array([0, 1.0, 0]), 0.016, 0.0, PerceptionParams())
    assert reason


def test_a_bar_end_on_a_bar_is_not_a_crossing(make_bar):
    rng = np.random.default_rng(7)
    through = make_bar((-0.1, 1.0, 0.0), (0.1, 1.0, 0.0), 0.008, rng, 3e5)
    ending = make_bar((0.0, 1.016, 0.0), (0.0, 1.016, 0.1), 0.008, rng, 3e5)  # a T: 3 arms
    center = np.array([0.0, 1.008, 0.0])
    fit = fit_crossing(np.vstack([through, ending]), center, 0.016, np.array([0, 1.0, 0]))
    assert check_fit(fit, center, 0.016, 0.0, PerceptionParams())[0] == "too few bar arms"


def test_a_bar_bending_in_depth_is_read_at_the_crossing_and_a_straight_one_by_its_median():
    rng = np.random.default_rng(3)
    along = np.concatenate([rng.uniform(-0.06, -0.02, 150), rng.uniform(0.02, 0.06, 150)])
    # a helix seen from inside its cage: the arms bend 20 mm toward the camera at 6 cm;
    # the crossing bar hides the middle, where the surface lies deepest
    bent = -(0.02 / 0.06**2) * along**2 + rng.normal(0, 0.002, along.size)
    assert abs(bent_depth(along, bent)) < 0.002
    assert np.median(bent) < -0.008  # what the arms' median would have said
    straight = rng.normal(0, 0.004, along.size)  # noisy, straight: no bend stands out
    assert bent_depth(along, straight) is None


def test_every_verdict_of_the_crossing_check_has_its_place_in_the_check_order():
    # the fit across the view replaces the crop's own fit where it gets further through
    # check_fit: a verdict missing from CHECK_ORDER would rank below every other
    verdicts = re.findall(r'return "([^"]*)", \(\)', inspect.getsource(check_fit))
    assert verdicts == list(CHECK_ORDER[: len(verdicts)])
    assert CHECK_ORDER[-1] == ""
