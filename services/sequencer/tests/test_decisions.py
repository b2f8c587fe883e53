"""Review decisions: applied to a plan (order kept, skips listed apart), checked against
it, and through the API (`PUT/GET /jobs/{id}/decisions`, `GET /jobs/{id}/plan`) over
scripted services with one flagged pose."""

from __future__ import annotations

import csv
import io
import re

import pytest
from fastapi.testclient import TestClient

from rebartie.sequencer.decisions import (
    DecisionError,
    DecisionsUpdate,
    apply_decisions,
    check_decisions,
    path_length_m,
)
from rebartie.sequencer.jobs import JobResult, NodePlan
from rebartie.sequencer.main import create_app
from rebartie.sequencer.runtime import AlwaysReady, Runtime
from rebartie.shared.scan_io import write_scan
from rebartie.shared.schemas import Pose

FLAGGED = 1  # the node whose pose the scripted sampler flags


def plan_of(count: int, flagged: tuple[int, ...] = (FLAGGED,)) -> JobResult:
    """A plan of `count` nodes on a line 0.2 m apart, `flagged` ones needing review."""
    nodes = []
    for index in range(count):
        center = (0.2 * index, 1.0, 0.0)
        pose = Pose(position=center, quat_xyzw=(0.0, 0.0, 0.0, 1.0))
        needs = index in flagged
        nodes.append(
            NodePlan(
                index=index,
                center=center,
                frame=pose,
                pose=pose,
                confidence=0.9,
                needs_review=needs,
                review_reasons=["samples disagree"] if needs else [],
                crop_points=100,
            )
        )
    path = path_length_m([list(n.center) for n in nodes])
    return JobResult(
        frame_id="scan",
        nodes=nodes,
        t_prev=None,
        t_prev_source="none",
        path_length_m=path,
        scan_points=1000,
    )


def decide(**actions: str) -> DecisionsUpdate:
    """Decisions from `n<index>=action` keywords."""
    return DecisionsUpdate.model_validate(
        {"nodes": {name[1:]: {"action": action} for name, action in actions.items()}}
    )


def test_skipped_nodes_leave_the_plan_and_the_rest_keep_their_order():
    plan = apply_decisions(plan_of(5), decide(n1="skip", n3="skip"))
    assert [n["index"] for n in plan["nodes"]] == [0, 2, 4]
    assert [(n["index"], n["skipped"]) for n in plan["skipped"]] == [(1, True), (3, True)]
    assert plan["path_length_m"] == pytest.approx(0.8, abs=1e-12)  # 0 -> 2 -> 4
    assert plan["review"] == {"skipped": 2, "approved": 0, "unresolved": []}


def test_an_approval_marks_the_node_and_resolves_its_flag():
    before = apply_decisions(plan_of(3), DecisionsUpdate())
    assert before["review"]["unresolved"] == [FLAGGED] and before["skipped"] == []
    after = apply_decisions(plan_of(3), decide(n1="approve"))
    assert [n["approved"] for n in after["nodes"]] == [False, True, False]
    assert after["nodes"][1]["needs_review"]  # the flag stays, with its reasons
    assert after["review"] == {"skipped": 0, "approved": 1, "unresolved": []}


def test_notes_travel_with_the_decision():
    update = DecisionsUpdate.model_validate({"nodes": {"2": {"action": "skip", "note": "bent"}}})
    assert apply_decisions(plan_of(3), update)["skipped"][0]["note"] == "bent"


@pytest.mark.parametrize(
    ("update", "needle"),
    [
        (decide(n7="skip"), "node 7 is not in the plan (nodes: 0 to 2)"),
        (decide(n0="approve"), "node 0 needs no review"),
    ],
)
def test_decisions_that_do_not_fit_the_plan_are_refused(update, needle):
    with pytest.raises(DecisionError, match=re.escape(needle)):
        check_decisions(plan_of(3), update)


# ----------------------------------------------------------------------------- the API


@pytest.fixture
def flagging(scripted):
    """The scripted services, with the sampler's pose of node FLAGGED needing review."""
    sample = scripted.sample

    def flag(request):
        reply = sample(request)
        poses = list(reply.poses)
        if len(poses) > FLAGGED:
            update = {"needs_review": True, "review_reasons": ["samples disagree"]}
            poses[FLAGGED] = poses[FLAGGED].model_copy(update=update)
        return reply.model_copy(update={"poses": poses})

    scripted.sample = flag
    return scripted


