"""The tick's shared halves: the policy call and the command gate."""

from trackd.core.actuation import Actuation
from trackd.core.tick import CommandGate, call_policy


class Recording:
    def __init__(self):
        self.sent = []

    def send_motors(self, v_left, v_right):
        self.sent.append(("motors", v_left, v_right))

    def send_arm(self, index):
        self.sent.append(("arm", index))

    def stop_now(self):
        self.sent.append(("stop",))

    def release_stop(self):
        self.sent.append(("release",))


DRIVE = Actuation(1, 1, 0, False)
STOP = Actuation(0, 0, None, True)


def test_a_stop_is_sent_once_then_held_with_no_motor_command_until_driving_again():
    out = Recording()
    gate = CommandGate(out)
    for act in (DRIVE, STOP, STOP, STOP, DRIVE, DRIVE):
        gate.apply(act)
    assert out.sent == [
        ("motors", 1.0, 1.0), ("arm", 0),
        ("stop",),
        ("release",), ("motors", 1.0, 1.0), ("arm", 0),
        ("motors", 1.0, 1.0), ("arm", 0),
    ]


def test_a_hold_between_ticks_is_not_repeated_by_the_next_stopped_tick():
    out = Recording()
    gate = CommandGate(out)
    gate.apply(DRIVE)
    gate.hold()  # an e-stop as it arrives
    gate.apply(STOP)  # the tick that follows decides the same
    assert out.sent[2:] == [("stop",)] and gate.holding


class Raising:
    def step(self, observation):
        raise ZeroDivisionError("bad weights")


class Slow:
    def step(self, observation):
        return 7


def test_call_policy_captures_the_exception_and_times_the_call():
    times = iter([1.0, 1.025])
    call = call_policy(Raising(), None, lambda: next(times))
    assert isinstance(call.error, ZeroDivisionError) and call.proposed is None
    assert abs(call.latency_ms - 25.0) < 1e-9
    assert call_policy(Slow(), None, None).latency_ms == 0.0  # lockstep: no clock, deterministic
