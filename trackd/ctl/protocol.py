"""The control protocol between ``trackctl`` and the daemon, and the ``ControlTarget`` it drives.

One request per line, one response per line, both JSON objects (newline-delimited JSON, so
``socat - UNIX-CONNECT:/run/trackd/ctl.sock`` is a usable client)::

    → {"v": 1, "id": 7, "cmd": "override", "args": {"action_id": 13, "seconds": 2.0}}
    ← {"v": 1, "id": 7, "ok": true, "result": {}}
    ← {"v": 1, "id": 7, "ok": false, "error": {"code": "refused", "message": "e-stop is latched"}}

``id`` is optional and echoed back. Everything here is sans-IO: bytes in, objects out. The server
(:mod:`trackd.runtime.control_server`) and the client (:mod:`trackd.ctl.client`) own the sockets.
An error whose code is in :data:`FATAL_CODES` is the last line of its connection.
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

from trackd.core.operator_modes import OPERATOR_MODES
from trackd.errors import TrackdError

PROTOCOL_VERSION = 1

MAX_TEXT_CHARS = 200
MAX_OVERRIDE_S = 600.0
#: The e-stop datagram socket's file name when ``[control] estop_socket`` is not set: it lies
#: beside the control socket.
ESTOP_SOCKET_NAME = "estop.sock"
DEFAULT_ESTOP_REASON = "trackctl estop"

# Error codes. A client maps "refused" and "forbidden" to exit status 1.
E_MALFORMED = "malformed"  # not one JSON object on one line
E_TOO_LARGE = "too-large"
E_VERSION = "version"
E_UNKNOWN = "unknown-command"
E_BAD_ARGS = "bad-args"
E_FORBIDDEN = "forbidden"  # peer credentials not allowed
E_TIMEOUT = "timeout"  # a request took too long to arrive (slow-loris)
E_BUSY = "busy"
E_REFUSED = "refused"  # the daemon understood and declined (with its reason)
E_INTERNAL = "internal"
#: The connection is closed after answering one of these: the peer is broken or hostile.
FATAL_CODES = frozenset({E_MALFORMED, E_TOO_LARGE, E_VERSION, E_UNKNOWN, E_BAD_ARGS, E_FORBIDDEN, E_TIMEOUT, E_BUSY})


class Refused(TrackdError):
    """Raised by a :class:`ControlTarget` method to decline a request; the message is the reason."""

    exit_code = 1


class ProtocolError(Exception):
    """A request that cannot be served, with the error code its response carries."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message


@runtime_checkable
class ControlTarget(Protocol):
    """What the daemon offers the control socket. Every method is called on the event loop and
    must return promptly (it only records the operator's wish; the next tick acts on it).

    A method declines by raising :class:`Refused` (or any :class:`TrackdError`, or ValueError for
    a value it cannot take, such as an action ID outside its table) with the reason.

    ``status()`` returns a JSON-serialisable dict; the keys ``trackctl status`` shows are
    documented in docs/trackctl.md (mode, health, estop, link, tasks, action, policy, log,
    uptime_s); missing keys show as "?".
    """

    def status(self) -> dict[str, Any]: ...
    def estop(self, reason: str) -> None: ...
    def resume(self) -> None: ...
    def override(self, action_id: int, seconds: float) -> None: ...
    def set_mode(self, name: str) -> None: ...
    def mark(self, label: str) -> None: ...


# ---------------------------------------------------------------------------------------------
# Requests


@dataclass(frozen=True, slots=True)
class Request:
    cmd: str
    args: dict[str, Any] = field(default_factory=dict)
    id: int | str | None = None


def _text(args: Mapping[str, Any], key: str, *, required: bool, default: str = "") -> str:
    value = args.get(key, None)
    if value is None:
        if required:
            raise ProtocolError(E_BAD_ARGS, f"{key!r} is required")
        return default
    if not isinstance(value, str):
        raise ProtocolError(E_BAD_ARGS, f"{key!r} must be a string")
    if len(value) > MAX_TEXT_CHARS or not value.isprintable():
        raise ProtocolError(E_BAD_ARGS, f"{key!r} must be at most {MAX_TEXT_CHARS} printable characters")
    return value


