"""The ``keyboard`` teleop: key bytes replayed through the mapping, and a real pseudo-terminal."""

from __future__ import annotations

import asyncio
import os

from trackd.config import Config
from trackd.interfaces import PluginContext
from trackd.model.actions import IDLE_ID, PrimitiveTable, action_id
from trackd_plugins.keyboard import ENGAGED, RELEASED, KeyboardOptions, KeyState, key_map, make_keyboard


def test_not_engaged_means_no_dead_man() -> None:
    keys = KeyState()
    keys.feed(0.0, b"w")
    command = keys.command(0.1)
    assert command.action == action_id(0, 0, 1) and not command.deadman


def test_enter_engages_and_motion_lasts_hold_s_after_the_last_repeat() -> None:
    keys = KeyState(hold_s=0.6)
    keys.feed(0.0, b"\r")
    assert keys.command(0.0).deadman and keys.command(0.0).action == IDLE_ID
    for k in range(10):  # auto-repeat at ~30 Hz
        keys.feed(0.5 + k * 0.033, b"q")
    assert keys.command(0.9).action == action_id(0, -1, 1)
    assert keys.command(0.797 + 0.61).action == IDLE_ID  # key let go: stops, still engaged
    assert keys.command(2.0).deadman


def test_arrows_split_across_reads_escape_releases_and_digits_pick_the_arm() -> None:
    keys = KeyState()
    keys.feed(0.0, b"\n1\x1b[")
    keys.feed(0.01, b"D")
    command = keys.command(0.02)
    assert command.deadman and command.action == action_id(1, -1, 0)
    keys.feed(0.1, b"9")  # no such primitive in a table of five: ignored
    keys.feed(0.2, b"\x1b")
    command = keys.command(0.2)
    assert not command.deadman and command.action == action_id(1, -1, 0)


def test_space_latches_estop_and_releases() -> None:
    keys = KeyState()
    keys.feed(0.0, b"\r ")
    command = keys.command(0.1)
    assert command.estop and not command.deadman
    keys.end_of_input()
    assert keys.command(0.2).estop  # still reported after the terminal went away
    assert keys.command(1.0) is None


def test_reads_a_real_terminal_and_restores_it() -> None:
    import termios

    master, slave = os.openpty()
    path = os.ttyname(slave)
    before = termios.tcgetattr(slave)
    source = make_keyboard(KeyboardOptions(tty=path), PluginContext(Config(), PrimitiveTable.default()))
    clock = [0.0]
    source.clock = lambda: clock[0]

    async def scenario() -> tuple[object, object]:
        task = asyncio.ensure_future(source.run())
        for _ in range(100):
            await asyncio.sleep(0.005)
            if source.started:
                break
        assert source.poll(0.0) is not None
        os.write(master, b"\rw")
        for _ in range(100):
            await asyncio.sleep(0.005)
            command = source.poll(0.0)
            if command.deadman and command.action == action_id(0, 0, 1):
                break
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        return command, source.status()

    command, status = asyncio.run(scenario())
    assert command.deadman and command.action == action_id(0, 0, 1)
    assert status["connected"]
    assert termios.tcgetattr(slave)[3] == before[3]  # echo and canonical mode back as they were
    os.close(master)
    os.close(slave)


def test_not_a_terminal_leaves_teleop_released(tmp_path) -> None:
    plain = tmp_path / "not-a-tty"
    plain.write_text("")
    source = make_keyboard(KeyboardOptions(tty=str(plain)), PluginContext(Config(), PrimitiveTable.default()))
    asyncio.run(source.run())
    assert source.poll(0.0) is None


def test_azerty_and_qwertz_put_the_driving_keys_in_the_same_places() -> None:
    azerty = KeyState(layout="azerty")
    azerty.feed(0.0, b"\r")
    for key, (move, steer) in ((b"z", (1, 0)), (b"a", (1, -1)), (b"q", (0, -1)), (b"w", (-1, -1)), (b"x", (-1, 1))):
        azerty.feed(0.1, key)
        assert azerty.command(0.1).action == action_id(0, steer, move), key
    qwerty = KeyState()
    qwerty.feed(0.0, b"\rz")
    assert qwerty.command(0.0).action == action_id(0, -1, -1)  # z is back-left on qwerty, forward on azerty
    qwertz = KeyState(layout="qwertz")
    qwertz.feed(0.0, b"\ry")
    assert qwertz.command(0.0).action == action_id(0, -1, -1)
    qwertz.feed(0.1, b"z")  # not a driving key on qwertz: the last one still holds
    assert qwertz.command(0.1).action == action_id(0, -1, -1)
    qwertz.feed(0.2, b"\x1b[A")  # arrows drive on every layout
    assert qwertz.command(0.2).action == action_id(0, 0, 1)


