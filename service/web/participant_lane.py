"""The participant lane: a study's requests served without the framework's cost.

A participant's session is a sign-up, one download of the session's clips, one answer per trial
and the completion: about 16 requests. Through FastAPI each paid the middleware stack,
dependency injection, two or three thread-pool hops and the ORM: 50-70 ms of CPU per
participant, which capped a process near 15 participants per second (BENCHMARKS.md). This ASGI
app sits in front of FastAPI's whole middleware stack and answers the *common case* of each of
them on the event loop, with a few hand-written statements (``service.studies.lane``):

* ``POST /api/v1/studies/{slug}/sessions``: a new worker's sign-up to an open study;
* ``GET /api/v1/sessions/{token}/stimuli.json``: the session's clips in one bundle, when every
  one is in the cache (assembled from their compressed pieces, ``service.gzip_pieces``);
* ``GET /api/v1/stimuli/{id}.json``: a clip of a running study already in the cache;
* ``POST /api/v1/sessions/{token}/trials/{trial_id}/response``: a valid first answer to a trial
  of a session in progress;
* ``POST /api/v1/sessions/{token}/complete``: a session whose trials are all answered.

Everything else (a malformed body, an unknown token, a resume, a duplicate or conflicting
answer, a closed study, a clip not yet cached, any expected or database error) goes to the
FastAPI routes unchanged, with the body the lane read handed on; nothing the lane began is kept
(it rolls back first). The routes stay the reference implementation, the only source of error
answers and the OpenAPI description; with ``DEMEANOR_PARTICIPANT_LANE=false`` they serve
everything, and tests compare the two paths' answers and rows.

On SQLite the lane's database work runs synchronously on the event loop, one unit of work at a
time, on connections that never wait for a lock: the lane takes this process' write lock only
when free and has no busy timeout. When it would wait, the request goes to the reference path,
which waits in a worker thread; the loop never blocks on the lock, so a thread holding it is
never blocked by the loop it needs. The writing units of work of one turn of the event loop
share one transaction, each in a savepoint of its own, committed at the start of the next turn
(group commit, ``_SqliteBatch``): with ``synchronous=FULL`` (``service.db.engine``) every commit
waits for the disk, and one wait then serves every answer, sign-up and completion that arrived
together. The commit runs in a thread of its own (sqlite3 lets go of the GIL while it waits),
so the loop goes on reading, checking and answering requests meanwhile; the writing units that
arrive during the commit wait for it and form the next batch (on the loop, the commit's wait
took a third of its time at 8 concurrent participants). Their responses are sent only after
that commit; a unit that fails rolls back its savepoint alone and is handed on, and a failed
commit hands on every unit of the batch, having written nothing. On PostgreSQL each unit of
work runs on the event loop on one of the lane's asyncpg connections (``service.db.awaiting``):
every round trip, every wait for a row lock and the commit's wait for the WAL suspend that unit
alone, and the loop serves the process' other requests meanwhile, whether the database is on
this machine or another. A study's sign-ups there are allocated in groups under one lock
(``LaneDatabase.sign_up``), and the answers, the bundles' reads and the completions of
different sessions that arrive together share one statement each (``store_answer``,
``session_stimuli``, ``complete``).
"""

from __future__ import annotations

import asyncio
import logging
import re
import sqlite3
from collections.abc import Awaitable, Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar, overload

import orjson
from pydantic import BaseModel, ValidationError
from sqlalchemy import Engine
from sqlalchemy.engine import Connection
from starlette.responses import Response
from starlette.types import ASGIApp, Receive, Scope, Send

from service.db.awaiting import AwaitingConnection, connect_awaiting, run_awaiting
from service.db.base import utcnow
from service.db.engine import sqlite_write_lock
from service.db.repositories import lane as lane_repo
from service.db.repositories.lane import LaneConnection
from service.errors import DemeanorError
from service.studies import lane as lane_cases
from service.studies import sessions, stimuli
from service.studies.tokens import hash_token
from service.web.asgi_parts import LeanJSONResponse, read_body, replay, request_headers
from service.web.routes.participant_api import answer_ack
from service.web.routes.stimuli import MAX_STIMULUS_ID, bundle_response, stimulus_response
from service.web.schemas.participant import AnswerBody, SessionCreate
from service.web.schemas.text import MAX_SLUG_LENGTH

__all__ = ["LaneDatabase", "ParticipantLane"]

_log = logging.getLogger(__name__)
T = TypeVar("T")

