"""`rebartie plan` end to end on a small simulated scan: perception and node poses, in process."""

import json

import numpy as np
import pytest

from rebartie.shared import metrics, se3
from rebartie.shared.cli import main
from rebartie.shared.scene import generate_scene, suite_specs


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    scene = generate_scene(suite_specs("test-1", 1)[0])
    path = tmp_path_factory.mktemp("scan") / "scan.npz"
    np.savez(path, points=scene.points)
    return path, scene


def test_plan_prints_one_json_line_with_a_pose_per_node(scan, capsys):
    path, scene = scan
    assert main(["plan", str(path), "--json", "--samples", "4"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1
    plan = json.loads(lines[0])
    assert plan["scan"] == str(path)
    assert {"predetect", "perception", "sampling", "total"} <= set(plan["timings_ms"])
    poses = np.stack([
        se3.pose_to_matrix(n["pose"]["position"], n["pose"]["quat_xyzw"]) for n in plan["nodes"]
    ])  # fmt: skip
    truth = np.stack([n.pose for n in scene.nodes])
    match = metrics.match_nodes(truth[:, :3, 3], poses[:, :3, 3], tolerance_m=0.01)
    assert match.n_found == len(truth)  # every node found, each pose within 1 cm
    assert match.order_exact
    errors = metrics.rotation_error(poses[match.detected_index], truth[match.truth_index])
    assert np.degrees(np.median(errors)) <= 10.0


def test_plan_of_a_missing_file_is_a_one_line_error(tmp_path, capsys):
    assert main(["plan", str(tmp_path / "nowhere.ply")]) == 2
    assert "nowhere.ply" in capsys.readouterr().err
