"""The ratings table: one row per answer, as integer codes in numpy arrays.

Participants, gaits and items are coded as small integers so that every aggregate of the analysis
(per-gait means, split halves, exclusions) is an ``np.bincount`` over codes rather than a Python
loop; a million answers fit in a few tens of megabytes.
"""

from __future__ import annotations

import gc
import operator
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from itertools import islice
from typing import Any

import numpy as np
from numpy.typing import NDArray

from service.core.analysis.items import ITEM_INDEX, ITEMS, RATING_MAX, RATING_MIN

__all__ = [
    "LONG_COLUMNS",
    "OPTIONAL_COLUMNS",
    "WIDE_COLUMNS",
    "RatingsError",
    "RatingsTable",
    "RowsReader",
    "ratings_from_rows",
]

LONG_COLUMNS: tuple[str, ...] = ("participant_id", "gait_id", "dataset", "item", "rating")
WIDE_COLUMNS: tuple[str, ...] = ("participant_id", "gait_id", "dataset", *ITEMS)
# Read when present; the other columns of the responses export (trial_id, trial_position,
# platform, worker_id) are accepted and ignored.
OPTIONAL_COLUMNS: tuple[str, ...] = (
    "is_attention_check",
    "attention_passed",
    "watched_ms",
    "answered_at",
)

CHUNK_ROWS = 32_768

# Fast lookups for the common spellings; anything else goes through the slow, explaining path.
# (True hashes like 1, so a bool would pass this lookup: bools are rejected before it.)
_RATING_LOOKUP: dict[Any, int] = {}
for _value in range(RATING_MIN, RATING_MAX + 1):
    _RATING_LOOKUP[_value] = _value
    _RATING_LOOKUP[str(_value)] = _value
_FLAG_LOOKUP: dict[Any, int] = {
    None: -1,
    "": -1,
    True: 1,
    False: 0,
    "true": 1,
    "false": 0,
    "True": 1,
    "False": 0,
    "TRUE": 1,
    "FALSE": 0,
    "t": 1,
    "f": 0,
    "yes": 1,
    "no": 0,
    "1": 1,
    "0": 0,
}


class RatingsError(ValueError):
    """Responses that cannot be read as ratings; the message names the row, column and value."""


def _as_array(values: Any, dtype: Any, name: str) -> NDArray[Any]:
    array = np.asarray(values)
    if array.ndim != 1:
        raise RatingsError(f"{name} has shape {array.shape}; expected a 1-D array")
    return array.astype(dtype, copy=False)