def _no_args(args: Mapping[str, Any]) -> dict[str, Any]:
    return {}


def clean_reason(reason: object, default: str = DEFAULT_ESTOP_REASON) -> str:
    """Any value → a reason fit for the log: printable, at most :data:`MAX_TEXT_CHARS`."""
    text = "".join(ch for ch in str(reason if reason is not None else "") if ch.isprintable())
    return text.strip()[:MAX_TEXT_CHARS].strip() or default


def _estop_args(args: Mapping[str, Any]) -> dict[str, Any]:
    # Stopping is always the safe answer: a bad reason is cleaned up, never a refusal.
    return {"reason": clean_reason(args.get("reason"))}


def estop_path_for(socket_path: str) -> str:
    """Where the e-stop datagram socket is when nothing names it: beside the control socket."""
    return os.path.join(os.path.dirname(socket_path), ESTOP_SOCKET_NAME)


# A request that cannot be parsed (too long, bad JSON, cut off) but says it is an e-stop is
# carried out anyway. A false match latches an e-stop: the safe side.
_ESTOP_MARK = re.compile(rb'"cmd"\s*:\s*"estop"')
_REASON = re.compile(rb'"reason"\s*:\s*"((?:[^"\\]|\\.){0,%d})' % MAX_TEXT_CHARS)
#: Bytes of one chunk's tail kept when scanning a long line for :data:`_ESTOP_MARK`.
ESTOP_MARK_WINDOW = 64


def looks_like_estop(data: bytes) -> bool:
    return _ESTOP_MARK.search(data) is not None


def salvaged_reason(data: bytes, why: str) -> str:
    """The reason of an e-stop request that could not be parsed, as far as it can be read."""
    match = _REASON.search(data)
    text = match.group(1).decode("utf-8", "replace") if match else ""
    return clean_reason(text, default=f"e-stop request ({why})")


def _override_args(args: Mapping[str, Any]) -> dict[str, Any]:
    action = args.get("action_id")
    if isinstance(action, bool) or not isinstance(action, int) or action < 0:
        raise ProtocolError(E_BAD_ARGS, "'action_id' must be a non-negative integer")
    seconds = args.get("seconds")
    if isinstance(seconds, bool) or not isinstance(seconds, (int, float)) or not math.isfinite(seconds):
        raise ProtocolError(E_BAD_ARGS, "'seconds' must be a number")
    if not 0 < seconds <= MAX_OVERRIDE_S:
        raise ProtocolError(E_BAD_ARGS, f"'seconds' must be in (0, {MAX_OVERRIDE_S:g}]")
    return {"action_id": action, "seconds": float(seconds)}


def _mode_args(args: Mapping[str, Any]) -> dict[str, Any]:
    name = _text(args, "name", required=True)
    if name not in OPERATOR_MODES:
        raise ProtocolError(E_BAD_ARGS, f"mode must be one of {', '.join(OPERATOR_MODES)}; got {name!r}")
    return {"name": name}


def _mark_args(args: Mapping[str, Any]) -> dict[str, Any]:
    label = _text(args, "label", required=True)
    if not label.strip():
        raise ProtocolError(E_BAD_ARGS, "'label' must not be blank")
    return {"label": label}


@dataclass(frozen=True, slots=True)
class Command:
    """One control command: how its arguments are checked, and what it does on the target."""

    #: args as they arrived → the args ``run`` gets; raises :class:`ProtocolError` (bad-args).
    validate: Callable[[Mapping[str, Any]], dict[str, Any]]
    #: Carries it out; returns the response's result (None: an empty one).
    run: Callable[[ControlTarget, dict[str, Any]], Mapping[str, Any] | None]


def _estop(target: ControlTarget, reason: str) -> dict[str, Any]:
    """Latch the e-stop; the answer is the same on every path (stream, unparsed, datagram)."""
    target.estop(reason)
    return {"latched": True}


