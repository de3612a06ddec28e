"""Stimulus JSON from the in-process cache: same bytes as the database's frames, ETag and 304,
gzip compressed once, and a closed study stops serving at once even when its clip is cached."""

from __future__ import annotations

import gzip
from collections.abc import Callable
from typing import Any

import numpy as np
import orjson
import pytest
from sqlalchemy import select, update

from service.db.models.study import Stimulus, Study
from service.db.repositories.study import frames_from_bytes
from service.gzip_pieces import deflate_piece
from service.studies.stimuli import JOINT_DECIMALS, StimulusBody, StimulusCache


def _first_stimulus(client: Any, slug: str) -> tuple[int, np.ndarray, float]:
    with client.app.state.sessionmaker() as db:
        stimulus = db.scalars(
            select(Stimulus).join(Study, Study.id == Stimulus.study_id)
            .where(Study.slug == slug).order_by(Stimulus.id)
        ).first()
        return stimulus.id, frames_from_bytes(stimulus.frames), stimulus.fps


@pytest.fixture
def slug(client: Any, study_factory: Callable[..., str]) -> str:
    return study_factory(client.app.state.sessionmaker, "cache", datasets=(("A", 4, 2),),
                         n_frames=30)


def test_a_cached_stimulus_is_the_rounded_frames_with_an_etag_and_304(
    client: Any, slug: str
) -> None:
    stimulus_id, frames, fps = _first_stimulus(client, slug)
    url = f"/api/v1/stimuli/{stimulus_id}.json"
    first = client.get(url, headers={"Accept-Encoding": "gzip"})
    again = client.get(url, headers={"Accept-Encoding": "gzip"})
    assert first.status_code == again.status_code == 200
    assert first.headers["content-encoding"] == "gzip"
    assert first.content == again.content  # decoded by the client: the same JSON twice
    payload = orjson.loads(first.content)
    assert payload["id"] == stimulus_id and payload["fps"] == fps
    np.testing.assert_array_equal(np.array(payload["joints"]), np.round(frames, JOINT_DECIMALS))
    assert "gait_id" not in payload

    tag = first.headers["etag"]
    assert tag.startswith('"') and tag.endswith('"') and not tag.startswith("W/")
    assert again.headers["etag"] == tag
    assert "public" in first.headers["cache-control"]
    assert "max-age=" in first.headers["cache-control"]
    assert "accept-encoding" in first.headers["vary"].lower()

    not_modified = client.get(url, headers={"If-None-Match": tag, "Accept-Encoding": "gzip"})
    assert not_modified.status_code == 304 and not_modified.content == b""
    assert not_modified.headers["etag"] == tag
    other = client.get(url, headers={"If-None-Match": '"something-else"'})
    assert other.status_code == 200

    plain = client.get(url, headers={"Accept-Encoding": "identity"})
    assert plain.status_code == 200 and "content-encoding" not in plain.headers
    assert plain.content == first.content
    assert plain.headers["etag"] != tag  # another representation, another strong tag
    revalidated = client.get(url, headers={"If-None-Match": plain.headers["etag"]})
    assert revalidated.status_code == 304


def test_closing_the_study_stops_serving_a_cached_stimulus(client: Any, slug: str) -> None:
    stimulus_id, _frames, _fps = _first_stimulus(client, slug)
    url = f"/api/v1/stimuli/{stimulus_id}.json"
    assert client.get(url).status_code == 200
    with client.app.state.sessionmaker() as db:
        db.execute(update(Study).where(Study.slug == slug).values(status="closed"))
        db.commit()
    assert client.get(url).status_code == 404
    assert client.get(url, headers={"If-None-Match": "*"}).status_code == 404


def _body(n: int, tag: str) -> StimulusBody:
    data = b"x" * n
    return StimulusBody(json=data, gzip=gzip.compress(data, mtime=0), etag=f'"{tag}"',
                        gzip_etag=f'"{tag}-gz"', piece=deflate_piece(data))


def test_the_cache_is_bounded_by_bytes_and_evicts_the_least_recently_used() -> None:
    one = _body(400, "1")
    cache = StimulusCache(max_bytes=2 * one.size + 10)
    cache.put(("a",), one)
    cache.put(("b",), _body(400, "2"))
    assert cache.get(("a",)) is one  # "a" is now the most recent
    cache.put(("c",), _body(400, "3"))
    assert len(cache) == 2 and cache.total_bytes <= cache.max_bytes
    assert cache.get(("b",)) is None and cache.get(("a",)) is one
    cache.put(("huge",), _body(10_000, "4"))  # larger than the whole cache: not kept
    assert cache.get(("huge",)) is None and len(cache) == 2
    with pytest.raises(ValueError, match="max_bytes is -1"):
        StimulusCache(max_bytes=-1)


def test_if_none_match_lists_and_weak_forms_match() -> None:
    body = _body(10, "abc")
    assert body.matches('"zzz", "abc"')
    assert body.matches('W/"abc-gz"')
    assert body.matches("*")
    assert not body.matches('"abcd"') and not body.matches(None) and not body.matches("")
