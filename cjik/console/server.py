"""The console's HTTP page, JSON API and live WebSocket, on ``websockets``' asyncio server.

Routes (every one needs the session's token: ``?token=T`` in the URL, or the cookie the
page gets on its first load; without it: 403):

- ``GET /`` — the page (``static/index.html``); ``GET /static/...`` its scripts (three.js is
  vendored in the package: nothing is fetched from elsewhere);
- ``GET /api/scene`` — the static geometry (JSON); ``GET /api/status`` — the last frame's
  status (JSON: ``t`` [s], ``state``, ``deadman``, ``solver_status``, ``message``,
  ``ee_position`` [m, world; MuJoCo's with ``--sim``], ``axis_distance_mm``,
  ``real_time_factor``, σ_min, depth, limit use, ``contact`` — null, or the felt contact:
  :func:`cjik.console.backends.contact_status` —, the markers...);
- ``/ws`` — the live connection: the server sends ``scene`` once, ``frame``s at ``rate`` Hz
  and ``control`` (whether this page holds control); the page sends ``input`` (its held
  keys, deadman, speeds, frame), ``target`` (a pose), ``estop`` (any page), ``reset`` (the
  e-stop cleared; in a contact hold, resume: the backend's ``request("reset")``),
  ``handover`` and ``take``. A message of a page that does not hold control moves nothing
  (``estop`` excepted).

Binds 127.0.0.1 unless told otherwise; the caller warns for any other host.
"""

from __future__ import annotations

import asyncio
import http
import itertools
import json
import mimetypes
import secrets
from http.cookies import SimpleCookie
from pathlib import Path
from typing import Any, Protocol
from urllib.parse import parse_qs, urlsplit

from websockets.asyncio.server import ServerConnection, serve
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from cjik.console.operator import ConsoleInput, ControlDesk, InputState, parse_pose
from cjik.exceptions import InvalidInputError

STATIC = Path(__file__).parent / "static"
COOKIE = "cjik_console_token"
MAX_MESSAGE = 64 * 1024  #: the largest message the page may send [bytes]


class Backend(Protocol):
    input: ConsoleInput

    def describe(self) -> dict[str, Any]: ...
    def snapshot(self) -> dict[str, Any]: ...
    def request(self, action: str) -> None: ...


def new_token() -> str:
    """A random session token (URL-safe, 128 bits)."""
    return secrets.token_urlsafe(16)


def _json(obj: object) -> str:
    return json.dumps(obj, allow_nan=False, separators=(",", ":"))


