"""How uvicorn serves the app: with a deadline for each request's headers.

uvicorn times a connection out only while it idles between requests (``timeout_keep_alive``, armed
after a response); a client that connects and sends nothing, or half a request line, is held for
as long as it likes, which is the other half of a slowloris. ``header_deadline_protocol`` is
uvicorn's httptools protocol that closes such a connection ``header_timeout`` seconds after it
opened or after its request began, whichever is later. (The body's deadline is the app's:
``gcs.api.guards.BodyDeadline``.)
"""

from __future__ import annotations

import asyncio

from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol


class HeaderDeadline(HttpToolsProtocol):
    """HttpToolsProtocol with a timer from connection (and from each request's first byte) to its headers."""

    header_timeout = 10.0
    _header_timer: asyncio.TimerHandle | None = None

    def _arm(self) -> None:
        self._disarm()
        self._header_timer = self.loop.call_later(self.header_timeout, self._expired)

    def _disarm(self) -> None:
        if self._header_timer is not None:
            self._header_timer.cancel()
            self._header_timer = None

    def _expired(self) -> None:
        self._header_timer = None
        if not self.transport.is_closing():
            self.transport.close()

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._arm()

    def on_message_begin(self) -> None:
        super().on_message_begin()
        self._arm()

    def on_headers_complete(self) -> None:
        self._disarm()
        super().on_headers_complete()

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        super().connection_lost(exc)


def header_deadline_protocol(header_timeout: float) -> type[HeaderDeadline]:
    """The protocol class to give uvicorn as ``http=``."""
    return type("HeaderDeadline", (HeaderDeadline,), {"header_timeout": header_timeout})
