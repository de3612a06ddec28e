"""The access log without participants' secrets and identifiers.

A session token travels in the URL path (``/api/v1/sessions/{token}/...``): it is the bearer
credential that lets anyone answer in that participant's name, and uvicorn's access log wrote
every one to disk. The entry page's query carries the platforms' worker ids (MTurk's
``workerId``, Prolific's ``PROLIFIC_PID``), which identify a person. Both are replaced by
``…`` in the logged request line; the rest of the line (method, route, status, client) stays,
so the log still says what happened.
"""

from __future__ import annotations

import copy
import logging
import re
from typing import Any

from uvicorn.config import LOGGING_CONFIG

__all__ = ["RedactParticipantSecrets", "log_config", "redact_path"]

REDACTED = "…"
_TOKEN_IN_PATH = re.compile(r"(/api/v1/sessions/)[^/?#]+")
# The platforms' ids in an entry URL (INTERFACES.md): worker, assignment, HIT, study, session.
_IDS_IN_QUERY = re.compile(
    r"([?&](?:workerId|assignmentId|hitId|PROLIFIC_PID|STUDY_ID|SESSION_ID)=)[^&#]*"
)


def redact_path(full_path: str) -> str:
    """``full_path`` (path and query) with session tokens and platform ids replaced."""
    path = _TOKEN_IN_PATH.sub(rf"\g<1>{REDACTED}", full_path)
    return _IDS_IN_QUERY.sub(rf"\g<1>{REDACTED}", path)


class RedactParticipantSecrets(logging.Filter):
    """For uvicorn's access records: ``args`` are (client, method, full path, version, status)."""

    def filter(self, record: logging.LogRecord) -> bool:
        args = record.args
        if isinstance(args, tuple) and len(args) == 5:
            record.args = (args[0], args[1], redact_path(str(args[2])), args[3], args[4])
        return True


def log_config() -> dict[str, Any]:
    """uvicorn's logging configuration with the access handler filtered."""
    config = copy.deepcopy(LOGGING_CONFIG)
    config.setdefault("filters", {})["redact_participant_secrets"] = {
        "()": RedactParticipantSecrets,
    }
    config["handlers"]["access"]["filters"] = ["redact_participant_secrets"]
    return config
