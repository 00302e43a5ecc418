"""Transfer learning, the paper's procedure: restore the LSTM layers, re-initialise the final layer.

``compare_transfer`` trains the same data twice with the same seed and settings — once from the
source policy's LSTM layers, once from scratch — and reports the steps each needed to reach a
target validation accuracy (the paper: transfer saves at least 60 % of the training time).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from trackd.learn.dataset import WindowSet
from trackd.learn.train import TrainResult, TrainSettings, train


def compare_transfer(train_set: WindowSet, val_set: WindowSet, settings: TrainSettings, init_weights: Any,
                     target_accuracy: float, progress: Any = None) -> dict[str, Any]:
    """{"transfer": TrainResult, "scratch": TrainResult, "steps": {...}, "saving": fraction or None}."""
    run = dataclasses.replace(settings, target_accuracy=target_accuracy, stop_at_target=True, checkpoint=None)
    results: dict[str, TrainResult] = {
        "transfer": train(train_set, val_set, run, init_from=init_weights, progress=progress),
        "scratch": train(train_set, val_set, run, progress=progress),
    }
    steps = {k: r.report["steps_to_target"] for k, r in results.items()}
    saving = None
    if steps["transfer"] is not None and steps["scratch"]:
        saving = 1.0 - steps["transfer"] / steps["scratch"]
    return {**results, "steps": steps, "saving": saving, "target_accuracy": target_accuracy}
