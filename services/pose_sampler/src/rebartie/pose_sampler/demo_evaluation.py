"""`rebartie eval demos`: models taught by demonstrations against geometry alone.

For each scenario of `rebartie.shared.scene.demo_scenarios` (a saddle tie, an approach
tilted away from a formwork lip, a gun swung away from a post beside the node, and from
one that blocks the straight gun) the whole pipeline runs on
held-out scenes: pre-detection, perception, and the scenario's model (a checkpoint trained
by `rebartie train --demos-dir` on the scenario's 10 demonstrations) on perception's node,
with the scan as its context. Each pose is scored against the demonstrated habit at that
node: success within 5 mm and 10 degrees (over the node's symmetries); the clearance of
the model's own tool (its `sampling.tool`, else the bisector gun) against the scan, as
the signed distance to the tool's solid (`ToolClearance`). Baselines: perception's node
frame (geometry alone) and the model's own consensus before the bar frame and the taught
poses (`model, raw`). Writes `reports/demos.md` and one picture per scenario
(`reports/demos_<scenario>.png`).
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from rebartie.shared import metrics

METHODS = ("model", "model, raw", "perception frame")
STRICT_MM, STRICT_DEG = 5.0, 10.0


@dataclass
class ScenarioResult:
    """Per method: position (mm), angle (deg) and clearance (mm) errors of every held-out
    node, plus nodes perception missed and the first scene's poses for a picture."""

    scenario: str
    position_mm: dict[str, list[float]] = field(default_factory=dict)
    angle_deg: dict[str, list[float]] = field(default_factory=dict)
    clearance_mm: dict[str, list[float]] = field(default_factory=dict)
    missed: int = 0
    scenes: int = 0
    tool: str = "bisector-gun"  # the tool the clearance was judged with
    seconds: list[float] = field(default_factory=list)
    picture: dict | None = None

    def add(self, method: str, pose: np.ndarray, truth: np.ndarray, clearance_m: float) -> None:
        score = metrics.score_poses(pose[None], truth[None])
        self.position_mm.setdefault(method, []).append(float(score.position_mm[0]))
        self.angle_deg.setdefault(method, []).append(float(score.angle_deg[0]))
        self.clearance_mm.setdefault(method, []).append(1000.0 * clearance_m)

    def success(self, method: str) -> float:
        """Share of held-out nodes within 5 mm and 10 degrees (missed nodes fail)."""
        position = np.array(self.position_mm.get(method, []))
        angle = np.array(self.angle_deg.get(method, []))
        hits = np.count_nonzero((position <= STRICT_MM) & (angle <= STRICT_DEG))
        return hits / max(self.scenes, 1)

    def to_dict(self) -> dict:
        """The figures (no picture), for `demos/<scenario>.json`."""
        keys = ("scenario", "position_mm", "angle_deg", "clearance_mm", "missed", "scenes", "tool")
        return {key: getattr(self, key) for key in keys} | {"seconds": self.seconds}

    @classmethod
    def from_dict(cls, data: dict) -> ScenarioResult:
        return cls(**data)

    def collision_free(self, method: str, min_clearance_mm: float) -> float:
        clearance = np.array(self.clearance_mm.get(method, []))
        return float(np.mean(clearance >= min_clearance_mm)) if len(clearance) else 0.0


def evaluate_scenario(scenario: str, checkpoint: Path, args, predetect) -> ScenarioResult:
    """Run the pipeline on `args.count` held-out scenes of `scenario` with its model."""
    import time

    from rebartie.perception import perceive
    from rebartie.pose_sampler.clearance import ToolClearance
    from rebartie.pose_sampler.sampler import load_sampler
    from rebartie.shared.scene.demo_scenarios import TEST_FIRST, scenario_scene
    from rebartie.shared.tool import tool_from

    sampler = load_sampler("node", args.device, checkpoint)
    tool = tool_from(sampler.config.sampling.tool)
    gun, result = ToolClearance(tool), ScenarioResult(scenario, tool=tool.name)
    first = TEST_FIRST if args.first is None else args.first
    for index in range(first, first + args.count):
        demo = scenario_scene(scenario, index)
        points = demo.scene.points
        result.scenes += 1
        t_prev = predetect.sample([points], seed=args.seed)[0].pose
        perception = perceive(points, t_prev=t_prev)
        match = metrics.match_nodes(demo.pose[None, :3, 3], perception.centers)
        if not len(match.detected_index):
            result.missed += 1
            continue
        node = perception.nodes[match.detected_index[0]]
        start = time.perf_counter()
        estimate = sampler.sample(
            [node.crop], seed=args.seed, scenes=[points], anchors=node.center[None],
            frames=node.frame[None], node_flags=[node.flags],
        )[0]  # fmt: skip
        result.seconds.append(time.perf_counter() - start)
        tree = cKDTree(points)
        raw = estimate.model_pose.copy()
        raw[:3, 3] = node.center
        poses = {"model": estimate.pose, "model, raw": raw, "perception frame": node.frame}
        for method, pose in poses.items():
            clearance = float(gun.clearance_m(tree, pose[None])[0])
            result.add(method, pose, demo.pose, clearance)
        if result.picture is None:
            result.picture = {"points": points, "taught": demo.pose, "tool": tool, **poses}
    return result


