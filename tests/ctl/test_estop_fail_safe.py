"""An e-stop whose sender cannot be authorised latches; only a known non-member is refused, and
anything that moves the robot still needs a positive check. The group's members are resolved
ahead, so a supplementary member needs no lookup at all."""

from __future__ import annotations

import grp
import json
import os
import pwd
from pathlib import Path

import pytest

from trackd.ctl import access
from trackd.ctl.access import AccessPolicy, GroupMembers, PeerCredentials
from trackd.ctl.protocol import E_FORBIDDEN, encode_request
from trackd.runtime import control_server, estop_server

from .conftest import ServedDaemon
from .test_control_server import needs_root, raw_connection, read_all
from .test_estop_paths import datagram, estops

POLICY = AccessPolicy(daemon_uid=990, gid=991, group_name="trackd")
STRANGER = PeerCredentials(4321, 4242, 4242, None)


def _no_lookup(peer: PeerCredentials) -> None:
    return None


def test_decide_admits_refuses_and_says_when_it_cannot_tell() -> None:
    assert POLICY.decide(PeerCredentials(1, 0, 0, None)).admitted is True  # root
    assert POLICY.decide(PeerCredentials(1, 990, 990, None)).admitted is True  # the daemon's user
    assert POLICY.decide(PeerCredentials(1, 1000, 991, None)).admitted is True  # primary group
    assert POLICY.decide(PeerCredentials(1, 1000, 1000, (27, 991))).admitted is True  # the kernel's groups
    assert POLICY.decide(STRANGER, frozenset({4242}), _no_lookup).admitted is True  # a resolved member
    assert POLICY.decide(STRANGER, frozenset(), lambda p: (4242, 991)).admitted is True  # looked up now
    refused = POLICY.decide(STRANGER, frozenset(), lambda p: (4242, 27))
    assert refused.admitted is False and "uid 4242 is not root" in refused.why
    # The kernel's groups are the peer's own: a member list cannot add to them.
    assert POLICY.decide(PeerCredentials(1, 4242, 4242, (27,)), frozenset({4242})).admitted is False
    unknown = POLICY.decide(STRANGER, frozenset(), _no_lookup)
    assert unknown.admitted is None and "could not be looked up" in unknown.why


def test_a_uid_the_databases_cannot_resolve_is_unknown_not_a_non_member() -> None:
    ghost = next(uid for uid in range(64999, 60000, -1) if not _has_passwd_entry(uid))
    assert access.lookup_account_groups(ghost) is None
    assert access.account_groups(ghost) == ()  # the old answer, for callers that only admit


def _has_passwd_entry(uid: int) -> bool:
    try:
        pwd.getpwuid(uid)
        return True
    except KeyError:
        return False


class _Databases:
    """grp/pwd as GroupMembers reads them, with a switch that makes every lookup fail."""

    def __init__(self, members: list[str], users: dict[str, tuple[int, int]]) -> None:
        self.members, self.users, self.down = members, users, False

    def getgrgid(self, gid: int):
        if self.down:
            raise KeyError(gid)
        return grp.struct_group(("ops", "x", gid, self.members))

    def getpwnam(self, name: str):
        if self.down or name not in self.users:
            raise KeyError(name)
        uid, gid = self.users[name]
        return pwd.struct_passwd((name, "x", uid, gid, "", "/", "/bin/sh"))

    def getpwall(self):
        if self.down:
            return []
        return [self.getpwnam(name) for name in self.users]


def test_the_members_are_resolved_ahead_and_a_failed_refresh_keeps_them(monkeypatch) -> None:
    db = _Databases(["ann", "bob", "gone"], {"ann": (1001, 1001), "bob": (1002, 1002), "cid": (1003, 991)})
    monkeypatch.setattr(access, "grp", db)
    monkeypatch.setattr(access, "pwd", db)
    members = GroupMembers(991)
    failure = members.refresh()
    assert members.uids == {1001, 1002, 1003}  # listed members and the one whose primary group it is
    assert failure is not None and "gone" in failure  # a listed name without a passwd entry is said
    db.down = True  # NSS unreachable, or the daemon out of descriptors
    assert "kept the 3 members known" in (members.refresh() or "")
    assert members.uids == {1001, 1002, 1003}
    db.down, db.members = False, ["ann"]
    members.refresh()
    assert members.uids == {1001, 1003}  # a member taken out of the group is out at the next refresh


# -- the datagram socket ---------------------------------------------------------------------


@pytest.fixture
def stranger_datagrams(monkeypatch):
    """Every datagram's sender reads as uid 4242, whose /proc and databases cannot be read."""
    lookups: list[int] = []
    monkeypatch.setattr(estop_server, "parse_ancillary", lambda ancdata: STRANGER)
    monkeypatch.setattr(estop_server, "process_groups", lambda pid, uid: lookups.append(uid))
    monkeypatch.setattr(access, "lookup_account_groups", lambda uid: lookups.append(uid))
    return lookups


def test_a_datagram_whose_sender_cannot_be_looked_up_latches_logged_once_and_counted(
        served: ServedDaemon, stranger_datagrams, monkeypatch) -> None:
    warnings: list[str] = []
    monkeypatch.setattr(estop_server.log, "warning", lambda msg, **kw: warnings.append(msg))
    for _ in range(3):
        answer = datagram(str(served.server.estop_path), b"stop it")
        assert answer is not None and answer["ok"] and answer["result"] == {"latched": True}
    assert estops(served) and served.server.counters["estop_lookup_failed"] == 3
    assert served.server.counters["estop_refused_peers"] == 0
    assert len([w for w in warnings if "could not be authorised" in w]) == 1


