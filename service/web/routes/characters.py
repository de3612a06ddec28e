"""GET /api/v1/characters: the paper's Algorithm 1 (a labelled gait of a chosen dominance)."""

from __future__ import annotations

from typing import Annotated, Literal

import orjson
from fastapi import APIRouter, Query
from fastapi.responses import Response

from service.errors import Unprocessable
from service.modeling.characters import choose_character
from service.web.deps import DbSession

__all__ = ["MAX_SEED", "router"]

# numpy's generators take any non-negative integer; the bound keeps a seed one that every
# client can send and repeat exactly (a JavaScript number is an exact integer up to 2**53).
MAX_SEED = 2**53

router = APIRouter(tags=["characters"])


@router.get(
    "/api/v1/characters",
    summary="A labelled gait of the chosen dominance level (Algorithm 1)",
    responses={
        200: {"description": "The chosen gait: ids, label, fps and frames (T x 16 x 3, metres)"},
        404: {"description": "No labelled gait of that level meets the requirement; says why"},
        422: {"description": "A bad query parameter; `detail` names it and what is allowed"},
    },
)
def characters(
    db: DbSession,
    level: Annotated[Literal["HS", "S", "N", "D", "HD"], Query(description="Dominance level")],
    max_speed: Annotated[
        float | None,
        Query(
            ge=0,
            allow_inf_nan=False,
            description="Walking speed limit in m/s (the paper's f(G)): a finite number >= 0",
        ),
    ] = None,
    seed: Annotated[
        int | None,
        Query(ge=0, le=MAX_SEED, description=f"Seed for a reproducible choice, 0 to {MAX_SEED}"),
    ] = None,
    study: Annotated[
        str | None, Query(description="Choose among this study's latest labels instead")
    ] = None,
) -> Response:
    """Pick one labelled gait of `level` uniformly at random among those walking at most
    `max_speed` m/s. The candidates are the labels the active model was trained on, or the
    latest labels of `study`. The answer carries `fps` and `frames` (T x 16 x 3, metres, y up,
    canonical joint order): at time t a character shows frame floor(t * fps) mod T."""
    try:
        choice = choose_character(db, level=level, max_speed=max_speed, seed=seed, study=study)
    except ValueError as exc:  # the core's own check of level, max_speed or seed
        raise Unprocessable(f"query: {exc}") from exc
    return Response(
        orjson.dumps(choice.to_json(), option=orjson.OPT_SERIALIZE_NUMPY),
        media_type="application/json",
    )
