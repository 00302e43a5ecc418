"""Interoperability: trackd's host link against an MCU written in C from docs/protocol.md alone."""

from __future__ import annotations

import asyncio
import shutil
import subprocess
from pathlib import Path

import pytest

from trackd.interfaces import LinkState
from trackd.mcu import wire as p
from trackd_plugins.serial_link import SerialLink, SerialOptions

from .test_pty_link import RecordingSink, until

SOURCE = Path(__file__).parent / "peer" / "mcu_peer.c"
pytestmark = pytest.mark.timeout(60)


@pytest.fixture(scope="module")
def peer_binary(tmp_path_factory) -> Path:
    cc = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if cc is None:
        pytest.skip("no C compiler to build the spec-only peer")
    binary = tmp_path_factory.mktemp("peer") / "mcu_peer"
    subprocess.run([cc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-O1", "-o", str(binary), str(SOURCE)], check=True)
    return binary


def test_host_link_interoperates_with_the_spec_only_c_peer(peer_binary):
    proc = subprocess.Popen([str(peer_binary)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/")

        async def main():
            link = SerialLink(SerialOptions(device=path))
            sink = RecordingSink()
            task = asyncio.create_task(link.run(sink))
            try:
                await until(lambda: link.state is LinkState.UP and len(sink.imu) >= 3 and len(sink.sonar) >= 2)
                assert link.session.mcu["firmware_id"] == "c-peer 1"
                assert (sink.imu[-1].yaw_deg, sink.imu[-1].pitch_deg, sink.imu[-1].roll_deg) == (-12.34, 1.0, 0.0)
                assert sink.sonar[-1].distance_cm == pytest.approx(45.6)
                for _ in range(5):
                    link.send_motors(0.5, 0.5)
                    link.send_arm(1)
                    await asyncio.sleep(0.05)
                assert await link.safe_stop(5.0)
                await until(lambda: link.session.mcu.get("state") == "safe-stopped")
                # A held stop: the stop commands a daemon sends each tick do not resume the peer.
                link.stop_now()
                for _ in range(10):
                    link.send_motors(0.0, 0.0)
                    await asyncio.sleep(0.1)
                assert link.session.mcu.get("state") == "safe-stopped" and link.health() == []
                link.release_stop()
                link.send_motors(0.2, 0.2)
                await until(lambda: link.session.mcu.get("state") == "running")
                # No more commands: the peer's dead-man stops it, says so at once, and health shows it.
                await until(lambda: link.session.mcu.get("state") == "dead-man-stopped")
                assert any("dead-man" in r for r in link.health())
                assert link.counters()["mcu_faults"] >= 1
                # A frame meant for the host, sent to the peer: discarded and counted.
                errors = link.session.mcu["rx_errors"]
                link._write(p.FrameEncoder().encode(p.ImuReport(1, 2, 3, 4)))
                await until(lambda: link.session.mcu["rx_errors"] == errors + 1)
                assert link.counters()["crc_errors"] == 0 and link.counters()["malformed"] == 0
            finally:
                task.cancel()
                await asyncio.gather(task, return_exceptions=True)

        asyncio.run(main())
    finally:
        proc.stdin.close()
        proc.wait(10)
