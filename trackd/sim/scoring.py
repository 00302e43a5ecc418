"""Closed-loop scoring of trained checkpoints: which one actually delivers.

Per-tick validation accuracy does not predict driving: during development, controllers of similar
accuracy delivered on anywhere from 0 to 61% of courses. ``trackd learn train --eval-courses N``
therefore drives the best checkpoints by validation (``TOP_K`` of them) on N random courses whose
seeds no training run used, each in lockstep under the delivery state machine, and exports the
one that delivers most often (a tie goes to the better validation accuracy).

A candidate drives its own mode; the mission controller and the other mode's policy come from
``--eval-config`` (default: :func:`default_eval_config`, the shipped controllers on the
simulator).
"""

from __future__ import annotations

import re
import tempfile
from collections.abc import Callable, Iterable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import trackd
from trackd.config import Config, PolicySlot, load_config, parse_config
from trackd.errors import UsageError
from trackd.log.reader import read_log
from trackd.plugins import get_host
from trackd.sim.demonstrator import delivery_mission
from trackd.sim.generator import DEFAULT_DIFFICULTY, Difficulty

#: How many of the best checkpoints by validation accuracy ``--eval-courses`` drives.
TOP_K = 3
#: The first evaluation course of ``--eval-courses``: random:70000 on, far from the seeds the
#: guide's demonstrations and the reproduction use.
DEFAULT_EVAL_SEED = 70_000

_RANDOM_COURSE = re.compile(r"random[-:](\d+)")


def default_eval_config(host: Any = None) -> Config:
    """The simulator under the paper's delivery state machine with the controllers shipped in
    trackd/data/policies/ (as etc/trackd-sim-learned.toml, no teleop)."""
    shipped = Path(trackd.__file__).resolve().parent / "data" / "policies"
    mission = delivery_mission()
    data = {
        "mission": {"controller": mission.controller, "options": dict(mission.options)},
        "policies": {mode: {"plugin": "lstm", "options": {"model": str(shipped / f"{mode}.npz"), "mode": mode}}
                     for mode in ("mobility", "manipulation")},
    }
    return parse_config(data, "<trackd learn train --eval-courses>", host)


def used_course_seeds(headers: Iterable[dict[str, Any]], names: Iterable[str] = ()) -> set[int]:
    """Seeds of the random courses that runs were driven on: from each header's course, the names of
    the runs an edit was made from, and ``names`` (file names)."""
    seeds: set[int] = set()

    def scan(text: str) -> None:
        seeds.update(int(m) for m in _RANDOM_COURSE.findall(text))

    def walk_sources(edit: Any) -> None:
        for source in (edit or {}).get("sources", []) or []:
            scan(str(source.get("name", "")))
            walk_sources(source.get("edit"))

    for header in headers:
        course = header.get("course") or {}
        scan(str(course.get("name", "")) if isinstance(course, dict) else str(course))
        walk_sources(header.get("edit"))
    for name in names:
        scan(name)
    return seeds


def check_disjoint(used: set[int], first: int, n: int) -> None:
    overlap = sorted(used & set(range(first, first + n)))
    if overlap:
        raise UsageError(f"--eval-courses: courses random:{overlap[0]}"
                         + (f" (and {len(overlap) - 1} more)" if len(overlap) > 1 else "")
                         + " were driven in the training runs; give --eval-seed outside them "
                         f"(training used {min(used)}…{max(used)})")


