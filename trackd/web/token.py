"""The control token: a random secret in a 0640 file in the runtime directory, group trackd.

Reading the file is the right to press the page's buttons, so it is given to exactly those who
may use the control socket (its group); the page sends it in a header, never in a cookie.
"""

from __future__ import annotations

import hmac
import os
import secrets
from pathlib import Path

from trackd.errors import TrackdError

TOKEN_MODE = 0o640
TOKEN_HEADER = "X-Trackd-Token"


class TokenFile:
    """Writes a fresh token at start (a leaked one dies with the run) and removes it at close."""

    def __init__(self, path: Path, gid: int, group: str) -> None:
        self.path = path
        self.gid = gid
        self.group = group
        self.token = secrets.token_urlsafe(32)

    def write(self) -> None:
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}")
            # Created with the final mode: the secret is never readable by others, not even briefly.
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, TOKEN_MODE)
            try:
                os.fchmod(fd, TOKEN_MODE)
                try:
                    os.fchown(fd, -1, self.gid)
                except PermissionError:
                    raise TrackdError(
                        f"cannot give the web token {self.path} to group {self.group!r}: the daemon's "
                        "user must be a member of it (or run as root); or set [control] group = \"\""
                    ) from None
                os.write(fd, (self.token + "\n").encode())
            finally:
                os.close(fd)
            os.replace(tmp, self.path)
        except OSError as exc:
            raise TrackdError(
                f"cannot write the web token {self.path}: {exc.strerror or exc}; "
                "check [daemon] runtime_dir or [log.options.web] token_file"
            ) from None

    def matches(self, offered: str | None) -> bool:
        return offered is not None and hmac.compare_digest(offered.encode(), self.token.encode())

    def remove(self) -> None:
        try:
            if self.path.read_text().strip() == self.token:  # never another run's token
                self.path.unlink()
        except OSError:
            pass