_SIGN_UP_PATH = re.compile(r"/api/v1/studies/([^/]+)/sessions")
_ANSWER_PATH = re.compile(r"/api/v1/sessions/([^/]+)/trials/([0-9]{1,10})/response")
_COMPLETE_PATH = re.compile(r"/api/v1/sessions/([^/]+)/complete")
_STIMULUS_PATH = re.compile(r"/api/v1/stimuli/([0-9]{1,10})\.json")
_BUNDLE_PATH = re.compile(r"/api/v1/sessions/([^/]+)/stimuli\.json")
_MAX_ID = 2**31 - 1
# PostgreSQL: how many asyncpg connections of its own the lane opens per process, beside the
# engine's pool (at most this many of its units of work run at once; more wait for one), and
# how long a unit of work waits for a row lock before the request goes to the reference path.
LANE_POSTGRES_CONNECTIONS = 8
_PG_LOCK_TIMEOUT = "2s"


# PostgreSQL: at most this many sign-ups of one study share a unit of work, and at most this
# many such units of a study run at once in a process (``LaneDatabase.sign_up``).
MAX_GROUPED_SIGN_UPS = 32
SIGN_UP_GROUPS_IN_FLIGHT = 2
# PostgreSQL: the same for answers, each of another session (``LaneDatabase.store_answer``).
MAX_GROUPED_ANSWERS = 64
ANSWER_GROUPS_IN_FLIGHT = 3
# PostgreSQL: the same for the bundles' reads (``LaneDatabase.session_stimuli``) and the
# completions (``LaneDatabase.complete``).
MAX_GROUPED_BUNDLES = 64
BUNDLE_GROUPS_IN_FLIGHT = 2
MAX_GROUPED_COMPLETIONS = 64
COMPLETION_GROUPS_IN_FLIGHT = 2

R = TypeVar("R")  # a grouped request
V = TypeVar("V")  # its result


@dataclass(eq=False)
class _GroupQueue(Generic[R, V]):
    """Requests of one kind (a study's sign-ups, the answers, the bundles' reads, the
    completions) in this process waiting for their group, and the tasks running the groups
    (none when none is waiting)."""

    loop: asyncio.AbstractEventLoop
    waiting: list[tuple[R, asyncio.Future[V | None]]] = field(default_factory=list)
    draining: set[asyncio.Task[None]] = field(default_factory=set)
    # The keys of the requests in the groups under way (``_GroupKind.key``).
    busy: set[object] = field(default_factory=set)


@dataclass(frozen=True)
class _GroupKind(Generic[R, V]):
    """How requests of one kind are grouped: at most ``limit`` in a unit of work (in a
    transaction if ``transaction``), ``in_flight`` such units at once, no two with the same
    ``key`` under way at once (None: no such rule), and ``work``, a group's unit of work (a
    result per request, or None for all of them)."""

    limit: int
    in_flight: int
    transaction: bool
    key: Callable[[R], object] | None
    work: Callable[[LaneConnection, list[R]], list[V | None] | None]


@dataclass(eq=False)
class _SqliteBatch:
    """The lane's open SQLite transaction: the writing units of work of one turn of the event
    loop, each in a savepoint, committed together (in the commit thread) from the start of the
    next turn. ``committed`` tells their requests whether the commit succeeded; ``broken`` marks
    a transaction that a failure left unusable (it is rolled back instead)."""

    connection: Connection
    committed: asyncio.Future[bool]
    broken: bool = False
    units: int = 0


