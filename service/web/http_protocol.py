"""uvicorn's httptools protocol, with each response's writes sent together.

uvicorn writes a response's head when the app sends ``http.response.start`` and its body when
it sends ``http.response.body``: two sends for every response. On these machines a send on a
loopback socket costs about 40 microseconds (most of it the receiving side's work, done in the
sender's system call), a fifth of the server's CPU under the study load benchmark. Here the
transport gathers what is written in one turn of the event loop and sends it at the end of
that turn: a response's head and body leave in one send, and nothing waits longer than the
turn (a large body is handed on as it is, without a copy).
"""

from __future__ import annotations

import asyncio
from typing import Any

from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

__all__ = ["CoalescingHttpToolsProtocol", "CoalescingTransport"]

# Above this, the parts are handed to the transport one by one instead of joined (a copy).
_JOIN_LIMIT = 64 * 1024


class CoalescingTransport:
    """A transport whose writes within one event-loop turn go out in one ``write``.

    Everything but ``write``, ``close``, ``abort`` and the buffer size is the wrapped
    transport's. Closing sends what is pending first, so the order of bytes never changes.
    """

    def __init__(self, transport: asyncio.Transport, loop: asyncio.AbstractEventLoop) -> None:
        self._transport = transport
        self._loop = loop
        self._pending: list[bytes] = []
        self._scheduled = False

    def write(self, data: bytes | bytearray | memoryview) -> None:
        if not data:
            return
        self._pending.append(bytes(data))
        if not self._scheduled:
            self._scheduled = True
            self._loop.call_soon(self.flush)

    def flush(self) -> None:
        """Send what was written since the last flush."""
        self._scheduled = False
        pending, self._pending = self._pending, []
        if not pending or self._transport.is_closing():
            return
        if len(pending) == 1:
            self._transport.write(pending[0])
        elif sum(len(part) for part in pending) <= _JOIN_LIMIT:
            self._transport.write(b"".join(pending))
        else:
            for part in pending:
                self._transport.write(part)

    def writelines(self, parts: Any) -> None:
        for part in parts:
            self.write(part)

    def close(self) -> None:
        self.flush()
        self._transport.close()

    def abort(self) -> None:
        self._pending = []
        self._transport.abort()

    def get_write_buffer_size(self) -> int:
        return self._transport.get_write_buffer_size() + sum(len(p) for p in self._pending)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._transport, name)


class CoalescingHttpToolsProtocol(HttpToolsProtocol):
    """``HttpToolsProtocol`` writing through a :class:`CoalescingTransport`."""

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        coalescing = CoalescingTransport(transport, asyncio.get_running_loop())
        super().connection_made(coalescing)  # type: ignore[arg-type]
