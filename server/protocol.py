"""uvicorn's httptools protocol with the two bounds it lacks: the size of a request's line and
headers (over it: 431, connection closed) and a deadline for them to arrive (slow or idle
clients: the connection is closed). Without them a 50 MB header was read whole and answered 200,
and a connection that sent nothing, or a byte a second, was kept open for ever.

`python -m server` passes `protocol_factory(max_header_bytes, header_timeout_s)` as uvicorn's
`http`; uvicorn's own `timeout_keep_alive` closes idle connections between requests.
"""

from __future__ import annotations

import asyncio
import functools
from asyncio import TimerHandle
from typing import Any

from uvicorn.protocols.http.httptools_impl import STATUS_LINE, HttpToolsProtocol

# After a 431, the rest of what the client is sending is read and dropped for this long before
# the connection is closed: closing with unread data makes the kernel send a reset, which can
# destroy the 431 before the client reads it (nginx's lingering close does the same).
LINGER_S = 1.0


class BoundedHttpToolsProtocol(HttpToolsProtocol):
    """HttpToolsProtocol; the request line and headers bounded in bytes and in time."""

    def __init__(
        self, *args: Any, max_header_bytes: int, header_timeout_s: float, **kwargs: Any
    ) -> None:
        super().__init__(*args, **kwargs)
        self.max_header_bytes = max_header_bytes
        self.header_timeout_s = header_timeout_s
        self._in_head = True  # reading a request's line and headers (or waiting for them)
        self._head_bytes = 0
        self._head_started = False  # a byte of the current request has arrived
        self._head_timer: TimerHandle | None = None
        self._refused = False

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._arm_head_timer()

    def connection_lost(self, exc: Exception | None) -> None:
        self._cancel_head_timer()
        super().connection_lost(exc)

    def data_received(self, data: bytes) -> None:
        if self._refused:
            return  # lingering after a 431: drop it
        if self._in_head:
            self._head_bytes += len(data)
            self._head_started = True
        super().data_received(data)
        # Still in the head after the whole chunk was parsed: every byte of it was head.
        if (
            self._in_head
            and self._head_bytes > self.max_header_bytes
            and not self.transport.is_closing()  # not already refused (a 400) by uvicorn
        ):
            self._refuse(431, "Request Header Fields Too Large")

    def on_message_begin(self) -> None:
        super().on_message_begin()
        if not self._in_head:  # the next request on this connection
            self._in_head = True
            self._head_bytes = 0
        self._head_started = True
        if self._head_timer is None:
            self._arm_head_timer()

    def on_headers_complete(self) -> None:
        self._in_head = False
        self._head_started = False
        self._cancel_head_timer()
        # A head that arrived whole in one chunk: its size from what the parser handed over
        # (the request line's method and version, a few bytes, are not counted).
        size = len(self.url) + sum(len(n) + len(v) + 4 for n, v in self.headers)
        if size > self.max_header_bytes:
            self._refuse(431, "Request Header Fields Too Large")
            return  # the app never sees the request
        super().on_headers_complete()

    def on_body(self, body: bytes) -> None:
        if not self._refused:
            super().on_body(body)

    def on_message_complete(self) -> None:
        if not self._refused:
            super().on_message_complete()

    def _arm_head_timer(self) -> None:
        self._head_timer = self.loop.call_later(self.header_timeout_s, self._head_timed_out)

    def _cancel_head_timer(self) -> None:
        if self._head_timer is not None:
            self._head_timer.cancel()
            self._head_timer = None

    def _head_timed_out(self) -> None:
        self._head_timer = None
        if self.transport is None or self.transport.is_closing():
            return
        if not self._in_head:
            return
        if self._head_started:
            self.logger.warning("request headers not received within %gs", self.header_timeout_s)
            self._refuse(408, "Request Timeout")
        else:
            self.transport.close()  # never sent a byte: close quietly, as keep-alive does

    def _refuse(self, status: int, message: str) -> None:
        """Answer `status` and close (after LINGER_S of reading and dropping what still comes)."""
        self._refused = True
        self._cancel_head_timer()
        body = message.encode("ascii")
        head = [STATUS_LINE[status]]
        for name, value in self.server_state.default_headers:
            head += [name, b": ", value, b"\r\n"]
        head += [
            b"content-type: text/plain; charset=utf-8\r\n",
            b"content-length: " + str(len(body)).encode("ascii") + b"\r\n",
            b"connection: close\r\n\r\n",
            body,
        ]
        self.transport.write(b"".join(head))
        self.loop.call_later(LINGER_S, self.transport.close)


def protocol_factory(max_header_bytes: int, header_timeout_s: float) -> Any:
    """The `http` argument of uvicorn.run: BoundedHttpToolsProtocol with these bounds (a partial
    of a module-level class, so it pickles into each worker process)."""
    return functools.partial(
        BoundedHttpToolsProtocol,
        max_header_bytes=max_header_bytes,
        header_timeout_s=header_timeout_s,
    )
