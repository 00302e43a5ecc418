"""Tiny models and synthetic runs for the learning tests (kept small: the CPU is shared)."""

from __future__ import annotations

import numpy as np
import pytest

from trackd.model.actions import PrimitiveTable
from trackd.model.records import OBSERVATION_FEATURES


def tiny_net(window: int = 5, hidden: int = 8, layers: int = 2, seed: int = 0, classes: int | None = None):
    import torch

    from trackd.learn.model import ModelSpec, PolicyNet

    torch.manual_seed(seed)
    classes = classes or PrimitiveTable.default().num_classes
    spec = ModelSpec(classes=classes, window=window, hidden=hidden, layers=layers)
    mean = np.array([0.0, 1.0, -2.0, 100.0], dtype=np.float32)
    std = np.array([10.0, 5.0, 5.0, 50.0], dtype=np.float32)
    net = PolicyNet(spec, mean, std)
    with torch.no_grad():  # larger than default init so the test exercises saturation too
        for p in net.lstm.parameters():
            p.mul_(3.0)
    return net


def observations(n: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    obs = np.column_stack(
        [rng.normal(0, 20, n), rng.normal(0, 10, n), rng.normal(0, 10, n), rng.uniform(5, 300, n)]
    ).astype(np.float32)
    return obs


@pytest.fixture
def primitives() -> PrimitiveTable:
    return PrimitiveTable.default()


@pytest.fixture
def exported(tmp_path, primitives):
    """(path, net) of a tiny exported mobility policy with m = 5."""
    from trackd.inference.policyfile import write_policy_file

    net = tiny_net()
    path = tmp_path / "policy.npz"
    write_policy_file(
        path,
        net.to_weights(),
        window=5,
        mode="mobility",
        features=OBSERVATION_FEATURES,
        primitives_fingerprint=primitives.fingerprint(),
        provenance={"test": True},
    )
    return path, net


def demo_records(n: int = 120, seed: int = 0, mode: str = "mobility", t0: float = 0.0, idle_ends: bool = True,
                 source: str = "teleop"):
    """A synthetic demo at 10 Hz: steer back towards yaw 0; idle at both ends, where a wall is near.

    The action depends on the current observation only, so a tiny LSTM learns it quickly.
    """
    from trackd.model.actions import IDLE_ID, action_id
    from trackd.model.records import Event, ImuSample, Tick

    rng = np.random.default_rng(seed)
    records = []
    for i in range(n):
        t = t0 + 0.1 * i
        yaw = float(rng.choice([-20.0, 0.0, 0.0, 20.0]) + rng.normal(0, 2))  # pushed off heading, or on it
        distance = float(rng.uniform(40, 300))
        if idle_ends and (i < 3 or i >= n - 3):
            applied = IDLE_ID
            distance = float(rng.uniform(5, 14))  # at a wall: the robot stands still
        elif yaw > 6:
            applied = action_id(0, -1, 0)  # 1: turn left in place
        elif yaw < -6:
            applied = action_id(0, 1, 0)  # 7: turn right
        else:
            applied = action_id(0, 0, 1)  # 5: forward
        records.append(ImuSample(t - 0.01, i, yaw, 0.0, 0.0))
        records.append(Tick(t, i, mode, [yaw, 0.0, 0.0, distance], [0.0] * 4, None, applied, source))
    records.append(Event(t0 + 0.05, "mark", "start"))
    return records


def make_run(name: str = "demo", **kw):
    from trackd.learn.dataset import Run

    records = sorted(demo_records(**kw), key=lambda r: r.t)
    return Run(name, {"run_id": name}, records)


def write_log(path, records):
    from trackd.log.header import make_header
    from trackd.log.writer import LogWriter

    with LogWriter(path, make_header(None)) as writer:
        for r in records:
            writer.write(r)
    return path
