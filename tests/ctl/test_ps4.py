"""The ``ps4`` teleop: evdev event sequences (evtest's capture format) replayed through the mapping."""

from __future__ import annotations

import asyncio
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from trackd.config.settings import parse_options
from trackd.errors import InputError, UnknownNameError
from trackd.model.actions import PrimitiveTable, action_id
from trackd_plugins import ps4
from trackd_plugins.ps4 import EV_ABS, EV_KEY, EV_SYN, SYN_DROPPED, SYN_REPORT, PadMapping, PadState, Ps4Options, Ps4Teleop

RECORDINGS = Path(__file__).parent / "recordings"
EVENT = re.compile(r"Event: time (?P<t>[\d.]+), type (?P<type>\d+) \(\w+\), code (?P<code>\d+) \(\w+\), value (?P<value>-?\d+)")
SYN = re.compile(r"Event: time (?P<t>[\d.]+), [-+]+ (?P<name>SYN_REPORT|SYN_DROPPED) [-+]+")
DIRECTIVE = re.compile(r"# (?P<name>UNPLUG|PLUG) (?P<t>[\d.]+)")

FORWARD = action_id(0, 0, 1)
FORWARD_LEFT = action_id(0, -1, 1)
BACK_ARM_FORWARD = action_id(1, 0, 1)
STOP = action_id(0, 0, 0)


@dataclass(frozen=True)
class Step:
    t: float
    kind: str  # "event", "plug", "unplug"
    event: tuple[int, int, int] = (0, 0, 0)


def load(name: str) -> list[Step]:
    steps = []
    for line in (RECORDINGS / name).read_text().splitlines():
        if m := EVENT.match(line):
            steps.append(Step(float(m["t"]), "event", (int(m["type"]), int(m["code"]), int(m["value"]))))
        elif m := SYN.match(line):
            steps.append(Step(float(m["t"]), "event", (EV_SYN, SYN_REPORT if m["name"] == "SYN_REPORT" else SYN_DROPPED, 0)))
        elif m := DIRECTIVE.match(line):
            steps.append(Step(float(m["t"]), m["name"].lower()))
    t0 = steps[0].t
    return [Step(round(s.t - t0, 6), s.kind, s.event) for s in steps]


class Replay:
    """Feeds a recording into a PadState as time advances, the way the reader would."""

    def __init__(self, steps: list[Step], mapping: PadMapping | None = None) -> None:
        self.state = PadState(mapping or default_mapping())
        self.state.connect(0.0)
        self.steps: Iterator[Step] = iter(steps)
        self.next: Step | None = next(self.steps, None)

    def at(self, now: float) -> ps4.TeleopCommand | None:
        while self.next is not None and self.next.t <= now:
            step = self.next
            if step.kind == "event":
                self.state.feed(step.t, *step.event)
            elif step.kind == "unplug":
                self.state.disconnect()
            else:
                self.state.connect(step.t)
            self.next = next(self.steps, None)
        return self.state.command(now)


def default_mapping(**options: object) -> PadMapping:
    return PadMapping.from_options(Ps4Options(**options), PrimitiveTable.default())  # type: ignore[arg-type]


def test_drive_steer_arm_and_dead_man_release() -> None:
    replay = Replay(load("drive_and_release.evtest"))
    first = replay.at(0.05)
    assert first is not None and first.deadman and first.action == STOP
    assert replay.at(0.12).action == STOP  # 90 of 0..255 is under the threshold
    assert replay.at(0.2).action == FORWARD
    assert replay.at(0.45).action == FORWARD_LEFT
    assert replay.at(0.75).action == FORWARD
    assert replay.at(0.82).action == BACK_ARM_FORWARD
    held = replay.at(0.9)
    assert held.action == BACK_ARM_FORWARD and held.deadman  # the arm latches after the button's release
    released = replay.at(1.1)
    assert released is not None and not released.deadman  # dead-man up: teleop no longer drives
    assert not released.estop


def test_silence_releases_and_the_next_event_recovers() -> None:
    replay = Replay(load("drive_and_release.evtest"))
    assert replay.at(0.2) is not None
    # The recording is quiet between 0.15 and 0.4: within the 0.5 s window.
    assert replay.at(0.39) is not None
    replay = Replay(load("drive_and_release.evtest"))
    replay.at(1.2)
    assert replay.at(1.69) is not None
    assert replay.at(1.71) is None  # silent for more than 0.5 s
    replay.state.feed(1.8, EV_KEY, ps4.CODES["BTN_TL"], 1)
    replay.state.feed(1.8, EV_SYN, SYN_REPORT, 0)
    assert replay.at(1.8).deadman


