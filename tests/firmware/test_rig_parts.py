"""The board's parts as the rig emulates them, seen through the real firmware's reports.

The world says what the sensors would measure and the firmware reports it back over the link:
the HC-SR04's echo, the BNO055's fused attitude, the PCA9685's servo pulses back into the
world's arm, and each part's silence as the fault the protocol names for it.
"""

from __future__ import annotations

import math
import os
import stat

import pytest

from trackd.errors import InputError
from trackd.mcu import wire as p
from trackd.sim.mcu.rig import Rig
from trackd.sim.mcu.rig_world import ArmDecoder, euler_registers
from trackd.sim.mcu.world import StationaryWorld

from .rig_helpers import open_session, rig_binary  # noqa: F401  (fixture)

pytestmark = pytest.mark.timeout(120)


def session(elf, rig, world):
    fw = open_session(elf, world, rig=rig)
    assert fw.handshake().result == p.HELLO_ACCEPTED
    return fw


@pytest.mark.parametrize("distance_cm", [2.5, 37.0, 120.0, 399.0])
def test_sonar_reports_the_worlds_distance(firmware_elf, rig_binary, distance_cm):  # noqa: F811
    fw = session(firmware_elf, rig_binary, StationaryWorld(distance_cm=distance_cm))
    try:
        fw.run(0.3)
        reports = [r.message.distance_mm for r in fw.of(p.SonarReport)]
        assert len(reports) >= 4  # 20 Hz
        # Timer1 counts 4 us: 0.7 mm of range.
        assert all(abs(mm - distance_cm * 10) <= 1 for mm in reports), reports
    finally:
        fw.bridge.close()


def test_no_echo_and_a_silent_sonar_are_told_apart(firmware_elf, rig_binary):  # noqa: F811
    world = StationaryWorld(distance_cm=math.nan)
    fw = session(firmware_elf, rig_binary, world)
    try:
        fw.run(0.3)
        assert {r.message.distance_mm for r in fw.of(p.SonarReport)} == {p.NO_ECHO}
        world.sonar_silent = True  # no echo pulse at all: the part does not answer
        since = fw.now
        fw.run(0.8)
        assert not fw.of(p.SonarReport, since + 0.06)
        assert p.FAULT_SONAR in [r.message.code for r in fw.of(p.FaultReport, since)]
    finally:
        fw.bridge.close()


def test_the_bno055_build_reports_the_worlds_attitude(firmware_elf_bno055, rig_binary):  # noqa: F811
    world = StationaryWorld(yaw_deg=-135.5, pitch_deg=12.25, roll_deg=-30.0)
    fw = session(firmware_elf_bno055, rig_binary, world)
    try:
        fw.run(0.3)
        reports = [r.message for r in fw.of(p.ImuReport)]
        assert len(reports) >= 7  # 30 Hz
        # The BNO055 holds 1/16 degree: 6.25 hundredths at most, after rounding.
        for r in reports:
            assert abs(r.yaw - -13550) <= 4 and abs(r.pitch - 1225) <= 4 and abs(r.roll - -3000) <= 4, r
        world.imu_silent = True
        since = fw.now
        fw.run(0.6)
        assert p.FAULT_IMU in [r.message.code for r in fw.of(p.FaultReport, since)]
    finally:
        fw.bridge.close()


def test_euler_registers_follow_the_bno055_conventions():
    heading, reg_1c, reg_1e = euler_registers(90.0, -10.0, 179.0)
    assert heading == 270 * 16  # clockwise from north
    assert (reg_1c, reg_1e) == (-160, 179 * 16)


