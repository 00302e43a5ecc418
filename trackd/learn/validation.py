"""Which runs validate a training: held out whole (windows of one run are near-copies of each
other, so a split inside a run measures memory, not skill), and chosen so that every action the
training runs hold appears among them, where the runs allow it.

One held-out run that lacks two of the actions gives a curve that swings with whatever it does
hold; a validation set that holds every action measures them all. An action found in a single
run is never taken from training for it: that run trains, and the action is named as missing.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from trackd.learn.dataset import WindowSet, split_runs


@dataclass(frozen=True)
class ValidationSplit:
    train: list[int]
    val: list[int]
    #: Actions in the training windows that no validation window holds (their recall is unmeasured).
    missing: list[int]


def choose_validation(ws: WindowSet, *, val_fraction: float = 0.25, seed: int = 0,
                      val_names: Sequence[str] = ()) -> ValidationSplit:
    """``round(val_fraction · runs)`` runs or more (at least one, leaving one to train), picked
    greedily for the actions they add, in a seeded order among equals; more are added, up to half
    the runs, while one adds an action the others lack. ``val_names`` picks them by name instead."""
    n = len(ws.runs)
    actions = [set(np.unique(ws.y[ws.run == i]).tolist()) for i in range(n)]
    if val_names or n < 2 or val_fraction <= 0:
        train, val = split_runs(ws.runs, val_fraction=val_fraction, seed=seed, val_names=val_names)
        return ValidationSplit(train, val, _missing(actions, train, val))
    order = sorted(range(n), key=lambda i: hashlib.sha256(f"{seed}:{ws.runs[i]}".encode()).hexdigest())
    wanted = min(n - 1, max(1, round(val_fraction * n)))
    limit = max(wanted, n // 2)
    val: list[int] = []
    covered: set[int] = set()

    def keeps_training_whole(i: int) -> bool:
        rest = set().union(*(actions[j] for j in range(n) if j != i and j not in val))
        return actions[i] <= rest

    while len(val) < limit:
        free = [i for i in order if i not in val]
        allowed = [i for i in free if keeps_training_whole(i)]
        if not allowed:
            break
        best = max(allowed, key=lambda i: (len(actions[i] - covered), -order.index(i)))
        if len(val) >= wanted and not actions[best] - covered:
            break  # enough runs, and none adds an action
        val.append(best)
        covered |= actions[best]
    val.sort()
    train = [i for i in range(n) if i not in val]
    return ValidationSplit(train, val, _missing(actions, train, val))


def _missing(actions: list[set[int]], train: list[int], val: list[int]) -> list[int]:
    if not val:
        return []
    in_train = set().union(*(actions[i] for i in train)) if train else set()
    in_val = set().union(*(actions[i] for i in val))
    return sorted(in_train - in_val)
