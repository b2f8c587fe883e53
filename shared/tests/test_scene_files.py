"""Scenes on disk and `rebartie generate`: files, truth JSON, labels, rerun recording."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rebartie.shared.cli import main
from rebartie.shared.scan_io import read_scan
from rebartie.shared.scene import SceneSpec, generate_scene
from rebartie.shared.scene.files import load_labels, load_truth, write_scene


def test_written_scene_reads_back(tmp_path):
    scene = generate_scene(SceneSpec(rows=2, columns=2, obstacles=1, seed=4, image_size=(200, 150)))
    files = write_scene(scene, tmp_path, "s")
    scan = read_scan(files.scan)
    np.testing.assert_allclose(scan.points, scene.points, atol=1e-12)  # binary float64 PLY
    np.testing.assert_allclose(scan.colors, scene.colors, atol=1 / 255)
    np.testing.assert_array_equal(load_labels(files.truth), scene.labels)
    truth = load_truth(files.truth)
    assert truth.spec == scene.spec and truth.name == "s"
    for read, node in zip(truth.nodes, scene.nodes, strict=True):
        np.testing.assert_allclose(read.pose, node.pose, atol=1e-12)
        assert read.index == node.index and read.visible_points == node.visible_points
    np.testing.assert_allclose(truth.camera_pose, scene.camera.pose, atol=1e-12)
    assert truth.num_points == len(scene.points)
    assert sum(truth.label_counts.values()) == len(scene.points)
    regenerated = generate_scene(truth.spec)  # the truth file holds all it takes
    np.testing.assert_array_equal(regenerated.points, scene.points)


def test_generate_suite_test_8_writes_two_16_node_scenes(tmp_path, capsys):
    out = tmp_path / "t8"
    assert (
        main(
            [
                "generate",
                "--suite",
                "test-8",
                "--out",
                str(out),
                "--count",
                "2",
                "--resolution",
                "320x240",
            ]
        )
        == 0
    )
    truths = sorted(out.glob("*.json"))
    assert [t.name for t in truths] == ["test-8-000.json", "test-8-001.json"]
    for path in truths:
        data = json.loads(path.read_text())
        assert len(data["nodes"]) == 16 and len(data["obstacles"]) == 4
        assert data["suite"] == "test-8" and data["layout"] == "space"
        node = data["nodes"][0]
        assert set(node["pose"]) == {"position", "quat_xyzw"} and len(node["center"]) == 3
        assert (out / data["scan_file"]).exists() and (out / data["labels_file"]).exists()
        assert data["num_points"] == len(np.load(out / data["labels_file"]))
    assert "16 nodes" in capsys.readouterr().out


def test_generate_free_form_scenes(tmp_path):
    argv = [
        "generate",
        "--layout",
        "grid",
        "--rows",
        "3",
        "--columns",
        "4",
        "--layers",
        "2",
        "--obstacles",
        "2",
        "--noise",
        "0.002",
        "--diameter",
        "0.016",
        "--spacing",
        "0.2",
        "--seed",
        "7",
        "--transform",
        "0.1,0.2,0.3,0,0,0.7071068,0.7071068",
        "--out",
        str(tmp_path),
        "--name",
        "mine",
        "--resolution",
        "240x180",
    ]
    assert main(argv) == 0
    truth = load_truth(tmp_path / "mine.json")
    assert len(truth.nodes) == 24 and truth.seed == 7
    np.testing.assert_allclose(truth.up, [0, 0, 1], atol=1e-6)  # a turn about z keeps up
    np.testing.assert_allclose(truth.camera_pose[:3, 3], [0.1, 0.2, 0.3], atol=1e-9)
    assert (
        main(
            [
                "generate",
                "--layout",
                "line",
                "--columns",
                "3",
                "--count",
                "2",
                "--out",
                str(tmp_path),
                "--name",
                "row",
                "--resolution",
                "160x120",
            ]
        )
        == 0
    )
    assert len(load_truth(tmp_path / "row-001.json").nodes) == 3


def test_bad_options_give_a_one_line_error(tmp_path, capsys):
    assert main(["generate", "--out", str(tmp_path), "--spacing", "0.01"]) == 2
    assert "spacing_m" in capsys.readouterr().err
    assert main(["generate", "--out", str(tmp_path), "--transform", "1 2 3"]) == 2


def test_rerun_recording_is_written(tmp_path):
    pytest.importorskip("rerun")
    recording = tmp_path / "scenes.rrd"
    assert (
        main(
            [
                "generate",
                "--suite",
                "train-1",
                "--count",
                "1",
                "--out",
                str(tmp_path),
                "--resolution",
                "160x120",
                "--rerun",
                str(recording),
            ]
        )
        == 0
    )
    assert recording.stat().st_size > 10_000
