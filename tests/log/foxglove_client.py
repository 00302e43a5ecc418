"""A minimal Foxglove WebSocket client, as the Foxglove app is one: the tests' and the bench's.

foxglove-sdk ships a server and no client. This one speaks what the app speaks to it
(subprotocol ``foxglove.sdk.v1``, the SDK's name for the ``foxglove.websocket.v1`` wire format):
it reads ``serverInfo`` and ``advertise`` (text, JSON), sends ``subscribe``, and parses the binary
``messageData`` frames (opcode 1: subscription id u32 LE, log time u64 LE ns, the payload).

    python tests/log/foxglove_client.py PORT N     (N clients reading everything until killed)
"""

from __future__ import annotations

import asyncio
import json
import struct
import sys
from dataclasses import dataclass, field
from typing import Any

import aiohttp

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01
_HEADER = struct.Struct("<BIQ")


@dataclass
class Message:
    topic: str
    log_time: int
    data: bytes

    def json(self) -> Any:
        return json.loads(self.data)


@dataclass
class FoxgloveClient:
    url: str
    server_info: dict[str, Any] = field(default_factory=dict)
    channels: dict[str, dict[str, Any]] = field(default_factory=dict)  # topic -> its advertisement
    subscriptions: dict[int, str] = field(default_factory=dict)  # subscription id -> topic
    session: Any = None
    ws: Any = None

    async def connect(self, timeout_s: float = 10.0, expect_channels: int = 4) -> FoxgloveClient:
        """Connect and read the server's advertisements (``expect_channels`` of them)."""
        self.session = aiohttp.ClientSession()
        try:
            self.ws = await self.session.ws_connect(self.url, protocols=(SUBPROTOCOL,),
                                                    timeout=aiohttp.ClientWSTimeout(timeout_s))
        except BaseException:
            await self.session.close()
            raise
        assert self.ws.protocol == SUBPROTOCOL
        while len(self.channels) < expect_channels:
            frame = await asyncio.wait_for(self.ws.receive(), timeout_s)
            if frame.type != aiohttp.WSMsgType.TEXT:
                raise AssertionError(f"expected the server's advertisements, got {frame.type}: {frame.data!r}")
            self._control(json.loads(frame.data))
        return self

    def _control(self, op: dict[str, Any]) -> None:
        if op["op"] == "serverInfo":
            self.server_info = op
        elif op["op"] == "advertise":
            self.channels.update({c["topic"]: c for c in op["channels"]})
        elif op["op"] == "unadvertise":
            gone = set(op["channelIds"])
            self.channels = {t: c for t, c in self.channels.items() if c["id"] not in gone}

    async def subscribe(self, topics: list[str] | None = None) -> None:
        chosen = [self.channels[t] for t in (topics or sorted(self.channels))]
        subs = [{"id": len(self.subscriptions) + i + 1, "channelId": c["id"]} for i, c in enumerate(chosen)]
        self.subscriptions.update({s["id"]: c["topic"] for s, c in zip(subs, chosen)})
        await self.ws.send_str(json.dumps({"op": "subscribe", "subscriptions": subs}))

    async def read(self, count: int, timeout_s: float = 10.0) -> list[Message]:
        """The next ``count`` messages, in the order the server sent them."""
        out: list[Message] = []
        while len(out) < count:
            frame = await asyncio.wait_for(self.ws.receive(), timeout_s)
            if frame.type == aiohttp.WSMsgType.TEXT:
                self._control(json.loads(frame.data))
            elif frame.type == aiohttp.WSMsgType.BINARY and frame.data[0] == MESSAGE_DATA:
                _, sub, log_time = _HEADER.unpack_from(frame.data)
                out.append(Message(self.subscriptions[sub], log_time, bytes(frame.data[_HEADER.size:])))
            elif frame.type in (aiohttp.WSMsgType.CLOSE, aiohttp.WSMsgType.CLOSED, aiohttp.WSMsgType.ERROR):
                raise ConnectionError(f"the server closed the connection after {len(out)} messages")
        return out

    async def close(self) -> None:
        if self.ws is not None:
            await self.ws.close()
        if self.session is not None:
            await self.session.close()


async def _read_forever(port: int, n: int) -> None:
    async def one() -> None:
        client = await FoxgloveClient(f"ws://127.0.0.1:{port}").connect(timeout_s=30.0)
        await client.subscribe()
        while True:
            await client.read(1, timeout_s=3600.0)

    await asyncio.gather(*(one() for _ in range(n)))


if __name__ == "__main__":
    asyncio.run(_read_forever(int(sys.argv[1]), int(sys.argv[2])))
