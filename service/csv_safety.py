"""CSV cells that spreadsheets will not execute, and streamed CSV writing.

A text cell beginning with ``=``, ``+``, ``-``, ``@``, a tab or a carriage return is read as a
formula by Excel, LibreOffice and Google Sheets (CSV injection, OWASP). Such cells get a leading
apostrophe, which those programs show as text. Numbers are written as numbers (a negative
number is not text, so it is left alone).
"""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable, Iterator, Mapping, Sequence
from datetime import datetime
from typing import IO, Any

__all__ = ["FORMULA_PREFIXES", "csv_lines", "format_cell", "neutralise", "write_csv"]

FORMULA_PREFIXES = ("=", "+", "-", "@", "\t", "\r")


def neutralise(text: str) -> str:
    """``text`` prefixed with ``'`` when it starts like a spreadsheet formula."""
    return "'" + text if text.startswith(FORMULA_PREFIXES) else text


def format_cell(value: Any) -> str | int | float:
    """A CSV cell: None -> "", bools -> "true"/"false", datetimes -> ISO 8601, text neutralised."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return value
    if isinstance(value, datetime):
        return value.isoformat()
    return neutralise(str(value))


def csv_lines(columns: Sequence[str], rows: Iterable[Mapping[str, Any]]) -> Iterator[str]:
    """The header and then one CSV line per row, produced lazily (for streamed responses)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\r\n")

    def take() -> str:
        text = buffer.getvalue()
        buffer.seek(0)
        buffer.truncate()
        return text

    writer.writerow([neutralise(c) for c in columns])
    yield take()
    for row in rows:
        writer.writerow([format_cell(row.get(c)) for c in columns])
        yield take()


def write_csv(out: IO[str], columns: Sequence[str], rows: Iterable[Mapping[str, Any]]) -> int:
    """Write rows to ``out`` as they come; returns the number of data rows written."""
    count = -1
    for count, line in enumerate(csv_lines(columns, rows)):  # noqa: B007
        out.write(line)
    return max(count, 0)