def test_motion_sensor_heartbeats_keep_a_still_pad_alive() -> None:
    replay = Replay(load("drive_and_release.evtest"))
    replay.at(0.2)
    for k in range(1, 30):
        replay.state.alive(0.2 + k * 0.1)
    command = replay.state.command(3.0)
    assert command is not None and command.deadman and command.action == FORWARD


def test_unplug_releases_keeps_the_estop_tap_and_replug_recovers() -> None:
    replay = Replay(load("unplug_replug.evtest"))
    driving = replay.at(0.1)
    assert driving.deadman and driving.action == FORWARD and not driving.estop
    # The PS tap lasted 10 ms, between two polls; the cable goes at 0.33.
    after = replay.at(0.4)
    assert after is not None and after.estop and not after.deadman
    assert replay.at(0.4).estop  # a second poll (a status query) does not swallow it
    assert replay.at(0.9) is None  # reported for ESTOP_REPORT_S; now just gone
    assert replay.at(2.0) is None
    back = replay.at(2.55)
    assert back is not None and not back.deadman and back.action == STOP  # nothing carried over
    assert replay.at(2.65).action == action_id(0, 1, 0)  # D-pad right: turn right in place
    assert replay.at(2.75).deadman


def test_syn_dropped_releases_until_the_state_is_read_back() -> None:
    replay = Replay(load("dropped.evtest"))
    assert replay.at(0.05).deadman
    assert replay.at(0.1) is None
    assert replay.state.needs_sync
    replay.state.sync(0.12, keys=[ps4.CODES["BTN_TL"]], axes={ps4.CODES["ABS_Y"]: 255})
    command = replay.state.command(0.13)
    assert command.deadman and command.action == action_id(0, 0, -1)


def test_events_count_only_at_their_syn_report() -> None:
    state = PadState(default_mapping())
    state.connect(0.0)
    state.feed(0.0, EV_KEY, ps4.CODES["BTN_TL"], 1)
    assert not state.command(0.0).deadman
    state.feed(0.0, EV_SYN, SYN_REPORT, 0)
    assert state.command(0.0).deadman


def test_held_arm_buttons_when_latching_is_off() -> None:
    state = PadState(default_mapping(arm_latch=False))
    state.connect(0.0)
    for value in (1, 0):
        state.feed(0.1, EV_KEY, ps4.CODES["BTN_TR"], value)  # R1: deliver
        state.feed(0.1, EV_SYN, SYN_REPORT, 0)
        expected = action_id(4, 0, 0) if value else STOP
        assert state.command(0.1).action == expected


def test_axis_ranges_from_the_device_are_used() -> None:
    state = PadState(default_mapping())
    state.connect(0.0, {ps4.CODES["ABS_Y"]: (-32768, 32767)})
    state.feed(0.0, EV_ABS, ps4.CODES["ABS_Y"], -30000)
    state.feed(0.0, EV_SYN, SYN_REPORT, 0)
    assert state.command(0.0).action == FORWARD


def test_a_custom_mapping_by_kernel_names() -> None:
    mapping = default_mapping(deadman="BTN_TR2", move_axis="ABS_RY", estop=["circle", "BTN_START"], arm={"BTN_SOUTH": "deliver"})
    assert mapping.deadman == ps4.CODES["BTN_TR2"] and mapping.move_axis == ps4.CODES["ABS_RY"]
    assert mapping.estop == {ps4.CODES["BTN_EAST"], ps4.CODES["BTN_START"]}
    assert dict(mapping.arm) == {ps4.CODES["BTN_SOUTH"]: 4}


def test_mapping_errors_name_the_option_and_list_what_is_known() -> None:
    with pytest.raises(InputError, match=r"teleop.options.deadman: unknown button or axis 'L9'.*cross"):
        default_mapping(deadman="L9")
    with pytest.raises(UnknownNameError, match="recover-left"):
        default_mapping(arm={"cross": "cartwheel"})


def test_options_from_config_are_validated() -> None:
    options = parse_options(Ps4Options, {"name": "8BitDo", "silence_s": 0.3}, "teleop.options")
    assert options.name == "8BitDo" and options.silence_s == 0.3
    with pytest.raises(InputError, match="silence_s"):
        parse_options(Ps4Options, {"silence_s": -1}, "teleop.options")


def test_the_plugin_registers_ps4_with_its_options() -> None:
    from trackd.plugins import get_host

    entry = get_host().teleops().get("ps4")
    assert entry.options is Ps4Options


# -- the reader, with a stand-in for python-evdev's devices -----------------------------------


