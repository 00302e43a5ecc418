"""The ``foxglove`` sink as a config picks it: its settings, a daemon on the simulator watched by a
Foxglove client (what it reads is what the run's log holds), the systemd unit's loopback rule, and
a robot that does not pick it never loading the SDK."""

from __future__ import annotations

import asyncio
import json
import re
import socket
import subprocess
import sys
from dataclasses import fields
from pathlib import Path

import pytest

from trackd.config import check_plugins, load_config
from trackd.errors import ConfigErrors
from trackd.log.reader import read_log
from trackd.model.records import Tick
from trackd.plugins import get_host

from .foxglove_client import FoxgloveClient
from .test_foxglove_live import plain, until

ROOT = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def sim_config(folder: Path, foxglove: str | None, sinks: str = '["msgpack", "foxglove"]') -> Path:
    text = (ROOT / "etc" / "trackd-sim.toml").read_text()
    text = re.sub(r"(?m)^runtime_dir = .*$", f'runtime_dir = "{folder}/run"', text)
    text = re.sub(r"(?m)^state_dir = .*$", f'state_dir = "{folder}"', text)
    text = re.sub(r"(?m)^socket = .*$", f'socket = "{folder}/run/ctl.sock"', text)
    text = re.sub(r"(?m)^sinks = .*$", f"sinks = {sinks}", text)
    path = folder / "foxglove.toml"
    path.write_text(text + ("" if foxglove is None else "\n[log.options.foxglove]\n" + foxglove + "\n"))
    return path


def problems(tmp_path: Path, foxglove: str, sinks: str = '["msgpack", "foxglove"]') -> list[str]:
    host = get_host()
    try:
        check_plugins(load_config(sim_config(tmp_path, foxglove, sinks), host), host)
    except ConfigErrors as exc:
        return str(exc).splitlines()
    return []


def test_the_defaults_are_loopback_on_foxgloves_port_and_pass(tmp_path):
    from trackd_plugins.foxglove_sink import FoxgloveOptions

    assert problems(tmp_path, "") == []
    assert (FoxgloveOptions().host, FoxgloveOptions().port, FoxgloveOptions().allow_remote) == ("127.0.0.1", 8765, False)


@pytest.mark.parametrize(("options", "key", "words"), [
    ("port = 70000", "log.options.foxglove.port", "<= 65535"),
    ("port = 0", "log.options.foxglove.port", ">= 1"),
    ('port = "8765"', "log.options.foxglove.port", "expected an integer"),
    ("port = 8765.5", "log.options.foxglove.port", "expected an integer"),
    ('host = "robot lan"', "log.options.foxglove.host", "expected an IP address"),
    ('host = "0.0.0.0"', "log.options.foxglove.host", "allow_remote = true"),
    ('host = "192.168.1.20"', "log.options.foxglove.host", "not a loopback address"),
    ("queue_records = 3", "log.options.foxglove.queue_records", ">= 64"),
    ("client_backlog = 0", "log.options.foxglove.client_backlog", ">= 16"),
    ('allow_remote = "yes"', "log.options.foxglove.allow_remote", "true or false"),
    ("colour = 1", "log.options.foxglove.colour", ""),
])
def test_a_bad_setting_is_one_line_naming_the_file_and_the_key(tmp_path, options, key, words):
    (line,) = problems(tmp_path, options)
    assert line.startswith(str(tmp_path / "foxglove.toml")) and f"{key}:" in line and words in line, line


def test_loopback_passes_and_a_wider_host_only_when_allowed(tmp_path):
    for host in ("127.0.0.1", "::1", "localhost", "127.0.0.2"):
        assert problems(tmp_path, f'host = "{host}"') == [], host
    for host in ("0.0.0.0", "192.168.1.20", "::"):
        assert problems(tmp_path, f'host = "{host}"\nallow_remote = true') == [], host


def test_a_config_that_only_watches_keeps_no_log_and_is_refused(tmp_path):
    from trackd.config import check_ready

    host = get_host()
    config = load_config(sim_config(tmp_path, "", sinks='["foxglove"]'), host)
    with pytest.raises(ConfigErrors, match=r"log\.sinks: no sink keeps a log of the run"):
        check_ready(config, host)


