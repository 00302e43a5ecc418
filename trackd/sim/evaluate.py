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
from trackd.sim.generator import DEFAULT_DIFFICULTY, Difficulty, random_course, spread_difficulty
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


def eval_courses(n: int, seed: int, difficulty: Difficulty = DEFAULT_DIFFICULTY,
                 names: Sequence[str] = ()) -> list[tuple[Course, int]]:
    """The (course, sensor seed) pairs of an evaluation."""
    loaded = [load_course(name) for name in names]
    pairs = []
    for i in range(n):
        course = loaded[i % len(loaded)] if loaded else random_course(seed + i, spread_difficulty(difficulty, i, n))
        pairs.append((course, seed + i))
    return pairs


def evaluate(config: Config, n: int, seed: int = 0, difficulty: Difficulty = DEFAULT_DIFFICULTY,
             names: Sequence[str] = (), *, host: Any = None,
             progress: Callable[[int, CourseResult], None] | None = None, workers: int = 1) -> EvalReport:
    """``config`` on the courses of :func:`eval_courses`; ``progress(i, result)`` as each run ends.

    With ``workers`` > 1 the runs are shared among that many processes, each building its plugin
    host from the config's ``[plugins]`` (not ``host``). A run is a pure function of its course,
    seed and config, and the report keeps the courses' order, so it is the same for any
    ``workers``; only the order of the ``progress`` calls follows the runs' ends."""
    pairs = eval_courses(n, seed, difficulty, names)
    results: list[CourseResult | None] = [None] * len(pairs)
    if workers <= 1 or len(pairs) <= 1:
        for i, (course, run_seed) in enumerate(pairs):
            results[i] = run_course(course, run_seed, config, host=host)
            if progress is not None:
                progress(i, results[i])  # type: ignore[arg-type]
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        # spawn, not fork: a forked child would inherit the parent's threads' locks (a policy's
        # worker thread, torch's pools) in whatever state they were.
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=min(workers, len(pairs)), mp_context=context) as pool:
            futures = {pool.submit(_run_one, course, run_seed, config): i for i, (course, run_seed) in enumerate(pairs)}
            for future in as_completed(futures):
                i = futures[future]
                results[i] = future.result()
                if progress is not None:
                    progress(i, results[i])  # type: ignore[arg-type]
    return EvalReport([r for r in results if r is not None])


def _run_one(course: Course, seed: int, config: Config) -> CourseResult:
    """One run in a worker process, with the host the config's ``[plugins]`` ask for."""
    from trackd.plugins import get_host

    return run_course(course, seed, config, host=get_host(config.plugins.allow, config.plugins.deny))


class EvalProgress:
    """``sim eval``'s progress, by :class:`trackd.learn.report.ProgressBar`'s rule: on a terminal
    one line redrawn in place; into a file or a pipe a plain line every ``interval_s`` seconds
    (carriage returns would make such a log one unreadable line). :meth:`close` clears the line."""

    def __init__(self, total: int, stream: Any, *, interval_s: float = 5.0,
                 clock: Callable[[], float] | None = None) -> None:
        import time

        self.total = total
        self.stream = stream
        self.interval_s = interval_s
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self._clock = clock or time.monotonic
        self._start = self._clock()
        self._next_line = self._start + interval_s
        self.done = 0
        self.delivered = 0
        self._drawn = False

    def __call__(self, index: int, result: CourseResult) -> None:
        self.done += 1
        self.delivered += result.success
        now = self._clock()
        if self.tty:
            self.stream.write("\r\x1b[2K" + self.line(now))
            self._drawn = True
        elif now >= self._next_line:
            self._next_line = now + self.interval_s
            self.stream.write(self.line(now) + "\n")
        self.stream.flush()

    def line(self, now: float) -> str:
        elapsed = now - self._start
        left = ""
        if 0 < self.done < self.total:
            left = f", ~{elapsed / self.done * (self.total - self.done):.0f} s left"
        return (f"sim eval: {self.done}/{self.total} courses, {self.delivered} delivered, "
                f"{elapsed:.0f} s{left}")

    def close(self) -> None:
        if self._drawn:
            self.stream.write("\r\x1b[2K")
            self.stream.flush()
            self._drawn = False
