"""The pose report: `reports/poses.md` and its Fig. 9 plot `reports/poses_fig9.png`."""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

import numpy as np

from rebartie.pose_sampler.bar_refinement import BarRefinement
from rebartie.pose_sampler.checkpoint import CheckpointError, committed_checkpoint, read_config
from rebartie.pose_sampler.evaluation import (
    METHODS,
    PAPER_ER,
    PAPER_PEAK_RS,
    THRESHOLDS,
    SuiteResult,
    method_summary,
)
from rebartie.shared import metrics

FIGURE = "poses_fig9.png"
CALIBRATION_REPORT = Path("reports/poses-realism/calibration.md")  # rebartie eval calibrate
HISTOGRAM = "poses_errors.png"
COLORS = {
    "model": "tab:blue",
    "model, not anchored": "tab:purple",
    "model, unrefined": "tab:cyan",
    "perception frame": "tab:orange",
    "PCA frame": "tab:gray",
}


def plot_fig9(results: list[SuiteResult], path: Path) -> None:
    """R_s (top) and E_r over successes (bottom) against T_g, one column per suite."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(results), figsize=(4.2 * len(results), 6.4), squeeze=False)
    for column, result in enumerate(results):
        top, bottom = axes[0, column], axes[1, column]
        for method in METHODS:
            if method in result.scores:
                summary = method_summary(result.scores[method])
                top.plot(THRESHOLDS, summary["rs"], "o-", color=COLORS[method], label=method)
                bottom.plot(THRESHOLDS, summary["er_success"], "o-", color=COLORS[method])
        if result.suite in PAPER_PEAK_RS:
            top.plot([1.0], [PAPER_PEAK_RS[result.suite]], "r*", ms=12, label="paper (T_g = 1)")
        bottom.axhline(PAPER_ER, color="r", ls="--", label="paper E_r ~ 0.6")
        top.set(title=result.suite, ylim=(0, 102), ylabel="R_s (%)")
        bottom.set(xlabel="T_g", ylabel="E_r over successes", ylim=(0, 1.0))
        top.grid(alpha=0.3)
        bottom.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8, loc="lower right")
    axes[1, 0].legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _summary_rows(results: list[SuiteResult]) -> list[str]:
    """Markdown rows: suite, method, R_s at T_g = 1, E_r, errors, paper's R_s."""
    rows = [
        "| suite | poses from | R_s at T_g=1 | E_r | position median / p90 (mm) "
        "| angle median / p90 (deg) | poses / nodes | paper R_s |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for result in results:
        for method in METHODS:
            if method not in result.scores:
                continue
            s = method_summary(result.scores[method])
            paper = f"{PAPER_PEAK_RS[result.suite]:.2f}%" if result.suite in PAPER_PEAK_RS else "-"
            rows.append(
                f"| {result.suite} | {method} | {s['rs'][-1]:.1f}% | {s['er']:.3f} "
                f"| {s['position_median_mm']:.2f} / {s['position_p90_mm']:.2f} "
                f"| {s['angle_median_deg']:.2f} / {s['angle_p90_deg']:.2f} "
                f"| {s['poses']} / {s['nodes']} | {paper if method == 'model' else ''} |"
            )
    return rows


STRICT = tuple((metrics.STRICT_MM, deg) for deg in metrics.STRICT_DEG)  # (mm, degrees)


def _strict_rows(results: list[SuiteResult]) -> list[str]:
    """Markdown rows of the model's strict figures per suite over the found nodes: success
    at 5 mm with 5 and 10 degrees, p95 / p99 / worst errors, flagged and wrong-unflagged."""
    rows = [
        "| suite | poses | <= 5 mm, 5 deg | <= 5 mm, 10 deg | position p95 / p99 / worst (mm) "
        "| angle p95 / p99 / worst (deg) | mean confidence | flagged (checks alone) "
        "| wrong (> 5 mm or > 10 deg) | wrong, unflagged (checks alone) |",
        "| --- | ---: | ---: | ---: | --- | --- | ---: | ---: | ---: | ---: |",
    ]
    for result in results:
        scores = result.scores.get("model", [])
        position = np.concatenate([s.position_mm for s in scores]) if scores else np.zeros(0)
        angle = np.concatenate([s.angle_deg for s in scores]) if scores else np.zeros(0)
        if not len(position):
            continue
        within = [(position <= mm) & (angle <= deg) for mm, deg in STRICT]
        flagged = np.array(result.flagged, dtype=bool)
        checked = np.array(result.checked, dtype=bool)
        if len(flagged) != len(position):  # truth crops: no review
            flagged = checked = np.zeros(len(position), dtype=bool)
        confidence = np.mean(result.confidence) if result.confidence else float("nan")
        wrong = ~within[1]

        def spread(values: np.ndarray) -> str:
            p95, p99 = np.percentile(values, [95, 99])
            return f"{p95:.2f} / {p99:.2f} / {values.max():.2f}"

        rows.append(
            f"| {result.suite} | {len(position)} | {100 * within[0].mean():.1f}% "
            f"| {100 * within[1].mean():.1f}% | {spread(position)} | {spread(angle)} "
            f"| {confidence:.3f} | {int(flagged.sum())} ({int(checked.sum())}) "
            f"| {int(wrong.sum())} | {int((wrong & ~flagged).sum())} "
            f"({int((wrong & ~checked).sum())}) |"
        )
    return rows


def plot_error_histogram(results: list[SuiteResult], path: Path) -> None:
    """Histograms of the model's position and angle errors, one colour per suite."""
    import matplotlib.pyplot as plt

    figure, (left, right) = plt.subplots(1, 2, figsize=(10, 3.5))
    for result in results:
        scores = result.scores.get("model", [])
        if not scores:
            continue
        position = np.concatenate([s.position_mm for s in scores])
        angle = np.concatenate([s.angle_deg for s in scores])
        left.hist(np.clip(position, 0, 10), bins=40, range=(0, 10), histtype="step",
                  label=result.suite)  # fmt: skip
        right.hist(np.clip(angle, 0, 40), bins=40, range=(0, 40), histtype="step",
                   label=result.suite)  # fmt: skip
    left.set(xlabel="position error (mm, clipped at 10)", ylabel="poses", yscale="log")
    right.set(xlabel="angle error (deg, clipped at 40)", yscale="log")
    left.legend()
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)


