"""The analysis as a markdown report laid out like the paper's section 3 (Table 1 and the text)."""

from __future__ import annotations

import math

from service.core.analysis.analysis import AnalysisResult
from service.core.analysis.items import ITEMS, LEVELS3, LEVELS5

__all__ = ["render_markdown"]


def _fmt(value: float | None, digits: int = 2) -> str:
    if value is None or not math.isfinite(value):
        return "n/a"
    return f"{value:.{digits}f}"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def render_markdown(result: AnalysisResult) -> str:
    """Render ``result`` as markdown: counts, split-half reliability, the correlation table
    (paper Table 1 layout), variance explained and loadings, label distributions per dataset
    (five and three levels), exclusions and warnings."""
    names = [name.capitalize() for name in ITEMS]
    out: list[str] = ["# Perception analysis", ""]
    out.append(
        f"{result.n_gaits} gaits, {result.n_participants} participants, "
        f"{result.n_ratings} ratings; score weights: {result.weights_mode}."
    )
    out += ["", "## Split-half reliability", ""]
    split = result.split_half
    if split is None:
        out.append("Not available (fewer than two participants).")
    else:
        out.append(
            f"Average error between the halves' means, in % of the 4-point range: "
            f"{_fmt(split.single_split_error_percent)} % for one split (the paper's figure; "
            f"paper: 7.09 %); {_fmt(split.error_percent)} % ± {_fmt(split.error_percent_sd)} "
            f"(mean ± sd) over {split.n_splits} seeded splits (seed {split.seed})."
        )
        out.append("")
        out += _table(
            ["", *names],
            [
                ["Error (%)", *(_fmt(v) for v in split.error_percent_per_item)],
                ["Half correlation", *(_fmt(v) for v in split.half_correlation)],
                ["Spearman-Brown", *(_fmt(v) for v in split.spearman_brown)],
            ],
        )
    out += ["", "## Correlation between dominance adjectives", ""]
    out += _table(
        ["", *names],
        [
            [names[i], *(_fmt(result.correlations[i, j]) for j in range(len(ITEMS)))]
            for i in range(len(ITEMS))
        ],
    )
    out += ["", "## Principal components of the per-gait means", ""]
    ratios = result.pca.explained_variance_ratio
    out.append(
        f"The first component explains {_fmt(100 * ratios[0])} % of the variance (paper: 93.78 %)."
    )
    out.append("")
    out += _table(
        ["Component", "Variance explained (%)", *names],
        [
            [
                f"PC{k + 1}",
                _fmt(100 * ratios[k]),
                *(_fmt(v) for v in result.pca.components[k]),
            ]
            for k in range(len(ITEMS))
        ],
    )
    out.append("")
    out.append(
        "Score weights used: "
        + ", ".join(f"{n} {w:+.2f}" for n, w in zip(ITEMS, result.weights, strict=True))
        + " (paper: dominant +0.43, confident +0.54, submissive -0.44, withdrawn -0.57)."
    )
    out += ["", "## Dominance labels per dataset", ""]
    distribution = result.label_distribution()
    out += _table(
        ["Dataset", "Gaits", *LEVELS5, *(f"{lvl} (3)" for lvl in LEVELS3)],
        [
            [
                dataset,
                str(sum(counts["level5"].values())),
                *(str(counts["level5"][lvl]) for lvl in LEVELS5),
                *(str(counts["level3"][lvl]) for lvl in LEVELS3),
            ]
            for dataset, counts in distribution.items()
        ],
    )
    report = result.exclusions
    out += ["", "## Exclusions", ""]
    out.append(
        "Counts are item ratings: every trial gives four, one per adjective, so a trial "
        "removed whole counts 4."
    )
    out.append("")
    out += _table(
        ["Reason", "Participants", "Item ratings"],
        [
            ["Attention-check trials (never analysed)", "-", str(report.answers_attention_check)],
            ["Failed attention check", str(report.participants_failed_attention), ""],
            ["Straight-lining", str(report.participants_straight_lining), ""],
            ["Too fast (participant)", str(report.participants_too_fast), ""],
            ["Ratings of excluded participants", "", str(report.answers_of_excluded_participants)],
            ["Too fast (single trials)", "", str(report.answers_too_fast)],
            ["Total", str(report.participants_excluded), str(report.answers_excluded)],
        ],
    )
    if result.excluded_gaits:
        out += [
            "",
            f"Gaits left out ({len(result.excluded_gaits)}): "
            + ", ".join(result.excluded_gaits)
            + ".",
        ]
    if result.warnings:
        out += ["", "## Warnings", ""]
        out += [f"- {w}" for w in result.warnings]
    return "\n".join(out) + "\n"
