"""Logs → a LeRobotDataset (``trackd log export --format lerobot RUN... -o DIR``), v3.0 layout.

Each run is an episode (the files of one run, its segments, share a ``run_id`` and are given in
order), each policy tick a frame. ``observation.state`` is the policy's observation; ``action``
the applied primitive, as its ID and as its track/arm decomposition; the task is the tick's
mission mode. The other tick fields are kept under ``trackd.*``, where LeRobot's policies do not
take them for inputs or outputs (they read ``observation*`` and ``action*`` keys).

    DIR/meta/info.json                       codebase_version "v3.0", fps, robot_type, features
    DIR/meta/tasks.parquet                   task (index) -> task_index
    DIR/meta/episodes/chunk-000/file-000.parquet   one row per episode: its frames, tasks, stats
    DIR/meta/stats.json                      per feature: min, max, mean, std, count, q01…q99
    DIR/data/chunk-000/file-000.parquet      one row per frame

docs/lerobot.md describes every column and which LeRobot version read it back.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from trackd.errors import InputError, UsageError
from trackd.log import lerobot_stats
from trackd.log.format import json_safe
from trackd.log.reader import LogReader
from trackd.log.summary import skip_summary
from trackd.model.actions import Action
from trackd.model.records import OBSERVATION_FEATURES, Tick

CODEBASE_VERSION = "v3.0"
#: The policy tick's rate, [tick] rate_hz's default and every shipped controller's; a run whose
#: header names another rate exports at that one.
FPS = 10
ROBOT_TYPE = "trackd"
#: LeRobot's defaults (lerobot.datasets.utils), written to info.json as LeRobot writes them.
CHUNKS_SIZE = 1000
DATA_FILES_SIZE_IN_MB = 100
VIDEO_FILES_SIZE_IN_MB = 200
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
TASKS_PATH = "meta/tasks.parquet"
#: Frames per data file: far below the 100 MB LeRobot starts a new file at (a frame is ~150 B).
FRAMES_PER_FILE = 200_000

ACTION_NAMES = ("action_id", "track_left", "track_right", "arm")
NO_PROPOSAL = -1

#: The features of every export, in column order (LeRobot's five default features last, as it
#: orders them). Shapes are lists, as info.json holds them.
FEATURES: dict[str, dict[str, Any]] = {
    "observation.state": {"dtype": "float32", "shape": [len(OBSERVATION_FEATURES)], "names": list(OBSERVATION_FEATURES)},
    "action": {"dtype": "float32", "shape": [len(ACTION_NAMES)], "names": list(ACTION_NAMES)},
    "trackd.tick": {"dtype": "int64", "shape": [1], "names": None},
    "trackd.t": {"dtype": "float64", "shape": [1], "names": None},
    "trackd.source": {"dtype": "string", "shape": [1], "names": None},
    "trackd.proposed": {"dtype": "int64", "shape": [1], "names": None},
    "trackd.obs_age_s": {"dtype": "float32", "shape": [len(OBSERVATION_FEATURES)], "names": list(OBSERVATION_FEATURES)},
    "trackd.policy_latency_ms": {"dtype": "float32", "shape": [1], "names": None},
    "trackd.health": {"dtype": "string", "shape": [1], "names": None},
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}


def action_row(action_id: int) -> list[float]:
    """``action``'s values for an action ID: the ID, the track speeds (paper eq. 2), the arm primitive."""
    action = Action.from_id(action_id)
    left, right = action.motors()
    return [float(action_id), float(left), float(right), float(action.arm)]


