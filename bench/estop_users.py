"""The e-stop bench's scenarios with real users: a daemon that runs as its own user, an operator
who is a supplementary member of the control group, and a local user outside it.

They need root (to create the users and to start processes as them); without it
:func:`why_not` says so and ``bench_estop.py`` prints the reason instead of the rows.

The daemon runs as ``trackd-bench-d`` (primary group ``trackd-bench``) in a mount namespace whose
/proc is mounted ``hidepid=invisible``: what the unit's ``ProtectProc=invisible`` gives it, so
another user's /proc/PID/status can never be read and only the passwd/group databases can tell
the daemon who its peers are. Its RLIMIT_NOFILE is 1024 soft and hard: it cannot raise it.

- the operator ``trackd-bench-op`` has the group as a supplementary group only;
- the outsider ``trackd-bench-x`` holds as many web-view and control connections as it can
  (the control socket's mode keeps it out; the web view listens on loopback to anyone);
- the unknown operator is uid :data:`GHOST_UID`, in the group by its process's groups but with
  no passwd entry: no database can say what its groups are (a directory service that is down).
"""

from __future__ import annotations

import argparse
import grp
import os
import pwd
import resource
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

GROUP = "trackd-bench"
DAEMON_USER = "trackd-bench-d"
OPERATOR = "trackd-bench-op"
OUTSIDER = "trackd-bench-x"
#: A uid with no passwd entry (checked before use).
GHOST_UID = 64999
DAEMON_NOFILE = 1024
#: Descriptors the outsider may open itself.
OUTSIDER_NOFILE = 8192


def why_not() -> str | None:
    """Why these scenarios cannot run here, or None."""
    if os.geteuid() != 0:
        return "needs root (to create users and run processes as them); run the bench as root for these rows"
    for tool in ("useradd", "groupadd", "userdel", "groupdel", "unshare", "setpriv"):
        if shutil.which(tool) is None:
            return f"needs {tool}"
    probe = subprocess.run(["unshare", "-m", "sh", "-c", "mount -t proc -o hidepid=invisible proc /proc"],
                           capture_output=True)
    if probe.returncode != 0:
        return "needs a mount namespace with a hidepid=invisible /proc (unshare -m failed)"
    try:
        pwd.getpwuid(GHOST_UID)
        return f"uid {GHOST_UID} has a passwd entry here; it must have none"
    except KeyError:
        return None


class Users:
    """Creates the group and the three users (removed again by :meth:`remove`)."""

    def __init__(self) -> None:
        self.created: list[tuple[str, str]] = []

    def create(self) -> None:
        if not _exists(grp.getgrnam, GROUP):
            _run("groupadd", GROUP)
            self.created.append(("group", GROUP))
        for user, args in ((DAEMON_USER, ["-g", GROUP]), (OPERATOR, ["-U", "-G", GROUP]), (OUTSIDER, ["-U"])):
            if not _exists(pwd.getpwnam, user):
                _run("useradd", "-M", "-s", "/usr/sbin/nologin", *args, user)
                self.created.append(("user", user))

    def remove(self) -> None:
        for kind, name in reversed(self.created):
            subprocess.run(["userdel" if kind == "user" else "groupdel", name], capture_output=True)
        self.created.clear()

    @property
    def gid(self) -> int:
        return grp.getgrnam(GROUP).gr_gid

    def ids(self, user: str) -> tuple[int, int]:
        entry = pwd.getpwnam(user)
        return entry.pw_uid, entry.pw_gid


def _exists(lookup: Any, name: str) -> bool:
    try:
        lookup(name)
        return True
    except KeyError:
        return False


def _run(*cmd: str) -> None:
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)}: {done.stderr.strip()}")


def become(uid: int, gid: int, groups: list[int], nofile: int | None = None) -> None:
    """Drop this (forked) process to ``uid``; call first thing in the child."""
    if nofile is not None:
        resource.setrlimit(resource.RLIMIT_NOFILE, (nofile, nofile))
    os.setgroups(groups)
    os.setgid(gid)
    os.setuid(uid)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def prepare_directory(directory: Path, users: Users) -> None:
    """The bench's directory as the daemon's user needs it: its own runtime and state folders."""
    uid, gid = users.ids(DAEMON_USER)
    os.chmod(directory, 0o755)
    for sub in ("run", "state"):
        (directory / sub).mkdir(exist_ok=True)
        os.chown(directory / sub, uid, users.gid)
        os.chmod(directory / sub, 0o750 if sub == "state" else 0o755)


def give_link(link: str, users: Users) -> None:
    """The simulated MCU's pty to the daemon's user (as udev gives a serial port to dialout)."""
    os.chown(os.path.realpath(link), users.ids(DAEMON_USER)[0], -1)


