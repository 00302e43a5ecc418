"""Driven through the environment, trackd's own controllers do exactly what `trackd sim eval` does.

Each course's whole result — outcome, its reason, the end and delivery times, the tick count and
who acted — must be the evaluation's, for the shipped learned controllers (the environment
driving mobility, or both modes) and for the scripted expert. docs/gym.md states the larger
comparison (bench/bench_gym.py --compare).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from trackd.config import Config, load_config
from trackd.gym import DeliveryEnv
from trackd.gym.agents import ConfigAgent
from trackd.sim.evaluate import evaluate
from trackd.sim.session import sim_config

LEARNED = Path(__file__).resolve().parents[2] / "etc" / "trackd-sim-learned.toml"


def through_env(env: DeliveryEnv, agent: ConfigAgent, seeds: range, difficulty: float) -> list[dict]:
    results = []
    for seed in seeds:
        obs, info = env.reset(seed=seed, options={"difficulty": difficulty})
        agent.start()
        terminated = truncated = False
        while not (terminated or truncated):
            obs, reward, terminated, truncated, info = env.step(agent.act(obs, info))
            assert obs in env.observation_space
        results.append(info)
    agent.close()
    env.close()
    return results


def compare(env: DeliveryEnv, config: Config, seed: int, n: int, difficulty: float) -> list[str]:
    report = evaluate(config, n, seed, difficulty)
    got = through_env(env, ConfigAgent(env), range(seed, seed + n), difficulty)
    for want, info in zip(report.runs, got):
        summary = want.summary()
        assert {k: info[k] for k in summary} == summary
    return [r.outcome for r in report.runs]


@pytest.mark.slow
def test_the_shipped_controllers_with_the_env_driving_mobility() -> None:
    # At difficulty 1.0 from seed 7003 the shipped controllers deliver once and leave the
    # corridor once: both outcomes, to the millisecond, through the environment.
    outcomes = compare(DeliveryEnv(), sim_config(load_config(LEARNED), teleop=""), 7003, 2, 1.0)
    assert outcomes == ["delivered", "left-corridor"]


@pytest.mark.slow
def test_the_shipped_controllers_with_the_env_driving_both_modes_on_windows() -> None:
    config = sim_config(load_config(LEARNED), teleop="")
    env = DeliveryEnv(LEARNED, modes=("mobility", "manipulation"), observation="window", window=55)
    outcomes = compare(env, config, 500, 2, 0.5)
    assert outcomes == ["delivered", "delivered"]


@pytest.mark.slow
def test_the_expert() -> None:
    # `trackd sim eval` with no --config: the expert in every mode, the default mission.
    config = sim_config(Config(), policy="expert")
    env = DeliveryEnv(config, modes=("mobility", "manipulation"))
    outcomes = compare(env, config, 40, 3, 0.8)
    assert outcomes == ["delivered"] * 3
