"""The web view: an aiohttp application in the daemon's loop, and the ``web`` frame sink.

Routes: ``/`` and its two assets (the page, from ``static/``); ``/events`` (Server-Sent Events:
one ``init`` message with the course, the action labels and the recent history, then a
``frame`` at ``rate_hz``); ``/api/status`` (the snapshot, JSON); ``POST /api/estop``,
``/api/resume``, ``/api/mode`` (the control socket's rights: see :mod:`trackd.web.guard`).
The e-stop goes through the daemon's own ``estop_now`` — the path ``trackctl estop`` takes — and
is latched, motors stopped on the wire, before the answer is written.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
from collections.abc import Awaitable, Callable
from importlib import resources
from typing import Any

from aiohttp import web

from trackd.ctl.protocol import clean_reason
from trackd.errors import TrackdError
from trackd.logsetup import get_logger
from trackd.records import Record
from trackd.web.feed import Clients, Feed, course_of, pose_of
from trackd.web.guard import Guard, Refusal
from trackd.web.options import WebOptions
from trackd.web.token import TOKEN_HEADER, TokenFile

log = get_logger("trackd.web")

#: Seconds between two status snapshots in the stream (task rates, health); a control request
#: makes the next frame carry one at once.
STATUS_PERIOD_S = 0.5
_ASSETS = {"/": ("index.html", "text/html"), "/app.js": ("app.js", "text/javascript"), "/style.css": ("style.css", "text/css")}
_HEADERS = {
    "Cache-Control": "no-store",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Content-Security-Policy": "default-src 'self'; img-src 'self' data:; frame-ancestors 'none'; form-action 'none'",
    "X-Frame-Options": "DENY",
}
OPERATOR_MODES = ("auto", "teleop", "hold")


def _finite(value: Any) -> Any:
    """``value`` with every NaN or infinity as None: JSON has no NaN, and the page's parser
    would reject the whole frame over one."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def status_snapshot(status: dict[str, Any]) -> dict[str, Any]:
    """The part of the daemon's status the page shows (trackctl status has the rest)."""
    keep = ("ready", "uptime_s", "mode", "mission_mode", "health", "estop", "action", "override", "teleop")
    out = {k: status.get(k) for k in keep}
    link = status.get("link") or {}
    out["link"] = {"state": link.get("state"), "reason": link.get("reason")}
    policy = status.get("policy") or {}
    out["policy"] = {"name": policy.get("name"), "latency_ms": policy.get("latency_ms")}
    out["tasks"] = {name: {"rate_hz": s.get("rate_hz"), "target_hz": s.get("target_hz"), "overruns": s.get("overruns")}
                    for name, s in (status.get("tasks") or {}).items()}
    return _finite(out)