def test_without_the_sdk_the_check_says_which_extra_to_install(tmp_path, monkeypatch):
    from trackd.config import check_ready

    monkeypatch.setitem(sys.modules, "foxglove", None)  # as on a robot installed without the extra
    host = get_host()
    with pytest.raises(ConfigErrors) as caught:
        check_ready(load_config(sim_config(tmp_path, ""), host), host)
    (line,) = [ln for ln in str(caught.value).splitlines() if "foxglove" in ln]
    assert line.endswith("log.sinks[1]: the foxglove sink needs foxglove-sdk: pip install 'trackd[foxglove]' "
                         "(or remove \"foxglove\" from [log] sinks)"), line


@pytest.mark.slow
async def test_a_client_watching_the_daemon_on_the_simulator_reads_what_the_run_logged(tmp_path):
    from trackd.runtime.daemon import Daemon

    host = get_host()
    config = load_config(sim_config(tmp_path, f"port = {free_port()}"), host)
    daemon = Daemon(config, host, install_signals=False)
    running = asyncio.create_task(daemon.run())
    client = None
    try:
        await asyncio.wait_for(daemon.ready.wait(), 60)
        sink = dict(daemon.parts.sinks)["foxglove"]
        client = await FoxgloveClient(sink.url).connect()
        await client.subscribe(["/trackd/tick", "/trackd/imu"])
        await until(lambda: sink.stats()["subscriptions"] == 2, "the subscriptions")
        messages = await client.read(60, timeout_s=20.0)
        status = daemon.control.status()["sinks"]["foxglove"]
    finally:
        daemon.request_stop("test done")
        await asyncio.wait_for(running, 30)
        if client is not None:
            await client.close()
    assert status["clients"] == 1 and status["sent"] >= 60 and status["dropped_queue_full"] == status["errors"] == 0
    logged = [r for path in daemon.result.log_paths for r in read_log(path)[1]]
    ticks = {r.tick: r for r in logged if isinstance(r, Tick)}
    imu = {round(r.t * 1e9): r for r in logged if r.TYPE == "imu"}
    seen = {"/trackd/tick": 0, "/trackd/imu": 0}
    for message in messages:
        got = message.json()
        record = ticks[got["tick"]] if message.topic == "/trackd/tick" else imu[message.log_time]
        assert message.log_time == round(record.t * 1e9)
        assert got == {f.name: plain(getattr(record, f.name)) for f in fields(record)}
        seen[message.topic] += 1
    assert seen["/trackd/tick"] >= 3 and seen["/trackd/imu"] >= 10, seen


def directives() -> dict[str, list[str]]:
    found: dict[str, list[str]] = {}
    for line in (ROOT / "systemd" / "trackd.service").read_text().splitlines():
        if "=" in line and not line.lstrip().startswith("#"):
            key, value = line.split("=", 1)
            found.setdefault(key.strip(), []).append(value.strip())
    return found


def test_the_unit_lets_the_sink_listen_on_loopback_and_nothing_reach_it_from_elsewhere():
    d = directives()
    assert {"AF_INET", "AF_INET6"} <= set(d["RestrictAddressFamilies"][0].split())
    assert d["IPAddressDeny"] == ["any"] and d["IPAddressAllow"] == ["localhost"]
    assert "SocketBindAllow" not in d and "SocketBindDeny" not in d  # no port rule: 8765 binds as 8080 does
    assert "PrivateNetwork" not in d  # it would hide loopback from the tunnel's sshd


PROBE = """
import json, sys
from trackd.config import check_plugins, load_config
from trackd.plugins import get_host
host = get_host()
check_plugins(load_config({config!r}, host), host)
print("MODULES=" + json.dumps(sorted(sys.modules)))
"""


def modules_after_checking(config: Path) -> list[str]:
    done = subprocess.run([sys.executable, "-c", PROBE.format(config=str(config))], capture_output=True, text=True,
                          timeout=120, cwd=ROOT)
    lines = [ln for ln in done.stdout.splitlines() if ln.startswith("MODULES=")]
    assert lines, done.stderr[-2000:]
    return json.loads(lines[-1].removeprefix("MODULES="))


def sdk(modules: list[str]) -> list[str]:
    return [m for m in modules if m == "foxglove" or m.startswith("foxglove.") or m == "trackd.log.foxglove_live"]


