"""One Rerun recording per job (recording id = job id), logged as the job runs.

Saved to `<data dir>/recordings/<id>.rrd` and, when asked, streamed to a live viewer too;
`rerun <id>.rrd` replays it with the blueprint below. Everything is in the scan frame
(metres), on the `stage` sequence timeline (one fixed step per stage, so two jobs line up)
and the `wall` timestamp timeline. Entities:

    scan                          step 0  the raw scan (its own colours)
    predetect/candidates          step 1  the predetect model's candidate poses (approach arrows)
    predetect/t_prev[/gun]        step 1  T_prev, with the tying gun
    perception/clusters           step 2  DBSCAN clusters (class 0: noise or flat surface)
    perception/reference          step 2  the reference cloud: points within 5 cm of T_prev
    perception/reference_cluster  step 2  the DBSCAN cluster most of the reference cloud is in
    perception/rebar              step 2  the selected rebar cloud
    perception/filter             step 2  points kept by the orthogonal feature filter
    perception/node_clusters      step 2  the node clusters, one class per node
    perception/global_frame       step 2  the PCA frame of the rebar cloud
    nodes/centers, nodes/<i>      step 2  node centers labelled with their tying index, PCA frames
    crops/<i>                     step 2  node crops in tying order
    sampling/<i>                  step 3  candidate poses of node i (approach arrows)
    poses/<i>[/gun, /axes]        step 3  chosen tying poses as transforms, the gun drawn at each
    review/<i>                    step 3  a red ball on each pose that needs review, its reasons
                                          as the label
    review/decisions/**           step 5  the operator's decisions, once saved (review_recording.py)
    sequence/path, sequence/order step 4  the tying sequence as a path through the centers
    summary                       step 4  the result as a table
    log                           every step: a text log of the job
"""

from __future__ import annotations

import logging
import time
from functools import cache
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from rebartie.sequencer.jobs import JobResult
from rebartie.sequencer.pipeline import PipelineObserver, ScanInput
from rebartie.shared.gun import gun_points
from rebartie.shared.schemas import PerceptionReply, Pose, SampledPose, SampleReply

log = logging.getLogger(__name__)

APPLICATION_ID = "rebartie"
STAGE_STEPS = {"scan": 0, "predetect": 1, "perception": 2, "sampling": 3, "result": 4}
REFERENCE_RADIUS_M = 0.05  # perception's reference cloud around T_prev (its default)
POINT_RADIUS_M = 0.0015
ARROW_LENGTH_M = 0.03
AXES = np.eye(3) * 0.04
AXIS_COLORS = [(230, 40, 40), (40, 200, 40), (40, 80, 230)]
GREY = (150, 150, 150)
REVIEW_RED = (255, 30, 30)


def job_blueprint() -> rrb.Blueprint:
    """Three tabs (the plan, perception's layers, crops and samples) beside the result
    and the job log; the time panel on the `stage` timeline."""
    plan = rrb.Spatial3DView(
        name="Tying plan",
        contents=["+ /scan", "+ /poses/**", "+ /sequence/**", "+ /nodes/centers", "+ /review/**"],
    )
    perception = rrb.Spatial3DView(
        name="Perception", contents=["+ /perception/**", "+ /nodes/**", "+ /predetect/**"]
    )
    samples = rrb.Spatial3DView(
        name="Crops and samples", contents=["+ /crops/**", "+ /sampling/**", "+ /poses/**"]
    )
    side = rrb.Vertical(
        rrb.TextDocumentView(origin="/summary", name="Result"),
        rrb.TextLogView(origin="/log", name="Job log"),
    )
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Tabs(plan, perception, samples), side, column_shares=[3, 1]),
        rrb.TimePanel(timeline="stage"),
        collapse_panels=False,
    )


@cache
def _gun() -> np.ndarray:
    """The tying gun as points `(M, 3)` in its frame, coarse enough to draw at every pose."""
    return gun_points(spacing_m=0.005)


