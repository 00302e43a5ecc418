"""What the web sink gets of the daemon through its plugin context (inside the daemon, the
context carries its control target: tests/runtime/test_daemon.py)."""

from __future__ import annotations

from pathlib import Path

from trackd.config import load_config
from trackd.interfaces import PluginContext
from trackd.plugins import get_host

ROOT = Path(__file__).resolve().parents[2]


def test_outside_the_daemon_there_is_no_control_target():
    config = load_config(ROOT / "etc" / "trackd-sim.toml", get_host())
    assert PluginContext(config, get_host().primitives()).control is None
    assert PluginContext(config, get_host().primitives(), estop=lambda reason: None).control is None


async def test_outside_the_daemon_the_web_sink_listens_on_nothing(tmp_path):
    from trackd.web.options import WebOptions
    from trackd_plugins.web import make_web_view

    config = load_config(ROOT / "etc" / "trackd-sim.toml", get_host())
    view = await make_web_view(WebOptions(token_file=str(tmp_path / "t")), PluginContext(config, get_host().primitives()))
    assert view._runner is None and view.control is None and not (tmp_path / "t").exists()
