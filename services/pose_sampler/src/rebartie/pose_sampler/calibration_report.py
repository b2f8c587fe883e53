"""The calibration report: `calibration.md` and its reliability diagram `reliability.png`."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from rebartie.pose_sampler.calibration import (
    CLEAN_SUITES,
    FOLDS,
    GOAL_CLEAN_FLAGGED,
    GOAL_WRONG_UNFLAGGED,
    REALISM_SUITES,
    STRICT_DEG,
    NodeRecord,
    Reliability,
    calibrate_command,
    flag_figures,
    flagged_after,
    outcomes,
    plot_reliability,
    reliability,
)
from rebartie.pose_sampler.confidence import ConfidenceCalibration
from rebartie.shared import metrics

DIAGRAM = "reliability.png"
GROUPS = {"clean (Table I: test-2/5/8)": CLEAN_SUITES, "realism (real-*)": REALISM_SUITES}


def _probabilities(calibration: ConfidenceCalibration, records: list[NodeRecord]) -> np.ndarray:
    return np.array([calibration.probability(r.features) for r in records])


def _in(records: list[NodeRecord], suites) -> list[NodeRecord]:
    return [r for r in records if r.suite in suites]


def _reliability_rows(curve: Reliability) -> list[str]:
    """Markdown rows: per confidence bin its count, mean prediction and observed success."""
    rows = ["| confidence | poses | mean predicted | observed within 5 mm, 10 deg |",
            "| --- | ---: | ---: | ---: |"]  # fmt: skip
    for low, high, count, predicted, observed in zip(
        curve.edges[:-1], curve.edges[1:], curve.counts, curve.predicted, curve.observed,
        strict=True,
    ):  # fmt: skip
        if count:
            rows.append(f"| {low:.1f}-{high:.1f} | {count} | {predicted:.3f} | {observed:.3f} |")
    return rows


def _score_rows(calibration, held_out: list[NodeRecord]) -> list[str]:
    """Markdown rows: ECE and Brier of the calibrated confidence and of the old one (the
    fraction of agreeing samples), over all held-out poses and per group."""
    rows = ["| held-out poses | poses | right | ECE | Brier | old confidence ECE | old Brier |",
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]  # fmt: skip
    groups = {"all": held_out, **{name: _in(held_out, s) for name, s in GROUPS.items()}}
    for name, group in groups.items():
        if not group:
            continue
        right = outcomes(group)
        new = reliability(_probabilities(calibration, group), right)
        old = reliability([r.features["agreement"] for r in group], right)
        rows.append(
            f"| {name} | {len(group)} | {right.mean():.1%} | {new.ece:.3f} | {new.brier:.3f} "
            f"| {old.ece:.3f} | {old.brier:.3f} |"
        )
    return rows


def _flag_rows(calibration, records_by_split: dict[str, list[NodeRecord]]) -> list[str]:
    """Markdown rows per split and suite group: flagged and wrong-unflagged shares of the
    nodes, before (the review's checks) and after (the calibrated review)."""
    rows = ["| scenes | suites | poses | wrong | flagged before | flagged after "
            "| wrong, unflagged before | wrong, unflagged after |",
            "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |"]  # fmt: skip
    for split, records in records_by_split.items():
        for name, suites in GROUPS.items():
            group = _in(records, suites)
            if not group:
                continue
            before = flag_figures(group, np.array([bool(r.checks) for r in group]))
            after_flags = flagged_after(group, _probabilities(calibration, group),
                                        calibration.review_below)  # fmt: skip
            after = flag_figures(group, after_flags)
            wrong = int(len(group) - outcomes(group).sum())
            rows.append(
                f"| {split} | {name} | {len(group)} | {wrong} | {before[0]:.1%} | "
                f"{after[0]:.1%} | {before[1]:.2%} | {after[1]:.2%} |"
            )
    return rows


def _suite_rows(calibration, held_out: list[NodeRecord]) -> list[str]:
    """Markdown rows per suite of the held-out scenes: mean confidence against success,
    flagged and wrong-unflagged counts after the calibrated review."""
    rows = ["| suite | poses | mean confidence | observed right | flagged | wrong | "
            "wrong, unflagged |", "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]  # fmt: skip
    for suite in (*CLEAN_SUITES, *REALISM_SUITES):
        group = _in(held_out, (suite,))
        if not group:
            continue
        p, right = _probabilities(calibration, group), outcomes(group).astype(bool)
        flagged = flagged_after(group, p, calibration.review_below)
        rows.append(
            f"| {suite} | {len(group)} | {p.mean():.3f} | {right.mean():.3f} | "
            f"{int(flagged.sum())} | {int((~right).sum())} | {int((~right & ~flagged).sum())} |"
        )
    return rows


def wrong_pose_causes(record: NodeRecord) -> tuple[str, ...]:
    """Where a wrong pose's error comes from: its position is perception's node center
    and that is off (`center`), or the sampler's (`position`); its angle is off with
    perception's frame as far off (`frame`), or with the frame within the bound
    (`angle`: the sampler or its review turned it away). Empty for a right pose or a
    record without perception's errors."""
    if record.right or np.isnan(record.center_mm):
        return ()
    causes = []
    if record.position_mm > metrics.STRICT_MM:
        at_center = abs(record.position_mm - record.center_mm) < 0.5
        causes.append(
            "center" if at_center and record.center_mm > metrics.STRICT_MM else "position"
        )
    if record.angle_deg > STRICT_DEG:
        causes.append("frame" if record.frame_deg > STRICT_DEG else "angle")
    return tuple(causes)


CAUSES = {
    "center": "position: perception's center off",
    "position": "position: the sampler's",
    "frame": "angle: perception's frame off too",
    "angle": "angle: the sampler's (frame right)",
}


def _cause_rows(held_out: list[NodeRecord]) -> list[str]:
    """Markdown rows per suite of the held-out scenes: wrong poses by where their error
    comes from (`wrong_pose_causes`; a pose off in both position and angle counts in
    both), and perception's center error (median / p90 mm) at every found node."""
    rows = ["| suite | poses | wrong | " + " | ".join(CAUSES.values())
            + " | center error median / p90 (mm) |",
            "| --- | ---: | ---: | " + "---: | " * len(CAUSES) + "---: |"]  # fmt: skip
    for suite in (*CLEAN_SUITES, *REALISM_SUITES):
        group = [r for r in _in(held_out, (suite,)) if not np.isnan(r.center_mm)]
        if not group:
            continue
        counts = {cause: 0 for cause in CAUSES}
        for record in group:
            for cause in wrong_pose_causes(record):
                counts[cause] += 1
        wrong = int(len(group) - outcomes(group).sum())
        center = np.array([r.center_mm for r in group])
        rows.append(
            f"| {suite} | {len(group)} | {wrong} | "
            + " | ".join(str(counts[c]) for c in CAUSES)
            + f" | {np.median(center):.1f} / {np.percentile(center, 90):.1f} |"
        )
    return rows


def _model_rows(calibration: ConfidenceCalibration) -> list[str]:
    """Markdown rows: each feature's coefficient per standard deviation, its mean and sd."""
    rows = ["| feature | coefficient (per sd) | training mean | training sd |",
            "| --- | ---: | ---: | ---: |"]  # fmt: skip
    for name, coef, mean, scale in zip(
        calibration.features, calibration.coef, calibration.mean, calibration.scale, strict=True
    ):
        rows.append(f"| {name} | {coef:+.3f} | {mean:.3f} | {scale:.3f} |")
    rows.append(f"| (intercept) | {calibration.intercept:+.3f} | | |")
    return rows


def write_calibration_report(
    calibration: ConfidenceCalibration,
    train: list[NodeRecord],
    held_out: list[NodeRecord],
    args: argparse.Namespace,
) -> None:
    """Write `calibration.md` and `reliability.png` into `args.out`."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    right = outcomes(held_out)
    curves = {name: reliability(_probabilities(calibration, _in(held_out, suites)),
                                outcomes(_in(held_out, suites)))
              for name, suites in GROUPS.items() if _in(held_out, suites)}  # fmt: skip
    curves["old confidence (agreeing samples), all"] = reliability(
        [r.features["agreement"] for r in held_out], right
    )
    plot_reliability(curves, out / DIAGRAM)
    pooled = reliability(_probabilities(calibration, held_out), right)
    fit, test = calibration.fitted_on.get("scenes", "?"), args.held_out
    lines = [
        "# Pose confidence: a calibrated probability of strict success",
        "",
        f"Regenerate with `{calibrate_command(args)}` (writes the sampler's "
        "`confidence_calibration.json` and this report; per-scene records are cached in "
        f"`{args.cache}`: they hold what perception and the node model gave, so clear it when "
        "either changes). The whole pipeline (predetect, perceive, node model) runs on scenes "
        f"{fit} of every suite to fit, and on scenes {test.start}-{test.stop - 1} to report: "
        "every figure below is held out unless it says training. A pose is right when it "
        "is within 5 mm and 10 degrees of the truth (`metrics.STRICT_MM`, `STRICT_DEG`).",
        "",
        "`confidence` is a logistic regression over the pose's run-time evidence (standardised "
        "features; a negative coefficient lowers the confidence as the feature grows). "
        f"{calibration.fitted_on.get('poses')} training poses, "
        f"{calibration.fitted_on.get('wrong')} of them wrong.",
        "",
        *_model_rows(calibration),
        "",
        "## Reliability (held out)",
        "",
        f"All held-out poses pooled: ECE {pooled.ece:.3f}, Brier {pooled.brier:.3f}.",
        "",
        *_reliability_rows(pooled),
        "",
        *_score_rows(calibration, held_out),
        "",
        f"![reliability diagram]({DIAGRAM})",
        "",
        "## Review flags",
        "",
        f"`needs_review` is set when the confidence is below {calibration.review_below:.3f} "
        "(chosen on the training scenes alone: the smallest bound at which wrong poses "
        f"without the flag are at most {GOAL_WRONG_UNFLAGGED:.1%} of the realism suites' "
        f"training nodes, judged on out-of-fold probabilities ({FOLDS} folds by scene "
        "index: a fit is surer of the poses it was fitted on), the gun "
        "collides or the node is partial (one arm hidden); its reasons are the low "
        "confidence and the review's own checks, which enter the confidence as a feature "
        "(`review_checks`) rather than flag on their own. "
        "Before: the review's checks alone set the flag. Goals: wrong and unflagged "
        f"<= {GOAL_WRONG_UNFLAGGED:.1%} of the nodes over the realism suites, flagged "
        f"<= {GOAL_CLEAN_FLAGGED:.0%} on clean scans.",
        "",
        *_flag_rows(calibration, {"held out": held_out, "training": train}),
        "",
        "Per suite, held out:",
        "",
        *_suite_rows(calibration, held_out),
        "",
        "## Where the wrong poses come from (held out)",
        "",
        "A pose's tying point is perception's node center (anchored) and its frame is "
        "checked against perception's node frame, so a wrong pose is either perception's "
        f"error carried over or the sampler's. Position: off by over {metrics.STRICT_MM:g} mm "
        "with the pose at perception's center, itself that far from the true center, or "
        f"not. Angle: off by over {STRICT_DEG:g} deg with perception's frame as far off, "
        "or with the frame within it. A pose off in both counts in both.",
        "",
        *_cause_rows(held_out),
        "",
    ]
    (out / "calibration.md").write_text("\n".join(lines))
