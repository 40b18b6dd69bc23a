"""The console's web server (aiohttp): the page, its WebSocket feed, and the command endpoint.

Routes::

    GET  /                 the page (the session's token and the mode written into it)
    GET  /static/...       its script and style sheet (package data; nothing from the internet)
    GET  /ws?token=T       the live feed: a ``hello`` (events so far), then a ``frame`` every
                           1/FEED_HZ s and an ``ack`` as each command's acknowledgements come in
    GET  /api/replay?token=T   the whole replay (``--replay``)
    POST /api/command      ``{"action": "land", "target": 2 | "all"}``, JSON, with the
                           header ``X-Console-Token: T``

Security (docs/console.md): a command is only ever a POST (no GET does anything); it needs the
per-session token ``T`` (random, in the page only) *and* an ``Origin`` equal to the page's own,
so a page of another origin can neither send one nor read the token; the WebSocket checks both
too. Without an operator the console is read-only: the endpoint answers 403 and the page shows
no command. With ``access_token`` (``--token``, needed off loopback) the page itself is served
only to ``/?token=ACCESS``.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import json
import logging
import math
import secrets
from importlib import resources
from typing import Any, Protocol

from aiohttp import WSMsgType, web

from companion.console.feed import ACTIONS

_log = logging.getLogger(__name__)

#: Frames pushed per second to every page.
FEED_HZ = 25.0
#: A page that cannot take a frame within this long is dropped, s.
SEND_TIMEOUT_S = 2.0
TOKEN_HEADER = "X-Console-Token"


class Source(Protocol):
    """What the server needs of the live swarm (:class:`~companion.console.live.LiveSource`)."""

    operator: str | None

    def frame(self) -> dict[str, Any]: ...

    def history(self) -> list[dict[str, Any]]: ...

    def send(self, action: str, target: int | None, drones: list[int],
             on_ack: Any) -> dict[str, Any]: ...


def clean(v: Any) -> Any:
    """``v`` with every non-finite float as ``None`` (JSON has no NaN)."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [clean(x) for x in v]
    return v


def dumps(v: Any) -> str:
    try:
        return json.dumps(v, allow_nan=False, separators=(",", ":"))
    except ValueError:
        return json.dumps(clean(v), separators=(",", ":"))


def _static(name: str) -> bytes:
    return resources.files("companion.console").joinpath("static").joinpath(name).read_bytes()


