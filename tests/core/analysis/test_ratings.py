"""Reading responses (long and wide rows, CSV files) into a RatingsTable, and the errors."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from service.core.analysis import (
    ITEMS,
    RatingsError,
    RatingsTable,
    ratings_from_rows,
    read_responses_csv,
)

WIDE = [
    {"participant_id": "p2", "gait_id": "g1", "dataset": "CMU",
     "submissive": "1", "withdrawn": "2", "dominant": "5", "confident": "4"},
    {"participant_id": "p1", "gait_id": "g1", "dataset": "CMU",
     "submissive": "2", "withdrawn": "2", "dominant": "4", "confident": "5"},
    {"participant_id": "p1", "gait_id": "g0", "dataset": "BML",
     "submissive": "3", "withdrawn": "", "dominant": "3", "confident": "1"},
]  # fmt: skip


def long_rows(wide: list[dict[str, str]]) -> list[dict[str, str]]:
    rows = []
    for row in wide:
        for item in ITEMS:
            if row[item]:
                rows.append(
                    {
                        "participant_id": row["participant_id"],
                        "gait_id": row["gait_id"],
                        "dataset": row["dataset"],
                        "item": item,
                        "rating": row[item],
                    }
                )
    return rows


def as_set(table: RatingsTable) -> set[tuple[str, str, str, int]]:
    return {
        (table.participant_ids[p], table.gait_ids[g], ITEMS[i], int(r))
        for p, g, i, r in zip(table.participant, table.gait, table.item, table.rating, strict=True)
    }


def write_csv(path: Path, rows: list[dict[str, object]]) -> Path:
    with path.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return path


def test_wide_and_long_forms_give_the_same_answers() -> None:
    wide = ratings_from_rows(WIDE)
    long = ratings_from_rows(long_rows(WIDE))
    assert as_set(wide) == as_set(long)
    assert wide.n_answers == 11  # 3 trials x 4 items, one empty cell
    assert ("p1", "g0", "confident", 1) in as_set(wide)
    assert not any(a[:3] == ("p1", "g0", "withdrawn") for a in as_set(wide))


def test_codes_are_in_sorted_id_order_whatever_the_row_order() -> None:
    forward = ratings_from_rows(long_rows(WIDE))
    backward = ratings_from_rows(list(reversed(long_rows(WIDE))))
    assert forward.participant_ids == backward.participant_ids == ("p1", "p2")
    assert forward.gait_ids == backward.gait_ids == ("g0", "g1")
    assert forward.gait_datasets == ("BML", "CMU")
    assert as_set(forward) == as_set(backward)


def test_numbers_and_integral_floats_are_accepted_from_mappings() -> None:
    rows = [
        {"participant_id": 7, "gait_id": "g", "dataset": "d", "item": "dominant", "rating": 4},
        {"participant_id": 7, "gait_id": "g", "dataset": "d", "item": "confident", "rating": 5.0},
        {"participant_id": 8, "gait_id": "g", "dataset": "d", "item": " Withdrawn ", "rating": "2"},
    ]
    table = ratings_from_rows(rows)
    assert table.participant_ids == ("7", "8")
    assert as_set(table) == {
        ("7", "g", "dominant", 4),
        ("7", "g", "confident", 5),
        ("8", "g", "withdrawn", 2),
    }


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"item": "bossy"}, "row 2: column 'item' is 'bossy'; expected one of submissive"),
        ({"rating": "6"}, "row 2: column 'rating' is '6', out of range; expected an integer 1..5"),
        ({"rating": 0}, "row 2: column 'rating' is 0, out of range"),
        ({"rating": "3.5"}, "row 2: column 'rating' is '3.5', not an integer"),
        ({"rating": True}, "row 2: column 'rating' is True; expected an integer 1..5"),
        ({"rating": "abc"}, "row 2: column 'rating' is 'abc'; expected an integer 1..5"),
        ({"rating": ""}, "row 2: column 'rating' is ''; expected an integer 1..5"),
        ({"participant_id": " "}, "row 2: column 'participant_id' is empty"),
        ({"dataset": "ICT"}, "row 2: gait 'g1' is in dataset 'ICT' here but in 'CMU' elsewhere"),
    ],
)
def test_bad_values_name_the_row_column_and_value(change: dict[str, object], message: str) -> None:
    rows: list[dict[str, object]] = [dict(r) for r in long_rows(WIDE)]
    rows[1].update(change)
    with pytest.raises(RatingsError) as caught:
        ratings_from_rows(rows)
    assert message in str(caught.value)


def test_missing_columns_are_named() -> None:
    rows = [{"participant_id": "p", "gait_id": "g", "item": "dominant", "rating": 3}]
    with pytest.raises(RatingsError, match="missing column\\(s\\) dataset for the long form"):
        ratings_from_rows(rows)
    with pytest.raises(RatingsError, match="neither the long form"):
        ratings_from_rows([{"participant_id": "p", "gait_id": "g", "dataset": "d"}])


def test_no_rows_give_an_empty_table() -> None:
    table = ratings_from_rows([])
    assert table.n_answers == 0 and table.n_gaits == 0


def test_optional_columns_of_the_export_are_read() -> None:
    base = {"participant_id": "p", "gait_id": "g", "dataset": "d", "trial_id": 3,
            "platform": "mturk", "worker_id": "W"}  # fmt: skip
    rows = [
        {**base, "item": "dominant", "rating": 4, "is_attention_check": False,
         "attention_passed": None, "watched_ms": 2500, "answered_at": "2026-12-12T10:00:00Z"},
        {**base, "item": "confident", "rating": 4, "is_attention_check": "true",
         "attention_passed": "false", "watched_ms": "", "answered_at": "2026-12-12T10:00:01"},
    ]  # fmt: skip
    table = ratings_from_rows(rows)
    order = np.argsort(table.item)  # dominant (2) before confident (3)
    assert table.is_attention_check is not None and table.attention_passed is not None
    assert table.watched_ms is not None and table.answered_at is not None
    assert table.is_attention_check[order].tolist() == [False, True]
    assert table.attention_passed[order].tolist() == [-1, 0]
    assert table.watched_ms[order][0] == 2500.0 and np.isnan(table.watched_ms[order][1])
    # 2026-12-12T10:00:00Z: 56 years since 1970 with 14 leap days (20454 days) + 345 days of
    # 2026 = 20799 days * 86400 s + 10 h = 1797069600; the naive time is read as UTC, 1 s later.
    assert table.answered_at[order].tolist() == [1797069600.0, 1797069601.0]


def test_bad_optional_values_are_named() -> None:
    row = {"participant_id": "p", "gait_id": "g", "dataset": "d", "item": "dominant", "rating": 3}
    with pytest.raises(RatingsError, match="row 1: column 'watched_ms' is 'soon'"):
        ratings_from_rows([{**row, "watched_ms": "soon"}])
    with pytest.raises(RatingsError, match="row 1: column 'watched_ms' is -5"):
        ratings_from_rows([{**row, "watched_ms": -5}])
    with pytest.raises(RatingsError, match="row 1: column 'attention_passed' is 'maybe'"):
        ratings_from_rows([{**row, "attention_passed": "maybe"}])
    with pytest.raises(RatingsError, match="row 1: column 'answered_at' is 'yesterday'"):
        ratings_from_rows([{**row, "answered_at": "yesterday"}])


def test_csv_long_and_wide_files(tmp_path: Path) -> None:
    long_file = write_csv(tmp_path / "long.csv", list(long_rows(WIDE)))
    wide_file = write_csv(tmp_path / "wide.csv", list(WIDE))
    assert as_set(read_responses_csv(long_file)) == as_set(ratings_from_rows(WIDE))
    assert as_set(read_responses_csv(wide_file)) == as_set(ratings_from_rows(WIDE))


def test_csv_errors_name_the_file_and_line(tmp_path: Path) -> None:
    rows: list[dict[str, object]] = [dict(r) for r in long_rows(WIDE)]
    rows[4]["rating"] = "9"
    path = write_csv(tmp_path / "bad.csv", rows)
    with pytest.raises(RatingsError, match=r"bad\.csv, line 6: column 'rating' is '9'"):
        read_responses_csv(path)
    short = tmp_path / "short.csv"
    short.write_text("participant_id,gait_id,dataset,item,rating\np,g,d,dominant\n")
    with pytest.raises(RatingsError, match="line 2: 4 fields; the header has 5"):
        read_responses_csv(short)
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    with pytest.raises(RatingsError, match="the file is empty"):
        read_responses_csv(empty)


def test_csv_with_bom_blank_lines_and_extra_columns(tmp_path: Path) -> None:
    path = tmp_path / "bom.csv"
    path.write_text(
        "\ufeffparticipant_id,gait_id,dataset,item,rating,platform\n"
        "p,g,d,dominant,5,direct\n\n"
        "p,g,d,submissive,1,direct\n",
        encoding="utf-8",
    )
    table = read_responses_csv(path)
    assert as_set(table) == {("p", "g", "dominant", 5), ("p", "g", "submissive", 1)}


def test_table_validates_arrays() -> None:
    with pytest.raises(RatingsError, match=r"rating\[1\] is 6; expected an integer 1\.\.5"):
        RatingsTable(
            participant=[0, 0], gait=[0, 0], item=[0, 1], rating=[3, 6],
            participant_ids=("p",), gait_ids=("g",), gait_datasets=("d",),
        )  # fmt: skip
    with pytest.raises(RatingsError, match=r"gait\[0\] is 1; expected a code in 0\.\.0"):
        RatingsTable(
            participant=[0], gait=[1], item=[0], rating=[3],
            participant_ids=("p",), gait_ids=("g",), gait_datasets=("d",),
        )  # fmt: skip
    with pytest.raises(RatingsError, match="gait has 2 entries but participant has 1"):
        RatingsTable(
            participant=[0], gait=[0, 0], item=[0], rating=[3],
            participant_ids=("p",), gait_ids=("g",), gait_datasets=("d",),
        )  # fmt: skip


def test_large_input_spans_several_chunks() -> None:
    rng = np.random.default_rng(3)
    n = 70_000  # more than two chunks of 32,768 rows
    participants = rng.integers(0, 500, n)
    gaits = rng.integers(0, 40, n)
    items = rng.integers(0, 4, n)
    ratings = rng.integers(1, 6, n)
    rows = (
        {"participant_id": f"p{p}", "gait_id": f"g{g}", "dataset": f"d{g % 3}",
         "item": ITEMS[i], "rating": int(r)}
        for p, g, i, r in zip(participants, gaits, items, ratings, strict=True)
    )  # fmt: skip
    table = ratings_from_rows(rows)
    assert table.n_answers == n
    # Every row kept its values: compare sums per item against the generator's.
    for code in range(4):
        assert table.rating[table.item == code].astype(int).sum() == ratings[items == code].sum()
    assert sorted(table.gait_ids) == list(table.gait_ids)
    assert dict(zip(table.gait_ids, table.gait_datasets, strict=True))["g5"] == "d2"


def test_csv_line_numbers_past_the_first_chunk_and_after_quoted_newlines(tmp_path: Path) -> None:
    header = "participant_id,gait_id,dataset,item,rating,worker_id\n"
    good = "p,g,d,dominant,3,W\n"
    # Line 2 holds a record whose quoted worker_id spans two lines (2 and 3).
    text = header + 'p,g,d,submissive,2,"two\nlines"\n' + good * 39_996 + "p,g,d,dominant,7,W\n"
    path = tmp_path / "long.csv"
    path.write_text(text)
    # 1 header + 2 lines of the quoted record + 39,996 good lines = 39,999 lines before the bad.
    with pytest.raises(RatingsError, match=r"long\.csv, line 40000: column 'rating' is '7'"):
        read_responses_csv(path)
    path.write_text(text.replace("dominant,7", "dominant,5"))
    table = read_responses_csv(path)
    assert table.n_answers == 39_998


def test_wide_form_with_attention_columns() -> None:
    rows = [
        dict(WIDE[0], is_attention_check="false", attention_passed="", watched_ms="3000"),
        dict(WIDE[2], is_attention_check="true", attention_passed="0", watched_ms=""),
    ]
    table = ratings_from_rows(rows)
    assert table.is_attention_check is not None and table.attention_passed is not None
    assert table.watched_ms is not None
    checks = table.is_attention_check
    assert int(checks.sum()) == 3  # the second trial's three answered items
    assert set(table.attention_passed[checks].tolist()) == {0}
    assert np.isnan(table.watched_ms[checks]).all()
    assert (table.watched_ms[~checks] == 3000.0).all()


def test_ids_neutralised_by_the_exports_are_restored(tmp_path: Path) -> None:
    from service.csv_safety import neutralise

    ids = ["-walk", "=SUM(A1)", "+1", "@me", "plain", "'quoted"]
    path = tmp_path / "export.csv"
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["participant_id", "gait_id", "dataset", "item", "rating"])
        for k, name in enumerate(ids):
            writer.writerow([neutralise(f"p{k}"), neutralise(name), neutralise("-set"),
                             "dominant", 3])  # fmt: skip
    table = read_responses_csv(path)
    assert sorted(table.gait_ids) == sorted(ids)
    assert set(table.gait_datasets) == {"-set"}
    # Through mappings (the database path) nothing is rewritten.
    rows = [{"participant_id": "p", "gait_id": "'=x", "dataset": "d", "item": "dominant",
             "rating": 3}]  # fmt: skip
    assert ratings_from_rows(rows).gait_ids == ("'=x",)
