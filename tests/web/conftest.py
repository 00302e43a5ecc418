"""A web view served in the test's own loop, with a fake daemon behind it."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import pytest

from trackd.web.options import WebOptions
from trackd.web.server import WebView
from trackd.web.token import TokenFile


class FakeControl:
    """The daemon's control target as the view uses it: status, resume, set_mode."""

    def __init__(self) -> None:
        self.latched = False
        self.modes: list[str] = []

    def status(self) -> dict[str, Any]:
        return {"ready": True, "mode": "auto", "estop": {"latched": self.latched, "reason": "web" if self.latched else None},
                "health": {"ok": True, "reasons": []}, "link": {"state": "up"}, "tasks": {}}

    def resume(self) -> None:
        from trackd.ctl.protocol import Refused

        if not self.latched:
            raise Refused("no e-stop is latched")
        self.latched = False

    def set_mode(self, name: str) -> None:
        self.modes.append(name)

    def estop(self, reason: str) -> None:
        self.latched = True


@pytest.fixture
async def view(tmp_path: Path):
    control = FakeControl()
    options = WebOptions(port=0, queue_frames=4, send_timeout_s=0.5)
    made = WebView(options, TokenFile(tmp_path / "web.token", os.getegid(), ""), control=control,
                   estop=control.estop, clock=time.monotonic)
    await made.start()
    made.fake = control  # type: ignore[attr-defined]
    try:
        yield made
    finally:
        await made.close()
