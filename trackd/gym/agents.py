"""trackd's own policies as agents of a :class:`~trackd.gym.env.DeliveryEnv`.

:class:`ConfigAgent` builds the policies a trackd config gives the modes the environment drives —
the shipped LSTM controllers, the scripted expert, a plugin's — with the plugin host's own
factories, and answers each step from the observation the environment gives, restarting a
policy's window where the environment says the run's policy restarted its own. Driven so, the
environment runs exactly what ``trackd sim eval`` runs (tests/gym prove it course by course).
"""

from __future__ import annotations

import inspect
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from trackd.config import Config, check_plugins, load_config
from trackd.errors import InputError, UsageError
from trackd.sim.session import close_policies
from trackd.sim.virtual_time import VirtualTimeLoop


class ConfigAgent:
    """The policies of ``config`` (a file, a :class:`Config`; default: the environment's own
    config, whose policies the environment's modes replaced) for ``env``'s modes. Call
    :meth:`start` after each ``reset`` (a simulator policy such as the expert reads that
    episode's world), :meth:`act` at each step, :meth:`close` at the end."""

    def __init__(self, env: Any, config: str | Path | Config | None = None) -> None:
        self.env = env.unwrapped
        host = self.env._host
        if config is None:
            config = self.env.config
        elif not isinstance(config, Config):
            config = load_config(config, host)
        missing = [m for m in self.env.modes if m not in config.policies]
        if missing:
            raise InputError(f"{config.source or 'the config'}: no [policies.{missing[0]}] for a mode the "
                             "environment drives")
        self.config = replace(config, policies={m: config.policies[m] for m in self.env.modes})
        self._options = check_plugins(self.config, host, skip=("link.", "mission.", "channels.", "teleop.", "log."))
        self.policies: dict[str, Any] = {}

    def start(self) -> None:
        """Fresh policies for the episode the environment has just reset to."""
        self.close()
        if self.env.context is None:
            raise UsageError("ConfigAgent.start() builds the policies of a running episode: call env.reset() first")
        host = self.env._host
        # The episode's own context: it offers the world (the expert reads it) and shares what
        # the run's plugins share (one expert per world, as in an evaluation).
        context = replace(self.env.context, config=self.config)
        loop = VirtualTimeLoop()
        try:
            for mode, slot in self.config.policies.items():
                made = host.policies().get(slot.plugin).factory(self._options[f"policies.{mode}.plugin"], context)
                self.policies[mode] = loop.run_until_complete(made) if inspect.isawaitable(made) else made
        finally:
            loop.close()

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> int:
        policy = self.policies[info["mode"]]
        if info["window_restart"]:
            policy.reset()
        o_t = observation[-1] if self.env.observation == "window" else observation
        return int(policy.step(o_t))

    def close(self) -> None:
        if self.policies:
            close_policies(_Policies(self.policies))
        self.policies = {}


class _Policies:
    """What :func:`close_policies` reads: a ``policies`` mapping."""

    def __init__(self, policies: dict[str, Any]) -> None:
        self.policies = policies