def test_a_datagram_from_a_known_non_member_is_still_refused(served: ServedDaemon, monkeypatch) -> None:
    monkeypatch.setattr(estop_server, "parse_ancillary", lambda ancdata: STRANGER)
    monkeypatch.setattr(estop_server, "process_groups", lambda pid, uid: (4242, 27))
    answer = datagram(str(served.server.estop_path), b"stop it")
    assert answer is not None and answer["error"]["code"] == E_FORBIDDEN
    assert estops(served) == [] and served.server.counters["estop_refused_peers"] == 1


def test_a_resolved_member_latches_without_any_lookup(served: ServedDaemon, stranger_datagrams) -> None:
    assert served.server.members is not None
    served.server.members.uids = frozenset({STRANGER.uid})
    answer = datagram(str(served.server.estop_path), b"stop it")
    assert answer is not None and answer["ok"] and estops(served) == ["stop it"]
    assert stranger_datagrams == [] and served.server.counters["estop_lookup_failed"] == 0


# -- the stream socket -----------------------------------------------------------------------


@pytest.fixture
def stranger_connections(monkeypatch):
    """Every connection's peer reads as uid 4242 without SO_PEERGROUPS, and no lookup works."""
    monkeypatch.setattr(control_server, "read_peer_credentials", lambda conn: STRANGER)
    monkeypatch.setattr(access, "lookup_account_groups", lambda uid: None)


def test_a_peer_that_cannot_be_looked_up_may_estop_and_nothing_else(served: ServedDaemon, stranger_connections) -> None:
    for cmd, args in (("resume", None), ("override", {"action_id": 4, "seconds": 5}), ("mode", {"name": "teleop"}),
                      ("status", None)):
        with raw_connection(served.path) as sock:
            sock.sendall(encode_request(cmd, args))
            (answer,) = read_all(sock)
        assert answer["ok"] is False and answer["error"]["code"] == E_FORBIDDEN, cmd
        assert "could not be looked up; only estop is served" in answer["error"]["message"]
    assert [c for c, _ in served.target.calls if c != "status"] == []
    with raw_connection(served.path) as sock:
        sock.sendall(encode_request("estop", {"reason": "unknown peer"}))
        answer = json.loads(sock.recv(4096))
    assert answer["ok"] and estops(served) == ["unknown peer"]
    assert served.server.counters["lookup_failed"] == 5 and served.server.counters["refused_peers"] == 0


def test_a_resolved_member_without_kernel_groups_is_served_in_full(served: ServedDaemon, stranger_connections) -> None:
    assert served.server.members is not None
    served.server.members.uids = frozenset({STRANGER.uid})
    with raw_connection(served.path) as sock:
        sock.sendall(encode_request("mode", {"name": "teleop"}))
        answer = json.loads(sock.recv(4096))
    assert answer["ok"] and served.target.mode == "teleop"


# -- with real credentials -------------------------------------------------------------------


@needs_root
def test_a_supplementary_member_no_database_knows_gets_its_estop_latched(socket_dir: Path, monkeypatch) -> None:
    """A uid without a passwd entry, in the daemon's group only by its process's groups, with
    /proc out of reach (ProtectProc=invisible): what no lookup can tell latches."""
    monkeypatch.setattr(estop_server, "process_groups", lambda pid, uid: None)
    ghost = next(uid for uid in range(64999, 60000, -1) if not _has_passwd_entry(uid))
    with ServedDaemon(socket_dir) as daemon:  # 0660, root's group
        read_end, write_end = os.pipe()
        pid = os.fork()
        if pid == 0:
            outcome = "crashed"
            try:
                os.setgroups([os.getegid()])
                os.setgid(ghost)
                os.setuid(ghost)
                outcome = json.dumps(datagram(str(daemon.server.estop_path), b"from a ghost"))
            finally:
                os.write(write_end, outcome.encode())
                os._exit(0)
        os.close(write_end)
        os.waitpid(pid, 0)
        with os.fdopen(read_end, "rb") as pipe:
            answer = json.loads(pipe.read())
        assert answer["ok"] and answer["result"] == {"latched": True}
        assert estops(daemon) == ["from a ghost"] and daemon.server.counters["estop_lookup_failed"] == 1


async def test_the_members_are_kept_fresh_off_the_loop_and_each_failure_is_reported(monkeypatch) -> None:
    import asyncio
    import threading

    db = _Databases(["ann"], {"ann": (1001, 1001), "bob": (1002, 1002)})
    threads: list[str] = []
    real_getgrgid = db.getgrgid

    def getgrgid(gid: int):
        threads.append(threading.current_thread().name)
        return real_getgrgid(gid)

    db.getgrgid = getgrgid  # type: ignore[method-assign]
    monkeypatch.setattr(access, "grp", db)
    monkeypatch.setattr(access, "pwd", db)
    monkeypatch.setattr(access, "MEMBERS_REFRESH_S", 0.01)
    members = GroupMembers(991)
    members.refresh()
    outcomes: list[str | None] = []
    task = asyncio.get_running_loop().create_task(members.keep_fresh(outcomes.append))
    db.members = ["ann", "bob"]
    for _ in range(1000):
        if 1002 in members.uids:
            break
        await asyncio.sleep(0.01)
    db.down = True
    for _ in range(1000):
        if any(outcomes):
            break
        await asyncio.sleep(0.01)
    task.cancel()
    assert members.uids == {1001, 1002} and "kept the 2 members known" in next(o for o in outcomes if o)
    assert threads[0] == threading.current_thread().name and threading.current_thread().name not in threads[1:]