@pytest.fixture
def client(settings, flagging):
    app = create_app(settings, lambda s: Runtime(s, flagging, AlwaysReady(s.services)))
    with TestClient(app) as client:
        yield client


@pytest.fixture
def finished(client, tmp_path, scan_grid, until) -> str:
    """The id of a succeeded 4-node job."""
    scan = write_scan(tmp_path / "grid.ply", scan_grid(rows=2, columns=2)[0])
    files = {"scan": ("grid.ply", scan.read_bytes())}
    job_id = client.post("/jobs", files=files).json()["id"]
    until(lambda: client.get(f"/jobs/{job_id}").json()["status"] == "succeeded")
    return job_id


def test_decisions_are_stored_with_the_job_and_applied_to_the_plan(client, finished):
    assert client.get(f"/jobs/{finished}/decisions").json() == {"nodes": {}, "updated_at": None}
    body = {"nodes": {"2": {"action": "skip", "note": "rebar missing"}, "1": {"action": "approve"}}}
    stored = client.put(f"/jobs/{finished}/decisions", json=body)
    assert stored.status_code == 200 and stored.json()["updated_at"] is not None
    assert client.get(f"/jobs/{finished}/decisions").json() == stored.json()
    response = client.get(f"/jobs/{finished}/plan", params={"format": "json"})
    assert response.status_code == 200
    assert f"{finished}-plan.json" in response.headers["content-disposition"]
    plan = response.json()
    assert plan["job_id"] == finished and [n["index"] for n in plan["nodes"]] == [0, 1, 3]
    assert plan["skipped"][0]["index"] == 2 and plan["skipped"][0]["note"] == "rebar missing"
    assert plan["review"] == {"skipped": 1, "approved": 1, "unresolved": []}
    cleared = client.put(f"/jobs/{finished}/decisions", json={"nodes": {}})
    assert cleared.json()["nodes"] == {}
    assert len(client.get(f"/jobs/{finished}/plan").json()["nodes"]) == 4


def test_the_plan_as_csv_holds_only_the_nodes_left(client, finished):
    client.put(f"/jobs/{finished}/decisions", json={"nodes": {"0": {"action": "skip"}}})
    response = client.get(f"/jobs/{finished}/plan", params={"format": "csv"})
    assert response.status_code == 200 and response.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(response.text)))
    assert [int(row["index"]) for row in rows] == [1, 2, 3]


@pytest.mark.parametrize(
    ("body", "status", "needle"),
    [
        ({"nodes": {"9": {"action": "skip"}}}, 422, "node 9 is not in the plan"),
        ({"nodes": {"0": {"action": "approve"}}}, 422, "needs no review"),
        ({"nodes": {"0": {"action": "tie twice"}}}, 422, "action"),
        ({"nodes": {"zero": {"action": "skip"}}}, 422, "nodes.zero"),
        ({"nodes": {"0": {"action": "skip", "note": "x" * 501}}}, 422, "note"),
    ],
)
def test_bad_decisions_are_refused_with_a_message(client, finished, body, status, needle):
    response = client.put(f"/jobs/{finished}/decisions", json=body)
    assert response.status_code == status and needle in response.json()["detail"]


def test_plans_and_decisions_need_a_succeeded_job_and_a_known_format(client, finished):
    unknown = "0" * 32
    assert client.get(f"/jobs/{unknown}/plan").status_code == 404
    assert client.put(f"/jobs/{unknown}/decisions", json={"nodes": {}}).status_code == 404
    refused = client.get(f"/jobs/{finished}/plan", params={"format": "docx"})
    assert refused.status_code == 422 and "unknown plan format 'docx'" in refused.json()["detail"]
    cancelled = _cancelled_job(client)
    response = client.put(f"/jobs/{cancelled}/decisions", json={"nodes": {}})
    assert response.status_code == 409 and "has no plan" in response.json()["detail"]
    assert client.get(f"/jobs/{cancelled}/plan").status_code == 409


def _cancelled_job(client) -> str:
    """A job cancelled before it ran: the runner is stopped, so it stays queued first."""
    client.app.state.runtime.runner.stop()
    files = {"scan": ("grid.xyz", b"0 0 0\n1 0 0\n0 1 0\n")}
    job_id = client.post("/jobs", files=files).json()["id"]
    client.post(f"/jobs/{job_id}/cancel")
    return job_id
