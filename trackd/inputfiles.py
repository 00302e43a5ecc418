"""Files a user names — configs, courses, policy files, logs, datasets, training reports — opened
only when they are regular files, and read only up to a bound for their kind.

A FIFO blocks ``open()`` until a writer comes (and ``read()`` until it writes); a character device
such as /dev/zero never ends; each would hang or exhaust a tool that reads "the file" whole. So a
file is opened with ``O_NONBLOCK`` (opening a FIFO then returns at once), and what was opened is
checked with ``fstat`` of that descriptor: a ``stat`` of the path before the open would race with
whoever swaps the path. Anything but a regular file is one line, and so is a file over its kind's
size bound (docs/log-format.md and docs/configuration.md state the bounds).

Parsers of nested text (TOML here, JSON in :mod:`trackd.inference.policyfile`) bound their nesting
too: :func:`nesting_depth` walks what was decoded without recursion, and a ``RecursionError`` out of a
recursive decoder becomes the same line.
"""

from __future__ import annotations

import os
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from trackd.errors import InputError

KiB = 1 << 10
MiB = 1 << 20
GiB = 1 << 30


@dataclass(frozen=True)
class FileKind:
    """What a file is to the user, the most it may hold, and what to do when it is not there."""

    name: str
    limit: int
    missing: str

    def too_big(self, path: str | Path, size: int) -> InputError:
        return InputError(f"{path}: {size} bytes, over the {_size(self.limit)} a {self.name} may have; "
                          f"is this the {self.name} you meant?")


CONFIG = FileKind("config", 4 * MiB, "no such config file; copy etc/trackd-sim.toml or etc/trackd.toml")
COURSE = FileKind("course", 4 * MiB, "cannot read course: no such file")
#: Paper-size weights are about 30 MB.
POLICY = FileKind("policy file", 256 * MiB, "no such policy file; export one with `trackd learn export`")
#: The sink rotates at 256 MiB by default; a reader holds one file in memory.
LOG = FileKind("log", 4 * GiB, "no such log file")
DATASET = FileKind("dataset", 4 * GiB, "no such dataset file; build one with `trackd learn dataset`")
#: A training checkpoint holds the network, its optimizer's state and the best weights so far.
CHECKPOINT = FileKind("checkpoint", 1 * GiB, "no such checkpoint")
REPORT = FileKind("training report", 256 * MiB,
                  "no such training report; `trackd learn train --report PATH` writes one")

#: Deeper than any config or course (they nest 4 levels); far below the recursion limit.
MAX_TOML_DEPTH = 64

_TYPES = (
    (stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"),
)


def _size(n: int) -> str:
    for unit, scale in (("GiB", GiB), ("MiB", MiB), ("KiB", KiB)):
        if n >= scale:
            return f"{n / scale:g} {unit}"
    return f"{n} bytes"


def what_it_is(mode: int) -> str:
    """'a FIFO', 'a character device', ... for a non-regular ``st_mode``."""
    for test, name in _TYPES:
        if test(mode):
            return name
    return "not a plain file"


def open_regular(path: str | Path, kind: FileKind) -> BinaryIO:
    """The file at ``path`` opened for reading, once it is known to be a regular file within
    ``kind.limit`` bytes; else one :class:`InputError` line naming the file."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC | getattr(os, "O_NOCTTY", 0))
    except FileNotFoundError:
        raise InputError(f"{path}: {kind.missing}") from None
    except ValueError:  # a NUL byte in the path
        raise InputError(f"{path!r}: a {kind.name} path cannot hold a NUL byte") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read {kind.name}: {exc.strerror}") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise InputError(f"{path}: is {what_it_is(info.st_mode)}, not a regular file; "
                             f"give the {kind.name} itself")
        if info.st_size > kind.limit:
            raise kind.too_big(path, info.st_size)
        os.set_blocking(fd, True)  # a regular file never blocks; clear the flag for plain reads
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_all(f: BinaryIO, path: str | Path, kind: FileKind) -> bytes:
    """Everything in an opened file, reading at most one byte past the bound (the file may grow
    after its fstat, as a log being written does)."""
    try:
        data = f.read(kind.limit + 1)
    except OSError as exc:
        raise InputError(f"{path}: cannot read {kind.name}: {exc.strerror}") from None
    if len(data) > kind.limit:
        raise kind.too_big(path, len(data))
    return data


def read_regular(path: str | Path, kind: FileKind) -> bytes:
    """A regular file's bytes, whole, within its kind's bound."""
    with open_regular(path, kind) as f:
        return read_all(f, path, kind)


def nesting_depth(value: Any, limit: int) -> int:
    """How deep lists and dicts nest in ``value`` (a scalar is 0), counted without recursion and
    stopping once past ``limit`` (so a hostile value costs at most ``limit`` levels of walking
    per branch, once each)."""
    deepest = 0
    stack: list[tuple[Any, int]] = [(value, 0)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, dict):
            children: Any = item.values()
        elif isinstance(item, (list, tuple)):
            children = item
        else:
            continue
        depth += 1
        deepest = max(deepest, depth)
        if deepest > limit:
            return deepest
        stack.extend((child, depth) for child in children)
    return deepest


def decode_toml_bounded(raw: bytes, where: str, *, max_depth: int = MAX_TOML_DEPTH) -> dict[str, Any]:
    """:func:`trackd.config.settings.decode_toml`, refusing nesting deeper than ``max_depth`` (arrays,
    inline tables, dotted keys and table headers alike) with one line naming ``where``."""
    from trackd.config.settings import decode_toml

    deep = InputError(f"{where}: nested deeper than {max_depth} levels (arrays, tables or dotted keys); "
                      "no trackd file nests like that: is this the file you meant?")
    try:
        data = decode_toml(raw, where)
    except RecursionError:  # tomllib recurses on nested arrays and inline tables
        raise deep from None
    if nesting_depth(data, max_depth) > max_depth:
        raise deep
    return data


def read_toml(path: str | Path, kind: FileKind) -> dict[str, Any]:
    """A config's or course's TOML, read as a bounded regular file and decoded with bounded nesting."""
    return decode_toml_bounded(read_regular(path, kind), str(path))
