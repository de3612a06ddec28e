"""Who is arriving at a study link: MTurk, Prolific or a direct visitor.

The recruiting platforms append their ids to the study URL (INTERFACES.md, "Participant entry
page"): MTurk ``workerId, assignmentId, hitId, turkSubmitTo`` (``assignmentId`` is
``ASSIGNMENT_ID_NOT_AVAILABLE`` while a worker previews the HIT), Prolific ``PROLIFIC_PID,
STUDY_ID, SESSION_ID``. Without them the visitor is "direct" and the browser keeps a random id.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal

from service.errors import BadRequest

__all__ = [
    "MTURK_PREVIEW_ASSIGNMENT",
    "MTURK_SUBMIT_HOSTS",
    "Entry",
    "parse_entry",
]

MTURK_PREVIEW_ASSIGNMENT = "ASSIGNMENT_ID_NOT_AVAILABLE"
# The completion form posts the participant's code to turkSubmitTo, a URL taken from the query
# string; only MTurk's own hosts are accepted, so a forged link cannot send it elsewhere.
MTURK_SUBMIT_HOSTS = ("https://www.mturk.com", "https://workersandbox.mturk.com")
MAX_ID_LENGTH = 200

_MTURK_PARAMS = ("workerId", "assignmentId", "hitId", "turkSubmitTo")
_PROLIFIC_PARAMS = ("PROLIFIC_PID", "STUDY_ID", "SESSION_ID")

Platform = Literal["mturk", "prolific", "direct"]


@dataclass(frozen=True)
class Entry:
    """The platform and ids of an arriving participant.

    ``platform_ids`` are the extra fields sent with session creation (the participant API's
    names); ``mturk_submit_url`` is where the completion form posts, for MTurk only.
    """

    platform: Platform
    worker_id: str | None
    preview: bool = False
    platform_ids: dict[str, str] = field(default_factory=dict)
    mturk_submit_url: str | None = None


def _clean(params: Mapping[str, str], name: str) -> str | None:
    value = params.get(name)
    if value is None:
        return None
    value = value.strip()
    if not value:
        return None
    if len(value) > MAX_ID_LENGTH:
        raise BadRequest(
            f"{name} is {len(value)} characters long; at most {MAX_ID_LENGTH} are allowed"
        )
    if any(ord(ch) < 32 or ord(ch) == 127 for ch in value):
        raise BadRequest(f"{name} contains control characters; only printable text is allowed")
    return value


def _mturk_submit_url(turk_submit_to: str | None) -> str | None:
    if turk_submit_to is None:
        return None
    base = turk_submit_to.rstrip("/")
    if base not in MTURK_SUBMIT_HOSTS:
        raise BadRequest(
            f"turkSubmitTo is {turk_submit_to!r}; allowed are {', '.join(MTURK_SUBMIT_HOSTS)}"
        )
    return f"{base}/mturk/externalSubmit"


def parse_entry(params: Mapping[str, str]) -> Entry:
    """Read the platform and ids from a study link's query parameters.

    Raises
    ------
    BadRequest
        When ids are missing, too long, contain control characters, mix platforms, or
        ``turkSubmitTo`` is not one of MTurk's hosts; the message names the parameter.
    """
    mturk = {name: _clean(params, name) for name in _MTURK_PARAMS}
    prolific = {name: _clean(params, name) for name in _PROLIFIC_PARAMS}
    has_mturk = any(v is not None for v in mturk.values())
    has_prolific = any(v is not None for v in prolific.values())
    if has_mturk and has_prolific:
        raise BadRequest(
            "the link carries both MTurk (workerId, assignmentId, ...) and Prolific "
            "(PROLIFIC_PID, ...) parameters; expected those of one platform"
        )
    if has_mturk:
        assignment = mturk["assignmentId"]
        if assignment == MTURK_PREVIEW_ASSIGNMENT:
            return Entry(platform="mturk", worker_id=None, preview=True)
        missing = [n for n in ("workerId", "assignmentId") if mturk[n] is None]
        if missing:
            raise BadRequest(
                f"an MTurk link needs {' and '.join(missing)}; received "
                f"{', '.join(n for n in _MTURK_PARAMS if mturk[n] is not None) or 'none'}"
            )
        ids = {
            "assignment_id": mturk["assignmentId"],
            "hit_id": mturk["hitId"],
            "turk_submit_to": mturk["turkSubmitTo"],
        }
        return Entry(
            platform="mturk",
            worker_id=mturk["workerId"],
            platform_ids={k: v for k, v in ids.items() if v is not None},
            mturk_submit_url=_mturk_submit_url(mturk["turkSubmitTo"]),
        )
    if has_prolific:
        if prolific["PROLIFIC_PID"] is None:
            raise BadRequest(
                "a Prolific link needs PROLIFIC_PID; received STUDY_ID/SESSION_ID only"
            )
        ids = {
            "prolific_study_id": prolific["STUDY_ID"],
            "prolific_session_id": prolific["SESSION_ID"],
        }
        return Entry(
            platform="prolific",
            worker_id=prolific["PROLIFIC_PID"],
            platform_ids={k: v for k, v in ids.items() if v is not None},
        )
    return Entry(platform="direct", worker_id=None)
