"""The daemon's shutdown puts one SafeStop on the wire to the simulated MCU, and has it acknowledged."""

import asyncio

import pytest

from trackd.mcu import wire as p
from trackd.mcu.session import SAFE_STOP_RESEND_S
from trackd.runtime.daemon import Daemon

from .test_sim_mcu import sim_config, wait_for

pytestmark = pytest.mark.timeout(60)


def record_safe_stops(link, clock):
    """(host time, token) of each SafeStop the link hands its port, and (MCU time, token) of each the MCU reads."""
    written, read = [], []
    write = link._write

    def writing(data: bytes) -> None:
        written.extend((clock(), m.token) for _, m in p.MessageStream().feed(data) if isinstance(m, p.SafeStop))
        write(data)

    link._write = writing
    firmware = link.mcu.firmware
    on_command = firmware._on_command

    def reading(message, now):
        if isinstance(message, p.SafeStop):
            read.append((now, message.token))
        on_command(message, now)

    firmware._on_command = reading
    return written, read


async def test_shutdown_sends_one_safe_stop_and_has_it_acknowledged(tmp_path, host, fake):
    daemon = Daemon(sim_config(tmp_path), host, install_signals=False)
    task = asyncio.create_task(daemon.run())
    try:
        await wait_for(lambda: daemon.ready.is_set())
        world = daemon.parts.link.mcu.world  # the simulated MCU's world
        await wait_for(lambda: world.motors == (1.0, 1.0))  # driving: no SafeStop before the shutdown
        link = daemon.parts.link
        written, read = record_safe_stops(link, link._clock)
    finally:
        daemon.request_stop("test")
        result = await asyncio.wait_for(task, 15)
    assert result.safe_stop_acked is True and world.motors == (0.0, 0.0)
    # One stop, one token; a later frame is only that stop's repeat, never a second one at once.
    assert written and len({token for _, token in written}) == 1, written
    assert read and {token for _, token in read} == {written[0][1]}
    gaps = [b - a for (a, _), (b, _) in zip(written, written[1:], strict=False)]
    assert all(gap >= SAFE_STOP_RESEND_S - 0.001 for gap in gaps), gaps


async def test_shutdown_during_an_estop_keeps_the_estops_stop_and_waits_for_a_fresh_acknowledgement(tmp_path, host, fake):
    daemon = Daemon(sim_config(tmp_path), host, install_signals=False)
    task = asyncio.create_task(daemon.run())
    try:
        await wait_for(lambda: daemon.ready.is_set())
        world = daemon.parts.link.mcu.world  # the simulated MCU's world
        await wait_for(lambda: world.motors == (1.0, 1.0))
        daemon.control.estop("operator")
        session = daemon.parts.link.session
        await wait_for(lambda: session.counters["safe_stops_acked"] == 1)
        written, read = record_safe_stops(daemon.parts.link, daemon.parts.link._clock)
        held = session._hold
    finally:
        daemon.request_stop("test")
        result = await asyncio.wait_for(task, 15)
    assert result.safe_stop_acked is True and world.motors == (0.0, 0.0)
    # The shutdown repeats the e-stop's SafeStop (its answer must be this one's) and adds no other.
    assert written and {token for _, token in written} == {held}, written
    assert read and {token for _, token in read} == {held} and session._hold == held
