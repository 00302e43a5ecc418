"""The control protocol without a socket: decoding, the allow-list, answers to bad input."""

from __future__ import annotations

import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trackd.ctl import protocol
from trackd.ctl.protocol import (
    COMMANDS,
    E_BAD_ARGS,
    E_INTERNAL,
    E_MALFORMED,
    E_REFUSED,
    E_UNKNOWN,
    E_VERSION,
    FATAL_CODES,
    ControlTarget,
    ProtocolError,
    decode_request,
    decode_response,
    encode_request,
    respond,
)

from .conftest import FakeDaemon


def line(obj: object) -> bytes:
    return json.dumps(obj).encode()


def answer(target: FakeDaemon, raw: bytes) -> tuple[dict, bool]:
    reply = respond(target, raw)
    assert reply.data.endswith(b"\n") and reply.data.count(b"\n") == 1
    return json.loads(reply.data), reply.keep_open


def test_fake_daemon_is_a_control_target() -> None:
    assert isinstance(FakeDaemon(), ControlTarget)


def test_every_allowed_command_round_trips_through_encode_and_decode() -> None:
    args = {
        "status": {},
        "hello": {},
        "resume": {},
        "estop": {"reason": "hand on the robot"},
        "override": {"action_id": 13, "seconds": 2.5},
        "mode": {"name": "hold"},
        "mark": {"label": "demo 3 start"},
    }
    assert set(args) == set(COMMANDS)
    for cmd, a in args.items():
        request = decode_request(encode_request(cmd, a, ident=9).rstrip(b"\n"))
        assert (request.cmd, request.id) == (cmd, 9)
        for key, value in a.items():
            assert request.args[key] == value


def test_each_command_reaches_the_target_method_it_names() -> None:
    target = FakeDaemon()
    for cmd, a in [("estop", {"reason": "r"}), ("resume", {}), ("override", {"action_id": 5, "seconds": 1}),
                   ("mode", {"name": "teleop"}), ("mark", {"label": "x"})]:
        body, keep = answer(target, encode_request(cmd, a).rstrip())
        assert body["ok"] and keep
    assert [c for c, _ in target.calls] == ["estop", "resume", "override", "mode", "mark"]
    assert target.calls[2] == ("override", (5, 1.0))


def test_status_with_nan_is_valid_json_with_null() -> None:
    body, _ = answer(FakeDaemon(), encode_request("status").rstrip())
    assert body["ok"] and body["result"]["nan"] is None


@pytest.mark.parametrize(
    ("raw", "code"),
    [
        (b"", E_MALFORMED),
        (b"status", E_MALFORMED),
        (b"\xff\xfe{}", E_MALFORMED),
        (b'{"v": 1, "cmd": "status"', E_MALFORMED),
        (b"[1, 2]", E_MALFORMED),
        (b'{"v": 1, "cmd": "override", "args": {"action_id": 1, "seconds": NaN}}', E_MALFORMED),
        (b"[" * 5000 + b"]" * 5000, E_MALFORMED),
        (b'{"cmd": "status"}', E_VERSION),
        (b'{"v": 2, "cmd": "status"}', E_VERSION),
        (b'{"v": 1, "cmd": "shutdown"}', E_UNKNOWN),
        (b'{"v": 1, "cmd": "__class__"}', E_UNKNOWN),
        (b'{"v": 1, "cmd": ["status"]}', E_UNKNOWN),
        (b'{"v": 1, "cmd": "status", "args": []}', E_BAD_ARGS),
        (b'{"v": 1, "cmd": "override", "args": {"action_id": -1, "seconds": 1}}', E_BAD_ARGS),
        (b'{"v": 1, "cmd": "override", "args": {"action_id": true, "seconds": 1}}', E_BAD_ARGS),
        (b'{"v": 1, "cmd": "override", "args": {"action_id": 4, "seconds": 0}}', E_BAD_ARGS),
        (b'{"v": 1, "cmd": "override", "args": {"action_id": 4, "seconds": 1e9}}', E_BAD_ARGS),
        (b'{"v": 1, "cmd": "override", "args": {"action_id": 4}}', E_BAD_ARGS),
        (b'{"v": 1, "cmd": "mode", "args": {"name": "turbo"}}', E_BAD_ARGS),
        (b'{"v": 1, "cmd": "mark", "args": {}}', E_BAD_ARGS),
        (b'{"v": 1, "cmd": "mark", "args": {"label": "   "}}', E_BAD_ARGS),
        (b'{"v": 1, "cmd": "mark", "args": {"label": "a\\nb"}}', E_BAD_ARGS),
    ],
)
def test_bad_requests_are_answered_with_an_error_and_close_the_connection(raw: bytes, code: str) -> None:
    target = FakeDaemon()
    body, keep = answer(target, raw)
    assert body["ok"] is False and body["error"]["code"] == code and body["error"]["message"]
    assert not keep
    assert target.calls == []  # nothing reached the daemon


