"""``trackd log export --format lerobot``: the v3.0 layout LeRobot reads, each frame what
``trackd log cat`` says of its tick, and damage exported up to what could be read."""

import json
import math
import sys

import numpy as np
import pytest

from trackd.cli import main
from trackd.log.header import make_header
from trackd.log.lerobot_export import ACTION_NAMES, FEATURES, action_row
from trackd.log.lerobot_stats import QUANTILE_KEYS
from trackd.log.reader import LogReader
from trackd.log.writer import LogWriter
from trackd.model.actions import Action
from trackd.model.records import OBSERVATION_FEATURES, Event, Tick

from .records_for_tests import a_demo_run, a_run, one_of_each

pq = pytest.importorskip("pyarrow.parquet", reason="the lerobot extra (pyarrow) is not installed")


def write(path, records, tick_hz=None, **extra):
    header = make_header(None, **extra)
    if tick_hz is not None:
        header["config"] = {"tick": {"rate_hz": tick_hz}}
    with LogWriter(path, header) as writer:
        for record in records:
            writer.write(record)
    return path


def cat_ticks(capsys, *paths):
    assert main(["log", "cat", "--type", "tick", *map(str, paths)]) == 0
    return [json.loads(line) for line in capsys.readouterr().out.splitlines()]


def export(capsys, out, *paths):
    code = main(["log", "export", "--format", "lerobot", *map(str, paths), "-o", str(out)])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def frames(root):
    return pq.read_table(root / "data/chunk-000/file-000.parquet").to_pylist()


def episodes(root):
    return pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pylist()


def f32(x):
    return None if x is None else float(np.float32(x))


def same_f32(stored, logged):
    """A float32 column's value against the log's (null in log cat is NaN there)."""
    if logged is None:
        return stored is not None and math.isnan(stored)
    return stored == f32(logged)


@pytest.fixture
def three_runs(tmp_path):
    return [write(tmp_path / "demo.tdlog", a_demo_run(20.0)), write(tmp_path / "plain.tdlog", a_run(30)),
            write(tmp_path / "awkward.tdlog", one_of_each())]


