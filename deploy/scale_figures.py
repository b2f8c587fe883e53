"""Scale-out figures of a running stack, or of one this script starts natively.

    scale_figures.py batch --url URL --jobs 12 SCAN     jobs/min of N identical jobs at once
        [--during CMD --after S]  run the shell command CMD S seconds after queueing them
        [--poll-url URL2]         follow the jobs on another sequencer of the same store
    scale_figures.py sampling --url URL SCAN            the sampling stage of one job (ms)
    scale_figures.py usage --engine podman CONTAINER...  CPU seconds and bytes received
        so far by each container's main process (the work each pose sampler replica did)
    scale_figures.py cpu --engine podman CONTAINER...    CPU seconds so far of each container
        (its cgroup: every process in it), by compose service, and of the whole machine
        (/proc/stat), with the time they were read
    scale_figures.py queries --url URL [--service S]    the queries the sequencer sent so far
        to each instance of S (pose_sampler; its `GET /bus`): answered, and on the shared key
    scale_figures.py native --samplers 2 SCAN4 SCAN36   start perception, N pose samplers
        (1 torch thread each) and a sequencer (2 jobs at once) as local processes, then
        print the batch of 12 4-node jobs, the 36-node job's sampling time, a sampler
        killed mid-batch (with 2 or more) and each sampler's CPU seconds, as JSON
    scale_figures.py summary FIGURES.jsonl             the table of a scale-test's figures

Every figure is one JSON object on stdout (`--label NAME` adds `"label": NAME`); exit 1 if
a job did not succeed.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import httpx

from rebartie.sequencer.stack import LocalStack, ProcessSpec, free_loopback_port, rebartie_command

FINAL = ("succeeded", "failed", "cancelled")
TIMEOUT_S = 1800.0


def submit(client: httpx.Client, scan: Path, seed: int = 0) -> str:
    """Queue one job of `scan` with `seed`; its id."""
    files = {"scan": (scan.name, scan.read_bytes(), "application/octet-stream")}
    answer = client.post("/jobs", files=files, data={"params": json.dumps({"seed": seed})})
    answer.raise_for_status()
    return answer.json()["id"]


def wait_all(client: httpx.Client, ids: list[str]) -> list[dict]:
    """Every job of `ids` once it has ended (polling), in order."""
    done: dict[str, dict] = {}
    deadline = time.monotonic() + TIMEOUT_S
    while len(done) < len(ids) and time.monotonic() < deadline:
        for job_id in set(ids) - set(done):
            job = client.get(f"/jobs/{job_id}").json()
            if job["status"] in FINAL:
                done[job_id] = job
        time.sleep(0.25)
    return [done.get(job_id, {"id": job_id, "status": "timed out"}) for job_id in ids]


def batch(url: str, scan: Path, jobs: int, during=None, poll_url: str | None = None) -> dict:
    """`jobs` identical jobs at once: jobs/min over the batch, sampling medians, failures;
    `during()` runs once they are queued (a fault to inject); they are followed on
    `poll_url` (another sequencer of the same job store) if given."""
    with (
        httpx.Client(base_url=url, timeout=60.0) as client,
        httpx.Client(base_url=poll_url or url, timeout=60.0) as poller,
    ):
        start = time.monotonic()
        ids = [submit(client, scan) for _ in range(jobs)]
        if during is not None:
            during()
        ended = wait_all(poller, ids)
        wall = time.monotonic() - start
        in_store = poller.get("/jobs", params={"limit": 1}).json()["count"]
    sampling = [job["timings"]["stages_ms"].get("sampling", 0.0) for job in ended if _ok(job)]
    attempts = Counter(job.get("attempts", 0) for job in ended)
    return {
        "jobs": jobs,
        "succeeded": sum(_ok(job) for job in ended),
        "wall_s": round(wall, 2),
        "jobs_per_min": round(60.0 * jobs / wall, 2),
        "sampling_median_ms": round(statistics.median(sampling), 1) if sampling else None,
        "attempts": {str(n): count for n, count in sorted(attempts.items())},
        "jobs_in_store": in_store,
        "failed": [job.get("error") for job in ended if not _ok(job)],
    }


def _ok(job: dict) -> bool:
    return job.get("status") == "succeeded"


def sampling(url: str, scan: Path) -> dict:
    """One job alone: its sampling stage (ms) and its nodes."""
    with httpx.Client(base_url=url, timeout=60.0) as client:
        (job,) = wait_all(client, [submit(client, scan)])
    result = job.get("result") or {}
    return {
        "status": job["status"],
        "nodes": len(result.get("nodes", [])),
        "sampling_ms": round(job["timings"]["stages_ms"].get("sampling", 0.0), 1),
    }


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of process `pid` so far (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def native_stack(samplers: int, work: Path) -> LocalStack:
    """Perception, `samplers` pose samplers and a sequencer on loopback peers."""
    port, http_port = free_loopback_port(), free_loopback_port()
    endpoint = json.dumps([f"tcp/127.0.0.1:{port}"])
    one_thread = {"OMP_NUM_THREADS": "1", "REBARTIE_TORCH_THREADS": "1"}
    service = {"REBARTIE_BUS__CONNECT": endpoint, **one_thread}
    specs = [ProcessSpec("perception", rebartie_command("perception"), service)]
    specs += [
        ProcessSpec(
            f"sampler-{n}",
            rebartie_command("pose-sampler"),
            {**service, "REBARTIE_INSTANCE": f"sampler-{n}"},
        )
        for n in range(samplers)
    ]
    sequencer_env = {
        "REBARTIE_BUS__LISTEN": endpoint,
        "REBARTIE_BUS__CONNECT": "[]",
        "REBARTIE_CONCURRENCY": "2",
        "OMP_NUM_THREADS": "1",
    }
    argv = ["sequencer", "--data-dir", str(work), "--port", str(http_port)]
    specs.append(ProcessSpec("sequencer", rebartie_command(*argv), sequencer_env))
    return LocalStack(specs, f"http://127.0.0.1:{http_port}")


def wait_samplers(url: str, count: int, timeout_s: float = 300.0) -> None:
    """Until `/readyz` lists `count` pose sampler instances."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            ready = httpx.get(f"{url}/readyz", timeout=5).json()
        except httpx.HTTPError:
            ready = {}
        if len(ready.get("services", {}).get("pose_sampler", [])) >= count:
            return
        time.sleep(0.5)
    raise SystemExit(f"{count} pose samplers did not come up within {timeout_s:g} s")


