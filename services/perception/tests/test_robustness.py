"""`rebartie eval robustness`: the scorer, the paper's method as written, the command."""

from __future__ import annotations

import numpy as np
import pytest

from rebartie.perception.paper_method import PaperParams, PaperParamsError, paper_perceive
from rebartie.perception.robustness import score_detections
from rebartie.perception.robustness_scenes import EvalScene, SceneAttributes, _read, _write
from rebartie.shared.cli import main

TRUTH = np.array([[0.0, 1.0, 0.0], [0.2, 1.0, 0.0], [0.4, 1.0, 0.0]])


def test_scorer_ignores_a_detection_of_a_hidden_node():
    visible = np.array([True, True, False])
    detected = TRUTH + np.array([0.003, 0.0, 0.0])  # every node found, the hidden one too
    score = score_detections(TRUTH, visible, detected)
    assert (score.hits, score.false_positives, score.hidden_hits) == (2, 0, 1)
    assert score.recall == 1.0 and score.precision == 1.0
    np.testing.assert_allclose(score.center_errors_m, [0.003, 0.003], atol=1e-12)


def test_scorer_counts_a_far_detection_as_false_and_does_not_demand_hidden_nodes():
    visible = np.array([True, True, False])
    detected = np.array([[0.0, 1.0, 0.004], [0.2, 1.0, 0.3]])  # a hit, and one 30 cm off
    score = score_detections(TRUTH, visible, detected)
    assert (score.hits, score.false_positives, score.hidden_hits) == (1, 1, 0)
    assert score.recall == pytest.approx(0.5)  # of the 2 visible nodes; the hidden one not asked
    assert score.precision == pytest.approx(0.5)


def test_scorer_counts_a_detection_just_past_the_tolerance_as_false():
    score = score_detections(TRUTH[:1], np.array([True]), TRUTH[:1] + np.array([0.0, 0.0, 0.0101]))
    assert (score.hits, score.false_positives) == (0, 1)
    assert score.precision == 0.0 and score.recall == 0.0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_paper_method_finds_a_clean_cross_on_its_visible_surface(make_grid, seed):
    diameter = 0.016
    scene = make_grid(rows=1, columns=1, diameter=diameter, seed=seed)
    result = paper_perceive(scene.points)
    assert result.centers.shape == (1, 3)
    offset = result.centers[0] - scene.centers[0]
    # in the mesh plane (x, z) it sits on the crossing ...
    assert np.hypot(offset[0], offset[2]) < 0.25 * diameter
    # ... but the mean of surface points lies toward the camera (-y), about a radius in
    # front of the contact point of the two bars, where rebartie's bar fits put the center
    radius = diameter / 2
    assert -1.5 * radius < offset[1] < -0.4 * radius


def test_paper_method_with_the_literal_thresholds_finds_nothing(make_grid):
    # R_res and P_res "close to 0 and 1": an ideal cross has exactly half perpendicular
    # pairs (the M1 threshold) and a bar's thickness lowers that, so nothing passes
    scene = make_grid(rows=1, columns=1, diameter=0.016)
    params = PaperParams(perpendicular_below=0.1, parallel_above=0.95)
    assert len(paper_perceive(scene.points, params=params).centers) == 0


def test_paper_params_refuse_swapped_thresholds():
    with pytest.raises(PaperParamsError, match="R_res"):
        PaperParams(perpendicular_below=0.8, parallel_above=0.7)


def test_eval_robustness_writes_report_and_plots(tmp_path, capsys):
    code = main(["eval", "robustness", "--suite", "test-1", "--count", "1", "--out", str(tmp_path)])
    assert code == 0
    report = (tmp_path / "robustness.md").read_text()
    assert "rebartie eval robustness --suite test-1 --count 1" in report
    assert "`test-1` 35-35" in report  # the reported scene index, not a tuning one
    assert "| test-1 | 1 |" in report
    pngs = sorted(tmp_path.glob("robustness-*.png"))
    assert len(pngs) == 4 and all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)
    assert "test-1: 1 scenes" in capsys.readouterr().out


def test_a_cached_scene_is_written_beside_another_writers_partial_file(tmp_path):
    # two evaluations sharing a cache render the same scene at once: each writes its own
    # temporary file (a shared name crashed the second on its move)
    attributes = SceneAttributes("real-tof", "real-tof-000", 0, "tof", 0.003, 90.0, 1.0, 0.0,
                                 "plane", 1, 0)  # fmt: skip
    scene = EvalScene(TRUTH, np.array([0.0, 0, 1]), TRUTH, np.tile(np.eye(4), (3, 1, 1)),
                      np.ones(3, bool), attributes)  # fmt: skip
    path = tmp_path / "real-tof-000-abc.npz"
    other = path.with_suffix(".partial.npz")
    other.write_bytes(b"another writer's half-written scene")
    _write(scene, path)
    assert other.exists()
    np.testing.assert_array_equal(_read(path).centers, TRUTH)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([path.name, other.name])