class LaneDatabase:
    """The lane's connections (opened on first use, replaced after an error), and counters.

    SQLite: one unit of work at a time on the event loop, on one connection of the engine's (no
    pool checkout, no pre-ping per request); it never waits for a lock, and the writing ones of
    one turn of the loop are committed together (module docstring). PostgreSQL: up to
    ``LANE_POSTGRES_CONNECTIONS`` units of work at once, each on an idle asyncpg connection of
    the lane's own (``service.db.awaiting``), suspended while the database answers, so that
    commits overlap and the database groups them. Before, the units of work ran synchronously
    on the loop (a local database) or in worker threads (elsewhere): at the same throughput,
    a lock wait then stalled the whole process, or every request paid two thread hops
    (BENCHMARKS.md).

    ``served`` counts the requests the lane answered by route, ``handed_on`` those it passed to
    the reference routes.
    """

    def __init__(self, engine: Engine) -> None:
        self.engine = engine
        self.database_url = str(engine.url)
        sqlite = engine.dialect.name == "sqlite"
        self._write_lock = sqlite_write_lock(engine) if sqlite else None
        # SQLite: the idle connection (one, as units of work run one at a time).
        self._idle: list[Connection] = []
        # PostgreSQL: the idle asyncpg connections, and how many may be in use (per loop).
        self._awaiting = engine.dialect.name == "postgresql"
        self._idle_awaiting: list[AwaitingConnection] = []
        self._slots: asyncio.Semaphore | None = None
        self._slots_loop: asyncio.AbstractEventLoop | None = None
        self._closing: set[asyncio.Task[None]] = set()
        # SQLite: the batch open for units of work, and the one being committed (in
        # ``_committer``, one thread: a connection commits one batch at a time).
        self._batch: _SqliteBatch | None = None
        self._committing: _SqliteBatch | None = None
        self._committer: ThreadPoolExecutor | None = None
        # PostgreSQL: per group key (a study's sign-ups, the answers, the bundles' reads, the
        # completions), the requests waiting for its next group (``_grouped``).
        self._group_queues: dict[tuple[str, str], _GroupQueue[Any, Any]] = {}
        # SQLite: how many batches were committed and how many units of work they carried.
        self.batches_committed = 0
        self.units_committed = 0
        # PostgreSQL: how many groups of each kind ran, and how many requests they carried.
        self.groups_run: dict[str, int] = {"sign_up": 0, "answer": 0, "bundle": 0,
                                           "complete": 0}
        self.requests_grouped: dict[str, int] = dict.fromkeys(self.groups_run, 0)
        self.served: dict[str, int] = dict.fromkeys(_ROUTES, 0)
        self.handed_on: dict[str, int] = dict.fromkeys(_ROUTES, 0)

    @overload
    async def run(
        self, work: Callable[[LaneConnection], lane_repo.AfterCommit[T] | None], *, write: bool,
        one_write: bool = False,
    ) -> T | None: ...

    @overload
    async def run(
        self, work: Callable[[LaneConnection], T | None], *, write: bool, one_write: bool = False
    ) -> T | None: ...

    async def run(
        self, work: Callable[[LaneConnection], Any], *, write: bool, one_write: bool = False
    ) -> Any:
        """``work`` in one unit of work: committed when it returns a result, rolled back when
        it returns None or raises (then None: hand the request on). A result ``AfterCommit``
        is kept only if it is ``confirmed()`` (once the commit has returned; on SQLite, where
        its statements have run already, before).

        On PostgreSQL a unit of work that only reads (``write=False``), or whose reads are
        followed by a single writing statement (``one_write=True``: an answer, a completion),
        runs without a transaction of its own: each statement is atomic, and at PostgreSQL's
        READ COMMITTED a transaction would give the reads before the write no other snapshot
        than their own. That saves BEGIN's and COMMIT's two round trips."""
        if self._awaiting:
            return await self._awaiting_unit(work, write and not one_write)
        if write:
            return await self._in_batch(work)
        return self._unit(work)

    def _unit(self, work: Callable[[LaneConnection], Any]) -> Any:
        # SQLite's reads. The transaction is the driver's own (BEGIN, COMMIT or ROLLBACK on the
        # DBAPI connection): SQLAlchemy's begin and commit, with their events, cost a tenth of
        # an answer.
        try:
            connection = self._take()
        except Exception:  # the database is unreachable: the reference path says so
            _log.debug("participant lane: no connection", exc_info=True)
            return None
        raw: Any = connection.connection.dbapi_connection
        result, usable = _finish_unit(work, connection, raw.commit, raw.rollback)
        if usable:
            self._give(connection)
        else:
            self._discard(connection)
        return result

    async def _awaiting_unit(
        self, work: Callable[[LaneConnection], Any], transaction: bool
    ) -> Any:
        """PostgreSQL: ``work`` on an idle asyncpg connection, in a greenlet (see
        ``service.db.awaiting``), in a transaction if asked; None to hand the request on."""
        slots = self._slots_of_this_loop()
        await slots.acquire()
        try:
            connection = (self._idle_awaiting.pop() if self._idle_awaiting
                          else await connect_awaiting(self.engine, lock_timeout=_PG_LOCK_TIMEOUT,
                                                 setup=lane_repo.POSTGRES_CONNECTION_SETUP))
        except Exception:  # the database is unreachable: the reference path says so
            slots.release()
            _log.debug("participant lane: no connection", exc_info=True)
            return None
        except BaseException:  # the request was cancelled while its connection was opened
            slots.release()
            raise

        def unit() -> tuple[Any, bool]:
            if transaction:
                connection.begin()
            return _finish_unit(work, connection, connection.commit, connection.rollback)

        result, usable = None, False
        try:
            result, usable = await run_awaiting(unit)
        except Exception:  # BEGIN failed: the connection broke
            _log.debug("participant lane: request handed on after an error", exc_info=True)
        finally:  # also when the request is cancelled meanwhile
            slots.release()
            if usable:
                self._idle_awaiting.append(connection)
            else:
                self._close_later(connection)
        return result

    @property
    def groups_sign_ups(self) -> bool:
        """Whether sign-ups and answers are grouped (``sign_up``, ``store_answer``: PostgreSQL)
        rather than one unit of work each."""
        return self._awaiting

    async def sign_up(self, slug: str, request: sessions.SignUp) -> sessions.SessionView | None:
        """PostgreSQL: ``request``'s sign-up to study ``slug``, allocated together with the
        others of this process that wait for the study's lock meanwhile; its view, or None to
        hand it on.

        A study's sign-ups are serialised by its row lock, which each holds for a few round
        trips, each waiting for a busy event loop to resume it: one holder at a time was the
        limit of a study's sign-ups per second (BENCHMARKS.md). So at most
        ``SIGN_UP_GROUPS_IN_FLIGHT`` units of work per study and process are under way (two: one
        can wait at the lock, ready, while the other holds it); the sign-ups that arrive
        meanwhile queue here, and the next unit takes up to ``MAX_GROUPED_SIGN_UPS`` of them
        under one lock (``lane_cases.try_sign_ups``), the way group commit serves SQLite's
        writes."""

        def work(
            connection: LaneConnection, requests: list[sessions.SignUp]
        ) -> list[sessions.SessionView | None] | None:
            return lane_cases.try_sign_ups(connection, slug, requests, utcnow())

        kind = _GroupKind(MAX_GROUPED_SIGN_UPS, SIGN_UP_GROUPS_IN_FLIGHT, True, None, work)
        return await self._grouped(("sign_up", slug), kind, request)

    async def store_answer(
        self, request: lane_cases.AnswerRequest
    ) -> sessions.AnswerOutcome | None:
        """A first answer stored: its outcome, or None to hand it on.

        PostgreSQL: stored together with the answers of other sessions that arrive while this
        process' answer groups are under way (at most ``ANSWER_GROUPS_IN_FLIGHT`` at once): up
        to ``MAX_GROUPED_ANSWERS``, one per session, in one statement, which commits them
        together (``lane_cases.try_store_new_answers``). One statement per answer cost the
        database a statement's start and a commit's WAL flush each, and the app a round trip
        and a unit of work, and answers are most of a participant's requests (BENCHMARKS.md).
        SQLite's answers share their commit through the batch already."""
        if not self._awaiting:
            return await self.run(
                lambda c: lane_cases.try_store_new_answers(c, [request])[0], write=True
            )
        return await self._grouped(("answer", ""), _ANSWER_GROUPS, request)

    async def session_stimuli(self, token_hash: str) -> lane_repo.SessionStimuli | None:
        """The bundle's facts of the session of ``token_hash`` (``lane_repo.session_stimuli``),
        or None to hand the request on.

        PostgreSQL: read together with the other sessions' whose bundles are asked for while
        this process' reads of them are under way (at most ``BUNDLE_GROUPS_IN_FLIGHT``), up
        to ``MAX_GROUPED_BUNDLES`` in one statement. Under a crowd the bundle's read was one
        statement in three or four a participant cost the database (BENCHMARKS.md)."""
        if not self._awaiting:
            return await self.run(
                lambda c: lane_repo.session_stimuli(c, token_hash), write=False
            )
        return await self._grouped(("bundle", ""), _BUNDLE_GROUPS, token_hash)

    async def complete(self, token: str) -> sessions.Completion | None:
        """The completion of the session of ``token`` (``lane_cases.try_complete``), or None to
        hand the request on. PostgreSQL: in one statement with the other sessions' that ask
        while this process' completions are under way, as the answers are."""
        if not self._awaiting:
            return await self.run(
                lambda c: lane_cases.try_complete(c, token, utcnow()), write=True,
                one_write=True,
            )
        return await self._grouped(("complete", ""), _COMPLETE_GROUPS, token)

    async def _grouped(
        self, key: tuple[str, str], kind: _GroupKind[R, V], request: R
    ) -> V | None:
        """``request``'s result from the next group of queue ``key`` that takes it (None to
        hand it on)."""
        loop = asyncio.get_running_loop()
        queue: _GroupQueue[R, V] | None = self._group_queues.get(key)
        if queue is None or queue.loop is not loop:
            queue = self._group_queues[key] = _GroupQueue(loop)
        future: asyncio.Future[V | None] = loop.create_future()
        queue.waiting.append((request, future))
        if len(queue.draining) < kind.in_flight:
            task = loop.create_task(self._drain(key, kind, queue))
            queue.draining.add(task)  # held until done: the loop keeps only weak references
            task.add_done_callback(queue.draining.discard)
        # shield: a request cancelled meanwhile must not cancel its group's unit of work.
        return await asyncio.shield(future)

    async def _drain(
        self, key: tuple[str, str], kind: _GroupKind[R, V], queue: _GroupQueue[R, V]
    ) -> None:
        group: list[tuple[R, asyncio.Future[V | None]]] = []
        finished = False
        try:
            while queue.waiting:
                group = _next_group(queue, kind)
                if not group:  # each waits for a busy key: its group takes it when done
                    break
                requests = [request for request, _ in group]

                def work(connection: LaneConnection, requests: list[R] = requests) -> Any:
                    return kind.work(connection, requests)

                try:
                    results = await self._awaiting_unit(work, kind.transaction)
                finally:
                    if kind.key is not None:
                        queue.busy.difference_update(kind.key(request) for request in requests)
                self.groups_run[key[0]] += 1
                self.requests_grouped[key[0]] += len(group)
                for (_, future), result in zip(group, results or [None] * len(group),
                                               strict=True):
                    if not future.done():
                        future.set_result(result)
            finished = True
        finally:
            if not finished:  # this task failed or was cancelled: hand on its group and the rest
                for _, future in group + queue.waiting:
                    if not future.done():
                        future.set_result(None)
                queue.waiting.clear()
            # No longer in flight, at once. Its done callback (which also covers a task
            # cancelled before it ran) comes a turn of the loop later, and a request that
            # arrived in between found every group's task counted, none of them to take it:
            # it waited for the next request of its kind, for a minute at the end of a run.
            queue.draining.discard(asyncio.current_task())
            # The last one out drops the queue: a key's queue lives only while it is used (a
            # client posting to many made-up slugs must not grow this dict).
            if not queue.draining and self._group_queues.get(key) is queue:
                del self._group_queues[key]

    def _slots_of_this_loop(self) -> asyncio.Semaphore:
        # One semaphore per event loop (a test may run each unit of work in a loop of its own).
        loop = asyncio.get_running_loop()
        if self._slots is None or self._slots_loop is not loop:
            self._slots = asyncio.Semaphore(LANE_POSTGRES_CONNECTIONS)
            self._slots_loop = loop
        return self._slots

    def _close_later(self, connection: AwaitingConnection) -> None:
        task = asyncio.get_running_loop().create_task(connection.aclose())
        self._closing.add(task)  # held until done: the loop keeps only weak references
        task.add_done_callback(self._closing.discard)

    async def _in_batch(self, work: Callable[[Connection], Any]) -> Any:
        """SQLite: ``work`` in a savepoint of the open batch (opened here if none is, once the
        batch being committed is done), its result once its batch has been committed; None to
        hand the request on."""
        while self._batch is None and self._committing is not None:
            # The write lock is this lane's own until that commit returns: wait for it, then
            # join the next batch (the first unit to wake opens it, the others of its turn join).
            await asyncio.shield(self._committing.committed)
        batch = self._batch or self._open_batch()
        if batch is None:
            return None
        outcome = self._in_savepoint(batch, work)
        if outcome is None:
            return None
        # shield: a request cancelled meanwhile must not cancel its batch-mates' commit.
        if not await asyncio.shield(batch.committed):
            return None
        return outcome.value if isinstance(outcome, lane_repo.AfterCommit) else outcome

    def _open_batch(self) -> _SqliteBatch | None:
        # The process' write lock is held from here to the batch's commit, as the engine's
        # begin hook holds it for the reference path, so the two paths' writers exclude each
        # other; taken only when free (module docstring).
        assert self._write_lock is not None
        try:
            connection = self._take()
        except Exception:  # the database is unreachable: the reference path says so
            _log.debug("participant lane: no connection", exc_info=True)
            return None
        if not self._write_lock.acquire(blocking=False):
            self._give(connection)  # taken: the reference path waits for it in a thread
            return None
        raw: Any = connection.connection.dbapi_connection
        try:
            raw.execute("BEGIN IMMEDIATE")  # another process' writer: SQLITE_BUSY
        except sqlite3.OperationalError:
            self._write_lock.release()
            self._give(connection)
            return None
        loop = asyncio.get_running_loop()
        batch = self._batch = _SqliteBatch(connection, loop.create_future())
        # Runs at the start of the loop's next turn, after every unit of this one.
        loop.call_soon(self._commit_batch, batch)
        return batch

    def _in_savepoint(self, batch: _SqliteBatch, work: Callable[[Connection], Any]) -> Any:
        """``work``'s outcome, kept in the batch; None (its savepoint rolled back) when it
        returns None, raises, or is an ``AfterCommit`` not confirmed (on SQLite its statements
        have run already, so that is known now)."""
        raw: Any = batch.connection.connection.dbapi_connection
        try:
            raw.execute("SAVEPOINT lane_unit")
        except Exception:
            _log.debug("participant lane: savepoint failed", exc_info=True)
            batch.broken = True
            return None
        try:
            outcome = work(batch.connection)
            if isinstance(outcome, lane_repo.AfterCommit) and not outcome.confirmed():
                outcome = None
        except DemeanorError:
            outcome = None  # an expected error: the reference path answers it
        except Exception:
            _log.debug("participant lane: request handed on after an error", exc_info=True)
            outcome = None
        try:
            if outcome is None:
                raw.execute("ROLLBACK TO lane_unit")
            raw.execute("RELEASE lane_unit")
        except Exception:  # the connection broke: nothing of this batch can be kept
            _log.debug("participant lane: leaving the savepoint failed", exc_info=True)
            batch.broken = True
            return None
        if outcome is not None:
            batch.units += 1
        return outcome

    def _commit_batch(self, batch: _SqliteBatch) -> None:
        """Start ``batch``'s commit in the commit thread; ``_committed`` ends it on the loop."""
        if self._batch is not batch:  # started already (``aclose`` does not wait for its turn)
            return
        self._batch = None
        if batch.broken:
            self._committed(batch, False)
            return
        if self._committer is None:
            self._committer = ThreadPoolExecutor(1, thread_name_prefix="demeanor-lane-commit")
        raw: Any = batch.connection.connection.dbapi_connection
        self._committing = batch
        commit = asyncio.get_running_loop().run_in_executor(self._committer, raw.commit)

        def done(finished: asyncio.Future[None]) -> None:
            failure = finished.exception()  # nothing cancels it: the future is this method's
            if failure is not None:  # e.g. the disk is full: the units are handed on
                _log.warning("participant lane: a batch's commit failed; its %d requests go "
                             "to the reference path", batch.units, exc_info=failure)
            self._committed(batch, failure is None)

        commit.add_done_callback(done)

    def _committed(self, batch: _SqliteBatch, committed: bool) -> None:
        """On the loop, once ``batch``'s commit has returned (or failed, or was not tried):
        its connection and the write lock given back, its units told."""
        assert self._write_lock is not None
        self._committing = None
        raw: Any = batch.connection.connection.dbapi_connection
        usable = committed
        if not committed:
            try:
                raw.rollback()
                usable = True
            except Exception:
                _log.debug("participant lane: rollback after a failed batch", exc_info=True)
        self._write_lock.release()
        if usable:
            self._give(batch.connection)
        else:
            self._discard(batch.connection)
        if committed:
            self.batches_committed += 1
            self.units_committed += batch.units
        if not batch.committed.done():
            batch.committed.set_result(committed)

    def _take(self) -> Connection:
        if self._idle:
            return self._idle.pop()
        connection = self.engine.connect()
        try:
            connection.exec_driver_sql("PRAGMA busy_timeout=0")  # never wait on the loop
            connection.commit()
        except BaseException:
            connection.close()
            raise
        return connection

    def _give(self, connection: Connection) -> None:
        self._idle.append(connection)

    def _discard(self, connection: Connection) -> None:
        """Drop a connection after an error (rolling back whatever it began)."""
        try:
            connection.invalidate()
            connection.close()
        except Exception:  # already broken: nothing more to release
            _log.debug("closing the lane's broken connection failed", exc_info=True)

    async def aclose(self) -> None:
        """Commit a batch that is due, let the commits and the groups under way finish, close
        every idle connection, and wait for those being closed after an error."""
        if self._batch is not None and self._committing is None:  # due at the next turn: now
            self._commit_batch(self._batch)
        while self._committing is not None or self._batch is not None:
            pending = self._committing or self._batch
            assert pending is not None
            await asyncio.shield(pending.committed)
        if self._committer is not None:
            self._committer.shutdown()
            self._committer = None
        # PostgreSQL: the groups under way finish first (they hold connections).
        loop = asyncio.get_running_loop()
        draining = [task for queue in self._group_queues.values() if queue.loop is loop
                    for task in queue.draining]
        if draining:
            await asyncio.gather(*draining, return_exceptions=True)
        idle, self._idle = self._idle, []
        for connection in idle:
            connection.close()
        awaiting, self._idle_awaiting = self._idle_awaiting, []
        for each in awaiting:
            await each.aclose()
        if self._closing:
            await asyncio.gather(*self._closing)


