"""Logged runs → training windows: m consecutive tick observations labelled with the human's action.

A window ends at a tick whose applied action came from teleop (``source == "teleop"``); its label
is that action's ID, its input the m observations up to and including that tick. Windows never
straddle a mode change (the daemon resets the policy there) nor a gap in tick numbers (records
lost from a damaged log), so each window is one the policy could have seen. Windows are split by
mode as the mission controller recorded it, and train/validation splits are by run: windows of
one run overlap, so a window-level split would leak the validation set into training.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from trackd.errors import InputError
from trackd.model.records import OBSERVATION_FEATURES, SOURCE_TELEOP, Event, Record, Tick


@dataclass
class Run:
    """One logged run in memory: its header and every record in file order."""

    name: str
    header: dict[str, Any]
    records: list[Record]
    #: What the reader could not recover (one line each), for reports.
    skipped: list[str] = field(default_factory=list)
    #: What the reader skipped, in one line ("" when nothing): see trackd.log.summary.skip_summary.
    skip_summary: str = ""

    @property
    def ticks(self) -> list[Tick]:
        return [r for r in self.records if isinstance(r, Tick)]

    @property
    def events(self) -> list[Event]:
        return [r for r in self.records if isinstance(r, Event)]

    @property
    def run_id(self) -> str:
        return str(self.header.get("run_id") or self.name)

    def digest(self) -> str:
        """A stable identity of the run's training content (for provenance)."""
        h = hashlib.sha256(self.run_id.encode())
        for t in self.ticks:
            h.update(json.dumps([t.tick, t.mode, t.obs, t.applied, t.source], allow_nan=True).encode())
        return h.hexdigest()[:16]


def read_run(path: str | Path) -> Run:
    """Read a run's log with :class:`trackd.log.reader.LogReader`: damaged frames are skipped
    (and said in ``skip_summary``); a bad record — an intact frame holding impossible fields — is
    refused with one line, since training on what such a writer logged would teach nonsense."""
    from trackd.log.reader import LogReader
    from trackd.log.summary import skip_summary

    reader = LogReader(path)
    records = list(reader)
    if reader.bad_records:
        first = reader.bad_records[0]
        more = f" (and {len(reader.bad_records) - 1} more)" if len(reader.bad_records) > 1 else ""
        raise InputError(f"{path}: {first}{more}; the run's writer logged impossible values: "
                         "fix the writer, or cut the run with a tool that rewrites it")
    return Run(Path(path).name, dict(reader.header), records, [str(s) for s in reader.skipped], skip_summary(reader))


def read_runs(paths: Iterable[str | Path], *, directory: Callable[[Path], list[Run] | None] | None = None) -> list[Run]:
    """Runs of log files. ``directory(path)``, when given, reads a path that is a dataset of its own
    (None: not one), e.g. :func:`trackd.learn.lerobot_dataset.read_dataset_dir`."""
    runs: list[Run] = []
    for p in paths:
        read = directory(Path(p)) if directory is not None else None
        if read is not None:
            runs.extend(read)
        else:
            runs.append(read_run(p))
    if not runs:
        raise InputError("no log files given; pass the runs to learn from")
    return runs


@dataclass
class WindowSet:
    """Windows of one mode. ``x``: (N, m, F) float32, ``y``: (N,) action IDs, ``run``: (N,) run index."""

    x: np.ndarray
    y: np.ndarray
    run: np.ndarray
    runs: list[str]
    mode: str
    window: int
    classes: int
    features: tuple[str, ...] = OBSERVATION_FEATURES
    run_digests: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.y.shape[0])

    def subset(self, run_indices: Sequence[int]) -> WindowSet:
        mask = np.isin(self.run, np.asarray(run_indices, dtype=self.run.dtype))
        return WindowSet(self.x[mask], self.y[mask], self.run[mask], self.runs, self.mode, self.window, self.classes,
                         self.features, self.run_digests)

    def class_counts(self) -> np.ndarray:
        return np.bincount(self.y, minlength=self.classes)

    def save(self, path: str | Path) -> None:
        meta = {"runs": self.runs, "mode": self.mode, "window": self.window, "classes": self.classes,
                "features": list(self.features), "run_digests": self.run_digests}
        np.savez(path, x=self.x, y=self.y, run=self.run, meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8))

    @classmethod
    def load(cls, path: str | Path) -> WindowSet:
        from trackd.inputfiles import DATASET, open_regular
        from trackd.npzinput import read_npz

        with open_regular(path, DATASET) as f:  # regular, bounded, every member bounded before it is read
            z = read_npz(f, path, "dataset file", max_members=8, max_bytes=DATASET.limit)
        try:
            meta = json.loads(z["meta"].tobytes().decode())
            return cls(z["x"], z["y"], z["run"], meta["runs"], meta["mode"], int(meta["window"]), int(meta["classes"]),
                       tuple(meta["features"]), meta.get("run_digests", []))
        except (ValueError, KeyError, TypeError, OverflowError, RecursionError) as exc:
            raise InputError(f"{path}: not a readable dataset file ({exc}); rebuild it with `trackd learn dataset`") from None