#: The allow-list, its validation and its dispatch in one table: nothing else reaches the daemon.
COMMANDS: dict[str, Command] = {
    "hello": Command(_no_args, lambda target, args: hello()),
    "status": Command(_no_args, lambda target, args: target.status()),
    "estop": Command(_estop_args, lambda target, args: _estop(target, args["reason"])),
    "resume": Command(_no_args, lambda target, args: target.resume()),
    "override": Command(_override_args, lambda target, args: target.override(args["action_id"], args["seconds"])),
    "mode": Command(_mode_args, lambda target, args: target.set_mode(args["name"])),
    "mark": Command(_mark_args, lambda target, args: target.mark(args["label"])),
}


def _reject_constant(name: str) -> Any:
    raise ValueError(f"{name} is not allowed")


def decode_request(line: bytes) -> Request:
    """One request line (without its newline) → a validated :class:`Request`.

    Raises :class:`ProtocolError` for anything else: bad UTF-8, bad JSON (including NaN and
    nesting deep enough to exhaust the parser), a wrong version, an unknown command, bad args.
    """
    try:
        data = json.loads(line.decode("utf-8"), parse_constant=_reject_constant)
    except (ValueError, RecursionError) as exc:  # UnicodeDecodeError and JSONDecodeError are ValueErrors
        raise ProtocolError(E_MALFORMED, f"not a JSON object: {str(exc)[:80]}") from None
    if not isinstance(data, dict):
        raise ProtocolError(E_MALFORMED, "a request is a JSON object")
    ident = data.get("id")
    id_ok = ident is None or (not isinstance(ident, bool) and isinstance(ident, (int, str)) and len(str(ident)) <= 64)
    cmd = data.get("cmd")
    if cmd == "estop":  # stopping is always the safe answer: no version, id or args can refuse it
        args = data.get("args")
        return Request("estop", _estop_args(args if isinstance(args, dict) else {}), ident if id_ok else None)
    if data.get("v") != PROTOCOL_VERSION:
        raise ProtocolError(E_VERSION, f"protocol version {PROTOCOL_VERSION} expected (\"v\": {PROTOCOL_VERSION})")
    if not id_ok:
        raise ProtocolError(E_MALFORMED, "'id' must be an integer or a short string")
    command = COMMANDS.get(cmd) if isinstance(cmd, str) else None
    if command is None:
        shown = repr(cmd)[:40]
        raise ProtocolError(E_UNKNOWN, f"unknown command {shown}; known: {', '.join(COMMANDS)}")
    args = data.get("args", {})
    if not isinstance(args, dict):
        raise ProtocolError(E_BAD_ARGS, "'args' must be an object")
    return Request(cmd, command.validate(args), ident)


def encode_request(cmd: str, args: Mapping[str, Any] | None = None, ident: int | str | None = None) -> bytes:
    message: dict[str, Any] = {"v": PROTOCOL_VERSION, "cmd": cmd, "args": dict(args or {})}
    if ident is not None:
        message["id"] = ident
    return json.dumps(message, separators=(",", ":")).encode() + b"\n"


# ---------------------------------------------------------------------------------------------
# Responses


def _json_default(obj: Any) -> Any:
    # Status dicts may hold enums, tuples of numpy scalars, paths: render them, never fail.
    if hasattr(obj, "value") and isinstance(obj.value, (str, int, float)):
        return obj.value
    if hasattr(obj, "item"):
        return obj.item()
    return str(obj)