def summary_rows(results: list[ScenarioResult], min_clearance_mm: float) -> list[str]:
    """Markdown table rows: scenario, method, success, errors, clearance."""
    rows = []
    for result in results:
        for method in METHODS:
            angle = np.array(result.angle_deg.get(method, [np.nan]))
            position = np.array(result.position_mm.get(method, [np.nan]))
            clearance = np.array(result.clearance_mm.get(method, [np.nan]))
            rows.append(
                f"| {result.scenario} | {method} | {100 * result.success(method):.1f}% "
                f"| {np.median(position):.2f} / {np.max(position):.2f} "
                f"| {np.median(angle):.1f} / {np.percentile(angle, 90):.1f} / {np.max(angle):.1f} "
                f"| {result.tool} | {100 * result.collision_free(method, min_clearance_mm):.1f}% "
                f"| {np.median(clearance):.1f} / {np.min(clearance):.1f} "
                f"| {result.scenes - result.missed} / {result.scenes} |"
            )
    return rows


def draw_picture(result: ScenarioResult, path: Path) -> None:
    """The first held-out scene around its node, seen along the node normal and from the
    side, with the model's tool at the taught pose (green), the model's (red) and
    geometry's (grey)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from rebartie.shared import se3

    picture = result.picture
    if picture is None:
        return
    taught = picture["taught"]
    to_node = se3.invert(taught.copy())
    to_node[:3, :3] = picture["perception frame"][:3, :3].T  # axes of the node's frame
    to_node[:3, 3] = -to_node[:3, :3] @ taught[:3, 3]
    points = se3.transform_points(to_node, picture["points"])
    points = points[np.linalg.norm(points, axis=1) < 0.3]
    gun = picture["tool"].surface_points(0.006)
    figure, axes = plt.subplots(1, 2, figsize=(10, 5))
    views = [(0, 1, "along the node normal"), (0, 2, "from the side")]
    for ax, (a, b, title) in zip(axes, views, strict=True):
        ax.scatter(points[:, a], points[:, b], s=0.5, c="0.6")
        for name, colour in (("perception frame", "0.3"), ("taught", "green"), ("model", "red")):
            placed = se3.transform_points(to_node @ nearest_turn(picture[name], taught), gun)
            ax.scatter(placed[:, a], placed[:, b], s=1, c=colour, alpha=0.5, label=name)
        ax.set_aspect("equal")
        ax.set_title(f"{result.scenario}: {title}")
        ax.set_xlabel("x of the node frame (m)")
        ax.set_ylabel(("y" if b == 1 else "z") + " of the node frame (m)")
    axes[0].legend(loc="upper right", markerscale=8)
    figure.tight_layout()
    figure.savefig(path, dpi=90)
    plt.close(figure)


NOTES = [
    "Reading the table:",
    "",
    "- Nodes perception does not find count as failures of every method; `nodes found` "
    "says how many it found (perception is the same for all three methods).",
    "- The tool: a demonstrations folder's `tool.json` names the tool the user ties with "
    "(`rebartie.shared.tool`); the model keeps it in its configuration and checks the "
    "clearance with it. `saddle` was taught with the built-in `saddle-gun` (the jaws a "
    "quarter turn from the bisector gun's, opening across the bar the pose's x runs along, "
    "30 mm beside the crossing bar); with the bisector gun (`rebartie.shared.gun`) no "
    "saddle-tie pose clears: its jaws pass through the bar. `post` was taught with "
    "`bisector-gun` named, and so are `tilted` and `obstacle`.",
    "- Clearance here is the signed distance from the scan to the tool's solid "
    "(`ToolClearance`, the third-nearest point, 0 inside); every scenario's demonstrations "
    "name their tool in `tool.json`, so each model judges its clearance with that solid "
    "(the shipped `GunClearance`, surface points 6 mm apart on the body, missed points deep "
    "inside it). A demonstrator's gun was there, so a demonstrated habit clears the scan: "
    "where the scenario's rule brings the tool within 3 mm of a point (the review's bound), "
    "the demonstrator turns the jaws a quarter turn round, else tilts further in steps of "
    "2.5 degrees up to 20 (`demo_scenarios._clearing_lean`). On the development scenes "
    "10-49 the taught pose clears by 3 mm on 39 of 40 `tilted` scenes (was 34 by 2 mm; "
    "scene 43, the lip 26 mm off, clears 1.9 mm at best; 2 scenes turn the jaws, 3 tilt "
    "7.5-17.5 degrees further), 40 of 40 `obstacle` scenes (the jaws across the post, as "
    "`post`'s are: was 31) and 40 of 40 `post` scenes; on the held-out scenes 39, 40 and "
    "40 of 40 (`tilted` 116 clears 0.9 mm at best).",
    "- The pipeline uses the clearance (chosen on the development scenes): a taught pose "
    "whose tool collides is turned about its approach by the quarter turn that clears most "
    "(the same tie; the scores do not tell the turns apart); among the snapped candidates "
    "tying at the node, the first (by agreement) that clears by the review's 3 mm is "
    "chosen before one that only just clears (post scenes 10-49: 35 -> 37 of 39 within 10 "
    "degrees, obstacle and tilted unchanged; 4 or 5 mm cost obstacle a node: its wrong "
    "gaps clear the post as well as the taught one); the chosen pose, where it still "
    "collides, leans further off the normal the way it leans, by the least of 2.5-20 "
    "degrees that clears (tilted scenes 10-49: 77.5% -> 85.0%, collision-free 92.1% -> "
    "100%; leaning every candidate before the choice let wrong-side ones clear: post "
    "92.5% -> 82.5%). Development scenes 10-49 with these models: saddle 100%, tilted 85.0% "
    "(38 found; 3 misses are perception's centers 6-8 mm off beside the lip), obstacle "
    "87.5% (36 found), post 92.5% (39 found), all collision-free 100%.",
    "- `post` blocks the straight gun: on the development scenes 10-49 the geometric "
    "pose's gun cuts the post on 40 of 40, either way round about the approach. Its "
    "parameters were chosen on those scenes: the scan within 0.12 m as context (scenes "
    "10-29: 0.10 m 75%, 0.12 m 85%, 0.15 m 80% within 5 mm and 10 degrees; within 0.10 m "
    "the model sees almost none of the post) and 16 samples per node (scenes 10-49: 8 "
    "samples 75%, 16 samples 90%). The remaining misses of `obstacle` and `post` lean "
    "towards another gap (35 degrees off) where the gun clears as well: the model's choice.",
    "- `model, raw` is the chosen consensus itself: the taught pose it stands for is "
    "recovered by the bar frame and the taught poses; the raw pose's tilt scatters by "
    "several degrees.",
    "",
]


def goal_lines(results: list[ScenarioResult], min_mm: float) -> list[str]:
    """The issue's goals per scenario: the model >= 95% where geometry alone < 50%, the
    gun collision-free on >= 99% of the nodes."""
    lines = ["Against the goals (model >= 95% where geometry < 50%; collision-free >= 99%):", ""]
    for r in results:
        model, geometry = r.success("model"), r.success("perception frame")
        found = max(r.scenes - r.missed, 1)
        clear = r.collision_free("model", min_mm)
        lines.append(
            f"- `{r.scenario}`: model {100 * model:.1f}% "
            f"({'met' if model >= 0.95 else 'missed'}; {100 * model * r.scenes / found:.1f}% "
            f"of the nodes perception found), geometry {100 * geometry:.1f}%, "
            f"collision-free {100 * clear:.1f}% ({'met' if clear >= 0.99 else 'missed'})."
        )
    return [*lines, ""]


def training_lines(results: list[ScenarioResult], models: Path) -> list[str]:
    """How each scenario's model was trained, from its checkpoint's summary."""
    from rebartie.pose_sampler.checkpoint import read_config
    from rebartie.pose_sampler.demos import TAUGHT_SAMPLES
    from rebartie.shared.tool import tool_from

    lines = ["Training (from each checkpoint's `config.json`):", ""]
    for result in results:
        config, summary = read_config(models / result.scenario)
        context = config.data.crop_radius_m
        samples = config.sampling.n_samples
        option = "" if samples == TAUGHT_SAMPLES else f" --samples {samples}"
        lines.append(
            f"- `{result.scenario}`: `rebartie train --model node --demos-dir "
            f"DEMOS/{result.scenario} --context-m {context:g}{option} "
            f"--steps {config.train.steps}`, "
            f"{summary.get('demos')} "
            f"demonstrations, {config.train.steps} steps from the committed node model, "
            f"{summary.get('train_seconds', float('nan')):.0f} s wall "
            f"({summary.get('train_cpu_seconds', float('nan')):.0f} s CPU, "
            f"{summary.get('torch_threads')} torch thread(s), shared 2-core machine); "
            f"tool `{tool_from(config.sampling.tool).name}`"
            f"{' (tool.json)' if config.sampling.tool else ' (none named)'}; "
            f"{len(config.sampling.taught_quats_xyzw)} taught poses, "
            f"{config.sampling.n_samples} samples per node."
        )
    return [*lines, ""]


def nearest_turn(pose: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """`pose (4, 4)` turned by the quarter turn about its approach (a symmetry of the
    node, which the scores ignore) that brings it nearest `reference (4, 4)`, for drawing."""
    from rebartie.pose_sampler.taught import quarter_turns
    from rebartie.shared import se3

    rotations = pose[:3, :3] @ quarter_turns(4)
    best = int(np.argmin(se3.rotation_angle(rotations, reference[None, :3, :3])))
    return se3.make_transform(rotations[best], pose[:3, 3])


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `rebartie eval demos`."""
    parser = subparsers.add_parser(
        "demos",
        help="models taught by demonstrations against geometry alone (reports/demos.md)",
        description=__doc__.split("\n\n")[1],
    )
    parser.add_argument("--scenario", default="saddle,tilted,obstacle,post")
    parser.add_argument(
        "--models", type=Path, default=Path("reports/demos/models"),
        help="folder with one checkpoint folder per scenario",
    )  # fmt: skip
    parser.add_argument("--count", type=int, default=40, help="held-out scenes per scenario")
    parser.add_argument(
        "--first", type=int,
        help="first scene (default 100, the held-out ones; 10-49 to choose parameters on)",
    )  # fmt: skip
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--out", type=Path, default=Path("reports"))
    parser.add_argument(
        "--write-demos", type=Path, metavar="DIR",
        help="only write each scenario's 10 demonstrations to DIR/<scenario>/ (for "
        "rebartie train --demos-dir) and stop",
    )  # fmt: skip
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Evaluate each scenario's model, print a line per method, write the report."""
    from rebartie.pose_sampler.sampler import load_sampler

    if args.write_demos is not None:
        from rebartie.shared.scene.demo_scenarios import write_demo_folder

        for scenario in args.scenario.split(","):
            written = write_demo_folder(scenario, args.write_demos / scenario)
            print(f"{scenario}: {len(written)} demonstrations in {args.write_demos / scenario}")
        return 0
    predetect = load_sampler("predetect", args.device)
    results = []
    for scenario in args.scenario.split(","):
        result = evaluate_scenario(scenario, args.models / scenario, args, predetect)
        results.append(result)
        for method in METHODS:
            print(f"{scenario:9s} {method:17s} success {100 * result.success(method):5.1f}%")
        figures = args.out / "demos" / f"{scenario}.json"
        figures.parent.mkdir(parents=True, exist_ok=True)
        figures.write_text(json.dumps(result.to_dict()) + "\n")
    write_report(results + earlier_results(args.out, {r.scenario for r in results}), args)
    print(f"report: {args.out / 'demos.md'}")
    return 0