@dataclass
class Episode:
    """One run's ticks, and what reading its files skipped."""

    files: list[str]
    run_id: str
    #: The first file's header (course, seed, config, edit history, provenance...).
    header: dict[str, Any] = field(default_factory=dict)
    ticks: list[Tick] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)

    @property
    def tick_hz(self) -> float:
        """The rate the run ticked at, from its header's config (the default when it names none)."""
        config = self.header.get("config")
        tick = config.get("tick") if isinstance(config, dict) else None
        rate = tick.get("rate_hz") if isinstance(tick, dict) else None
        return float(rate) if isinstance(rate, (int, float)) and not isinstance(rate, bool) else float(FPS)

    @property
    def missing_ticks(self) -> int:
        numbers = [t.tick for t in self.ticks]
        return sum(max(0, b - a - 1) for a, b in zip(numbers, numbers[1:]))


def read_episodes(paths: Sequence[str | Path], report: Callable[[LogReader], None] | None = None) -> list[Episode]:
    """The runs among ``paths``: consecutive files with one ``run_id`` are one run's segments (a
    file whose header was lost is a run of its own). ``report`` gets each file's reader once read."""
    episodes: list[Episode] = []
    for path in paths:
        reader = LogReader(path)
        ticks = [r for r in reader if isinstance(r, Tick)]
        if report is not None:
            report(reader)
        run_id = str(reader.header.get("run_id") or "")
        if not (episodes and run_id and episodes[-1].run_id == run_id):
            episodes.append(Episode([], run_id or f"file:{Path(path).name}", dict(reader.header)))
        episode = episodes[-1]
        episode.files.append(str(path))
        episode.ticks.extend(ticks)
        line = skip_summary(reader)
        if line:
            episode.skipped.append(f"{Path(path).name}: {line}")
    return episodes


def _frames(episode: Episode) -> dict[str, np.ndarray]:
    ticks = episode.ticks
    width = len(OBSERVATION_FEATURES)
    for t in ticks:
        if len(t.obs) != width or len(t.obs_age_s) != width:
            raise InputError(f"{episode.files[0]}: tick {t.tick} has {len(t.obs)} observation values and "
                             f"{len(t.obs_age_s)} ages, expected {width} ({', '.join(OBSERVATION_FEATURES)})")
        if t.applied < 0:
            raise InputError(f"{episode.files[0]}: tick {t.tick} applied action {t.applied}; action IDs are >= 0")
    t0 = ticks[0].t
    return {
        "observation.state": np.asarray([t.obs for t in ticks], dtype=np.float32).reshape(-1, width),
        "action": np.asarray([action_row(t.applied) for t in ticks], dtype=np.float32).reshape(-1, len(ACTION_NAMES)),
        "trackd.tick": np.asarray([t.tick for t in ticks], dtype=np.int64),
        "trackd.t": np.asarray([t.t for t in ticks], dtype=np.float64),
        "trackd.source": np.asarray([t.source for t in ticks], dtype=object),
        "trackd.proposed": np.asarray([NO_PROPOSAL if t.proposed is None else t.proposed for t in ticks], dtype=np.int64),
        "trackd.obs_age_s": np.asarray([t.obs_age_s for t in ticks], dtype=np.float32).reshape(-1, width),
        "trackd.policy_latency_ms": np.asarray([t.policy_latency_ms for t in ticks], dtype=np.float32),
        "trackd.health": np.asarray([",".join(t.health) for t in ticks], dtype=object),
        "timestamp": np.asarray([t.t - t0 for t in ticks], dtype=np.float32),
        "frame_index": np.arange(len(ticks), dtype=np.int64),
    }


@dataclass
class ExportSummary:
    out: Path
    episodes: int
    frames: int
    tasks: list[str]
    #: One line per run left out (no ticks) or exported with damage.
    notes: list[str]


