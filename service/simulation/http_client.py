"""A minimal asyncio HTTP/1.1 client for plain-http loopback servers: the simulated crowd's.

The crowd shares the machine's cores with the servers it measures, so its CPU is load they lose.
httpx spends about 1 ms of CPU a request; this client, one keep-alive connection per host:port
and nothing else, spends a few tens of microseconds. What it does:

* one persistent connection per ``host:port``, requests on it one at a time;
* requests with a method, a path, headers and a body (``Content-Length`` always set);
* responses read by ``Content-Length``, by chunked transfer-encoding, or to the end of the
  connection; headers looked up case-insensitively;
* a kept-alive connection the server had already closed (nothing of the response arrived) is
  replaced and the request sent again, once; any other failure is a ``TransportError``;
* a timeout for each whole request (connect, send, receive);
* ``Connection: close`` honoured either way; redirects are returned, never followed.

No TLS, proxies, cookies, compression or HTTP/2: for https, use httpx.
"""

from __future__ import annotations

import asyncio
import re
from collections.abc import Coroutine, Iterable, Mapping
from contextlib import suppress
from dataclasses import dataclass
from types import TracebackType
from typing import Any, TypeVar
from urllib.parse import urlsplit

__all__ = [
    "ConnectError",
    "ConnectionLost",
    "Headers",
    "HttpClient",
    "ProtocolError",
    "RequestTimeout",
    "Response",
    "TransportError",
    "run",
]

_T = TypeVar("_T")


def run(main: Coroutine[Any, Any, _T]) -> _T:
    """``asyncio.run(main)`` on uvloop's event loop (installed with uvicorn[standard]), or on
    the standard one where uvloop is missing. A crowd's CPU is load its servers lose: on
    uvloop the study-load crowd spent 4.4-4.5 ms per participant instead of 4.7-4.8."""
    try:
        import uvloop
    except ImportError:
        return asyncio.run(main)
    with asyncio.Runner(loop_factory=uvloop.new_event_loop) as runner:
        return runner.run(main)


class TransportError(Exception):
    """The request got no complete HTTP response."""


class ConnectError(TransportError):
    """No TCP connection to the server could be opened."""


class ConnectionLost(TransportError):
    """The connection broke before the response was complete."""


class ProtocolError(TransportError):
    """The server's bytes are not a valid HTTP/1.1 response."""


class RequestTimeout(TransportError):
    """No complete response within the request's timeout."""


class Headers:
    """Response headers; names are case-insensitive, repeated fields joined with ", "."""

    __slots__ = ("_fields",)

    def __init__(self, fields: Iterable[tuple[str, str]] = ()) -> None:
        self._fields: dict[str, str] = {}
        for name, value in fields:
            key = name.lower()
            previous = self._fields.get(key)
            self._fields[key] = value if previous is None else f"{previous}, {value}"

    def get(self, name: str, default: str | None = None) -> str | None:
        return self._fields.get(name.lower(), default)

    def __getitem__(self, name: str) -> str:
        return self._fields[name.lower()]

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and name.lower() in self._fields

    def __repr__(self) -> str:
        return f"Headers({self._fields!r})"


@dataclass(frozen=True, slots=True)
class Response:
    """A complete response. Field names follow httpx's, so code can read either."""

    status_code: int
    headers: Headers
    content: bytes
    http_version: str = "HTTP/1.1"


class _ClosedBeforeResponse(Exception):
    """Nothing of the response arrived: on a reused connection, the server had closed it."""


@dataclass(slots=True)
class _Connection:
    reader: asyncio.StreamReader
    writer: asyncio.StreamWriter
    used: bool = False

    def close(self) -> None:
        self.writer.close()


_HEX = re.compile(rb"[0-9A-Fa-f]+")
# Headers the client writes itself, from the URL and the body.
_OWN_HEADERS = frozenset({"host", "content-length", "transfer-encoding"})
_NO_BODY_STATUSES = frozenset({204, 304})


