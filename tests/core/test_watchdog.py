import math

import pytest

from trackd.core import watchdog as wd
from trackd.interfaces import LinkState
from trackd.model.records import SOURCE_POLICY, SOURCE_SAFE_STOP

from .harness import ScriptedPolicy, make_rig


def _stops_now(rig, tick):
    act = rig.controller.actuation(tick)
    return tick.source == SOURCE_SAFE_STOP and act.stop and (act.v_left, act.v_right) == (0, 0) and act.arm is None


def test_startup_is_a_safe_stop_until_sensors_flow():
    rig = make_rig()
    first = rig.controller.tick(0.0)  # no samples yet
    assert first.source == SOURCE_SAFE_STOP
    assert wd.IMU_STALE in first.health and wd.SONAR_STALE in first.health
    assert first.proposed is None  # no policy on an incomplete o_t


@pytest.mark.parametrize("sensor, fault", [("imu_on", wd.IMU_STALE), ("sonar_on", wd.SONAR_STALE)])
def test_stale_sensor_stops_within_one_tick_and_auto_resumes(sensor, fault):
    rig = make_rig()
    assert rig.run_until(2.0)[-1].source == SOURCE_POLICY
    setattr(rig, sensor, False)
    ticks = rig.run_until(2.3)
    # 3 periods: 100 ms for the IMU, 150 ms for the sonar; the tick after that stops.
    stopped = [t for t in ticks if t.source == SOURCE_SAFE_STOP]
    assert stopped and stopped[0].t <= 2.0 + 3 / {"imu_on": 30, "sonar_on": 20}[sensor] + 0.1 + 1e-9
    assert _stops_now(rig, stopped[0]) and fault in stopped[0].health
    assert any(e.data.get("fault") == fault for e in rig.events("fault"))
    setattr(rig, sensor, True)
    ticks = rig.run_until(3.5)
    assert ticks[-1].source == SOURCE_POLICY
    assert rig.events("auto-resume")


def test_link_down_stops_and_resumes_at_the_first_tick_it_is_up():
    rig = make_rig()
    c = rig.controller
    rig.run_until(1.0)
    c.on_link_state(LinkState.DOWN, "serial read failed")
    tick = rig.run_until(1.1)[-1]
    assert _stops_now(rig, tick) and tick.health == [wd.LINK_DOWN]
    c.on_link_state(LinkState.UP, "frames again after 180 ms; same session")
    ticks = rig.run_until(2.0)
    assert [t.source for t in ticks] == [SOURCE_POLICY] * len(ticks)


def test_a_sample_gap_resumes_driving_within_one_tick_of_the_samples_returning():
    rig = make_rig()
    assert rig.run_until(2.0)[-1].source == SOURCE_POLICY
    rig.imu_on = rig.sonar_on = False
    assert rig.run_until(2.3)[-1].source == SOURCE_SAFE_STOP  # a 300 ms gap
    rig.imu_on = rig.sonar_on = True
    assert rig.run_until(2.4)[-1].source == SOURCE_POLICY  # the first tick with fresh samples


def test_an_overrun_keeps_its_hysteresis():
    w = wd.Watchdog(1 / 30, 1 / 20, 0.1)
    w.update({wd.TICK_OVERRUN: "slow"})
    for _ in range(4):
        assert not w.update({}).healthy
    assert w.update({}).healthy


def test_policy_that_raises_latches_until_resume():
    policy = ScriptedPolicy()
    rig = make_rig(policy)
    rig.run_until(1.0)
    policy.action = RuntimeError("boom")
    tick = rig.run_until(1.1)[-1]
    assert _stops_now(rig, tick) and wd.POLICY_ERROR in tick.health
    policy.action = 5
    assert rig.run_until(5.0)[-1].source == SOURCE_SAFE_STOP  # never auto-resumes
    rig.controller.resume()
    assert rig.run_until(5.1)[-1].source == SOURCE_POLICY
    assert "boom" in rig.events("fault")[0].message


def _numpy_true():
    import numpy as np

    return np.bool_(True)


