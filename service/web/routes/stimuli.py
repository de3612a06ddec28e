"""Stimulus joint positions for the player (public for open and paused studies)."""

from __future__ import annotations

from typing import Annotated

import orjson
from fastapi import APIRouter, Path, Response

from service.studies.stimuli import stimulus_payload
from service.web.deps import DbSession

router = APIRouter(prefix="/api/v1", tags=["participant"])

# A 32-bit integer column on both databases: a larger number is a 422, never a 500.
StimulusId = Annotated[int, Path(ge=1, le=2**31 - 1)]


@router.get(
    "/stimuli/{stimulus_id}.json",
    responses={200: {"description": "{id, fps, n_frames, joint_names, joints: T x 16 x 3}"}},
)
def get_stimulus(stimulus_id: StimulusId, db: DbSession) -> Response:
    """One gait: frames per second and joint positions (metres, y up, canonical joint order)."""
    payload = stimulus_payload(db, stimulus_id)
    body = orjson.dumps(payload, option=orjson.OPT_SERIALIZE_NUMPY)
    # Stimuli never change once imported.
    return Response(
        body, media_type="application/json", headers={"Cache-Control": "public, max-age=3600"}
    )
