"""Hostile input on the real firmware's UART, at the line's full rate, in the rig.

bench/bench_firmware_rig.py runs the same fuzz for 10^5 frames; this test runs fewer to stay
quick, with the same checks: no reset, no overrun in the USART, every frame counted once and
for the reason the spec gives, and a fresh handshake working afterwards.
"""

from __future__ import annotations

import pytest

from trackd.mcu import wire as p
from trackd.sim.mcu.firmware import pwm_duty
from trackd.sim.mcu.rig_fuzz import run_fuzz

from .rig_helpers import open_session, rig_binary  # noqa: F401  (fixture)

pytestmark = pytest.mark.timeout(240)

#: The RAM budget of firmware/Makefile keeps this much for the stack.
STACK_RESERVE = 384


# In session (Hellos in the input too) the firmware answers while the flood goes on; out of
# session it only listens. Either way it must count every frame exactly as the spec does.
@pytest.mark.parametrize(("seed", "sessions", "imu"), [(1, True, "mpu6050"), (2, False, "mpu6050"), (3, True, "bno055")])
def test_fuzzed_uart_counts_every_frame_and_leaves_the_firmware_working(request, rig_binary, seed, sessions, imu):  # noqa: F811
    elf = request.getfixturevalue("firmware_elf" if imu == "mpu6050" else "firmware_elf_bno055")
    fw = open_session(elf, rig=rig_binary, step_us=2000)
    try:
        if sessions:
            assert fw.handshake().result == p.HELLO_ACCEPTED
        result = run_fuzz(fw.bridge, frames=2500, seed=seed, hellos=sessions)
        print(f"fuzz seed {seed}: {result.frames} frames, {result.bytes} bytes in {result.emulated_s:.2f} s emulated; "
              f"firmware {result.got}")
        assert result.frames >= 2500
        assert (result.resets, result.wdt_resets, result.soft_resets) == (0, 0, 0), "the chip reset"
        assert result.uart_dropped == 0 and result.got["uart_overruns"] == 0, "the USART itself overran"
        # No byte lost anywhere (the firmware never lets its main loop stall long enough for the
        # 64-byte RX ring to fill), and every frame counted once, for the reason the spec gives.
        assert result.got["bytes_dropped"] == 0, f"the RX ring lost {result.got['bytes_dropped']} bytes"
        assert result.counted == result.frames, (result.counted, result.frames)
        assert not result.mismatches(), result.mismatches()
        # Not stuck: the session the fuzz left (if any) times out, a new one drives the tracks.
        fw.run(1.1)
        assert fw.handshake().result == p.HELLO_ACCEPTED
        fw.send(p.MotorCommand(-700, 700))
        fw.run(0.01)
        assert fw.bridge.pins.motor_duty() == (pwm_duty(-700), pwm_duty(700))
        assert fw.stats()["wdt_resets"] == 0
        stack = fw.bridge.stack_high_water()
        deepest = 0x8FF + 1 - fw.bridge.pins.sp_min
        print(f"stack high-water mark after the fuzz: {stack} bytes painted, {deepest} bytes by the deepest SP")
        assert 0 < stack < STACK_RESERVE
        assert abs(stack - deepest) <= 2
    finally:
        fw.bridge.close()