class WebView:
    """The ``web`` frame sink (see :class:`trackd.interfaces.FrameSink`)."""

    def __init__(
        self,
        options: WebOptions,
        token: TokenFile,
        *,
        control: Any = None,
        estop: Callable[[str], None] | None = None,
        world: Any = None,
        labels: dict[int, str] | None = None,
        tick_hz: float = 10.0,
        clock: Callable[[], float],
    ) -> None:
        self.options = options
        self.token = token
        self.control = control
        self.estop = estop
        self.world = world
        self.clock = clock
        self.feed = Feed(max(1, int(options.history_s * tick_hz)), clock)
        self.clients = Clients(options.max_clients, options.queue_frames)
        self.guard = Guard(options.hosts(), token.matches)
        self.counters: dict[str, int] = {"errors": 0, "estops": 0, "resumes": 0, "modes": 0}
        self._labels = json.dumps({str(k): v for k, v in (labels or {}).items()})
        self._course = json.dumps(course_of(world))
        self._status_due = 0.0
        self._runner: web.AppRunner | None = None
        self.port = options.port
        self.assets = {path: (resources.files("trackd.web").joinpath("static", name).read_bytes(), kind)
                       for path, (name, kind) in _ASSETS.items()}

    @property
    def url(self) -> str:
        host = f"[{self.options.host}]" if ":" in self.options.host else self.options.host
        return f"http://{'127.0.0.1' if self.options.bind_all() else host}:{self.port}/"

    # -- lifecycle ---------------------------------------------------------------------------

    async def start(self) -> None:
        """Listen (a port in use is one line), then write the token: both before READY."""
        app = web.Application(middlewares=[self._guarded], client_max_size=4096)
        app.router.add_get("/", self._asset)
        app.router.add_get("/app.js", self._asset)
        app.router.add_get("/style.css", self._asset)
        app.router.add_get("/events", self._events)
        app.router.add_get("/api/status", self._status)
        app.router.add_post("/api/estop", self._estop)
        app.router.add_post("/api/resume", self._resume)
        app.router.add_post("/api/mode", self._mode)
        runner = web.AppRunner(app, access_log=None, handle_signals=False, shutdown_timeout=1.0)
        await runner.setup()
        site = web.TCPSite(runner, self.options.host, self.options.port, reuse_address=True)
        try:
            await site.start()
        except OSError as exc:
            await runner.cleanup()
            why = os.strerror(exc.errno) if exc.errno else str(exc)
            raise TrackdError(
                f"web view: cannot listen on {self.options.host}:{self.options.port}: {why}; "
                "choose another [log.options.web] port (or stop what holds it)"
            ) from None
        self._runner = runner
        server = getattr(site, "_server", None)
        if server is not None and server.sockets:
            self.port = server.sockets[0].getsockname()[1]
        try:
            self.token.write()
        except BaseException:
            await runner.cleanup()
            raise
        if self.options.bind_all():
            log.warning("web view listens on every interface: anyone on this network can watch the robot; "
                        "use 127.0.0.1 and an SSH tunnel on an untrusted network", host=self.options.host)
        log.info("web view", url=self.url, token_file=str(self.token.path))

    def open(self, header: Any) -> None:
        pass

    def write(self, record: Record) -> None:
        self.feed.write(record)

    def stats(self) -> dict[str, Any]:
        return {"url": self.url, "clients": len(self.clients), **self.clients.counters, **self.guard.counters,
                **self.counters, "overflowed": self.feed.overflowed}

    async def run(self) -> None:
        """The publisher: drains what the loop wrote, encodes a frame once, queues it to each page."""
        period = 1.0 / self.options.rate_hz
        while True:
            await asyncio.sleep(period)
            try:
                self.publish()
            except Exception:  # the view must never take the daemon down; logged once, counted
                self.counters["errors"] += 1
                if self.counters["errors"] == 1:
                    log.exception("web view: a frame failed (further failures are counted)")

    def publish(self) -> None:
        now = self.clock()
        ticks, events = self.feed.take()
        pose = self.feed.add_pose(pose_of(self.world), now) if self.world is not None else None
        if not len(self.clients):
            return  # nobody watching: no status, no encoding beyond the history
        parts = [f'{{"type":"frame","t":{now:.3f},"ticks":[', ",".join(ticks), "]"]
        if events:
            parts += [',"events":[', ",".join(events), "]"]
        if pose is not None:
            parts += [',"pose":', pose]
        if now >= self._status_due:
            parts += [',"status":', self._status_json()]
            self._status_due = now + STATUS_PERIOD_S
        parts.append("}")
        self.clients.broadcast(_sse("".join(parts)))

    def _status_json(self) -> str:
        status = status_snapshot(self.control.status()) if self.control is not None else None
        if status is not None:
            status["web"] = {"clients": len(self.clients), **self.clients.counters, **self.guard.counters}
        return json.dumps(status, allow_nan=False, default=str)

    async def close(self) -> None:
        for client in list(self.clients.active):
            self.clients.remove(client)
            client.abort()
        if self._runner is not None:
            await self._runner.cleanup()
            self._runner = None
        self.token.remove()

    # -- requests ----------------------------------------------------------------------------

    @web.middleware
    async def _guarded(self, request: web.Request, handler: Callable[[web.Request], Awaitable[web.StreamResponse]]) -> web.StreamResponse:
        headers = request.headers
        refusal: Refusal | None
        if request.method == "POST":
            refusal = self.guard.check_control(headers.get("Host"), headers.get("Origin"),
                                               headers.get("Sec-Fetch-Site"), headers.get(TOKEN_HEADER))
        else:
            refusal = self.guard.check_view(headers.get("Host"), headers.get("Origin"))
        if refusal is not None:
            self.guard.refused(request.remote or "?", refusal)
            return _json({"ok": False, "error": refusal.message}, refusal.status)
        response = await handler(request)
        if not response.prepared:  # the stream set its own before its first byte
            response.headers.update(_HEADERS)
        return response

    async def _asset(self, request: web.Request) -> web.Response:
        body, kind = self.assets[request.path]
        return web.Response(body=body, content_type=kind, charset="utf-8")

    async def _status(self, request: web.Request) -> web.Response:
        return web.Response(text=self._status_json(), content_type="application/json")

    async def _events(self, request: web.Request) -> web.StreamResponse:
        if self.clients.full():
            self.clients.counters["refused_busy"] += 1
            return _json({"ok": False, "error": f"{self.options.max_clients} pages are watching already"}, 503)
        response = web.StreamResponse(headers={"Content-Type": "text/event-stream", "X-Accel-Buffering": "no"})
        response.headers.update(_HEADERS)
        await response.prepare(request)
        task, transport = asyncio.current_task(), request.transport

        def abort() -> None:
            if transport is not None:
                transport.abort()
            if task is not None and task is not asyncio.current_task():  # else it is returning anyway
                task.cancel()

        client = self.clients.add(request.remote or "?", abort)
        try:
            async with asyncio.timeout(self.options.send_timeout_s * 5):
                await response.write(_sse(self._init_json()))
            while not client.dropped:
                data = await client.queue.get()
                async with asyncio.timeout(self.options.send_timeout_s):
                    await response.write(data)
                client.sent += 1
        except TimeoutError:
            self.clients.drop(client, f"a frame took over {self.options.send_timeout_s:g} s to send")
        except (ConnectionError, RuntimeError):
            pass  # the page went away
        finally:
            self.clients.remove(client)
        return response

    def _init_json(self) -> str:
        f = self.feed
        return "".join([
            f'{{"type":"init","rate_hz":{self.options.rate_hz},"history_s":{self.options.history_s},',
            f'"t":{self.clock():.3f},"labels":{self._labels},"course":{self._course},',
            f'"modes":{json.dumps(list(OPERATOR_MODES))},"control":{json.dumps(self.control is not None)},',
            '"ticks":[', ",".join(f.history), '],"trail":[', ",".join(f.trail), '],"events":[', ",".join(f.events),
            '],"status":', self._status_json(), "}",
        ])

    async def _body(self, request: web.Request) -> dict[str, Any]:
        if not request.can_read_body:
            return {}
        try:
            body = await request.json()
        except (ValueError, UnicodeDecodeError):
            raise web.HTTPBadRequest(text='{"ok":false,"error":"the body must be a JSON object"}', content_type="application/json") from None
        if not isinstance(body, dict):
            raise web.HTTPBadRequest(text='{"ok":false,"error":"the body must be a JSON object"}', content_type="application/json")
        return body

    async def _estop(self, request: web.Request) -> web.Response:
        # Latch first, read the body after: nothing the page sent can delay or prevent the stop.
        if self.estop is None:
            return _json({"ok": False, "error": "no daemon to stop (the view runs outside trackd run)"}, 503)
        self.estop(f"web view e-stop from {request.remote or '?'}")
        self.counters["estops"] += 1
        self._status_due = 0.0
        return _json({"ok": True, "estop": self._estop_state()})

    def _estop_state(self) -> Any:
        try:
            return self.control.status().get("estop") if self.control is not None else None
        except Exception:
            return None

    async def _resume(self, request: web.Request) -> web.Response:
        return await self._command(request, "resumes", lambda body: self.control.resume())

    async def _mode(self, request: web.Request) -> web.Response:
        def set_mode(body: dict[str, Any]) -> None:
            mode = body.get("mode")
            if mode not in OPERATOR_MODES:
                raise web.HTTPBadRequest(
                    text=json.dumps({"ok": False, "error": f"mode must be one of {', '.join(OPERATOR_MODES)}; got {clean_reason(mode, '')!r}"}),
                    content_type="application/json")
            self.control.set_mode(mode)

        return await self._command(request, "modes", set_mode)

    async def _command(self, request: web.Request, counter: str, act: Callable[[dict[str, Any]], None]) -> web.Response:
        if self.control is None:
            return _json({"ok": False, "error": "no daemon to control (the view runs outside trackd run)"}, 503)
        body = await self._body(request)
        try:
            act(body)
        except TrackdError as exc:  # the daemon declined (no e-stop latched, still starting)
            return _json({"ok": False, "error": str(exc)}, 409)
        self.counters[counter] += 1
        self._status_due = 0.0
        return _json({"ok": True})


def _sse(data: str) -> bytes:
    return f"data: {data}\n\n".encode()


def _json(obj: Any, status: int = 200) -> web.Response:
    return web.json_response(obj, status=status, headers=_HEADERS)
