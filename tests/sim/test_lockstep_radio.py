"""Lockstep runs over the sim transport's radio: samples and commands take the Bluetooth link's time."""

from __future__ import annotations

import pytest

from trackd.config import Config, LinkSection
from trackd.config.settings import ConfigErrors
from trackd.log.header import make_header
from trackd.log.reader import LogReader
from trackd.log.writer import LogWriter
from trackd.model.records import ImuSample, SonarSample, Tick
from trackd.sim import build_world
from trackd.sim.lockstep import WorldLink
from trackd.sim.mcu.radio import Radio, RadioSettings
from trackd.sim.session import lockstep_radio, run_course, sim_config


def _config(radio: dict | None) -> Config:
    options = {"course": "paper-demo"} if radio is None else {"course": "paper-demo", "radio": radio}
    config = Config(link=LinkSection(transport="sim", options=options))
    return sim_config(config, teleop="expert", teleop_options={"seed": 3})


HEADER = make_header(None, course="paper-demo", seed=3)


def _run(path, radio, host):
    with LogWriter(path, HEADER) as writer:
        result = run_course("paper-demo", 3, _config(radio), emit=writer.write, host=host)
    return result, list(LogReader(path))


def test_every_sample_reaches_the_host_within_the_links_latency_and_in_order(tmp_path, sim_host):
    radio = {"kind": "spp", "latency_min_ms": 20.0, "latency_max_ms": 50.0, "gap_every_s": 0}
    result, records = _run(tmp_path / "spp.tdlog", radio, sim_host)
    assert result.outcome == "delivered"
    samples = [r for r in records if isinstance(r, (ImuSample, SonarSample))]
    delays = [r.t - r.t_mcu_ms / 1000 for r in samples]
    assert len(samples) > 1000
    assert min(delays) >= 0.020 - 0.0006 and max(delays) <= 0.050 + 0.0006  # t_mcu_ms is rounded to 1 ms
    assert sum(delays) / len(delays) == pytest.approx(0.035, abs=0.004)
    arrivals = [r.t for r in samples]
    assert arrivals == sorted(arrivals)  # the radio never reorders
    ticks = [r for r in records if isinstance(r, Tick)]
    assert len(ticks) == result.ticks


def test_without_a_radio_samples_arrive_when_they_are_read(tmp_path, sim_host):
    _, records = _run(tmp_path / "wire.tdlog", {"kind": "direct"}, sim_host)
    samples = [r for r in records if isinstance(r, (ImuSample, SonarSample))]
    assert samples and all(abs(r.t - r.t_mcu_ms / 1000) <= 0.0006 for r in samples)
    _, plain = _run(tmp_path / "plain.tdlog", None, sim_host)
    assert [(r.t, r.t_mcu_ms) for r in plain if isinstance(r, ImuSample)] == \
        [(r.t, r.t_mcu_ms) for r in records if isinstance(r, ImuSample)]


def test_a_run_over_the_radio_repeats_exactly_and_differs_from_a_wire(tmp_path, sim_host):
    radio = {"kind": "spp"}
    first, _ = _run(tmp_path / "a.tdlog", radio, sim_host)
    second, _ = _run(tmp_path / "b.tdlog", radio, sim_host)
    assert (tmp_path / "a.tdlog").read_bytes() == (tmp_path / "b.tdlog").read_bytes()
    assert (first.outcome, first.time_s) == (second.outcome, second.time_s)
    _run(tmp_path / "wire.tdlog", None, sim_host)
    assert (tmp_path / "wire.tdlog").read_bytes() != (tmp_path / "a.tdlog").read_bytes()


def test_commands_and_the_safe_stop_reach_the_world_when_the_radio_delivers_them(sim_host):
    world = build_world("paper-demo", 0, primitives=sim_host.primitives())
    link = WorldLink(world)
    link.radio = Radio(RadioSettings(kind="spp", latency_min_ms=30.0, latency_max_ms=30.0, gap_every_s=0))
    link.now = 1.0
    link.send_motors(0.5, 0.5)
    assert world.robot.v_left == 0.0 and link.next_due() == pytest.approx(1.03)
    link.deliver(1.029)
    assert world.robot.v_left == 0.0
    link.deliver(1.03)
    assert (world.robot.v_left, world.robot.v_right) == (0.5, 0.5)
    link.now = 1.1
    link.stop_now()
    link.send_motors(1.0, 1.0)  # after the stop: never sent
    assert world.robot.v_left == 0.5  # the SafeStop is on its way
    link.deliver(1.2)
    assert (world.robot.v_left, world.robot.v_right) == (0.0, 0.0)
    assert link.next_due() == float("inf")


def test_the_radio_comes_from_the_sim_transports_options_and_each_course_draws_its_own():
    spp = Config(link=LinkSection(transport="sim", options={"radio": {"kind": "spp", "seed": 2}}))
    a, b = lockstep_radio(spp, 1), lockstep_radio(spp, 2)
    assert a is not None and b is not None and not a.direct
    assert [a.schedule("to_host", t / 10) for t in range(5)] != [b.schedule("to_host", t / 10) for t in range(5)]
    assert lockstep_radio(Config(link=LinkSection(transport="sim", options={"radio": {"kind": "direct"}})), 1) is None
    assert lockstep_radio(Config(link=LinkSection(transport="sim")), 1) is None
    assert lockstep_radio(Config(link=LinkSection(transport="serial", options={"radio": {"kind": "spp"}})), 1) is None
    bad = Config(link=LinkSection(transport="sim", options={"radio": {"kind": "spp", "latency_ms": 5}}))
    with pytest.raises(ConfigErrors, match="link.options.radio.latency_ms: unknown key"):
        lockstep_radio(bad, 1)
