"""The control token: a random secret in a 0640 file, group trackd, in a directory only the
daemon's user can change.

Reading the file is the right to press the page's buttons, so it is given to exactly those who
may use the control socket (its group); the page sends it in a header, never in a cookie.

Where it may live: a directory owned by the daemon's user or root that nobody else may write to
(not writable by others, and writable by its group only when that group is the daemon's or the
control group). Anyone who can create names in the directory could plant the file before us or
swap it after, so such a directory (``/tmp``, say) is refused, at ``config check`` and at run.
A directory others may only read is accepted: it shows them the file's name, never its bytes,
which are 0640 from the moment the file exists; and the runtime directory a hand-started daemon
makes under a 022 umask is such a directory.

How it is written: created with O_CREAT|O_EXCL|O_NOFOLLOW relative to the directory's open
descriptor (checked through that same descriptor), mode 0640 in that one call, the group set and
only then the secret written; no temporary file. It is never written over: an existing file is
replaced only when it is a token a crashed run of ours left, recognised as a regular file of
this user with one link, mode 0640, exactly one token line, and no ``flock`` on it — each
running daemon holds the lock on its own token file for as long as it runs, so a live daemon's
token is never taken. Anything else at the path is one line and no start. At close, the file is
removed only if the path still names the inode we created and it still holds our secret.
"""

from __future__ import annotations

import fcntl
import hmac
import os
import re
import secrets
import stat
from pathlib import Path

from trackd.errors import TrackdError

TOKEN_MODE = 0o640
#: A directory trackd makes for the token: the daemon's user and group, nobody else.
DIRECTORY_MODE = 0o750
TOKEN_HEADER = "X-Trackd-Token"
#: What a token file trackd wrote holds: ``secrets.token_urlsafe(32)`` and a newline.
TOKEN_LINE = re.compile(rb"[A-Za-z0-9_-]{43}\n")
_OPEN_DIR = os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC
_HINT = "set [log.options.web] token_file in a directory only the daemon's user and group can write, or leave it \"\" (web.token in [daemon] runtime_dir)"


def directory_problem(path: Path, st: os.stat_result, users: set[int], groups: set[int]) -> str | None:
    """Why the directory ``path`` (its ``stat``) may not hold the token, or None.

    ``users``: the owners accepted (the daemon's user and root); ``groups``: the groups that may
    write to it (the daemon's and the control group). An empty ``users`` skips the owner check."""
    if not stat.S_ISDIR(st.st_mode):
        return f"the web token's folder {path} is not a directory; {_HINT}"
    mode = stat.S_IMODE(st.st_mode)
    if mode & stat.S_IWOTH:
        return (f"the web token's folder {path} is writable by every user (mode {mode:04o}): anyone could plant "
                f"or replace the token file there; {_HINT}")
    if mode & stat.S_IWGRP and st.st_gid not in groups:
        return (f"the web token's folder {path} is writable by group {st.st_gid}, which is neither the daemon's "
                f"group nor [control] group (mode {mode:04o}); {_HINT}")
    if users and st.st_uid not in users:
        return (f"the web token's folder {path} belongs to user {st.st_uid}, not to the daemon's user or root; "
                f"{_HINT}")
    return None


def existing_problem(path: Path, st: os.stat_result, content: bytes | None, uid: int | None) -> str | None:
    """Why the file already at ``path`` is not a token of ours that may be replaced, or None.
    ``uid``: the user the token must belong to (None: any, at a check run by another user)."""
    ours = (stat.S_ISREG(st.st_mode) and st.st_nlink == 1 and stat.S_IMODE(st.st_mode) == TOKEN_MODE
            and (uid is None or st.st_uid == uid) and content is not None and TOKEN_LINE.fullmatch(content))
    if ours:
        return None
    return (f"{path} exists and is not a web token trackd wrote (a 0640 file of the daemon's user holding one "
            "token line); trackd never replaces a file it did not create: remove it, or choose another "
            "[log.options.web] token_file")


def check_token_path(path: Path, control_gid: int | None) -> str | None:
    """What ``config check`` asks of the token's path (it may run as another user than the
    daemon, so the owner is not checked and a token file a running daemon holds is fine)."""
    parent = path.parent
    probe = parent
    while not os.path.lexists(probe):
        probe = probe.parent
    try:
        st = os.stat(probe)
    except OSError as exc:
        return f"cannot inspect the web token's folder {probe}: {exc.strerror}; {_HINT}"
    groups = {os.getegid(), *([] if control_gid is None else [control_gid])}
    if probe != parent:  # run makes the rest 0750: only the deepest existing folder must be a directory
        return None if stat.S_ISDIR(st.st_mode) else f"the web token's folder {parent} cannot be created: {probe} is not a directory; {_HINT}"
    problem = directory_problem(parent, st, set(), groups)
    if problem or not os.path.lexists(path):
        return problem
    try:
        fst = os.lstat(path)
        content = _read_small(path) if stat.S_ISREG(fst.st_mode) else None
    except OSError:
        return None  # gone meanwhile, or unreadable to this user: run decides
    return existing_problem(path, fst, content, None)


