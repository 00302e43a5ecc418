"""learn train --eval-courses: the best checkpoints drive unseen courses; the best driver is exported."""

from __future__ import annotations

import json

import pytest

from trackd.cli import main
from trackd.inference.policyfile import load_policy_file
from trackd.learn.train import TrainSettings, train
from trackd.sim.scoring import best_by_delivery, used_course_seeds


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    folder = tmp_path_factory.mktemp("demos")
    assert main(["sim", "record", "--course", "random", "--seed", "1001", "--runs", "3", "-o", str(folder)]) == 0
    return sorted(str(p) for p in folder.iterdir())


TINY = ["--hidden", "8", "--steps", "30", "--val-every", "10", "--no-progress"]


@pytest.mark.timeout(180)
def test_the_exported_step_is_the_best_by_delivery(demos, tmp_path, capsys):
    out, report = tmp_path / "m.npz", tmp_path / "r.json"
    assert main(["learn", "train", *demos, *TINY, "--eval-courses", "2", "--report", str(report), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    closed = json.loads(report.read_text())["report"]["closed_loop"]
    scores = closed["scores"]
    assert len(scores) == 3 and closed["courses"] == 2 and closed["first_seed"] == 70_000
    assert [s["val_accuracy"] for s in scores] == sorted((s["val_accuracy"] for s in scores), reverse=True)
    assert closed["exported_step"] == scores[best_by_delivery(scores)]["step"]
    assert f"exported: the weights of step {closed['exported_step']}, the best delivery rate" in text
    # The report names the same step, never the best-by-validation one beside it.
    (line,) = [ln for ln in text.splitlines() if ln.startswith("to export:")]
    assert line.startswith(f"to export: the weights of step {closed['exported_step']}, the best delivery rate")
    provenance = load_policy_file(out).meta["provenance"]
    assert provenance["closed_loop"]["exported_step"] == closed["exported_step"]
    # The accuracy reported and kept with the file is the exported weights', not the best step's.
    chosen = next(s for s in scores if s["step"] == closed["exported_step"])
    saved = json.loads(report.read_text())["report"]
    assert saved["val"]["accuracy"] == pytest.approx(chosen["val_accuracy"])
    assert provenance["val_accuracy"] == pytest.approx(chosen["val_accuracy"])


def test_courses_a_demo_drove_are_refused(demos, tmp_path, capsys):
    code = main(["learn", "train", *demos, *TINY, "--eval-courses", "5", "--eval-seed", "1000", "-o",
                 str(tmp_path / "m.npz")])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "random:1001" in err[0] and "--eval-seed" in err[0]


def test_seeds_of_edited_runs_are_found_in_their_sources():
    header = {"course": {"name": "merged"}, "edit": {"sources": [
        {"name": "demo-random-12-d0.5-s12", "edit": {"sources": [{"name": "demo-random-13-d0.5-s13"}]}}]}}
    assert used_course_seeds([header], ["demo-random-14-d0.5-s14.tdlog"]) == {12, 13, 14}


def test_keep_best_keeps_the_k_best_validations(demos):
    from trackd.learn.dataset import build_windows, read_runs
    from trackd.plugins import get_host

    runs = read_runs(demos)
    classes = get_host().primitives().num_classes
    tr = build_windows(runs[:2], mode="mobility", window=25, classes=classes)
    va = build_windows(runs[2:], mode="mobility", window=25, classes=classes)
    result = train(tr, va, TrainSettings(steps=50, hidden=8, val_every=10, patience=100, keep_best=2))
    history = {h["step"]: h["val_accuracy"] for h in result.history if "val_accuracy" in h}
    best = sorted(history.items(), key=lambda kv: (-kv[1], kv[0]))[:2]
    assert [(s, a) for s, a, _ in result.candidates] == best
    assert result.candidates[0][0] == result.report["best_step"]
