import pytest

from trackd.config import Config
from trackd.interfaces import PluginContext
from trackd.model.records import MODE_MANIPULATION, MODE_MOBILITY
from trackd.plugins import PluginHost
from trackd_plugins.delivery import DeliveryMission, DeliveryOptions, MobilityOnlyMission

from .harness import ScriptedPolicy, make_rig


def obs(distance):
    return [0.0, 0.0, 0.0, distance]


def test_wall_must_be_held_for_hold_ticks():
    m = DeliveryMission(DeliveryOptions(hold_ticks=3))
    assert m.update(0.0, obs(10.0), 4).mode == MODE_MOBILITY
    assert m.update(0.1, obs(10.0), 4).mode == MODE_MOBILITY
    assert m.update(0.2, obs(30.0), 4).mode == MODE_MOBILITY  # a dip does not count
    for t in (0.3, 0.4):
        assert not m.update(t, obs(14.9), 4).changed
    step = m.update(0.5, obs(14.9), 4)
    assert step.changed and step.mode == MODE_MANIPULATION and "15" in step.reason


def test_manipulation_timer_then_mobility_and_rearm_only_after_backing_off():
    m = DeliveryMission(DeliveryOptions(hold_ticks=1, manipulation_s=6.0, rearm_margin_cm=10.0))
    assert m.update(1.0, obs(10.0), 4).mode == MODE_MANIPULATION
    assert m.update(6.9, obs(10.0), 40).mode == MODE_MANIPULATION
    step = m.update(7.0, obs(10.0), 40)
    assert step.changed and step.mode == MODE_MOBILITY and m.deliveries == 1
    # Still at the wall: no second delivery until it backs past 25 cm.
    for t in range(8, 12):
        assert m.update(float(t), obs(10.0), 4).mode == MODE_MOBILITY
    m.update(12.0, obs(20.0), 4)
    assert m.update(12.1, obs(10.0), 4).mode == MODE_MOBILITY
    m.update(13.0, obs(26.0), 4)
    assert m.update(13.1, obs(10.0), 4).mode == MODE_MANIPULATION


def test_nan_distance_never_triggers_and_reset_returns_to_mobility():
    m = DeliveryMission(DeliveryOptions(hold_ticks=1))
    assert m.update(0.0, obs(float("nan")), 4).mode == MODE_MOBILITY
    m.update(0.1, obs(5.0), 4)
    m.reset(0.2)
    assert m.mode == MODE_MOBILITY


def test_controller_switches_policy_and_resets_windows():
    mobility, manipulation = ScriptedPolicy(5), ScriptedPolicy(40)
    rig = make_rig(mobility, manipulation)
    rig.run_until(1.0)
    assert mobility.resets == 0
    rig.distance = 10.0
    ticks = rig.run_until(2.0)
    switched = [t for t in ticks if t.mode == MODE_MANIPULATION]
    assert switched and switched[0].proposed == 40
    assert mobility.resets == 1 and manipulation.resets == 1
    ticks = rig.run_until(9.0)
    assert ticks[-1].mode == MODE_MOBILITY
    modes = [e.data["to"] for e in rig.events("mode")]
    assert modes == [MODE_MANIPULATION, MODE_MOBILITY]
    assert mobility.resets == 2


def test_mobility_only_never_switches():
    m = MobilityOnlyMission()
    assert m.update(0.0, obs(1.0), 4).mode == MODE_MOBILITY


def test_missions_are_registered_and_options_validated():
    host = PluginHost()
    missions = host.missions()
    assert {"delivery", "mobility-only"} <= set(missions.names())
    entry = missions.get("delivery")
    from trackd.config.settings import parse_options
    from trackd.errors import ConfigErrors

    opts = parse_options(entry.options, {"wall_cm": 20.0, "hold_ticks": 2}, "mission.options")
    mission = entry.factory(opts, PluginContext(Config(), host.primitives()))
    assert mission.options.wall_cm == 20.0
    with pytest.raises(ConfigErrors, match="hold_ticks"):
        parse_options(entry.options, {"hold_ticks": 0}, "mission.options")



class ModeOfItsOwn:
    """A mission controller that returns a mode no config can name."""

    mode = "mobility"

    def __init__(self, after_s: float, mode: str) -> None:
        self.after_s, self.bad = after_s, mode

    def update(self, now, observation, applied_action):
        from trackd.interfaces import MissionStep

        return MissionStep(self.bad if now >= self.after_s else "mobility", now >= self.after_s, "")


@pytest.mark.parametrize("bad", ["hold", "Mobility", ""])
def test_a_mission_returning_an_unknown_mode_is_a_counted_fault_and_the_mode_stays(bad):
    from trackd.core import watchdog as wd

    rig = make_rig(mission=ModeOfItsOwn(1.0, bad))
    rig.controller.names["mission"] = "own"
    rig.run_until(0.9)
    tick = rig.run_until(1.2)[-1]
    assert tick.mode == "mobility" and rig.controller.mode == "mobility"
    assert wd.PLUGIN_ERROR in tick.health and tick.source != "policy"  # a latched plugin fault stops the robot
    assert rig.controller.plugin_errors.counts["mission:own"] >= 2
    assert not rig.events("mode")