def _next_group(queue: _GroupQueue[R, V], kind: _GroupKind[R, V]) -> list[
    tuple[R, asyncio.Future[V | None]]
]:
    """Take the next group off ``queue``: the oldest waiting requests, up to the limit, none
    with the key of one taken before it or under way (those wait for a later group, in their
    order); the group's keys are marked busy until ``_drain`` has its results."""
    if kind.key is None:
        group = queue.waiting[:kind.limit]
        del queue.waiting[:kind.limit]
        return group
    group, left = [], []
    for entry in queue.waiting:
        key = kind.key(entry[0])
        if len(group) < kind.limit and key not in queue.busy:
            queue.busy.add(key)
            group.append(entry)
        else:
            left.append(entry)
    queue.waiting[:] = left
    return group


def _answer_token(request: lane_cases.AnswerRequest) -> object:
    return request.token


_ANSWER_GROUPS = _GroupKind(MAX_GROUPED_ANSWERS, ANSWER_GROUPS_IN_FLIGHT, False, _answer_token,
                            lane_cases.try_store_new_answers)
# Reads: two asks for one session's bundle may share a group.
_BUNDLE_GROUPS = _GroupKind(MAX_GROUPED_BUNDLES, BUNDLE_GROUPS_IN_FLIGHT, False, None,
                            lane_repo.sessions_stimuli)


