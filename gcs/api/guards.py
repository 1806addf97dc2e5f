"""Pure-ASGI checks a request passes before any route sees it, each answering with an ErrorBody:

- ``Observed``: request timing into the metrics; a client that goes away before its answer is counted
  as a disconnect (status label 499), not as a server error;
- ``SameOrigin``: a state-changing request (POST, PUT, PATCH, DELETE) from a browser page of another
  origin is refused with 403, on loopback too (``Origin`` / ``Sec-Fetch-Site``; ``cors_origins`` may
  submit); plain clients send neither header and pass;
- ``JsonOnly``: a request body under ``/v1/`` must be ``application/json`` (UTF-8), else 415: browsers
  send ``text/plain`` / form types cross-site without a preflight, JSON they do not;
- ``BodyDeadline``: the whole body must arrive within ``body_timeout`` seconds, else 408 and close;
- ``BodyLimit``: bodies over ``max_body_bytes`` get 413.
"""

from __future__ import annotations

import asyncio
import time
from typing import Any
from urllib.parse import urlsplit

from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from gcs.api import errors
from gcs.api.metrics import ServiceMetrics
from gcs.api.schemas import ErrorBody
from gcs.settings import ServiceSettings

STATE_CHANGING = frozenset({"POST", "PUT", "PATCH", "DELETE"})
_LOOPBACK_NAMES = frozenset({"127.0.0.1", "localhost", "::1"})
DISCONNECTED = 499  # the status label of requests whose client left before the answer (nginx's code)

ORIGIN_RESPONSES: dict[int | str, dict[str, Any]] = {  # Any: FastAPI's OpenAPI "responses" mapping
    403: {"model": ErrorBody, "description": "A browser page of another origin may not change state here."},
}
BODY_RESPONSES: dict[int | str, dict[str, Any]] = {  # Any: as above
    **ORIGIN_RESPONSES,
    408: {"model": ErrorBody, "description": "The body did not arrive within body_timeout seconds."},
    413: {"model": ErrorBody, "description": "Request body too large."},
    415: {"model": ErrorBody, "description": "The body must be Content-Type: application/json (UTF-8)."},
}


def _header(scope: Scope, name: bytes) -> str | None:
    for key, value in scope.get("headers") or []:
        if key == name:
            return bytes(value).decode("latin-1")
    return None


class _HttpGuard:
    """An ASGI wrapper that looks at HTTP requests only (lifespan and other scopes pass straight through)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
        else:
            await self.guard(scope, receive, send)

    async def guard(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Handle one HTTP request (the subclass's check, then the app)."""
        raise NotImplementedError


class Observed(_HttpGuard):
    """Times every request into ``gcs_http_request_duration_seconds`` (route template as label) and counts
    client disconnects before the answer in ``gcs_http_client_disconnects_total``."""

    def __init__(self, app: ASGIApp, metrics: ServiceMetrics) -> None:
        super().__init__(app)
        self.metrics = metrics

    async def guard(self, scope: Scope, receive: Receive, send: Send) -> None:
        start = time.perf_counter()
        seen = {"status": 500, "started": False, "gone": False}

        async def watched_receive() -> Message:
            message = await receive()
            if message["type"] == "http.disconnect" and not seen["started"]:
                seen["gone"] = True
            return message

        async def watched_send(message: Message) -> None:
            if message["type"] == "http.response.start":
                seen["status"], seen["started"] = message["status"], True
            await send(message)

        try:
            await self.app(scope, watched_receive, watched_send)
        finally:
            route = scope.get("route")
            path = getattr(route, "path", None) or "unmatched"
            status = DISCONNECTED if seen["gone"] else seen["status"]
            if seen["gone"]:
                self.metrics.client_disconnects.labels(scope["method"], path).inc()
            self.metrics.http_seconds.labels(scope["method"], path, str(status)).observe(time.perf_counter() - start)