def export_lerobot(paths: Sequence[str | Path], out: str | Path,
                   report: Callable[[LogReader], None] | None = None) -> ExportSummary:
    """Write the runs of ``paths`` to the dataset directory ``out`` (which must not exist, or be
    empty). It is written beside ``out`` and renamed into place, so a failed export leaves none."""
    import pyarrow as pa

    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise UsageError(f"{out}: exists and is not an empty directory; the dataset is written to a new one")
    notes: list[str] = []
    tasks: dict[str, int] = {}
    data: list[dict[str, Any]] = []
    rows: list[dict[str, Any]] = []
    exported: list[Episode] = []
    index = 0
    for episode in read_episodes(paths, report):
        where = ", ".join(Path(f).name for f in episode.files)
        if not episode.ticks:
            notes.append(f"{where}: no policy ticks; not an episode")
            continue
        frames = _frames(episode)
        modes = [t.mode for t in episode.ticks]
        for mode in modes:
            tasks.setdefault(mode, len(tasks))
        n = len(episode.ticks)
        number = len(rows)
        frames["episode_index"] = np.full(n, number, dtype=np.int64)
        frames["index"] = np.arange(index, index + n, dtype=np.int64)
        frames["task_index"] = np.asarray([tasks[m] for m in modes], dtype=np.int64)
        file_number = index // FRAMES_PER_FILE  # an episode lives in the file its first frame does
        chunk, file = divmod(file_number, CHUNKS_SIZE)
        stats = {key: lerobot_stats.episode_stats(frames[key]) for key, ft in FEATURES.items() if ft["dtype"] != "string"}
        row: dict[str, Any] = {
            "episode_index": number, "tasks": list(dict.fromkeys(modes)), "length": n,
            "data/chunk_index": chunk, "data/file_index": file,
            "dataset_from_index": index, "dataset_to_index": index + n,
        }
        for key, feature_stats in stats.items():
            row.update({f"stats/{key}/{k}": v for k, v in lerobot_stats.public(feature_stats).items()})
        row.update({"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
                    "trackd/run_id": episode.run_id, "trackd/files": [Path(f).name for f in episode.files],
                    "trackd/missing_ticks": episode.missing_ticks, "trackd/skipped": "; ".join(episode.skipped),
                    "trackd/header": json.dumps(json_safe(episode.header), sort_keys=True)})
        rows.append(row)
        exported.append(episode)
        data.append({"frames": frames, "stats": stats, "file": (chunk, file)})
        if episode.skipped or episode.missing_ticks:
            lost = f"{episode.missing_ticks} tick numbers missing" if episode.missing_ticks else "no tick missing"
            notes.append(f"{where}: episode {number} holds the {n} ticks that could be read ({lost}; "
                         f"{'; '.join(episode.skipped) or 'nothing skipped'})")
        index += n
    if not rows:
        raise InputError("no policy ticks in " + ", ".join(str(p) for p in paths) + "; nothing to export")
    fps = _one_rate(exported)

    staging = out.with_name(f".{out.name}.partial-{os.getpid()}")
    shutil.rmtree(staging, ignore_errors=True)
    try:
        _write(pa, staging, data, rows, tasks, fps)
        if out.exists():
            out.rmdir()
        staging.rename(out)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return ExportSummary(out, len(rows), index, list(tasks), notes)


def _arrow_type(pa: Any, feature: dict[str, Any]) -> Any:
    value = {"float32": pa.float32(), "float64": pa.float64(), "int64": pa.int64(), "string": pa.string()}[feature["dtype"]]
    return value if feature["shape"] == [1] else pa.list_(value, feature["shape"][0])


def _hf_features() -> str:
    """The ``huggingface`` schema metadata ``datasets`` writes, so that it reads the columns back
    with their types (``datasets.load_dataset("parquet", ...)`` and the hub's viewer)."""
    out: dict[str, Any] = {}
    for key, ft in FEATURES.items():
        value = {"dtype": ft["dtype"], "_type": "Value"}
        out[key] = value if ft["shape"] == [1] else {"feature": value, "length": ft["shape"][0], "_type": "List"}
    return json.dumps({"info": {"features": out}})