def test_a_config_without_the_sink_loads_neither_the_plugin_nor_the_sdk(tmp_path):
    modules = modules_after_checking(sim_config(tmp_path, None, sinks='["msgpack"]'))
    assert "trackd_plugins.foxglove_sink" not in modules and sdk(modules) == []


def test_checking_a_config_with_the_sink_reads_its_options_without_loading_the_sdk(tmp_path):
    modules = modules_after_checking(sim_config(tmp_path, "port = 9000"))
    assert "trackd_plugins.foxglove_sink" in modules and sdk(modules) == []


def test_the_sdk_is_in_its_own_extra_pinned_and_not_in_the_base_install():
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert not [r for r in project["dependencies"] if r.startswith("foxglove")]
    (pin,) = project["optional-dependencies"]["foxglove"]
    assert re.fullmatch(r"foxglove-sdk==\d+\.\d+\.\d+", pin), pin
    assert project["entry-points"]["trackd"]["foxglove"] == "trackd_plugins.declarations:foxglove"


def _unit_confinement():
    import importlib.util

    spec = importlib.util.spec_from_file_location("unit_confinement", ROOT / "tests" / "runtime" / "unit_confinement.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_the_sdks_server_runs_and_serves_under_the_units_confinement(tmp_path):
    """foxglove-sdk is compiled Rust with its own threads: under ProcSubset=pid, UMask=0027,
    MemoryDenyWriteExecute=yes and SystemCallFilter=~@resources (tests/runtime/unit_confinement.py)
    it listens, serves a client and stops cleanly, as the web view does."""
    confinement = _unit_confinement()
    why = confinement.available()
    if why:
        pytest.skip(why)
    port = free_port()
    config = sim_config(tmp_path, f"port = {port}")
    trackd = str(Path(sys.executable).with_name("trackd"))
    daemon = subprocess.Popen(confinement.command([trackd, "run", "--config", str(config), "--duration", "8"]),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    async def watch() -> list:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + 60
        while True:
            try:
                client = await FoxgloveClient(f"ws://127.0.0.1:{port}").connect(timeout_s=5.0)
                break
            except (TimeoutError, OSError):
                if loop.time() > deadline or daemon.poll() is not None:
                    raise
                await asyncio.sleep(0.1)
        try:
            await client.subscribe(["/trackd/tick"])
            return await client.read(5, timeout_s=20.0)
        finally:
            await client.close()

    try:
        messages = asyncio.run(watch())
    finally:
        _out, err = daemon.communicate(timeout=60)
    assert daemon.returncode == 0 and "Traceback" not in err, err[-2000:]
    ticks = [m.json()["tick"] for m in messages]
    assert ticks == list(range(ticks[0], ticks[0] + 5))


async def test_a_daemon_whose_port_is_taken_refuses_its_start_in_one_line(tmp_path):
    from trackd.errors import TrackdError
    from trackd.runtime.daemon import Daemon

    host = get_host()
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        daemon = Daemon(load_config(sim_config(tmp_path, f"port = {port}"), host), host, install_signals=False)
        with pytest.raises(TrackdError) as caught:
            await asyncio.wait_for(daemon.run(), 60)
    assert str(caught.value).startswith(f"foxglove sink: cannot listen on 127.0.0.1:{port}: Address already in use")


@pytest.mark.parametrize("sinks", ['["msgpack", "foxglove"]', '["foxglove", "msgpack"]'])
async def test_a_start_another_sink_refuses_leaves_nothing_listening(tmp_path, sinks):
    from trackd.errors import TrackdError
    from trackd.runtime.daemon import Daemon

    (tmp_path / "not-a-folder").write_text("")
    port = free_port()
    path = sim_config(tmp_path, f"port = {port}", sinks=sinks)
    path.write_text(path.read_text() + f'\n[log.options.msgpack]\ndirectory = "{tmp_path}/not-a-folder/logs"\n')
    host = get_host()
    daemon = Daemon(load_config(path, host), host, install_signals=False)
    with pytest.raises(TrackdError, match="msgpack"):
        await asyncio.wait_for(daemon.run(), 60)
    with socket.socket() as again:  # nothing listens there any more
        again.bind(("127.0.0.1", port))