class FakeEvent:
    def __init__(self, type_: int, code: int, value: int) -> None:
        self.type, self.code, self.value = type_, code, value


class FakePad:
    path = "/dev/input/event7"
    name = "Wireless Controller"

    def __init__(self, events: list[tuple[int, int, int]], then_unplug: bool) -> None:
        self.events = events
        self.then_unplug = then_unplug
        self.closed = False

    def capabilities(self) -> dict:
        return {}

    def active_keys(self) -> list[int]:
        return []

    async def async_read_loop(self):
        for e in self.events:
            await asyncio.sleep(0)
            yield FakeEvent(*e)
        if self.then_unplug:
            raise OSError(19, "No such device")
        await asyncio.Event().wait()

    def close(self) -> None:
        self.closed = True


def test_reader_survives_unplug_and_reopens_the_pad(monkeypatch: pytest.MonkeyPatch) -> None:
    hold = [(EV_KEY, ps4.CODES["BTN_TL"], 1), (EV_SYN, SYN_REPORT, 0)]
    pads = [FakePad(hold, then_unplug=True), None, FakePad(hold, then_unplug=False)]
    opened: list[FakePad] = []

    def find(options: Ps4Options):
        pad = pads.pop(0) if pads else None
        if pad is None:
            raise FileNotFoundError("no input device")
        opened.append(pad)
        return pad, None

    monkeypatch.setattr(ps4, "find_devices", find)
    clock = [0.0]
    teleop = Ps4Teleop(Ps4Options(reconnect_s=0.001), default_mapping(), clock=lambda: clock[0])

    async def scenario() -> list[object]:
        seen = []
        task = asyncio.ensure_future(teleop.run())
        for _ in range(200):
            await asyncio.sleep(0.001)
            seen.append(teleop.poll(clock[0]))
            if teleop.reconnects == 2 and teleop.state.connected and seen[-1] is not None and seen[-1].deadman:
                break
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        return seen

    seen = asyncio.run(scenario())
    assert None in seen  # released while unplugged
    assert seen[-1].deadman and teleop.reconnects == 2
    assert opened[0].closed and opened[1].closed
    assert teleop.status()["connected"] is False  # the cancelled reader let go


class FakeInputDevice:
    def __init__(self, path: str, name: str, uniq: str = "", phys: str = "") -> None:
        self.path, self.name, self.uniq, self.phys = path, name, uniq, phys
        self.closed = False

    def close(self) -> None:
        self.closed = True


def fake_evdev(monkeypatch: pytest.MonkeyPatch, devices: list[FakeInputDevice]) -> None:
    import evdev

    by_path = {d.path: d for d in devices}
    monkeypatch.setattr(evdev, "list_devices", lambda: list(by_path))
    monkeypatch.setattr(evdev, "InputDevice", lambda path: by_path[path])


def test_find_the_pad_by_name_with_its_own_motion_sensors(monkeypatch: pytest.MonkeyPatch) -> None:
    other_motion = FakeInputDevice("/dev/input/event1", "Wireless Controller Motion Sensors", "aa:bb", "usb-1/input0")
    pad = FakeInputDevice("/dev/input/event3", "Sony Interactive Entertainment Wireless Controller", "cc:dd", "usb-2/input0")
    touchpad = FakeInputDevice("/dev/input/event4", "Sony Interactive Entertainment Wireless Controller Touchpad", "cc:dd", "usb-2/input0")
    motion = FakeInputDevice("/dev/input/event5", "Sony Interactive Entertainment Wireless Controller Motion Sensors", "cc:dd", "usb-2/input0")
    keyboard = FakeInputDevice("/dev/input/event0", "AT Translated Set 2 keyboard")
    fake_evdev(monkeypatch, [other_motion, pad, touchpad, motion, keyboard])
    found, heartbeat = ps4.find_devices(Ps4Options())
    assert found is pad and heartbeat is motion
    assert other_motion.closed and touchpad.closed and keyboard.closed and not pad.closed


def test_find_the_pad_by_path_and_report_an_absent_one(monkeypatch: pytest.MonkeyPatch) -> None:
    pad = FakeInputDevice("/dev/input/event9", "8BitDo Pro 2")
    fake_evdev(monkeypatch, [pad])
    assert ps4.find_devices(Ps4Options(device="/dev/input/event9")) == (pad, None)
    with pytest.raises(FileNotFoundError, match="Wireless Controller"):
        ps4.find_devices(Ps4Options())
    assert pad.closed