def segments(ticks: Sequence[Tick]) -> list[list[Tick]]:
    """Maximal stretches of consecutive tick numbers in one mode."""
    out: list[list[Tick]] = []
    for t in ticks:
        if out and out[-1][-1].mode == t.mode and t.tick == out[-1][-1].tick + 1:
            out[-1].append(t)
        else:
            out.append([t])
    return out


def build_windows(runs: Sequence[Run], *, mode: str, window: int, classes: int,
                  features: tuple[str, ...] = OBSERVATION_FEATURES) -> WindowSet:
    """Every teleop-labelled window of ``mode`` in ``runs``."""
    if window < 1:
        raise InputError(f"window must be >= 1, got {window}")
    xs: list[np.ndarray] = []
    ys: list[int] = []
    owners: list[int] = []
    width = len(features)
    for index, run in enumerate(runs):
        for seg in segments(run.ticks):
            if seg[0].mode != mode or len(seg) < window:
                continue
            for t in seg:
                if len(t.obs) != width:
                    raise InputError(f"{run.name}: tick {t.tick} has {len(t.obs)} observation values, expected {width} ({', '.join(features)})")
            obs = np.asarray([t.obs for t in seg], dtype=np.float32)
            for end in range(window - 1, len(seg)):
                t = seg[end]
                if t.source != SOURCE_TELEOP:
                    continue
                if not 0 <= t.applied < classes:
                    raise InputError(
                        f"{run.name}: tick {t.tick} applied action {t.applied}, outside the {classes} classes of the primitive table; "
                        "train with the table the run was recorded with"
                    )
                xs.append(obs[end - window + 1 : end + 1])
                ys.append(int(t.applied))
                owners.append(index)
    x = np.stack(xs) if xs else np.zeros((0, window, width), dtype=np.float32)
    return WindowSet(x, np.asarray(ys, dtype=np.int64), np.asarray(owners, dtype=np.int32), [r.name for r in runs],
                     mode, window, classes, features, [r.digest() for r in runs])


def require_windows(ws: WindowSet, runs: Sequence[Run]) -> WindowSet:
    """``ws`` when it holds a window; otherwise InputError saying, per run, why none was cut."""
    if len(ws):
        return ws
    reasons = []
    for run in runs:
        ticks = [t for t in run.ticks if t.mode == ws.mode]
        if not ticks:
            reasons.append(f"{run.name} has no {ws.mode} ticks")
            continue
        longest = max((len(seg) for seg in segments(run.ticks) if seg[0].mode == ws.mode), default=0)
        teleop = sum(1 for t in ticks if t.source == SOURCE_TELEOP)
        reasons.append(f"{run.name} has {len(ticks)} {ws.mode} ticks ({teleop} from teleop), "
                       f"at most {longest} consecutive")
    raise InputError(f"no windows: the window is {ws.window} consecutive {ws.mode} ticks ending in a teleop one; "
                     + "; ".join(reasons) + "; give longer teleop runs or a smaller --window")


