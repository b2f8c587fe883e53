"""deploy/scale_figures.py reads its command lines as deploy/scale-test.sh writes them
(options before the scans), reads a container's CPU seconds from its cgroup and turns a
scale-test's figures into its tables (throughput, and where the CPU went)."""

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
        ("cpu --engine podman c1 c2 c3 --label cpu-start:2p2", "cpu", ["c1", "c2", "c3"]),
        ("queries --url http://h:1 --label queries-before:1", "queries", []),
        ("queries --url u --service perception --label perception-queries-after:2", "queries", []),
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


def test_cgroup_cpu_seconds_v1_and_v2(scale_figures, tmp_path):
    libpod = "/libpod_parent/libpod-abc"
    v1 = tmp_path / "v1"
    (v1 / "cpuacct" / libpod[1:]).mkdir(parents=True)
    (v1 / "cpuacct" / libpod[1:] / "cpuacct.usage").write_text("2500000000\n")
    proc_v1 = f"4:memory:{libpod}\n2:cpuacct:{libpod}\n1:cpu:{libpod}\n0::{libpod}\n"
    assert scale_figures.cgroup_cpu_seconds(proc_v1, v1) == 2.5
    v2 = tmp_path / "v2"
    (v2 / "machine.slice" / "libpod-abc.scope").mkdir(parents=True)
    stat = "usage_usec 1250000\nuser_usec 1000000\nsystem_usec 250000\n"
    (v2 / "machine.slice" / "libpod-abc.scope" / "cpu.stat").write_text(stat)
    assert scale_figures.cgroup_cpu_seconds("0::/machine.slice/libpod-abc.scope\n", v2) == 1.25
    with pytest.raises(ValueError):
        scale_figures.cgroup_cpu_seconds("3:memory:/x\n", v1)


def test_host_seconds_busy_and_stolen(scale_figures):
    tick = scale_figures.os.sysconf("SC_CLK_TCK")
    stat = f"cpu  {tick} 0 {tick} 99999 500 0 0 {tick // 2} 0 0\ncpu0 1 0 1 1 0 0 0 0 0 0\n"
    assert scale_figures.host_seconds(stat) == (2.0, 0.5)


def _cpu(
    at_s: float, host_s: float, steal_s: float = 0.0, **services: dict[str, tuple[float, int]]
) -> dict:
    """A `cpu` figure: per service, container -> (cpu_s, pid)."""
    return {
        "services": {
            service: {c: {"cpu_s": s, "pid": pid} for c, (s, pid) in found.items()}
            for service, found in services.items()
        },
        "host_busy_s": host_s,
        "host_steal_s": steal_s,
        "at_s": at_s,
    }


def test_cpu_tables_per_service_sum_and_ceiling_share(scale_figures):
    by = {
        "cpu-start:1": _cpu(
            100.0, 1000.0, perception={"p1": (5.0, 10)}, pose_sampler={"s1": (1.0, 11)}
        ),
        "cpu-batch:1": _cpu(
            110.0, 1019.0, perception={"p1": (9.0, 10)}, pose_sampler={"s1": (9.0, 11)}
        ),
        "cpu-start:2p2": _cpu(
            200.0,
            2000.0,
            perception={"p1": (9.0, 10), "p2": (1.0, 12)},
            zenohd={"z": (2.0, 9)},
        ),
        "cpu-batch:2p2": _cpu(
            208.0,
            2015.0,
            perception={"p1": (12.0, 10), "p2": (4.5, 12)},
            zenohd={"z": (2.5, 9)},
        ),
        # a sequencer killed and started again (another PID): its count since its start
        "cpu-start:pg": _cpu(
            300.0, 3000.0, 40.0, sequencer={"q": (7.0, 20)}, postgres={"db": (1.0, 30)}
        ),
        "cpu-batch:pg": _cpu(
            310.0, 3010.0, 46.0, sequencer={"q": (2.0, 21)}, postgres={"db": (2.0, 30)}
        ),
    }
    lines = scale_figures.cpu_tables(by, 2)
    assert lines[1] == "| service | 1 sampler | 2 samplers, 2 perception | 2 sequencers, 1 killed |"
    rows = {line.split(" | ")[0][2:]: line for line in lines if line.startswith("| ")}
    assert rows["perception"] == "| perception | 4.0 | 6.5 (3.0 + 3.5) | - |"
    assert rows["pose_sampler"] == "| pose_sampler | 8.0 | - | - |"
    assert rows["sequencer"] == "| sequencer | - | - | 2.0 * |"
    assert rows["zenohd"] == "| zenohd | - | 0.5 | - |"
    assert rows["postgres"] == "| postgres | - | - | 1.0 |"
    assert rows["all containers"] == "| all containers | 12.0 | 7.0 | 3.0 |"
    assert rows["wall s"] == "| wall s | 10.0 | 8.0 | 10.0 |"
    assert rows["all containers / (2 cores x wall)"] == (
        "| all containers / (2 cores x wall) | 60% | 44% | 15% |"
    )
    assert rows["whole machine busy / (2 cores x wall)"] == (
        "| whole machine busy / (2 cores x wall) | 95% | 94% | 50% |"
    )
    assert rows["stolen by the hypervisor / (2 cores x wall)"] == (
        "| stolen by the hypervisor / (2 cores x wall) | 0% | 0% | 30% |"
    )
    assert lines[-1].startswith("(* a container started, restarted or gone meanwhile")
    assert not any("36-node" in line for line in lines)  # no job36 snapshots


def test_summary_with_two_perception_replicas(scale_figures):
    figures = [
        {"label": "machine", "cores": 2, "loadavg": "1.00 1.00 1.00"},
        {"label": "batch:1", "jobs": 12, "jobs_per_min": 10.0},
        {"label": "batch:2", "jobs": 12, "jobs_per_min": 12.0},
        {"label": "batch:2p2", "jobs": 12, "jobs_per_min": 15.0},
        {"label": "job36:1", "nodes": 36, "sampling_ms": 10000.0},
        {"label": "job36:2", "nodes": 36, "sampling_ms": 6000.0},
        {"label": "cpu-batch:2", **_cpu(10.0, 100.0, perception={"p1": (3.0, 1)})},
        {"label": "cpu-job36:2", **_cpu(14.0, 106.0, perception={"p1": (4.2, 1)})},
        {
            "label": "perception-queries-before:2p2",
            "answered": {"a": 1, "b": 0},
            "answered_shared": 5,
        },
        {
            "label": "perception-queries-after:2p2",
            "answered": {"a": 7, "b": 6},
            "answered_shared": 5,
        },
    ]
    table = scale_figures.summary(figures).splitlines()
    assert table[1] == (
        "| figure | 1 sampler | 2 samplers | 2 vs 1 | 2 samplers, 2 perception | vs 1 | goal |"
    )
    batch_row = "| 12 identical 4-node jobs, jobs/min | 10.00 | 12.00 | 1.20x | 15.00 | 1.50x |"
    assert table[3] == batch_row + " >= 1.7x |"
    assert (
        table[4] == "| one 36-node job, sampling stage s | 10.00 | 6.00 | 0.60x | - | - | <= 0.6x |"
    )
    assert (
        "CPU seconds per service over the 36-node job (each container's cgroup, replicas in ()):"
        in table
    )
    assert "| all containers / (2 cores x wall) | 15% |" in table
    assert "| whole machine busy / (2 cores x wall) | 75% |" in table
    assert table[-3:] == [
        "perception queries per replica (the sequencer's GET /bus), 2 samplers, 2 perception:",
        "  perception a: 6 queries (50%)",
        "  perception b: 6 queries (50%)",
    ]