def test_the_reader_takes_axis_ranges_and_state_from_the_device() -> None:
    import evdev

    class RangedPad(FakePad):
        def capabilities(self) -> dict:
            return {evdev.ecodes.EV_ABS: [(ps4.CODES["ABS_Y"], evdev.AbsInfo(-32768, -32768, 32767, 0, 0, 0))]}

        def absinfo(self, code: int):
            return evdev.AbsInfo(-32768, -32768, 32767, 0, 0, 0)

        def active_keys(self) -> list[int]:
            return [ps4.CODES["BTN_TL"]]  # the dead-man already held when the pad appears

    teleop = Ps4Teleop(Ps4Options(), default_mapping(), clock=lambda: 0.0)

    async def scenario() -> object:
        task = asyncio.ensure_future(teleop._serve(RangedPad([], then_unplug=False), None))
        await asyncio.sleep(0.01)
        command = teleop.poll(0.0)
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        return command

    command = asyncio.run(scenario())
    assert command.deadman and command.action == FORWARD  # stick fully up on a ±32767 axis


def test_the_factory_needs_evdev_and_says_how_to_get_it(monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    from trackd.config import Config
    from trackd.errors import TrackdError
    from trackd.interfaces import PluginContext

    context = PluginContext(Config(), PrimitiveTable.default())
    assert isinstance(ps4.make_ps4(None, context), Ps4Teleop)
    monkeypatch.setitem(sys.modules, "evdev", None)
    with pytest.raises(TrackdError, match=r"trackd\[ps4\]"):
        ps4.make_ps4(None, context)


# -- the e-stop as it arrives ------------------------------------------------------------------


def test_the_estop_press_calls_the_daemon_at_once_before_its_frame_ends() -> None:
    calls: list[float] = []
    replay = Replay(load("unplug_replug.evtest"))
    replay.state.on_estop = lambda: calls.append(replay.next.t if replay.next else -1.0)
    replay.at(0.305)
    assert calls == []  # driving: nothing yet
    replay.at(0.31)  # the BTN_MODE press is read; its SYN_REPORT is the next step
    assert len(calls) == 1
    replay.at(3.0)  # the release, the unplug, the replug: no second e-stop
    assert len(calls) == 1


def test_an_estop_held_while_events_were_dropped_is_caught_at_the_read_back() -> None:
    calls: list[str] = []
    state = PadState(default_mapping(), on_estop=lambda: calls.append("estop"))
    state.connect(0.0)
    state.feed(0.1, EV_SYN, SYN_DROPPED, 0)
    state.sync(0.2, [ps4.CODES["BTN_MODE"]], {})
    assert calls == ["estop"]
    state.sync(0.3, [ps4.CODES["BTN_MODE"]], {})  # still held: not a new press
    assert calls == ["estop"]


def test_the_reader_calls_the_contexts_estop_as_the_event_is_read(monkeypatch: pytest.MonkeyPatch) -> None:
    press = [(EV_KEY, ps4.CODES["BTN_MODE"], 1), (EV_SYN, SYN_REPORT, 0)]
    monkeypatch.setattr(ps4, "find_devices", lambda options: (FakePad(press, then_unplug=False), None))
    reasons: list[str] = []
    teleop = Ps4Teleop(Ps4Options(), default_mapping(), clock=lambda: 0.0, estop=reasons.append)

    async def scenario() -> tuple[list[str], object]:
        task = asyncio.ensure_future(teleop.run())
        for _ in range(100):
            await asyncio.sleep(0)
            if reasons:
                break
        at_press = list(reasons), teleop.poll(0.0)  # the frame's SYN_REPORT has not been read yet
        for _ in range(100):
            await asyncio.sleep(0)
        command = teleop.poll(0.1)
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        return at_press, command

    (at_press, before_syn), command = asyncio.run(scenario())
    assert at_press == ["ps4 e-stop button"] and not (before_syn and before_syn.estop)
    assert command is not None and command.estop  # and reported to the tick too, as a backstop
    assert reasons == ["ps4 e-stop button"]


def test_an_estop_callback_that_raises_is_logged_once_and_the_press_still_reported(caplog: pytest.LogCaptureFixture) -> None:
    def broken(reason: str) -> None:
        raise RuntimeError("daemon bug")

    teleop = Ps4Teleop(Ps4Options(), default_mapping(), clock=lambda: 0.0, estop=broken)
    teleop.state.connect(0.0)
    for t in (0.1, 0.3):
        teleop.state.feed(t, EV_KEY, ps4.CODES["BTN_MODE"], 1)
        teleop.state.feed(t, EV_SYN, SYN_REPORT, 0)
        teleop.state.feed(t, EV_KEY, ps4.CODES["BTN_MODE"], 0)
        teleop.state.feed(t, EV_SYN, SYN_REPORT, 0)
    assert teleop.status()["estop_errors"] == 2
    assert teleop.poll(0.35).estop


def test_the_factory_passes_the_contexts_estop(monkeypatch: pytest.MonkeyPatch) -> None:
    import sys
    import types

    from trackd.config import Config
    from trackd.interfaces import PluginContext

    monkeypatch.setitem(sys.modules, "evdev", types.ModuleType("evdev"))
    reasons: list[str] = []
    teleop = ps4.make_ps4(None, PluginContext(Config(), PrimitiveTable.default(), estop=reasons.append))
    teleop.state.feed(0.0, EV_KEY, ps4.CODES["BTN_MODE"], 1)
    assert reasons == ["ps4 e-stop button"]


# -- marks: a span of the demo, from the pad ---------------------------------------------------


def _press(state: PadState, t: float, button: str, value: int = 1) -> None:
    state.feed(t, EV_KEY, ps4.CODES[button], value)
    state.feed(t, EV_SYN, SYN_REPORT, 0)


def test_share_marks_a_spans_start_and_options_its_end_once_per_press() -> None:
    labels: list[str] = []
    state = PadState(default_mapping(), on_mark=labels.append)
    state.connect(0.0)
    _press(state, 0.1, "BTN_SELECT")
    _press(state, 0.2, "BTN_SELECT", 2)  # the kernel's autorepeat of a held button: not a new press
    _press(state, 0.3, "BTN_SELECT", 0)
    _press(state, 1.0, "BTN_START")
    _press(state, 1.1, "BTN_START", 0)
    assert labels == ["start", "end"]
    assert state.command(1.2) == ps4.TeleopCommand(STOP, deadman=False, estop=False)  # marking drives nothing


def test_a_mark_pressed_while_events_were_lost_is_caught_at_the_read_back_and_a_held_one_is_not_repeated() -> None:
    labels: list[str] = []
    state = PadState(default_mapping(), on_mark=labels.append)
    state.connect(0.0)
    state.feed(0.1, EV_SYN, SYN_DROPPED, 0)
    state.sync(0.2, [ps4.CODES["BTN_SELECT"]], {})
    state.sync(0.3, [ps4.CODES["BTN_SELECT"]], {})
    assert labels == ["start"]


def test_mark_buttons_and_labels_come_from_the_options_and_a_bad_label_is_one_line() -> None:
    labels: list[str] = []
    state = PadState(default_mapping(marks={"R2": "oversteer"}), on_mark=labels.append)
    state.connect(0.0)
    _press(state, 0.1, "BTN_SELECT")
    _press(state, 0.2, "BTN_TR2")
    assert labels == ["oversteer"]
    with pytest.raises(InputError, match=r"^teleop.options.marks.share: a mark label is 1 to 200 printable characters, got ''$"):
        default_mapping(marks={"share": ""})
    with pytest.raises(InputError, match=r"^teleop.options.marks.nope: unknown button or axis 'nope'; known: "):
        default_mapping(marks={"nope": "x"})


def test_a_press_writes_the_record_trackctl_mark_writes_into_the_runs_log(tmp_path: Path) -> None:
    from trackd.config import Config
    from trackd.log.header import make_header
    from trackd.log.summary import summarise
    from trackd.log.writer import LogWriter
    from trackd.model.records import Event

    path = tmp_path / "demo.tdlog"
    with LogWriter(path, make_header(Config())) as writer:
        writer.write(Event(10.0, "mode-set", "mobility"))
        teleop = Ps4Teleop(Ps4Options(), default_mapping(), clock=lambda: 12.5, emit=writer.write)
        teleop.state.connect(0.0)
        _press(teleop.state, 0.1, "BTN_SELECT")
    assert teleop.status()["marks"] == 1
    assert summarise(path).marks == [(2.5, "start")]  # what `trackd log info` lists and `learn edit @start` finds


def test_a_failing_mark_is_logged_once_counted_and_driving_goes_on(capsys: pytest.CaptureFixture[str]) -> None:
    def broken(event: object) -> None:
        raise OSError("sink gone")

    teleop = Ps4Teleop(Ps4Options(), default_mapping(), clock=lambda: 0.0, emit=broken)
    teleop.state.connect(0.0)
    for t in (0.1, 0.3):
        _press(teleop.state, t, "BTN_SELECT")
        _press(teleop.state, t, "BTN_SELECT", 0)
    assert teleop.status()["mark_errors"] == 2
    logged = [line for line in capsys.readouterr().err.splitlines() if "could not be logged" in line]
    assert len(logged) == 1 and "Traceback" in logged[0]
    assert teleop.poll(0.35) is not None
