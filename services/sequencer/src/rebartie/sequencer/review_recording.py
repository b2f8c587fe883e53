"""The operator's review decisions as a layer of the job's Rerun recording.

`record_review` rewrites a finished job's `<id>.rrd` (same application and recording id):
every chunk it held except the earlier review layer, then the layer of `decisions`, so a
second save replaces the first. The layer sits at the `review` step of the `stage` timeline
(after the result) and at the save's time on `wall`, in the scan frame:

    review/decisions/<i>    a red X labelled "skipped: <note>", or a green ball
                            labelled "approved: <note>" on node i's center
    review/decisions/notes  every decision with its note, as a markdown table
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

import numpy as np
import rerun as rr
from rerun.chunk import Chunk, RrdReader

from rebartie.sequencer.decisions import Action, DecisionsUpdate, JobDecisions
from rebartie.sequencer.jobs import JobResult
from rebartie.sequencer.recording import APPLICATION_ID, STAGE_STEPS, job_blueprint
from rebartie.shared import se3

REVIEW_LAYER = "review/decisions"
REVIEW_STEP = len(STAGE_STEPS)  # after the result
SKIP_RED = (230, 30, 30)
APPROVE_GREEN = (40, 200, 60)
X_HALF_M = 0.015
_PAST = {Action.SKIP: "skipped", Action.APPROVE: "approved"}

_rewriting = threading.Lock()  # two saves of one sequencer do not interleave their files


def record_review(
    path: Path,
    job_id: str,
    result: JobResult,
    decisions: JobDecisions,
    robot_to_scan: np.ndarray | None = None,
) -> None:
    """Replace the review layer of the recording at `path` with `decisions` on `result`'s
    nodes; `robot_to_scan` `(4, 4)` brings a robot-frame result back to the scan frame."""
    partial = path.with_name(f"{path.stem}.review-partial.rrd")
    with _rewriting:
        kept = [chunk for chunk in RrdReader(str(path)).stream() if not _in_layer(chunk)]
        stream = rr.RecordingStream(APPLICATION_ID, recording_id=job_id, send_properties=False)
        stream.set_sinks(rr.FileSink(str(partial)), default_blueprint=job_blueprint())
        stream.send_chunks(kept)
        centers = _scan_centers(result, robot_to_scan)
        log_review(stream, centers, decisions)
        stream.flush()
        stream.disconnect()
        os.replace(partial, path)  # a reader sees the old file or the new one, whole


def _in_layer(chunk: Chunk) -> bool:
    """Whether `chunk` belongs to the review layer."""
    return chunk.entity_path.lstrip("/").startswith(REVIEW_LAYER)


def _scan_centers(result: JobResult, robot_to_scan: np.ndarray | None) -> dict[int, np.ndarray]:
    """Node index -> center `(3,)` metres in the scan frame (the recording's)."""
    centers = np.array([node.center for node in result.nodes], dtype=np.float64).reshape(-1, 3)
    if result.frame_id == "robot" and robot_to_scan is not None:
        centers = se3.transform_points(robot_to_scan, centers)
    return {node.index: center for node, center in zip(result.nodes, centers, strict=True)}


def log_review(
    stream: rr.RecordingStream, centers: dict[int, np.ndarray], decisions: JobDecisions
) -> None:
    """The review layer (module docstring) of `decisions` on the nodes at `centers`."""
    stream.set_time("stage", sequence=REVIEW_STEP)
    if decisions.updated_at is not None:
        stream.set_time("wall", timestamp=decisions.updated_at.timestamp())
    for index, decision in sorted(decisions.nodes.items()):
        note = f": {decision.note}" if decision.note else ""
        label = f"{index} {_PAST[decision.action]}{note}"
        entity, center = f"{REVIEW_LAYER}/{index}", centers[index]
        if decision.action is Action.SKIP:
            stream.log(entity, rr.LineStrips3D(_cross(center), colors=SKIP_RED, labels=[label]))
        else:
            stream.log(
                entity, rr.Points3D([center], radii=0.012, colors=APPROVE_GREEN, labels=[label])
            )
    table = rr.TextDocument(review_table(decisions), media_type="text/markdown")
    stream.log(f"{REVIEW_LAYER}/notes", table)


def _cross(center: np.ndarray) -> np.ndarray:
    """Two strips `(2, 2, 3)` metres crossing at `center` in the x-z plane (a wall's face)."""
    diagonals = X_HALF_M * np.array([[[-1, 0, -1], [1, 0, 1]], [[-1, 0, 1], [1, 0, -1]]])
    return center + diagonals


def review_table(decisions: DecisionsUpdate) -> str:
    """The decisions as a markdown table (node, action, note)."""
    if not decisions.nodes:
        return "**No review decisions**"
    lines = ["**Operator review**", "", "| # | decision | note |", "|---|---|---|"]
    for index, decision in sorted(decisions.nodes.items()):
        lines.append(f"| {index} | {decision.action.value} | {decision.note or '-'} |")
    return "\n".join(lines)
