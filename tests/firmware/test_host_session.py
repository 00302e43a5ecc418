"""The firmware's state machine on virtual time: handshake, dead-man, session timeout, range checks,
SafeStop and the reports (docs/protocol.md sections 3 and 4)."""

from __future__ import annotations

from trackd.mcu import wire as p

HELLO = p.Hello(p.PROTOCOL_VERSION, p.SCHEMA_HASH)


def of(messages, kind):
    """The messages of one kind, from a list of messages or of run()'s (time, message) pairs."""
    unwrapped = [m[1] if isinstance(m, tuple) else m for m in messages]
    return [m for m in unwrapped if isinstance(m, kind)]


def test_nothing_is_sent_and_nothing_moves_before_the_handshake(mcu):
    assert mcu.send(p.MotorCommand(500, 500), 10) == []
    assert mcu.send(p.MotorCommand(5000, 0), 20) == []  # ignored, not range-checked
    assert mcu.run(0, 2000, 10) == []
    assert mcu.motors == (0, 0) and mcu.state == p.MCU_AWAITING_HELLO
    stats = mcu.stats()
    assert stats["frames_ignored"] == 2 and stats["commands_rejected"] == 0
    assert mcu.lib.fw_rx_errors() == 0  # an ignored valid command is not a discarded frame


def test_hello_refusals_name_the_reason_and_start_nothing(mcu):
    [ack] = mcu.send(p.Hello(2, p.SCHEMA_HASH), 0)
    assert ack.result == p.HELLO_BAD_VERSION and ack.schema_hash == p.SCHEMA_HASH
    [ack] = mcu.send(p.Hello(1, 0x12345678), 1)
    assert ack.result == p.HELLO_BAD_SCHEMA
    [ack] = mcu.send(p.Hello(2, 0x12345678), 2)
    assert ack.result == p.HELLO_BAD_VERSION  # version wins: hashes of other versions don't compare
    assert mcu.state == p.MCU_AWAITING_HELLO
    assert mcu.run(3, 500, 10) == []


def test_hello_of_another_header_version_is_still_answered(mcu):
    frame = p.encode_frame(p.Hello.ID, 0, HELLO.payload(), version=9)
    ack, beat = mcu.feed(frame, 0)
    assert beat == p.Heartbeat(0, p.MCU_RUNNING, 0, 0)  # the change of state, said at once
    assert ack.result == p.HELLO_ACCEPTED and ack.protocol_version == 1
    assert ack.imu_period_ms == 33 and ack.sonar_period_ms == 50 and ack.firmware_id.startswith(b"trackd-fw")


def test_accepted_hello_runs_with_motors_stopped_and_reports_at_their_rates(mcu):
    mcu.lib.host_set_imu(1, -4512, 250, -18000)
    mcu.lib.host_set_sonar(1, 1234)
    out = [(0, m) for m in mcu.handshake(0)]
    for t in range(0, 1001, 1):
        if t % 100 == 0:
            mcu.send(p.MotorCommand(0, 0), t)  # keeps the dead-man fed
        out += [(t, m) for m in mcu.poll(t)]
    imu = [(t, m) for t, m in out if isinstance(m, p.ImuReport)]
    sonar = [(t, m) for t, m in out if isinstance(m, p.SonarReport)]
    beats = [(t, m) for t, m in out if isinstance(m, p.Heartbeat)]
    assert [t for t, _ in imu] == list(range(33, 1001, 33))
    assert imu[0][1] == p.ImuReport(33, -4512, 250, -18000)
    assert [t for t, _ in sonar] == list(range(50, 1001, 50))
    # the ping's time: the report of the ping fired at 0 comes at 50
    assert sonar[0][1] == p.SonarReport(0, 1234)
    assert mcu.state == p.MCU_RUNNING and mcu.motors == (0, 0)
    assert [t for t, _ in beats] == list(range(0, 1001, 200))
    assert all(m.state == p.MCU_RUNNING and m.faults == 0 for _, m in beats)


def test_motor_command_drives_and_the_dead_man_stops_at_300_ms(mcu):
    mcu.handshake(0)
    mcu.poll(0)
    assert mcu.send(p.MotorCommand(1000, -500), 100) == []
    assert mcu.motors == (1000, -500)
    assert of(mcu.run(101, 399), p.FaultReport) == []
    assert mcu.motors == (1000, -500) and mcu.state == p.MCU_RUNNING
    out = mcu.poll(400)
    assert mcu.motors == (0, 0) and mcu.state == p.MCU_DEADMAN_STOPPED
    assert out == [p.FaultReport(400, p.FAULT_DEADMAN, 300), p.Heartbeat(400, p.MCU_DEADMAN_STOPPED, 1, 0)]
    assert of(mcu.run(401, 600), p.FaultReport) == []  # tripped once
    # the next accepted command resumes and clears the bit at once
    out = mcu.send(p.MotorCommand(200, 200), 650)
    assert out == [p.Heartbeat(650, p.MCU_RUNNING, 0, 0)] and mcu.motors == (200, 200)


