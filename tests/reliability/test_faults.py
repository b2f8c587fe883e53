"""Faults injected into the real stack: a service killed or restarted mid-job, the
sequencer killed with SIGKILL with jobs in flight. A job whose service comes back within
the stack's service wait finishes; one whose service stays away fails with a reason well
before its query timeout; none is lost; after a restart the next job succeeds.

(test_integration.py in the sequencer's tests covers the same sequencer kill with one job
over scripted services; here it is the real stack with several jobs queued.)
"""

from __future__ import annotations

import signal
import time

import pytest

pytestmark = pytest.mark.reliability

SLOW = {"n_samples": 48, "seed": 2}  # a sampling stage long enough to be cut (1-2 s, not 0.4)


def _until_stage(stack, job_id: str, stage: str) -> None:
    """Block until the job's `stage` has started."""
    for event in stack.client.events(job_id):
        if event["kind"] == "stage" and event["stage"] == stage and event["state"] == "started":
            return
        if event["kind"] == "status" and event["status"] in ("succeeded", "failed"):
            raise AssertionError(f"job {job_id} ended before {stage}: {event}")
    raise AssertionError(f"job {job_id}: no {stage} stage")


def _kill_mid_sampling(stack, good_scan) -> tuple[str, float]:
    """Submit a slow job, SIGKILL the pose sampler inside its sampling query."""
    job = stack.submit(good_scan, SLOW)
    _until_stage(stack, job["id"], "sampling")
    time.sleep(0.5)  # inside the query
    stack.processes["pose-sampler"].kill(signal.SIGKILL)
    return job["id"], time.monotonic()


def test_the_pose_sampler_killed_mid_job_and_gone_fails_it_with_a_reason(
    stack, good_scan, record_property
):
    record_property("faults_injected", 1)
    job_id, killed_at = _kill_mid_sampling(stack, good_scan)
    body = stack.final(job_id, timeout_s=120)
    failed_after_s = time.monotonic() - killed_at
    error = body["error"]
    assert body["status"] == "failed", body
    assert (error["code"], error["stage"], error["service"]) == (
        "service_lost",
        "sampling",
        "pose_sampler",
    ), error
    assert "died mid-query" in error["message"], error
    assert failed_after_s < stack.sampling_timeout_s  # the wait for a new instance, not the timeout
    stack.restart("pose-sampler")
    assert stack.final(stack.submit(good_scan)["id"])["status"] == "succeeded"
    record_property("faults_survived", 1)
    record_property("fault_sampler_killed_failed_after_s", round(failed_after_s, 1))
    record_property("fault_sampler_killed_reason", f"{error['code']}: {error['message']}")


def test_the_pose_sampler_killed_mid_job_and_restarted_finishes_it(
    stack, good_scan, record_property
):
    record_property("faults_injected", 1)
    job_id, killed_at = _kill_mid_sampling(stack, good_scan)
    stack.processes["pose-sampler"].start()  # back within the stack's service wait
    body = stack.final(job_id, timeout_s=180)
    assert body["status"] == "succeeded", body
    assert len(body["result"]["nodes"]) == 4
    record_property("faults_survived", 1)
    record_property(
        "fault_sampler_restarted_job_done_after_s", round(time.monotonic() - killed_at, 1)
    )


def test_perception_killed_and_restarted_mid_job(stack, good_scan, record_property):
    record_property("faults_injected", 2)
    job = stack.submit(good_scan, SLOW)
    _until_stage(stack, job["id"], "predetect")
    stack.processes["perception"].kill(signal.SIGKILL)
    stack.processes["perception"].start()  # the job waits for it at its perception stage
    body = stack.final(job["id"], timeout_s=180)
    assert body["status"] == "succeeded", body
    stack.wait_ready()
    stack.processes["perception"].kill(signal.SIGTERM)  # a clean restart, between jobs
    stack.restart("perception")
    assert stack.final(stack.submit(good_scan)["id"])["status"] == "succeeded"
    record_property("faults_survived", 2)


def test_the_sequencer_killed_with_sigkill_loses_no_job(stack, good_scan, record_property):
    record_property("faults_injected", 1)
    ids = [stack.submit(good_scan)["id"] for _ in range(4)]
    _until_stage(stack, ids[0], "perception")
    stack.processes["sequencer"].kill(signal.SIGKILL)
    stack.restart("sequencer")
    ends = {job_id: stack.final(job_id, timeout_s=240) for job_id in ids}
    listed = {job["id"] for job in stack.client._send("GET", "/jobs?limit=200").json()["data"]}
    lost = [job_id for job_id in ids if job_id not in listed]
    assert not lost, f"jobs lost across a SIGKILL: {lost}"
    assert all(end["status"] == "succeeded" for end in ends.values()), ends
    assert ends[ids[0]]["attempts"] == 2  # cut off, then run again
    record_property("faults_survived", 1)
    record_property("fault_sequencer_sigkill_jobs_in_flight", len(ids))
    record_property("fault_sequencer_sigkill_jobs_lost", len(lost))
