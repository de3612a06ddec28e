"""The coalescing httptools protocol (service.web.http_protocol) on a real uvicorn server.

Raw sockets on 127.0.0.1 read exactly what the server sends: every kind of response arrives
whole and in order (keep-alive, a large body, a streamed one, a closing one), and a response's
head and body leave in one write of the socket's transport.
"""

from __future__ import annotations

import asyncio
import socket
import time
from collections.abc import AsyncIterator, Iterator
from typing import Any

import pytest
from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import JSONResponse, Response, StreamingResponse
from starlette.routing import Route

from service.web.http_protocol import CoalescingHttpToolsProtocol
from tests.integration.ml_support import live_server

BIG = bytes(range(256)) * 1200  # 300 KB: handed on in parts, not joined


async def small(_request: Request) -> Response:
    return JSONResponse({"ok": True})


async def big(_request: Request) -> Response:
    return Response(BIG, media_type="application/octet-stream")


async def stream(_request: Request) -> Response:
    async def parts() -> AsyncIterator[bytes]:
        for i in range(3):
            yield f"part{i};".encode()
            await asyncio.sleep(0.01)

    return StreamingResponse(parts(), media_type="text/plain")


async def closing(_request: Request) -> Response:
    return Response(b"bye", headers={"connection": "close"})


async def echo(request: Request) -> Response:
    return Response(await request.body())


APP = Starlette(routes=[Route("/small", small), Route("/big", big), Route("/stream", stream),
                        Route("/close", closing), Route("/echo", echo, methods=["POST"])])
WRITES: list[int] = []


class _CountingTransport:
    """The socket's real transport, counting the writes that reach it."""

    def __init__(self, transport: asyncio.Transport) -> None:
        self._transport = transport

    def write(self, data: bytes) -> None:
        WRITES.append(len(data))
        self._transport.write(data)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._transport, name)


class _CountedProtocol(CoalescingHttpToolsProtocol):
    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(_CountingTransport(transport))  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def port() -> Iterator[int]:
    with live_server(APP, http=_CountedProtocol, lifespan="off") as url:
        yield int(url.rsplit(":", 1)[1])


def _read_response(sock: socket.socket, buffer: bytearray) -> tuple[bytes, bytes]:
    """(head, body) of one response, Content-Length or chunked; extra bytes stay in buffer."""
    while b"\r\n\r\n" not in buffer:
        chunk = sock.recv(65536)
        assert chunk, "connection closed before the head"
        buffer += chunk
    end = buffer.index(b"\r\n\r\n") + 4
    head = bytes(buffer[:end])
    del buffer[:end]
    lower = head.lower()
    if b"content-length:" in lower:
        length = int(lower.split(b"content-length:")[1].split(b"\r\n")[0])
        while len(buffer) < length:
            buffer += sock.recv(65536)
        body = bytes(buffer[:length])
        del buffer[:length]
        return head, body
    body = b""
    while True:  # chunked
        while b"\r\n" not in buffer:
            buffer += sock.recv(65536)
        line_end = buffer.index(b"\r\n")
        size = int(buffer[:line_end], 16)
        while len(buffer) < line_end + 2 + size + 2:
            buffer += sock.recv(65536)
        body += bytes(buffer[line_end + 2:line_end + 2 + size])
        del buffer[:line_end + 2 + size + 2]
        if size == 0:
            return head, body


def _get(path: str) -> bytes:
    return f"GET {path} HTTP/1.1\r\nhost: 127.0.0.1\r\n\r\n".encode()


def test_responses_arrive_whole_and_in_order_over_one_kept_alive_connection(port: int) -> None:
    with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
        buffer = bytearray()
        for _ in range(3):
            sock.sendall(_get("/small"))
            head, body = _read_response(sock, buffer)
            assert head.startswith(b"HTTP/1.1 200") and body == b'{"ok":true}'
        sock.sendall(_get("/big"))
        assert _read_response(sock, buffer)[1] == BIG
        sock.sendall(_get("/stream"))
        assert _read_response(sock, buffer)[1] == b"part0;part1;part2;"
        sock.sendall(b"POST /echo HTTP/1.1\r\nhost: x\r\ncontent-length: 5\r\n\r\nhello")
        assert _read_response(sock, buffer)[1] == b"hello"
        # Two requests sent at once (pipelined) come back in order.
        post = b"POST /echo HTTP/1.1\r\nhost: x\r\ncontent-length: 2\r\n\r\nhi"
        sock.sendall(_get("/small") + post)
        assert _read_response(sock, buffer)[1] == b'{"ok":true}'
        assert _read_response(sock, buffer)[1] == b"hi"
        sock.sendall(_get("/close"))
        head, body = _read_response(sock, buffer)
        assert body == b"bye" and b"connection: close" in head.lower()
        assert sock.recv(10) == b""  # the server closed after sending everything


def test_a_response_head_and_body_leave_in_one_write(port: int) -> None:
    with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
        buffer = bytearray()
        sock.sendall(_get("/small"))
        _read_response(sock, buffer)  # the connection is open and idle now
        time.sleep(0.05)
        WRITES.clear()
        sock.sendall(_get("/small"))
        head, body = _read_response(sock, buffer)
        time.sleep(0.05)
        assert [len(head) + len(body)] == WRITES