def _read_small(path: Path) -> bytes | None:
    fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
    try:
        return os.read(fd, 64)
    finally:
        os.close(fd)


class TokenFile:
    """Writes a fresh token at start (a leaked one dies with the run) and removes it at close."""

    def __init__(self, path: Path, gid: int, group: str) -> None:
        self.path = path
        self.gid = gid
        self.group = group
        self.token = secrets.token_urlsafe(32)
        #: (st_dev, st_ino) of the file we created: the only one :meth:`remove` unlinks.
        self.inode: tuple[int, int] | None = None
        self._fd: int | None = None  # open, and flock-ed, for as long as the run lasts

    def write(self) -> None:
        try:
            self._write()
        except TrackdError:
            raise
        except OSError as exc:
            raise TrackdError(
                f"cannot write the web token {self.path}: {exc.strerror or exc}; "
                "check [daemon] runtime_dir or [log.options.web] token_file"
            ) from None

    def _write(self) -> None:
        self.remove()  # written again (its folder was restored): the same token, one file, one descriptor
        parent, name = self.path.parent, self.path.name
        if not parent.exists():
            parent.mkdir(mode=DIRECTORY_MODE, parents=True)
        dir_fd = os.open(parent, _OPEN_DIR)
        try:
            problem = directory_problem(parent, os.fstat(dir_fd), {os.geteuid(), 0}, {os.getegid(), self.gid})
            if problem:
                raise TrackdError(problem)
            self._replace_stale(dir_fd, name)
            flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC
            try:
                fd = os.open(name, flags, TOKEN_MODE, dir_fd=dir_fd)
            except FileExistsError:  # someone of the group made it since: theirs, not replaced
                raise TrackdError(existing_problem(self.path, os.lstat(name, dir_fd=dir_fd), None, None) or "") from None
            try:
                st = os.fstat(fd)
                self.inode = (st.st_dev, st.st_ino)
                os.fchmod(fd, TOKEN_MODE)  # the umask may have taken the group's read: never adds others'
                try:
                    os.fchown(fd, -1, self.gid)
                except PermissionError:
                    raise TrackdError(
                        f"cannot give the web token {self.path} to group {self.group!r}: the daemon's user "
                        "must be a member of it (or run as root); or set [control] group = \"\""
                    ) from None
                os.write(fd, (self.token + "\n").encode())
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BaseException:
                os.close(fd)
                self._unlink_own(dir_fd, name)
                self.inode = None
                raise
            self._fd = fd
        finally:
            os.close(dir_fd)

    def _replace_stale(self, dir_fd: int, name: str) -> None:
        """Remove a token left by a crashed run of ours; refuse anything else at the path."""
        try:
            fd = os.open(name, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC, dir_fd=dir_fd)
        except FileNotFoundError:
            return
        except OSError:  # a symlink (ELOOP), or a file we may not read: not ours
            raise TrackdError(existing_problem(self.path, os.lstat(name, dir_fd=dir_fd), None, None) or "") from None
        try:
            st = os.fstat(fd)
            content = os.read(fd, 64) if stat.S_ISREG(st.st_mode) else None
            problem = existing_problem(self.path, st, content, os.geteuid())
            if problem:
                raise TrackdError(problem)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise TrackdError(
                    f"another running trackd holds the web token {self.path}; stop it, or give each daemon its "
                    "own [log.options.web] token_file or [daemon] runtime_dir"
                ) from None
            now = os.lstat(name, dir_fd=dir_fd)
            if (now.st_dev, now.st_ino) == (st.st_dev, st.st_ino):  # still the file just checked
                os.unlink(name, dir_fd=dir_fd)
        finally:
            os.close(fd)

    def _unlink_own(self, dir_fd: int, name: str) -> None:
        try:
            st = os.lstat(name, dir_fd=dir_fd)
            if self.inode == (st.st_dev, st.st_ino):
                os.unlink(name, dir_fd=dir_fd)
        except OSError:
            pass

    def matches(self, offered: str | None) -> bool:
        if offered is None:
            return False
        try:
            # A header of non-ASCII bytes is simply not the token (compare_digest refuses to
            # compare str with non-ASCII characters).
            return hmac.compare_digest(offered.encode("utf-8", "surrogateescape"), self.token.encode())
        except (TypeError, ValueError):
            return False

    def remove(self) -> None:
        """Unlink the token only if the path still names the file this run created."""
        inode, self.inode = self.inode, None
        if inode is not None:
            try:
                st = os.lstat(self.path)
                # The inode number alone is not enough: a successor's file, created after ours was
                # replaced, may be given the number ours had; its secret is never ours.
                if (st.st_dev, st.st_ino) == inode and stat.S_ISREG(st.st_mode) and _read_small(self.path) == (self.token + "\n").encode():
                    self.path.unlink()
            except OSError:
                pass
        fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)
