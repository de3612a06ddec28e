"""Reading a responses CSV (INTERFACES.md, "Responses CSV": long or wide form) into a table."""

from __future__ import annotations

import csv
from itertools import islice
from pathlib import Path

from service.core.analysis.ratings import CHUNK_ROWS, RatingsError, RatingsTable, RowsReader

__all__ = ["read_responses_csv"]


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

    Raises
    ------
    RatingsError
        Naming the file, line and column of the first bad value, or the missing columns.
    FileNotFoundError
        When the file does not exist.

    Notes
    -----
    The file is read in chunks of rows that are turned into columns and coded at once, so memory
    stays at the size of the arrays (a few bytes per answer) rather than one Python object per cell.
    """
    path = Path(path)
    with path.open(newline="", encoding="utf-8-sig") as handle:
        records = csv.reader(handle)
        header = next(records, None)
        if header is None:
            raise RatingsError(f"{path}: the file is empty; expected a header row")
        names = [h.strip() for h in header]
        reader = RowsReader(names, str(path))
        positions = {name: names.index(name) for name in reader.columns}
        width = len(names)
        while True:
            chunk: list[list[str]] = []
            lines: list[int] = []
            consumed = 0
            for record in islice(records, CHUNK_ROWS):
                consumed += 1
                if not record:  # a blank line
                    continue
                if len(record) != width:
                    raise RatingsError(
                        f"{path}, line {records.line_num}: {len(record)} fields; the header has "
                        f"{width}"
                    )
                chunk.append(record)
                lines.append(records.line_num)
            if not consumed:
                break
            if not chunk:
                continue

            def label(i: int, lines: list[int] = lines) -> str:
                return f"{path}, line {lines[i]}"

            columns = {name: [r[at] for r in chunk] for name, at in positions.items()}
            reader.add(columns, label)
    return reader.table()
