"""Records of every type, with the awkward values a real run produces (NaN, None, nested data)."""

from __future__ import annotations

import math

from trackd.model.records import Event, ImuSample, SonarSample, Tick


def one_of_each() -> list:
    return [
        ImuSample(t=12.5, t_mcu_ms=4_000_000_123, yaw_deg=-179.9, pitch_deg=0.25, roll_deg=-3.0),
        SonarSample(t=12.51, t_mcu_ms=4_000_000_140, distance_cm=87.5),
        SonarSample(t=12.56, t_mcu_ms=4_000_000_190, distance_cm=math.nan),
        Tick(t=12.6, tick=126, mode="mobility", obs=[1.0, -2.5, 0.0, 87.5], obs_age_s=[0.01, 0.01, 0.01, 0.05],
             proposed=None, applied=4, source="teleop", policy_latency_ms=0.0, health=[]),
        Tick(t=12.7, tick=127, mode="manipulation", obs=[0.0, 1.0, 2.0, 14.0], obs_age_s=[0.0, 0.0, 0.0, 0.0],
             proposed=40, applied=31, source="override", policy_latency_ms=3.25, health=["sonar-stale", "lagging"]),
        Event(t=12.8, kind="mark", message="stair ahead", data={}),
        Event(t=12.9, kind="estop", message="operator: ünïcode ✓", data={"by": "trackctl", "n": [1, 2, {"x": None}], 7: True}),
    ]


def a_run(ticks: int, t0: float = 0.0) -> list:
    """A plausible run: per 0.1 s tick, 3 IMU samples, 2 sonar samples and the tick."""
    records: list = []
    for i in range(ticks):
        t = t0 + i * 0.1
        for k in range(3):
            records.append(ImuSample(t + k / 30, int((t + k / 30) * 1000), 0.5 * i, 0.1 * k, -0.2))
        for k in range(2):
            records.append(SonarSample(t + k / 20, int((t + k / 20) * 1000), 100.0 - i))
        records.append(Tick(t + 0.09, i, "mobility", [0.5 * i, 0.1, -0.2, 100.0 - i], [0.01, 0.01, 0.01, 0.03],
                            13, 13 if i % 7 else 4, "policy" if i % 7 else "teleop", 2.0, []))
    return records


def same(a, b) -> bool:
    """Record equality where NaN equals NaN."""
    if type(a) is not type(b):
        return False
    return _same_value(a.to_dict(), b.to_dict())


def _same_value(x, y) -> bool:
    if isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
        return True
    if isinstance(x, dict) and isinstance(y, dict):
        return x.keys() == y.keys() and all(_same_value(x[k], y[k]) for k in x)
    if isinstance(x, list) and isinstance(y, list):
        return len(x) == len(y) and all(_same_value(p, q) for p, q in zip(x, y))
    return x == y and type(x) is type(y)


def a_demo_run(seconds: float = 30.0) -> list:
    """A synthetic delivery run with the shapes of the paper's figure: an obstacle (pitch bump), a
    topple to the left (roll) and its recovery, a drive to the wall (distance falls), delivery in
    manipulation mode; an operator corrects the policy now and then; the sonar drops an echo."""
    records: list = [Event(0.0, "mode", "mobility", {"mode": "mobility"})]
    n_ticks = int(seconds * 10)
    mode = "mobility"
    for i in range(n_ticks):
        t = i * 0.1
        pitch = 25.0 * math.exp(-((t - 6.0) / 0.8) ** 2) - 20.0 * math.exp(-((t - 7.2) / 0.5) ** 2)
        roll = -55.0 * math.exp(-((t - 12.0) / 1.0) ** 2)
        yaw = 8.0 * math.sin(t / 4.0) + (15.0 if 15 < t < 17 else 0.0)
        distance = max(8.0, 300.0 - 12.0 * t)
        for k in range(3):
            tk = t + k / 30
            records.append(ImuSample(tk, int(tk * 1000), yaw + 0.3 * math.sin(40 * tk), pitch, roll))
        for k in range(2):
            tk = t + k / 20
            records.append(SonarSample(tk, int(tk * 1000), math.nan if i % 37 == 5 else distance))
        if mode == "mobility" and distance < 15.0:
            mode = "manipulation"
            records.append(Event(t, "mode", "manipulation: wall ahead", {"mode": mode}))
        if mode == "manipulation":
            proposed = applied = 40
        elif 5.0 < t < 8.0:
            proposed = applied = 14  # arm back, forward
        elif 11.5 < t < 13.5:
            proposed, applied = 5, 22  # the operator recovers left while the policy drives on
        elif 15.0 < t < 16.0:
            proposed = applied = 2  # forward, steering left
        else:
            proposed = applied = 5  # forward
        source = "teleop" if applied != proposed else "policy"
        records.append(Tick(t + 0.09, i, mode, [yaw, pitch, roll, distance], [0.01, 0.01, 0.01, 0.03],
                            proposed, applied, source, 2.0 + (i % 5) * 0.1, []))
        if i == 120:
            records.append(Event(t, "mark", "topple", {}))
    return records