@dataclass(frozen=True, eq=False)
class RatingsTable:
    """Answers to the four items, one entry per answer.

    Parameters
    ----------
    participant, gait : array of int, shape (n,)
        Codes into ``participant_ids`` and ``gait_ids``.
    item : array of int, shape (n,)
        Codes into ``ITEMS`` (0 submissive, 1 withdrawn, 2 dominant, 3 confident).
    rating : array of int, shape (n,)
        The Likert answer, 1 "strongly disagree" to 5 "strongly agree".
    participant_ids, gait_ids : tuple of str
        The distinct ids; a code ``k`` means ``ids[k]``.
    gait_datasets : tuple of str
        The dataset of each gait (a gait belongs to one dataset, METHOD.md section 1).
    is_attention_check : array of bool, optional
        True where the answer belongs to an attention-check trial (never analysed as a rating).
    attention_passed : array of int8, optional
        1 passed, 0 failed, -1 not applicable or unknown.
    watched_ms : array of float, optional
        How long the participant watched the clip before answering; NaN when unknown.
    answered_at : array of float, optional
        POSIX seconds (UTC) of the answer; NaN when unknown.

    Notes
    -----
    ``r[adj, i, j]`` of the paper (section 3.3) is ``rating[k]`` for the entry ``k`` with
    ``item[k] == adj``, ``gait[k] == i`` and ``participant[k] == j``.
    """

    participant: NDArray[np.int64]
    gait: NDArray[np.int64]
    item: NDArray[np.int8]
    rating: NDArray[np.int8]
    participant_ids: tuple[str, ...]
    gait_ids: tuple[str, ...]
    gait_datasets: tuple[str, ...]
    is_attention_check: NDArray[np.bool_] | None = None
    attention_passed: NDArray[np.int8] | None = None
    watched_ms: NDArray[np.float64] | None = None
    answered_at: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        columns: dict[str, NDArray[Any]] = {
            "participant": _as_array(self.participant, np.int64, "participant"),
            "gait": _as_array(self.gait, np.int64, "gait"),
            "item": _as_array(self.item, np.int8, "item"),
            "rating": _as_array(self.rating, np.int8, "rating"),
        }
        optional = {
            "is_attention_check": np.bool_,
            "attention_passed": np.int8,
            "watched_ms": np.float64,
            "answered_at": np.float64,
        }
        for name, dtype in optional.items():
            value = getattr(self, name)
            if value is not None:
                columns[name] = _as_array(value, dtype, name)
        n = columns["participant"].shape[0]
        for name, array in columns.items():
            if array.shape[0] != n:
                raise RatingsError(
                    f"{name} has {array.shape[0]} entries but participant has {n}; "
                    "every column needs one entry per answer"
                )
            array.flags.writeable = False
            object.__setattr__(self, name, array)
        object.__setattr__(self, "participant_ids", tuple(self.participant_ids))
        object.__setattr__(self, "gait_ids", tuple(self.gait_ids))
        object.__setattr__(self, "gait_datasets", tuple(self.gait_datasets))
        if len(self.gait_datasets) != len(self.gait_ids):
            raise RatingsError(
                f"gait_datasets has {len(self.gait_datasets)} entries for "
                f"{len(self.gait_ids)} gait ids; expected one dataset per gait"
            )
        for label, ids in (("participant_ids", self.participant_ids), ("gait_ids", self.gait_ids)):
            if len(set(ids)) != len(ids):
                raise RatingsError(f"{label} contains duplicates; expected distinct ids")
        self._check_codes("participant", columns["participant"], len(self.participant_ids))
        self._check_codes("gait", columns["gait"], len(self.gait_ids))
        self._check_codes("item", columns["item"], len(ITEMS))
        rating = columns["rating"]
        if n and (int(rating.min()) < RATING_MIN or int(rating.max()) > RATING_MAX):
            bad = int(np.flatnonzero((rating < RATING_MIN) | (rating > RATING_MAX))[0])
            raise RatingsError(
                f"rating[{bad}] is {int(rating[bad])}; expected an integer "
                f"{RATING_MIN}..{RATING_MAX}"
            )

    @staticmethod
    def _check_codes(name: str, codes: NDArray[np.int64] | NDArray[np.int8], size: int) -> None:
        if codes.shape[0] and (int(codes.min()) < 0 or int(codes.max()) >= size):
            bad = int(np.flatnonzero((codes < 0) | (codes >= size))[0])
            raise RatingsError(
                f"{name}[{bad}] is {int(codes[bad])}; expected a code in 0..{size - 1}"
            )

    @property
    def n_answers(self) -> int:
        return int(self.participant.shape[0])

    @property
    def n_gaits(self) -> int:
        return len(self.gait_ids)

    @property
    def n_participants(self) -> int:
        return len(self.participant_ids)

    def attention_check_mask(self) -> NDArray[np.bool_]:
        """True for answers of attention-check trials (all False when the column is absent)."""
        if self.is_attention_check is None:
            return np.zeros(self.n_answers, dtype=bool)
        return self.is_attention_check


# --- building a table from rows -----------------------------------------------------------------


@contextmanager
def paused_gc() -> Iterator[None]:
    """Pause the cyclic garbage collector while rows are parsed.

    Parsing allocates millions of short-lived, acyclic containers (a list per CSV record, a
    tuple per column); each burst triggers a collection that rescans everything still alive,
    which doubled the parse time of a million answers. Reference counting frees them anyway.
    """
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def _text(value: object) -> str:
    if value is None:
        return ""
    if isinstance(value, str):
        return value.strip()
    return str(value)


def _texts(values: Sequence[object]) -> list[str]:
    """Values as stripped strings (None as ""), at C speed when they are all strings already."""
    if set(map(type, values)) <= {str}:
        return list(map(str.strip, values))  # type: ignore[arg-type]
    return [_text(v) for v in values]