def test_arm_primitives_reach_the_worlds_arm(firmware_elf, rig_binary):  # noqa: F811
    world = StationaryWorld()
    fw = session(firmware_elf, rig_binary, world)
    try:
        for index in (1, 4, 2, 0):
            fw.send(p.ArmPrimitiveCommand(index))
            start = fw.now
            # Recognised from the trajectory's first steps, long before it ends (1 s or more).
            at = fw.run_until(lambda: world.arm == index, 0.3)
            assert at - start < 0.2, (index, at - start)
            for _ in range(30):
                fw.send(p.ArmPrimitiveCommand(index))
                fw.run(0.1)
            assert world.arm == index
        pulses = fw.bridge.pins.servo_us
        assert all(abs(us - 1500) <= 6 for us in pulses), pulses  # middle: 90 degrees each
    finally:
        fw.bridge.close()


def test_a_dead_servo_driver_is_an_arm_fault(firmware_elf, rig_binary):  # noqa: F811
    world = StationaryWorld(arm_fault=True)
    fw = session(firmware_elf, rig_binary, world)
    try:
        fw.send(p.ArmPrimitiveCommand(1))
        fw.run(0.2)
        assert p.FAULT_ARM in [r.message.code for r in fw.of(p.FaultReport)]
        assert fw.bridge.pins.twi_naks > 0
    finally:
        fw.bridge.close()


def test_arm_decoder_names_the_primitive_from_the_direction_of_motion():
    targets = [(90,) * 6, (90, 165, 30, 60, 90, 90), (170, 150, 20, 90, 90, 90)]
    decoder = ArmDecoder(targets)

    def pulses(pose):
        return [round(500 + j * 2000 / 180) for j in pose]

    assert decoder.feed(pulses(targets[0]), 0.0) == 0
    assert decoder.feed(pulses(targets[0]), 0.2) == 0
    # 3 % of the way from middle to recover-left: already recognised.
    step = [a + 0.03 * (b - a) for a, b in zip(targets[0], targets[2])]
    assert decoder.feed(pulses(step), 0.22) == 2


def test_a_bad_elf_or_a_missing_rig_is_one_line(tmp_path, firmware_elf, rig_binary):  # noqa: F811
    text = tmp_path / "fw.hex"
    text.write_text(":00000001FF\n")
    with pytest.raises(InputError, match=r"not an ELF file .*pass the \.elf"):
        Rig(str(text), rig=str(rig_binary))
    with pytest.raises(InputError, match=r"no trackd-rig there; build it with: make -C firmware/rig"):
        Rig(str(firmware_elf), rig=str(tmp_path / "nowhere"))
    # A rig that cannot load libsimavr names the package to install.
    fake = tmp_path / "trackd-rig"
    fake.write_text("#!/bin/sh\necho 'trackd-rig: error while loading shared libraries: libsimavr.so.2: "
                    "cannot open shared object file' >&2\nexit 127\n")
    fake.chmod(fake.stat().st_mode | stat.S_IEXEC)
    with pytest.raises(InputError, match=r"apt-get install libsimavr2$"):
        Rig(str(firmware_elf), rig=str(fake))
    # An AVR ELF without code: the rig itself says so.
    empty = tmp_path / "empty.elf"
    data = bytearray(firmware_elf.read_bytes()[:52])
    data[32:36] = data[44:48] = b"\0\0\0\0"  # no sections, no program headers
    empty.write_bytes(bytes(data))
    with pytest.raises(InputError) as err:
        Rig(str(empty), rig=str(rig_binary))
    assert "\n" not in str(err.value) and "make -C firmware" in str(err.value)
    assert os.path.exists(firmware_elf)


def test_a_missing_build_tool_fails_the_rig_tests_with_its_package(monkeypatch):
    import shutil

    from . import rig_helpers

    real = shutil.which
    monkeypatch.setattr(shutil, "which", lambda name: None if name == "gcc" else real(name))
    with pytest.raises(pytest.fail.Exception, match=r"^gcc missing: apt-get install gcc$"):
        rig_helpers.build_rig()
    monkeypatch.setattr(shutil, "which", real)
    monkeypatch.setattr(os.path, "exists", lambda path: False if "simavr" in str(path) else True)
    with pytest.raises(pytest.fail.Exception, match=r"apt-get install libsimavr-dev$"):
        rig_helpers.build_rig()


