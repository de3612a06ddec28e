"""Stimulus joint positions for the player (public for open and paused studies)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Header, Path, Response

from service.studies.sessions import session_stimulus_ids
from service.studies.stimuli import StimulusBody, bundle, stimulus_body
from service.web.deps import DbSession

__all__ = ["MAX_STIMULUS_ID", "bundle_response", "router", "stimulus_response"]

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


@router.get(
    "/sessions/{token}/stimuli.json",
    responses={
        200: {"description": "{stimuli: [clip, ...]}: each clip as /stimuli/{id}.json gives it"},
        404: {"description": "Unknown token, or a study that is not open or paused"},
    },
)
def get_session_stimuli(
    token: str,
    db: DbSession,
    accept_encoding: Annotated[str | None, Header()] = None,
) -> Response:
    """Every clip of a session in one download, in trial order, each once.

    The participant page fetches it right after sign-up, so no trial waits for its clip; each
    trial's `stimulus_url` gives the same clip alone.
    """
    bodies = [stimulus_body(db, stimulus_id) for stimulus_id in session_stimulus_ids(db, token)]
    return bundle_response(bodies, accept_encoding)


def bundle_response(bodies: list[StimulusBody], accept_encoding: str | None) -> Response:
    """A session's bundle as a response, gzipped when accepted (shared with the lane)."""
    use_gzip = _accepts_gzip(accept_encoding)
    # The clips of a session never change; the token in the URL makes the answer private.
    headers = {"Cache-Control": "private, max-age=86400", "Vary": "Accept-Encoding"}
    if use_gzip:
        headers["Content-Encoding"] = "gzip"
    return Response(bundle(bodies, gzip=use_gzip), media_type="application/json",
                    headers=headers)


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
