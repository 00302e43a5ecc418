"""The Gymnasium environment: its API, seeding, outcomes as rewards, options and bad input."""

from __future__ import annotations

import gc
import threading
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import trackd.gym
from trackd.config import load_config
from trackd.errors import InputError, TrackdError, UsageError
from trackd.gym import DEFAULT_REWARDS, DeliveryEnv
from trackd.gym.configs import learned_tables, shipped_policy
from trackd.model.actions import IDLE_ID, Action

ROOT = Path(__file__).resolve().parents[2]
FORWARD = Action(arm=0, steer=0, move=1).id  # arm middle, no steering, full ahead


def rollout(env: gym.Env, seed: int, actions: list[int], options: dict | None = None) -> list:
    obs, info = env.reset(seed=seed, options=options)
    seen = [(obs.copy(), info)]
    for action in actions:
        obs, reward, terminated, truncated, info = env.step(action)
        seen.append((obs.copy(), reward, terminated, truncated, info))
        if terminated or truncated:
            break
    return seen


def same(a: list, b: list) -> bool:
    return len(a) == len(b) and all(
        np.array_equal(x[0], y[0]) and x[1:] == y[1:] for x, y in zip(a, b))


@pytest.mark.parametrize("env_id", sorted(trackd.gym.ENVIRONMENTS))
def test_check_env_passes_without_a_warning(env_id: str) -> None:
    env = gym.make(env_id, render_mode="ansi")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert [str(w.message) for w in caught] == []
    env.close()


def test_check_env_passes_on_windows() -> None:
    check_env(gym.make("trackd/Delivery-v0", observation="window", window=10).unwrapped)


def test_the_spaces_are_the_primitive_table_and_the_policies_observation() -> None:
    env = DeliveryEnv()
    assert env.action_space == gym.spaces.Discrete(45)
    assert env.action_names[IDLE_ID] == "4:middle/none/stop"
    assert env.action_names[FORWARD] == "5:middle/none/forward"
    assert env.observation_space.shape == (4,)
    assert env.observation_space.high[3] == 400.0  # [sonar] max_cm
    assert DeliveryEnv(observation="window", window=7).observation_space.shape == (7, 4)


def test_a_seed_repeats_exactly_and_another_does_not() -> None:
    rng = np.random.default_rng(3)
    actions = [int(a) for a in rng.integers(0, 45, 80)]
    first = rollout(DeliveryEnv(), 11, actions)
    again = rollout(DeliveryEnv(), 11, actions)
    assert same(first, again)
    assert first[0][1]["course"] == "random-11-d0.5" and first[0][1]["seed"] == 11
    other = rollout(DeliveryEnv(), 12, actions)
    assert other[0][1]["course"] == "random-12-d0.5"
    assert not same(first, other)


def test_unseeded_resets_follow_the_first_seed() -> None:
    def courses(env: DeliveryEnv) -> list[str]:
        names = [env.reset(seed=5)[1]["course"]]
        names += [env.reset()[1]["course"] for _ in range(3)]
        return names

    a, b = courses(DeliveryEnv()), courses(DeliveryEnv())
    assert a == b
    assert len(set(a)) == 4


def test_the_episode_ends_with_the_simulators_outcome() -> None:
    # Full ahead with the arm in the middle: the course's first large obstacle or stair stops it.
    env = DeliveryEnv()
    seen = rollout(env, 3, [FORWARD] * 3000)
    obs, reward, terminated, truncated, info = seen[-1]
    assert info["outcome"] in DEFAULT_REWARDS and info["outcome"] not in ("delivered", "timeout")
    assert (reward, terminated, truncated) == (-1.0, True, False)
    assert info["reason"] and info["ticks"] == info["sources"]["policy"] >= len(seen) - 1
    assert all(step[1] == 0.0 and not step[2] for step in seen[1:-1])
    with pytest.raises(UsageError, match="call reset"):
        env.step(FORWARD)