@pytest.mark.parametrize(("argv", "message"), [
    (["--firmware", "fw.elf", "--radio", "spp"], "fault injection and --radio spp are the Python MCU's"),
    (["--speed", "max"], "--speed: only with --firmware ELF"),
    (["--firmware", "fw.elf", "--step-us", "5"], "--step-us must lie in 100..100000"),
    (["--firmware", "missing.elf"], "missing.elf: No such file or directory; build the firmware with: make -C firmware"),
])
def test_sim_mcu_firmware_usage_errors_are_one_line(tmp_path, argv, message):
    import subprocess
    import sys

    (tmp_path / "fw.elf").write_bytes(b"\x7fELF")
    proc = subprocess.run([sys.executable, "-m", "trackd", "sim-mcu", "--course", "stationary",
                           "--link", str(tmp_path / "mcu"), *argv], cwd=tmp_path, capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], proc.stderr


def test_the_rig_counts_a_watchdog_reset(firmware_elf, rig_binary):  # noqa: F811
    """The fuzz's "no reset" means something: the rig sees a watchdog reset when there is one."""
    import subprocess

    from .rig_helpers import RIG_DIR

    # firmware_elf has checked avr-gcc; the rig's own test program hangs on 'W' with the WDT on.
    subprocess.run(["make", "-C", str(RIG_DIR), "testfw"], check=True, capture_output=True)
    rig = Rig(str(RIG_DIR / "build" / "testfw.elf"), rig=str(rig_binary))
    try:
        pins, out = rig.step(5000)
        assert out == b"R\x01" and pins.resets == 0  # MCUSR: power-on
        pins, out = rig.step(5000, uart=b"W")
        for _ in range(10):
            pins, more = rig.step(5000)
            out += more
        assert (pins.resets, pins.wdt_resets, pins.soft_resets) == (1, 1, 0)
        assert out.endswith(b"R\x08")  # restarted, MCUSR.WDRF set
        pins, out = rig.step(5000, uart=b"hi")
        assert out == b"hi"
    finally:
        rig.close()


def test_the_firmware_says_a_watchdog_reset_once_in_the_next_session(firmware_elf, rig_binary):  # noqa: F811
    fw = session(firmware_elf, rig_binary, StationaryWorld())
    try:
        fw.send(p.MotorCommand(300, 300))
        fw.run(0.1)
        pins = fw.bridge.rig.watchdog_reset()
        assert pins.wdt_resets == 1
        since = fw.now
        fw.run(0.3)
        assert not [r for r in fw.received if r.t >= since]  # a reset ends the session silently
        assert fw.bridge.pins.motor_duty() == (0, 0)
        assert fw.handshake().result == p.HELLO_ACCEPTED
        fw.run(0.02)  # what the same pass queued behind the HelloAck, at 85 us a byte
        after = [r.message for r in fw.received if r.t >= since and not isinstance(r.message, (p.ImuReport, p.SonarReport))]
        assert [type(m) for m in after[:3]] == [p.HelloAck, p.FaultReport, p.Heartbeat], after
        assert (after[1].code, after[1].detail) == (p.FAULT_WATCHDOG_RESET, 1)
        assert after[2].faults & (1 << (p.FAULT_WATCHDOG_RESET - 1))
        assert fw.stats()["wdt_resets"] == 1
        fw.run(1.1)  # the session times out
        again = fw.now
        fw.handshake()
        fw.run(0.1)
        assert not [r for r in fw.of(p.FaultReport, again) if r.message.code == p.FAULT_WATCHDOG_RESET]
    finally:
        fw.bridge.close()


def test_the_default_rig_is_the_one_make_builds():
    from tests.firmware.rig_helpers import RIG
    from trackd.sim.mcu.rig import DEFAULT_RIG

    assert DEFAULT_RIG == RIG.resolve()
