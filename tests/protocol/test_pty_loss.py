"""A device that vanishes or is taken: what the operator sees, on a real pseudo-terminal.

A loss must be one "device lost" report from the link, with no traceback from the transport or
the event loop; a second opener of the same device must get one "device busy" line at once
instead of sharing (and stealing) the MCU's bytes.
"""

from __future__ import annotations

import asyncio
import logging
import os
import subprocess
import sys
import textwrap

import pytest

from tests.protocol.test_pty_link import RecordingSink, until
from trackd.interfaces import LinkState
from trackd.sim.mcu.sim import SimulatedMcu
from trackd.sim.mcu.world import StationaryWorld
from trackd_plugins.serial_link import SerialLink, SerialOptions

pytestmark = pytest.mark.timeout(60)


def _losses(sink: RecordingSink) -> list[str]:
    return [r for s, r in sink.states if s is LinkState.DOWN and r.startswith(("device lost", "device closed"))]


def _run(tmp_path, scenario) -> list[dict]:
    """Runs ``scenario(mcu, link, sink)``; returns what reached the loop's exception handler."""
    handled: list[dict] = []

    async def main() -> None:
        asyncio.get_running_loop().set_exception_handler(lambda loop, context: handled.append(context))
        # Through a symlink that goes with the pty: a vanished device stays vanished, even while other
        # processes on the machine open ptys and reuse its /dev/pts number.
        mcu = SimulatedMcu(StationaryWorld(), link_path=str(tmp_path / "mcu"))
        link = SerialLink(SerialOptions(device=mcu.open(), reconnect_initial_s=0.05, reconnect_max_s=0.2))
        sink = RecordingSink()
        tasks = [asyncio.create_task(mcu.serve()), asyncio.create_task(link.run(sink))]
        try:
            await scenario(mcu, link, sink)
        finally:
            await link.close()
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            mcu.close()

    asyncio.run(main())
    return handled


def _tracebacks(caplog) -> list[str]:
    return [f"{r.name}: {r.getMessage()}" for r in caplog.records if r.exc_info or "Traceback" in r.getMessage()]


@pytest.mark.parametrize("write_into_the_loss", [False, True], ids=["idle", "writing"])
def test_a_closed_pty_is_one_device_lost_report_and_no_traceback(tmp_path, caplog, write_into_the_loss):
    caplog.set_level(logging.DEBUG)

    async def scenario(mcu, link, sink):
        await until(lambda: link.state is LinkState.UP)
        mcu.disconnect(30.0)  # the pty master closes and stays away: nothing comes back to mask a repeat
        if write_into_the_loss:
            # Before the loop has seen the hang-up: the write itself is what fails.
            link.send_motors(0.2, 0.2)
        await until(lambda: link.counters()["device_losses"] >= 1)
        await until(lambda: link.counters()["open_failures"] >= 2)  # settled into retrying the open

    handled = _run(tmp_path, scenario)
    assert handled == []
    assert _tracebacks(caplog) == []


def test_the_loss_is_reported_once_by_the_link(tmp_path, caplog):
    caplog.set_level(logging.DEBUG)
    seen: dict[str, list[str]] = {}

    async def scenario(mcu, link, sink):
        await until(lambda: link.state is LinkState.UP)
        mcu.disconnect(30.0)
        link.send_motors(0.2, 0.2)
        await until(lambda: link.counters()["open_failures"] >= 2)
        seen["losses"] = _losses(sink)
        seen["counted"] = [link.counters()["device_losses"]]

    assert _run(tmp_path, scenario) == []
    assert len(seen["losses"]) == 1, seen["losses"]
    assert seen["losses"][0].startswith("device lost") and "\n" not in seen["losses"][0]
    assert seen["counted"] == [1]


def test_a_second_opener_of_the_device_is_refused_at_once_with_one_line(tmp_path):
    async def scenario(mcu, link, sink):
        await until(lambda: link.state is LinkState.UP and len(sink.imu) >= 2)
        other = SerialLink(SerialOptions(device=link.options.device, reconnect_initial_s=0.05, reconnect_max_s=0.05))
        other_sink = RecordingSink()
        task = asyncio.create_task(other.run(other_sink))
        try:
            await until(lambda: other.counters()["open_failures"] >= 1, 2.0)
            reason = other_sink.states[-1][1]
            assert other.state is LinkState.DOWN and reason.startswith("device busy")
            assert link.options.device in reason and "\n" not in reason
            # The first link keeps the MCU to itself: its samples go on, it never saw a loss.
            before = len(sink.imu)
            await until(lambda: len(sink.imu) >= before + 3)
            assert link.state is LinkState.UP and link.counters()["device_losses"] == 0
            assert other.counters()["handshakes"] == 0
        finally:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
        # Once the holder lets go, the device is free again.
        await link.close()
        third = SerialLink(SerialOptions(device=link.options.device))
        third_task = asyncio.create_task(third.run(RecordingSink()))
        try:
            await until(lambda: third.state is LinkState.UP)
        finally:
            await third.close()
            third_task.cancel()
            await asyncio.gather(third_task, return_exceptions=True)

    assert _run(tmp_path, scenario) == []


def test_another_process_holding_the_device_is_refused_too(tmp_path):
    """The lock is the kernel's (flock), so it holds across processes, not only within one."""

    async def scenario(mcu, link, sink):
        await until(lambda: link.state is LinkState.UP)
        probe = textwrap.dedent(f"""
            import asyncio
            from trackd_plugins.serial_link import SerialLink, SerialOptions
            class Sink:
                def on_imu(self, s): pass
                def on_sonar(self, s): pass
                def on_link_state(self, state, reason): print(state.value, reason, flush=True)
            async def main():
                link = SerialLink(SerialOptions(device={link.options.device!r}))
                task = asyncio.create_task(link.run(Sink()))
                for _ in range(300):  # a link that opened would never fail: give up after 3 s
                    if link.counters()["open_failures"]:
                        break
                    await asyncio.sleep(0.01)
                task.cancel()
            asyncio.run(main())
        """)
        proc = await asyncio.create_subprocess_exec(sys.executable, "-c", probe, stdout=subprocess.PIPE,
                                                    stderr=subprocess.PIPE, env={**os.environ})
        out, err = await asyncio.wait_for(proc.communicate(), 30)
        lines = out.decode().splitlines()
        assert any(line.startswith("down device busy") for line in lines), (lines, err.decode())
        assert "Traceback" not in err.decode()
        assert link.state is LinkState.UP

    assert _run(tmp_path, scenario) == []


async def test_a_closed_mcu_never_opens_its_pty_again_even_when_its_folder_is_gone(tmp_path):
    # A start that fails closes the simulated MCU and removes its link's folder while its serve
    # task may still be stepping: it must stop, not recreate the symlink into a missing folder.
    folder = tmp_path / "link"
    folder.mkdir()
    mcu = SimulatedMcu(StationaryWorld(), link_path=str(folder / "mcu"))
    task = asyncio.create_task(mcu.serve())
    await asyncio.sleep(0.05)
    assert os.path.islink(folder / "mcu")
    mcu.close()
    (folder / "mcu").unlink(missing_ok=True)  # close() may have removed it already
    folder.rmdir()
    await asyncio.wait_for(task, 2)  # ends by itself, with no exception
    assert not folder.exists() and mcu.counters["connects"] == 1
