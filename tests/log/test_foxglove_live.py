"""The ``foxglove`` sink: a Foxglove client reads back, field by field, the records the sink was handed,
on the channels and schemas of the MCAP export; the tick's side is one append; bad settings are one line."""

from __future__ import annotations

import asyncio
import json
import math
import re
import socket
from dataclasses import fields

import pytest

from trackd.errors import TrackdError
from trackd.log.channels import json_schema
from trackd.log.foxglove_live import FoxgloveLive
from trackd.model.records import RECORD_TYPES, Tick

from .foxglove_client import FoxgloveClient
from .records_for_tests import a_demo_run, one_of_each


def plain(value):
    """What a record's field reads as in JSON: NaN and infinities null, keys strings."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    return value


@pytest.fixture
def logged(monkeypatch):
    from trackd.log import foxglove_live

    calls: list[tuple[str, str, dict]] = []
    for level in ("warning", "error"):
        monkeypatch.setattr(foxglove_live.log, level, lambda msg, _l=level, **kw: calls.append((_l, msg, kw)))
    return calls


async def started(**kw) -> FoxgloveLive:
    sink = FoxgloveLive("127.0.0.1", kw.pop("port", 0), queue_records=kw.pop("queue_records", 4096),
                        client_backlog=kw.pop("client_backlog", 4096))
    sink.start()
    return sink


async def until(condition, what: str, timeout_s: float = 10.0) -> None:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while not condition():
        if loop.time() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(0.01)


@pytest.mark.parametrize("records", [one_of_each(), a_demo_run(6.0)], ids=["awkward-values", "demo"])
async def test_a_client_reads_back_every_record_field_by_field(records):
    sink = await started()
    client = await FoxgloveClient(sink.url).connect()
    try:
        await client.subscribe()
        await until(lambda: sink.stats()["subscriptions"] == len(RECORD_TYPES), "the subscriptions")
        for record in records:
            sink.write(record)
        messages = await client.read(len(records))
        assert len(messages) == len(records)
        for i, (message, record) in enumerate(zip(messages, records)):
            assert message.topic == f"/trackd/{record.TYPE}", i
            assert message.log_time == round(record.t * 1e9), i
            got = message.json()
            names = [f.name for f in fields(record)]
            assert sorted(got) == sorted(names), i
            for name in names:
                assert got[name] == plain(getattr(record, name)), f"record {i} ({record.TYPE}).{name}"
        stats = sink.stats()
        assert stats["handed"] == stats["sent"] == len(records) and stats["dropped_queue_full"] == stats["errors"] == 0
        assert stats["clients"] == 1
    finally:
        await client.close()
        await sink.close()


async def test_the_channels_and_schemas_are_the_mcap_exports():
    sink = await started()
    client = await FoxgloveClient(sink.url).connect()
    try:
        assert sorted(client.channels) == sorted(f"/trackd/{name}" for name in RECORD_TYPES)
        for name in RECORD_TYPES:
            channel = client.channels[f"/trackd/{name}"]
            assert channel["encoding"] == "json" and channel["schemaEncoding"] == "jsonschema"
            assert channel["schemaName"] == f"trackd.{name}"
            assert json.loads(channel["schema"]) == json_schema(name)
        assert client.server_info["name"] == "trackd" and client.server_info["capabilities"] == []
    finally:
        await client.close()
        await sink.close()


async def test_a_client_gets_only_what_it_subscribed_to_and_unwatched_records_are_not_encoded():
    sink = await started()
    client = await FoxgloveClient(sink.url).connect()
    try:
        records = a_demo_run(3.0)
        for record in records:  # nobody subscribed yet: taken off the queue, never encoded
            sink.write(record)
        await until(lambda: sink.stats()["unwatched"] == len(records), "the unwatched records to be drained")
        await client.subscribe(["/trackd/tick"])
        await until(lambda: sink.stats()["subscriptions"] == 1, "the subscription")
        for record in records:
            sink.write(record)
        ticks = [r for r in records if isinstance(r, Tick)]
        messages = await client.read(len(ticks))
        assert {m.topic for m in messages} == {"/trackd/tick"}
        assert [m.json()["tick"] for m in messages] == [t.tick for t in ticks]
        await until(lambda: sink.stats()["queued"] == 0, "the queue to drain")
        assert sink.stats()["sent"] == len(ticks)
    finally:
        await client.close()
        await sink.close()


async def test_a_full_queue_drops_its_oldest_records_counts_them_and_says_so_once(logged):
    sink = FoxgloveLive("127.0.0.1", 0, queue_records=64, client_backlog=64)  # no sender: nothing drains
    records = a_demo_run(5.0)
    for record in records:
        sink.write(record)
    stats = sink.stats()
    assert stats["queued"] == 64 and stats["dropped_queue_full"] == len(records) - 64 and stats["handed"] == len(records)
    assert list(sink._pending) == records[-64:]  # the newest are kept: a viewer wants what is happening now
    sink.report()
    sink.write(records[0])
    sink.report()
    assert len(logged) == 1 and "queue was full" in logged[0][1]
    assert logged[0][2]["dropped"] == len(records) - 64
    await sink.close()


async def test_a_record_that_cannot_be_sent_is_counted_and_logged_once_and_the_rest_go_on(logged):
    sink = await started()
    client = await FoxgloveClient(sink.url).connect()
    try:
        await client.subscribe(["/trackd/tick"])
        await until(lambda: sink.stats()["subscriptions"] == 1, "the subscription")
        good = [r for r in a_demo_run(2.0) if isinstance(r, Tick)]
        bad = Tick(t=-1.0, tick=-1, mode="mobility", obs=[0.0] * 4, obs_age_s=[0.0] * 4, proposed=None, applied=0,
                   source="policy")  # a time before the epoch has no unsigned nanoseconds
        for record in [bad, *good[:5], bad, *good[5:]]:
            sink.write(record)
        messages = await client.read(len(good))
        assert [m.json()["tick"] for m in messages] == [t.tick for t in good]
        assert sink.stats()["errors"] == 2
        assert [(level, msg) for level, msg, _ in logged] == [("error", "foxglove sink could not send a record")]
        assert logged[0][2]["exc_info"] is not None and logged[0][2]["record"] == "tick"
    finally:
        await client.close()
        await sink.close()


async def test_a_port_in_use_is_one_line_naming_the_setting():
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        with pytest.raises(TrackdError) as caught:
            await started(port=port)
    message = str(caught.value)
    assert "\n" not in message and f"127.0.0.1:{port}" in message and "[log.options.foxglove] port" in message
    assert "Address already in use" in message


async def test_closing_with_a_client_connected_ends_its_connection():
    sink = await started()
    client = await FoxgloveClient(sink.url).connect()
    try:
        await client.subscribe()
        await until(lambda: sink.stats()["clients"] == 1, "the client")
        await asyncio.wait_for(sink.close(), 10)
        with pytest.raises((ConnectionError, asyncio.TimeoutError)):
            await client.read(1, timeout_s=5.0)
    finally:
        await client.close()


async def test_clients_that_vanish_or_never_handshake_cost_one_log_line_per_kind_not_one_per_message(logged, monkeypatch):
    from trackd.log import foxglove_live

    monkeypatch.setattr(foxglove_live.SDK_LOG, "kinds", set())  # what earlier tests' servers said is forgotten
    sink = await started()
    client = await FoxgloveClient(sink.url).connect()
    try:
        await client.subscribe()
        await until(lambda: sink.stats()["clients"] == 1, "the client")
        client.ws._response.connection.transport.abort()  # gone without a closing handshake
        for _ in range(3):
            for record in a_demo_run(2.0):
                sink.write(record)
            await asyncio.sleep(0.05)
        for _ in range(5):  # not a WebSocket at all
            reader, writer = await asyncio.open_connection("127.0.0.1", sink.port)
            writer.write(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
            await writer.drain()
            await reader.read()
            writer.close()
        await until(lambda: sink.stats()["clients"] == 0, "the client to be dropped")
        await asyncio.sleep(0.2)
        sdk = [msg for level, msg, _ in logged if msg.startswith("foxglove-sdk: ")]
        assert any("handshake" in msg for msg in sdk), sdk
        kinds = [re.sub(r"\d+", "#", msg) for msg in sdk]
        assert len(kinds) == len(set(kinds)), sdk  # each kind once ...
        assert sink.stats()["sdk_log_lines"] > len(sdk)  # ... and every line counted
    finally:
        await client.close()
        await sink.close()


@pytest.mark.parametrize(("host", "warned"), [("127.0.0.1", False), ("0.0.0.0", True)])
async def test_the_plugin_listens_at_open_and_says_so_when_it_listens_beyond_loopback(logged, host, warned):
    from types import SimpleNamespace

    from trackd_plugins.foxglove_sink import FoxgloveOptions, make_foxglove_sink

    options = FoxgloveOptions(host=host, port=0, allow_remote=True)
    outside = await make_foxglove_sink(options, SimpleNamespace(spawn=None))  # lockstep, checks: never listens
    outside.open({})
    assert outside._server is None
    await outside.close()
    sink = await make_foxglove_sink(options, SimpleNamespace(spawn=lambda coro: None))
    assert sink._server is None  # not yet: at open
    sink.open({})
    try:
        client = await FoxgloveClient(f"ws://127.0.0.1:{sink.port}").connect()
        await client.close()
        assert [msg for level, msg, _ in logged if level == "warning" and "beyond loopback" in msg] == (
            ["foxglove server listens beyond loopback: anyone who reaches the port can watch the robot"] if warned else [])
    finally:
        await sink.close()
