"""``trackd sim record|eval|show`` end to end, and their one-line errors."""

from __future__ import annotations

import json

import pytest

from trackd.cli import main
from trackd.log.reader import LogReader
from trackd.model.records import Tick


def test_record_writes_a_demonstration_log(tmp_path, capsys):
    assert main(["sim", "record", "--course", "paper-demo", "-o", str(tmp_path / "demos"), "--seed", "3"]) == 0
    path = tmp_path / "demos" / "demo-paper-demo-s3.tdlog"
    assert f"{path}: delivered" in capsys.readouterr().out
    reader = LogReader(path)
    assert reader.header["course"]["name"] == "paper-demo" and reader.header["seed"] == 3
    ticks = [r for r in reader if isinstance(r, Tick)]
    assert ticks and all(t.source == "teleop" for t in ticks)
    assert {40, 13, 14, 22, 31} <= {t.applied for t in ticks}  # deliver, arm back, both recoveries
    assert not reader.skipped


def test_record_several_runs_with_mistakes(tmp_path, capsys):
    assert main(["sim", "record", "--course", "random:2", "-o", str(tmp_path), "--runs", "2",
                 "--mistakes", "0.1"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demo-random-2-d0.5-s0.tdlog", "demo-random-2-d0.5-s1.tdlog"]


def test_record_on_teaching_courses_spreads_a_difficulty_range_over_the_runs(tmp_path, capsys):
    out = tmp_path / "demos"
    assert main(["sim", "record", "--course", "teach", "--seed", "5", "--runs", "2", "--difficulty", "0..0.2",
                 "-o", str(out)]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == ["demo-teach-5-d0-s5.tdlog", "demo-teach-6-d0.2-s6.tdlog"]
    header = LogReader(out / names[1]).header
    assert header["course"]["name"] == "teach-6-d0.2" and header["seed"] == 6
    sides = {f["side"] for f in header["course"]["feature"] if f["kind"] == "topple"}
    assert sides == {"left", "right"}


def test_eval_expert_prints_a_success_rate(capsys):
    assert main(["sim", "eval", "--policy", "expert", "-n", "3", "--seed", "10"]) == 0
    out = capsys.readouterr().out
    assert "success rate: 100.0% (3/3 delivered)" in out and "time to delivery" in out


def test_eval_json_reports_failures_by_kind(capsys):
    assert main(["sim", "eval", "--policy", "expert", "--option", "arm=false", "--course", "paper-demo",
                 "-n", "1", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["success_rate"] == 0.0 and report["failures"] == {"stalled": 1}
    assert report["runs"][0]["course"] == "paper-demo"


def test_eval_idle_policy_times_out(capsys):
    assert main(["sim", "eval", "--policy", "idle", "--course", "random:1:0", "-n", "1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["failures"] == {"timeout": 1}


def test_show_writes_a_png(tmp_path, capsys):
    out = tmp_path / "run.png"
    assert main(["sim", "show", "--course", "test-variants", "-o", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["sim", "show", "--course", "paper-demo", "--no-run", "-o", str(tmp_path / "c.png")]) == 0
    assert "driven by expert" in capsys.readouterr().out


def test_show_with_a_config_draws_that_configs_policies_not_the_expert(tmp_path, capsys):
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    config = (root / "etc" / "trackd-sim-learned.toml").read_text()
    config = config.replace('"../trackd/data/policies/', f'"{root}/trackd/data/policies/')
    path = tmp_path / "learned.toml"
    path.write_text(config)
    out = tmp_path / "run.png"
    assert main(["sim", "show", "--config", str(path), "--course", "random:90001", "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "driven by mobility=lstm, manipulation=lstm" in printed and "expert" not in printed


@pytest.mark.parametrize(("argv", "message"), [
    (["sim", "record", "--course", "nowhere", "-o", "x"], "unknown course 'nowhere'"),
    (["sim", "record", "-o", "x", "--runs", "0"], "--runs must be at least 1"),
    (["sim", "eval", "--policy", "nosuch", "-n", "1"], "unknown policy 'nosuch'"),
    (["sim", "eval", "--policy", "expert", "--option", "mistakes=7", "-n", "1"], "mistakes"),
    (["sim", "eval", "--policy", "expert", "--option", "novalue", "-n", "1"], "expected KEY=VALUE"),
    (["sim", "eval", "--difficulty", "3"], "--difficulty must lie in 0..1"),
    (["sim", "eval", "--difficulty", "0.8..0.5"], "LO no more than HI"),
    (["sim", "record", "-o", "x", "--difficulty", "0.5"], "--difficulty is for --course random or teach"),
    (["sim", "record", "-o", "x", "--course", "teach", "--difficulty", "hard"], "expected a number in 0..1 or a range"),
    (["sim", "record", "-o", "x", "--course", "random", "--difficulty", "0.9..0.2"], "LO no more than HI"),
    (["sim", "record", "-o", "x", "--course", "teach", "--difficulty", "0..1.5"], "difficulties lie in 0..1"),
    (["sim", "eval", "--config", "/nonexistent.toml"], "no such config file"),
])
def test_errors_are_one_line(argv, message, capsys):
    """One line per error, no traceback (a bad ``--policy`` or ``--option`` is wrong in both mode
    slots, and the assembly the daemon shares names each, as ``trackd config check`` does)."""
    assert main(argv) == 2
    lines = capsys.readouterr().err.splitlines()
    assert any(message in line for line in lines)
    assert lines and all(line.startswith("trackd: error: ") for line in lines)
    assert len(lines) == (2 if "--policy" in argv and "novalue" not in argv else 1)


def test_expert_outside_the_simulator_says_what_to_do():
    from trackd.config import Config
    from trackd.errors import TrackdError
    from trackd.interfaces import PluginContext
    from trackd.model.actions import PrimitiveTable
    from trackd_plugins.expert import make_teleop

    with pytest.raises(TrackdError, match='transport = "sim"'):
        make_teleop(None, PluginContext(Config(), PrimitiveTable.default()))


def test_eval_judges_the_configs_policies_not_its_teleop(tmp_path, capsys):
    config = tmp_path / "sim.toml"
    config.write_text('[policies.mobility]\nplugin = "idle"\n\n[teleop]\nsource = "expert"\n')
    assert main(["sim", "eval", "--config", str(config), "--course", "random:1:0", "-n", "1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["failures"] == {"timeout": 1}


def test_show_titles_the_picture_with_who_drove(tmp_path, monkeypatch):
    import trackd.sim.show as show

    titles = []
    monkeypatch.setattr(show, "render", lambda course, result, path, *, title=None: titles.append(title) or path)
    assert main(["sim", "show", "--course", "random:3", "-o", str(tmp_path / "a.png")]) == 0
    assert titles[0].startswith("random-3-d0.5: driven by expert: ")


def test_a_relative_option_path_is_the_command_lines_not_the_configs(tmp_path, monkeypatch, capsys):
    # --option model=FILE names a file as the shell sees it, wherever --config lives.
    import shutil
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    shutil.copy(root / "trackd" / "data" / "policies" / "mobility.npz", tmp_path / "mine.npz")
    monkeypatch.chdir(tmp_path)
    code = main(["sim", "eval", "--config", str(root / "etc" / "trackd-sim-learned.toml"), "--policy", "lstm",
                 "--option", 'model="mine.npz"', "--option", 'mode="mobility"', "-n", "1", "--course", "paper-demo"])
    out = capsys.readouterr()
    assert code in (0, 1), out.err
    assert "mine.npz" not in out.err


@pytest.mark.parametrize("course", ["random:919004", "random:919004:1"])
def test_show_of_a_random_course_draws_the_run_sim_eval_scored(tmp_path, capsys, course):
    # `sim eval --seed N` drives random:N with noise seed N; `sim show --course random:N` must draw
    # that run, not one with another noise seed (the default --seed 0 drew a different run).
    seed, *difficulty = course.split(":")[1:]
    argv = ["--difficulty", difficulty[0]] if difficulty else []
    assert main(["sim", "eval", "-n", "1", "--seed", seed, *argv, "--json"]) == 0
    (scored,) = json.loads(capsys.readouterr().out)["runs"]
    assert main(["sim", "show", "--course", course, "-o", str(tmp_path / "run.png")]) == 0
    shown = capsys.readouterr().out
    assert f": {scored['outcome']} in {scored['time_s']:.1f} s" in shown
    assert main(["sim", "show", "--course", course, "--seed", "0", "-o", str(tmp_path / "other.png")]) == 0
    other = capsys.readouterr().out
    assert other.split(": ", 1)[1] != shown.split(": ", 1)[1]  # so the default is what makes them agree


def test_record_keeps_the_runs_that_delivered_and_says_how_to_get_the_rest(tmp_path, capsys):
    # The demonstrator leaves the corridor of random:12 (a lockstep run is a function of its seed).
    out = tmp_path / "demos"
    code = main(["sim", "record", "--course", "random", "--seed", "10", "--runs", "3", "-o", str(out)])
    printed = capsys.readouterr()
    assert code == 0  # two good demos are a result
    assert sorted(p.name for p in out.iterdir()) == ["demo-random-10-d0.5-s10.tdlog", "demo-random-11-d0.5-s11.tdlog"]
    assert "demo-random-12-d0.5-s12.tdlog: left-corridor" in printed.out and "2 of 3 runs kept" in printed.out
    assert printed.err.strip().splitlines() == [
        f"trackd sim record: 1 run did not deliver and was not kept; for another in {out}, run the same command "
        "with --seed 13 --runs 1"]


def test_record_with_no_run_kept_exits_1(tmp_path, capsys):
    assert main(["sim", "record", "--course", "random", "--seed", "12", "--runs", "1", "-o", str(tmp_path / "d")]) == 1
    assert "0 of 1 runs kept" in capsys.readouterr().out


def test_an_option_value_nested_20000_deep_is_one_line(capsys):
    deep = "[" * 20000 + "]" * 20000
    assert main(["sim", "eval", "--policy", "expert", "--option", f"x={deep}", "-n", "1"]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith("trackd: error: --option x: nested deeper than 64 levels")