def native(samplers: int, scan4: Path, scan36: Path) -> list[dict]:
    """The figures of a native stack with `samplers` pose samplers."""
    with tempfile.TemporaryDirectory(prefix="rebartie-scale-") as work:
        stack = native_stack(samplers, Path(work))
        stack.start()
        try:
            stack.wait_ready(300.0)
            wait_samplers(stack.url, samplers)
            sampling(stack.url, scan4)  # warm-up: first use of every model
            pids = {n: p.pid for n, p in stack.processes.items() if n.startswith("sampler")}
            cpu_before = {name: cpu_seconds(pid) for name, pid in pids.items()}
            figures = [{"samplers": samplers, "batch": batch(stack.url, scan4, 12)}]
            figures.append({"samplers": samplers, "job36": sampling(stack.url, scan36)})
            cpu = {
                name: round(cpu_seconds(pid) - cpu_before[name], 1) for name, pid in pids.items()
            }
            figures.append({"samplers": samplers, "sampler_cpu_s": cpu})
            if samplers >= 2:
                figures.append({"samplers": samplers, "killed": killed(stack, scan4)})
        finally:
            stack.stop()
    return figures


def killed(stack: LocalStack, scan: Path) -> dict:
    """A batch of 12 during which one sampler is SIGKILLed as the jobs are sampled."""

    def kill_one() -> None:
        time.sleep(3.0)  # past predetect and perception of the first jobs
        victim = stack.processes["sampler-0"]
        victim.send_signal(signal.SIGKILL)

    return batch(stack.url, scan, 12, during=kill_one)


