"""Stimulus joint positions for the player (public for open and paused studies)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Header, Path, Response

from service.studies.stimuli import StimulusBody, stimulus_body
from service.web.deps import DbSession

__all__ = ["MAX_STIMULUS_ID", "router", "stimulus_response"]

router = APIRouter(prefix="/api/v1", tags=["participant"])

# A 32-bit integer column on both databases: a larger number is a 422, never a 500.
MAX_STIMULUS_ID = 2**31 - 1
StimulusId = Annotated[int, Path(ge=1, le=MAX_STIMULUS_ID)]


@router.get(
    "/stimuli/{stimulus_id}.json",
    responses={200: {"description": "{id, fps, n_frames, joint_names, joints: T x 16 x 3}"}},
)
def get_stimulus(
    stimulus_id: StimulusId,
    db: DbSession,
    if_none_match: Annotated[str | None, Header()] = None,
    accept_encoding: Annotated[str | None, Header()] = None,
) -> Response:
    """One gait: frames per second and joint positions (metres, y up, canonical joint order).

    Served from an in-process cache (P) with a strong ETag; ``If-None-Match`` gives 304. The
    gzip form is compressed once and sent as is (the middleware leaves encoded bodies alone).
    """
    return stimulus_response(stimulus_body(db, stimulus_id), if_none_match, accept_encoding)


def stimulus_response(
    body: StimulusBody, if_none_match: str | None, accept_encoding: str | None
) -> Response:
    """The cached stimulus as a response: gzip when accepted, 304 when the ETag matches.

    Shared with the participant lane (``service.web.participant_lane``), which serves cached
    stimuli without the framework around it.
    """
    use_gzip = _accepts_gzip(accept_encoding)
    # Stimuli never change once imported.
    headers = {
        "Cache-Control": "public, max-age=86400",
        "ETag": body.gzip_etag if use_gzip else body.etag,
        "Vary": "Accept-Encoding",
    }
    if body.matches(if_none_match):
        return Response(status_code=304, headers=headers)
    if use_gzip:
        headers["Content-Encoding"] = "gzip"
        return Response(body.gzip, media_type="application/json", headers=headers)
    return Response(body.json, media_type="application/json", headers=headers)


def _accepts_gzip(accept_encoding: str | None) -> bool:
    for part in (accept_encoding or "").split(","):
        coding, _, params = part.partition(";")
        if coding.strip().lower() not in ("gzip", "*"):
            continue
        params = params.strip().lower()
        # "gzip;q=0" refuses it; any other weight (or none) accepts it.
        return not params.startswith("q=") or _q_positive(params[2:])
    return False


def _q_positive(q: str) -> bool:
    try:
        return float(q) > 0
    except ValueError:
        return False