def test_dead_man_counts_from_the_hello_when_no_command_came(mcu):
    mcu.handshake(0)
    assert of(mcu.run(0, 299), p.FaultReport) == []
    assert of(mcu.poll(300), p.FaultReport) == [p.FaultReport(300, p.FAULT_DEADMAN, 300)]


def test_host_heartbeat_keeps_the_session_but_not_the_motors(mcu):
    mcu.handshake(0)
    mcu.send(p.MotorCommand(300, 300), 0)
    for t in range(0, 3000, 250):
        mcu.send(p.HostHeartbeat(t), t)
        mcu.run(t, t + 249)
        assert mcu.state != p.MCU_AWAITING_HELLO
    assert mcu.state == p.MCU_DEADMAN_STOPPED and mcu.motors == (0, 0)


def test_a_hello_within_a_session_leaves_the_dead_man_running(mcu):
    mcu.handshake(0)
    mcu.send(p.MotorCommand(300, 300), 100)
    mcu.run(100, 250)
    [ack] = mcu.send(HELLO, 250)
    assert ack.result == p.HELLO_ACCEPTED and mcu.motors == (0, 0)
    assert of(mcu.run(251, 399), p.FaultReport) == []
    assert of(mcu.poll(400), p.FaultReport) == [p.FaultReport(400, p.FAULT_DEADMAN, 300)]
    # and a repeated Hello keeps it tripped, with no second report
    out = mcu.send(HELLO, 450) + mcu.run(450, 600)
    assert of(out, p.FaultReport) == [] and mcu.state == p.MCU_DEADMAN_STOPPED


def test_session_timeout_at_1_s_says_state_0_once_then_nothing(mcu):
    mcu.handshake(0)
    mcu.send(p.HostHeartbeat(0), 100)
    mcu.run(100, 1099)
    assert mcu.state != p.MCU_AWAITING_HELLO
    out = mcu.poll(1100)
    assert out == [p.Heartbeat(1100, p.MCU_AWAITING_HELLO, 1, 0)] and mcu.motors == (0, 0)
    assert mcu.run(1101, 4000, 5) == []
    # discarded frames do not keep a session open
    mcu.handshake(5000)
    for t in range(5000, 6001, 50):
        mcu.feed(b"\x01\x02\x03\x00", t)
        mcu.poll(t)
    assert mcu.state == p.MCU_AWAITING_HELLO


def test_a_refused_hello_in_a_session_ends_it(mcu):
    mcu.handshake(0)
    mcu.send(p.MotorCommand(500, 500), 10)
    out = mcu.send(p.Hello(1, 0xDEADBEEF), 20)
    assert [type(m) for m in out] == [p.HelloAck, p.Heartbeat]
    assert out[0].result == p.HELLO_BAD_SCHEMA and out[1].state == p.MCU_AWAITING_HELLO
    assert mcu.motors == (0, 0) and mcu.run(21, 2000, 10) == []


def test_out_of_range_commands_are_rejected_one_fault_report_each(mcu):
    mcu.handshake(0)
    mcu.send(p.MotorCommand(400, 400), 0)
    bad = [
        p.MotorCommand(1001, 0),
        p.MotorCommand(0, -1001),
        p.ArmPrimitiveCommand(5),
        p.ArmJointsCommand(1801, 0, 0, 0, 0, 0, moving_time_ms=100),
        p.ArmJointsCommand(0, 0, 0, 0, 0, 0, moving_time_ms=0),
        p.ArmJointsCommand(0, 0, 0, 0, 0, 0, moving_time_ms=60001),
    ]
    reports = []
    for i, message in enumerate(bad):
        reports += of(mcu.send(message, 10 + i), p.FaultReport)
    assert [(r.code, r.detail) for r in reports] == [(p.FAULT_BAD_COMMAND, m.ID) for m in bad]
    assert mcu.motors == (400, 400)  # not applied
    assert mcu.stats()["commands_rejected"] == len(bad)
    assert mcu.faults == 1 << (p.FAULT_BAD_COMMAND - 1)
    # rejected commands do not feed the dead-man: it trips 300 ms after the last good one
    assert of(mcu.run(20, 300), p.FaultReport) == [p.FaultReport(300, p.FAULT_DEADMAN, 300)]
    # the edges of the ranges are accepted
    for message in (p.MotorCommand(1000, -1000), p.ArmPrimitiveCommand(4),
                    p.ArmJointsCommand(1800, 0, 0, 0, 0, 1800, moving_time_ms=60000)):
        assert of(mcu.send(message, 400), p.FaultReport) == []
    assert mcu.faults == 0


def test_safe_stop_is_answered_every_time_with_the_time_it_stopped(mcu):
    mcu.handshake(0)
    mcu.send(p.MotorCommand(800, 800), 10)
    out = mcu.send(p.SafeStop(7), 20)
    assert out[0] == p.SafeStopAck(7, 20) and mcu.state == p.MCU_SAFE_STOPPED and mcu.motors == (0, 0)
    mcu.run(20, 269)
    assert mcu.send(p.SafeStop(8), 270)[0] == p.SafeStopAck(8, 20)
    # the safe stop feeds the dead-man and never trips it
    assert of(mcu.run(270, 900), p.FaultReport) == []
    mcu.send(p.MotorCommand(100, 100), 900)
    assert mcu.state == p.MCU_RUNNING and mcu.motors == (100, 100)


