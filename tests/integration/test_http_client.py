"""The crowd's HTTP/1.1 client against real servers on 127.0.0.1.

A uvicorn server (in a thread, its own event loop) runs a small ASGI app for the ordinary
cases; a bare asyncio TCP server that misbehaves on purpose covers what uvicorn never does on
cue (closing a kept-alive connection as a request arrives, or halfway through a response).
"""

from __future__ import annotations

import asyncio
import socket
import threading
import time
from collections.abc import Awaitable, Callable, Iterator
from typing import Any
from urllib.parse import parse_qs

import pytest
import uvicorn

from service.simulation import http_client
from service.simulation.http_client import (
    ConnectError,
    ConnectionLost,
    HttpClient,
    ProtocolError,
    RequestTimeout,
)
from service.simulation.local_server import free_port

Send = Callable[[dict[str, Any]], Awaitable[None]]
Receive = Callable[[], Awaitable[dict[str, Any]]]


async def _app(scope: dict[str, Any], receive: Receive, send: Send) -> None:
    """Routes by path; the query string tunes sizes and delays."""
    if scope["type"] != "http":
        return
    query = {k: v[0] for k, v in parse_qs(scope["query_string"].decode()).items()}
    body = b""
    while True:
        message = await receive()
        body += message.get("body", b"")
        if not message.get("more_body"):
            break
    path = scope["path"]
    headers: list[tuple[bytes, bytes]] = []
    status = 200
    if path == "/bytes":  # Content-Length
        content = bytes(i % 251 for i in range(int(query["n"])))
        headers.append((b"etag", b'"v1"'))
    elif path == "/chunks":  # no length: uvicorn streams it chunked
        await send({"type": "http.response.start", "status": 200, "headers": []})
        for i in range(int(query["n"])):
            await send({"type": "http.response.body", "body": f"part {i};".encode(),
                        "more_body": True})
        await send({"type": "http.response.body", "body": b""})
        return
    elif path == "/peer":  # which client port: the same one means the same connection
        content = str(scope["client"][1]).encode()
    elif path == "/echo":
        content = f"{scope['method']} {len(body)} ".encode() + body
        headers.append((b"x-got-type", dict(scope["headers"]).get(b"content-type", b"")))
    elif path == "/close":
        content = str(scope["client"][1]).encode()
        headers.append((b"connection", b"close"))
    elif path == "/slow":
        await asyncio.sleep(float(query["s"]))
        content = b"late"
    elif path == "/redirect":
        status, content = 307, b""
        headers.append((b"location", b"/peer"))
    elif path == "/empty":
        status, content = 204, b""
    else:
        status, content = 404, b"no such path"
    headers.append((b"content-length", str(len(content)).encode()))
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": content})


class _Uvicorn:
    """uvicorn serving ``_app`` on a free 127.0.0.1 port from a thread."""

    def __init__(self, **config: Any) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.bind(("127.0.0.1", 0))
        self.url = f"http://127.0.0.1:{self.sock.getsockname()[1]}"
        self.server = uvicorn.Server(
            uvicorn.Config(_app, log_level="warning", access_log=False, lifespan="off",
                           timeout_graceful_shutdown=1, **config)
        )
        self.thread = threading.Thread(target=self.server.run, kwargs={"sockets": [self.sock]},
                                       daemon=True)

    def __enter__(self) -> _Uvicorn:
        self.thread.start()
        deadline = time.monotonic() + 30
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                pytest.fail("uvicorn did not start within 30 s")
            time.sleep(0.02)
        return self

    def __exit__(self, *_exc: object) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=30)
        self.sock.close()

    def open_connections(self) -> int:
        return len(self.server.server_state.connections)


@pytest.fixture(scope="module")
def server() -> Iterator[_Uvicorn]:
    with _Uvicorn() as running:
        yield running


def _run(coroutine: Awaitable[Any]) -> Any:
    async def main() -> Any:
        return await coroutine

    return asyncio.run(main())


def test_content_length_body_and_case_insensitive_headers(server: _Uvicorn) -> None:
    async def go() -> None:
        async with HttpClient(timeout_s=10) as client:
            response = await client.request("GET", f"{server.url}/bytes?n=200000")
            assert response.status_code == 200
            assert response.content == bytes(i % 251 for i in range(200000))
            assert response.headers["Content-Length"] == "200000"
            assert response.headers.get("ETAG") == '"v1"'
            assert "etag" in response.headers and "retry-after" not in response.headers
            assert response.headers.get("retry-after") is None

    _run(go())


def test_chunked_streaming_response(server: _Uvicorn) -> None:
    async def go() -> None:
        async with HttpClient(timeout_s=10) as client:
            response = await client.request("GET", f"{server.url}/chunks?n=50")
            assert response.headers.get("transfer-encoding") == "chunked"
            assert response.content == b"".join(f"part {i};".encode() for i in range(50))
            # The connection is still in step: the next response is read whole.
            after = await client.request("GET", f"{server.url}/bytes?n=10")
            assert after.content == bytes(range(10))

    _run(go())


