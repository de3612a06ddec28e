"""Serving a stimulus' joint positions to the player.

A stimulus never changes once imported, and every participant of a study downloads the same
few hundred of them, so the serialised JSON (and its gzip form) is kept in a small in-process
LRU (``StimulusCache``). Each request still reads the study's status (one indexed row, no
frames), so a stimulus stops being served the moment its study is closed. The cache key carries
the database, the study's slug and creation time and the gait id besides the stimulus id, so a
row id reused after a delete (SQLite may) or another database in the same process never serves
someone else's clip.
"""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import orjson
from sqlalchemy import bindparam, select
from sqlalchemy.orm import Session

from service.core.gait.gait import JOINT_NAMES
from service.db.models.study import RUNNING_STATUSES, Stimulus, Study
from service.db.repositories.study import frames_from_bytes, get_stimulus
from service.errors import NotFound
from service.gzip_pieces import DeflatePiece, assemble_gzip, deflate_piece

__all__ = [
    "CACHE_MAX_BYTES",
    "GZIP_LEVEL",
    "JOINT_DECIMALS",
    "StimulusBody",
    "StimulusCache",
    "bundle",
    "is_served",
    "stimulus_body",
    "stimulus_cache",
    "stimulus_cache_key",
    "stimulus_payload",
    "warm_cache",
]

# Millimetres: a 2 m figure drawn 600 px tall moves 0.3 px per millimetre, so a player cannot show
# finer; against 0.1 mm it makes a session's bundle a quarter smaller on the wire (513 -> about
# 395 KB gzipped for 13 clips), which a participant on a phone downloads at the start.
JOINT_DECIMALS = 3
# The demo's 179 clips take ~36 MB as JSON and ~8 MB gzipped (twice: the gzip form and the
# bundle piece): all of them fit.
CACHE_MAX_BYTES = 96 * 1024 * 1024
# Level 6 (the middleware's) costs ~3 ms per 232 KB clip once; cached, it costs nothing again.
GZIP_LEVEL = 6


@dataclass(frozen=True)
class StimulusBody:
    """A stimulus' JSON bytes, gzipped too, each with its strong ETag (quoted).

    ``piece`` is the JSON compressed once as a piece of a larger stream: the gzip form is that
    piece alone, and a session's bundle (:func:`bundle`) is assembled from its clips' pieces.
    """

    json: bytes
    gzip: bytes
    etag: str
    gzip_etag: str
    piece: DeflatePiece

    @property
    def size(self) -> int:
        return len(self.json) + len(self.gzip) + len(self.piece.deflated)

    def matches(self, if_none_match: str | None) -> bool:
        """True when an ``If-None-Match`` header names either representation (or is ``*``)."""
        if not if_none_match:
            return False
        tags = {t.strip().removeprefix("W/") for t in if_none_match.split(",")}
        return "*" in tags or self.etag in tags or self.gzip_etag in tags


class StimulusCache:
    """A thread-safe LRU of ``StimulusBody`` bounded by total bytes."""

    def __init__(self, max_bytes: int = CACHE_MAX_BYTES) -> None:
        if max_bytes < 0:
            raise ValueError(f"max_bytes is {max_bytes}; expected >= 0")
        self.max_bytes = max_bytes
        self._items: OrderedDict[tuple[Any, ...], StimulusBody] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def get(self, key: tuple[Any, ...]) -> StimulusBody | None:
        with self._lock:
            body = self._items.get(key)
            if body is None:
                self.misses += 1
                return None
            self._items.move_to_end(key)
            self.hits += 1
            return body

    def put(self, key: tuple[Any, ...], body: StimulusBody) -> None:
        if body.size > self.max_bytes:
            return
        with self._lock:
            old = self._items.pop(key, None)
            if old is not None:
                self._bytes -= old.size
            self._items[key] = body
            self._bytes += body.size
            while self._bytes > self.max_bytes:
                _, evicted = self._items.popitem(last=False)
                self._bytes -= evicted.size

    def clear(self) -> None:
        with self._lock:
            self._items.clear()
            self._bytes = 0

    def __len__(self) -> int:
        return len(self._items)

    @property
    def total_bytes(self) -> int:
        return self._bytes


stimulus_cache = StimulusCache()


def stimulus_payload(session: Session, stimulus_id: int) -> dict[str, Any]:
    """``{"id", "fps", "n_frames", "joint_names", "joints"}`` for a stimulus of a running study.

    Stimuli of open or paused studies are public (they are what every participant is shown and
    carry no participant data; keeping them token-free lets browsers and proxies cache them).
    Positions are rounded to ``JOINT_DECIMALS`` decimals of a metre.
    Those of draft and closed studies answer 404. The gait id and dataset are left out so
    participants stay blind to them.
    """
    stimulus, study = get_stimulus(session, stimulus_id)
    if study.status not in RUNNING_STATUSES:
        raise NotFound(f"no stimulus with id {stimulus_id} in a running study")
    frames = np.round(frames_from_bytes(stimulus.frames), JOINT_DECIMALS)
    return {
        "id": stimulus.id,
        "fps": stimulus.fps,
        "n_frames": stimulus.n_frames,
        "joint_names": list(JOINT_NAMES),
        "joints": frames,
    }