class _Codes:
    """Assigns consecutive integer codes to distinct strings, in order of first appearance.

    Distinct values are found with ``dict.fromkeys`` and codes looked up with ``map``, both at
    C speed; the Python-level loop runs over the distinct values of a chunk only.
    """

    def __init__(self, restore: Callable[[str], str] | None = None) -> None:
        self.index: dict[str, int] = {}
        self._restore = restore
        self._raw: dict[str, int] = {}  # spelling in the input -> code, when restoring

    def encode(self, values: list[str]) -> NDArray[np.int64]:
        index = self.index
        if self._restore is None:
            for key in dict.fromkeys(values):
                if key not in index:
                    index[key] = len(index)
            lookup = index
        else:
            restore, lookup = self._restore, self._raw
            for key in dict.fromkeys(values):
                if key not in lookup:
                    lookup[key] = index.setdefault(restore(key), len(index))
        return np.fromiter(map(lookup.__getitem__, values), dtype=np.int64, count=len(values))


def _fast_lookup(
    values: Sequence[object], table: Mapping[Any, int], dtype: Any
) -> NDArray[Any] | None:
    """``table[v]`` for every value at C speed, or None when some value is not in the table."""
    try:
        return np.fromiter(map(table.__getitem__, values), dtype=dtype, count=len(values))
    except (KeyError, TypeError):
        return None


def _parse_rating(value: object, where: str, column: str) -> int:
    """The slow path for a rating the lookup did not accept: accept or explain."""
    allowed = f"expected an integer {RATING_MIN}..{RATING_MAX}"
    if isinstance(value, bool) or value is None or (isinstance(value, str) and not value.strip()):
        raise RatingsError(f"{where}: column {column!r} is {value!r}; {allowed}")
    try:
        number = float(value.strip()) if isinstance(value, str) else float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise RatingsError(f"{where}: column {column!r} is {value!r}; {allowed}") from None
    if not number.is_integer():
        raise RatingsError(f"{where}: column {column!r} is {value!r}, not an integer; {allowed}")
    if not RATING_MIN <= number <= RATING_MAX:
        raise RatingsError(f"{where}: column {column!r} is {value!r}, out of range; {allowed}")
    return int(number)


def _ratings(
    values: Sequence[object], label: Callable[[int], str], column: str, *, optional: bool
) -> tuple[NDArray[np.int8], NDArray[np.bool_]]:
    """Ratings as int8 and a mask of present ones (missing allowed only when ``optional``)."""
    kinds = set(map(type, values))
    if bool not in kinds:
        fast = _fast_lookup(values, _RATING_LOOKUP, np.int8)
        if fast is not None:
            return fast, np.ones(len(values), dtype=bool)
    else:
        bad = next(i for i, v in enumerate(values) if type(v) is bool)
        _parse_rating(values[bad], label(bad), column)
    lookup = _RATING_LOOKUP.get
    codes = np.fromiter((lookup(v, 0) for v in values), dtype=np.int8, count=len(values))
    present = np.ones(len(values), dtype=bool)
    for i in np.flatnonzero(codes == 0).tolist():
        value = values[i]
        if optional and (value is None or (isinstance(value, str) and not value.strip())):
            present[i] = False
            continue
        codes[i] = _parse_rating(value, label(i), column)
    return codes, present


def _flags(values: Sequence[object], label: Callable[[int], str], column: str) -> NDArray[np.int8]:
    fast = _fast_lookup(values, _FLAG_LOOKUP, np.int8)
    if fast is not None:
        return fast
    lookup = _FLAG_LOOKUP.get
    flags = np.fromiter((lookup(v, 2) for v in values), dtype=np.int8, count=len(values))
    for i in np.flatnonzero(flags == 2).tolist():
        text = _text(values[i]).lower()
        if text in ("1", "true", "t", "yes", "y"):
            flags[i] = 1
        elif text in ("0", "false", "f", "no", "n"):
            flags[i] = 0
        elif text == "":
            flags[i] = -1
        else:
            raise RatingsError(
                f"{label(i)}: column {column!r} is {values[i]!r}; expected true/false, 1/0 or empty"
            )
    return flags


