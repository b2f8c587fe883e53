"""deploy/scale_figures.py reads its command lines as deploy/scale-test.sh writes them
(options before the scans) and turns a scale-test's figures into its table."""

from __future__ import annotations

import importlib.util
import json
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "deploy" / "scale_figures.py"


@pytest.fixture(scope="module")
def scale_figures():
    """The script as a module (it is not part of an installed package)."""
    spec = importlib.util.spec_from_file_location("scale_figures", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize(
    ("line", "what", "scans"),
    [
        ("sampling --url http://h:1 n4.ply", "sampling", ["n4.ply"]),
        ("batch --url http://h:1 --jobs 12 n4.ply --label batch:1", "batch", ["n4.ply"]),
        ("batch --url u --jobs 12 --after 5 --during 'podman kill c' n4.ply", "batch", ["n4.ply"]),
        ("usage --engine podman c1 c2 --label usage-before:2", "usage", ["c1", "c2"]),
        ("queries --url http://h:1 --label queries-before:1", "queries", []),
        ("summary figures.jsonl", "summary", ["figures.jsonl"]),
    ],
)
def test_command_lines_of_the_scale_test(scale_figures, line, what, scans):
    args = scale_figures.parse_args(shlex.split(line))
    assert (args.what, args.scans) == (what, scans)


def test_a_command_without_its_scans_is_refused(scale_figures):
    with pytest.raises(SystemExit):
        scale_figures.parse_args(["sampling", "--url", "http://h:1"])


def test_summary_table(tmp_path):
    figures = [
        {"label": "machine", "cores": 2, "loadavg": "1.00 1.00 1.00"},
        {"label": "batch:1", "jobs": 12, "jobs_per_min": 10.0},
        {"label": "batch:2", "jobs": 12, "jobs_per_min": 18.0},
        {"label": "job36:1", "nodes": 36, "sampling_ms": 10000.0},
        {"label": "job36:2", "nodes": 36, "sampling_ms": 5000.0},
        {"label": "queries-before:2", "answered": {"a-1": 1}, "answered_shared": 1},
        {"label": "queries-after:2", "answered": {"a-1": 4, "b-1": 3}, "answered_shared": 1},
        {"label": "machine-end", "loadavg": "2.00 2.00 2.00"},
    ]
    path = tmp_path / "figures.jsonl"
    path.write_text("".join(json.dumps(figure) + "\n" for figure in figures))
    done = subprocess.run(
        [sys.executable, str(SCRIPT), "summary", str(path)],
        capture_output=True,
        text=True,
        check=True,
    )
    table = done.stdout.splitlines()
    assert "| 12 identical 4-node jobs, jobs/min | 10.00 | 18.00 | 1.80x | >= 1.7x |" in table
    assert "| one 36-node job, sampling stage s | 10.00 | 5.00 | 0.50x | <= 0.6x |" in table
    assert table[-2:] == ["  sampler a-1: 3 queries (50%)", "  sampler b-1: 3 queries (50%)"]