def test_standing_still_is_a_timeout_which_truncates() -> None:
    env = DeliveryEnv(rewards={"timeout": -0.5})
    seen = rollout(env, 3, [IDLE_ID] * 5000)
    _, reward, terminated, truncated, info = seen[-1]
    assert info["outcome"] == "timeout"
    assert (reward, terminated, truncated) == (-0.5, False, True)


def test_reset_options_choose_the_course_and_its_difficulty() -> None:
    env = DeliveryEnv()
    assert env.reset(seed=1, options={"difficulty": 0.9})[1]["course"] == "random-1-d0.9"
    assert env.reset(seed=1, options={"course": "paper-demo"})[1]["course"] == "paper-demo"
    obs, info = env.reset(options={"course": "random:7"})
    assert (info["course"], info["seed"]) == ("random-7-d0.5", 7)  # the noise as `sim eval --seed 7`
    with pytest.raises(UsageError, match="'speed': unknown; expected course, difficulty"):
        env.reset(options={"speed": 2})
    with pytest.raises(UsageError, match="difficulty=1.5"):
        env.reset(options={"difficulty": 1.5})
    with pytest.raises(InputError, match="unknown course 'nowhere'"):
        env.reset(options={"course": "nowhere"})


def test_the_window_restarts_when_the_mode_does() -> None:
    env = DeliveryEnv(observation="window", window=5)
    obs, info = env.reset(seed=2)
    assert info["window_restart"] and info["window_filled"] == 1
    assert not obs[:4].any() and obs[4].any()
    for _ in range(6):
        last = obs
        obs, *_, info = env.step(IDLE_ID)
    assert info["window_filled"] == 5 and not info["window_restart"]
    assert np.array_equal(obs[:4], last[1:])  # the window slides by one decision


def test_the_env_drives_only_its_modes() -> None:
    # The mission hands manipulation to the shipped controller: the env is asked nothing then,
    # and its next decision after the delivery starts a fresh window.
    from trackd.gym.agents import ConfigAgent

    env = DeliveryEnv()
    agent = ConfigAgent(env)
    obs, info = env.reset(seed=500)
    agent.start()
    times, restarts = [], []
    while True:
        obs, reward, terminated, truncated, info = env.step(agent.act(obs, info))
        if terminated or truncated:
            break
        assert info["mode"] == "mobility"
        times.append(info["t"])
        restarts.append(info["window_restart"])
    agent.close()
    gaps = [b - a for a, b in zip(times, times[1:]) if b - a > 0.15]
    assert info["outcome"] == "delivered" and len(gaps) == 1 and gaps[0] > 10.0  # manipulation_s = 10.5
    assert restarts.count(True) == 1


def test_render_ansi_is_one_line_and_none_renders_nothing() -> None:
    env = DeliveryEnv(render_mode="ansi")
    env.reset(seed=4)
    env.step(FORWARD)
    line = env.render()
    assert line.startswith("random-4-d0.5 t=") and "last=5:middle/none/forward" in line and "\n" not in line
    quiet = DeliveryEnv()
    quiet.reset(seed=4)
    assert quiet.render() is None


def test_close_and_reset_end_the_runs_thread_and_its_policies() -> None:
    def ours() -> list[str]:
        return sorted(t.name for t in threading.enumerate() if t.name.startswith(("trackd-gym", "lstm-advance")))

    before = ours()
    env = DeliveryEnv(modes=("manipulation",))  # the shipped mobility controller runs in the episode
    env.reset(seed=1)
    for _ in range(3):
        env.reset(seed=1)
        env.step(IDLE_ID)
    assert ours() != before
    env.close()
    env.close()  # twice is allowed
    assert ours() == before