def _complete_many(
    connection: LaneConnection, tokens: list[str]
) -> list[sessions.Completion | None]:
    return lane_cases.try_complete_many(connection, tokens, utcnow())


def _itself(token: str) -> object:
    return token


_COMPLETE_GROUPS = _GroupKind(MAX_GROUPED_COMPLETIONS, COMPLETION_GROUPS_IN_FLIGHT, False,
                              _itself, _complete_many)


def _finish_unit(
    work: Callable[[LaneConnection], Any],
    connection: LaneConnection,
    commit: Callable[[], None],
    rollback: Callable[[], None],
) -> tuple[Any, bool]:
    """Run ``work`` on ``connection`` and end its transaction: (the result to answer with or
    None to hand the request on, whether the connection can be used again)."""
    try:
        outcome = work(connection)
        if outcome is None:
            rollback()
            return None, True
        commit()
        if isinstance(outcome, lane_repo.AfterCommit):
            return (outcome.value if outcome.confirmed() else None), True
        return outcome, True
    except DemeanorError:  # an expected error: the reference path answers it
        try:
            rollback()
        except Exception:  # the connection broke meanwhile: drop it, not the request
            _log.debug("participant lane: rollback failed", exc_info=True)
            return None, False
        return None, True
    except Exception:
        _log.debug("participant lane: request handed on after an error", exc_info=True)
        return None, False


