"""A LeRobotDataset directory → runs, so that ``trackd learn dataset|train DIR`` learns from a
dataset someone else recorded (``trackd log export --format lerobot`` writes them).

Each episode becomes a :class:`trackd.learn.dataset.Run` of ticks rebuilt from its frames: the
observation from ``observation.state``, the applied action from ``action``'s ``action_id``, the
mode from the frame's task, and the tick number, source and proposal from the ``trackd.*``
columns. Windows are then cut exactly as from the logs (a gap in ``trackd.tick`` breaks them).
A dataset without the ``trackd.*`` columns still reads: its frames count as consecutive ticks,
each one a demonstration (``teleop``), as LeRobot's recorded episodes are.

Only the v3.0 layout is read (``meta/info.json`` ``codebase_version`` "v3.0", parquet under
``data/``). Every problem is one line naming the file and what to do.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from trackd.errors import InputError
from trackd.inputfiles import DATASET, FileKind, read_regular
from trackd.learn.dataset import Run
from trackd.model.records import MODES, OBSERVATION_FEATURES, SOURCE_TELEOP, SOURCES, Tick

INFO_PATH = Path("meta") / "info.json"
TASKS_PATH = Path("meta") / "tasks.parquet"
EPISODES_DIR = Path("meta") / "episodes"
DATA_DIR = Path("data")
SUPPORTED_VERSION = "v3.0"
INFO = FileKind("LeRobot info.json", 4 << 20, "no meta/info.json: not a LeRobot dataset directory")
ACTION_ID = "action_id"
NO_PROPOSAL = -1


def _parquet(pa_parquet: Any, pa: Any, path: Path, columns: list[str] | None = None) -> Any:
    data = read_regular(path, DATASET)  # regular and bounded: a FIFO or /dev/zero is one line
    try:
        return pa_parquet.read_table(pa.BufferReader(data), columns=columns)
    except (pa.ArrowException, OSError, ValueError, KeyError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise InputError(f"{path}: not a readable parquet file ({first}); export the dataset again") from None


def _info(root: Path) -> dict[str, Any]:
    path = root / INFO_PATH
    try:
        info = json.loads(read_regular(path, INFO))
    except (ValueError, RecursionError) as exc:
        raise InputError(f"{path}: not JSON ({exc})") from None
    if not isinstance(info, dict) or not isinstance(info.get("features"), dict):
        raise InputError(f"{path}: no \"features\" object; not a LeRobot dataset's info.json")
    version = info.get("codebase_version")
    if version != SUPPORTED_VERSION:
        raise InputError(f"{path}: codebase_version {version!r}; trackd reads LeRobot's {SUPPORTED_VERSION} layout: "
                         "convert the dataset with LeRobot's converter first")
    return info


def _check_features(path: Path, features: dict[str, Any]) -> None:
    width = len(OBSERVATION_FEATURES)
    state = features.get("observation.state")
    if not isinstance(state, dict) or list(state.get("shape") or []) != [width]:
        raise InputError(f"{path}: features: observation.state must have shape [{width}] "
                         f"({', '.join(OBSERVATION_FEATURES)}), got {json.dumps(state)[:200]}")
    action = features.get("action")
    names = action.get("names") if isinstance(action, dict) else None
    if not isinstance(names, list) or ACTION_ID not in names:
        raise InputError(f"{path}: features: action has no {ACTION_ID!r} among its names ({json.dumps(names)[:200]}); "
                         "trackd learns the primitive's ID")


def _tasks(pq: Any, pa: Any, root: Path) -> dict[int, str]:
    """task_index → task text; LeRobot keeps the text as the table's (pandas) index column."""
    path = root / TASKS_PATH
    table = _parquet(pq, pa, path)
    text = [f.name for f in table.schema
            if f.name != "task_index" and (pa.types.is_string(f.type) or pa.types.is_large_string(f.type))]
    if "task_index" not in table.column_names or not text:
        raise InputError(f"{path}: expected a task_index column and the task text; got {', '.join(table.column_names)}")
    return dict(zip(table.column("task_index").to_pylist(), table.column(text[0]).to_pylist()))


def _episode_notes(pq: Any, pa: Any, root: Path) -> dict[int, dict[str, Any]]:
    """Per episode index, what the export recorded of its run (run id, files, what was skipped)."""
    notes: dict[int, dict[str, Any]] = {}
    wanted = ["episode_index", "trackd/run_id", "trackd/files", "trackd/skipped", "trackd/header"]
    for path in sorted((root / EPISODES_DIR).glob("*/*.parquet")):
        table = _parquet(pq, pa, path)
        present = [c for c in wanted if c in table.column_names]
        if "episode_index" not in present:
            raise InputError(f"{path}: no episode_index column; not a LeRobot episodes file")
        for row in table.select(present).to_pylist():
            notes[row["episode_index"]] = row
    return notes


