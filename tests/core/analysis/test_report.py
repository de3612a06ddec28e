"""The markdown report carries the paper's tables with the analysis' own numbers."""

from __future__ import annotations

from service.core.analysis import ITEMS, ExclusionRules, analyze, ratings_from_rows, render_markdown
from tests.core.analysis.synthetic_ratings import latent_table


def test_report_has_the_papers_tables_with_our_numbers() -> None:
    table, _ = latent_table(n_participants=300, seed=3)
    result = analyze(table, splits=10, seed=1)
    text = render_markdown(result)
    lines = text.splitlines()
    header = "|  | Submissive | Withdrawn | Dominant | Confident |"
    start = lines.index("## Correlation between dominance adjectives") + 2
    assert lines[start] == header
    for i, name in enumerate(ITEMS):
        cells = [c.strip() for c in lines[start + 2 + i].strip("|").split("|")]
        assert cells[0] == name.capitalize()
        assert cells[1:] == [f"{result.correlations[i, j]:.2f}" for j in range(4)]
    assert f"{100 * result.pca.explained_variance_ratio[0]:.2f} % of the variance" in text
    split = result.split_half
    assert split is not None
    assert f"{split.single_split_error_percent:.2f} % for one split" in text
    for dataset, counts in result.label_distribution().items():
        row = next(line for line in lines if line.startswith(f"| {dataset} |"))
        assert row.split("|")[2].strip() == str(sum(counts["level5"].values()))
    assert "## Exclusions" in text and "## Warnings" not in text


def test_report_lists_warnings_and_missing_split_half() -> None:
    rows = []
    for gait, values in (("g1", (1, 2, 5, 4)), ("g2", (4, 4, 2, 1)), ("g3", (2, 3, 3, 3))):
        rows += [
            {"participant_id": "solo", "gait_id": gait, "dataset": "d", "item": item, "rating": v}
            for item, v in zip(ITEMS, values, strict=True)
        ]
    text = render_markdown(analyze(ratings_from_rows(rows), rules=ExclusionRules.none()))
    assert "Not available (fewer than two participants)." in text
    assert "## Warnings" in text and "at least 2 participants; got 1" in text
