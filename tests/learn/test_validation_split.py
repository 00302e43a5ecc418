"""Validation runs are held out whole and chosen so that every training action appears in them
where the runs allow; an action only one run holds is never taken out of training for it."""

from __future__ import annotations

import numpy as np

from trackd.learn.dataset import WindowSet
from trackd.learn.report import format_report
from trackd.learn.validation import choose_validation


def windows(*runs: list[int]) -> WindowSet:
    """One window per label, run i holding the labels of ``runs[i]``."""
    y = np.asarray([a for labels in runs for a in labels], dtype=np.int64)
    owner = np.asarray([i for i, labels in enumerate(runs) for _ in labels], dtype=np.int32)
    return WindowSet(np.zeros((len(y), 3, 4), dtype=np.float32), y, owner, [f"run{i}" for i in range(len(runs))],
                     "mobility", 3, 45)


def test_the_held_out_runs_hold_every_action_the_training_runs_hold():
    # Actions 1 and 7 (turns) are in runs 2 and 3 only; a seeded pick of one run could miss either.
    ws = windows([4, 5], [4, 5], [4, 5, 1], [4, 5, 7], [4, 5, 1, 7], [4, 5])
    for seed in range(10):
        split = choose_validation(ws, val_fraction=0.25, seed=seed)
        val_actions = set(ws.y[np.isin(ws.run, split.val)].tolist())
        train_actions = set(ws.y[np.isin(ws.run, split.train)].tolist())
        assert val_actions == train_actions == {1, 4, 5, 7}, seed
        assert split.missing == [] and len(split.val) <= 3 and sorted(split.train + split.val) == list(range(6))


def test_an_action_in_one_run_stays_in_training_and_is_named_missing():
    ws = windows([4, 5], [4, 5], [4, 5, 22], [4, 5])
    split = choose_validation(ws, val_fraction=0.25, seed=0)
    assert 2 in split.train and split.val and split.missing == [22]
    report = {"mode": "mobility", "steps": 1, "val_missing_actions": split.missing}
    assert "val   lacks 22 (only in training runs): their recall is not measured" in format_report(report)


def test_when_no_run_can_be_held_out_every_run_trains():
    ws = windows([4, 1], [4, 7])  # each turn in one run only
    split = choose_validation(ws, val_fraction=0.5, seed=0)
    assert split.val == [] and split.train == [0, 1] and split.missing == []


def test_validation_runs_by_name_are_kept_and_what_they_lack_is_said():
    ws = windows([4, 5, 1], [4, 5], [4, 5, 7])
    split = choose_validation(ws, val_names=["run1"])
    assert split.val == [1] and split.missing == [1, 7]


def test_a_report_whose_data_holds_one_action_says_so():
    report = {"mode": "manipulation", "steps": 10,
              "train": {"accuracy": 1.0, "samples": 50, "classes": [40], "support": {40: 50}, "recall": {40: 1.0},
                        "confusion": [[50]], "majority": {"class": 40, "accuracy": 1.0}}}
    text = format_report(report)
    assert "the manipulation data holds one action (40): every window is that action" in text
    assert "the mission's manipulation phase completes" in text