def usage(engine: str, containers: list[str]) -> dict:
    """CPU seconds and bytes received so far by each container's process 1, by the first
    12 characters of its id (read inside it: /proc/1/stat, /proc/1/net/dev)."""
    replicas = {}
    for container in containers:
        command = [engine, "exec", container, "cat", "/proc/1/stat", "/proc/1/net/dev"]
        done = subprocess.run(command, capture_output=True, text=True, check=True)
        stat, *net = done.stdout.splitlines()
        fields = stat.rsplit(")", 1)[1].split()
        cpu = (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        interfaces = [line.split(":") for line in net if ":" in line]
        received = sum(int(rx.split()[0]) for name, rx in interfaces if name.strip() != "lo")
        replicas[container[:12]] = {"cpu_s": round(cpu, 2), "rx_bytes": received}
    return {"replicas": replicas}


def cgroup_cpu_seconds(proc_cgroup: str, root: Path = Path("/sys/fs/cgroup")) -> float:
    """CPU seconds so far of the cgroup that a process's `/proc/PID/cgroup` text names:
    cgroup v1 `cpuacct.usage` (ns) of its cpuacct hierarchy, else v2 `cpu.stat`
    `usage_usec` of its unified one."""
    entries = [line.split(":", 2) for line in proc_cgroup.splitlines() if line.count(":") >= 2]
    for _, controllers, path in entries:
        if "cpuacct" in controllers.split(","):
            # root/cpuacct: the hierarchy itself, or a link to cpu,cpuacct where they share one
            usage = root / "cpuacct" / path.lstrip("/") / "cpuacct.usage"
            return int(usage.read_text()) / 1e9
    for _, controllers, path in entries:
        if controllers == "":
            stat = (root / path.lstrip("/") / "cpu.stat").read_text().split()
            return int(stat[stat.index("usage_usec") + 1]) / 1e6
    raise ValueError(f"no cpuacct (v1) nor unified (v2) cgroup in {proc_cgroup!r}")


def host_seconds(proc_stat: str) -> tuple[float, float]:
    """CPU seconds so far of the whole machine, every core together (`/proc/stat`'s first
    line): busy (user, nice, system, irq, softirq; guest time is already in user) and
    stolen by the hypervisor (steal: time a virtual core wanted and did not get)."""
    fields = [int(n) for n in proc_stat.splitlines()[0].split()[1:9]]
    user, nice, system, _idle, _iowait, irq, softirq, steal = fields
    tick = os.sysconf("SC_CLK_TCK")
    return (user + nice + system + irq + softirq) / tick, steal / tick


def cpu(engine: str, containers: list[str]) -> dict:
    """CPU seconds so far of each container (its cgroup: every process in it, children
    included), by compose service and the first 12 characters of its id; the host PID of
    its process 1 (another PID later: the container was restarted and its count started
    again); the whole machine's busy and stolen CPU seconds, and when they were read
    (monotonic s)."""
    command = [engine, "inspect", *containers]
    found = json.loads(subprocess.run(command, capture_output=True, text=True, check=True).stdout)
    services: dict[str, dict] = {}
    for container in found:
        pid = container["State"]["Pid"]
        labels = container["Config"].get("Labels") or {}
        service = labels.get("com.docker.compose.service", container["Name"].lstrip("/"))
        used = cgroup_cpu_seconds(Path(f"/proc/{pid}/cgroup").read_text())
        services.setdefault(service, {})[container["Id"][:12]] = {
            "cpu_s": round(used, 3),
            "pid": pid,
        }
    busy, steal = host_seconds(Path("/proc/stat").read_text())
    return {
        "services": services,
        "host_busy_s": round(busy, 2),
        "host_steal_s": round(steal, 2),
        "at_s": round(time.monotonic(), 3),
    }


def queries(url: str, service: str = "pose_sampler") -> dict:
    """The queries the sequencer at `url` sent so far to `service` (`GET /bus`): answered
    by each instance on its instance key, and answered on the shared key."""
    found = httpx.get(f"{url}/bus", timeout=10.0).json()["services"].get(service, {})
    answered = {entry["instance"]: entry["answered"] for entry in found.get("instances", [])}
    shared = found.get("answered_shared", 0)  # a service the sequencer never saw: none
    return {"service": service, "answered": answered, "answered_shared": shared}


# the stacks of a scale-test (deploy/scale-test.sh): label suffix, name, name of its ratio to 1
RUNS = (
    ("1", "1 sampler", None),
    ("2", "2 samplers", "2 vs 1"),
    ("2p2", "2 samplers, 2 perception", "vs 1"),
)
# the CPU figures' phases: the snapshots (cpu-WHEN:RUN) before and after, the stacks measured
CPU_PHASES = (
    ("the 12-job batch", "cpu-start", "cpu-batch", [*RUNS, ("pg", "2 sequencers, 1 killed", None)]),
    ("the 36-node job", "cpu-batch", "cpu-job36", list(RUNS)),
)
SERVICE_ORDER = ("perception", "pose_sampler", "sequencer", "sequencer_b", "zenohd", "postgres")


def summary(figures: list[dict]) -> str:
    """The scale-test's table from its labelled figures (see deploy/scale-test.sh)."""
    by = {figure.get("label"): figure for figure in figures}
    machine, end = by.get("machine", {}), by.get("machine-end", {})
    runs = [run for run in RUNS if any(f"{what}:{run[0]}" in by for what in ("batch", "job36"))]
    header = ["figure"] + [c for _, name, ratio in runs for c in (name, ratio) if c] + ["goal"]
    lines = [
        f"scale-test on {machine.get('cores', '?')} cores (load average at the start "
        f"{machine.get('loadavg', '?')}, at the end {end.get('loadavg', '?')})",
        _row(header),
        _row(["---"] * len(header)),
    ]
    rows = [
        ("12 identical 4-node jobs, jobs/min", "batch", lambda f: f["jobs_per_min"], ">= 1.7x"),
        ("one 36-node job, sampling stage s", "job36", lambda f: f["sampling_ms"] / 1e3, "<= 0.6x"),
    ]
    for name, label, value, goal in rows:
        found = {key: by[f"{label}:{key}"] for key, _, _ in runs if f"{label}:{key}" in by}
        if not found:
            continue
        cells = [name]
        for key, _, ratio in runs:
            here = value(found[key]) if key in found else None
            cells.append("-" if here is None else f"{here:.2f}")
            if ratio:
                base = value(found["1"]) if "1" in found else None
                cells.append("-" if here is None or not base else f"{here / base:.2f}x")
        lines.append(_row([*cells, goal]))
    nodes = [by[f"job36:{key}"]["nodes"] for key, _, _ in runs if f"job36:{key}" in by]
    lines.append(f"(the 36-node job: {' and '.join(map(str, nodes))} nodes planned)")
    for label, what in (
        ("killed-sampler", "a pose sampler killed mid-batch (2 samplers)"),
        ("killed-sequencer", "one of two sequencers killed with jobs in flight"),
    ):
        if label in by:
            f = by[label]
            lines.append(
                f"{what}: {f['succeeded']}/{f['jobs']} jobs succeeded, "
                f"{f['jobs_per_min']} jobs/min, "
                f"attempts per job {f['attempts']}, jobs in the store {f['jobs_in_store']}"
                + _resent(by.get(f"{label}-resent"))
            )
    lines += cpu_tables(by, machine.get("cores"))
    for key, name, _ in RUNS:
        before, after = by.get(f"usage-before:{key}"), by.get(f"usage-after:{key}")
        if before and after:
            lines.append(f"work per replica, {name}, the 12-job batch and the 36-node job:")
            lines += _shares(before["replicas"], after["replicas"])
        for service, noun in (("", "sampler"), ("perception-", "perception")):
            before = by.get(f"{service}queries-before:{key}")
            after = by.get(f"{service}queries-after:{key}")
            if before and after:
                lines.append(f"{noun} queries per replica (the sequencer's GET /bus), {name}:")
                lines += _query_shares(before, after, noun)
    return "\n".join(lines)


def _row(cells: list[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def cpu_used(before: dict, after: dict) -> dict[str, dict[str, tuple[float, bool]]]:
    """Each container's CPU seconds between two `cpu` figures, by service and container:
    (seconds, whole) where whole is false for one started, restarted or gone in between
    (its count since its last start, or nothing)."""
    used: dict[str, dict[str, tuple[float, bool]]] = {}
    services = sorted(set(before["services"]) | set(after["services"]))
    for service in services:
        was, now = before["services"].get(service, {}), after["services"].get(service, {})
        for container in sorted(set(was) | set(now)):
            a, b = was.get(container), now.get(container)
            if a and b and a["pid"] == b["pid"]:
                used.setdefault(service, {})[container] = (b["cpu_s"] - a["cpu_s"], True)
            else:
                used.setdefault(service, {})[container] = (b["cpu_s"] if b else 0.0, False)
    return used


def cpu_tables(by: dict[str, dict], cores: int | None) -> list[str]:
    """Per phase (the 12-job batch, the 36-node job), each service's CPU seconds in each
    stack measured, their sum, the wall time between the snapshots and the sum's share of
    the ceiling (`cores` x wall), and the whole machine's (busy, and stolen where counted)."""
    lines = []
    for phase, first, last, runs in CPU_PHASES:
        found = [
            (name, by[f"{first}:{key}"], by[f"{last}:{key}"])
            for key, name, _ in runs
            if f"{first}:{key}" in by and f"{last}:{key}" in by
        ]
        if not found:
            continue
        used = [cpu_used(before, after) for _, before, after in found]
        names = {service for one in used for service in one}
        services = [s for s in SERVICE_ORDER if s in names] + sorted(names - set(SERVICE_ORDER))
        lines += [
            f"CPU seconds per service over {phase} (each container's cgroup, replicas in ()):",
            _row(["service"] + [name for name, _, _ in found]),
            _row(["---"] * (len(found) + 1)),
        ]
        partial = False
        for service in services:
            cells = [service]
            for one in used:
                replicas = one.get(service)
                if not replicas:
                    cells.append("-")
                    continue
                total = sum(s for s, _ in replicas.values())
                cell = f"{total:.1f}"
                if len(replicas) > 1:
                    cell += " (" + " + ".join(f"{s:.1f}" for s, _ in replicas.values()) + ")"
                if not all(whole for _, whole in replicas.values()):
                    cell, partial = cell + " *", True
                cells.append(cell)
            lines.append(_row(cells))
        totals = [sum(s for r in one.values() for s, _ in r.values()) for one in used]
        walls = [after["at_s"] - before["at_s"] for _, before, after in found]
        busy = [after["host_busy_s"] - before["host_busy_s"] for _, before, after in found]
        steal = [
            after.get("host_steal_s", 0.0) - before.get("host_steal_s", 0.0)
            for _, before, after in found
        ]
        lines.append(_row(["all containers"] + [f"{t:.1f}" for t in totals]))
        lines.append(_row(["wall s"] + [f"{w:.1f}" for w in walls]))
        if cores:
            lines.append(_ceiling_share("all containers", totals, walls, cores))
            lines.append(_ceiling_share("whole machine busy", busy, walls, cores))
            if any("host_steal_s" in after for _, _, after in found):
                lines.append(_ceiling_share("stolen by the hypervisor", steal, walls, cores))
        if partial:
            lines.append("(* a container started, restarted or gone meanwhile: its CPU since then)")
    return lines


def _resent(figure: dict | None) -> str:
    """The queries the sequencer sent elsewhere after a kill, if counted."""
    return "" if figure is None else f", {figure['queries_resent']} queries resent elsewhere"


def _shares(before: dict, after: dict) -> list[str]:
    """Each replica's CPU seconds and bytes received between two usage figures, as shares."""
    delta = {
        name: {k: after[name][k] - before.get(name, {}).get(k, 0) for k in ("cpu_s", "rx_bytes")}
        for name in after
    }
    cpu = sum(d["cpu_s"] for d in delta.values()) or 1.0
    received = sum(d["rx_bytes"] for d in delta.values()) or 1
    return [
        f"  sampler {name}: {d['cpu_s']:.1f} s CPU ({100 * d['cpu_s'] / cpu:.0f}%), "
        f"{d['rx_bytes'] / 1e6:.1f} MB received ({100 * d['rx_bytes'] / received:.0f}%)"
        for name, d in sorted(delta.items())
    ]


def _ceiling_share(label: str, seconds: list[float], walls: list[float], cores: int) -> str:
    """A table row: CPU `seconds` per stack as shares of the ceiling, `cores` x its wall."""
    shares = [100 * s / (cores * w) for s, w in zip(seconds, walls, strict=True)]
    return _row([f"{label} / ({cores} cores x wall)"] + [f"{p:.0f}%" for p in shares])


def _query_shares(before: dict, after: dict, noun: str = "sampler") -> list[str]:
    """Each replica's answered queries between two query figures, as shares of all answered.
    Those answered on the shared key (fewer than two instances served instance keys) are
    the only instance's where there is one, else a line of their own."""
    delta = {name: n - before["answered"].get(name, 0) for name, n in after["answered"].items()}
    shared = after["answered_shared"] - before["answered_shared"]
    total = sum(delta.values()) + shared or 1
    if shared and len(delta) == 1:
        ((name, n),) = delta.items()
        return [f"  {noun} {name}: {n + shared} queries (100%), {shared} on the shared key"]
    lines = [
        f"  {noun} {name}: {n} queries ({100 * n / total:.0f}%)"
        for name, n in sorted(delta.items())
    ]
    if shared:
        lines.append(f"  on the shared key: {shared} queries ({100 * shared / total:.0f}%)")
    return lines


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line `argv` (default: this process's), checked."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "what", choices=["batch", "sampling", "usage", "cpu", "queries", "native", "summary"]
    )
    parser.add_argument("scans", nargs="*", help="scans; usage, cpu: containers; summary: a file")
    parser.add_argument("--url", default="http://127.0.0.1:8000")
    parser.add_argument("--jobs", type=int, default=12)
    parser.add_argument("--samplers", type=int, default=1)
    parser.add_argument("--during", help="batch: a shell command to run meanwhile")
    parser.add_argument("--after", type=float, default=3.0, help="seconds before --during")
    parser.add_argument("--poll-url", help="batch: follow the jobs on this sequencer")
    parser.add_argument("--engine", default="podman", help="usage, cpu: the container engine")
    parser.add_argument("--service", default="pose_sampler", help="queries: of this service")
    parser.add_argument("--label", help="a name for the figure, for summary")
    # intermixed: `sampling --url URL SCAN` (options before the optional scans, which
    # plain parse_args leaves unrecognized) parses as meant
    args = parser.parse_intermixed_args(argv)
    if not args.scans and args.what != "queries":
        needs = {"summary": "a file", "usage": "containers", "cpu": "containers"}
        parser.error(f"{args.what} needs {needs.get(args.what, 'scans')}")
    if args.what == "native" and len(args.scans) != 2:
        parser.error("native needs a 4-node and a 36-node scan")
    return args


def main() -> int:
    """Parse the command line, print the figures."""
    args = parse_args()
    if args.what == "summary":
        print(summary([json.loads(line) for line in Path(args.scans[0]).read_text().splitlines()]))
        return 0
    scans = [Path(scan) for scan in args.scans]
    if args.what == "batch":
        during = None if args.during is None else lambda: _run_after(args.during, args.after)
        figures = [batch(args.url, scans[0], args.jobs, during, args.poll_url)]
    elif args.what == "sampling":
        figures = [sampling(args.url, scans[0])]
    elif args.what == "usage":
        figures = [usage(args.engine, args.scans)]
    elif args.what == "cpu":
        figures = [cpu(args.engine, args.scans)]
    elif args.what == "queries":
        figures = [queries(args.url, args.service)]
    else:
        figures = native(args.samplers, *scans)
    for figure in figures:
        print(json.dumps({"label": args.label, **figure} if args.label else figure), flush=True)
    return 0 if all(_all_ok(figure) for figure in figures) else 1


def _run_after(command: str, seconds: float) -> None:
    """Run the shell command `command` after `seconds`."""
    time.sleep(seconds)
    subprocess.run(command, shell=True, check=True, stdout=sys.stderr)  # stdout: figures only


def _all_ok(figure: dict) -> bool:
    """Whether no job of a figure failed (a figure of its own, or nested by `native`)."""
    parts = [figure, *(v for v in figure.values() if isinstance(v, dict))]
    return all(
        not part.get("failed")
        and part.get("status", "succeeded") == "succeeded"
        and part.get("succeeded", part.get("jobs")) == part.get("jobs")
        for part in parts
    )


if __name__ == "__main__":
    sys.exit(main())
