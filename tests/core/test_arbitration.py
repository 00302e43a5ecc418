import pytest

from trackd.interfaces import TeleopCommand
from trackd.model.records import SOURCE_ESTOP, SOURCE_OVERRIDE, SOURCE_POLICY, SOURCE_TELEOP

from .harness import FORWARD, ScriptedTeleop, make_rig

BACK = 3  # arm middle, no steer, back
LEFT = 2


def test_policy_drives_when_nothing_else_does():
    rig = make_rig()
    tick = rig.run_until(1.0)[-1]
    assert (tick.proposed, tick.applied, tick.source) == (FORWARD, FORWARD, SOURCE_POLICY)
    assert rig.controller.actuation(tick).v_left == 1


def test_priority_estop_over_teleop_over_override_over_policy():
    teleop = ScriptedTeleop()
    rig = make_rig(teleop=teleop)
    c = rig.controller
    rig.run_until(1.0)
    c.override(LEFT, until=3.0)
    tick = rig.run_until(1.5)[-1]
    assert (tick.applied, tick.source, tick.proposed) == (LEFT, SOURCE_OVERRIDE, FORWARD)

    teleop.command = TeleopCommand(BACK, deadman=True)
    tick = rig.run_until(2.0)[-1]
    assert (tick.applied, tick.source, tick.proposed) == (BACK, SOURCE_TELEOP, FORWARD)

    teleop.command = TeleopCommand(BACK, deadman=False)  # dead-man released: override again
    assert rig.run_until(2.5)[-1].source == SOURCE_OVERRIDE
    assert rig.run_until(3.5)[-1].source == SOURCE_POLICY  # override expired

    teleop.command = TeleopCommand(BACK, deadman=True)
    c.estop("test")
    tick = rig.run_until(4.0)[-1]
    assert (tick.applied, tick.source, tick.proposed) == (4, SOURCE_ESTOP, FORWARD)
    assert c.actuation(tick).stop and c.actuation(tick).v_left == 0


def test_estop_latches_until_explicit_resume():
    rig = make_rig()
    c = rig.controller
    rig.run_until(1.0)
    c.estop("operator")
    ticks = rig.run_until(10.0)
    assert all(t.source == SOURCE_ESTOP for t in ticks)
    assert all("estop" in t.health for t in ticks)
    c.resume()
    assert rig.run_until(10.1)[-1].source == SOURCE_POLICY
    assert [e.kind for e in rig.records if getattr(e, "kind", "") in ("estop", "resume")] == ["estop", "resume"]


def test_teleop_estop_button_latches():
    teleop = ScriptedTeleop()
    rig = make_rig(teleop=teleop)
    rig.run_until(1.0)
    teleop.command = TeleopCommand(FORWARD, deadman=True, estop=True)
    assert rig.run_until(1.1)[-1].source == SOURCE_ESTOP
    teleop.command = None
    assert rig.run_until(3.0)[-1].source == SOURCE_ESTOP


def test_teleop_with_unknown_action_is_ignored():
    teleop = ScriptedTeleop()
    rig = make_rig(teleop=teleop)
    rig.run_until(1.0)
    teleop.command = TeleopCommand(999, deadman=True)
    assert rig.run_until(1.1)[-1].source == SOURCE_POLICY
    assert rig.events("teleop-invalid")


def test_override_outside_the_table_is_refused():
    rig = make_rig()
    with pytest.raises(ValueError):
        rig.controller.override(45, until=10.0)


def test_arm_is_commanded_every_tick_and_nothing_while_stopped():
    # docs/protocol.md: ArmPrimitiveCommand every policy tick (the MCU does not restart the
    # primitive it is running); in a stop nothing is commanded, the link holds SafeStop.
    rig = make_rig()
    c = rig.controller
    for t in (1.0, 1.1, 1.2):
        act = c.actuation(rig.run_until(t)[-1])
        assert (act.arm, act.stop) == (0, False)
    c.estop("x")
    stopped = c.actuation(rig.run_until(1.3)[-1])
    assert (stopped.v_left, stopped.v_right, stopped.arm, stopped.stop) == (0, 0, None, True)
    c.resume()
    assert c.actuation(rig.run_until(1.4)[-1]).arm == 0


def test_resume_cancels_the_override_and_revives_nothing():
    rig = make_rig()
    c = rig.controller
    rig.run_until(0.5)
    c.override(3, 60.0)  # middle/none/back for a minute
    assert rig.run_until(0.7)[-1].applied == 3
    c.estop("operator")
    assert rig.run_until(0.9)[-1].source == "estop"
    c.resume()
    after = rig.run_until(1.1)[-1]
    assert (after.source, after.applied) == ("policy", 5)
    assert c.arbiter.override is None
    assert rig.events("resume")[-1].data["override_cancelled"] == 3


def test_resume_with_nothing_latched_is_refused_and_changes_nothing():
    rig = make_rig()
    c = rig.controller
    rig.run_until(0.5)
    c.override(3, 60.0)
    with pytest.raises(ValueError, match="no e-stop is latched"):
        c.resume()
    assert c.arbiter.override is not None
    assert not rig.events("resume")
    assert rig.run_until(0.7)[-1].applied == 3


def test_resume_clears_a_latched_fault_without_an_estop():
    rig = make_rig()
    c = rig.controller
    rig.run_until(0.5)
    rig.policies["mobility"].action = "left"  # a policy-invalid fault: latched until resume
    assert rig.run_until(0.7)[-1].source == "safe-stop"
    rig.policies["mobility"].action = 5
    assert rig.run_until(2.0)[-1].source == "safe-stop"
    c.resume()
    assert rig.run_until(2.2)[-1].source == "policy"


def test_forced_mode_and_marks():
    rig = make_rig()
    c = rig.controller
    rig.run_until(0.5)
    c.set_mode("manipulation")
    assert rig.run_until(0.6)[-1].mode == "manipulation"
    c.set_mode("auto")
    assert rig.run_until(0.7)[-1].mode == "mobility"
    with pytest.raises(ValueError):
        c.set_mode("flying")
    c.mark("lap 1")
    assert rig.events("mark")[0].message == "lap 1"


def test_operator_modes_hold_and_teleop_only():
    teleop = ScriptedTeleop()
    rig = make_rig(teleop=teleop)
    c = rig.controller
    rig.run_until(1.0)
    c.set_mode("hold")
    teleop.command = TeleopCommand(BACK, deadman=True)
    tick = rig.run_until(1.1)[-1]
    assert tick.source == "safe-stop" and tick.proposed == FORWARD and "operator-hold" in tick.health
    c.set_mode("teleop")
    assert rig.run_until(1.2)[-1].source == SOURCE_TELEOP
    teleop.command = None
    c.override(LEFT, until=10.0)
    tick = rig.run_until(1.3)[-1]
    assert tick.source == "safe-stop" and c.actuation(tick).stop  # neither policy nor override
    c.set_mode("auto")
    assert rig.run_until(1.4)[-1].source == SOURCE_OVERRIDE
