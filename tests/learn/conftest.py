"""Tiny models and synthetic runs for the learning tests (kept small: the CPU is shared)."""

from __future__ import annotations

import numpy as np
import pytest

from trackd.actions import PrimitiveTable
from trackd.records import OBSERVATION_FEATURES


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
    from trackd.learn.policyfile import write_policy_file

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
