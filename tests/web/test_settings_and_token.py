"""The web view's settings as the config checks them, and its token file."""

from __future__ import annotations

import os
import re
import stat
from pathlib import Path

import pytest

from trackd.config import check_plugins, load_config
from trackd.errors import ConfigErrors
from trackd.plugins import get_host

ROOT = Path(__file__).resolve().parents[2]


def _config(tmp_path: Path, web: str) -> Path:
    text = (ROOT / "etc" / "trackd-sim.toml").read_text().replace('sinks = ["msgpack"]', 'sinks = ["msgpack", "web"]')
    path = tmp_path / "web.toml"
    path.write_text(text + "\n[log.options.web]\n" + web + "\n")
    return path


def _problems(tmp_path: Path, web: str) -> list[str]:
    host = get_host()
    try:
        check_plugins(load_config(_config(tmp_path, web), host), host)
    except ConfigErrors as exc:
        return str(exc).splitlines()
    return []


def test_the_defaults_are_a_loopback_listener_and_pass(tmp_path):
    from trackd.web.options import WebOptions

    assert _problems(tmp_path, "") == []
    assert (WebOptions().host, WebOptions().port) == ("127.0.0.1", 8080)


@pytest.mark.parametrize(("web", "key", "words"), [
    ('host = "robot lan"', "log.options.web.host", "expected an IP address"),
    ('host = "http://0.0.0.0"', "log.options.web.host", "SSH tunnel"),
    ("port = 70000", "log.options.web.port", "<= 65535"),
    ("port = 0", "log.options.web.port", ">= 1"),
    ('port = "8080"', "log.options.web.port", "expected an integer"),
    ("rate_hz = 1.0", "log.options.web.rate_hz", ">= 5.0"),
    ('allowed_hosts = ["a b"]', "log.options.web.allowed_hosts[0]", "host name"),
])
def test_a_bad_setting_is_one_line_naming_the_file_and_the_key(tmp_path, web, key, words):
    (line,) = _problems(tmp_path, web)
    assert line.startswith(str(tmp_path / "web.toml")) and f"{key}:" in line and words in line, line


def test_ip_addresses_and_localhost_are_accepted(tmp_path):
    for host in ("::1", "0.0.0.0", "192.168.1.20", "localhost"):
        assert _problems(tmp_path, f'host = "{host}"') == [], host


def test_the_token_file_is_0640_in_the_control_group_and_removed_at_close(tmp_path):
    from trackd.web.token import TokenFile

    token = TokenFile(tmp_path / "run" / "web.token", os.getegid(), "")
    token.write()
    st = (tmp_path / "run" / "web.token").stat()
    assert stat.S_IMODE(st.st_mode) == 0o640 and st.st_gid == os.getegid()
    assert (tmp_path / "run" / "web.token").read_text().strip() == token.token and len(token.token) >= 40
    assert token.matches(token.token) and not token.matches(token.token[:-1] + "x") and not token.matches(None)
    token.remove()
    assert not (tmp_path / "run" / "web.token").exists()


def test_a_token_left_by_another_run_is_not_removed(tmp_path):
    from trackd.web.token import TokenFile

    mine = TokenFile(tmp_path / "web.token", os.getegid(), "")
    mine.write()
    os.close(mine._fd)  # this run dies without its close: its token is stale, its lock gone
    mine._fd = None
    successor = TokenFile(tmp_path / "web.token", os.getegid(), "")
    successor.write()  # the next daemon replaces the stale token with its own
    mine.remove()
    assert (tmp_path / "web.token").read_text().strip() == successor.token


def test_an_unwritable_token_directory_is_one_line_naming_the_setting(tmp_path):
    from trackd.errors import TrackdError
    from trackd.web.token import TokenFile

    (tmp_path / "file").write_text("")
    with pytest.raises(TrackdError, match=r"cannot write the web token .*runtime_dir or \[log.options.web\] token_file"):
        TokenFile(tmp_path / "file" / "web.token", os.getegid(), "").write()


def test_the_plugin_is_off_unless_named_in_the_sinks():
    config = load_config(ROOT / "etc" / "trackd-sim.toml", get_host())
    assert "web" not in config.log.sinks
    assert get_host().sinks().get("web").options.__name__ == "WebOptions"


def _check_ready_problems(tmp_path: Path, web: str) -> list[str]:
    from trackd.config import check_ready

    host = get_host()
    try:
        check_ready(load_config(_config(tmp_path, web), host), host)
    except ConfigErrors as exc:
        return str(exc).splitlines()
    return []


def test_a_token_folder_anyone_may_write_is_refused_at_check_and_at_run(tmp_path):
    from trackd.errors import TrackdError
    from trackd.web.token import TokenFile

    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o1777)  # like /tmp: anyone could plant the file or a link before the daemon
    problems = _check_ready_problems(tmp_path, f'token_file = "{shared}/web.token"')
    assert len(problems) == 1 and "log.options.web.token_file" in problems[0] and "writable by every user" in problems[0]
    with pytest.raises(TrackdError, match="writable by every user") as caught:
        TokenFile(shared / "web.token", os.getegid(), "").write()
    assert "\n" not in str(caught.value) and not (shared / "web.token").exists()


