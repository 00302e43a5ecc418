"""``trackd learn dataset|train DIR``: a LeRobot dataset someone else recorded (exported with
``trackd log export --format lerobot``, or written by another tool) trains as its runs would."""

import json
import os

import numpy as np
import pytest

from trackd.cli import main
from trackd.learn.dataset import WindowSet, read_runs
from trackd.learn.lerobot_dataset import read_dataset_dir
from trackd.model.records import SOURCE_POLICY, Tick

from .conftest import demo_records, write_log

pa = pytest.importorskip("pyarrow", reason="the lerobot extra (pyarrow) is not installed")
pq = pytest.importorskip("pyarrow.parquet")

TINY = ["--window", "4", "--hidden", "12", "--batch", "32", "--lr", "1e-2", "--threads", "1", "--no-progress"]


def export(paths, out):
    assert main(["log", "export", "--format", "lerobot", *map(str, paths), "-o", str(out)]) == 0
    return out


@pytest.fixture
def logs(tmp_path):
    paths = []
    for i in range(3):
        records = sorted(demo_records(60, seed=i), key=lambda r: r.t)
        if i == 1:  # some ticks the policy drove, and a hole of lost ticks: windows stop at both
            records = [Tick(r.t, r.tick, r.mode, r.obs, r.obs_age_s, 5, r.applied, SOURCE_POLICY)
                       if isinstance(r, Tick) and 20 <= r.tick < 26 else r for r in records]
            records = [r for r in records if not (isinstance(r, Tick) and r.tick in (40, 41))]
        if i == 2:
            records += [Tick(6.0 + 0.1 * k, 60 + k, "manipulation", [0.0, 1.0, 2.0, 10.0], [0.0] * 4, None, 40, "teleop")
                        for k in range(8)]
        paths.append(write_log(tmp_path / f"run{i}.tlog", records))
    return paths


@pytest.mark.parametrize("mode,window", [("mobility", 4), ("manipulation", 3)])
def test_the_dataset_gives_the_windows_its_runs_give(tmp_path, capsys, logs, mode, window):
    root = export(logs, tmp_path / "ds")
    from_logs, from_dir = tmp_path / "logs.npz", tmp_path / "dir.npz"
    assert main(["learn", "dataset", *map(str, logs), "--mode", mode, "--window", str(window), "-o", str(from_logs)]) == 0
    assert main(["learn", "dataset", str(root), "--mode", mode, "--window", str(window), "-o", str(from_dir)]) == 0
    a, b = WindowSet.load(from_logs), WindowSet.load(from_dir)
    assert len(a) > 0 and np.array_equal(a.x, b.x) and np.array_equal(a.y, b.y) and np.array_equal(a.run, b.run)
    assert b.runs == a.runs == ["run0.tlog", "run1.tlog", "run2.tlog"]  # the runs keep their names


def test_the_runs_keep_their_ticks(tmp_path, logs):
    runs_from_logs = read_runs(logs)
    runs = read_runs([export(logs, tmp_path / "ds")], directory=read_dataset_dir)
    assert [r.run_id for r in runs] == [r.run_id for r in runs_from_logs]
    for run, original in zip(runs, runs_from_logs):
        assert [(t.tick, t.mode, t.applied, t.source, t.proposed, t.t) for t in run.ticks] == [
            (t.tick, t.mode, t.applied, t.source, t.proposed, t.t) for t in original.ticks]
        assert np.array_equal(np.float32([t.obs for t in run.ticks]), np.float32([t.obs for t in original.ticks]))
        assert run.header["lerobot"]["episode_index"] == runs.index(run)


def test_train_on_a_dataset_directory(tmp_path, capsys, logs):
    root = export(logs, tmp_path / "ds")
    policy = tmp_path / "policy.npz"
    code = main(["learn", "train", str(root), *TINY, "--steps", "10", "--val", "run2.tlog", "-o", str(policy)])
    assert code == 0, capsys.readouterr().err
    capsys.readouterr()
    assert main(["learn", "info", str(policy)]) == 0
    provenance = json.loads(capsys.readouterr().out)["provenance"]
    assert provenance["runs"] == ["run0.tlog", "run1.tlog"] and provenance["val_runs"] == ["run2.tlog"]


def test_a_dataset_and_log_files_together(tmp_path, capsys, logs):
    root = export(logs[:2], tmp_path / "ds")
    out = tmp_path / "d.npz"
    assert main(["learn", "dataset", str(root), str(logs[2]), "--window", "4", "-o", str(out)]) == 0
    assert WindowSet.load(out).runs == ["run0.tlog", "run1.tlog", "run2.tlog"]


def test_a_damaged_run_says_so_when_read_back(tmp_path, capsys, logs):
    data = bytearray(logs[0].read_bytes())
    logs[0].write_bytes(bytes(data[:-5]))  # torn tail
    root = export(logs, tmp_path / "ds")
    capsys.readouterr()
    assert main(["learn", "dataset", str(root), "--window", "4", "-o", str(tmp_path / "d.npz")]) == 0
    err = capsys.readouterr().err
    assert "trackd learn dataset: run0.tlog: recorded with damage: run0.tlog: skipped " in err