def _one_rate(episodes: list[Episode]) -> int:
    """The dataset's fps: LeRobot's is one integer for all its episodes."""
    rates = {e.tick_hz: e for e in episodes}
    if len(rates) > 1:
        named = ", ".join(f"{Path(e.files[0]).name} {rate:g} Hz" for rate, e in rates.items())
        raise UsageError(f"the runs ticked at different rates ({named}); a LeRobot dataset has one fps: "
                         "export each rate to a dataset of its own")
    (rate,) = rates
    if not rate.is_integer():
        raise UsageError(f"{episodes[0].files[0]}: ticked at {rate:g} Hz; a LeRobot dataset's fps is a whole number")
    return int(rate)


def _write(pa: Any, root: Path, data: list[dict[str, Any]], rows: list[dict[str, Any]], tasks: dict[str, int],
           fps: int) -> None:
    import pyarrow.parquet as pq

    schema = pa.schema([pa.field(k, _arrow_type(pa, ft)) for k, ft in FEATURES.items()],
                       metadata={"huggingface": _hf_features()})
    by_file: dict[tuple[int, int], list[dict[str, np.ndarray]]] = {}
    for item in data:
        by_file.setdefault(item["file"], []).append(item["frames"])
    for (chunk, file), episodes in by_file.items():
        path = root / DATA_PATH.format(chunk_index=chunk, file_index=file)
        path.parent.mkdir(parents=True, exist_ok=True)
        with pq.ParquetWriter(path, schema, compression="snappy") as writer:
            for frames in episodes:  # one row group per episode
                columns = [_column(pa, frames[k], schema.field(k).type) for k in FEATURES]
                writer.write_table(pa.Table.from_arrays(columns, schema=schema))

    episodes_path = root / EPISODES_PATH.format(chunk_index=0, file_index=0)
    episodes_path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(rows), episodes_path, compression="snappy")

    names = list(tasks)
    table = pa.table({"task_index": pa.array([tasks[n] for n in names], pa.int64()),
                      "task": pa.array(names, pa.string())})
    pq.write_table(table.replace_schema_metadata({"pandas": _pandas_index("task", pa.__version__)}), root / TASKS_PATH)

    features = list(FEATURES)
    stats = {key: lerobot_stats.public(lerobot_stats.aggregate([d["stats"][key] for d in data]))
             for key in features if key in data[0]["stats"]}
    info = {
        "codebase_version": CODEBASE_VERSION, "robot_type": ROBOT_TYPE,
        "total_episodes": len(rows), "total_frames": sum(r["length"] for r in rows), "total_tasks": len(tasks),
        "chunks_size": CHUNKS_SIZE, "data_files_size_in_mb": DATA_FILES_SIZE_IN_MB,
        "video_files_size_in_mb": VIDEO_FILES_SIZE_IN_MB, "fps": fps, "splits": {"train": f"0:{len(rows)}"},
        "data_path": DATA_PATH, "video_path": None, "features": FEATURES,
    }
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=4) + "\n")
    # Strict JSON but for a column that never held a finite value (NaN, as LeRobot writes it).
    (root / "meta" / "stats.json").write_text(json.dumps(stats, indent=4) + "\n")


def _column(pa: Any, values: np.ndarray, kind: Any) -> Any:
    if pa.types.is_fixed_size_list(kind):
        flat = pa.array(values.reshape(-1), kind.value_type)
        return pa.FixedSizeListArray.from_arrays(flat, kind.list_size)
    return pa.array(values.tolist() if values.dtype == object else values, kind)


def _pandas_index(column: str, pyarrow_version: str) -> str:
    """The ``pandas`` schema metadata that makes ``pandas.read_parquet`` return the tasks indexed
    by their text, as LeRobot reads them (``tasks.loc[task]``, ``tasks.iloc[i].name``)."""
    return json.dumps({
        "index_columns": [column],
        "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object",
                            "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": None},
            {"name": column, "field_name": column, "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
        ],
        "attributes": {}, "creator": {"library": "pyarrow", "version": pyarrow_version},
    })