def _floats(
    values: Sequence[object], label: Callable[[int], str], column: str
) -> NDArray[np.float64]:
    """Non-negative numbers, NaN for missing ones ("" or None); vectorised when possible."""
    try:
        array = np.asarray(values, dtype=np.float64)  # numbers, numeric strings; None is NaN
    except (TypeError, ValueError):
        try:
            text = np.asarray(values, dtype=str)
            array = np.where((text == "") | (text == "None"), "nan", text).astype(np.float64)
        except (TypeError, ValueError):
            array = _floats_one_by_one(values, label, column)
    bad = ~(np.isnan(array) | (np.isfinite(array) & (array >= 0)))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise RatingsError(
            f"{label(i)}: column {column!r} is {values[i]!r}; expected a finite number >= 0"
        )
    return array


def _floats_one_by_one(
    values: Sequence[object], label: Callable[[int], str], column: str
) -> NDArray[np.float64]:
    out = np.empty(len(values), dtype=np.float64)
    for i, value in enumerate(values):
        if value is None or value == "":
            out[i] = np.nan
            continue
        try:
            number = float(value)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise RatingsError(
                f"{label(i)}: column {column!r} is {value!r}; expected a number of "
                "milliseconds or empty"
            ) from None
        out[i] = number
    return out


def _timestamps(
    values: Sequence[object], label: Callable[[int], str], column: str, memo: dict[object, float]
) -> NDArray[np.float64]:
    # Answers of one trial share a timestamp: parse each distinct value once.
    for value in dict.fromkeys(values):
        if value not in memo:
            try:
                memo[value] = _timestamp(value, "", column)
            except RatingsError:
                _timestamp(value, label(list(values).index(value)), column)  # raises, with the row
    return np.fromiter(map(memo.__getitem__, values), dtype=np.float64, count=len(values))


def _timestamp(value: object, where: str, column: str) -> float:
    if value is None or value == "":
        return float("nan")
    if isinstance(value, datetime):
        moment = value
    else:
        try:
            moment = datetime.fromisoformat(_text(value))
        except ValueError:
            raise RatingsError(
                f"{where}: column {column!r} is {value!r}; expected an ISO 8601 timestamp or empty"
            ) from None
    if moment.tzinfo is None:  # the export writes UTC; a naive time is read as UTC
        moment = moment.replace(tzinfo=UTC)
    return moment.timestamp()


