"""The Fig. 9 evaluation's pieces: PCA baseline frame, summaries, the written report."""

import argparse

import numpy as np
import pytest

from rebartie.pose_sampler.configuration import default_config
from rebartie.pose_sampler.evaluation import SuiteResult, method_summary, pca_frame, unanchored
from rebartie.pose_sampler.report import write_report
from rebartie.pose_sampler.sampler import PoseEstimate
from rebartie.shared import metrics, se3


def test_pca_frame_takes_the_flat_direction_away_from_the_camera():
    rng = np.random.default_rng(0)
    plane = np.c_[rng.uniform(-0.05, 0.05, (500, 2)), rng.normal(0, 1e-4, 500)] + [0, 0, 1.0]
    frame = pca_frame(plane, camera=np.zeros(3))
    np.testing.assert_allclose(frame[:3, 2], [0, 0, 1], atol=1e-3)
    np.testing.assert_allclose(frame[:3, :3].T @ frame[:3, :3], np.eye(3), atol=1e-12)
    assert np.linalg.det(frame[:3, :3]) == pytest.approx(1.0)


def scores(position_mm, angle_deg, n_nodes=None):
    position_mm, angle_deg = np.asarray(position_mm, float), np.asarray(angle_deg, float)
    distance = (position_mm / 10) ** 2 + 0.1 * np.radians(angle_deg)
    return metrics.PoseScores(distance, position_mm, angle_deg, n_nodes or len(distance))


def test_summary_counts_missed_nodes_as_failures():
    summary = method_summary([scores([1.0, 2.0], [1.0, 1.0], n_nodes=4), scores([20.0], [0.0])])
    assert summary["rs"][-1] == pytest.approx(100 * (2 / 4 + 0) / 2)
    assert summary["nodes"] == 5 and summary["poses"] == 3
    assert summary["position_median_mm"] == pytest.approx(2.0)


def test_report_and_figure_are_written(tmp_path):
    result = SuiteResult("test-2")
    result.add("model", scores([1.0, 1.5], [1.0, 2.0]))
    result.add("PCA frame", scores([1.0, 1.5], [20.0, 30.0]))
    result.node_seconds.append(0.2)
    args = argparse.Namespace(suite="test-2", count=1, first=35, crops="truth", jitter_mm=3.0,
                              seed=0, samples=4, out=tmp_path)  # fmt: skip
    planner = argparse.Namespace(node=argparse.Namespace(config=default_config("node")))
    write_report([result], args, planner)
    text = (tmp_path / "poses.md").read_text()
    assert "| test-2 | model | 100.0% |" in text and "74.50%" in text
    assert "--count 1 --crops truth --first 35 --seed 0" in text
    assert (tmp_path / "poses_fig9.png").stat().st_size > 10_000


def test_the_not_anchored_pose_keeps_the_turn_at_the_model_tying_point():
    rng = np.random.default_rng(2)
    model_pose = se3.make_transform(se3.random_rotation(rng), [0.1, 0.0, 0.5])
    final = se3.make_transform(se3.random_rotation(rng), [0.102, 0.001, 0.5])  # turned, moved
    estimate = PoseEstimate(final, np.stack([model_pose]), np.ones(1), 1.0, 0.01, False,
                            model_pose=model_pose, refined=True, anchored=True)  # fmt: skip
    pose = unanchored(estimate)
    np.testing.assert_allclose(pose[:3, :3], final[:3, :3])
    np.testing.assert_allclose(pose[:3, 3], model_pose[:3, 3])