class SameOrigin:
    """403 for a state-changing request a browser sends from a page of another origin.

    The service's own origin is ``scheme://Host`` where Host names this service (a loopback name, the bind
    address, or ``public_url``'s host): a rebound DNS name (Host: evil.example) is not ours.
    """

    def __init__(self, app: ASGIApp, settings: ServiceSettings) -> None:
        self.app = app
        self.cors = frozenset(o.rstrip("/") for o in settings.security.cors_origins)
        hosts = set(_LOOPBACK_NAMES)
        if settings.host not in ("0.0.0.0", "::", ""):
            hosts.add(settings.host.strip("[]").lower())
        self.public = None
        if settings.public_url:
            public = urlsplit(settings.public_url)
            self.public = f"{public.scheme}://{public.netloc}".lower()
            if public.hostname:
                hosts.add(public.hostname.lower())
        self.hosts = frozenset(hosts)

    def _own(self, scope: Scope, origin: str) -> bool:
        if self.public is not None and origin.lower() == self.public:
            return True
        host = _header(scope, b"host")
        if host is None:
            return False
        parts = urlsplit(origin)
        try:
            hostname = urlsplit(f"//{host}").hostname
        except ValueError:
            return False
        return (parts.scheme == scope.get("scheme", "http") and parts.netloc.lower() == host.lower()
                and hostname is not None and hostname.lower() in self.hosts)

    def refusal(self, scope: Scope) -> str | None:
        origin = _header(scope, b"origin")
        site = _header(scope, b"sec-fetch-site")
        if origin is not None and origin.rstrip("/") in self.cors:
            return None
        if site is not None and site.lower() in ("cross-site", "same-site"):
            return f"the browser reports this request as {site.lower()}: state-changing requests from another " \
                   "origin are refused (list the page's origin in cors_origins to allow it)"
        if origin is not None and not self._own(scope, origin):
            return f"state-changing requests from another origin ({origin}) are refused (list it in cors_origins " \
                   "to allow it)"
        return None

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and scope["method"] in STATE_CHANGING:
            why = self.refusal(scope)
            if why is not None:
                await errors.error_response(403, "cross_origin", why)(scope, receive, send)
                return
        await self.app(scope, receive, send)


def is_json(content_type: str | None) -> bool:
    """``application/json``, with no charset or UTF-8."""
    if content_type is None:
        return False
    media, *params = (p.strip() for p in content_type.split(";"))
    if media.lower() != "application/json":
        return False
    for p in params:
        key, _, value = p.partition("=")
        if key.strip().lower() == "charset" and value.strip().strip('"').lower() not in ("utf-8", "utf8"):
            return False
    return True


class JsonOnly:
    """415 for a POST / PUT / PATCH under /v1/ whose body is not declared application/json."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and scope["method"] in ("POST", "PUT", "PATCH") \
                and scope["path"].startswith("/v1/"):
            content_type = _header(scope, b"content-type")
            if not is_json(content_type):
                got = f"got {content_type!r}" if content_type is not None else "none was given"
                message = f"this endpoint takes a JSON body: send Content-Type: application/json ({got})"
                await errors.error_response(415, "unsupported_media_type", message)(scope, receive, send)
                return
        await self.app(scope, receive, send)


class BodyDeadline(_HttpGuard):
    """408 when the body has not fully arrived ``timeout`` seconds after the request started (slowloris);
    once the body is complete, ``receive`` (which then only waits for a disconnect) is not timed."""

    def __init__(self, app: ASGIApp, timeout: float) -> None:
        super().__init__(app)
        self.timeout = timeout

    async def guard(self, scope: Scope, receive: Receive, send: Send) -> None:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.timeout
        complete = False

        async def timed() -> Message:
            nonlocal complete
            if complete:
                return await receive()
            try:
                message = await asyncio.wait_for(receive(), max(0.0, deadline - loop.time()))
            except TimeoutError:
                raise StarletteHTTPException(
                    408, f"the request body did not arrive within {self.timeout:g} s", headers={"Connection": "close"}
                ) from None
            if message["type"] != "http.request" or not message.get("more_body", False):
                complete = True
            return message

        await self.app(scope, timed, send)


class BodyLimit(_HttpGuard):
    """413 as an ErrorBody: at once for a declared Content-Length over the limit, and while reading for
    a body without one (the HTTPException raised from ``receive`` reaches the app's error handlers)."""

    def __init__(self, app: ASGIApp, limit: int) -> None:
        super().__init__(app)
        self.limit = limit

    async def guard(self, scope: Scope, receive: Receive, send: Send) -> None:
        declared = _header(scope, b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.limit:
            message = f"the request body is {int(declared)} bytes; the limit is {self.limit}"
            await errors.error_response(413, "too_large", message)(scope, receive, send)
            return
        seen = 0

        async def counted() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.limit:
                    raise StarletteHTTPException(413, f"the request body exceeds the limit of {self.limit} bytes")
            return message

        await self.app(scope, counted, send)
