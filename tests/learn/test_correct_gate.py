"""`trackd learn correct` never makes a controller worse silently: it drives `--init` on the
scoring courses first, and writes `--out` only when a corrected checkpoint delivers on more of
them; otherwise one line, nothing written, exit 1."""

from __future__ import annotations

from pathlib import Path

import pytest

from trackd.cli import main
from trackd.inference.policyfile import load_policy_file

from .test_correct import SHIPPED, runs  # noqa: F401  (the module-scoped fixture of correction runs)

GATE = ["--steps", "20", "--val-every", "10", "--no-progress", "--eval-courses", "2", "--eval-seed", "71000"]


def test_a_round_that_does_not_beat_init_writes_nothing_and_exits_1(runs, tmp_path, capsys):  # noqa: F811
    new = tmp_path / "corrected.npz"
    code = main(["learn", "correct", str(runs["corrected"]), str(runs["untouched"]), "--init", str(SHIPPED),
                 "--out", str(new), *GATE])
    out, err = capsys.readouterr()
    assert "closed loop: " + str(SHIPPED) + " delivered on 2 of 2 courses random:71000 … 71001" in out
    # The shipped controller delivers on both: a corrected one can at best tie, which is no evidence.
    assert code == 1
    assert not new.exists()
    (line,) = [x for x in err.splitlines() if "closed loop" in x]
    assert line.startswith(f"trackd learn correct: no corrected checkpoint beat {SHIPPED} in closed loop: the best "
                           "delivered on ")
    # It delivered on both: the line says that no round can beat it there, and where one could.
    assert line.endswith(f"{SHIPPED} on 2; it delivered on every one, so nothing can beat it there: score on more "
                         f"or harder courses (--eval-courses 50, --eval-difficulty 1); {new} was not written, "
                         f"keep {SHIPPED}")
    assert "exported" not in out


def test_a_round_that_beats_init_is_written_with_both_scores(runs, tmp_path, capsys, monkeypatch):  # noqa: F811
    # Both are driven for real; the scores are then shifted so that the last checkpoint beats --init
    # (a corrected controller that truly delivers more needs minutes of training on real demos).
    import trackd.sim.scoring as scoring

    real_init, real_candidates = scoring.score_policy_file, scoring.score_candidates

    def init_that_never_delivers(path, **kw):
        score = real_init(path, **kw)
        assert Path(path).resolve() == SHIPPED.resolve() and score["courses"] == 2
        return {**score, "delivered": 0, "success_rate": 0.0}

    def last_candidate_delivers(*a, **kw):
        scores = real_candidates(*a, **kw)
        scores[-1] = {**scores[-1], "delivered": 1, "success_rate": 0.5}
        return scores

    monkeypatch.setattr(scoring, "score_policy_file", init_that_never_delivers)
    monkeypatch.setattr(scoring, "score_candidates", last_candidate_delivers)
    new = tmp_path / "corrected.npz"
    code = main(["learn", "correct", str(runs["corrected"]), str(runs["untouched"]), "--init", str(SHIPPED),
                 "--out", str(new), *GATE])
    out, err = capsys.readouterr()
    assert code == 0, err
    closed = load_policy_file(new).meta["provenance"]["closed_loop"]
    assert closed["init"]["delivered"] == 0 and closed["beats_init"] is True
    assert closed["chosen"]["delivered"] == 1 and closed["courses"] == 2 and closed["first_seed"] == 71000
    assert closed["exported_step"] == closed["scores"][-1]["step"]
    assert "best corrected checkpoint: the weights of step" in out
    assert f"{new}: exported (sha256 " in out


def test_the_gate_scores_both_on_courses_of_the_asked_difficulty(runs, tmp_path, capsys, monkeypatch):  # noqa: F811
    import trackd.sim.scoring as scoring

    asked: list[float] = []
    real_init, real_candidates = scoring.score_policy_file, scoring.score_candidates

    def init(path, **kw):
        asked.append(kw["difficulty"])
        return real_init(path, **kw)

    def candidates(*a, **kw):
        asked.append(kw["difficulty"])
        return real_candidates(*a, **kw)

    monkeypatch.setattr(scoring, "score_policy_file", init)
    monkeypatch.setattr(scoring, "score_candidates", candidates)
    main(["learn", "correct", str(runs["corrected"]), str(runs["untouched"]), "--init", str(SHIPPED),
          "--out", str(tmp_path / "x.npz"), *GATE, "--eval-courses", "1", "--eval-difficulty", "1"])
    assert asked == [1.0, 1.0]
    asked.clear()
    main(["learn", "correct", str(runs["corrected"]), str(runs["untouched"]), "--init", str(SHIPPED),
          "--out", str(tmp_path / "y.npz"), *GATE, "--eval-courses", "1", "--eval-difficulty", "0.5..1"])
    assert asked == [(0.5, 1.0), (0.5, 1.0)]  # a range: the controller and its candidates on the same courses


@pytest.mark.parametrize(("args", "message"), [
    (["--eval-courses", "-1"], "--eval-courses must be 0 or more, got -1"),
    (["--eval-difficulty", "2"], "--eval-difficulty must lie in 0..1, got 2"),
    (["--eval-difficulty", "1..0.5"], "--eval-difficulty 1..0.5: difficulties lie in 0..1, LO no more than HI"),
    (["--eval-difficulty", "hard"], "--eval-difficulty hard: expected a number in 0..1 or a range LO..HI, e.g. 0.5 or 0.3..1"),
    (["--val-fraction", "1.5"], "--val-fraction must be at least 0 and below 1, got 1.5"),
])
def test_bad_selection_options_are_one_line(runs, tmp_path, capsys, args, message):  # noqa: F811
    code = main(["learn", "correct", str(runs["corrected"]), "--init", str(SHIPPED), "--out", str(tmp_path / "x.npz"),
                 "--steps", "5", "--no-progress", *args])
    assert code == 2
    assert capsys.readouterr().err.strip() == f"trackd: error: {message}"


def test_the_scoring_courses_must_not_be_the_runs_own(runs, tmp_path, capsys):  # noqa: F811
    code = main(["learn", "correct", str(runs["corrected"]), "--init", str(SHIPPED), "--out", str(tmp_path / "x.npz"),
                 "--steps", "5", "--no-progress", "--eval-courses", "3", "--eval-seed", "90000"])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "random:90001" in err[0] and "were driven in the training runs" in err[0]