class Console:
    """One console: its token, its page's settings, the pages connected, the feed task."""

    def __init__(self, *, source: Source | None, page: dict[str, Any],
                 replay: dict[str, Any] | None = None, access_token: str | None = None) -> None:
        self.source = source
        self.replay_text = dumps(replay) if replay is not None else None
        self.token = secrets.token_urlsafe(24)
        self.access_token = access_token
        self.page = {**page, "token": self.token,
                     "mode": "replay" if replay is not None else "live",
                     "operator": source.operator if source is not None else None}
        self.sockets: set[web.WebSocketResponse] = set()
        self.last_frame: dict[str, Any] = {}
        self.commands = 0

    # --- checks ----------------------------------------------------------------------------
    def _same_origin(self, request: web.Request) -> bool:
        origin = request.headers.get("Origin")
        return origin is not None and origin == f"{request.scheme}://{request.host}"

    def _token_ok(self, given: str | None) -> bool:
        return given is not None and hmac.compare_digest(given, self.token)

    # --- routes ----------------------------------------------------------------------------
    async def index(self, request: web.Request) -> web.Response:
        if self.access_token is not None and not hmac.compare_digest(
                request.query.get("token", ""), self.access_token):
            raise web.HTTPForbidden(text="this console needs ?token=ACCESS_TOKEN (--token)\n")
        html = _static("index.html").decode("utf-8").replace(
            "__CONSOLE__", json.dumps(clean(self.page)).replace("<", "\\u003c")
            .replace("&", "\\u0026").replace("'", "\\u0027"))
        return web.Response(text=html, content_type="text/html", headers=_headers(request))

    async def static(self, request: web.Request) -> web.Response:
        name = request.match_info["name"]
        types = {"console.js": "application/javascript", "console.css": "text/css"}
        if name not in types:
            raise web.HTTPNotFound()
        return web.Response(body=_static(name), content_type=types[name],
                            headers={"Cache-Control": "no-cache"})

    async def replay(self, request: web.Request) -> web.Response:
        if self.replay_text is None or not self._token_ok(request.query.get("token")):
            raise web.HTTPForbidden(text="no replay here, or not this page's token\n")
        return web.Response(text=self.replay_text, content_type="application/json")

    async def websocket(self, request: web.Request) -> web.WebSocketResponse:
        if not (self._same_origin(request) and self._token_ok(request.query.get("token"))):
            raise web.HTTPForbidden(text="not this page's token or origin\n")
        ws = web.WebSocketResponse(heartbeat=10.0)
        await ws.prepare(request)
        history = self.source.history() if self.source is not None else []
        await ws.send_str(dumps({"type": "hello", "events": history[-200:]}))
        self.sockets.add(ws)
        try:
            async for msg in ws:  # the page says nothing that matters; read until it goes
                if msg.type == WSMsgType.ERROR:
                    break
        finally:
            self.sockets.discard(ws)
        return ws

    async def command(self, request: web.Request) -> web.Response:
        if not self._same_origin(request):
            raise web.HTTPForbidden(text="cross-origin command refused\n")
        if not self._token_ok(request.headers.get(TOKEN_HEADER)):
            raise web.HTTPForbidden(text="missing or wrong console token\n")
        if self.source is None or self.source.operator is None:
            raise web.HTTPForbidden(text="read-only console: started without --operator\n")
        if request.content_type != "application/json":
            raise web.HTTPUnsupportedMediaType(text="send JSON\n")
        try:
            body = await request.json()
            action, target = body["action"], body.get("target", "all")
            if action not in ACTIONS or not (target == "all" or isinstance(target, int)):
                raise ValueError(action)
        except (ValueError, KeyError, TypeError):
            raise web.HTTPBadRequest(text="expected {\"action\": ..., \"target\": ...}\n") from None
        takers = self.last_frame.get("enabled", {}).get(action, [])
        chosen = takers if target == "all" else [t for t in takers if t == target]
        if not chosen:
            raise web.HTTPConflict(text=f"no drone would take {action!r} now\n")
        self.commands += 1
        cid = self.commands
        asyncio.get_running_loop().create_task(self._send(cid, action, target, chosen))
        return web.json_response({"id": cid, "action": action, "target": target,
                                  "drones": chosen}, status=202)

    # --- work ------------------------------------------------------------------------------
    async def _send(self, cid: int, action: str, target: int | str, drones: list[int]) -> None:
        """Send through the source in threads (one per drone where the swarm-wide command
        would reach drones that should not take it), pushing acknowledgements as they come."""
        assert self.source is not None
        loop = asyncio.get_running_loop()
        others = {"start": "resume", "resume": "start"}.get(action)
        clash = others is not None and bool(self.last_frame.get("enabled", {}).get(others))
        targets: list[int | None] = ([None] if target == "all" and not clash else
                                     [int(target)] if target != "all" else list(drones))
        acked: dict[int | None, frozenset[int]] = {}

        def on_ack(t: int | None) -> Any:
            def push(ids: frozenset[int]) -> None:
                acked[t] = ids
                got = sorted(set().union(*acked.values()))
                loop.call_soon_threadsafe(self._push, {"type": "ack", "id": cid,
                                                       "acked": got, "done": False})
            return push

        results = await asyncio.gather(*(asyncio.to_thread(
            self.source.send, action, t, drones, on_ack(t)) for t in targets),
            return_exceptions=True)
        ok = [r for r in results if isinstance(r, dict)]
        for r in results:
            if isinstance(r, BaseException):
                _log.warning("command %s failed: %s", action, r)
        self._push({"type": "ack", "id": cid, "action": action, "target": target, "done": True,
                    "acked": sorted({i for r in ok for i in r["acked"]}),
                    "expected": sorted({i for r in ok for i in r["expected"]}),
                    "heard": any(r["heard"] for r in ok),
                    "error": None if ok else "not sent (see the console's log)"})

    def _push(self, msg: dict[str, Any]) -> None:
        text = dumps(msg)
        for ws in list(self.sockets):
            asyncio.get_running_loop().create_task(self._send_to(ws, text))

    async def _send_to(self, ws: web.WebSocketResponse, text: str) -> None:
        try:
            await asyncio.wait_for(ws.send_str(text), SEND_TIMEOUT_S)
        except (asyncio.TimeoutError, ConnectionError, RuntimeError):
            self.sockets.discard(ws)
            with contextlib.suppress(Exception):
                await ws.close()

    async def feed(self) -> None:
        """Push a frame to every page, FEED_HZ times a second, until cancelled."""
        assert self.source is not None
        period = 1.0 / FEED_HZ
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        while True:
            self.last_frame = self.source.frame()
            if self.sockets:
                text = dumps(self.last_frame)
                await asyncio.gather(*(self._send_to(ws, text) for ws in list(self.sockets)))
            next_t = max(next_t + period, loop.time())
            await asyncio.sleep(next_t - loop.time())


def _headers(request: web.Request) -> dict[str, str]:
    """The page's own: nothing from elsewhere, no framing by another page (clickjacking)."""
    ws = f"ws://{request.host} wss://{request.host}"
    return {"Content-Security-Policy": f"default-src 'self'; connect-src 'self' {ws}; "
                                       "img-src 'self' data:; frame-ancestors 'none'",
            "X-Frame-Options": "DENY", "Cache-Control": "no-store",
            "Referrer-Policy": "no-referrer"}


def make_app(console: Console) -> web.Application:
    app = web.Application()
    app.router.add_get("/", console.index)
    app.router.add_get("/static/{name}", console.static)
    app.router.add_get("/ws", console.websocket)
    app.router.add_get("/api/replay", console.replay)
    app.router.add_post("/api/command", console.command)

    async def feed_task(app: web.Application) -> Any:
        task = asyncio.get_running_loop().create_task(console.feed()) if console.source else None
        yield
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        for ws in list(console.sockets):
            await ws.close()

    app.cleanup_ctx.append(feed_task)
    return app