def _number(path: Path, key: str, value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{path}: {where}: {key} is {value!r}, not a number")
    return float(value)


def read_dataset_dir(path: Path) -> list[Run] | None:
    """``path``'s episodes when it is a LeRobot dataset (a directory holding meta/info.json), else
    None: what :func:`trackd.learn.dataset.read_runs` takes as ``directory``."""
    return read_lerobot_runs(path) if (path / "meta" / "info.json").exists() else None


def read_lerobot_runs(root: str | Path) -> list[Run]:
    """The episodes of the dataset at ``root``, one run each, in episode order."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    root = Path(root)
    info = _info(root)
    features = info["features"]
    _check_features(root / INFO_PATH, features)
    action_names = [str(n) for n in features["action"]["names"]]
    fps = info.get("fps")
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not 0 < fps <= 1000:
        raise InputError(f"{root / INFO_PATH}: fps {fps!r} is not a rate in (0, 1000] Hz")
    tasks = _tasks(pq, pa, root)
    notes = _episode_notes(pq, pa, root)
    files = sorted((root / DATA_DIR).glob("*/*.parquet"))
    if not files:
        raise InputError(f"{root}: no data/*/*.parquet files; the dataset holds no frames")
    optional = ["trackd.tick", "trackd.t", "trackd.source", "trackd.proposed", "trackd.obs_age_s",
                "trackd.policy_latency_ms", "trackd.health", "timestamp", "frame_index"]
    frames: dict[int, list[dict[str, Any]]] = {}
    for path in files:
        table = _parquet(pq, pa, path)
        missing = [c for c in ("observation.state", "action", "episode_index", "task_index") if c not in table.column_names]
        if missing:
            raise InputError(f"{path}: no {', '.join(missing)} column; not a LeRobot data file")
        columns = ["observation.state", "action", "episode_index", "task_index"] + [c for c in optional if c in table.column_names]
        for row in table.select(columns).to_pylist():
            frames.setdefault(row["episode_index"], []).append({**row, "_file": path})
    runs = []
    names: set[str] = set()
    for episode in sorted(frames):
        note = notes.get(episode, {})
        run = _run(root, episode, frames[episode], tasks, action_names, note, fps)
        if run.name in names:
            run.name = f"{root.name}:episode-{episode:06d}"
        names.add(run.name)
        runs.append(run)
    return runs


def _run(root: Path, episode: int, rows: list[dict[str, Any]], tasks: dict[int, str], names: list[str],
         note: dict[str, Any], fps: float) -> Run:
    from trackd.log.lerobot_export import ACTION_NAMES, action_row

    action_column = names.index(ACTION_ID)
    # Where the action also holds its decomposition (an export's does), it must agree with the ID.
    decomposed = [(names.index(n), i) for i, n in enumerate(ACTION_NAMES) if n in names and n != ACTION_ID]
    rows.sort(key=lambda r: r.get("frame_index") if r.get("frame_index") is not None else 0)
    ticks = []
    width = len(OBSERVATION_FEATURES)
    for i, row in enumerate(rows):
        path, where = row["_file"], f"episode {episode} frame {i}"
        state = row["observation.state"]
        if not isinstance(state, list) or len(state) != width:
            raise InputError(f"{path}: {where}: observation.state holds {state!r}, expected {width} numbers")
        obs = [math.nan if v is None else _number(path, "observation.state", v, where) for v in state]
        action = row["action"]
        if not isinstance(action, list) or len(action) != len(names):
            raise InputError(f"{path}: {where}: action holds {action!r}, expected {len(names)} numbers "
                             f"({', '.join(names)})")
        applied = _number(path, "action.action_id", action[action_column], where)
        if not applied.is_integer() or applied < 0:
            raise InputError(f"{path}: {where}: action_id {applied!r} is not an action ID (an integer >= 0)")
        expected = action_row(int(applied))
        for column, i in decomposed:
            if action[column] != expected[i]:
                raise InputError(f"{path}: {where}: action {ACTION_NAMES[i]} is {action[column]!r} but action_id "
                                 f"{int(applied)} means {expected[i]:g}; the columns disagree, re-export the dataset")
        mode = tasks.get(row["task_index"])
        if mode not in MODES:
            raise InputError(f"{path}: {where}: task {mode!r} (task_index {row['task_index']}) is not a mission mode "
                             f"({', '.join(MODES)}); trackd learns one mode's policy from that mode's frames")
        source = row.get("trackd.source", SOURCE_TELEOP)
        if source not in SOURCES:
            raise InputError(f"{path}: {where}: trackd.source {source!r} is not one of {', '.join(SOURCES)}")
        proposed = row.get("trackd.proposed", NO_PROPOSAL)
        tick = row.get("trackd.tick", i)
        age = row.get("trackd.obs_age_s") or [0.0] * width
        t = row.get("trackd.t", row.get("timestamp", i / fps))
        ticks.append(Tick(
            t=_number(path, "trackd.t", t, where), tick=int(_number(path, "trackd.tick", tick, where)), mode=mode,
            obs=obs, obs_age_s=[math.nan if v is None else float(v) for v in age],
            proposed=None if proposed in (None, NO_PROPOSAL) else int(proposed), applied=int(applied),
            source=source, policy_latency_ms=float(row.get("trackd.policy_latency_ms") or 0.0),
            health=[h for h in str(row.get("trackd.health") or "").split(",") if h],
        ))
    files = note.get("trackd/files") or []
    name = str(files[0]) if files else f"{root.name}:episode-{episode:06d}"
    header = {**stored_header(note), "lerobot": {"dataset": str(root), "episode_index": episode}}
    header["run_id"] = str(note.get("trackd/run_id") or header.get("run_id") or f"{root.name}:episode-{episode:06d}")
    skipped = str(note.get("trackd/skipped") or "")
    return Run(name, header, list(ticks), [skipped] if skipped else [],
               f"recorded with damage: {skipped}" if skipped else "")


def stored_header(note: dict[str, Any]) -> dict[str, Any]:
    """The run's header as the export kept it (``trackd/header``, JSON); {} when absent or unreadable
    (a header only informs: provenance, and the courses a run drove on)."""
    try:
        header = json.loads(note.get("trackd/header") or "{}")
    except (ValueError, RecursionError):
        return {}
    return header if isinstance(header, dict) else {}


def read_headers(root: str | Path) -> list[dict[str, Any]]:
    """The stored header of each episode of the dataset at ``root`` (for the courses its runs drove)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    return [stored_header(note) for _, note in sorted(_episode_notes(pq, pa, Path(root)).items())]
