"""What an environment runs: its plugin host, its trackd config, the config of one episode's run.

With no config given, an environment runs what ``etc/trackd-sim-learned.toml`` evaluates — the
paper's delivery state machine with its options, the filter and rates, and the learned
controllers shipped in ``trackd/data/policies/`` — so the mode the environment does not drive is
driven by the shipped controller, exactly as in ``trackd sim eval --config
etc/trackd-sim-learned.toml`` (tests/gym check that the two stay the same).
"""

from __future__ import annotations

from dataclasses import replace
from importlib import resources
from pathlib import Path
from typing import Any

from trackd.config import Config, PolicySlot, load_config, parse_config
from trackd.errors import InputError
from trackd.model.records import MODE_MANIPULATION, MODES
from trackd.plugins import PluginFilter, PluginHost
from trackd.sim.session import sim_config


def shipped_policy(name: str) -> str:
    """The path of a controller shipped in ``trackd/data/policies/`` (``mobility``, ``manipulation``)."""
    return str(Path(str(resources.files("trackd.data.policies") / f"{name}.npz")))


def learned_tables() -> dict[str, Any]:
    """The tables of ``etc/trackd-sim-learned.toml`` a lockstep run reads."""
    return {
        "imu": {"rate_hz": 30.0, "cutoff_hz": 3.0},
        "sonar": {"rate_hz": 20.0},
        "tick": {"rate_hz": 10.0},
        "mission": {"controller": "delivery",
                    "options": {"wall_cm": 15.0, "hold_ticks": 3, "manipulation_s": 10.5}},
        "policies": {mode: {"plugin": "lstm", "options": {"model": shipped_policy(mode), "mode": mode}}
                     for mode in MODES},
    }


def load_host_and_config(config: str | Path | Config | None) -> tuple[PluginHost, Config]:
    """A plugin host of the environment's own (its ``[plugins]`` filter honoured) and the config:
    a trackd config file, a :class:`Config`, or None for the shipped learned controllers."""
    if isinstance(config, Config):
        return _host(config), config
    if config is None:
        host = _host(Config())
        return host, parse_config(learned_tables(), "<trackd.gym: the shipped controllers>", host)
    first = load_config(config)  # its [plugins] decide which plugins the host may load
    host = _host(first)
    return host, load_config(config, host)


def _host(config: Config) -> PluginHost:
    return PluginHost(plugin_filter=PluginFilter.from_sources(config.plugins.allow, config.plugins.deny))


def episode_config(config: Config, modes: tuple[str, ...], policy: str) -> Config:
    """``config`` as an evaluation runs it (no teleop source: the policies are what is judged),
    the modes in ``modes`` given the environment's policy ``policy``.

    Raises :class:`InputError` when a mode the environment leaves to the config has no policy."""
    left = [m for m in MODES if m not in modes]
    if config.mission.controller == "mobility-only":
        left = [m for m in left if m != MODE_MANIPULATION]  # never entered
    missing = [m for m in left if m not in config.policies]
    if missing:
        where = config.source or "the config"
        raise InputError(f"{where}: no [policies.{missing[0]}] for the mode the environment does not drive; "
                         f"add one, or drive it too: modes={tuple(MODES)!r}")
    policies = dict(config.policies)
    for mode in modes:
        policies[mode] = PolicySlot(policy, {"mode": mode})
    return replace(sim_config(config, teleop=""), policies=policies)