def _palette(count: int) -> np.ndarray:
    """`count` distinct colours `(count, 3)` uint8 (golden-ratio hues)."""
    hues = (np.arange(count) * 0.618034) % 1.0
    channels = np.stack([hues, (hues + 1 / 3) % 1.0, (hues + 2 / 3) % 1.0], axis=1)
    return (255 * (0.5 + 0.5 * np.cos(2 * np.pi * channels))).astype(np.uint8)


class JobRecording(PipelineObserver):
    """Logs every stage of one job (see the module docstring), to a file and/or a viewer."""

    def __init__(
        self,
        job_id: str,
        path: str | Path | None,
        connect_url: str | None = None,
        max_points: int = 300_000,
    ) -> None:
        self.job_id = job_id
        self.path = None if path is None else Path(path)
        self.max_points = max_points
        self.stream = rr.RecordingStream(APPLICATION_ID, recording_id=job_id)
        self.stream.set_sinks(*self._sinks(connect_url), default_blueprint=job_blueprint())
        self._t_prev: Pose | None = None
        self._centers = np.zeros((0, 3))
        self._closed = False
        self.stream.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.stream.log(
            "perception/clusters",
            rr.AnnotationContext([(0, "noise or flat surface", GREY)]),
            static=True,
        )

    def _sinks(self, connect_url: str | None) -> list:
        """The file sink, and the live viewer's unless its URL is unusable (then logged:
        the job and its file matter more than the live view)."""
        sinks = []
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(self.path)))
        if connect_url:
            try:
                sinks.append(rr.GrpcSink(connect_url))
            except Exception as error:
                log.warning("job %s: no live view at %s: %s", self.job_id, connect_url, error)
        return sinks

    def close(self, timeout_s: float = 10.0) -> None:
        """Flush and close the sinks (the `.rrd` is complete after this). A live viewer
        that cannot be reached costs up to `timeout_s` plus Rerun's own 5 s, then is
        dropped with a warning. A second call does nothing."""
        if self._closed:
            return
        self._closed = True
        try:
            self.stream.flush(timeout_sec=timeout_s)
        except RuntimeError as error:  # the gRPC sink gave up; the file sink is flushed
            log.warning("job %s: recording not fully streamed: %s", self.job_id, error)
        self.stream.disconnect()

    def _at(self, stage: str) -> None:
        """Log what follows at `stage` on the `stage` timeline, and now on `wall`."""
        self.stream.set_time("stage", sequence=STAGE_STEPS.get(stage, len(STAGE_STEPS)))
        self.stream.set_time("wall", timestamp=time.time())

    def text(self, stage: str, message: str, level: str = "INFO") -> None:
        """A line of the job log at `stage`."""
        self._at(stage)
        self.stream.log("log", rr.TextLog(message, level=level))

    def _points(self, points: np.ndarray) -> np.ndarray:
        """Indices of at most `max_points` of `points`, evenly spread (deterministic)."""
        if len(points) <= self.max_points:
            return np.arange(len(points))
        return np.linspace(0, len(points) - 1, self.max_points).astype(np.int64)

    # ------------------------------------------------------------------ observer calls

    def stage_started(self, stage: str) -> None:
        self.text(stage, f"{stage}: started")

    def stage_finished(self, stage: str, elapsed_ms: float) -> None:
        self.text(stage, f"{stage}: done in {elapsed_ms:.0f} ms")

    def scan_loaded(self, scan: ScanInput) -> None:
        self._at("scan")
        keep = self._points(scan.points)
        colors = None if scan.colors is None else scan.colors[keep]
        self.stream.log("scan", rr.Points3D(scan.points[keep], colors=colors, radii=POINT_RADIUS_M))
        self.stream.log("log", rr.TextLog(f"scan {scan.name}: {len(scan.points)} points"))
        if scan.units is not None:
            units = scan.units
            self.stream.log("log", rr.TextLog(f"scan units: {units.unit} ({units.reason})"))

    def predetected(self, reply: SampleReply) -> None:
        self._at("predetect")
        estimate = reply.poses[0]
        self._candidates("predetect/candidates", estimate)
        self._transform("predetect/t_prev", estimate.pose, gun=True)
        self._t_prev = estimate.pose

    def perceived(self, reply: PerceptionReply) -> None:
        self._at("perception")
        if reply.debug is not None:
            self._debug_layers(reply)
        self._centers = np.array([node.center for node in reply.nodes]).reshape(-1, 3)
        labels = [str(node.index) for node in reply.nodes]
        self.stream.log(
            "nodes/centers",
            rr.Points3D(self._centers, radii=0.006, colors=(40, 220, 80), labels=labels),
        )
        colors = _palette(len(reply.nodes))
        for node, color in zip(reply.nodes, colors, strict=True):
            self._transform(f"nodes/{node.index}", node.frame)
            self.stream.log(
                f"crops/{node.index}",
                rr.Points3D(node.crop, colors=color, radii=POINT_RADIUS_M),
            )
        flagged = [f"{n.index}: {', '.join(n.flags)}" for n in reply.nodes if n.flags]
        note = f"; flagged {'; '.join(flagged)}" if flagged else ""
        self.text("perception", f"{len(reply.nodes)} nodes (T_prev {reply.t_prev_source}){note}")
        if reply.diagnosis is not None:
            level = "INFO" if reply.nodes else "WARN"
            self.text("perception", f"perception diagnosis: {reply.diagnosis.summary()}", level)

    def sampled(self, perception: PerceptionReply, poses: list[SampledPose]) -> None:
        self._at("sampling")
        for node, sampled in zip(perception.nodes, poses, strict=True):
            self._candidates(f"sampling/{node.index}", sampled)
            self._transform(f"poses/{node.index}", sampled.pose, gun=True)
        pairs = zip(perception.nodes, poses, strict=True)
        colliding = [str(node.index) for node, sampled in pairs if sampled.collides]
        if colliding:
            self.text("sampling", f"gun collides at nodes {', '.join(colliding)}", "WARN")
        self._review(perception, poses)
        self.text("sampling", _tally(perception, poses, "refined", "refined on their bars"))
        self.text("sampling", _tally(perception, poses, "anchored", "tied at the node center"))

    def planned(self, result: JobResult) -> None:
        # the result may be in the robot frame; the recording stays in the scan frame, so
        # the path goes through the centers perception gave (the same order)
        self._at("result")
        centers = self._centers
        self.stream.log("sequence/path", rr.LineStrips3D([centers], colors=(255, 200, 0)))
        labels = [str(i) for i in range(len(centers))]
        self.stream.log("sequence/order", rr.Points3D(centers, radii=0.004, labels=labels))
        self.stream.log("summary", rr.TextDocument(_summary(result), media_type="text/markdown"))

    # ------------------------------------------------------------------ drawing helpers

    def _review(self, perception: PerceptionReply, poses: list[SampledPose]) -> None:
        """A red ball labelled with the reasons on every pose that needs review, and a
        warning naming them."""
        flagged = []
        for node, sampled in zip(perception.nodes, poses, strict=True):
            if not sampled.needs_review:
                continue
            reasons = f"{node.index}: {'; '.join(sampled.review_reasons)}"
            flagged.append(reasons)
            self.stream.log(
                f"review/{node.index}",
                rr.Points3D(
                    [sampled.pose.position], radii=0.012, colors=REVIEW_RED, labels=[reasons]
                ),
            )
        if flagged:
            self.text("sampling", f"poses to review: {' | '.join(flagged)}", "WARN")

    def _debug_layers(self, reply: PerceptionReply) -> None:
        """Perception's per-point layers, each over the debug cloud."""
        debug = reply.debug
        keep = self._points(debug.points)
        points = debug.points[keep]
        if debug.cluster_labels is not None:
            classes = debug.cluster_labels[keep].astype(np.int64) + 1
            self.stream.log(
                "perception/clusters", rr.Points3D(points, class_ids=classes, radii=POINT_RADIUS_M)
            )
        for name, mask in (("rebar", debug.rebar_mask), ("filter", debug.filter_mask)):
            if mask is not None:
                self.stream.log(
                    f"perception/{name}", rr.Points3D(points[mask[keep]], radii=POINT_RADIUS_M)
                )
        if debug.node_labels is not None:
            labels = debug.node_labels[keep]
            self.stream.log(
                "perception/node_clusters",
                rr.Points3D(
                    points[labels >= 0], class_ids=labels[labels >= 0] + 1, radii=POINT_RADIUS_M
                ),
            )
        if debug.global_frame is not None:
            self._transform("perception/global_frame", debug.global_frame)
        if self._t_prev is not None:
            self._reference(points, debug.cluster_labels, keep, self._t_prev)

    def _reference(self, points, labels, keep, t_prev: Pose) -> None:
        """The reference cloud (points within REFERENCE_RADIUS_M of T_prev) and the
        reference cluster: the DBSCAN cluster most of the reference cloud falls in."""
        near = np.linalg.norm(points - np.array(t_prev.position), axis=1) <= REFERENCE_RADIUS_M
        self.stream.log(
            "perception/reference",
            rr.Points3D(points[near], colors=(255, 60, 200), radii=POINT_RADIUS_M),
        )
        if labels is None:
            return
        labels = labels[keep]
        clustered = labels[near & (labels >= 0)]
        if len(clustered):
            chosen = np.bincount(clustered).argmax()
            self.stream.log(
                "perception/reference_cluster",
                rr.Points3D(points[labels == chosen], colors=(255, 140, 0), radii=POINT_RADIUS_M),
            )

    def _transform(self, entity: str, pose: Pose, gun: bool = False) -> None:
        """`pose` as a transform at `entity`, with axes and, if asked, the tying gun."""
        self.stream.log(
            entity,
            rr.Transform3D(
                translation=pose.position, quaternion=rr.Quaternion(xyzw=pose.quat_xyzw)
            ),
        )
        self.stream.log(f"{entity}/axes", rr.Arrows3D(vectors=AXES, colors=AXIS_COLORS))
        if gun:
            self.stream.log(f"{entity}/gun", rr.Points3D(_gun(), radii=0.001, colors=GREY))

    def _candidates(self, entity: str, sampled: SampledPose) -> None:
        """Candidate poses as arrows along their approach axis, brighter for higher scores."""
        samples = sampled.samples
        scores = sampled.scores
        spread = np.ptp(scores) if len(scores) else 0.0
        weight = (scores - scores.min()) / spread if spread > 0 else np.ones(len(scores))
        colors = np.stack([80 + 175 * weight, 80 + 60 * weight, 220 - 140 * weight], axis=1)
        self.stream.log(
            entity,
            rr.Arrows3D(
                origins=samples[:, :3, 3] - ARROW_LENGTH_M * samples[:, :3, 2],
                vectors=ARROW_LENGTH_M * samples[:, :3, 2],
                colors=colors.astype(np.uint8),
            ),
        )


