"""The web view's settings as the config checks them, and its token file."""

from __future__ import annotations

import os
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
    TokenFile(tmp_path / "web.token", os.getegid(), "").write()  # the next daemon's
    mine.remove()
    assert (tmp_path / "web.token").exists()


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