class ParticipantLane:
    """ASGI middleware: the common case of the participant API here, the rest to ``app``."""

    def __init__(self, app: ASGIApp, *, max_body_bytes: int) -> None:
        self.app = app
        self.max_body_bytes = max_body_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        route = _route(scope) if scope["type"] == "http" else None
        database = _lane_database(scope) if route is not None else None
        if route is None or database is None:
            await self.app(scope, receive, send)
            return
        name, found = route
        headers = request_headers(scope)
        body: bytes | None = b""
        try:
            if name == "stimulus":
                response = await self._stimulus(headers, database, int(found.group(1)))
            elif name == "bundle":
                response = await self._bundle(headers, database, found.group(1))
            elif name == "complete":  # its route reads no body either
                response = await self._complete(database, found.group(1))
            else:
                body = await self._small_json_body(headers, receive)
                if body is None:  # no declared length, too large, not JSON: the routes decide
                    database.handed_on[name] += 1
                    await self.app(scope, receive, send)
                    return
                response = await _HANDLERS[name](self, headers, database, found, body)
        except Exception:  # a bug, not a request's fault: the reference path still answers
            _log.exception("participant lane failed on %s; handed on", scope["path"])
            response = None
        if response is None:
            database.handed_on[name] += 1
            await self.app(scope, replay(body or b"", receive), send)
            return
        database.served[name] += 1
        await response(scope, receive, send)

    async def _small_json_body(
        self, headers: dict[bytes, bytes], receive: Receive
    ) -> bytes | None:
        declared = headers.get(b"content-length", b"")
        content_type = headers.get(b"content-type", b"")
        if (
            not content_type.startswith(b"application/json")
            or not declared.isdigit()
            or int(declared) > self.max_body_bytes
        ):
            return None
        return await read_body(receive)

    async def _sign_up(
        self, headers: dict[bytes, bytes], database: LaneDatabase, found: re.Match[str],
        body: bytes,
    ) -> _Response | None:
        slug = found.group(1)
        sign_up = _parse(SessionCreate, body)
        if sign_up is None or len(slug) > MAX_SLUG_LENGTH:
            return None
        user_agent = _text(headers.get(b"user-agent"))
        request = sessions.SignUp(**sign_up.model_dump(), user_agent=user_agent)
        if database.groups_sign_ups:
            view = await database.sign_up(slug, request)
        else:
            view = await database.run(
                lambda c: lane_cases.try_sign_up(c, slug, request, utcnow()), write=True
            )
        if view is None:
            return None
        # The view's fields are in SessionOut's order: the same bytes as the route's JSON
        # (tested), without building the model.
        return LeanJSONResponse(201, _json_bytes(view))

    async def _answer(
        self, headers: dict[bytes, bytes], database: LaneDatabase, found: re.Match[str],
        body: bytes,
    ) -> _Response | None:
        token, trial_id = found.group(1), int(found.group(2))
        parsed = _parse(AnswerBody, body)
        if parsed is None or not 1 <= trial_id <= _MAX_ID:
            return None
        answer_in = sessions.AnswerIn(
            ratings=dict(parsed.ratings),
            watched_ms=parsed.watched_ms,
            dropped_frames=parsed.dropped_frames,
            client_shown_at=parsed.client_shown_at,
            client_answered_at=parsed.client_answered_at,
        )
        outcome = await database.store_answer(
            lane_cases.AnswerRequest(token, trial_id, answer_in, utcnow())
        )
        if outcome is None:
            return None
        return LeanJSONResponse(201, _json_bytes(answer_ack(outcome)))

    async def _complete(self, database: LaneDatabase, token: str) -> _Response | None:
        completion = await database.complete(token)
        if completion is None:
            return None
        return LeanJSONResponse(200, _json_bytes(completion))

    async def _stimulus(
        self, headers: dict[bytes, bytes], database: LaneDatabase, stimulus_id: int
    ) -> _Response | None:
        if not 1 <= stimulus_id <= MAX_STIMULUS_ID:
            return None
        found = await database.run(
            lambda c: lane_repo.stimulus_cache_key(c, stimulus_id), write=False
        )
        if found is None:
            return None
        status, slug, created_at, gait_id = found
        if not stimuli.is_served(status):
            return None
        body = _cached_clip(database, stimulus_id, slug, created_at, gait_id)
        if body is None:
            return None  # the reference route builds it and fills the cache
        return stimulus_response(
            body, _text(headers.get(b"if-none-match")), _text(headers.get(b"accept-encoding"))
        )

    async def _bundle(
        self, headers: dict[bytes, bytes], database: LaneDatabase, token: str
    ) -> _Response | None:
        if len(token) not in sessions.TOKEN_LENGTHS:
            return None
        found = await database.session_stimuli(hash_token(token))
        if found is None:
            return None
        status, slug, created_at, clips = found
        if not stimuli.is_served(status):
            return None
        bodies = []
        for stimulus_id, gait_id in dict.fromkeys(clips):
            body = _cached_clip(database, stimulus_id, slug, created_at, gait_id)
            if body is None:
                return None  # the reference route builds the missing clip and fills the cache
            bodies.append(body)
        return bundle_response(bodies, _text(headers.get(b"accept-encoding")))