def start_daemon_as_user(config: Path, log_file: Path, users: Users) -> subprocess.Popen[bytes]:
    uid, gid = users.ids(DAEMON_USER)

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_NOFILE, (DAEMON_NOFILE, DAEMON_NOFILE))

    # Python may live where only root can go (a pyenv under /root): inside the namespace that
    # folder is put where the daemon's user can reach it, nothing outside changes.
    prefix, hidden = os.path.realpath(sys.base_prefix), _hidden_parent(os.path.realpath(sys.base_prefix))
    reach = ('d=$(mktemp -d) && mount --bind "$5" "$d" && mount -t tmpfs -o mode=0755 tmpfs "$4" && '
             'mkdir -p "$5" && mount --move "$d" "$5" && ') if hidden else ""
    script = (f'mount -t proc -o hidepid=invisible proc /proc && {reach}exec setpriv --reuid="$0" --regid="$1" '
              '--init-groups "$2" -m trackd run --config "$3"')
    out = open(log_file, "wb")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p and os.path.isdir(p))}
    return subprocess.Popen(["unshare", "-m", "--propagation", "private", "sh", "-c", script, str(uid), str(gid),
                             sys.executable, str(config), hidden or "", prefix], stdout=out, stderr=subprocess.STDOUT,
                            preexec_fn=limit, env=env, cwd=str(config.parent))


def _hidden_parent(path: str) -> str | None:
    """The first folder above ``path`` that others may not search (it is not theirs), or None."""
    parts = Path(path).parts
    for i in range(2, len(parts)):
        folder = os.path.join(*parts[:i])
        if not os.stat(folder).st_mode & 0o001:
            return folder
    return None


# ---------------------------------------------------------------------------------------------
# The operator: e-stops on request, as its own user


def operator(path: str, uid: int, gid: int, groups: list[int], conn: Any, timeout_s: float, estop: Any) -> None:
    """Serves ``conn``: each message is one e-stop, answered (confirmed, why not). It imports
    nothing after it has become ``uid`` (Python's own files may be out of its reach): one e-stop
    to a socket that is not there first, as root, imports what the client imports lazily."""
    estop(f"{path}.absent", 0.05)
    become(uid, gid, groups)
    while True:
        try:
            if conn.recv() is None:
                return
        except EOFError:
            return
        conn.send(estop(path, timeout_s))


class Operator:
    """An e-stop function that e-stops as another user (a child process)."""

    def __init__(self, ctx: Any, path: str, uid: int, gid: int, groups: list[int], timeout_s: float, estop: Any) -> None:
        import trackd.ctl.client  # noqa: F401  (imported here, before the child drops root)

        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=operator, args=(path, uid, gid, groups, child, timeout_s, estop), daemon=True)
        self._proc.start()
        child.close()

    def __call__(self, path: str, timeout_s: float) -> tuple[bool, str]:
        self._conn.send(True)
        if not self._conn.poll(timeout_s + 10):
            return False, "the operator process hung"
        return self._conn.recv()

    def close(self) -> None:
        try:
            self._conn.send(None)
        except OSError:
            pass
        self._proc.join(5)
        if self._proc.is_alive():
            self._proc.kill()


# ---------------------------------------------------------------------------------------------
# The outsider: holds what it can


def hold_everything(ctl_path: str, port: int, uid: int, gid: int, stop: Any, held: Any) -> None:
    """Hold as many web-view TCP connections and control connections as possible, replacing any
    the daemon closes or answers; ``held`` is [web, control, web answered or closed]."""
    become(uid, gid, [], OUTSIDER_NOFILE)
    web: list[socket.socket] = []
    ctl: list[socket.socket] = []
    lost = 0
    while not stop.is_set():
        alive = []
        for s in web:
            try:
                if s.recv(65536) is not None:  # an answer (503) or the end: the slot is gone
                    s.close()
                    lost += 1
                    continue
            except BlockingIOError:
                alive.append(s)
            except OSError:
                s.close()
                lost += 1
        web = alive
        room = OUTSIDER_NOFILE - 64 - len(web) - len(ctl)
        for _ in range(min(room, 256)):  # a bounded round: the rest on the next one
            s = socket.socket()
            s.setblocking(False)
            try:
                s.connect(("127.0.0.1", port))
            except BlockingIOError:
                pass
            except OSError:
                s.close()
                break
            web.append(s)
        if len(ctl) < 64:
            c = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            try:
                c.connect(ctl_path)
                ctl.append(c)
            except OSError:
                c.close()  # EACCES: the socket's mode keeps this user out
        held[0], held[1], held[2] = len(web), len(ctl), lost
        time.sleep(0.02)
    for s in web + ctl:
        s.close()


# ---------------------------------------------------------------------------------------------
# The rows