def test_a_token_folder_of_another_user_or_a_foreign_writing_group_is_refused(tmp_path):
    from trackd.errors import TrackdError
    from trackd.web.token import TokenFile

    theirs = tmp_path / "theirs"
    theirs.mkdir(mode=0o755)
    if os.geteuid() != 0:
        pytest.skip("giving a folder to another user needs root")
    os.chown(theirs, 54321, 54321)
    with pytest.raises(TrackdError, match="belongs to user 54321"):
        TokenFile(theirs / "web.token", os.getegid(), "").write()
    os.chown(theirs, os.geteuid(), 54321)
    theirs.chmod(0o775)
    with pytest.raises(TrackdError, match="writable by group 54321"):
        TokenFile(theirs / "web.token", os.getegid(), "").write()
    assert _check_ready_problems(tmp_path, f'token_file = "{theirs}/web.token"')[0].count("writable by group 54321") == 1


@pytest.mark.parametrize("kind", ["a user's file", "a symlink", "a fifo", "a second link"])
def test_a_file_trackd_did_not_write_is_never_replaced_or_removed(tmp_path, kind):
    from trackd.errors import TrackdError
    from trackd.web.token import TokenFile

    path, victim = tmp_path / "web.token", tmp_path / "notes.txt"
    if kind != "a second link":
        victim.write_text("a user's notes\n")
    if kind == "a user's file":
        path.write_text("a user's notes\n")
    elif kind == "a symlink":
        path.symlink_to(victim)
    elif kind == "a fifo":
        os.mkfifo(path, 0o640)  # opened without blocking: no hang
    else:
        old = TokenFile(victim, os.getegid(), "")  # a token-shaped file, but linked twice
        old.write()
        os.close(old._fd)
        os.link(victim, path)
    before = os.lstat(path)
    content = victim.read_bytes()
    problems = _check_ready_problems(tmp_path, f'token_file = "{path}"')
    assert len(problems) == 1 and "log.options.web.token_file" in problems[0] and "never replaces" in problems[0]
    token = TokenFile(path, os.getegid(), "")
    with pytest.raises(TrackdError, match="not a web token trackd wrote.*never replaces"):
        token.write()
    token.remove()
    after = os.lstat(path)
    assert (after.st_ino, after.st_mode) == (before.st_ino, before.st_mode) and victim.read_bytes() == content


def test_a_stale_token_of_a_crashed_run_is_replaced_and_a_live_one_refused(tmp_path):
    from trackd.errors import TrackdError
    from trackd.web.token import TokenFile

    path = tmp_path / "run" / "web.token"
    live = TokenFile(path, os.getegid(), "")
    live.write()
    assert _check_ready_problems(tmp_path, f'token_file = "{path}"') == []  # a running daemon's token
    with pytest.raises(TrackdError, match="another running trackd holds the web token"):
        TokenFile(path, os.getegid(), "").write()
    assert path.read_text().strip() == live.token
    os.close(live._fd)  # the run is killed: its lock goes with it, its file stays
    live._fd = None
    fresh = TokenFile(path, os.getegid(), "")
    fresh.write()
    assert path.read_text().strip() == fresh.token and stat.S_IMODE(path.stat().st_mode) == 0o640
    fresh.remove()
    assert not path.exists()


def test_the_default_token_in_the_runtime_directory_passes_the_check_and_is_written(tmp_path):
    from trackd.config import check_ready
    from trackd.web.token import TokenFile

    run = tmp_path / "run"
    run.mkdir(mode=0o755)  # as a hand-started daemon makes it under a 022 umask
    run.chmod(0o755)
    config = _config(tmp_path, "port = 18080")
    config.write_text(re.sub(r'(?m)^runtime_dir = .*$', f'runtime_dir = "{run}"', config.read_text()))
    host = get_host()
    check_ready(load_config(config, host), host)
    token = TokenFile(run / "web.token", os.getegid(), "")
    token.write()
    token.remove()


def test_a_token_header_that_is_not_ascii_is_simply_not_the_token(tmp_path):
    from trackd.web.token import TokenFile

    token = TokenFile(tmp_path / "web.token", os.getegid(), "")
    assert not token.matches("t\u00f6ken") and not token.matches("\udcff" * 43) and not token.matches("")


def test_the_token_written_again_after_its_folder_vanished_is_the_same_secret_in_one_file(tmp_path):
    import shutil

    from trackd.web.token import TokenFile

    token = TokenFile(tmp_path / "run" / "web.token", os.getegid(), "")
    token.write()
    shutil.rmtree(tmp_path / "run")  # rm -rf of the runtime directory under the daemon
    token.write()
    assert (tmp_path / "run" / "web.token").read_text().strip() == token.token
    assert stat.S_IMODE((tmp_path / "run").stat().st_mode) & 0o007 == 0  # made 0750 (less the umask)
    token.remove()
    assert not (tmp_path / "run" / "web.token").exists()