class RowsReader:
    """Accumulates chunks of column lists (long or wide form) into one ``RatingsTable``.

    Shared by ``ratings_from_rows`` (mappings) and ``read_responses_csv`` (CSV records) so both
    forms and both sources give identical tables and identical error messages.
    """

    def __init__(
        self,
        columns: Iterable[str],
        source: str,
        *,
        restore_text: Callable[[str], str] | None = None,
    ) -> None:
        names = {c.strip() for c in columns if c is not None}
        self.source = source
        if {"item", "rating"} <= names:
            self.form = "long"
            required = LONG_COLUMNS
        elif set(ITEMS) <= names:
            self.form = "wide"
            required = WIDE_COLUMNS
        else:
            raise RatingsError(
                f"{source}: columns {sorted(names)} are neither the long form "
                f"({','.join(LONG_COLUMNS)}) nor the wide form ({','.join(WIDE_COLUMNS)})"
            )
        missing = [c for c in required if c not in names]
        if missing:
            raise RatingsError(
                f"{source}: missing column(s) {', '.join(missing)} for the {self.form} form; "
                f"expected {','.join(required)}"
            )
        self.columns = required + tuple(c for c in OPTIONAL_COLUMNS if c in names)
        # restore_text maps an id's spelling in the input back to the id (see responses_csv).
        self._participants = _Codes(restore_text)
        self._gaits = _Codes(restore_text)
        self._datasets = _Codes(restore_text)
        self._gait_dataset: dict[int, int] = {}
        self._parts: dict[str, list[NDArray[Any]]] = {
            name: [] for name in ("participant", "gait", "item", "rating", *OPTIONAL_COLUMNS)
        }

    def add(self, columns: Mapping[str, Sequence[object]], label: Callable[[int], str]) -> None:
        """Add one chunk: ``columns[name][i]`` is row i's value, ``label(i)`` names row i."""
        ids: dict[str, NDArray[np.int64]] = {}
        for column, codes in (
            ("participant_id", self._participants),
            ("gait_id", self._gaits),
            ("dataset", self._datasets),
        ):
            texts = _texts(columns[column])
            if "" in texts:
                bad = texts.index("")
                raise RatingsError(
                    f"{label(bad)}: column {column!r} is empty; every answer needs one"
                )
            ids[column] = codes.encode(texts)
        self._check_datasets(ids["gait_id"], ids["dataset"], label)
        n = ids["participant_id"].shape[0]
        extras: dict[str, NDArray[Any]] = {}
        if "is_attention_check" in columns:
            extras["is_attention_check"] = (
                _flags(columns["is_attention_check"], label, "is_attention_check") == 1
            )
        if "attention_passed" in columns:
            extras["attention_passed"] = _flags(
                columns["attention_passed"], label, "attention_passed"
            )
        if "watched_ms" in columns:
            extras["watched_ms"] = _floats(columns["watched_ms"], label, "watched_ms")
        if "answered_at" in columns:
            extras["answered_at"] = _timestamps(
                # The answers of a trial are adjacent rows sharing one timestamp; a memo per
                # chunk catches those repeats without growing with the whole file.
                columns["answered_at"],
                label,
                "answered_at",
                {},
            )
        if self.form == "long":
            items = self._items(columns["item"], label)
            ratings, _ = _ratings(columns["rating"], label, "rating", optional=False)
            self._append(ids["participant_id"], ids["gait_id"], items, ratings, extras)
            return
        for code, name in enumerate(ITEMS):
            ratings, present = _ratings(columns[name], label, name, optional=True)
            keep = slice(None) if present.all() else present
            self._append(
                ids["participant_id"][keep],
                ids["gait_id"][keep],
                np.full(n, code, dtype=np.int8)[keep],
                ratings[keep],
                {key: value[keep] for key, value in extras.items()},
            )

    def _items(self, values: Sequence[object], label: Callable[[int], str]) -> NDArray[np.int8]:
        fast = _fast_lookup(values, ITEM_INDEX, np.int8)
        if fast is not None:
            return fast
        lookup: Callable[[Any, int], int] = ITEM_INDEX.get
        items = np.fromiter((lookup(v, -1) for v in values), dtype=np.int8, count=len(values))
        for i in np.flatnonzero(items < 0).tolist():
            code = ITEM_INDEX.get(_text(values[i]).lower())
            if code is None:
                raise RatingsError(
                    f"{label(i)}: column 'item' is {values[i]!r}; "
                    f"expected one of {', '.join(ITEMS)}"
                )
            items[i] = code
        return items

    def _check_datasets(
        self, gaits: NDArray[np.int64], datasets: NDArray[np.int64], label: Callable[[int], str]
    ) -> None:
        n_datasets = max(len(self._datasets.index), 1)
        pairs, first = np.unique(gaits * n_datasets + datasets, return_index=True)
        known = self._gait_dataset
        for pair, row in zip(pairs.tolist(), first.tolist(), strict=True):
            gait, dataset = divmod(pair, n_datasets)
            previous = known.setdefault(gait, dataset)
            if previous != dataset:
                names = list(self._datasets.index)
                gait_id = list(self._gaits.index)[gait]
                raise RatingsError(
                    f"{label(row)}: gait {gait_id!r} is in dataset {names[dataset]!r} here but "
                    f"in {names[previous]!r} elsewhere; a gait belongs to one dataset"
                )

    def _append(
        self,
        participant: NDArray[np.int64],
        gait: NDArray[np.int64],
        item: NDArray[np.int8],
        rating: NDArray[np.int8],
        extras: Mapping[str, NDArray[Any]],
    ) -> None:
        parts = self._parts
        parts["participant"].append(participant)
        parts["gait"].append(gait)
        parts["item"].append(item)
        parts["rating"].append(rating)
        for name, value in extras.items():
            parts[name].append(value)

    def table(self) -> RatingsTable:
        """The table, with participant and gait codes renumbered in sorted id order.

        Sorting makes the codes, and so every seeded split, independent of the order of the rows.
        """
        parts = self._parts

        def joined(name: str, dtype: Any) -> NDArray[Any]:
            return np.concatenate(parts[name]) if parts[name] else np.empty(0, dtype=dtype)

        participant_ids, participant = _sorted_codes(
            self._participants.index, joined("participant", np.int64)
        )
        gait_ids, gait = _sorted_codes(self._gaits.index, joined("gait", np.int64))
        dataset_names = list(self._datasets.index)
        datasets = tuple(dataset_names[self._gait_dataset[self._gaits.index[g]]] for g in gait_ids)
        optional: dict[str, NDArray[Any] | None] = {}
        for name, dtype in (
            ("is_attention_check", np.bool_),
            ("attention_passed", np.int8),
            ("watched_ms", np.float64),
            ("answered_at", np.float64),
        ):
            optional[name] = joined(name, dtype) if name in self.columns else None
        return RatingsTable(
            participant=participant,
            gait=gait,
            item=joined("item", np.int8),
            rating=joined("rating", np.int8),
            participant_ids=participant_ids,
            gait_ids=gait_ids,
            gait_datasets=datasets,
            **optional,
        )


