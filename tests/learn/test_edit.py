"""Cutting and merging demos only at idle states, with provenance in the new header."""

import pytest

from trackd.errors import InputError, UsageError
from trackd.learn.dataset import read_run
from trackd.learn.edit import keep_span, merge_runs, parse_span, remove_spans, write_run
from trackd.model.actions import IDLE_ID
from trackd.model.records import Event, Tick

from .conftest import make_run


def idle_run():
    """40 ticks: idle 0–0.9 s, forward 1.0–1.9 s, idle 2.0–2.9 s, forward 3.0–3.9 s; marks."""
    run = make_run(n=1)
    recs = []
    for i in range(40):
        applied = 5 if 10 <= i < 20 or i >= 30 else IDLE_ID
        recs.append(Tick(0.1 * i, i, "mobility", [i, 0, 0, 100], [0] * 4, None, applied, "teleop"))
    recs += [Event(0.95, "mark", "bad"), Event(2.05, "mark", "good"), Event(2.5, "mark", "bad")]
    run.records = sorted(recs, key=lambda r: r.t)
    return run


def test_cut_between_idle_states_removes_the_span_and_closes_the_gap():
    run = idle_run()
    out = remove_spans(run, [parse_span(run, "0.5:2.5")])
    ticks = out.ticks
    assert [t.obs[0] for t in ticks] == list(range(0, 5)) + list(range(25, 40))
    assert [t.tick for t in ticks] == list(range(20))
    assert ticks[5].t == pytest.approx(0.5)  # later records shifted back by the cut's length
    assert out.header["edit"]["operations"] == ["cut 0.5:2.5"]
    assert out.header["edit"]["sources"][0]["run_id"] == "demo" and out.header["run_id"] != "demo"
    assert [e.message for e in out.events] == ["bad"]  # the marks inside the span are gone


def test_cut_by_mark_labels():
    run = idle_run()
    assert parse_span(run, "@bad:@good") == pytest.approx((0.95, 2.05))
    assert parse_span(run, "@bad#2:") == (2.5, float("inf"))
    with pytest.raises(InputError, match="no mark 'missing'.*bad, good"):
        parse_span(run, "@missing:3")


def test_cut_with_a_non_idle_end_is_refused_naming_the_action():
    run = idle_run()
    with pytest.raises(InputError, match=r"refusing to cut at 1.50 s.*tick 15 applied action 5:middle/none/forward"):
        from trackd.model.actions import PrimitiveTable

        remove_spans(run, [(1.5, 2.5)], PrimitiveTable.default())
    with pytest.raises(InputError, match="not idle"):
        remove_spans(run, [(0.5, 3.5)])


def test_bad_span_syntax_is_a_usage_error():
    run = idle_run()
    for spec in ("12", "3:1", "a:b"):
        with pytest.raises(UsageError):
            parse_span(run, spec)


def test_keep_span_extracts_a_short_demo():
    run = idle_run()
    out = keep_span(run, (0.5, 2.5))
    assert [t.obs[0] for t in out.ticks] == list(range(5, 25))
    with pytest.raises(InputError, match="not idle"):
        keep_span(run, (1.0, 2.5))


def test_merge_appends_runs_at_idle_joints_and_records_both_sources(tmp_path):
    a, b = make_run("a", n=20, seed=1), make_run("b", n=20, seed=2)
    out = merge_runs([a, b])
    ticks = out.ticks
    assert len(ticks) == 40 and [t.tick for t in ticks] == list(range(40))
    assert all(t2.t > t1.t for t1, t2 in zip(ticks, ticks[1:]))
    assert [s["name"] for s in out.header["edit"]["sources"]] == ["a", "b"]
    write_run(out, str(tmp_path / "merged.tlog"))
    back = read_run(tmp_path / "merged.tlog")
    assert len(back.ticks) == 40 and back.header["edit"]["operations"] == ["merge a + b"]


def test_merge_refuses_a_joint_that_is_not_idle():
    a = make_run("a", n=20, idle_ends=False, seed=1)
    b = make_run("b", n=20, seed=2)
    with pytest.raises(InputError, match="a: refusing to merge b after its end"):
        merge_runs([a, b])


def test_snap_moves_a_non_idle_cut_end_to_the_nearest_idle_state_and_says_how_far():
    from trackd.learn.edit import snap_span

    run = idle_run()
    span, notes = snap_span(run, parse_span(run, "1.3:2.5"))  # 1.3 s is driving forward
    assert span == pytest.approx((0.9, 2.5))  # idle ticks at 0.9 and 2.0: 0.9 is nearer
    assert notes == ["demo: span start 1.30 s moved to the idle state at 0.90 s (-0.40 s)"]
    out = remove_spans(run, [span])  # and the snapped cut is one the refusing check accepts
    assert all(t.applied == IDLE_ID for t in out.ticks[8:11])


def test_snap_leaves_idle_ends_alone_and_refuses_a_span_that_snaps_to_nothing():
    from trackd.learn.edit import snap_span

    run = idle_run()
    assert snap_span(run, (0.5, 2.5)) == ((0.5, 2.5), [])
    with pytest.raises(InputError, match="snaps to an empty span"):
        snap_span(run, (1.2, 1.3))


def test_snap_trims_a_merge_joint_back_to_the_last_idle_state(tmp_path):
    from trackd.learn.edit import snap_joint_ends

    run = idle_run()  # ends driving forward (3.0–3.9 s)
    trimmed, notes = snap_joint_ends(run, start=False, end=True)
    assert trimmed.ticks[-1].applied == IDLE_ID and trimmed.ticks[-1].t == pytest.approx(2.9)
    assert notes == ["demo: joint moved to its last idle state at 2.90 s (removed 1.00 s)"]
    merged = merge_runs([trimmed, idle_run()])  # accepted now
    assert len(merged.ticks) == 30 + 40
