"""The Table II report of `rebartie eval perception`: Markdown and a PNG figure."""

from __future__ import annotations

import platform
from pathlib import Path

import numpy as np

from rebartie.perception.params import PerceptionParams
from rebartie.shared.scene.suites import SUITES

MAX_LISTED_FAILURES = 25
METHOD_NOTES = [
    "",
    "## Method (what differs from the paper)",
    "",
    "- Large flat surfaces (walls, floors, box faces: RANSAC planes whose inliers fill an "
    "area) are set aside before DBSCAN; every cluster holding a verified node is rebar, with "
    "T-prev too: the paper keeps the one cluster nearest T-prev, which drops further layers "
    "(they fall into clusters of their own), and keeping only the reference cluster's bar "
    "size dropped noisy layers (Test IX 98.1%). T-prev's z sets the side the frames face when "
    "it lies within 37 degrees of the normal the bars show; otherwise their curvature does.",
    "- The orthogonal filter (r_eps, R_res, P_res, random halves, masks M1 and M2) runs on a "
    "bar skeleton (voxels pulled onto the bars' center lines), with lengths in bar diameters "
    "(estimated from the scan, then from the fitted bars); all cross pairs of the two halves.",
    "- Each candidate (the paper's DBSCAN cluster mean, greedy seeds for what it leaves out, "
    "and crossings of bars already fitted) is checked by fitting both bars' cross-sections: "
    "the center is the midpoint of the two axes' common perpendicular; two round, touching "
    "bars with four arms explaining the points near the node make a node, three arms on "
    "bars of other nodes a `partial` one.",
    "- Order: the paper's keys in the PCA frame refined by the nodes' normals, z the up "
    "vector made normal to it; rows grouped within each layer.",
    "",
    "## Limits",
    "",
    "- Misses concentrate on thick bars (28-32 mm) at the tightest spacings (about 3.5 "
    "diameters), back-layer nodes hidden by the front layer, and heavy noise on thin bars.",
    "- The bar scale comes from the scan itself; a scan dominated by bar-like obstacles can "
    "mislead the first search (the second, at the fitted bars' size, repairs most of it).",
    "- Without T-prev the away-from-camera side comes from the bars' curvature.",
]


def suite_row(suite, paper_r_s: dict[str, float]) -> dict:
    """The figures of one suite, as the report's table shows them (percent, mm, ms)."""
    outcomes = suite.outcomes
    errors = np.concatenate([o.center_errors_m for o in outcomes] or [np.zeros(0)]) * 1000
    angles = np.degrees(np.concatenate([o.frame_errors_rad for o in outcomes] or [np.zeros(0)]))
    definition = SUITES[suite.name]
    return {
        "suite": suite.name,
        "paper_name": definition.paper_name,
        "nodes": definition.node_count,
        "scenes": len(outcomes),
        "r_s": 100 * np.mean([o.success for o in outcomes]),
        "paper_r_s": 100 * paper_r_s[suite.name] if suite.name in paper_r_s else None,
        "precision": np.mean([o.precision for o in outcomes]),
        "recall": sum(o.n_found for o in outcomes) / max(sum(o.n_truth for o in outcomes), 1),
        "order": 100 * np.mean([o.order_exact for o in outcomes]),
        "err_median": float(np.median(errors)) if len(errors) else float("nan"),
        "err_p95": float(np.percentile(errors, 95)) if len(errors) else float("nan"),
        "angle_median": float(np.median(angles)) if len(angles) else float("nan"),
        "time_median": float(np.median([o.time_ms for o in outcomes])),
        "time_p95": float(np.percentile([o.time_ms for o in outcomes], 95)),
        "travel_saved": _travel_saved(outcomes),
        "flagged": sum(o.flagged for o in outcomes),
    }


def _travel_saved(outcomes) -> float:
    """Percent of gun travel the serpentine order saves over the paper's, summed over scenes."""
    paper = sum(o.travel_paper_m for o in outcomes)
    return 100 * (paper - sum(o.travel_serpentine_m for o in outcomes)) / paper if paper else 0.0


def write_report(
    results, out_dir: Path, name: str, t_prev_line: str, params: PerceptionParams, command: str
) -> list[Path]:
    """Write `<name>.md` and `<name>.png` into `out_dir`; returns both paths."""
    from rebartie.perception.evaluation import PAPER_R_S

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = [suite_row(suite, PAPER_R_S) for suite in results]
    figure = out_dir / f"{name}.png"
    _figure(rows, figure)
    markdown = out_dir / f"{name}.md"
    markdown.write_text(_markdown(rows, results, t_prev_line, params, command, figure.name))
    return [markdown, figure]


