import pytest

from trackd.core.ratekeeper import RateKeeper


def run(keeper: RateKeeper, wake_delays, work_s=0.0):
    """Drive the keeper on a fake clock: each wake comes ``delay`` after its requested time."""
    now = keeper.start
    wakes = []
    for delay in wake_delays:
        now += keeper.delay(now) + delay
        wakes.append(keeper.wake(now))
        now += work_s
        keeper.done(now)
    return wakes


def test_on_time_wakes_hit_absolute_deadlines():
    k = RateKeeper("imu", 30.0, start=100.0)
    wakes = run(k, [0.0] * 90)
    assert [w.deadline for w in wakes] == pytest.approx([100.0 + i / 30 for i in range(90)])
    s = k.stats()
    assert s["rate_hz"] == pytest.approx(30.0)
    assert s["skipped"] == 0 and s["overruns"] == 0
    assert s["period_error_ms"]["max"] == pytest.approx(0.0, abs=1e-9)


def test_lateness_does_not_accumulate():
    # Every wake 2 ms late: a relative sleep would drift 2 ms per tick; absolute deadlines don't.
    k = RateKeeper("sonar", 20.0, start=0.0)
    wakes = run(k, [0.002] * 200)
    assert wakes[-1].deadline == pytest.approx(199 / 20)
    assert wakes[-1].late_s == pytest.approx(0.002)
    s = k.stats()
    assert s["period_error_ms"]["p50"] == pytest.approx(2.0)
    assert s["rate_hz"] == pytest.approx(20.0)


def test_missed_deadlines_are_skipped_not_burst():
    k = RateKeeper("tick", 10.0, start=0.0)
    run(k, [0.0, 0.0])  # deadlines 0.0, 0.1
    w = k.wake(0.35)  # 0.2 and 0.3 passed: serve 0.3, skip 0.2
    assert w.deadline == pytest.approx(0.3) and w.skipped == 1
    assert w.late_s == pytest.approx(0.05)
    k.done(0.36)
    assert k.next_deadline == pytest.approx(0.4)
    assert k.delay(0.36) == pytest.approx(0.04)
    assert k.stats()["skipped"] == 1


def test_work_longer_than_a_period_is_an_overrun():
    k = RateKeeper("tick", 10.0, start=0.0)
    k.wake(0.0)
    assert k.done(0.15) is True
    assert k.stats()["overruns"] == 1
    k.wake(0.2)
    assert k.done(0.21) is False
    assert k.stats()["work_ms"]["max"] == pytest.approx(150.0)


def test_percentiles_over_a_spread():
    k = RateKeeper("imu", 5.0, start=0.0)
    run(k, [i / 1000 for i in range(1, 101)])  # 1..100 ms late
    e = k.stats()["period_error_ms"]
    assert e["p50"] == pytest.approx(50.0)
    assert e["p99"] == pytest.approx(99.0)
    assert e["max"] == pytest.approx(100.0)


def test_bad_rate_is_refused():
    with pytest.raises(ValueError, match="positive"):
        RateKeeper("x", 0.0, start=0.0)


def test_recent_percentiles_cover_the_last_wakes_only():
    k = RateKeeper("imu", 5.0, start=0.0)
    run(k, [0.1] * 50 + [0.001] * 50)
    assert k.stats(recent=50)["period_error_ms"]["p99"] == pytest.approx(1.0)
    assert k.stats()["period_error_ms"]["p99"] == pytest.approx(100.0)
    assert k.stats(recent=50)["period_error_ms"]["max"] == pytest.approx(100.0)  # max is all-time