def _cached_clip(
    database: LaneDatabase, stimulus_id: int, slug: str, created_at: str, gait_id: str
) -> stimuli.StimulusBody | None:
    """A clip's cached body (None when not cached yet), under the reference route's key."""
    key = stimuli.stimulus_cache_key(database.database_url, stimulus_id, slug, created_at,
                                     gait_id)
    return stimuli.stimulus_cache.get(key)


_Response = Response | LeanJSONResponse
_Handler = Callable[
    [ParticipantLane, dict[bytes, bytes], LaneDatabase, re.Match[str], bytes],
    Awaitable[_Response | None],
]
_HANDLERS: dict[str, _Handler] = {
    "sign_up": ParticipantLane._sign_up,
    "answer": ParticipantLane._answer,
}
_PATTERNS = (
    ("POST", _ANSWER_PATH, "answer"),
    ("GET", _STIMULUS_PATH, "stimulus"),
    ("GET", _BUNDLE_PATH, "bundle"),
    ("POST", _SIGN_UP_PATH, "sign_up"),
    ("POST", _COMPLETE_PATH, "complete"),
)
_ROUTES = tuple(name for _, _, name in _PATTERNS)


def _route(scope: Scope) -> tuple[str, re.Match[str]] | None:
    method, path = scope["method"], scope["path"]
    for route_method, pattern, name in _PATTERNS:
        if method == route_method and (found := pattern.fullmatch(path)):
            return name, found
    return None


M = TypeVar("M", bound=BaseModel)


def _parse(model: type[M], body: bytes) -> M | None:
    try:
        return model.model_validate_json(body)
    except ValidationError:
        return None  # the reference route answers 422 with its own message


def _json_bytes(content: Any) -> bytes:
    # Dataclasses as they are; aware UTC datetimes end in "Z", as pydantic writes them.
    return orjson.dumps(content, option=orjson.OPT_UTC_Z)


def _lane_database(scope: Scope) -> LaneDatabase | None:
    app = scope.get("app")
    state = getattr(app, "state", None)
    return getattr(state, "participant_lane", None)


def _text(value: bytes | None) -> str | None:
    return None if value is None else value.decode("latin-1")
