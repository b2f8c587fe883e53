"""Named suites reproduce the paper's Table I: node counts, obstacles, noise, seeds."""

from __future__ import annotations

import pytest

from rebartie.shared.scene import SceneSpecError, generate_scene
from rebartie.shared.scene.suites import SUITES, suite_specs

# Table I of the paper: nodes per scene, obstacles, noise, scenes per suite
TABLE_I = {
    "train-1": (1, 2, False, 10),
    "train-2": (1, 0, False, 10),
    "test-1": (4, 0, False, 50),
    "test-2": (4, 4, False, 50),
    "test-3": (4, 0, True, 50),
    "test-4": (8, 0, False, 50),
    "test-5": (8, 4, False, 50),
    "test-6": (8, 0, True, 50),
    "test-7": (16, 0, False, 50),
    "test-8": (16, 4, False, 50),
    "test-9": (16, 0, True, 50),
    "test-10": (32, 0, False, 50),
    "test-11": (36, 0, False, 50),
}


def test_every_table_i_suite_exists():
    assert set(SUITES) == set(TABLE_I)


@pytest.mark.parametrize("name", sorted(TABLE_I))
def test_suite_scene_has_the_paper_node_count(name):
    """The generated scene (not only its spec) holds the paper's node count and obstacles."""
    nodes, obstacles, noisy, count = TABLE_I[name]
    assert len(suite_specs(name)) == count
    spec = suite_specs(name, 1, image_size=(160, 120))[0]
    scene = generate_scene(spec)
    assert len(scene.nodes) == nodes == spec.node_count
    assert len(scene.obstacles) == obstacles
    assert (spec.noise_std_m > 0) == noisy or spec.noise_std_m == 0.0
    assert spec.suite == name and scene.name == f"{name}-000"


def test_suite_parameters_stay_in_the_documented_ranges():
    """Diameters 10-32 mm, spacing 100-300 mm, noise std 0-5 mm, camera 0.6-1.5 m."""
    specs = [spec for name in ("test-3", "test-9") for spec in suite_specs(name)]
    for spec in specs:
        assert 0.010 <= spec.diameter_m <= 0.032 and 0.010 <= spec.cross_diameter <= 0.032
        assert 0.10 <= spec.spacing_m <= 0.30
        assert 0.0 <= spec.noise_std_m <= 0.005
        assert 0.6 <= spec.camera_distance_m <= 1.5
        assert 0.10 <= spec.layer_gap_m <= 0.20
    noise = [spec.noise_std_m for spec in specs]
    assert max(noise) > 0.004 and min(noise) < 0.001  # drawn over the whole range


def test_layouts_match_the_paper():
    """Test II on a line, Test V on a plane, Test VIII in space; 1-node training scenes."""
    layouts = {
        name: suite_specs(name, 1)[0].layout for name in ("train-1", "test-2", "test-5", "test-8")
    }
    assert layouts == {"train-1": "node", "test-2": "line", "test-5": "plane", "test-8": "space"}


def test_suites_are_reproducible_and_distinct():
    assert suite_specs("test-5", 5) == suite_specs("test-5", 5)
    assert suite_specs("test-5", 3) == suite_specs("test-5")[:3]
    seeds = [spec.seed for spec in suite_specs("test-5")]
    assert len(set(seeds)) == len(seeds)
    assert suite_specs("test-4", 1)[0].seed != suite_specs("test-5", 1)[0].seed


def test_overrides_leave_the_draws_alone():
    plain, dense = suite_specs("test-7", 2), suite_specs("test-7", 2, target_points=50_000)
    assert [s.seed for s in plain] == [s.seed for s in dense]
    assert all(s.target_points == 50_000 for s in dense)


def test_unknown_suite_is_refused_with_the_known_names():
    with pytest.raises(SceneSpecError, match="test-11"):
        suite_specs("test-12")