# Built once: the per-request check of a cached clip (its study's status and the cache key).
_STATUS = (
    select(Study.status, Study.slug, Study.created_at, Stimulus.gait_id)
    .join(Study, Study.id == Stimulus.study_id)
    .where(Stimulus.id == bindparam("stimulus_id"))
)


def _etag(data: bytes, suffix: str = "") -> str:
    return f'"{hashlib.blake2b(data, digest_size=16).hexdigest()}{suffix}"'


def _build(session: Session, stimulus_id: int) -> StimulusBody:
    data = orjson.dumps(stimulus_payload(session, stimulus_id), option=orjson.OPT_SERIALIZE_NUMPY)
    # Compressed once; the gzip header has no time in it, so the same bytes (and gzip ETag)
    # come out of every process.
    piece = deflate_piece(data, GZIP_LEVEL)
    tag = _etag(data)
    return StimulusBody(json=data, gzip=assemble_gzip([piece]), etag=tag,
                        gzip_etag=f"{tag[:-1]}-gz\"", piece=piece)


_BUNDLE_OPEN = b'{"stimuli":['
_BUNDLE_SEPARATOR = b","
_BUNDLE_CLOSE = b"]}"
_BUNDLE_PIECES = {part: deflate_piece(part) for part in (_BUNDLE_OPEN, _BUNDLE_SEPARATOR,
                                                          _BUNDLE_CLOSE)}


def bundle(bodies: Sequence[StimulusBody], *, gzip: bool) -> bytes:
    """``{"stimuli": [clip, ...]}``: the clips' JSON in order, gzipped if asked.

    The gzip form is assembled from each clip's compressed piece (``service.gzip_pieces``):
    about 40 microseconds for 12 clips, against ~15 ms to compress their 3 MB of JSON.
    """
    if not gzip:
        return b"".join([_BUNDLE_OPEN, _BUNDLE_SEPARATOR.join(b.json for b in bodies),
                         _BUNDLE_CLOSE])
    pieces = [_BUNDLE_PIECES[_BUNDLE_OPEN]]
    for index, body in enumerate(bodies):
        if index:
            pieces.append(_BUNDLE_PIECES[_BUNDLE_SEPARATOR])
        pieces.append(body.piece)
    pieces.append(_BUNDLE_PIECES[_BUNDLE_CLOSE])
    return assemble_gzip(pieces)


def stimulus_cache_key(
    database_url: str, stimulus_id: int, slug: str, created_at: str, gait_id: str
) -> tuple[str, int, str, str, str]:
    """The cache key of a stimulus (see the module's docstring for why each part is there)."""
    return (database_url, stimulus_id, slug, created_at, gait_id)


def is_served(status: str) -> bool:
    """True for the study statuses whose stimuli are public (open and paused)."""
    return status in RUNNING_STATUSES


def stimulus_body(
    session: Session, stimulus_id: int, *, cache: StimulusCache | None = None
) -> StimulusBody:
    """The serialised stimulus (see :func:`stimulus_payload`), from ``cache`` when it is there.

    Always checks the study's status first (404 unless open or paused).
    """
    cache = stimulus_cache if cache is None else cache
    row = session.execute(_STATUS, {"stimulus_id": stimulus_id}).one_or_none()
    if row is None:
        raise NotFound(f"no stimulus with id {stimulus_id}")
    status, slug, created_at, gait_id = row
    if status not in RUNNING_STATUSES:
        raise NotFound(f"no stimulus with id {stimulus_id} in a running study")
    key = stimulus_cache_key(str(session.get_bind().engine.url), stimulus_id, slug,
                             str(created_at), gait_id)
    body = cache.get(key)
    if body is None:
        body = _build(session, stimulus_id)
        cache.put(key, body)
    return body


def warm_cache(
    factory: Callable[[], Session],
    *,
    cache: StimulusCache | None = None,
    stop: threading.Event | None = None,
) -> int:
    """Build the cache entries of every clip of the open and paused studies; returns how many.

    Run in the background when a server starts, so that the first participants of a study
    (an MTurk batch arrives within a minute) do not each wait for their clips' compression.
    Stops early when ``stop`` is set or the cache would evict what it just built.
    """
    cache = stimulus_cache if cache is None else cache
    with factory() as session:
        ids = list(session.scalars(
            select(Stimulus.id).join(Study, Study.id == Stimulus.study_id)
            .where(Study.status.in_(RUNNING_STATUSES)).order_by(Stimulus.id)
        ))
    built = 0
    for stimulus_id in ids:
        if stop is not None and stop.is_set():
            break
        with factory() as session:
            try:
                stimulus_body(session, stimulus_id, cache=cache)
            except NotFound:  # deleted or closed meanwhile
                continue
        built += 1
        if cache.total_bytes > 0.9 * cache.max_bytes:
            break
    return built
