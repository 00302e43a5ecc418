"""Evaluation: one policy configuration over many courses → success rate, failures by kind,
time to delivery. Course i of an evaluation from ``seed`` is ``random:(seed + i)`` (or the i-th
of the named courses, cycled), with sensor noise seeded alike, so an evaluation is repeatable.
"""

from __future__ import annotations

import statistics
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from trackd.config import Config
from trackd.sim.course import Course
from trackd.sim.course_files import load_course
from trackd.sim.generator import DEFAULT_DIFFICULTY, random_course
from trackd.sim.lockstep import CourseResult
from trackd.sim.session import run_course
from trackd.sim.world import FAILURES


@dataclass
class EvalReport:
    runs: list[CourseResult] = field(default_factory=list)

    @property
    def success_rate(self) -> float:
        return sum(r.success for r in self.runs) / len(self.runs) if self.runs else 0.0

    def failures(self) -> dict[str, int]:
        counts = Counter(r.outcome for r in self.runs if not r.success)
        return {kind: counts[kind] for kind in FAILURES if counts[kind]}

    def delivery_times(self) -> list[float]:
        return [r.delivered_at_s for r in self.runs if r.delivered_at_s is not None]

    def to_dict(self, *, runs: bool = True) -> dict[str, Any]:
        times = self.delivery_times()
        out: dict[str, Any] = {
            "courses": len(self.runs),
            "delivered": sum(r.success for r in self.runs),
            "success_rate": round(self.success_rate, 4),
            "failures": self.failures(),
            "time_to_delivery_s": None if not times else {
                "mean": round(statistics.fmean(times), 2),
                "median": round(statistics.median(times), 2),
                "min": round(min(times), 2),
                "max": round(max(times), 2),
            },
        }
        if runs:
            out["runs"] = [r.summary() for r in self.runs]
        return out

    def render(self) -> str:
        d = self.to_dict(runs=False)
        lines = [f"success rate: {d['success_rate']:.1%} ({d['delivered']}/{d['courses']} delivered)"]
        if d["failures"]:
            lines.append("failures: " + ", ".join(f"{k} {v}" for k, v in d["failures"].items()))
        else:
            lines.append("failures: none")
        t = d["time_to_delivery_s"]
        if t:
            lines.append(f"time to delivery: median {t['median']:.1f} s, mean {t['mean']:.1f} s "
                         f"(range {t['min']:.1f}–{t['max']:.1f} s)")
        return "\n".join(lines)


def eval_courses(n: int, seed: int, difficulty: float = DEFAULT_DIFFICULTY,
                 names: Sequence[str] = ()) -> list[tuple[Course, int]]:
    """The (course, sensor seed) pairs of an evaluation."""
    loaded = [load_course(name) for name in names]
    pairs = []
    for i in range(n):
        course = loaded[i % len(loaded)] if loaded else random_course(seed + i, difficulty)
        pairs.append((course, seed + i))
    return pairs


def evaluate(config: Config, n: int, seed: int = 0, difficulty: float = DEFAULT_DIFFICULTY,
             names: Sequence[str] = (), *, host: Any = None,
             progress: Callable[[int, CourseResult], None] | None = None) -> EvalReport:
    report = EvalReport()
    for i, (course, run_seed) in enumerate(eval_courses(n, seed, difficulty, names)):
        result = run_course(course, run_seed, config, host=host)
        report.runs.append(result)
        if progress is not None:
            progress(i, result)
    return report