def test_arm_primitive_runs_its_trajectory_at_50_hz_and_holds_when_stopped(mcu):
    mcu.handshake(0)
    mcu.send(p.ArmPrimitiveCommand(4), 0)  # deliver: 2.5 s to its pose
    writes = mcu.lib.host_servo_writes()
    mcu.send(p.ArmPrimitiveCommand(4), 100)  # the host repeats it every tick: not restarted
    for t in range(0, 1001, 100):
        mcu.send(p.ArmPrimitiveCommand(4), t)
        mcu.run(t, t + 99)
    # 6 joints every 20 ms: at 20, 40, ... 1080 after the first step at 0
    assert mcu.lib.host_servo_writes() - writes == 6 * 54
    mid = mcu.lib.host_servo(1)
    assert 400 < mid < 900  # joint 2 of deliver goes 90 -> 40 degrees, interpolated
    mcu.send(p.SafeStop(1), 1100)
    held = [mcu.lib.host_servo(j) for j in range(6)]
    mcu.run(1100, 1500)
    assert [mcu.lib.host_servo(j) for j in range(6)] == held
    assert mcu.lib.fw_arm_primitive() == -1  # an interrupted primitive starts again when named


def test_faults_of_the_sensors_and_the_arm(mcu):
    mcu.handshake(0)
    mcu.lib.host_set_imu(0, 0, 0, 0)
    mcu.lib.host_set_sonar(2, 0)  # echo line never rose
    out = []
    for t in range(0, 601):
        if t % 100 == 0:
            mcu.send(p.MotorCommand(0, 0), t)
        out += mcu.poll(t)
    assert [r.code for r in of(out, p.FaultReport)] == [p.FAULT_IMU, p.FAULT_SONAR]
    assert of(out, p.ImuReport) == [] and of(out, p.SonarReport) == []
    mcu.lib.host_set_sonar(1, 0xFFFF)  # "no echo" is an answer
    mcu.lib.host_set_imu(1, 0, 0, 0)
    out = mcu.run(601, 700)
    assert of(out, p.SonarReport)[0].distance_mm == p.NO_ECHO
    assert mcu.faults == 0
    mcu.lib.host_set_servo_ack(0)
    out = mcu.send(p.ArmPrimitiveCommand(1), 700) + mcu.poll(701)
    assert [r.code for r in of(out, p.FaultReport)] == [p.FAULT_ARM]


def test_rx_overflow_raises_fault_3_and_the_next_valid_frame_clears_it(mcu):
    mcu.handshake(0)
    out = mcu.feed(b"\x01" * 60 + b"\x00", 10)
    assert of(out, p.FaultReport) == [p.FaultReport(10, p.FAULT_RX_OVERFLOW, 0)]
    assert mcu.stats()["frames_oversize"] == 1
    out = mcu.send(p.HostHeartbeat(1), 20)
    assert out == [p.Heartbeat(20, p.MCU_RUNNING, 0, 1)]


def test_motor_duty_is_the_contracts_rule_over_the_whole_range(host_lib):
    from trackd.sim.mcu.firmware import pwm_duty

    host_lib.host_pwm_duty.restype = __import__("ctypes").c_uint8
    host_lib.host_pwm_duty.argtypes = [__import__("ctypes").c_int16]
    assert all(host_lib.host_pwm_duty(v) == abs(pwm_duty(v)) for v in range(-1000, 1001))
    assert [host_lib.host_pwm_duty(v) for v in (1000, 500, 4, 3, -3, -500, -1000)] == [255, 127, 1, 0, 0, 127, 255]


def test_the_firmware_primitive_table_is_trackds(host_lib):
    import ctypes

    from trackd.model.actions import DEFAULT_PRIMITIVES

    for i, prim in enumerate(DEFAULT_PRIMITIVES):
        joints = (ctypes.c_uint16 * 7)()
        assert host_lib.host_primitive(i, joints)
        assert list(joints[:6]) == [round(j * 10) for j in prim.joints], prim.name
        assert joints[6] == round(prim.moving_time_s * 1000), prim.name
    assert not host_lib.host_primitive(len(DEFAULT_PRIMITIVES), (ctypes.c_uint16 * 7)())


def test_a_burst_of_arm_commands_costs_no_more_servo_writes_than_the_50_hz_grid(mcu):
    # Six I2C writes take about 1 ms on the chip: writing on every command would let a burst of
    # short arm commands outrun the UART and overflow the receive ring.
    mcu.handshake(0)
    before = mcu.lib.host_servo_writes()
    for t in range(0, 100):
        mcu.send(p.ArmPrimitiveCommand(t % 2), t)
        mcu.poll(t)
    assert mcu.lib.host_servo_writes() - before <= 6 * (100 // 20 + 1)
