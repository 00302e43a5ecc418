"""A pytest plugin for trackd and its plugin authors (loaded through the ``pytest11`` entry point).

Fixtures:

- ``plugin_host``: a :class:`~trackd.plugins.PluginHost` with entry-point loading switched off
  and only the built-in primitives and idle policy registered, so a unit test sees exactly the
  plugins it registers.
- ``register_plugin``: ``register_plugin(obj, name=None)`` adds a throwaway plugin to
  ``plugin_host`` and removes it when the test ends.
- ``installed_host``: a host that loads every installed entry point, as the CLI does.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import pytest

from trackd.plugins import PluginFilter, PluginHost


def bare_host() -> PluginHost:
    from trackd_plugins import idle, primitives

    host = PluginHost(entrypoints=False, plugin_filter=PluginFilter())
    host.register(primitives, "primitives")
    host.register(idle, "idle")
    return host


@pytest.fixture
def plugin_host() -> PluginHost:
    return bare_host()


@pytest.fixture
def register_plugin(plugin_host: PluginHost) -> Iterator[Callable[..., str]]:
    added: list[str] = []

    def register(plugin: object, name: str | None = None) -> str:
        name = name or f"test-plugin-{len(added)}"
        plugin_host.register(plugin, name)
        added.append(name)
        return name

    yield register
    for name in reversed(added):
        if plugin_host.pm.has_plugin(name):
            plugin_host.unregister(name)


@pytest.fixture
def installed_host(monkeypatch: pytest.MonkeyPatch) -> PluginHost:
    monkeypatch.delenv("TRACKD_PLUGINS", raising=False)
    monkeypatch.delenv("TRACKD_PLUGINS_DENY", raising=False)
    return PluginHost()