def score_candidates(net: Any, candidates: Sequence[tuple[int, float, dict[str, Any]]], *, mode: str, table: Any,
                     config: Config, courses: int, seed: int, difficulty: Difficulty, host: Any = None,
                     say: Callable[[str], None] | None = None) -> list[dict[str, Any]]:
    """Each candidate (step, val accuracy, state dict), loaded into ``net`` and exported, drives
    ``config`` (its ``mode`` policy replaced) on random:SEED … SEED+N−1; one dict per candidate, in
    the order given, with its delivery rate and failures. ``net`` is left holding the last one."""
    from trackd.learn.export import export_policy
    from trackd.sim.evaluate import evaluate

    scores = []
    with tempfile.TemporaryDirectory(prefix="trackd-eval-") as tmp:
        for step, val_accuracy, weights in candidates:
            net.load_state_dict(weights)
            path = Path(tmp) / f"{mode}-step{step}.npz"
            export_policy(net, path, mode=mode, primitives=table, provenance={"step": step})
            slot = PolicySlot("lstm", {"model": str(path), "mode": mode})
            cfg = replace(config, policies={**config.policies, mode: slot})
            report = evaluate(cfg, courses, seed, difficulty, host=host)
            scores.append({"step": step, "val_accuracy": val_accuracy, "delivered": sum(r.success for r in report.runs),
                           "courses": courses, "success_rate": report.success_rate, "failures": report.failures()})
            if say is not None:
                say(f"closed loop: step {step} (val accuracy {100 * val_accuracy:.2f}%) delivered on "
                    f"{scores[-1]['delivered']} of {courses} courses")
    return scores


def score_policy_file(path: str, *, mode: str, config: Config, courses: int, seed: int, difficulty: Difficulty,
                      host: Any = None) -> dict[str, Any]:
    """The policy file at ``path`` driving ``config``'s ``mode`` on random:SEED … SEED+N−1, scored as
    :func:`score_candidates` scores a checkpoint: the baseline a retrained policy must beat."""
    from trackd.sim.evaluate import evaluate

    slot = PolicySlot("lstm", {"model": str(Path(path).resolve()), "mode": mode})
    report = evaluate(replace(config, policies={**config.policies, mode: slot}), courses, seed, difficulty, host=host)
    return {"delivered": sum(r.success for r in report.runs), "courses": courses,
            "success_rate": report.success_rate, "failures": report.failures()}


def best_by_delivery(scores: Sequence[dict[str, Any]]) -> int:
    """Index of the score that delivered most; a tie goes to the better validation accuracy."""
    return max(range(len(scores)), key=lambda i: (scores[i]["success_rate"], scores[i]["val_accuracy"], -i))


def closed_loop_config(paths: Sequence[str], names: Sequence[str], first: int, n: int, config_path: str | None,
                       host: Any = None) -> Config:
    """The config the checkpoints will drive under, checked before training: a bad ``--eval-config``
    or an overlap with the courses of the runs at ``paths`` is one line now, not after the training."""
    host = host or get_host()
    check_disjoint(used_course_seeds([read_log(path)[0] for path in paths], names), first, n)
    return load_config(config_path, host) if config_path else default_eval_config(host)


def select_by_delivery(result: Any, *, mode: str, table: Any, config: Config, courses: int, seed: int,
                       difficulty: Difficulty | None = None, host: Any = None,
                       say: Callable[[str], None] = print, chosen_as: str = "exported") -> dict[str, Any]:
    """Score ``result``'s candidates (a TrainResult) on ``courses`` courses from ``seed``; load the
    best by delivery into ``result.net`` and record the scores in ``result.report["closed_loop"]``."""
    if not result.candidates:
        raise UsageError("--eval-courses needs validation runs to pick checkpoints by (give several runs or --val)")
    say(f"closed loop: the {len(result.candidates)} best checkpoints by validation accuracy on {courses} "
        f"courses random:{seed} … {seed + courses - 1}")
    scores = score_candidates(result.net, result.candidates, mode=mode, table=table, config=config, courses=courses,
                              seed=seed, difficulty=DEFAULT_DIFFICULTY if difficulty is None else difficulty,
                              host=host, say=say)
    best = best_by_delivery(scores)
    result.net.load_state_dict(result.candidates[best][2])
    chosen = scores[best]
    closed = {"courses": courses, "first_seed": seed, "scores": scores, "exported_step": chosen["step"]}
    result.report["closed_loop"] = closed
    say(f"{chosen_as}: the weights of step {chosen['step']}, the best delivery rate: {chosen['delivered']} of "
        f"{chosen['courses']} courses ({100 * chosen['success_rate']:.0f}%), val accuracy "
        f"{100 * chosen['val_accuracy']:.2f}%")
    return closed