def _markdown(rows, results, t_prev_line, params, command, figure_name) -> str:
    """The report's text."""
    lines = [
        "# Perception: node detection against the paper's Table II",
        "",
        f"Regenerate with `{command}` (deterministic: seeded scenes, seeded perception).",
        "",
        f"- T-prev source: {t_prev_line}.",
        "- A true node is found when a detected center lies within 1 cm of it "
        "(`rebartie.shared.metrics.match_nodes`); R_s is the mean over scenes of found / true.",
        "- Precision: found / detected; recall: found / true over all scenes; order: scenes "
        "whose nodes are all found, with no false node, in the ground-truth tying order.",
        "- Center error: distance of matched centers to the true centers (midpoint of the two "
        "bar axes); frame angle: node frame vs true tying pose, up to a quarter turn.",
        "- Time: `timings_ms.total` of `perceive` (loaded points to ordered crops) on "
        f"{platform.machine()} CPU, one process; the machine was shared, so times are noisy.",
        "",
        "| test | paper test | nodes | scenes | R_s | paper R_s | precision | recall | order "
        "| center err median / p95 (mm) | frame angle median (deg) | time median / p95 (ms) |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    lines += [_table_line(row) for row in rows]
    lines += ["", f"![R_s per test, ours and the paper's]({figure_name})", ""]
    lines += _summary_lines(rows, results, params)
    return "\n".join(lines) + "\n"


def _table_line(row: dict) -> str:
    """One Markdown table row."""
    paper = f"{row['paper_r_s']:.0f}%" if row["paper_r_s"] is not None else "-"
    return (
        f"| {row['suite']} | {row['paper_name']} | {row['nodes']} | {row['scenes']} "
        f"| {row['r_s']:.1f}% | {paper} | {row['precision']:.3f} | {row['recall']:.3f} "
        f"| {row['order']:.0f}% | {row['err_median']:.2f} / {row['err_p95']:.2f} "
        f"| {row['angle_median']:.2f} | {row['time_median']:.0f} / {row['time_p95']:.0f} |"
    )


def _summary_lines(rows, results, params: PerceptionParams) -> list[str]:
    """Overall figures, the serpentine saving, the failures and the parameters."""
    outcomes = [o for suite in results for o in suite.outcomes]
    failures = [o for o in outcomes if o.n_found < o.n_truth or o.n_detected > o.n_found]
    travel = _travel_saved(outcomes)
    lines = [
        "## Summary",
        "",
        f"- Scenes: {len(outcomes)}; mean R_s {100 * np.mean([o.success for o in outcomes]):.2f}%; "
        f"lowest test R_s {min(r['r_s'] for r in rows):.1f}%.",
        f"- Nodes: {sum(o.n_truth for o in outcomes)} true, "
        f"{sum(o.n_detected for o in outcomes)} detected, "
        f"{sum(o.n_found for o in outcomes)} found; "
        f"{sum(o.flagged for o in outcomes)} detected nodes carry a quality flag.",
        f"- T-prev missed the mesh (near no cluster holding a verified node, so every such "
        f"cluster was taken) in {sum(o.t_prev_missed for o in outcomes)} of {len(outcomes)} "
        f"scenes; getting T-prev took {np.median([o.t_prev_ms for o in outcomes]):.0f} ms "
        "per scene (median), not counted in the perception time.",
        f"- Serpentine order (every other row reversed) saves {travel:.1f}% of the gun travel "
        "between nodes against the paper's order, over all scenes.",
        "",
        "## Scenes with a missed or false node",
        "",
    ]
    if not failures:
        lines.append("None.")
    for outcome in failures[:MAX_LISTED_FAILURES]:
        lines.append(
            f"- {outcome.name}: found {outcome.n_found}/{outcome.n_truth}, "
            f"{outcome.n_detected - outcome.n_found} false"
        )
    if len(failures) > MAX_LISTED_FAILURES:
        lines.append(f"- ... and {len(failures) - MAX_LISTED_FAILURES} more")
    lines += METHOD_NOTES
    changed = {k: v for k, v in params.to_dict().items() if v != PerceptionParams().to_dict()[k]}
    lines += [
        "",
        "## Parameters",
        "",
        f"`PerceptionParams()` defaults{': ' + str(changed) if changed else ''}.",
    ]
    return lines


def _figure(rows: list[dict], path: Path) -> None:
    """Bar chart of R_s per test (ours beside the paper's) and time per scene."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [row["suite"].replace("test-", "T") for row in rows]
    x = np.arange(len(rows))
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    top.bar(x - 0.2, [row["r_s"] for row in rows], 0.4, label="rebartie")
    top.bar(x + 0.2, [row["paper_r_s"] or 0 for row in rows], 0.4, label="paper (Table II)")
    top.axhline(99, color="grey", linestyle="--", linewidth=0.8)
    top.set_ylim(70, 101)
    top.set_ylabel("node detection R_s (%)")
    top.legend(loc="lower left")
    bottom.bar(x, [row["time_median"] for row in rows], 0.5, color="tab:green")
    bottom.set_ylabel("perception time per scene (ms)")
    bottom.set_xticks(x, names)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