def scenarios(args: argparse.Namespace) -> dict[str, Any]:
    """A second daemon, as its own user under a hidden /proc and 1024 descriptors (see
    bench/estop_users.py): e-stops from a supplementary-group member, quiet, while a user outside
    the group holds what web and control connections it can, and from a member no database knows."""
    import multiprocessing

    from bench_estop import Wire, estop, latch_run, request, serve_mcu, wait_ready, write_config

    why = why_not()
    if why is not None:
        return {"skipped": why}
    ctx = multiprocessing.get_context("fork")
    users = Users()
    directory = Path(tempfile.mkdtemp(prefix="bench-estop-users-", dir="/tmp"))
    rows: dict[str, Any] = {}
    mcu = daemon = None
    operators: list[Any] = []
    try:
        users.create()
        prepare_directory(directory, users)
        link, path, port = str(directory / "mcu"), str(directory / "run" / "ctl.sock"), free_port()
        receiver, sender = ctx.Pipe(duplex=False)
        mcu = ctx.Process(target=serve_mcu, args=(link, sender), daemon=True)
        mcu.start()
        sender.close()
        wire = Wire(receiver)
        if wire.first(0.0, lambda e: e[1] == "ready", 30) is None:
            raise SystemExit("the simulated MCU did not start")
        give_link(link, users)
        log_file = directory / "daemon.log"
        daemon = start_daemon_as_user(write_config(directory, link, GROUP, port), log_file, users)
        wait_ready(path, daemon)
        op_uid, op_gid = users.ids(OPERATOR)
        member = Operator(ctx, path, op_uid, op_gid, [op_gid, users.gid], args.timeout, estop)
        ghost = Operator(ctx, path, GHOST_UID, GHOST_UID, [users.gid], args.timeout, estop)
        operators += [member, ghost]
        rows["quiet"] = latch_run(path, wire, args.cycles, args.timeout, member)
        x_uid, x_gid = users.ids(OUTSIDER)
        held, stop = ctx.Array("i", 3), ctx.Event()
        holder = ctx.Process(target=hold_everything, args=(path, port, x_uid, x_gid, stop, held), daemon=True)
        holder.start()
        time.sleep(3.0)  # as many as it can: it keeps opening until the daemon stops taking them
        rows["held"] = list(held)
        rows["web flood"] = latch_run(path, wire, args.cycles, args.timeout, member)
        rows["held after"] = list(held)
        during = request(path, "status", timeout_s=3.0) or {}
        rows["web open"] = ((during.get("sinks") or {}).get("web") or {}).get("connections_open")
        stop.set()
        holder.join(10)
        if holder.is_alive():
            holder.kill()
        time.sleep(0.5)
        rows["unknown"] = latch_run(path, wire, args.cycles, args.timeout, ghost)
        status = request(path, "status", timeout_s=3.0) or {}
        rows["control"] = status.get("control")
        rows["web"] = {k: v for k, v in ((status.get("sinks") or {}).get("web") or {}).items() if k != "url"}
    finally:
        for op in operators:
            op.close()
        if daemon is not None:
            daemon.send_signal(signal.SIGTERM)
            try:
                daemon.wait(20)
            except subprocess.TimeoutExpired:
                daemon.kill()
        if mcu is not None:
            mcu.terminate()
            mcu.join(5)
        users.remove()
    log_text = (directory / "daemon.log").read_text(errors="replace") if (directory / "daemon.log").exists() else ""
    rows["log"] = (len(log_text.splitlines()), log_text.count("Traceback"),
                   log_text.count("Too many open files") + log_text.count("out of system resource"))
    if args.show_log:
        print(log_text)
    shutil.rmtree(directory, ignore_errors=True)
    return rows


def report(args: argparse.Namespace, rows: dict[str, Any]) -> None:
    print("# a second daemon as its own user, /proc hidepid=invisible (as ProtectProc=invisible), "
          "RLIMIT_NOFILE 1024 soft and hard")
    if "skipped" in rows:
        print(f"skipped: {rows['skipped']}")
        return
    print(f"{'e-stops confirmed (timeout ' + format(args.timeout, 'g') + ' s)':<38} {'latched':>9}  {'SafeStop at MCU':>16}  failures")
    for key, name in (("quiet", "quiet, a supplementary-group member"),
                      ("web flood", "the same, an outsider holding conns"),
                      ("unknown", "a member no database knows")):
        row = rows[key]
        failures = ", ".join(f"{why} x{n}" for why, n in sorted(row["failures"].items())) or "-"
        print(f"{name:<38} {row['confirmed']:>5}/{args.cycles:<3}  {row['stopped']:>9}/{row['resumed']:<6}  {failures}")
    (w0, c0, _), (w1, c1, lost) = rows["held"], rows["held after"]
    print(f"  the outsider had {w0} web connections open or pending and {c0} control ones at the start, {w1} and "
          f"{c1} at the end; {lost} were answered or closed by the daemon, which had {rows['web open']} open")
    lines, tracebacks, emfile = rows["log"]
    print(f"daemon output: {lines} lines, {tracebacks} tracebacks, {emfile} mention EMFILE")
    print(f"daemon control counters: {rows['control']}")
    print(f"daemon web counters: {rows['web']}")

