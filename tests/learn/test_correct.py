"""`trackd learn correct`: a policy drives a simulated course, an operator takes over for a while;
the ticks the operator drove become labels with the policy's own history as their windows, and
the policy trained on them by transfer from the one that drove predicts the operator's action."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest

from trackd.cli import main
from trackd.config import TeleopSection, load_config
from trackd.inference.policyfile import load_policy_file
from trackd.inference.sliding import window_logits
from trackd.interfaces import TeleopCommand
from trackd.learn.corrections import accepted_windows, count_corrections
from trackd.learn.dataset import build_windows, read_run
from trackd.model.actions import action_id
from trackd.model.records import SOURCE_TELEOP

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "trackd" / "data" / "policies" / "mobility.npz"
TURN_RIGHT = action_id(0, 1, 0)  # arm middle, steer right, no forward motion: turn in place
# No closed-loop gate here (tests/learn/test_correct_gate.py has it): these are about the windows.
QUICK = ["--steps", "60", "--no-progress", "--eval-courses", "0", "--val-fraction", "0"]


@dataclass
class Takeover:
    """The operator holds the dead-man from ``start`` to ``end`` (virtual seconds), steering ``action``."""

    action: int
    start: float
    end: float

    async def run(self) -> None:
        return None

    def poll(self, now: float) -> TeleopCommand | None:
        return TeleopCommand(self.action, deadman=True) if self.start <= now < self.end else None


def _drive(path: Path, takeover: Takeover | None) -> Path:
    """20 s of the shipped learned controllers on a course, logged as `trackd sim record` logs."""
    from trackd.log.header import make_header
    from trackd.log.writer import LogWriter
    from trackd.plugins import get_host
    from trackd.sim import build_world
    from trackd.sim.course_files import load_course
    from trackd.sim.session import assemble

    host = get_host()
    config = replace(load_config(ROOT / "etc" / "trackd-sim-learned.toml", host), teleop=TeleopSection(""))
    course = load_course("random:90001")
    world = build_world(course, 90001, primitives=host.primitives())
    with LogWriter(path, make_header(config, course=course.to_dict(), seed=90001, recorder="test")) as writer:
        run = assemble(world, config, emit=writer.write, host=host)
        run.controller.teleop = takeover
        try:
            run.run(max_time_s=20.0)
        finally:
            run.close()
    return path


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("corrections")
    return {"corrected": _drive(folder / "corrected.tdlog", Takeover(TURN_RIGHT, 6.0, 10.0)),
            "untouched": _drive(folder / "untouched.tdlog", None)}


def _corrected_windows(run_path: Path, m: int):
    ws = build_windows([read_run(run_path)], mode="mobility", window=m, classes=45)
    return ws


def _accuracy(policy_path: Path, ws) -> float:
    policy = load_policy_file(policy_path)
    return float((window_logits(policy.weights, ws.x).argmax(1) == ws.y).mean())


def test_the_operators_ticks_while_the_policy_drove_are_counted_as_corrections(runs):
    run = read_run(runs["corrected"])
    (who,) = count_corrections([run], "mobility").runs
    assert who.is_correction and who.takeovers == 1
    assert who.operator_ticks == 40 and dict(who.actions) == {TURN_RIGHT: 40}
    assert who.policy_ticks == sum(1 for t in run.ticks if t.source == "policy") > 100
    (plain,) = count_corrections([read_run(runs["untouched"])], "mobility").runs
    assert not plain.is_correction and plain.operator_ticks == 0


def test_correct_trains_from_the_policy_that_drove_toward_the_operators_labels(runs, tmp_path, capsys):
    new = tmp_path / "corrected.npz"
    code = main(["learn", "correct", str(runs["corrected"]), str(runs["untouched"]), "--init", str(SHIPPED),
                 "--out", str(new), *QUICK])
    assert code == 0
    out, err = capsys.readouterr()
    m = load_policy_file(SHIPPED).window
    ws = _corrected_windows(runs["corrected"], m)
    assert len(ws) == 40 and set(ws.y.tolist()) == {TURN_RIGHT}  # the policy's own history, the operator's labels
    run = read_run(runs["corrected"])
    first = next(i for i, t in enumerate(run.ticks) if t.source == SOURCE_TELEOP)
    assert np.array_equal(ws.x[0], np.asarray([t.obs for t in run.ticks[first - m + 1: first + 1]], dtype=np.float32))
    before, after = _accuracy(SHIPPED, ws), _accuracy(new, ws)
    assert after > before and after >= 0.9
    lines = out.splitlines()
    assert lines[0] == "corrections: 40 operator ticks in 1 takeover, per action:"
    assert lines[1].split() == ["7:middle/right/stop", "40"]
    assert lines[2].startswith("windows: 40 corrected (each an operator tick with the m - 1 ticks before it), 40 trained on")
    assert lines[3] == (f"accuracy on the corrected windows: {100 * before:.1f}% before ({SHIPPED}), "
                        f"{100 * after:.1f}% after ({new})")
    assert lines[-1].startswith(f"{new}: exported (sha256 ")
    assert err.splitlines() == [
        "trackd learn correct: untouched.tdlog: no operator ticks in mobility (201 driven by the policy); it adds no windows",
        f"trackd learn correct: only correction runs: the new policy learns only the corrected moments; give the demos "
        f"{SHIPPED} learned from too, or --accepted",
        "trackd learn correct: the demos and corrections lack a left turn, the mirror of a right turn: the new policy "
        "cannot learn it; demonstrate it too (`sim record --course teach` courses hold each skill to both sides)",
        f"trackd learn correct: not compared with {SHIPPED} in closed loop (--eval-courses 0): evaluate {new} beside "
        "it with `trackd sim eval` before you deploy it",
    ]
    new_policy, shipped = load_policy_file(new), load_policy_file(SHIPPED)
    assert (new_policy.mode, new_policy.window, new_policy.weights.hidden) == (shipped.mode, shipped.window, shipped.weights.hidden)
    provenance = new_policy.meta["provenance"]
    assert provenance["init_from"] == str(SHIPPED) and provenance["corrections"]["corrected_ticks"] == 40


def test_a_run_with_no_operator_ticks_is_one_line_and_exit_1(runs, tmp_path, capsys):
    code = main(["learn", "correct", str(runs["untouched"]), "--init", str(SHIPPED), "--out", str(tmp_path / "x.npz"), *QUICK])
    assert code == 1
    out, err = capsys.readouterr()
    assert out == ""
    assert err.splitlines() == [
        "trackd: error: untouched.tdlog: no mobility tick driven by an operator while a policy drove, nothing to correct; "
        "take over with the pad's dead-man (L1) or the keyboard (Enter) where the policy goes wrong, or record "
        "corrections with `trackd sim record --correct --config CONFIG`"
    ]
    assert not (tmp_path / "x.npz").exists()


def test_the_new_policy_keeps_the_size_of_the_one_it_corrects(runs, tmp_path, capsys):
    code = main(["learn", "correct", str(runs["corrected"]), "--init", str(SHIPPED), "--out", str(tmp_path / "x.npz"),
                 "--hidden", "32", *QUICK])
    assert code == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line == ("trackd: error: --hidden 32: the new policy keeps --init's LSTM layers, 2 x 64 units; "
                    "leave the size out")


def test_accepted_windows_are_the_ticks_the_policy_drove_labelled_with_its_own_action(runs):
    run = read_run(runs["corrected"])
    m = load_policy_file(SHIPPED).window
    ws = accepted_windows([run], [0], mode="mobility", window=m, classes=45)
    ticks = run.ticks
    ends = [i for i, t in enumerate(ticks) if i >= m - 1 and t.source == "policy"]
    assert len(ws) == len(ends) > 100  # one mobility stretch from the start: every policy tick after the first m - 1
    assert ws.y.tolist() == [ticks[i].applied for i in ends]
    assert np.array_equal(ws.x[-1], np.asarray([t.obs for t in ticks[ends[-1] - m + 1: ends[-1] + 1]], dtype=np.float32))


def test_with_accepted_the_policys_own_ticks_train_too_and_the_report_says_how_many(runs, tmp_path, capsys):
    new = tmp_path / "accepted.npz"
    assert main(["learn", "correct", str(runs["corrected"]), "--init", str(SHIPPED), "--out", str(new), "--accepted",
                 "--steps", "20", "--no-progress", "--eval-courses", "0", "--val-fraction", "0"]) == 0
    out, err = capsys.readouterr()
    windows = next(line for line in out.splitlines() if line.startswith("windows: "))
    assert windows == ("windows: 40 corrected (each an operator tick with the m - 1 ticks before it), 137 accepted "
                       "(the policy's own ticks), 177 trained on in all")
    # no warning that only corrections train: the accepted ticks carry what the policy did right
    assert err.splitlines() == [f"trackd learn correct: not compared with {SHIPPED} in closed loop (--eval-courses 0): "
                                f"evaluate {new} beside it with `trackd sim eval` before you deploy it"]