def _sorted_codes(
    index: dict[str, int], codes: NDArray[np.int64]
) -> tuple[tuple[str, ...], NDArray[np.int64]]:
    ids = sorted(index)
    rank = np.empty(len(index), dtype=np.int64)
    rank[[index[i] for i in ids]] = np.arange(len(ids), dtype=np.int64)
    return tuple(ids), rank[codes] if codes.size else codes


def ratings_from_rows(
    rows: Iterable[Mapping[str, str | int | float | bool | None]], *, source: str = "responses"
) -> RatingsTable:
    """Build a ``RatingsTable`` from response rows in the long or the wide form.

    Parameters
    ----------
    rows : iterable of mapping
        Long form: ``participant_id, gait_id, dataset, item, rating`` per answer, optionally with
        ``is_attention_check, attention_passed, watched_ms, answered_at`` (and the other columns
        of the responses export, ignored). Wide form: ``participant_id, gait_id, dataset,
        submissive, withdrawn, dominant, confident`` per trial (an empty item is a missing answer).
        The form is decided from the first row's keys.
    source : str
        Names the input in error messages.

    Returns
    -------
    RatingsTable
        Participant and gait codes in sorted id order; an empty table when there are no rows.

    Raises
    ------
    RatingsError
        Naming the row (1-based) and column: missing columns, an empty id, an unknown item, a
        rating that is not an integer in 1..5, a gait listed in two datasets.
    """
    with paused_gc():
        return _ratings_from_rows(rows, source)


def _ratings_from_rows(
    rows: Iterable[Mapping[str, str | int | float | bool | None]], source: str
) -> RatingsTable:
    iterator = iter(rows)
    first = next(iterator, None)
    if first is None:
        return RatingsTable(
            participant=np.empty(0, np.int64),
            gait=np.empty(0, np.int64),
            item=np.empty(0, np.int8),
            rating=np.empty(0, np.int8),
            participant_ids=(),
            gait_ids=(),
            gait_datasets=(),
        )
    reader = RowsReader(first.keys(), source)
    getter = operator.itemgetter(*reader.columns)
    start = 0
    chunk: list[Mapping[str, Any]] = [first, *islice(iterator, CHUNK_ROWS - 1)]
    while chunk:
        offset = start

        def label(i: int, offset: int = offset) -> str:
            return f"{source}: row {offset + i + 1}"

        try:  # every row has every column: transpose at C speed
            transposed = list(zip(*map(getter, chunk), strict=True))
            columns: dict[str, Sequence[object]] = dict(
                zip(reader.columns, transposed, strict=True)
            )
        except KeyError:
            columns = {name: [row.get(name) for row in chunk] for name in reader.columns}
        reader.add(columns, label)
        start += len(chunk)
        chunk = list(islice(iterator, CHUNK_ROWS))
    return reader.table()
