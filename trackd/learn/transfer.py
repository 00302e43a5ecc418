"""Transfer learning, the paper's procedure: restore the LSTM layers, re-initialise the final layer.

``compare_transfer`` trains the same data twice with the same seed and settings — once from the
source policy's LSTM layers, once from scratch — and reports the steps each needed to reach a
target validation accuracy (the paper: transfer saves at least 60 % of the training time).

Validation accuracy of one training swings by a few points from one evaluation to the next, so the
step at which one run first reaches a level is mostly luck. :func:`seeded_curves` trains once per
seed (each for all its steps), :func:`converged_steps` compares the seeds' mean curves: the first
step at which each mean comes within ``within`` of the best mean scratch reached.
:func:`plateau_steps` is the second criterion beside it: the first step at which each mean curve
reaches scratch's plateau, the mean of the later half of scratch's own mean curve.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np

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


Curve = list[dict[str, Any]]


def validation_curve(history: Sequence[dict[str, Any]]) -> Curve:
    """The validated steps of a training history: [{"step", "val_accuracy"}, …]."""
    return [{"step": int(h["step"]), "val_accuracy": float(h["val_accuracy"])} for h in history
            if h.get("val_accuracy") is not None]


def mean_curve(curves: Sequence[Curve]) -> Curve:
    """The mean validation accuracy of ``curves`` at every step they were all validated at."""
    if not curves:
        return []
    common = set.intersection(*({h["step"] for h in c} for c in curves))
    by_step = [{h["step"]: h["val_accuracy"] for h in c} for c in curves]
    return [{"step": step, "val_accuracy": float(np.mean([c[step] for c in by_step]))} for step in sorted(common)]


def first_step_reaching(curve: Sequence[dict[str, Any]], accuracy: float) -> int | None:
    for h in curve:
        if h.get("val_accuracy") is not None and h["val_accuracy"] >= accuracy - 1e-12:
            return int(h["step"])
    return None


def steps_to_reach(scratch: Sequence[dict[str, Any]], transfer: Sequence[dict[str, Any]], accuracy: float) -> dict[str, Any]:
    """The first validated step of each curve at ``accuracy`` or better, and their ratio."""
    a, b = first_step_reaching(scratch, accuracy), first_step_reaching(transfer, accuracy)
    return {"target_accuracy": accuracy, "steps_scratch": a, "steps_transfer": b, "fraction": (b / a) if a and b else None}


def seeded_runs(train_set: WindowSet, val_set: WindowSet, settings: TrainSettings, seeds: Sequence[int],
                init_weights: Any = None) -> list[TrainResult]:
    """One training per seed, each for all of ``settings.steps`` (no early stopping; the best
    validation weights are kept), from ``init_weights``' LSTM layers if given."""
    return [train(train_set, val_set, dataclasses.replace(settings, seed=seed, patience=settings.steps + 1,
                                                          target_accuracy=None, stop_at_target=False, checkpoint=None),
                  init_from=init_weights) for seed in seeds]


def seeded_curves(train_set: WindowSet, val_set: WindowSet, settings: TrainSettings, seeds: Sequence[int],
                  init_weights: Any = None) -> list[Curve]:
    """The validation curves of :func:`seeded_runs`."""
    return [validation_curve(r.history) for r in seeded_runs(train_set, val_set, settings, seeds, init_weights)]


def seeded_comparison(train_set: WindowSet, val_set: WindowSet, settings: TrainSettings, init_weights: Any,
                      target_accuracy: float, n: int) -> dict[str, Any]:
    """:func:`compare_transfer` over seeds ``settings.seed`` … ``+ n − 1``: steps for the mean curves
    to reach ``target_accuracy``, each seed's (transfer, scratch) steps, and under ``"transfer"``
    the first seed's transfer training (its policy is the one to keep)."""
    seeds = list(range(settings.seed, settings.seed + n))
    transfer = seeded_runs(train_set, val_set, settings, seeds, init_weights)
    runs = {"transfer": [validation_curve(r.history) for r in transfer],
            "scratch": seeded_curves(train_set, val_set, settings, seeds)}
    curves = {k: mean_curve(v) for k, v in runs.items()}
    reached = steps_to_reach(curves["scratch"], curves["transfer"], target_accuracy)
    per_seed = [(first_step_reaching(t, target_accuracy), first_step_reaching(c, target_accuracy))
                for t, c in zip(runs["transfer"], runs["scratch"])]
    return {"transfer": transfer[0], "steps": {"transfer": reached["steps_transfer"], "scratch": reached["steps_scratch"]},
            "saving": None if reached["fraction"] is None else 1.0 - reached["fraction"], "per_seed": per_seed,
            "curves": curves, "target_accuracy": target_accuracy}


def converged_steps(scratch: Sequence[Curve], transfer: Sequence[Curve], within: float) -> dict[str, Any]:
    """Steps until the mean curve of each comes within ``within`` of the best mean scratch reached;
    also each seed's own ratio (seed i's transfer against seed i's scratch), to show the spread."""
    a, b = mean_curve(scratch), mean_curve(transfer)
    best = max((h["val_accuracy"] for h in a), default=0.0)
    per_seed = []
    for sc, tl in zip(scratch, transfer):
        own = max((h["val_accuracy"] for h in sc), default=0.0)
        per_seed.append(steps_to_reach(sc, tl, own - within)["fraction"])
    return {**steps_to_reach(a, b, best - within), "best_scratch": best, "converged_within": within,
            "strict": steps_to_reach(a, b, best), "seeds": len(scratch), "per_seed": per_seed,
            "scratch_history": a, "transfer_history": b}


def plateau(curve: Sequence[dict[str, Any]]) -> float | None:
    """The mean validation accuracy over the later half of ``curve``'s validated points (the middle
    one included when their number is odd): where a training has levelled off."""
    values = [float(h["val_accuracy"]) for h in curve if h.get("val_accuracy") is not None]
    if not values:
        return None
    return float(np.mean(values[len(values) // 2:]))


def plateau_steps(scratch: Sequence[Curve], transfer: Sequence[Curve]) -> dict[str, Any]:
    """Steps until the mean curve of each reaches scratch's plateau (:func:`plateau` of scratch's
    mean curve), their ratio, and each seed's own ratio (seed i's curves against seed i's plateau)."""
    a, b = mean_curve(scratch), mean_curve(transfer)
    level = plateau(a)
    per_seed = []
    for sc, tl in zip(scratch, transfer):
        own = plateau(sc)
        per_seed.append(None if own is None else steps_to_reach(sc, tl, own)["fraction"])
    reached = steps_to_reach(a, b, level) if level is not None else {
        "target_accuracy": None, "steps_scratch": None, "steps_transfer": None, "fraction": None}
    return {**reached, "plateau": level, "seeds": len(scratch), "per_seed": per_seed}