def _threshold_rows(results: list[SuiteResult]) -> list[str]:
    """Markdown rows of the model's R_s (%) at every T_g, one row per suite."""
    header = "| suite | " + " | ".join(f"{t:.1f}" for t in THRESHOLDS) + " |"
    rows = [header, "| --- |" + " --- |" * len(THRESHOLDS)]
    for result in results:
        rs = method_summary(result.scores["model"])["rs"]
        rows.append(f"| {result.suite} | " + " | ".join(f"{v:.1f}" for v in rs) + " |")
    return rows


def _context_rows(results: list[SuiteResult], args: argparse.Namespace) -> list[str]:
    """Lines on the run: crops, detection recall, time per node, training of the models."""
    lines = []
    for result in results:
        seconds = np.mean(result.node_seconds) if result.node_seconds else float("nan")
        line = f"- {result.suite}: {args.count} scenes, {seconds:.2f} s per node (batched, CPU)"
        if result.detection:
            recall = np.mean([m.recall for m in result.detection])
            line += f", perception found {100 * recall:.1f}% of the nodes within 1 cm"
        lines.append(line)
    for name in ("node", "predetect"):
        try:
            config, summary = read_config(committed_checkpoint(name))
        except CheckpointError:
            lines.append(f"- `{name}` model: no committed checkpoint yet")
            continue
        cpu = summary.get("train_cpu_seconds")
        cpu_text = f", {cpu / 60:.0f} CPU-min" if cpu else ""
        lines.append(
            f"- `{name}` model: trained on {config.train.suite}, {summary.get('demos')} "
            f"demonstrations, {config.train.steps} steps, "
            f"{summary.get('train_seconds', float('nan')) / 60:.1f} min wall{cpu_text} "
            f"(`rebartie train --model {name}`; 2 cores shared with other jobs)"
        )
    return lines