def _finite(obj: Any) -> Any:
    """JSON has no NaN or infinity: they become null."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {str(k): _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


def encode_ok(result: Mapping[str, Any] | None = None, ident: int | str | None = None) -> bytes:
    message = {"v": PROTOCOL_VERSION, "id": ident, "ok": True, "result": _finite(dict(result or {}))}
    return json.dumps(message, separators=(",", ":"), default=_json_default, allow_nan=False).encode() + b"\n"


def encode_error(code: str, message: str, ident: int | str | None = None) -> bytes:
    body = {"v": PROTOCOL_VERSION, "id": ident, "ok": False, "error": {"code": code, "message": message}}
    return json.dumps(body, separators=(",", ":")).encode() + b"\n"


@dataclass(frozen=True, slots=True)
class Response:
    ok: bool
    result: dict[str, Any] = field(default_factory=dict)
    code: str = ""
    message: str = ""
    id: int | str | None = None


def decode_response(line: bytes) -> Response:
    try:
        data = json.loads(line.decode("utf-8"))
    except (ValueError, RecursionError):
        raise ProtocolError(E_MALFORMED, "the daemon sent a line that is not JSON") from None
    if not isinstance(data, dict) or not isinstance(data.get("ok"), bool):
        raise ProtocolError(E_MALFORMED, "the daemon sent a response without 'ok'")
    if data["ok"]:
        result = data.get("result")
        return Response(True, result if isinstance(result, dict) else {}, id=data.get("id"))
    error = data.get("error") if isinstance(data.get("error"), dict) else {}
    return Response(False, code=str(error.get("code", E_INTERNAL)), message=str(error.get("message", "")), id=data.get("id"))


# ---------------------------------------------------------------------------------------------
# Serving one request (the server's whole decision, without the socket)


@dataclass(frozen=True, slots=True)
class Reply:
    data: bytes
    keep_open: bool
    ok: bool


def hello() -> dict[str, Any]:
    return {"protocol": PROTOCOL_VERSION, "commands": list(COMMANDS), "modes": list(OPERATOR_MODES)}


def execute(target: ControlTarget, request: Request) -> dict[str, Any]:
    """Carry out a validated request on the target. Raises :class:`Refused`/TrackdError to decline."""
    command = COMMANDS.get(request.cmd)
    if command is None:
        raise ProtocolError(E_UNKNOWN, f"unknown command {request.cmd!r}")
    return dict(command.run(target, request.args) or {})


def respond(
    target: ControlTarget, line: bytes, on_crash: Callable[[Request, BaseException], None] | None = None
) -> Reply:
    """One request line → the response line, and whether the connection stays open.

    A target method that crashes (anything but TrackdError) is answered "internal" and reported
    to ``on_crash``: a bug behind one request must not take the control socket down.
    """
    try:
        request = decode_request(line)
    except ProtocolError as exc:
        if looks_like_estop(line):
            return estop_anyway(target, line, exc, on_crash)
        return Reply(encode_error(exc.code, exc.message), exc.code not in FATAL_CODES, False)
    try:
        result = execute(target, request)
    except ProtocolError as exc:
        return Reply(encode_error(exc.code, exc.message, request.id), exc.code not in FATAL_CODES, False)
    except (TrackdError, ValueError) as exc:  # a ValueError is the target refusing a bad value
        return Reply(encode_error(E_REFUSED, str(exc) or type(exc).__name__, request.id), True, False)
    except Exception as exc:
        if on_crash is not None:
            on_crash(request, exc)
        return Reply(encode_error(E_INTERNAL, f"{request.cmd} failed: {type(exc).__name__}", request.id), True, False)
    try:
        return Reply(encode_ok(result, request.id), True, True)
    except (TypeError, ValueError) as exc:
        return Reply(encode_error(E_INTERNAL, f"status could not be encoded: {exc}", request.id), True, False)


def estop_anyway(
    target: ControlTarget, data: bytes, error: ProtocolError, on_crash: Callable[[Request, BaseException], None] | None = None
) -> Reply:
    """An e-stop request the protocol cannot parse (``error``) is carried out all the same;
    the reply confirms it and the connection closes, as after any fatal error."""
    request = Request("estop", {"reason": salvaged_reason(data, error.code)})
    try:
        target.estop(request.args["reason"])
    except Exception as exc:
        if on_crash is not None:
            on_crash(request, exc)
        return Reply(encode_error(E_INTERNAL, f"estop failed: {type(exc).__name__}"), False, False)
    return Reply(encode_ok({"latched": True, "note": f"request not understood ({error.code}: {error.message})"}), False, True)