def _summary(result: JobResult) -> str:
    """The result as a markdown table (frame, index, center, pose)."""
    lines = [
        f"**{len(result.nodes)} nodes**, poses in the {result.frame_id} frame, "
        f"path {result.path_length_m:.3f} m, node model `{result.node_model}`"
        + (f", tool `{result.tool}`" if result.tool else ""),
        "",
        "| # | center (m) | position (m) | quat xyzw | confidence | review |",
        "|---|---|---|---|---|---|",
    ]
    for node in result.nodes:
        center = ", ".join(f"{v:.3f}" for v in node.center)
        position = ", ".join(f"{v:.3f}" for v in node.pose.position)
        quat = ", ".join(f"{v:.3f}" for v in node.pose.quat_xyzw)
        review = "; ".join(node.review_reasons) or "-"
        lines.append(
            f"| {node.index} | {center} | {position} | {quat} | {node.confidence:.2f} | {review} |"
        )
    return "\n".join(lines)


def _tally(perception: PerceptionReply, poses: list[SampledPose], flag: str, what: str) -> str:
    """'k of n poses <what>; not: i, j' for a boolean field `flag` of the poses."""
    pairs = zip(perception.nodes, poses, strict=True)
    missing = [str(node.index) for node, sampled in pairs if not getattr(sampled, flag)]
    line = f"{len(poses) - len(missing)} of {len(poses)} poses {what}"
    return line + (f"; not: {', '.join(missing)}" if missing else "")