def _closing_rows(results: list[SuiteResult], config) -> list[str]:
    """The issue's targets against what this run measured, and what limits the model."""
    sampling, model_config = config.sampling, config.model
    model = [method_summary(r.scores["model"]) for r in results if "model" in r.scores]
    rs = min(s["rs"][-1] for s in model)
    position = max(s["position_median_mm"] for s in model)
    angle = max(s["angle_median_deg"] for s in model)
    seconds = max(np.mean(r.node_seconds) for r in results if r.node_seconds)
    refined = [flag for r in results for flag in r.refined]
    unrefined = [
        method_summary(r.scores["model, unrefined"])
        for r in results
        if "model, unrefined" in r.scores
    ]
    raw_angle = max(s["angle_median_deg"] for s in unrefined) if unrefined else float("nan")
    anchored = [flag for r in results for flag in r.anchored]
    max_turn = math.degrees(BarRefinement().max_turn_rad)
    free = [method_summary(r.scores["model, not anchored"])
            for r in results if "model, not anchored" in r.scores]  # fmt: skip
    free_position = max(s["position_median_mm"] for s in free) if free else float("nan")
    return [
        "## Closing note",
        "",
        f"- R_s at T_g = 1 of at least 95%: worst suite {rs:.1f}% (paper 69.5-79.6%).",
        f"- Median position error at most 2 mm: worst suite {position:.2f} mm.",
        f"- Median angle error at most 2 degrees: worst suite {angle:.2f} degrees.",
        f"- Latency: {seconds:.2f} s per node in batches of a scene's nodes (goal 0.25 s in "
        "a batch of 16 on 2 idle cores; see `make bench`).",
        "- What limits accuracy: the model's samples of one crop settle on several nearby "
        "fixed points of the learnt field, a few degrees apart (5 mm voxels, a small field "
        f"of {model_config.irreps_hidden}): worst median angle {raw_angle:.2f} degrees "
        "before refinement, "
        "mostly the tilt of the approach axis. The refinement on the bars (each bar's points, "
        "told apart by the model's pose, fitted with a line; z their normal, x their "
        "bisector; the position stays the model's) was accepted for "
        f"{100 * np.mean(refined) if refined else float('nan'):.0f}% of the poses; it is "
        f"refused when it would turn the pose by over {max_turn:.0f} degrees (a sample on "
        "the wrong bars) or a bar has too few points, and those poses keep the model's error.",
        "- The tying point: perception fits both bars' axes and finds each crossing's "
        "center to about 0.1 mm; the model's own tying point scatters by millimetres "
        f"(worst suite median {free_position:.2f} mm, `model, not anchored`). The pose is "
        "moved onto perception's center when the model's lies within "
        f"{1000 * (sampling.anchor_m or 0):.0f} mm of it, which held for "
        f"{100 * np.mean(anchored) if anchored else float('nan'):.0f}% of the poses; a "
        "model farther away keeps its own (it tied another node, or none).",
        f"- What limits speed: {sampling.n_steps + sampling.refine_steps} Langevin steps "
        f"({sampling.n_steps} annealed, {sampling.refine_steps} refining) of "
        f"{sampling.n_samples} samples per node over {sampling.views} turned views of the "
        f"crop, each reading the field at {len(model_config.keypoints_m)} gun keypoints "
        "over about 40 edges each; the scene encoder runs once per view.",
        "- What limits training: about 0.3 s per step of the node model on 2 cores "
        "(5 demonstrations x 16 noisy poses; 0.5 s for the first, larger model); this "
        "machine was shared by several jobs, so wall times are up to 2 to 5 times that.",
    ]


def write_report(results: list[SuiteResult], args: argparse.Namespace, planner) -> None:
    """Write the markdown report and the Fig. 9 plot into `args.out`."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    plot_fig9(results, out / FIGURE)
    plot_error_histogram(results, out / HISTOGRAM)
    crops = (
        "perception's crops (the whole pipeline: predetect, perceive, node model)"
        if args.crops == "perception"
        else f"ball crops around the true centers jittered by {args.jitter_mm:g} mm"
    )
    command = (
        f"rebartie eval poses --suite {args.suite} --count {args.count} --crops {args.crops}"
        + (f" --first {args.first}" if args.first else "")
        + f" --seed {args.seed}"
        + (f" --out {args.out}" if str(args.out) != "reports" else "")
    )
    lines = [
        "# Pose accuracy: the paper's Fig. 9",
        "",
        f"Regenerate with `{command}` (scene indices {args.first}-"
        f"{args.first + args.count - 1} of each suite). Node model on {crops}; "
        f"{planner.node.config.sampling.n_samples if args.samples is None else args.samples} "
        "Langevin samples per node. D_g = ||p1 - p2||^2 (cm^2) + 0.1 theta (rad); "
        "errors minimised over the quarter turns about the approach axis. "
        "Baselines: perception's node frame and the crop's PCA frame used as the pose.",
        "",
        *_summary_rows(results),
        "",
        "R_s (%) of the model against T_g:",
        "",
        *_threshold_rows(results),
        "",
        f"![Fig. 9]({FIGURE})",
        "",
        "Strict figures of the model over the found nodes (R_s at T_g = 1 with gamma = 0.1 "
        "counts a 30-degree error as a success; these do not). Confidence: the calibrated "
        "probability that a pose is within 5 mm and 10 degrees; flagged: `needs_review`, set "
        "by a confidence under the calibration's bound, a gun that collides or a partial node "
        "(in brackets: "
        "the review's own checks against perception's node frame and the sampler's evidence, "
        "the flag before the calibration). The calibration's held-out reliability and flag "
        f"figures: [calibration.md]({os.path.relpath(CALIBRATION_REPORT, out)}).",
        "",
        *_strict_rows(results),
        "",
        f"![error histogram]({HISTOGRAM})",
        "",
        "E_r in the table is the mean D_g over all evaluated poses; the plot's lower row "
        "is the mean D_g over the poses that succeed at each T_g (the paper's E_r curve "
        "is read as that: it stays under T_g by construction). Missed nodes count as "
        "failures in R_s.",
        "",
        *_context_rows(results, args),
        "",
        *_closing_rows(results, planner.node.config),
        "",
    ]
    (out / "poses.md").write_text("\n".join(lines))
