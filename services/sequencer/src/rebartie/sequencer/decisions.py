"""An operator's review of a plan before tying: nodes to skip, flagged poses approved.

Decisions are stored with the job (`PUT /jobs/{id}/decisions`) and applied to the plan a
robot gets (`GET /jobs/{id}/plan`): `apply_decisions(result, decisions)` drops the skipped
nodes from `nodes`, keeps the others in their tying order (each keeps its `index`, the
position perception gave it), marks approved ones and lists the skipped ones apart, so a
controller that ties every row of the plan ties none of them.
"""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum
from typing import Any

import numpy as np
from pydantic import BaseModel, Field

from rebartie.sequencer.jobs import JobResult
from rebartie.shared.errors import RebartieError


class DecisionError(RebartieError):
    """Decisions that do not fit the job's plan (an unknown node, nothing to approve)."""


class Action(StrEnum):
    """What the operator decided for one node."""

    SKIP = "skip"  # do not tie it
    APPROVE = "approve"  # a flagged pose checked and accepted


class NodeDecision(BaseModel):
    """One node's decision, with the operator's note (why)."""

    action: Action
    note: str = Field("", max_length=500)


class DecisionsUpdate(BaseModel):
    """The body of `PUT /jobs/{id}/decisions`: the whole set, by node `index` (it replaces
    the earlier set; `{}` clears it)."""

    nodes: dict[int, NodeDecision] = Field(default_factory=dict)


class JobDecisions(DecisionsUpdate):
    """The decisions stored with a job, and when they were last changed (None: never)."""

    updated_at: datetime | None = None


def check_decisions(result: JobResult, update: DecisionsUpdate) -> None:
    """DecisionError naming the first decision that does not fit `result`: a node index
    not in the plan, or an approval of a pose that needs no review."""
    nodes = {node.index: node for node in result.nodes}
    for index, decision in sorted(update.nodes.items()):
        node = nodes.get(index)
        if node is None:
            known = f"0 to {len(nodes) - 1}" if nodes else "none"
            raise DecisionError(f"node {index} is not in the plan (nodes: {known})")
        if decision.action is Action.APPROVE and not node.needs_review:
            raise DecisionError(f"node {index} needs no review: there is nothing to approve")


def apply_decisions(result: JobResult, decisions: DecisionsUpdate) -> dict[str, Any]:
    """The plan to tie, as a dict (`JobResult` fields): `nodes` without the skipped ones, in
    tying order, each with `approved`; `skipped` the skipped nodes (with `skipped` and the
    note); `path_length_m` through the nodes left; `review` a tally: how many were skipped
    and approved, and the indices still `unresolved` (flagged, neither approved nor
    skipped)."""
    plan = result.model_dump(mode="json")
    kept, skipped, unresolved = [], [], []
    for node, original in zip(plan["nodes"], result.nodes, strict=True):
        decision = decisions.nodes.get(original.index)
        action = None if decision is None else decision.action
        note = {"note": decision.note} if decision is not None and decision.note else {}
        if action is Action.SKIP:
            skipped.append({**node, "skipped": True, **note})
            continue
        kept.append({**node, "approved": action is Action.APPROVE, **note})
        if original.needs_review and action is not Action.APPROVE:
            unresolved.append(original.index)
    plan["nodes"], plan["skipped"] = kept, skipped
    plan["path_length_m"] = path_length_m([node["center"] for node in kept])
    approved = sum(node["approved"] for node in kept)
    plan["review"] = {"skipped": len(skipped), "approved": approved, "unresolved": unresolved}
    return plan


def path_length_m(centers: list[list[float]]) -> float:
    """The length of the tool path through `centers` (K, 3) metres, in order."""
    if len(centers) < 2:
        return 0.0
    steps = np.diff(np.asarray(centers, dtype=np.float64), axis=0)
    return float(np.linalg.norm(steps, axis=1).sum())