def test_keep_alive_reuses_one_connection(server: _Uvicorn) -> None:
    async def go() -> list[bytes]:
        async with HttpClient(timeout_s=10) as client:
            return [(await client.request("GET", f"{server.url}/peer")).content
                    for _ in range(5)]

    ports = _run(go())
    assert len(set(ports)) == 1


def test_post_body_headers_and_no_redirect_following(server: _Uvicorn) -> None:
    async def go() -> None:
        async with HttpClient(timeout_s=10) as client:
            echoed = await client.request("POST", f"{server.url}/echo", content=b'{"a": 1}',
                                          headers={"content-type": "application/json"})
            assert echoed.content == b'POST 8 {"a": 1}'
            assert echoed.headers["x-got-type"] == "application/json"
            empty_post = await client.request("POST", f"{server.url}/echo")
            assert empty_post.content == b"POST 0 "
            redirect = await client.request("GET", f"{server.url}/redirect")
            assert (redirect.status_code, redirect.headers["location"]) == (307, "/peer")
            no_content = await client.request("GET", f"{server.url}/empty")
            assert (no_content.status_code, no_content.content) == (204, b"")
            head = await client.request("HEAD", f"{server.url}/bytes?n=1000")
            assert (head.headers["content-length"], head.content) == ("1000", b"")
            missing = await client.request("GET", f"{server.url}/nowhere?x=1")
            assert (missing.status_code, missing.content) == (404, b"no such path")

    _run(go())


def test_connection_close_from_either_side_opens_a_new_connection(server: _Uvicorn) -> None:
    async def go() -> list[bytes]:
        async with HttpClient(timeout_s=10) as client:
            first = (await client.request("GET", f"{server.url}/close")).content
            second = (await client.request("GET", f"{server.url}/peer")).content
            third = (await client.request("GET", f"{server.url}/peer",
                                          headers={"Connection": "close"})).content
            fourth = (await client.request("GET", f"{server.url}/peer")).content
            return [first, second, third, fourth]

    first, second, third, fourth = _run(go())
    assert first != second  # the server said close
    assert second == third  # kept alive until the request that said close
    assert third != fourth


def test_a_connection_the_server_closed_while_idle_is_replaced() -> None:
    with _Uvicorn(timeout_keep_alive=1) as quick:

        async def go() -> tuple[bytes, bytes]:
            async with HttpClient(timeout_s=10) as client:
                before = (await client.request("GET", f"{quick.url}/peer")).content
                for _ in range(500):  # uvicorn drops idle connections after 1 s
                    if quick.open_connections() == 0:
                        break
                    await asyncio.sleep(0.01)
                assert quick.open_connections() == 0
                after = (await client.request("GET", f"{quick.url}/peer")).content
                return before, after

        before, after = _run(go())
    assert before != after


def test_timeout_raises_and_the_client_recovers(server: _Uvicorn) -> None:
    async def go() -> None:
        async with HttpClient(timeout_s=0.2) as client:
            with pytest.raises(RequestTimeout, match=r"within 0\.2 s"):
                await client.request("GET", f"{server.url}/slow?s=1")
            # The late response must not be read as this one's: a new connection.
            response = await client.request("GET", f"{server.url}/bytes?n=3")
            assert response.content == bytes(range(3))

    _run(go())


def test_connect_error_when_nothing_listens() -> None:
    async def go() -> None:
        async with HttpClient(timeout_s=5) as client:
            with pytest.raises(ConnectError, match="cannot connect"):
                await client.request("GET", f"http://127.0.0.1:{free_port()}/")

    _run(go())


def test_only_plain_http_urls_and_clean_headers() -> None:
    async def go() -> None:
        async with HttpClient(timeout_s=5) as client:
            with pytest.raises(ValueError, match="plain http"):
                await client.request("GET", "https://127.0.0.1:1/")
            with pytest.raises(ValueError, match="line break"):
                await client.request("GET", "http://127.0.0.1:1/",
                                     headers={"x": "a\r\nx-injected: 1"})

    _run(go())


# A bare TCP server whose behaviour per connection is scripted: for the n-th request on a
# connection, ``script(connection_number, request_number)`` gives the bytes to answer, or
# None to close the connection without answering; ``close_after_answer`` closes it after each
# answer too (a response cut short must end in a close, or the client just waits for the rest).
Script = Callable[[int, int], bytes | None]
_OK = b"HTTP/1.1 200 OK\r\ncontent-length: 2\r\n\r\nok"