def split_runs(runs: Sequence[str], *, val_fraction: float = 0.25, seed: int = 0,
               val_names: Sequence[str] = ()) -> tuple[list[int], list[int]]:
    """(train, validation) run indices. Never splits a run. One run: everything trains.

    ``val_names`` picks the validation runs by name; otherwise a seeded choice of
    ``round(val_fraction · runs)`` runs (at least one, leaving at least one to train on).
    """
    n = len(runs)
    if val_names:
        unknown = [v for v in val_names if v not in runs]
        if unknown:
            raise InputError(f"validation run {unknown[0]!r} is not among the runs given ({', '.join(runs)})")
        val = sorted(runs.index(v) for v in val_names)
        train = [i for i in range(n) if i not in val]
        if not train:
            raise InputError("every run is a validation run; leave at least one to train on")
        return train, val
    if n < 2 or val_fraction <= 0:
        return list(range(n)), []
    k = min(n - 1, max(1, round(val_fraction * n)))
    order = sorted(range(n), key=lambda i: hashlib.sha256(f"{seed}:{runs[i]}".encode()).hexdigest())
    val = sorted(order[:k])
    return [i for i in range(n) if i not in val], val


def class_weights(labels: np.ndarray, classes: int) -> np.ndarray:
    """Inverse-frequency weights (paper eq. 7): w_c = N / (K · n_c) over the K classes present, 0 elsewhere."""
    counts = np.bincount(labels, minlength=classes).astype(np.float64)
    present = counts > 0
    weights = np.zeros(classes)
    if present.any():
        weights[present] = counts.sum() / (present.sum() * counts[present])
    return weights


def normalisation(x: np.ndarray, fill: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-feature mean and std of training windows (non-finite readings as the model sees them)."""
    flat = x.reshape(-1, x.shape[-1]).astype(np.float64)
    if flat.shape[0] == 0:
        return np.zeros(x.shape[-1], np.float32), np.ones(x.shape[-1], np.float32)
    flat = np.where(np.isfinite(flat), flat, fill)
    std = flat.std(axis=0)
    std[std < 1e-6] = 1.0
    return flat.mean(axis=0).astype(np.float32), std.astype(np.float32)


#: How each feature of o_t changes when the world is mirrored left for right: yaw and roll change
#: sign (a turn or a roll to the left becomes one to the right), pitch and distance do not.
MIRROR_SIGNS = {"yaw_rel_deg": -1.0, "pitch_deg": 1.0, "roll_deg": -1.0, "distance_cm": 1.0}


def mirror_arms(names: Sequence[str]) -> tuple[int, ...]:
    """The arm primitive each one becomes in the mirror: ``X-left`` and ``X-right`` swap when both
    are in the table (recover-left, recover-right); every other primitive is its own mirror."""
    index = {name: i for i, name in enumerate(names)}
    twins = []
    for name in names:
        twin = name[:-4] + "right" if name.endswith("left") else name[:-5] + "left" if name.endswith("right") else name
        twins.append(index.get(twin, index[name]))
    return tuple(twins)


def mirrored(data: WindowSet, arms: Sequence[int]) -> WindowSet:
    """``data`` with its mirror image added (left for right): each window's yaw and roll negated,
    its label's steering reversed and its arm primitive swapped for its twin (:func:`mirror_arms`).
    The mirror of a demonstration is a demonstration of the mirrored course; a policy trained on
    both has no side it prefers."""
    from trackd.model.actions import CLASSES_PER_PRIMITIVE

    unknown = [f for f in data.features if f not in MIRROR_SIGNS]
    if unknown:
        raise InputError(f"mirroring: feature {unknown[0]!r} has no known mirror image (known: "
                         f"{', '.join(MIRROR_SIGNS)}); train without --mirror")
    if len(arms) * CLASSES_PER_PRIMITIVE != data.classes:
        raise InputError(f"mirroring: {len(arms)} arm primitives give {len(arms) * CLASSES_PER_PRIMITIVE} actions, "
                         f"the runs have {data.classes}; train with the action table they were recorded with")
    signs = np.asarray([MIRROR_SIGNS[f] for f in data.features], dtype=data.x.dtype)
    arm, rest = np.divmod(data.y, CLASSES_PER_PRIMITIVE)
    steer, move = np.divmod(rest, 3)
    y = np.asarray(arms, dtype=data.y.dtype)[arm] * CLASSES_PER_PRIMITIVE + (2 - steer) * 3 + move
    return WindowSet(np.concatenate([data.x, data.x * signs]), np.concatenate([data.y, y.astype(data.y.dtype)]),
                     np.concatenate([data.run, data.run]), data.runs, data.mode, data.window, data.classes,
                     data.features, data.run_digests)
