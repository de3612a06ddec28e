"""Use cases of the participant journey with explicit clocks: abandonment, release, resume."""

from __future__ import annotations

from collections.abc import Callable
from datetime import UTC, datetime, timedelta

import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from service.db.models.study import Participant, Stimulus, StimulusAllocation, Study
from service.errors import Conflict, NotFound
from service.studies import sessions
from service.studies.sessions import AnswerIn, SignUp

T0 = datetime(2026, 12, 12, 10, 0, tzinfo=UTC)
RATINGS = {"submissive": 3, "withdrawn": 3, "dominant": 3, "confident": 3}


def _counts(db: Session, slug: str) -> dict[str, int]:
    rows = db.execute(
        select(Stimulus.gait_id, StimulusAllocation.n_allocated)
        .join(StimulusAllocation, StimulusAllocation.stimulus_id == Stimulus.id)
        .join(Study, Study.id == Stimulus.study_id)
        .where(Study.slug == slug)
    )
    return {str(gait_id): int(n) for gait_id, n in rows}


def _participant(db: Session, slug: str, worker: str) -> Participant:
    return db.scalars(
        select(Participant).join(Study).where(Study.slug == slug, Participant.worker_id == worker)
    ).one()


@pytest.fixture
def slug(sessionmaker_: sessionmaker[Session], study_factory: Callable[..., str]) -> str:
    # One dataset of 4 gaits, 2 per participant, 60 s abandonment, no attention check.
    return study_factory(
        sessionmaker_, "abandon", datasets=(("A", 4, 2),), attention_checks=0, abandon_after_s=60
    )


def test_an_abandoned_session_releases_its_gaits_at_the_next_sign_up(
    sessionmaker_: sessionmaker[Session], slug: str
) -> None:
    with sessionmaker_() as db:
        first = sessions.start_session(db, slug, SignUp("direct", "A"), now=T0, seed=1)
        held = {t.stimulus_url for t in first.trials}
        assert sum(_counts(db, slug).values()) == 2
        # 61 s of silence later, B signs up: A is released first, so B sees all counts at 0
        # and the total stays at 2 (B's), not 4.
        sessions.start_session(db, slug, SignUp("direct", "B"), now=T0 + timedelta(seconds=61))
        assert sum(_counts(db, slug).values()) == 2
        a = _participant(db, slug, "A")
        assert a.status == "abandoned"
        assert a.abandoned_at == T0 + timedelta(seconds=61)
        # A comes back: the same trials, counted again.
        again = sessions.start_session(
            db, slug, SignUp("direct", "A"), now=T0 + timedelta(seconds=120)
        )
        assert again.resumed and {t.stimulus_url for t in again.trials} == held
        assert _participant(db, slug, "A").status == "in_progress"
        assert sum(_counts(db, slug).values()) == 4


def test_activity_within_the_timeout_keeps_the_gaits(
    sessionmaker_: sessionmaker[Session], slug: str
) -> None:
    with sessionmaker_() as db:
        view = sessions.start_session(db, slug, SignUp("direct", "A"), now=T0, seed=2)
        assert view.token is not None
        sessions.submit_answer(
            db, view.token, view.trials[0].id, AnswerIn(RATINGS, 500),
            now=T0 + timedelta(seconds=50),
        )
        sessions.start_session(db, slug, SignUp("direct", "B"), now=T0 + timedelta(seconds=100))
        assert _participant(db, slug, "A").status == "in_progress"
        assert sum(_counts(db, slug).values()) == 4


def test_an_answer_after_abandonment_reactivates_the_session(
    sessionmaker_: sessionmaker[Session], slug: str
) -> None:
    with sessionmaker_() as db:
        view = sessions.start_session(db, slug, SignUp("direct", "A"), now=T0, seed=3)
        assert view.token is not None
        released = sessions.sweep_abandoned(db, now=T0 + timedelta(minutes=5))
        assert released == 1
        assert sum(_counts(db, slug).values()) == 0
        sessions.submit_answer(
            db, view.token, view.trials[0].id, AnswerIn(RATINGS, 500),
            now=T0 + timedelta(minutes=6),
        )
        assert _participant(db, slug, "A").status == "in_progress"
        assert sum(_counts(db, slug).values()) == 2


