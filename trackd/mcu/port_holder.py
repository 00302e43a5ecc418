"""Who holds a serial device: the flock the serial link takes on its port, read from /proc/locks.

The serial link opens its device exclusively (pyserial's ``exclusive``: flock on the device), so
one process at a time drives the MCU. A daemon that finds the port held must not start at all:
it would bind the control sockets and answer e-stops for a robot another process drives.
"""

from __future__ import annotations

import os

from trackd.errors import TrackdError


def device_holder(device: str) -> int | None:
    """The pid of the process holding a lock on ``device`` (its flock, as this link takes with
    ``exclusive``), from /proc/locks; None when none is held or it cannot be told."""
    try:
        st = os.stat(device)
        with open("/proc/locks", encoding="ascii", errors="replace") as locks:
            lines = locks.read(1 << 20).splitlines()
    except OSError:
        return None
    inode = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    for line in lines:
        fields = line.split()
        # "1: FLOCK  ADVISORY  WRITE 7029 00:1b:3 0 EOF" (a blocked waiter's line has "->")
        if len(fields) >= 6 and "->" not in fields and fields[5] == inode and fields[4].isdigit():
            return int(fields[4])
    return None


def refuse_if_held(device: str) -> None:
    """Raise TrackdError when another process holds ``device``: the MCU is driven by someone
    else (another trackd whose runtime directory was removed, or a terminal), and this daemon
    must not start, take the control sockets and answer e-stops for a robot it cannot stop."""
    holder = device_holder(device)
    if holder is not None and holder != os.getpid():
        raise TrackdError(f"device busy: {device} is held by {holder_words(holder)} (exclusive lock), which drives "
                          "this MCU; stop it first (trackctl status; systemctl stop trackd), or set [link.options] "
                          "device to another port")


def holder_words(pid: int | None) -> str:
    if pid is None:
        return "another process"
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            raw = f.read(200).replace(b"\0", b" ").decode("utf-8", "replace")
    except OSError:
        raw = ""
    # One line whatever the holder's arguments hold (newlines, terminal escapes).
    command = " ".join("".join(c if c.isprintable() else " " for c in raw).split())
    return f"pid {pid} ({command[:80]})" if command else f"pid {pid}"
