"""The demonstrator as `trackd sim record`'s driver: idle where demos are cut, its mistakes marked."""

from __future__ import annotations

import pytest

from trackd.cli import main
from trackd.config import Config
from trackd.interfaces import MissionController, PluginContext
from trackd.learn.dataset import read_run
from trackd.log.reader import LogReader
from trackd.model.actions import IDLE_ID
from trackd.sim import build_world
from trackd.sim.demonstrator import DemonstratorOptions, DemoTeleop, make_teleop, trackd_register_teleops
from trackd.sim.mcu.world import WorldPort


def _marks(path):
    run = read_run(path)
    origin = min(r.t for r in run.records)
    return run, [(round(e.t - origin, 2), e.message) for e in run.events if e.kind == "mark"]


def test_record_drives_with_the_demonstrator_by_default(tmp_path, capsys):
    assert main(["sim", "record", "--course", "random", "--seed", "1001", "--runs", "2", "-o", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    names = sorted(p.name for p in tmp_path.iterdir())
    # --course random: each run on its own course, random:SEED+i
    assert names == ["demo-random-1001-d0.5-s1001.tdlog", "demo-random-1002-d0.5-s1002.tdlog"]
    assert "2 of 2 runs kept" in out and "min of driving" in out
    header = LogReader(tmp_path / names[0]).header
    assert header["expert"]["driver"] == "demonstrator"
    ticks = read_run(tmp_path / names[0]).ticks
    idle_spans = sum(1 for a, b in zip(ticks, ticks[1:]) if a.applied != IDLE_ID and b.applied == IDLE_ID)
    assert idle_spans >= 5  # pauses between manoeuvres, not only at the start and at the door
    assert 14 in {t.applied for t in ticks}  # braced cruising: arm back, forward


def test_oversteers_are_marked_at_idle_states_and_cut_by_their_marks(tmp_path, capsys):
    demos = tmp_path / "demos"
    assert main(["sim", "record", "--course", "random", "--seed", "1003", "--mistakes", "0.3", "-o", str(demos)]) == 0
    assert "over-steers marked" in capsys.readouterr().out
    path = demos / "demo-random-1003-d0.5-s1003.tdlog"
    run, marks = _marks(path)
    labels = [label for _, label in marks]
    assert labels and labels == ["oversteer", "ok"] * (len(labels) // 2)
    by_time = {round(t.t - min(r.t for r in run.records), 2): t for t in run.ticks}
    assert all(by_time[t].applied == IDLE_ID for t, _ in marks)  # a cut may go exactly there
    out = tmp_path / "cut.tdlog"
    assert main(["learn", "edit", str(path), "--cut-marks", "oversteer:ok", "-o", str(out)]) == 0
    assert f"{len(labels) // 2} marked spans oversteer:ok to cut" in capsys.readouterr().out
    assert len(read_run(out).ticks) < len(run.ticks)


def test_cut_marks_with_a_start_and_no_end_is_one_line(tmp_path, capsys):
    demos = tmp_path / "demos"
    assert main(["sim", "record", "--course", "random", "--seed", "1003", "--mistakes", "0.3", "-o", str(demos)]) == 0
    path = next(demos.iterdir())
    assert main(["learn", "edit", str(path), "--cut-marks", "ok:oversteer", "-o", str(tmp_path / "x.tdlog")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "has no 'oversteer' after it" in err[0]


def test_the_stock_expert_by_name(tmp_path):
    assert main(["sim", "record", "--driver", "expert", "--course", "paper-demo", "-o", str(tmp_path)]) == 0
    assert LogReader(tmp_path / "demo-paper-demo-s0.tdlog").header["expert"]["driver"] == "expert"


def test_correct_needs_learned_policies(tmp_path, capsys):
    assert main(["sim", "record", "--correct", "--course", "random", "-o", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--correct needs --config" in err[0]


def test_registered_as_a_teleop_source_that_reads_the_mode(sim_host):
    names = []
    trackd_register_teleops(lambda name, factory, **kw: names.append((name, factory, kw["options"])))
    assert names == [("demonstrator", make_teleop, DemonstratorOptions)]
    world = build_world("random:5", 5, primitives=sim_host.primitives())

    class Mission:
        mode = "manipulation"

    context = PluginContext(Config(), sim_host.primitives())
    context.provide(MissionController, Mission())
    context.provide(WorldPort, world)
    teleop = make_teleop(DemonstratorOptions(manipulation_window=4), context)
    assert isinstance(teleop, DemoTeleop)
    assert [teleop.poll(0.1 * i).action for i in range(3)] == [IDLE_ID] * 3  # the window fills first


def test_outside_the_simulator_it_says_so(sim_host):
    from trackd.errors import TrackdError

    with pytest.raises(TrackdError, match="needs the simulated world"):
        make_teleop(None, PluginContext(Config(), sim_host.primitives()))


def test_demos_are_recorded_under_a_timer_that_fits_the_delivery(tmp_path, capsys):
    from pathlib import Path

    assert main(["sim", "record", "--course", "random", "--seed", "1001", "-o", str(tmp_path / "a")]) == 0
    header = LogReader(tmp_path / "a" / "demo-random-1001-d0.5-s1001.tdlog").header
    assert header["config"]["mission"]["options"]["manipulation_s"] == 10.5  # 54 idle ticks, 5 s, one tick
    run = read_run(tmp_path / "a" / "demo-random-1001-d0.5-s1001.tdlog")
    assert 40 in {t.applied for t in run.ticks if t.mode == "manipulation"}  # delivered in manipulation
    etc = Path(__file__).resolve().parents[2] / "etc" / "trackd-sim.toml"  # its timer: 6 s
    capsys.readouterr()
    main(["sim", "record", "--config", str(etc), "--course", "random", "--seed", "1001", "-o", str(tmp_path / "b")])
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "manipulation_s = 6 ends manipulation before the demonstrator has delivered" in err[0]


def test_installed_a_config_can_name_it_as_its_teleop_source():
    # Registered through the trackd entry point, as any plugin distribution does.
    from trackd.plugins import get_host

    assert "demonstrator" in get_host().teleops().names()