def test_the_sweep_leaves_completed_and_fresh_sessions_alone(
    sessionmaker_: sessionmaker[Session], slug: str
) -> None:
    with sessionmaker_() as db:
        done = sessions.start_session(db, slug, SignUp("direct", "DONE"), now=T0, seed=4)
        assert done.token is not None
        for trial in done.trials:
            sessions.submit_answer(db, done.token, trial.id, AnswerIn(RATINGS, 1), now=T0)
        sessions.complete_session(db, done.token, now=T0)
        sessions.start_session(db, slug, SignUp("direct", "FRESH"), now=T0 + timedelta(hours=1))
        assert sessions.sweep_abandoned(db, now=T0 + timedelta(hours=1, seconds=30)) == 0
        assert _participant(db, slug, "DONE").status == "completed"
        assert sum(_counts(db, slug).values()) == 4


def test_worker_status_tells_the_entry_page_what_to_show(
    sessionmaker_: sessionmaker[Session], slug: str
) -> None:
    with sessionmaker_() as db:
        assert sessions.worker_status(db, slug, "prolific", "P1") is None
        view = sessions.start_session(db, slug, SignUp("prolific", "P1"), now=T0)
        assert sessions.worker_status(db, slug, "prolific", "P1") == "in_progress"
        assert view.token is not None
        for trial in view.trials:
            sessions.submit_answer(db, view.token, trial.id, AnswerIn(RATINGS, 1), now=T0)
        sessions.complete_session(db, view.token, now=T0)
        assert sessions.worker_status(db, slug, "prolific", "P1") == "completed"
        with pytest.raises(NotFound):
            sessions.worker_status(db, "no-such-study", "prolific", "P1")


def test_a_closed_study_refuses_answers_and_resumes(
    sessionmaker_: sessionmaker[Session], slug: str
) -> None:
    from service.studies.setup import set_study_status

    with sessionmaker_() as db:
        view = sessions.start_session(db, slug, SignUp("direct", "A"), now=T0)
        assert view.token is not None
        set_study_status(db, slug, "closed")
        with pytest.raises(Conflict, match="closed"):
            sessions.submit_answer(db, view.token, view.trials[0].id, AnswerIn(RATINGS, 1))
        with pytest.raises(Conflict, match="closed"):
            sessions.start_session(db, slug, SignUp("direct", "A"))


def test_a_study_without_gaits_cannot_allocate(
    sessionmaker_: sessionmaker[Session], study_factory: Callable[..., str]
) -> None:
    empty = study_factory(sessionmaker_, "empty", datasets=(("A", 0, 2),))
    with sessionmaker_() as db, pytest.raises(Conflict, match="cannot allocate"):
        sessions.start_session(db, empty, SignUp("direct", "A"))


def test_the_same_seed_gives_the_same_trials(
    sessionmaker_: sessionmaker[Session], study_factory: Callable[..., str]
) -> None:
    one = study_factory(sessionmaker_, "seed", datasets=(("A", 8, 3),), attention_checks=1)
    with sessionmaker_() as db:
        a = sessions.start_session(db, one, SignUp("direct", "A"), now=T0, seed=42)
        b = sessions.start_session(db, one, SignUp("direct", "B"), now=T0, seed=42)
        # Same seed, different counts (A holds 3 gaits): B avoids A's gaits.
        a_gaits = {t.stimulus_url for t in a.trials if t.kind == "rating"}
        b_gaits = {t.stimulus_url for t in b.trials if t.kind == "rating"}
        assert not a_gaits & b_gaits
        assert [t.kind for t in a.trials] == [t.kind for t in b.trials]
