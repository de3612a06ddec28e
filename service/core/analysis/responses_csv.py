"""Reading a responses CSV (INTERFACES.md, "Responses CSV": long or wide form) into a table."""

from __future__ import annotations

import csv
from itertools import islice
from pathlib import Path

from service.core.analysis.ratings import (
    CHUNK_ROWS,
    RatingsError,
    RatingsTable,
    RowsReader,
    paused_gc,
)

__all__ = ["read_responses_csv", "unneutralise"]


# The project's CSV writers put an apostrophe before text cells that start like a spreadsheet
# formula (INTERFACES.md, "Files"); ids read back from an export are restored to match the
# database (an id that itself starts with an apostrophe and one of these is ambiguous either way).
FORMULA_PREFIXES = ("=", "+", "-", "@", "\t", "\r")


def unneutralise(text: str) -> str:
    """Undo the exports' formula neutralisation: ``'=x`` -> ``=x``; other text is unchanged."""
    return text[1:] if text[:1] == "'" and text[1:2] in FORMULA_PREFIXES else text


def _line(chunk: list[list[str]], first_line: int, index: int) -> int:
    """The file line where record ``index`` of a chunk starts (only computed for messages):
    each earlier record took one line plus one per newline inside its quoted fields."""
    return first_line + sum(1 + sum(f.count("\n") for f in record) for record in chunk[:index])


def read_responses_csv(path: str | Path) -> RatingsTable:
    """Read a responses CSV file in the long or the wide form.

    Parameters
    ----------
    path : str or Path
        A UTF-8 CSV with a header row (a leading byte-order mark is accepted). Long form:
        ``participant_id,gait_id,dataset,item,rating`` and optionally the other columns of the
        responses export; wide form: ``participant_id,gait_id,dataset,submissive,withdrawn,
        dominant,confident``.

    Returns
    -------
    RatingsTable
        Ids that the exports neutralised as spreadsheet text (``'=...``, ``'-...``) are read
        back as written in the database.

    Raises
    ------
    RatingsError
        Naming the file, line and column of the first bad value, or the missing columns.
    FileNotFoundError
        When the file does not exist.

    Notes
    -----
    The file is read in chunks of records, transposed into columns (``zip``) and coded at once,
    so memory stays near the size of the arrays (a few bytes per answer) rather than one Python
    object per cell of the whole file, and no Python loop runs per cell.
    """
    path = Path(path)
    with paused_gc(), path.open(newline="", encoding="utf-8-sig") as handle:
        records = csv.reader(handle)
        header = next(records, None)
        if header is None:
            raise RatingsError(f"{path}: the file is empty; expected a header row")
        names = [h.strip() for h in header]
        reader = RowsReader(names, str(path), restore_text=unneutralise)
        positions = {name: names.index(name) for name in reader.columns}
        width = len(names)
        while True:
            first_line = records.line_num + 1
            chunk = list(islice(records, CHUNK_ROWS))
            if not chunk:
                break
            if set(map(len, chunk)) != {width}:
                kept = [i for i, record in enumerate(chunk) if record]  # drop blank lines
                for i in kept:
                    if len(chunk[i]) != width:
                        raise RatingsError(
                            f"{path}, line {_line(chunk, first_line, i)}: {len(chunk[i])} "
                            f"fields; the header has {width}"
                        )
                rows = [chunk[i] for i in kept]
            else:
                kept, rows = None, chunk
            if not rows:
                continue

            def label(
                i: int, chunk: list[list[str]] = chunk, first: int = first_line,
                kept: list[int] | None = kept,
            ) -> str:  # fmt: skip
                return f"{path}, line {_line(chunk, first, i if kept is None else kept[i])}"

            transposed = list(zip(*rows, strict=True))
            reader.add({name: transposed[at] for name, at in positions.items()}, label)
    return reader.table()
