"""The web view: an aiohttp application in the daemon's loop, and the ``web`` frame sink.

Routes: ``/`` and its two assets (the page, from ``static/``); ``/events`` (Server-Sent Events:
one ``init`` message with the course, the action labels and the recent history, then a
``frame`` at ``rate_hz``); ``/api/status`` (the snapshot, JSON); ``POST /api/estop``,
``/api/resume``, ``/api/mode`` (the control socket's rights: see :mod:`trackd.web.guard`).
The e-stop goes through the daemon's own ``estop_now`` — the path ``trackctl estop`` takes — and
is latched, motors stopped on the wire, before the answer is written.

Every connection passes :class:`trackd.web.limits.Gate` (a connection limit in all and per peer,
claimed from the daemon's descriptor budget) and is timed by :class:`trackd.web.limits.Connections`;
a malformed request is a 4xx answer, logged once per kind and counted, never a traceback.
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
from trackd.model.records import Record
from trackd.runtime.fds import BUDGET
from trackd.web.feed import Clients, Feed, course_of, pose_of
from trackd.web.guard import Guard, Refusal
from trackd.web.limits import Connections, Gate, Limits, RequestErrors
from trackd.web.options import WebOptions
from trackd.web.token import TOKEN_HEADER, TokenFile

log = get_logger("trackd.web")

#: Seconds between two status snapshots in the stream (task rates, health); a control request
#: makes the next frame carry one at once.
STATUS_PERIOD_S = 0.5
#: The listen backlog, which is also how many connections asyncio accepts in one go before any
#: can be refused: counted in the descriptor claim.
BACKLOG = 32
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
        self.counters: dict[str, int] = {"errors": 0, "estops": 0, "resumes": 0, "modes": 0, "handler_errors": 0}
        self.connections = Connections(Limits(options.max_connections, options.max_connections_per_peer,
                                              options.header_timeout_s, options.idle_timeout_s, options.request_timeout_s))
        self.request_errors = RequestErrors()
        self._listener: asyncio.AbstractServer | None = None
        self._sweeper: asyncio.Task[None] | None = None
        self._logged_errors: set[str] = set()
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
        # keepalive_timeout only backs up the sweep's idle timeout; logger: malformed requests are
        # logged once per kind (aiohttp would log a traceback for each).
        runner = web.AppRunner(app, access_log=None, handle_signals=False, shutdown_timeout=1.0,
                               logger=self.request_errors, keepalive_timeout=self.options.idle_timeout_s + 1.0)
        await runner.setup()
        # At most half the budget: the control socket (the operators' trackctl) claims after us.
        granted = BUDGET.claim(self, "web view", self.options.max_connections + BACKLOG, share=0.5)
        self.connections.limits.max_connections = max(1, min(self.options.max_connections, granted - BACKLOG))
        handler = runner.server
        assert handler is not None
        try:
            self._listener = await asyncio.get_running_loop().create_server(
                lambda: Gate(self.connections, handler), self.options.host, self.options.port,
                backlog=BACKLOG, reuse_address=True)
        except OSError as exc:
            await runner.cleanup()
            BUDGET.release(self)
            why = os.strerror(exc.errno) if exc.errno else str(exc)
            raise TrackdError(
                f"web view: cannot listen on {self.options.host}:{self.options.port}: {why}; "
                "choose another [log.options.web] port (or stop what holds it)"
            ) from None
        self._runner = runner
        if self._listener.sockets:
            self.port = self._listener.sockets[0].getsockname()[1]
        try:
            self.token.write()
        except BaseException:
            await self.close()
            raise
        self._sweeper = asyncio.get_running_loop().create_task(self._sweep())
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
                **self.counters, "overflowed": self.feed.overflowed, "connections_open": len(self.connections.open),
                **self.connections.counters, **self.request_errors.counters}

    async def _sweep(self) -> None:
        lim = self.connections.limits
        period = min(1.0, max(0.05, min(lim.header_timeout_s, lim.idle_timeout_s, lim.request_timeout_s) / 4))
        while True:
            await asyncio.sleep(period)
            try:
                self.connections.sweep()
            except Exception as exc:  # the view must never take the daemon down; logged once, counted
                self._handler_error("sweep", exc)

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
        if self._sweeper is not None:
            self._sweeper.cancel()
            self._sweeper = None
        if self._listener is not None:
            self._listener.close()
            self._listener = None
        for client in list(self.clients.active):
            self.clients.remove(client)
            client.abort()
        if self._runner is not None:
            await self._runner.cleanup()
            self._runner = None
        self.connections.close_all()
        BUDGET.release(self)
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
        self.connections.begin(request.transport)
        try:
            response = await handler(request)
        except web.HTTPException:
            raise
        except Exception as exc:  # a bug costs this request (500), logged once per kind, counted
            self._handler_error(request.path, exc)
            return _json({"ok": False, "error": f"the view failed on this request ({type(exc).__name__}); see the daemon's log"}, 500)
        finally:
            self.connections.end(request.transport)
        if not response.prepared:  # the stream set its own before its first byte
            response.headers.update(_HEADERS)
        return response

    def _handler_error(self, where: str, exc: Exception) -> None:
        self.counters["handler_errors"] += 1
        kind = type(exc).__name__
        if kind not in self._logged_errors and len(self._logged_errors) < 64:
            self._logged_errors.add(kind)
            log.error("web view: a request failed (further ones like it are only counted)", where=repr(where[:60]),
                      error=f"{kind}: {exc}", exc_info=exc)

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
        self.connections.stream(transport)  # its own send timeout times it, not the sweep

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