def earlier_results(out: Path, done: set[str]) -> list[ScenarioResult]:
    """The figures of the other scenarios from their last run (`demos/<scenario>.json`),
    so that one scenario is evaluated again without the others."""
    from rebartie.shared.scene.demo_scenarios import SCENARIOS

    found = []
    for scenario in SCENARIOS:
        path = out / "demos" / f"{scenario}.json"
        if scenario not in done and path.is_file():
            found.append(ScenarioResult.from_dict(json.loads(path.read_text())))
    return found


def write_report(results: list[ScenarioResult], args) -> None:
    """`demos.md` (the table, how it was made) and a picture per scenario."""
    from rebartie.pose_sampler.clearance import ToolClearance
    from rebartie.shared.scene.demo_scenarios import SCENARIOS
    from rebartie.shared.tool import BUILT_IN_TOOLS, DEFAULT_TOOL

    results = sorted(results, key=lambda r: SCENARIOS.index(r.scenario))
    args.out.mkdir(parents=True, exist_ok=True)
    min_mm = 1000.0 * ToolClearance(BUILT_IN_TOOLS[DEFAULT_TOOL]).min_clearance_m
    first_option = "" if args.first is None else f" --first {args.first}"
    scenes = "Held-out scenes 100 onwards" if args.first is None else f"Scenes {args.first} on"
    lines = [
        "# Demonstrations that teach what geometry cannot",
        "",
        f"`rebartie eval demos --count {args.count} --seed {args.seed}{first_option}` (models "
        f"in `{args.models}`, trained by `rebartie train --model node --demos-dir` on each "
        f"scenario's 10 demonstrations). {scenes}, the whole pipeline "
        "(pre-detection, perception, the model with the scan as context). Success: within "
        f"{STRICT_MM:.0f} mm and {STRICT_DEG:.0f} degrees of the demonstrated habit at the "
        f"node (over its symmetries); collision-free: the model's tool clears the scan by "
        f">= {min_mm:.0f} mm. "
        "The demonstrations: `rebartie eval demos --write-demos DEMOS` (NAME.ply + "
        "NAME.json per scene, as a user writes them).",
        "",
        "Scenarios (`rebartie.shared.scene.demo_scenarios`, one-node scenes drawn as "
        "`train-2`'s, demonstrations 0-9, every third one recorded in a robot's base frame):",
        "",
        "- `saddle`: a saddle tie, the jaws along the horizontal bar (45 degrees about the "
        "approach from the bisector);",
        "- `tilted`: a formwork lip parallel to one bar, 25-40 mm beside the node on the "
        "camera side; the approach tilts 25 to 15 degrees away from it about that bar "
        "(further, or the jaws a quarter turn round, where the gun would graze it);",
        "- `obstacle`: a post 40-50 mm across standing 50 mm out of the mesh in one of the "
        "four gaps between the bars, 60-70 mm off; the gun swings 25 degrees away from it, "
        "the jaws turned across it (the straight gun mostly clears this post too);",
        "- `post`: a post 40-50 mm across nearer the node, its axis 40-45 mm off in a gap, "
        "from 30 to 100 mm in front of the mesh: the straight gun's body cuts through it; "
        "the gun swings 25 degrees away from it, the jaws turned across it.",
        "",
        "Methods: `model` is the pipeline's pose: the model's consensus expressed in the "
        "node's bar frame (perception's frame refined on the crop's bars), snapped onto the "
        "taught relative poses within 12 degrees of it, applied in that frame at "
        "perception's node center, turned about its approach or leaned further where its "
        "tool collides; `model, raw` the model's own consensus at the node "
        "center; `perception frame` geometry alone (normal and bisector).",
        "",
        "| scenario | method | success 5 mm / 10 deg | position mm median / max "
        "| angle deg median / p90 / max | tool | collision-free | clearance mm median / min "
        "| nodes found |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        *summary_rows(results, min_mm),
        "",
    ]
    lines += goal_lines(results, min_mm)
    lines += training_lines(results, args.models)
    lines += NOTES
    for result in results:
        picture = args.out / f"demos_{result.scenario}.png"
        if result.picture is not None:  # else the last run's picture stays
            draw_picture(result, picture)
        seconds = np.median(result.seconds) if result.seconds else float("nan")
        lines += [
            f"![{result.scenario}: taught pose (green), model (red), geometry (grey)]"
            f"({picture.name})",
            "",
            f"{result.scenario}: sampling {seconds:.2f} s per node (median).",
            "",
        ]
    (args.out / "demos.md").write_text("\n".join(lines) + "\n")
