"""Logged runs become windows labelled with the human's action, split by mode and by run."""

import numpy as np
import pytest

from trackd.errors import InputError
from trackd.learn.dataset import WindowSet, build_windows, class_weights, read_run, split_runs
from trackd.model.records import Tick

from .conftest import demo_records, make_run, write_log


def test_windows_from_a_logged_run_hold_the_last_m_observations_and_the_teleop_action(tmp_path):
    records = demo_records(40)
    path = write_log(tmp_path / "run.tlog", records)
    run = read_run(path)
    ticks = [r for r in records if isinstance(r, Tick)]
    ws = build_windows([run], mode="mobility", window=5, classes=45)
    assert len(ws) == 36 and ws.x.shape == (36, 5, 4)
    np.testing.assert_allclose(ws.x[0], np.asarray([t.obs for t in ticks[:5]], np.float32))
    assert ws.y.tolist() == [t.applied for t in ticks[4:]]


def test_only_teleop_ticks_label_and_windows_stop_at_mode_changes_and_gaps():
    ticks = []
    for i in range(20):
        mode = "mobility" if i < 8 or i >= 12 else "manipulation"
        source = "policy" if i == 17 else "teleop"
        tick_no = i if i < 15 else i + 1  # a lost record between 14 and 16
        ticks.append(Tick(0.1 * i, tick_no, mode, [i, 0, 0, 50], [0] * 4, 5, 5, source))
    run = make_run()
    run.records = ticks
    ws = build_windows([run], mode="mobility", window=3, classes=45)
    ends = [int(x[-1, 0]) for x in ws.x]
    # segment 0..7: ends 2..7; segment 12..14: end 14; segment 15..19 (after the gap): 17..19 minus policy tick 17
    assert ends == [2, 3, 4, 5, 6, 7, 14, 18, 19]
    manip = build_windows([run], mode="manipulation", window=3, classes=45)
    assert [int(x[-1, 0]) for x in manip.x] == [10, 11]


def test_split_is_by_run_never_by_window():
    runs = [make_run(f"r{i}", seed=i, n=30) for i in range(4)]
    ws = build_windows(runs, mode="mobility", window=4, classes=45)
    train, val = split_runs(ws.runs, val_fraction=0.25, seed=3)
    assert len(val) == 1 and sorted(train + val) == [0, 1, 2, 3]
    tr, va = ws.subset(train), ws.subset(val)
    assert set(tr.run.tolist()).isdisjoint(va.run.tolist()) and len(tr) + len(va) == len(ws)
    assert split_runs(ws.runs, val_fraction=0.25, seed=3) == (train, val)  # seeded
    assert split_runs(ws.runs, val_names=["r2"]) == ([0, 1, 3], [2])
    assert split_runs(["only"]) == ([0], [])
    with pytest.raises(InputError, match="not among the runs"):
        split_runs(ws.runs, val_names=["nope"])


def test_class_weights_are_inverse_frequency_over_present_classes():
    w = class_weights(np.array([5, 5, 5, 1]), 9)
    assert w[5] == pytest.approx(4 / (2 * 3)) and w[1] == pytest.approx(4 / 2) and w[0] == 0


def test_action_outside_the_primitive_table_is_refused_with_its_tick():
    run = make_run(n=10)
    run.records[-1].applied = 50
    with pytest.raises(InputError, match="tick 9 applied action 50, outside the 45 classes"):
        build_windows([run], mode="mobility", window=3, classes=45)


def test_dataset_file_round_trips_and_bad_file_is_one_line(tmp_path):
    ws = build_windows([make_run(n=20)], mode="mobility", window=4, classes=45)
    ws.save(tmp_path / "d.npz")
    back = WindowSet.load(tmp_path / "d.npz")
    assert np.array_equal(back.x, ws.x) and back.window == 4 and back.runs == ["demo"]
    (tmp_path / "bad.npz").write_bytes(b"junk")
    with pytest.raises(InputError, match="not a readable dataset"):
        WindowSet.load(tmp_path / "bad.npz")