def test_the_default_config_is_the_shipped_learned_config() -> None:
    shipped = load_config(ROOT / "etc" / "trackd-sim-learned.toml")
    env = DeliveryEnv()
    for section in ("imu", "sonar", "tick", "mission", "policies", "watchdog"):
        assert getattr(env.config, section) == getattr(shipped, section), section
    assert Path(learned_tables()["policies"]["mobility"]["options"]["model"]) == Path(shipped_policy("mobility"))


def test_bad_arguments_are_one_line_each() -> None:
    bad = [
        ({"modes": ("driving",)}, "modes="),
        ({"modes": ()}, "modes="),
        ({"observation": "image"}, "expected one of vector, window"),
        ({"window": 0}, "window=0"),
        ({"render_mode": "human"}, "render_mode='human'"),
        ({"rewards": {"crashed": 1.0}}, "unknown outcome 'crashed'"),
        ({"rewards": {"delivered": float("nan")}}, "finite number"),
        ({"difficulty": -1}, "difficulty=-1"),
        ({"course": "nowhere"}, "unknown course 'nowhere'"),
    ]
    for kwargs, message in bad:
        with pytest.raises(TrackdError, match=message) as caught:
            DeliveryEnv(**kwargs)
        assert "\n" not in str(caught.value)


def test_bad_actions_and_steps_out_of_turn() -> None:
    env = DeliveryEnv()
    with pytest.raises(UsageError, match="call reset"):
        env.step(IDLE_ID)
    env.reset(seed=0)
    with pytest.raises(UsageError, match="outside the primitive table's 0..44"):
        env.step(45)
    with pytest.raises(UsageError, match="not an action ID"):
        env.step(4.0)
    obs, *_ = env.step(np.int64(IDLE_ID))
    assert obs in env.observation_space


def test_a_config_file_leaving_a_mode_without_a_policy_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text('[mission]\ncontroller = "delivery"\n\n[policies.mobility]\nplugin = "idle"\n')
    with pytest.raises(InputError, match=r"mine.toml: no \[policies.manipulation\]"):
        DeliveryEnv(path)
    assert DeliveryEnv(path, modes=("mobility", "manipulation")).config.source == str(path)
    broken = tmp_path / "broken.toml"
    broken.write_text("[policies.mobility]\nplugin = \"nope\"\n")
    with pytest.raises(TrackdError, match="nope"):
        DeliveryEnv(broken)


def test_a_crash_in_the_run_reaches_the_caller() -> None:
    # A policy file that is not one: the run's assembly fails on its thread; reset raises it.
    env = DeliveryEnv(load_config(ROOT / "etc" / "trackd-sim-learned.toml"))
    env._run_config.policies["manipulation"].options["model"] = "/nonexistent/manipulation.npz"
    with pytest.raises(TrackdError, match="manipulation.npz"):
        env.reset(seed=0)
    assert not env._episode._thread.is_alive()


def test_an_env_dropped_without_close_ends_its_run() -> None:
    env = DeliveryEnv()
    env.reset(seed=0)
    thread = env._episode._thread
    assert thread.is_alive()
    del env
    gc.collect()
    thread.join(timeout=30)
    assert not thread.is_alive()


def test_a_config_agent_needs_a_policy_for_each_driven_mode_and_an_episode(tmp_path: Path) -> None:
    from trackd.gym.agents import ConfigAgent

    path = tmp_path / "manipulation-only.toml"
    path.write_text('[policies.manipulation]\nplugin = "idle"\n')
    with pytest.raises(InputError, match=r"manipulation-only.toml: no \[policies.mobility\]"):
        ConfigAgent(DeliveryEnv(), path)
    path.write_text('[policies.mobility]\nplugin = "idle"\n')
    env = DeliveryEnv()
    agent = ConfigAgent(env, path)
    with pytest.raises(UsageError, match="call env.reset"):
        agent.start()
    obs, info = env.reset(seed=0)
    agent.start()
    assert agent.act(obs, info) == IDLE_ID
    agent.close()
    env.close()