def test_an_unknown_layout_is_one_config_error_naming_the_key(tmp_path) -> None:
    from trackd.config import check_plugins, load_config
    from trackd.errors import ConfigErrors
    from trackd.plugins import get_host

    path = tmp_path / "t.toml"
    text = open("etc/trackd-sim.toml").read().replace('source = "expert"', 'source = "keyboard"\n[teleop.options]\nlayout = "dvorak"')
    path.write_text(text)
    host = get_host()
    try:
        check_plugins(load_config(path, host), host)
    except ConfigErrors as exc:
        errors = exc.errors
    else:
        raise AssertionError("a dvorak layout was accepted")
    assert [e.key for e in errors] == ["teleop.options.layout"]
    assert "'qwerty', 'azerty', 'qwertz'" in str(errors[0]) and "dvorak" in str(errors[0])
    assert len(str(errors[0]).splitlines()) == 1


def test_space_calls_the_daemons_estop_the_moment_it_is_read() -> None:
    reasons: list[str] = []
    source = make_keyboard(KeyboardOptions(), PluginContext(Config(), PrimitiveTable.default(), estop=reasons.append))
    source.state.feed(0.0, b"\rw")
    assert reasons == []
    source.state.feed(0.05, b" ")
    assert reasons == ["keyboard e-stop (Space)"]  # at once, not at the next tick
    source.started = True
    assert source.poll(0.1).estop  # and reported to the tick as well


def test_a_raising_estop_callback_is_counted_and_the_key_still_reported() -> None:
    def broken(reason: str) -> None:
        raise RuntimeError("daemon bug")

    source = make_keyboard(KeyboardOptions(), PluginContext(Config(), PrimitiveTable.default(), estop=broken))
    source.started = True
    source.state.feed(0.0, b"  ")
    assert source.status()["estop_errors"] == 2
    assert source.poll(0.1).estop


def test_the_operator_sees_each_engage_and_release_and_the_key_map_on_question_mark_or_h() -> None:
    lines: list[str] = []
    keys = KeyState(say=lines.append, help_text="THE MAP")
    keys.feed(0.0, b"\r")
    keys.feed(0.1, b"\r")  # Enter again releases
    keys.feed(0.2, b"\r\x1b")  # Escape releases too
    keys.feed(0.3, b"\x1b")  # already released: nothing to say
    keys.feed(0.4, b"?")
    keys.feed(0.5, b"H")
    assert lines == [ENGAGED, RELEASED, ENGAGED, RELEASED, "THE MAP", RELEASED, "THE MAP", RELEASED]
    assert not keys.command(0.5).deadman  # h is not a driving key on any layout


def test_space_says_the_estop_is_latched_and_that_teleop_is_released() -> None:
    lines: list[str] = []
    keys = KeyState(say=lines.append)
    keys.feed(0.0, b"\r ")
    assert lines == [ENGAGED, "keyboard: e-stop latched (trackctl resume releases it)", RELEASED]


def test_the_key_map_follows_the_layout_and_names_the_arm_primitives() -> None:
    table = PrimitiveTable.default()
    text = key_map("azerty", table.names)
    assert "  a z e    forward-left" in text and "  w s x    back-left" in text
    assert "0-4      arm: 0 middle, 1 back, 2 recover-left, 3 recover-right, 4 deliver" in text
    assert "? or h  this map" in text


def test_the_terminal_shows_the_key_map_at_start_and_the_engaged_state_as_it_changes() -> None:
    master, slave = os.openpty()
    source = make_keyboard(KeyboardOptions(tty=os.ttyname(slave)), PluginContext(Config(), PrimitiveTable.default()))

    def read_until(text: str) -> str:
        seen = b""
        for _ in range(200):
            try:
                seen += os.read(master, 4096)
            except BlockingIOError:
                pass
            if text.encode() in seen:
                break
        return seen.decode(errors="replace")

    async def scenario() -> tuple[str, str]:
        task = asyncio.ensure_future(source.run())
        for _ in range(100):
            await asyncio.sleep(0.005)
            if source.started:
                break
        started = read_until(RELEASED)
        os.write(master, b"\r")
        for _ in range(100):
            await asyncio.sleep(0.005)
            if source.status()["deadman"]:
                break
        engaged = read_until(ENGAGED)
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        return started, engaged

    os.set_blocking(master, False)
    started, engaged = asyncio.run(scenario())
    assert "keyboard teleop (qwerty):" in started and "4 deliver" in started and RELEASED in started
    assert ENGAGED in engaged
    assert source.status()["screen_errors"] == 0
    os.close(master)
    os.close(slave)
