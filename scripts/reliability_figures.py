"""The figures of `make reliability`, from the junit XML files of its pytest runs: tests
passed, bad inputs tried and refused, faults injected and survived, jobs lost, the load
test's 429s, throughput and peak memory. Exit status 1 if any test failed or a job was lost.
"""

from __future__ import annotations

import sys
import xml.etree.ElementTree as ET
from collections import defaultdict
from pathlib import Path


def read_cases(paths: list[Path]) -> list[dict]:
    """Every test case: `name`, `file`, `passed`, `properties` (name -> list of values)."""
    cases = []
    for path in paths:
        if not path.is_file():
            print(f"{path}: missing (that run did not finish)")
            continue
        for case in ET.parse(path).iter("testcase"):
            properties = defaultdict(list)
            for prop in case.iter("property"):
                properties[prop.get("name")].append(prop.get("value"))
            failed = any(case.find(tag) is not None for tag in ("failure", "error"))
            skipped = case.find("skipped") is not None
            cases.append(
                {
                    "name": case.get("name"),
                    "file": case.get("classname", ""),
                    "passed": not failed and not skipped,
                    "failed": failed,
                    "properties": properties,
                }
            )
    return cases


def total(cases: list[dict], name: str, passed_only: bool = True) -> float:
    """The sum of property `name` over the passed cases (or all)."""
    return sum(
        float(v)
        for c in cases
        if c["passed"] or not passed_only
        for v in c["properties"].get(name, [])
    )


def first(cases: list[dict], name: str) -> str:
    """The first value of property `name`, or "-"."""
    for case in cases:
        if name in case["properties"]:
            return case["properties"][name][0]
    return "-"


def figures(cases: list[dict]) -> list[tuple[str, str]]:
    """(label, value) lines of the report."""
    rogue = [c for c in cases if "rogue_reply_refused" in c["properties"]]
    integration = [c for c in cases if "test_integration" in c["file"]]
    lost = total(cases, "fault_sequencer_sigkill_jobs_lost") + total(cases, "load_jobs_lost")
    return [
        ("tests passed", f"{sum(c['passed'] for c in cases)} of {len(cases)}"),
        ("bad scans tried", f"{total(cases, 'bad_scans_tried'):.0f}"),
        ("  refused with a 4xx", f"{total(cases, 'bad_scans_refused_4xx'):.0f}"),
        (
            "  accepted, job failed with a reason",
            f"{total(cases, 'bad_scans_failed_with_reason'):.0f}",
        ),
        (
            "bad bag, LAS, E57 and depth files tried",
            f"{total(cases, 'bad_format_files_tried'):.0f}",
        ),
        (
            "  refused with a 4xx naming the problem",
            f"{total(cases, 'bad_format_files_refused_4xx_naming_the_problem'):.0f}",
        ),
        ("bad requests tried", f"{total(cases, 'bad_requests_tried'):.0f}"),
        ("  refused with a 4xx", f"{total(cases, 'bad_requests_refused_4xx'):.0f}"),
        ("faults injected in the real stack", f"{total(cases, 'faults_injected', False):.0f}"),
        ("  survived", f"{total(cases, 'faults_survived'):.0f}"),
        (
            "  sampler killed: job failed after (s)",
            first(cases, "fault_sampler_killed_failed_after_s"),
        ),
        (
            "  sampler killed and restarted: job done after (s)",
            first(cases, "fault_sampler_restarted_job_done_after_s"),
        ),
        (
            "lying services refused by the codec",
            f"{sum(c['passed'] for c in rogue)} of {len(rogue)}",
        ),
        (
            "sequencer fault tests (scripted services)",
            f"{sum(c['passed'] for c in integration)} of {len(integration)}",
        ),
        ("jobs lost", f"{lost:.0f}"),
        ("load: submissions at once", first(cases, "load_submissions")),
        ("load: refused with 429 at first", first(cases, "load_refused_429_first_try")),
        ("load: 429 answers in all (each with Retry-After)", first(cases, "load_429_answers")),
        ("load: most jobs queued at once", first(cases, "load_most_queued")),
        ("load: jobs finished", first(cases, "load_jobs_finished")),
        ("load: wall time (s)", first(cases, "load_wall_s")),
        ("load: throughput (jobs/min)", first(cases, "load_throughput_jobs_per_min")),
        ("load: peak RSS sequencer (MiB)", first(cases, "load_peak_rss_mb_sequencer")),
        ("load: peak RSS perception (MiB)", first(cases, "load_peak_rss_mb_perception")),
        ("load: peak RSS pose sampler (MiB)", first(cases, "load_peak_rss_mb_pose-sampler")),
    ]


def main(argv: list[str]) -> int:
    cases = read_cases([Path(arg) for arg in argv])
    for label, value in figures(cases):
        print(f"  {label:<52} {value}")
    failed = [c["name"] for c in cases if c["failed"]]
    for name in failed:
        print(f"  FAILED: {name}")
    lost = total(cases, "fault_sequencer_sigkill_jobs_lost") + total(cases, "load_jobs_lost")
    return 1 if failed or lost or not cases else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
