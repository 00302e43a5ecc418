"""A pytest plugin for trackd and its plugin authors (loaded through the ``pytest11`` entry point).

Fixtures:

- ``plugin_host``: a :class:`~trackd.plugins.PluginHost` with entry-point loading switched off
  and only the built-in primitives and idle policy registered, so a unit test sees exactly the
  plugins it registers.
- ``register_plugin``: ``register_plugin(obj, name=None)`` adds a throwaway plugin to
  ``plugin_host`` and removes it when the test ends.
- ``installed_host``: a host that loads every installed entry point, as the CLI does.

And :func:`run_on_course`: a set of plugins run on a simulated course in lockstep — built by the
daemon's own assembly and driven by its tick driver — returning what happened, so a plugin of
any kind is tested in a few lines.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import pytest

from trackd.plugins import PluginFilter, PluginHost
from trackd_plugins import declarations

if TYPE_CHECKING:
    from trackd.config import Config
    from trackd.model.records import Record, Tick
    from trackd.runtime.assembly import Parts
    from trackd.sim.lockstep import CourseResult


def bare_host() -> PluginHost:
    host = PluginHost(entrypoints=False, plugin_filter=PluginFilter())
    host.register(declarations.primitives, "primitives")
    host.register(declarations.idle, "idle")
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


@dataclass
class CourseRun:
    """What :func:`run_on_course` ran: the course's result, every record the controller emitted
    (samples, ticks, events, in order) and the run's parts (``parts.sensors["imu"]``, ...)."""

    result: CourseResult
    parts: Parts
    records: list[Record] = field(default_factory=list)

    @property
    def outcome(self) -> str:
        return self.result.outcome

    @property
    def ticks(self) -> list[Tick]:
        from trackd.model.records import Tick

        return [r for r in self.records if isinstance(r, Tick)]


def run_on_course(plugins: Iterable[object] = (), config: Config | Mapping[str, Any] | None = None, *,
                  course: str = "paper-demo", seed: int = 0, seconds: float | None = None,
                  host: PluginHost | None = None) -> CourseRun:
    """Run ``plugins`` on ``course`` in lockstep, as the daemon would run them, and return the run.

    ``plugins``: modules or objects with ``@hookimpl`` functions, registered on ``host`` (default:
    :func:`bare_host` plus the ``delivery`` mission and the simulator's ``expert``). ``config``:
    a :class:`~trackd.config.Config` or a config file's tables as a dict (``{"channels": {"imu":
    "mine"}, "policies": {...}}``); policies left out are ``expert`` in every mode. ``seconds``:
    stop after this much virtual time (default: the course's own limit). A bad choice or option is
    the daemon's one-line :class:`~trackd.errors.TrackdError`."""
    from dataclasses import replace

    from trackd.config import Config, PolicySlot, parse_config
    from trackd.model.records import MODES
    from trackd.sim import build_world
    from trackd.sim.session import assemble

    if host is None:
        from trackd_plugins import delivery, expert

        host = bare_host()
        host.register(delivery, "delivery")
        host.register(expert, "expert")
    for i, plugin in enumerate(plugins):
        host.register(plugin, f"under-test-{i}")
    if not isinstance(config, Config):
        config = parse_config(dict(config or {}))
    if not config.policies:
        config = replace(config, policies={mode: PolicySlot("expert") for mode in MODES})
    records: list[Record] = []
    run = assemble(build_world(course, seed, primitives=host.primitives()), config, emit=records.append, host=host)
    try:
        result = run.run(seconds)
    finally:
        run.close()
    return CourseRun(result, run.parts, records)