class HttpClient:
    """An HTTP/1.1 client with one keep-alive connection per ``host:port``; ``async with`` it.

    Requests to one server wait for each other (one connection); requests to different servers
    do not. ``timeout_s`` bounds each whole request.
    """

    def __init__(self, *, timeout_s: float = 60.0) -> None:
        if not timeout_s > 0:
            raise ValueError(f"timeout_s is {timeout_s}; expected a positive number of seconds")
        self.timeout_s = timeout_s
        self._connections: dict[tuple[str, int], _Connection] = {}
        self._locks: dict[tuple[str, int], asyncio.Lock] = {}

    async def __aenter__(self) -> HttpClient:
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        await self.close()

    async def close(self) -> None:
        """Close every connection."""
        connections = list(self._connections.values())
        self._connections.clear()
        for connection in connections:
            connection.close()
        for connection in connections:
            with suppress(OSError):
                await connection.writer.wait_closed()

    async def request(
        self, method: str, url: str, *, headers: Mapping[str, str] | None = None,
        content: bytes | None = None,
    ) -> Response:
        """Send one request and read its whole response; ``TransportError`` if none came."""
        parts = urlsplit(url)
        if parts.scheme != "http" or not parts.hostname:
            raise ValueError(f"url {url!r} is not a plain http:// URL with a host")
        key = (parts.hostname, parts.port or 80)
        target = (parts.path or "/") + (f"?{parts.query}" if parts.query else "")
        message = _encode_request(method, target, parts.netloc, headers or {}, content)
        close_after = any(
            name.lower() == "connection" and value.strip().lower() == "close"
            for name, value in (headers or {}).items()
        )
        lock = self._locks.get(key) or self._locks.setdefault(key, asyncio.Lock())
        async with lock:
            try:
                async with asyncio.timeout(self.timeout_s):
                    response, keep_alive = await self._exchange(key, message, method)
            except TimeoutError as exc:
                raise RequestTimeout(
                    f"{method} {url}: no complete response within {self.timeout_s} s"
                ) from exc
            if close_after or not keep_alive:
                self._discard(key)
            return response

    async def _exchange(
        self, key: tuple[str, int], message: bytes, method: str
    ) -> tuple[Response, bool]:
        connection = self._connections.get(key)
        if connection is not None and connection.reader.at_eof():
            self._discard(key)  # the server closed it while idle and we have seen that already
            connection = None
        try:
            if connection is None:
                connection = await self._connect(key)
            try:
                return await _send_and_receive(connection, message, method)
            except _ClosedBeforeResponse as exc:
                self._discard(key)
                if not connection.used:
                    raise ConnectionLost(
                        f"{_name(key)} closed the connection without a response"
                    ) from exc
            # A stale keep-alive connection: the server closed it as we sent. Once more, fresh.
            connection = await self._connect(key)
            try:
                return await _send_and_receive(connection, message, method)
            except _ClosedBeforeResponse as exc:
                raise ConnectionLost(
                    f"{_name(key)} closed a new connection without a response"
                ) from exc
        except BaseException:
            # Including cancellation (the timeout): the connection is mid-exchange, unusable.
            self._discard(key)
            raise

    async def _connect(self, key: tuple[str, int]) -> _Connection:
        try:
            reader, writer = await asyncio.open_connection(*key)
        except OSError as exc:
            raise ConnectError(f"cannot connect to {_name(key)}: {exc}") from exc
        connection = _Connection(reader, writer)
        self._connections[key] = connection
        return connection

    def _discard(self, key: tuple[str, int]) -> None:
        connection = self._connections.pop(key, None)
        if connection is not None:
            connection.close()


def _name(key: tuple[str, int]) -> str:
    return f"{key[0]}:{key[1]}"


def _encode_request(
    method: str, target: str, host: str, headers: Mapping[str, str], content: bytes | None
) -> bytes:
    lines = [f"{method} {target} HTTP/1.1", f"host: {host}"]
    for name, value in headers.items():
        if name.lower() in _OWN_HEADERS:
            continue
        if any(c in name or c in value for c in "\r\n"):
            raise ValueError(f"header {name!r}: {value!r} contains a line break")
        lines.append(f"{name}: {value}")
    body = content or b""
    if content is not None or method in ("POST", "PUT", "PATCH"):
        lines.append(f"content-length: {len(body)}")
    return ("\r\n".join(lines) + "\r\n\r\n").encode("latin-1") + body


