"""The training report puts the floor beside the accuracy and says which weights it exports."""

import numpy as np

from trackd.learn.report import format_report, metrics
from trackd.model.actions import PrimitiveTable


def test_the_majority_baseline_is_the_share_of_the_most_common_true_class():
    labels = np.array([5] * 70 + [1] * 20 + [13] * 10)
    predicted = np.array([5] * 100)
    m = metrics(labels, predicted, 45)
    assert m["majority"] == {"class": 5, "accuracy": 0.7}
    assert m["accuracy"] == 0.7  # this model is no better than the floor


def test_the_report_shows_the_baseline_and_the_exported_step():
    table = PrimitiveTable.default()
    labels = np.array([5] * 70 + [1] * 30)
    val = metrics(labels, np.array([5] * 72 + [1] * 28), 45)
    text = format_report({"mode": "mobility", "steps": 400, "stopped": "patience", "best_step": 250,
                          "train": val, "val": val}, table)
    assert f"always answering {table.describe(5)} would score 70.00% (+" in text
    assert "to export: the weights of step 250, the best validation accuracy" in text
    single = format_report({"mode": "mobility", "steps": 300, "stopped": "steps", "best_step": None, "train": val}, table)
    assert "to export: the weights of the last step (300; no validation to choose by)" in single


def test_a_skill_shown_to_one_side_only_is_named_with_its_missing_mirror():
    """Demos with a topple to the right but none to the left train a controller that lies on its
    left side until the course times out: the report names the recovery it cannot learn."""
    table = PrimitiveTable.default()
    right, left = table.index("recover-right"), table.index("recover-left")
    forward, turn_left, turn_right = 14, 11, 17  # back/none/forward, back/left/forward, back/right/forward
    one_side = np.array([forward] * 80 + [turn_left] * 10 + [turn_right] * 5 + [right * 9 + 4] * 5)
    text = format_report({"mode": "mobility", "steps": 10, "stopped": "steps", "best_step": None,
                          "train": metrics(one_side, one_side, 45)}, table)
    assert "train lacks recover-left, the mirror of recover-right" in text and "--course teach" in text
    assert "right turn" not in text and "left turn" not in text
    both = np.concatenate([one_side, [left * 9 + 4] * 5])
    text = format_report({"mode": "mobility", "steps": 10, "stopped": "steps", "best_step": None,
                          "train": metrics(both, both, 45)}, table)
    assert "lacks" not in text
    lefts = np.array([forward] * 80 + [turn_left] * 10)
    text = format_report({"mode": "mobility", "steps": 10, "stopped": "steps", "best_step": None,
                          "train": metrics(lefts, lefts, 45)}, table)
    assert "train lacks a right turn, the mirror of a left turn" in text