def write_foreign(root, *, version="v3.0", names=("action_id",), tasks=("mobility",), action=None, info=None, fps=10):
    """A dataset another tool wrote: LeRobot's columns only, no trackd.* ones."""
    (root / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
    (root / "data" / "chunk-000").mkdir(parents=True)
    n = 12
    features = {
        "observation.state": {"dtype": "float32", "shape": [4], "names": None},
        "action": {"dtype": "float32", "shape": [len(names)], "names": list(names)},
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": {"dtype": "int64", "shape": [1], "names": None},
        "episode_index": {"dtype": "int64", "shape": [1], "names": None},
        "index": {"dtype": "int64", "shape": [1], "names": None},
        "task_index": {"dtype": "int64", "shape": [1], "names": None},
    }
    (root / "meta" / "info.json").write_text(info if info is not None else json.dumps(
        {"codebase_version": version, "fps": fps, "robot_type": "other", "features": features}))
    rows = action or [[float(7 if i % 2 else 1)] + [0.0] * (len(names) - 1) for i in range(n)]
    table = pa.table({
        "observation.state": pa.array([[float(i), 0.0, 0.0, 100.0] for i in range(n)], pa.list_(pa.float32(), 4)),
        "action": pa.array(rows, pa.list_(pa.float32(), len(names))),
        "timestamp": pa.array([i / 10 for i in range(n)], pa.float32()),
        "frame_index": pa.array(list(range(6)) * 2, pa.int64()),
        "episode_index": pa.array([0] * 6 + [1] * 6, pa.int64()),
        "index": pa.array(range(n), pa.int64()),
        "task_index": pa.array([0] * n, pa.int64()),
    })
    pq.write_table(table, root / "data" / "chunk-000" / "file-000.parquet")
    pq.write_table(pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "__index_level_0__": list(tasks)}),
                   root / "meta" / "tasks.parquet")
    pq.write_table(pa.table({"episode_index": [0, 1], "length": [6, 6]}),
                   root / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    return root


def test_a_dataset_without_trackd_columns_is_demonstrations(tmp_path, capsys):
    root = write_foreign(tmp_path / "theirs")
    runs = read_runs([root], directory=read_dataset_dir)
    assert [r.name for r in runs] == ["theirs:episode-000000", "theirs:episode-000001"]
    assert all(t.source == "teleop" for r in runs for t in r.ticks)
    assert [t.tick for t in runs[1].ticks] == list(range(6)) and [t.applied for t in runs[1].ticks] == [1, 7] * 3
    out = tmp_path / "d.npz"
    assert main(["learn", "dataset", str(root), "--window", "3", "-o", str(out)]) == 0
    assert len(WindowSet.load(out)) == 2 * 4  # every frame from the third on ends a window


@pytest.mark.parametrize("case,expected", [
    ("no-info", "is a directory, not a regular file"),  # as for any directory that is not a dataset
    ("not-json", "meta/info.json: not JSON"),
    ("old-version", "codebase_version 'v2.1'; trackd reads LeRobot's v3.0 layout"),
    ("no-action-id", "action has no 'action_id' among its names"),
    ("no-fps", "fps None is not a rate in (0, 1000] Hz"),
    ("task-not-a-mode", "task 'pick up the cube' (task_index 0) is not a mission mode"),
    ("fractional-id", "action_id 1.5 is not an action ID"),
    ("decomposition-disagrees", "action track_left is 1.0 but action_id 1 means -1"),
    ("garbage-parquet", "file-000.parquet: not a readable parquet file"),
    ("fifo", "file-000.parquet: is a FIFO, not a regular file"),
])
def test_a_hostile_dataset_is_one_line(tmp_path, capsys, case, expected):
    root = tmp_path / "ds"
    if case == "no-info":
        root.mkdir()
    elif case == "not-json":
        write_foreign(root, info="{not json")
    elif case == "old-version":
        write_foreign(root, version="v2.1")
    elif case == "no-action-id":
        write_foreign(root, names=("x",))
    elif case == "no-fps":
        write_foreign(root, fps=None)
    elif case == "task-not-a-mode":
        write_foreign(root, tasks=("pick up the cube",))
    elif case == "fractional-id":
        write_foreign(root, action=[[1.5]] * 12)
    elif case == "decomposition-disagrees":  # 1: turn left in place, tracks (-1, 1)
        write_foreign(root, names=("action_id", "track_left", "track_right", "arm"), action=[[1.0, 1.0, 1.0, 0.0]] * 12)
    elif case == "garbage-parquet":
        write_foreign(root)
        (root / "data/chunk-000/file-000.parquet").write_bytes(b"PAR1 but not really")
    else:
        write_foreign(root)
        data = root / "data/chunk-000/file-000.parquet"
        data.unlink()
        os.mkfifo(data)
    code = main(["learn", "dataset", str(root), "--window", "3", "-o", str(tmp_path / "d.npz")])
    err = capsys.readouterr().err
    assert code == 2 and expected in err, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "d.npz").exists()


def test_courses_the_exported_runs_drove_are_refused_for_scoring(tmp_path, capsys):
    from trackd.log.header import make_header
    from trackd.log.writer import LogWriter

    path = tmp_path / "demo.tlog"  # the name says nothing of the course; the header does
    with LogWriter(path, make_header(None, course={"name": "random:1001"}, seed=1001)) as writer:
        for record in sorted(demo_records(60), key=lambda r: r.t):
            writer.write(record)
    root = export([path], tmp_path / "ds")
    (run,) = read_runs([root], directory=read_dataset_dir)
    assert run.header["course"] == {"name": "random:1001"} and run.header["seed"] == 1001
    capsys.readouterr()
    code = main(["learn", "train", str(root), *TINY, "--steps", "5", "--eval-courses", "5", "--eval-seed", "1000",
                 "-o", str(tmp_path / "m.npz")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "random:1001" in err[0] and "--eval-seed" in err[0]