@pytest.mark.parametrize("bad", [float("nan"), math.inf, 45, -1, 3.5, "5", None, True, False, _numpy_true()])
def test_policy_returning_a_bad_action_stops(bad):
    # True and False are ints to operator.index() (1 and 0): a policy answering a bool has a bug.
    policy = ScriptedPolicy()
    rig = make_rig(policy)
    rig.run_until(1.0)
    policy.action = bad
    tick = rig.run_until(1.1)[-1]
    assert _stops_now(rig, tick) and wd.POLICY_INVALID in tick.health
    assert tick.proposed is None


def test_numpy_integer_actions_are_accepted():
    import numpy as np

    rig = make_rig(ScriptedPolicy(np.int64(5)))
    tick = rig.run_until(1.0)[-1]
    assert tick.source == SOURCE_POLICY and tick.applied == 5 and type(tick.applied) is int


def test_overrun_and_hung_policy_stop_this_tick():
    rig = make_rig()
    c = rig.controller
    rig.run_until(1.0)
    req = c.begin_tick(1.0)
    tick = c.finish_tick(1.0, req, 5, latency_ms=95.0)  # budget: 0.8 × 100 ms
    assert _stops_now(rig, tick) and tick.health == [wd.TICK_OVERRUN]
    req = c.begin_tick(1.1)
    tick = c.finish_tick(1.1, req, None, latency_ms=85.0, hung=True)  # late, not yet hung
    assert _stops_now(rig, tick) and wd.TICK_OVERRUN in tick.health
    assert wd.PLUGIN_HUNG not in tick.health and wd.POLICY_INVALID not in tick.health
    req = c.begin_tick(1.2)
    tick = c.finish_tick(1.2, req, None, latency_ms=600.0, hung=True)
    assert _stops_now(rig, tick) and wd.PLUGIN_HUNG in tick.health
    assert "not returned" in tick_reason(rig, wd.PLUGIN_HUNG)
    # Neither is a broken policy: both clear by themselves once calls return in time.
    assert rig.run_until(3.0)[-1].source == SOURCE_POLICY


def tick_reason(rig, fault):
    return [e.message for e in rig.events("fault") if e.data["fault"] == fault][-1]


def test_mission_controller_that_raises_is_a_fault():
    class Broken:
        mode = "mobility"

        def reset(self, now):
            pass

        def update(self, now, observation, applied):
            raise KeyError("state")

    rig = make_rig(mission=Broken())
    tick = rig.run_until(1.0)[-1]
    assert tick.source == SOURCE_SAFE_STOP and wd.PLUGIN_ERROR in tick.health
    assert "mission controller raised KeyError" in rig.controller.watchdog.active[wd.PLUGIN_ERROR]


def test_teleop_source_that_raises_is_a_fault_from_the_next_tick():
    from .harness import ScriptedTeleop

    class Broken(ScriptedTeleop):
        def poll(self, now):
            raise OSError("device gone")

    rig = make_rig(teleop=Broken())
    ticks = rig.run_until(1.0)
    assert all(wd.PLUGIN_ERROR in t.health for t in ticks[1:])


def test_watchdog_rule_table_directly():
    w = wd.Watchdog(1 / 30, 1 / 20, 0.1, resume_after_ticks=2, sensor_resume_after_ticks=2)
    assert w.conditions(1.0, 0.95, 0.95, True, 10.0) == {}
    found = w.conditions(1.0, 0.8, 0.95, False, 90.0, "lost")
    assert set(found) == {wd.IMU_STALE, wd.LINK_DOWN, wd.TICK_OVERRUN}
    r = w.update(found)
    assert r.raised == tuple(sorted(found)) and not r.healthy
    assert w.update({}).faults  # one healthy tick is not enough
    r = w.update({})
    assert r.healthy and set(r.cleared) == set(found)
    w.update({wd.POLICY_INVALID: "nan"})
    for _ in range(10):
        assert not w.update({}).healthy
    assert w.clear() == [wd.POLICY_INVALID]
    assert w.update({}).healthy
