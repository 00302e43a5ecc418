"""Fault injection: seeded, at the rates asked for, on schedule."""

from __future__ import annotations

import subprocess
import sys

from trackd.mcu import wire as p
from trackd.sim.mcu.faults import FaultInjector, FaultSettings


def test_same_seed_same_damage():
    frame = p.encode_frame(p.ImuReport.ID, 0, p.ImuReport(1, 2, 3, 4).payload())
    runs = []
    for _ in range(2):
        f = FaultInjector(FaultSettings(drop_rate=0.2, flip_rate=0.05, garbage_per_s=10, seed=9))
        runs.append([f.outgoing(frame) for _ in range(200)] + [f.garbage(t / 10) for t in range(100)])
    assert runs[0] == runs[1]


def test_drop_rate_is_roughly_what_was_asked():
    f = FaultInjector(FaultSettings(drop_rate=0.25, seed=1))
    lost = sum(f.outgoing(b"\x01\x02\x00") == b"" for _ in range(4000))
    assert 800 < lost < 1200 and f.counters["frames_dropped"] == lost


def test_flips_change_bits_and_are_counted():
    f = FaultInjector(FaultSettings(flip_rate=0.5, seed=2))
    data = bytes(1000)
    out = f.incoming(data)
    assert out != data and len(out) == len(data)
    assert sum(bin(b).count("1") for b in out) <= f.counters["bits_flipped"]


def test_no_faults_leave_bytes_alone():
    f = FaultInjector()
    assert f.outgoing(b"abc") == b"abc" and f.incoming(b"xyz") == b"xyz" and f.garbage(100.0) == b""
    assert not f.stall_due(100.0) and not f.disconnect_due(100.0)


def test_stalls_and_disconnects_follow_their_schedule():
    f = FaultInjector(FaultSettings(stall_every_s=2.0, stall_s=0.5, disconnect_every_s=3.0, disconnect_s=1.0))
    stalls = [t / 10 for t in range(100) if f.stall_due(t / 10)]
    disconnects = [t / 10 for t in range(100) if f.disconnect_due(t / 10)]
    assert stalls == [2.0, 4.5, 7.0, 9.5]  # every 2 s of running, after each 0.5 s stall
    assert disconnects == [3.0, 7.0]


def test_sim_mcu_refuses_a_bad_fault_rate_with_one_line():
    out = subprocess.run([sys.executable, "-m", "trackd", "sim-mcu", "--course", "stationary", "--flip-rate", "-1"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode != 0
    assert "faults.flip_rate" in out.stderr and "Traceback" not in out.stderr
