"""Reading MTurk, Prolific and direct entries from a study link's query string."""

from __future__ import annotations

import pytest

from service.errors import BadRequest
from service.web.participant_entry import MTURK_PREVIEW_ASSIGNMENT, parse_entry


def test_no_parameters_is_a_direct_visitor() -> None:
    entry = parse_entry({})
    assert (entry.platform, entry.worker_id, entry.preview) == ("direct", None, False)
    assert entry.platform_ids == {}
    assert entry.mturk_submit_url is None


def test_mturk_assignment_keeps_every_id_and_builds_the_submit_url() -> None:
    entry = parse_entry(
        {
            "workerId": "A1B2C3",
            "assignmentId": "3XYZ",
            "hitId": "HIT9",
            "turkSubmitTo": "https://workersandbox.mturk.com",
        }
    )
    assert entry.platform == "mturk"
    assert entry.worker_id == "A1B2C3"
    assert entry.platform_ids == {
        "assignment_id": "3XYZ",
        "hit_id": "HIT9",
        "turk_submit_to": "https://workersandbox.mturk.com",
    }
    assert entry.mturk_submit_url == "https://workersandbox.mturk.com/mturk/externalSubmit"


def test_mturk_preview_allocates_no_worker() -> None:
    entry = parse_entry({"assignmentId": MTURK_PREVIEW_ASSIGNMENT, "hitId": "HIT9"})
    assert entry.preview is True
    assert entry.worker_id is None


@pytest.mark.parametrize(
    "target", ["https://evil.example", "http://www.mturk.com", "https://www.mturk.com.evil.io"]
)
def test_mturk_submit_target_must_be_an_mturk_host(target: str) -> None:
    with pytest.raises(BadRequest, match=r"turkSubmitTo is .*allowed are https://www\.mturk\.com"):
        parse_entry({"workerId": "W", "assignmentId": "A", "turkSubmitTo": target})


def test_mturk_without_worker_id_names_what_is_missing() -> None:
    with pytest.raises(BadRequest, match="needs workerId; received assignmentId"):
        parse_entry({"assignmentId": "A"})


def test_prolific_ids_are_read() -> None:
    entry = parse_entry({"PROLIFIC_PID": "p1", "STUDY_ID": "s1", "SESSION_ID": "x1"})
    assert (entry.platform, entry.worker_id) == ("prolific", "p1")
    assert entry.platform_ids == {"prolific_study_id": "s1", "prolific_session_id": "x1"}


def test_prolific_without_pid_is_refused() -> None:
    with pytest.raises(BadRequest, match="needs PROLIFIC_PID"):
        parse_entry({"STUDY_ID": "s1"})


def test_mixed_platforms_are_refused() -> None:
    with pytest.raises(BadRequest, match=r"both MTurk .* and Prolific"):
        parse_entry({"workerId": "W", "assignmentId": "A", "PROLIFIC_PID": "P"})


def test_overlong_and_control_character_ids_are_refused() -> None:
    with pytest.raises(BadRequest, match="workerId is 201 characters long; at most 200"):
        parse_entry({"workerId": "w" * 201, "assignmentId": "A"})
    with pytest.raises(BadRequest, match="PROLIFIC_PID contains control characters"):
        parse_entry({"PROLIFIC_PID": "p\x00q"})


def test_blank_parameters_count_as_absent() -> None:
    assert parse_entry({"workerId": "  ", "PROLIFIC_PID": ""}).platform == "direct"