async def _send_and_receive(
    connection: _Connection, message: bytes, method: str
) -> tuple[Response, bool]:
    """The response and whether the connection may carry another request."""
    reader, writer = connection.reader, connection.writer
    try:
        writer.write(message)
        await writer.drain()
        first = await reader.read(1)
    except OSError as exc:
        raise _ClosedBeforeResponse from exc
    if not first:
        raise _ClosedBeforeResponse
    try:
        version, status, headers = await _read_head(reader, first)
        while 100 <= status < 200 and status != 101:  # interim responses: the real one follows
            version, status, headers = await _read_head(reader, b"")
        content, body_to_eof = await _read_body(reader, method, status, headers)
    except asyncio.IncompleteReadError as exc:
        raise ConnectionLost("the server closed the connection mid-response") from exc
    except asyncio.LimitOverrunError as exc:
        raise ProtocolError("a response head or chunk line is longer than 64 KiB") from exc
    except OSError as exc:
        raise ConnectionLost(f"the connection broke mid-response: {exc}") from exc
    connection.used = True
    keep_alive = not body_to_eof and _keeps_alive(version, headers)
    return Response(status, headers, content, version), keep_alive


async def _read_head(reader: asyncio.StreamReader, first: bytes) -> tuple[str, int, Headers]:
    head = (first + await reader.readuntil(b"\r\n\r\n")).decode("latin-1")
    status_line, *fields = head[:-4].split("\r\n")
    version, _, rest = status_line.partition(" ")
    code = rest[:3]
    if not version.startswith("HTTP/1.") or len(code) != 3 or not code.isdigit():
        raise ProtocolError(f"not an HTTP/1.x status line: {status_line[:80]!r}")
    pairs = []
    for field in fields:
        name, colon, value = field.partition(":")
        if not colon or not name or name != name.strip():
            raise ProtocolError(f"malformed header line: {field[:80]!r}")
        pairs.append((name, value.strip()))
    return version, int(code), Headers(pairs)


async def _read_body(
    reader: asyncio.StreamReader, method: str, status: int, headers: Headers
) -> tuple[bytes, bool]:
    """The body and whether it was delimited by the end of the connection (RFC 9112, 6.3)."""
    if method == "HEAD" or status in _NO_BODY_STATUSES or status < 200:
        return b"", False
    coding = headers.get("transfer-encoding")
    if coding is not None:
        if coding.rsplit(",", 1)[-1].strip().lower() == "chunked":
            return await _read_chunked(reader), False
        return await reader.read(), True
    length = headers.get("content-length")
    if length is None:
        return await reader.read(), True
    if not length.isdigit():
        raise ProtocolError(f"content-length is {length!r}; expected a number of bytes")
    return await reader.readexactly(int(length)), False


async def _read_chunked(reader: asyncio.StreamReader) -> bytes:
    chunks = []
    while True:
        size_line = (await reader.readuntil(b"\r\n"))[:-2].split(b";", 1)[0].strip()
        if not _HEX.fullmatch(size_line):
            raise ProtocolError(f"chunk size line is {size_line[:40]!r}; expected hex digits")
        size = int(size_line, 16)
        if size == 0:
            break
        chunk = await reader.readexactly(size + 2)
        if chunk[-2:] != b"\r\n":
            raise ProtocolError("a chunk does not end with CRLF")
        chunks.append(chunk[:-2])
    while await reader.readuntil(b"\r\n") != b"\r\n":
        pass  # trailer fields, unused
    return b"".join(chunks)


def _keeps_alive(version: str, headers: Headers) -> bool:
    tokens = {t.strip().lower() for t in (headers.get("connection") or "").split(",")}
    if version == "HTTP/1.0":
        return "keep-alive" in tokens
    return "close" not in tokens