def test_the_layout_and_info_are_lerobots_v3(tmp_path, capsys, three_runs):
    code, out, err = export(capsys, tmp_path / "ds", *three_runs)
    assert code == 0, err
    assert "3 episodes, 232 frames; tasks mobility, manipulation" in out
    root = tmp_path / "ds"
    assert sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file()) == [
        "data/chunk-000/file-000.parquet", "meta/episodes/chunk-000/file-000.parquet", "meta/info.json",
        "meta/stats.json", "meta/tasks.parquet"]
    info = json.loads((root / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 10 and info["robot_type"] == "trackd"
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (3, 232, 2)
    assert info["splits"] == {"train": "0:3"} and info["video_path"] is None
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    features = info["features"]
    assert features["observation.state"] == {"dtype": "float32", "shape": [4], "names": list(OBSERVATION_FEATURES)}
    assert features["action"] == {"dtype": "float32", "shape": [4],
                                  "names": ["action_id", "track_left", "track_right", "arm"]}
    assert list(features)[-5:] == ["timestamp", "frame_index", "episode_index", "index", "task_index"]
    # Only the policy's input and output carry LeRobot's policy prefixes.
    assert [k for k in features if k.startswith(("observation", "action"))] == ["observation.state", "action"]
    schema = pq.read_schema(root / "data/chunk-000/file-000.parquet")
    assert schema.names == list(FEATURES)
    assert json.loads(schema.metadata[b"huggingface"])["info"]["features"]["action"]["length"] == 4
    tasks = pq.read_table(root / "meta/tasks.parquet").to_pylist()
    assert tasks == [{"task_index": 0, "task": "mobility"}, {"task_index": 1, "task": "manipulation"}]
    pandas_meta = json.loads(pq.read_schema(root / "meta/tasks.parquet").metadata[b"pandas"])
    assert pandas_meta["index_columns"] == ["task"]  # LeRobot looks tasks up by their text


def test_every_frame_is_its_tick_as_log_cat_prints_it(tmp_path, capsys, three_runs):
    assert export(capsys, tmp_path / "ds", *three_runs)[0] == 0
    rows = frames(tmp_path / "ds")
    tasks = {r["task_index"]: r["task"] for r in pq.read_table(tmp_path / "ds/meta/tasks.parquet").to_pylist()}
    logged = [(i, tick) for i, path in enumerate(three_runs) for tick in cat_ticks(capsys, path)]
    assert len(rows) == len(logged) == 232
    first_t = {}
    for index, (row, (episode, tick)) in enumerate(zip(rows, logged)):
        first_t.setdefault(episode, (tick["t"], index))
        assert row["episode_index"] == episode and row["index"] == index
        assert row["frame_index"] == index - first_t[episode][1]
        assert all(same_f32(s, v) for s, v in zip(row["observation.state"], tick["obs"], strict=True))
        assert all(same_f32(s, v) for s, v in zip(row["trackd.obs_age_s"], tick["obs_age_s"], strict=True))
        action = Action.from_id(tick["applied"])
        assert row["action"] == [tick["applied"], *action.motors(), action.arm]
        assert tasks[row["task_index"]] == tick["mode"]
        assert row["trackd.tick"] == tick["tick"] and row["trackd.t"] == tick["t"]
        assert row["trackd.source"] == tick["source"]
        assert row["trackd.proposed"] == (-1 if tick["proposed"] is None else tick["proposed"])
        assert row["trackd.policy_latency_ms"] == f32(tick["policy_latency_ms"])
        assert row["trackd.health"] == ",".join(tick["health"])
        assert row["timestamp"] == f32(tick["t"] - first_t[episode][0])


def test_episodes_metadata_points_at_their_frames(tmp_path, capsys, three_runs):
    assert export(capsys, tmp_path / "ds", *three_runs)[0] == 0
    eps = episodes(tmp_path / "ds")
    assert [(e["episode_index"], e["length"], e["dataset_from_index"], e["dataset_to_index"]) for e in eps] == [
        (0, 200, 0, 200), (1, 30, 200, 230), (2, 2, 230, 232)]
    assert [e["tasks"] for e in eps] == [["mobility"], ["mobility"], ["mobility", "manipulation"]]
    assert all(e["data/chunk_index"] == e["data/file_index"] == 0 for e in eps)
    assert [e["trackd/files"] for e in eps] == [["demo.tdlog"], ["plain.tdlog"], ["awkward.tdlog"]]
    assert all(e["trackd/skipped"] == "" and e["trackd/missing_ticks"] == 0 for e in eps)
    keys = {k for k in eps[0] if k.startswith("stats/")}
    assert "stats/observation.state/q99" in keys and "stats/index/count" in keys
    assert not any(k.startswith(("stats/trackd.source/", "stats/trackd.health/")) for k in keys)  # strings: none


def test_stats_are_over_the_finite_values_and_weighted_by_count(tmp_path, capsys):
    # One sonar reading lost (NaN): it leaves distance's statistics, not the whole column.
    ticks = [Tick(0.1 * i, i, "mobility", [float(i), 1.0, -1.0, math.nan if i == 3 else 100.0 + i],
                  [0.0] * 4, None, 4, "teleop") for i in range(10)]
    a = write(tmp_path / "a.tdlog", ticks[:6])
    b = write(tmp_path / "b.tdlog", ticks[6:])
    assert export(capsys, tmp_path / "ds", a, b)[0] == 0
    stats = json.loads((tmp_path / "ds/meta/stats.json").read_text())  # strict JSON: no NaN
    state = stats["observation.state"]
    distance = [100.0 + i for i in range(10) if i != 3]
    assert state["count"] == [10]
    assert state["min"] == [0.0, 1.0, -1.0, 100.0] and state["max"] == [9.0, 1.0, -1.0, 109.0]
    assert state["mean"] == pytest.approx([4.5, 1.0, -1.0, np.mean(distance)])
    # E[x²] − E[x]² in float32, as LeRobot computes it: good to about 1e-5 of the value
    assert state["std"] == pytest.approx([np.std(np.arange(10)), 0.0, 0.0, np.std(distance)], rel=1e-4, abs=1e-6)
    # Each episode's quantiles from its histogram; the dataset's their count-weighted mean (LeRobot's).
    first, second = episodes(tmp_path / "ds")
    assert first["stats/observation.state/q50"][0] == pytest.approx(2.5, abs=0.6)  # 0..5
    assert state["q50"][0] == pytest.approx(
        (6 * first["stats/observation.state/q50"][0] + 4 * second["stats/observation.state/q50"][0]) / 10)
    assert first["stats/observation.state/mean"][3] == pytest.approx(np.mean([100, 101, 102, 104, 105]))
    assert set(stats) == {k for k, ft in FEATURES.items() if ft["dtype"] != "string"}
    assert all(set(s) == {"min", "max", "mean", "std", "count", *QUANTILE_KEYS} for s in stats.values())
    assert stats["index"]["min"] == [0] and stats["index"]["max"] == [9]  # integers stay integers
    assert stats["action"]["mean"] == [4.0, 0.0, 0.0, 0.0]


def test_segments_of_one_run_are_one_episode(tmp_path, capsys):
    records = a_run(20)
    first = write(tmp_path / "run.0.tdlog", records[:60], run_id="00000000000000aa", segment=0)
    second = write(tmp_path / "run.1.tdlog", records[60:], run_id="00000000000000aa", segment=1)
    other = write(tmp_path / "other.tdlog", a_run(5))
    code, out, _ = export(capsys, tmp_path / "ds", first, second, other)
    assert code == 0 and "2 episodes, 25 frames" in out
    eps = episodes(tmp_path / "ds")
    assert eps[0]["trackd/files"] == ["run.0.tdlog", "run.1.tdlog"] and eps[0]["length"] == 20
    assert eps[0]["trackd/run_id"] == "00000000000000aa"
    assert [r["trackd.tick"] for r in frames(tmp_path / "ds")][:20] == list(range(20))


def test_damage_exports_what_could_be_read_and_says_what_was_skipped(tmp_path, capsys):
    path = write(tmp_path / "torn.tdlog", a_run(40))
    data = bytearray(path.read_bytes())
    ticks_at = [offset for offset, record in LogReader(path).entries() if isinstance(record, Tick)]
    data[ticks_at[20] + 14 : ticks_at[20] + 20] = b"\xff" * 6  # flipped bytes in tick 20's frame
    path.write_bytes(bytes(data[:-7]))  # and a torn tail
    readable = cat_ticks(capsys, path)
    code, out, err = export(capsys, tmp_path / "ds", path)
    assert code == 0 and f"1 episodes, {len(readable)} frames" in out
    assert f"trackd log export: {path}: skipped " in err  # the reader's account, as npz and mcap give it
    note = next(line for line in err.splitlines() if "episode 0 holds" in line)
    missing = sum(b["tick"] - a["tick"] - 1 for a, b in zip(readable, readable[1:]))
    assert missing == 1 and len(readable) == 38 and f"{missing} tick numbers missing" in note and "torn.tdlog: skipped" in note
    assert [r["trackd.tick"] for r in frames(tmp_path / "ds")] == [t["tick"] for t in readable]
    (ep,) = episodes(tmp_path / "ds")
    assert ep["trackd/missing_ticks"] == missing and ep["trackd/skipped"].startswith("torn.tdlog: skipped ")


def test_a_run_without_ticks_is_left_out_and_said(tmp_path, capsys):
    empty = write(tmp_path / "events.tdlog", [Event(1.0, "mark", "nothing driven")])
    run = write(tmp_path / "run.tdlog", a_run(3))
    code, out, err = export(capsys, tmp_path / "ds", empty, run)
    assert code == 0 and "1 episodes, 3 frames" in out
    assert "events.tdlog: no policy ticks; not an episode" in err


@pytest.mark.parametrize("case", ["no-ticks", "not-empty", "a-file"])
def test_refusals_are_one_line_and_leave_nothing(tmp_path, capsys, case):
    out = tmp_path / "ds"
    logs = [write(tmp_path / "run.tdlog", a_run(3))]
    if case == "no-ticks":
        logs = [write(tmp_path / "events.tdlog", [Event(1.0, "mark", "x")])]
    elif case == "not-empty":
        out.mkdir()
        (out / "keep.txt").write_text("someone's")
    else:
        out.write_text("a file")
    code, _, err = export(capsys, out, *logs)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert ("nothing to export" if case == "no-ticks" else "is not an empty directory") in err
    assert not list(tmp_path.glob(".ds.partial-*"))
    if case == "not-empty":
        assert (out / "keep.txt").read_text() == "someone's"
    elif case == "no-ticks":
        assert not out.exists()


def test_an_empty_directory_is_filled(tmp_path, capsys):
    (tmp_path / "ds").mkdir()
    assert export(capsys, tmp_path / "ds", write(tmp_path / "run.tdlog", a_run(3)))[0] == 0
    assert (tmp_path / "ds/meta/info.json").exists()


def test_without_pyarrow_the_command_names_the_extra(tmp_path, capsys, monkeypatch):
    for name in [m for m in sys.modules if m == "pyarrow" or m.startswith("pyarrow.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "pyarrow", None)
    code, _, err = export(capsys, tmp_path / "ds", write(tmp_path / "run.tdlog", a_run(3)))
    assert code == 2 and "pip install 'trackd[lerobot]'" in err
    assert not (tmp_path / "ds").exists()


def test_action_decomposition_names_each_column():
    assert ACTION_NAMES == ("action_id", "track_left", "track_right", "arm")
    # 22: recover-left (arm 2), no steering, stop; 14: back (arm 1), forward
    assert [action_row(22), action_row(14)] == [[22.0, 0.0, 0.0, 2.0], [14.0, 1.0, 1.0, 1.0]]


def test_fps_is_the_rate_the_runs_ticked_at(tmp_path, capsys):
    fast = write(tmp_path / "fast.tdlog", a_run(5), tick_hz=20.0)
    assert export(capsys, tmp_path / "ds", fast)[0] == 0
    assert json.loads((tmp_path / "ds/meta/info.json").read_text())["fps"] == 20


@pytest.mark.parametrize("rates,expected", [
    ((10.0, 20.0), "the runs ticked at different rates (a.tdlog 10 Hz, b.tdlog 20 Hz); a LeRobot dataset has one fps"),
    ((12.5,), "ticked at 12.5 Hz; a LeRobot dataset's fps is a whole number"),
])
def test_rates_a_dataset_cannot_hold_are_refused(tmp_path, capsys, rates, expected):
    logs = [write(tmp_path / f"{name}.tdlog", a_run(3), tick_hz=rate)
            for name, rate in zip("ab", rates)]
    code, _, err = export(capsys, tmp_path / "ds", *logs)
    assert code == 2 and expected in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "ds").exists()
