"""The ``msgpack`` sink's settings, ``[log.options.msgpack]``, and what ``config check`` asks of them."""

from __future__ import annotations

import os
from dataclasses import dataclass

from trackd.config.settings import setting

FILE_SUFFIX = ".tdlog"
#: The smallest ``rotate_bytes`` but 0. A file starts with its header (the whole config, plugin
#: versions, model hashes: 2–10 kB) and is fsync-ed at each rotation; at the daemon's rate (~4 kB/s
#: of records) 1 MiB is a file every 4 minutes with the header under 1 % of it, while
#: ``rotate_bytes = 1`` made a file per write (118 files in 6 s) and fills the directory.
MIN_ROTATE_BYTES = 1 << 20
#: The shortest ``rotate_s`` but 0, for the same reason: a file a minute at the most.
MIN_ROTATE_S = 60.0
#: What a file name adds to ``prefix`` (-<UTC start>-<run id>-<segment>.tdlog): 36 bytes.
_NAME_TAIL = len("-20261219T202232Z-2e917f61-000") + len(FILE_SUFFIX)


@dataclass
class MsgpackLogOptions:
    #: Where log files go; "" for ``<daemon.state_dir>/logs``.
    directory: str = ""
    #: File names are ``<prefix>-<UTC start>-<run id>-<segment>.tdlog``.
    prefix: str = "run"
    fsync_interval_s: float = setting(1.0, gt=0, le=60)
    #: Start a new file past this size (0: never).
    rotate_bytes: int = setting(256 * 1024 * 1024, ge=0)
    #: Start a new file after this long (0: never).
    rotate_s: float = setting(3600.0, ge=0)
    #: Records waiting for the writer thread before new ones are dropped.
    queue_records: int = setting(50_000, ge=16, le=10_000_000)
    #: After a write error, how long to drop records before trying the disk again.
    retry_s: float = setting(5.0, gt=0, le=3600)

    def check(self) -> list[tuple[str, str]]:
        problems: list[tuple[str, str]] = []
        if "/" in self.prefix or "\0" in self.prefix:
            problems.append(("prefix", f"is the start of a file name, so it holds no '/' or NUL byte; got {self.prefix!r}"))
        elif len(os.fsencode(self.prefix)) + _NAME_TAIL > 255:
            problems.append(("prefix", (f"at most {255 - _NAME_TAIL} bytes: a file name is at most 255 with the "
                                       f"{_NAME_TAIL} trackd adds; got {len(os.fsencode(self.prefix))}")))
        if 0 < self.rotate_bytes < MIN_ROTATE_BYTES:
            problems.append(("rotate_bytes", (f"0 (never) or at least {MIN_ROTATE_BYTES} (1 MiB): smaller files are "
                                             f"mostly headers and come by the hundred; got {self.rotate_bytes}")))
        if 0 < self.rotate_s < MIN_ROTATE_S:
            problems.append(("rotate_s", f"0 (never) or at least {MIN_ROTATE_S:g} s; got {self.rotate_s:g}"))
        return problems