class ConsoleServer:
    """The page and its live connection for one backend.

    Args:
        backend: :class:`cjik.console.backends.SimBackend` or ``BridgeBackend``.
        token: the session's token.
        host, port: where to listen (port 0: any free port, see :attr:`port` once started).
        rate: frames a second sent to each page.
    """

    def __init__(
        self, backend: Backend, token: str, host: str = "127.0.0.1", port: int = 8765,
        rate: float = 20.0,
    ) -> None:  # fmt: skip
        self.backend, self.token, self.host, self.port = backend, token, host, port
        self.rate = rate
        self.desk = ControlDesk()
        self._ids = itertools.count(1)
        self.clients: dict[str, ServerConnection] = {}
        self.errors: list[str] = []  # refused messages (the last 100)

    # -- HTTP -----------------------------------------------------------------------------
    def _authorised(self, request: Request, query: dict[str, list[str]]) -> bool:
        given = query.get("token", [""])[0]
        if not given:
            cookie = SimpleCookie(request.headers.get("Cookie", ""))
            given = cookie[COOKIE].value if COOKIE in cookie else ""
        return secrets.compare_digest(given.encode(), self.token.encode())

    def _response(self, status: int, body: bytes, kind: str, cookie: bool = False) -> Response:
        headers = Headers()
        headers["Content-Type"] = kind
        headers["Content-Length"] = str(len(body))
        headers["Cache-Control"] = "no-store"
        if cookie:
            headers["Set-Cookie"] = f"{COOKIE}={self.token}; HttpOnly; SameSite=Strict; Path=/"
        phrase = http.HTTPStatus(status).phrase
        return Response(status, phrase, headers, body)

    def process_request(self, connection: ServerConnection, request: Request) -> Response | None:
        url = urlsplit(request.path)
        query = parse_qs(url.query)
        if not self._authorised(request, query):
            return self._response(403, b"403: this console needs its token (?token=...)\n",
                                  "text/plain; charset=utf-8")  # fmt: skip
        if url.path == "/ws":
            return None  # the WebSocket handshake goes on
        if url.path in ("/", "/index.html"):
            page = (STATIC / "index.html").read_bytes()
            return self._response(200, page, "text/html; charset=utf-8", cookie=True)
        if url.path == "/api/scene":
            return self._response(200, _json(self.backend.describe()).encode(), "application/json")
        if url.path == "/api/status":
            snap = self.backend.snapshot()
            body = {**snap.get("status", {}), "markers": snap.get("markers", {}),
                    "controlled": self.desk.holder is not None}  # fmt: skip
            return self._response(200, _json(body).encode(), "application/json")
        if url.path.startswith("/static/"):
            path = (STATIC / url.path[len("/static/") :]).resolve()
            if STATIC.resolve() in path.parents and path.is_file():
                kind = mimetypes.guess_type(path.name)[0] or "application/octet-stream"
                if path.suffix == ".js":
                    kind = "text/javascript"
                return self._response(200, path.read_bytes(), kind)
        return self._response(404, b"404\n", "text/plain; charset=utf-8")

    # -- the live connection ----------------------------------------------------------------
    async def _send_control(self, client: str, ws: ServerConnection) -> None:
        await ws.send(_json({"type": "control", "holder": self.desk.holds(client),
                             "free": self.desk.holder is None}))  # fmt: skip

    async def _broadcast_control(self) -> None:
        for client, ws in list(self.clients.items()):
            try:
                await self._send_control(client, ws)
            except ConnectionClosed:
                pass

    async def handler(self, ws: ServerConnection) -> None:
        client = f"page-{next(self._ids)}"
        self.clients[client] = ws
        self.desk.join(client)
        sender = asyncio.create_task(self._frames(ws))
        try:
            await ws.send(_json(self.backend.describe()))
            await self._broadcast_control()
            async for raw in ws:
                try:
                    changed = self._receive(client, raw)
                except InvalidInputError as exc:
                    self.errors = [*self.errors[-99:], f"{client}: {exc}"]
                    await ws.send(_json({"type": "error", "message": str(exc)}))
                    continue
                if changed:
                    await self._broadcast_control()
        except ConnectionClosed:
            pass
        finally:
            sender.cancel()
            self.clients.pop(client, None)
            if self.desk.leave(client):
                self.backend.input.release()  # a lost connection halts (never latched)
            await self._broadcast_control()

    def _receive(self, client: str, raw: str | bytes) -> bool:
        """Apply one message; True if who holds control changed."""
        if isinstance(raw, bytes) or len(raw) > MAX_MESSAGE:
            raise InvalidInputError("messages are JSON text of at most 64 KiB")
        try:
            message = json.loads(raw)
        except json.JSONDecodeError as exc:
            raise InvalidInputError(f"not JSON: {exc}") from exc
        if not isinstance(message, dict) or not isinstance(message.get("type"), str):
            raise InvalidInputError("a message is an object with a 'type'")
        kind = message["type"]
        controls = self.desk.holds(client)
        if kind == "estop":
            self.backend.input.emergency_stop()  # from any page
            return False
        if kind == "take":
            return self.desk.take(client)
        if not controls:
            if kind in ("input", "target", "reset", "handover"):
                return False  # view-only: nothing moves
            raise InvalidInputError(f"unknown message type {kind!r}")
        if kind == "input":
            self.backend.input.update(InputState.parse(message))
        elif kind == "target":
            self.backend.input.set_target(parse_pose(message))
        elif kind == "reset":
            self.backend.request("reset")
        elif kind == "handover":
            self.backend.input.release()
            return self.desk.hand_over(client)
        else:
            raise InvalidInputError(f"unknown message type {kind!r}")
        return False

    async def _frames(self, ws: ServerConnection) -> None:
        last = None
        try:
            while True:
                snap = self.backend.snapshot()
                if snap is not last and snap:
                    await ws.send(_json(snap))
                    last = snap
                await asyncio.sleep(1.0 / self.rate)
        except ConnectionClosed:
            pass

    # -- running ------------------------------------------------------------------------
    async def serve(self, until: asyncio.Event, started: asyncio.Event | None = None) -> None:
        """Serve until ``until`` is set (``started`` is set once listening, :attr:`port`
        then the real port)."""
        async with serve(
            self.handler, self.host, self.port, process_request=self.process_request,
            max_size=MAX_MESSAGE, ping_interval=5, ping_timeout=5,
        ) as server:  # fmt: skip
            self.port = server.sockets[0].getsockname()[1] if server.sockets else self.port
            if started is not None:
                started.set()
            await until.wait()