def test_a_refusal_keeps_the_connection_and_carries_the_reason() -> None:
    target = FakeDaemon()
    body, keep = answer(target, encode_request("resume", ident="r1").rstrip())
    assert body == {"v": 1, "id": "r1", "ok": False, "error": {"code": E_REFUSED, "message": "no e-stop is latched"}}
    assert keep


def test_a_crashing_target_method_is_answered_internal_and_reported() -> None:
    crashes = []
    reply = respond(FakeDaemon(), encode_request("mark", {"label": "crash"}).rstrip(), lambda r, e: crashes.append((r.cmd, e)))
    body = json.loads(reply.data)
    assert body["error"]["code"] == E_INTERNAL and reply.keep_open
    assert crashes and crashes[0][0] == "mark" and isinstance(crashes[0][1], RuntimeError)


def test_decode_response_refuses_garbage() -> None:
    with pytest.raises(ProtocolError):
        decode_response(b"hello")
    with pytest.raises(ProtocolError):
        decode_response(b'{"result": {}}')
    assert decode_response(b'{"ok": false}').code == E_INTERNAL


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=600))
def test_fuzz_any_bytes_get_exactly_one_well_formed_answer(raw: bytes) -> None:
    target = FakeDaemon()
    reply = respond(target, raw)
    body = json.loads(reply.data)
    assert isinstance(body["ok"], bool)
    if not body["ok"]:
        assert reply.keep_open == (body["error"]["code"] not in FATAL_CODES)


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=20),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=12,
)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from([*COMMANDS, "reboot", ""]), st.dictionaries(st.sampled_from(["action_id", "seconds", "name", "label", "reason", "x"]), json_values))
def test_fuzz_structured_requests_either_validate_or_get_an_error(cmd: str, args: dict) -> None:
    target = FakeDaemon()
    target.estopped = True  # so resume succeeds and override is refused, both paths run
    reply = respond(target, line({"v": 1, "cmd": cmd, "args": args}))
    body = json.loads(reply.data)
    if body["ok"]:
        assert cmd in COMMANDS
    else:
        assert body["error"]["code"] in {E_BAD_ARGS, E_UNKNOWN, E_REFUSED, E_INTERNAL}


def test_every_command_of_the_allow_list_reaches_its_target_method() -> None:
    args = {"estop": {"reason": "r"}, "override": {"action_id": 3, "seconds": 1.0}, "mode": {"name": "hold"},
            "mark": {"label": "x"}}
    called = {"status": "status", "estop": "estop", "resume": "resume", "override": "override", "mode": "mode",
              "mark": "mark"}
    for cmd in COMMANDS:
        target = FakeDaemon(estopped=cmd == "resume")
        result = protocol.execute(target, decode_request(encode_request(cmd, args.get(cmd)).rstrip(b"\n")))
        if cmd == "hello":
            assert result["commands"] == list(COMMANDS) and target.calls == []
        else:
            assert [name for name, _ in target.calls] == [called[cmd]], cmd


def test_a_request_for_a_command_outside_the_table_is_unknown() -> None:
    with pytest.raises(ProtocolError) as info:
        protocol.execute(FakeDaemon(), protocol.Request("reboot"))
    assert info.value.code == E_UNKNOWN


@pytest.mark.parametrize(
    "raw",
    [
        b'{"v": 1, "cmd": "estop", "args": {"reason": 3}}',
        b'{"v": 1, "cmd": "estop", "args": {"reason": "\\u0000' + b"x" * 500 + b'"}}',
        b'{"v": 9, "cmd": "estop"}',
        b'{"cmd": "estop", "args": {"reason": null}}',
        b'{"v": 1, "cmd": "estop", "id": [1], "args": "now"}',
    ],
)
def test_an_estop_is_carried_out_whatever_its_version_or_reason(raw: bytes) -> None:
    target = FakeDaemon()
    body, keep = answer(target, raw)
    assert body["ok"] and keep and target.estopped
    assert body["result"] == {"latched": True}  # the same answer as the datagram path's
    (_, reason), = target.calls
    assert reason and len(reason) <= 200 and reason.isprintable()
