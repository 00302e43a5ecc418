"""Stage 1 and 2 of the reproduction: record the paper's demonstrations, trim and merge them.

Training demos are recorded with the demonstrator's mistakes switched on; their over-steered
corrections are cut (idle to idle) and the short skill demos are merged with the long mobility
demo at idle states — the paper's "trimming and merging" — with ``trackd learn edit``'s own
functions. Validation demos are separate runs of the same kinds on other seeds, without mistakes.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from trackd.config import Config, MissionSection
from trackd_reproduction.courses import SKILLS, demo_course
from trackd_reproduction.record import Demo, last_idle_time, record_demo, relative_spans


@dataclass
class DemoSet:
    """Every recorded demo of one mission setup, by role."""

    train: list[Demo] = field(default_factory=list)
    val: list[Demo] = field(default_factory=list)

    def of(self, kinds: Sequence[str], role: str = "train") -> list[Demo]:
        demos = self.train if role == "train" else self.val
        return [d for d in demos if d.kind in kinds]

    def groups(self) -> list[DemoSet]:
        """One set per training seed: what one combined demo is merged from."""
        seeds = sorted({d.group for d in self.train})
        return [DemoSet([d for d in self.train if d.group == g], self.val) for g in seeds]

    def seeds(self) -> list[int]:
        return sorted({d.seed for d in self.train + self.val})


def record_set(config: Config, windows: Mapping[str, int], out: Path, kinds: Sequence[str], *,
               train_seeds: Sequence[int], val_seeds: Sequence[int], mistakes: float, host: Any,
               stock: bool = False, doors: int = 0) -> DemoSet:
    """Record ``kinds`` for each training seed (with mistakes) and validation seed (without), and
    ``doors`` door demos per training seed (seeds SEED·100 + 1 …)."""
    out.mkdir(parents=True, exist_ok=True)
    demos = DemoSet()
    for role, seeds, p in (("train", train_seeds, mistakes), ("val", val_seeds, 0.0)):
        for seed in seeds:
            for kind in kinds:
                if kind == "mobility" and role == "val" and seed != val_seeds[0]:
                    continue  # the long demo's course is fixed: one validation run of it is enough
                demo = _record_until_delivered(kind, seed, config, windows, out, p, host, stock)
                demo.group = seed
                (demos.train if role == "train" else demos.val).append(demo)
            for k in range(doors if role == "train" else 0):
                demo = _record_until_delivered("door", seed * 100 + 1 + k, config, windows, out, p, host, stock)
                demo.group = seed
                demos.train.append(demo)
    return demos


#: A failed demo is recorded again on the next seed (seed + RETRY_STRIDE), at most RETRIES times,
#: as an operator redoes a botched demonstration; the failed log is removed.
RETRIES = 4
RETRY_STRIDE = 1000


def _record_until_delivered(kind: str, seed: int, config: Config, windows: Mapping[str, int], out: Path, mistakes: float,
                            host: Any, stock: bool = False) -> Demo:
    from trackd.errors import TrackdError

    for attempt in range(RETRIES + 1):
        s = seed + attempt * RETRY_STRIDE
        demo = record_demo(kind, demo_course(kind, s), s, config, windows, out, mistakes=mistakes, host=host, stock=stock)
        if demo.result.success:
            return demo
        demo.path.unlink(missing_ok=True)
    raise TrackdError(f"demo {kind}: the demonstrator failed {RETRIES + 1} times (last: {demo.result.outcome}: "
                      f"{demo.result.reason}); a demo must deliver")


def door_runs(demos: DemoSet) -> list[Any]:
    """The door and manipulation demos of the training set: their mobility ticks (approach, stop,
    back away) join the mobility controller's data."""
    from trackd.learn.dataset import read_run

    return [read_run(d.path) for d in demos.of(["door", "manipulation"])]


def single_controller_config(config: Config) -> Config:
    """The ablation's mission: one controller for everything, no state machine."""
    return replace(config, mission=MissionSection("mobility-only", {}))


@dataclass
class Edited:
    run: Any
    path: Path
    operations: list[str]


def trimmed(demo: Demo, table: Any, *, keep_end: bool) -> tuple[Any, list[str]]:
    """The demo's run with its over-steers cut; unless ``keep_end``, it stops at its last idle state
    (the door and the backing away follow in the last demo of a merge)."""
    from trackd.learn.dataset import read_run
    from trackd.learn.edit import keep_span, remove_spans

    run = read_run(demo.path)
    ops = []
    spans = relative_spans(run, demo.mistake_spans)
    if spans:
        run = remove_spans(run, spans, table)
        ops.append(f"{demo.path.name}: cut {len(spans)} over-steered corrections "
                   + ", ".join(f"{a:.1f}–{b:.1f} s" for a, b in spans))
    if not keep_end:
        end = last_idle_time(run)
        run = keep_span(run, (0.0, end), table)
        ops.append(f"{demo.path.name}: kept 0–{end:.1f} s (to its last idle state)")
    return run, ops


def merge_demos(demos: Sequence[Demo], table: Any, path: Path) -> Edited:
    """Trim each demo, merge them in order at idle states, write the result as a log."""
    from trackd.learn.edit import merge_runs, write_run

    pieces, operations = [], []
    for i, demo in enumerate(demos):
        run, ops = trimmed(demo, table, keep_end=i == len(demos) - 1)
        pieces.append(run)
        operations.extend(ops)
    merged = merge_runs(pieces, table=table) if len(pieces) > 1 else pieces[0]
    operations.append("merged at idle states: " + " + ".join(d.path.name for d in demos))
    path.parent.mkdir(parents=True, exist_ok=True)
    write_run(merged, str(path))
    from trackd.learn.dataset import read_run

    return Edited(read_run(path), path, operations)


def merge_each(demos: DemoSet, order: Callable[[DemoSet], list[Demo]], table: Any, folder: Path, name: str) -> list[Edited]:
    """One merged demo per training seed (each ends at the door, so each holds a delivery and the
    backing away that only a demo's end has)."""
    return [merge_demos(order(group), table, folder / f"{name}-{i + 1}.tdlog") for i, group in enumerate(demos.groups())]


def mobility_order(demos: DemoSet, skills: Sequence[str] = SKILLS) -> list[Demo]:
    """The merge order: the short skill demos, then the long mobility demo (which ends at the door)."""
    return demos.of(skills) + demos.of(["mobility"])