async def _scripted_server(
    script: Script, *, close_after_answer: bool = False
) -> tuple[asyncio.Server, list[int]]:
    requests_per_connection: list[int] = []

    async def handle(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        number = len(requests_per_connection)
        requests_per_connection.append(0)
        try:
            while True:
                try:
                    await reader.readuntil(b"\r\n\r\n")  # the tests send no bodies
                except asyncio.IncompleteReadError:
                    return
                requests_per_connection[number] += 1
                answer = script(number, requests_per_connection[number])
                if answer is None:
                    return
                writer.write(answer)
                await writer.drain()
                if close_after_answer:
                    return
        finally:
            writer.close()

    server = await asyncio.start_server(handle, "127.0.0.1", 0)
    return server, requests_per_connection


def _port(server: asyncio.Server) -> int:
    return int(server.sockets[0].getsockname()[1])


def test_a_stale_keep_alive_connection_is_retried_once_on_a_new_one() -> None:
    # Each connection answers its first request and closes on the second without a byte:
    # what a server does when its keep-alive timer fires as the request arrives.
    async def go() -> list[int]:
        server, counts = await _scripted_server(lambda _c, n: _OK if n == 1 else None)
        async with server, HttpClient(timeout_s=5) as client:
            url = f"http://127.0.0.1:{_port(server)}/"
            for _ in range(3):
                assert (await client.request("GET", url)).content == b"ok"
            await client.close()
            return counts

    # Request 1 on connection 0; 2 is sent on 0, dropped, resent on 1; 3 likewise on 1 then 2.
    assert _run(go()) == [2, 2, 1]


def test_a_new_connection_closed_without_a_response_is_an_error_not_a_retry() -> None:
    async def go() -> list[int]:
        server, counts = await _scripted_server(lambda _c, _n: None)
        async with server, HttpClient(timeout_s=5) as client:
            with pytest.raises(ConnectionLost, match="without a response"):
                await client.request("POST", f"http://127.0.0.1:{_port(server)}/")
            return counts

    assert _run(go()) == [1]


def test_twice_stale_is_an_error() -> None:
    # Connection 0 answers once then drops; every later connection drops at once.
    async def go() -> list[int]:
        server, counts = await _scripted_server(lambda c, n: _OK if (c, n) == (0, 1) else None)
        async with server, HttpClient(timeout_s=5) as client:
            url = f"http://127.0.0.1:{_port(server)}/"
            await client.request("GET", url)
            with pytest.raises(ConnectionLost, match="new connection"):
                await client.request("GET", url)
            return counts

    assert _run(go()) == [2, 1]


@pytest.mark.parametrize(
    ("answer", "error", "message"),
    [
        (b"HTTP/1.1 200 OK\r\ncontent-length: 100\r\n\r\nonly ten b", ConnectionLost,
         "mid-response"),
        (b"HTTP/1.1 200 OK\r\ntransfer-encoding: chunked\r\n\r\n5\r\nhel", ConnectionLost,
         "mid-response"),
        (b"HTTP/1.1 200 OK\r\ntransfer-encoding: chunked\r\n\r\nzz\r\n", ProtocolError,
         "hex digits"),
        (b"HTTP/1.1 200 OK\r\ncontent-length: -1\r\n\r\n", ProtocolError, "number of bytes"),
        (b"SSH-2.0-OpenSSH\r\n\r\n", ProtocolError, "status line"),
        (b"HTTP/1.1 200 OK\r\nno colon here\r\n\r\n", ProtocolError, "header line"),
    ],
)
def test_broken_responses_are_transport_errors_and_not_retried(
    answer: bytes, error: type[Exception], message: str
) -> None:
    async def go() -> list[int]:
        server, counts = await _scripted_server(lambda _c, _n: answer, close_after_answer=True)
        async with server, HttpClient(timeout_s=5) as client:
            url = f"http://127.0.0.1:{_port(server)}/"
            with pytest.raises(error, match=message):
                await client.request("GET", url)
            # The broken connection is dropped: the next request opens another.
            with pytest.raises(error, match=message):
                await client.request("GET", url)
            return counts

    assert _run(go()) == [1, 1]


def test_body_to_the_end_of_the_connection_after_an_interim_response() -> None:
    # A 100 Continue first, then an HTTP/1.0 response without a length: its body runs to the
    # close, and the next request needs a new connection.
    answer = b"HTTP/1.1 100 Continue\r\n\r\nHTTP/1.0 200 OK\r\nx: 1\r\n\r\nall of it"
    connections: list[int] = []

    async def handle(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        await reader.readuntil(b"\r\n\r\n")
        connections.append(1)
        writer.write(answer)
        await writer.drain()
        writer.close()

    async def go() -> None:
        server = await asyncio.start_server(handle, "127.0.0.1", 0)
        async with server, HttpClient(timeout_s=5) as client:
            url = f"http://127.0.0.1:{_port(server)}/"
            for _ in range(2):
                response = await client.request("GET", url)
                assert (response.status_code, response.http_version) == (200, "HTTP/1.0")
                assert response.content == b"all of it"

    _run(go())
    assert len(connections) == 2


def test_run_uses_uvloop_and_returns_the_result() -> None:
    # uvloop comes with uvicorn[standard]: the crowds run on it, a lighter loop than asyncio's.
    async def loop_module() -> str:
        await asyncio.sleep(0)
        return type(asyncio.get_running_loop()).__module__

    assert http_client.run(loop_module()).startswith("uvloop")
