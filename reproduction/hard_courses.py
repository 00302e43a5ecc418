"""The hard-course table of docs/results.md: the shipped controllers, the demonstrator they were
taught by, and the scripted expert on the same unseen random courses, difficulties 0.5, 0.8 and
1.0, on three seed sets of their own.

The demonstrator (trackd.sim.demonstrator, the driver of every demo and correction) steers on what
the robot senses, the IMU's yaw with its drift; the expert also reads the robot's true lateral
position, which no sensor of the paper's robot measures. So the demonstrator's row is the teacher's
rate, what imitation of the robot's own observations aims at, and the expert's is not.

``trackd reproduce --hard-courses`` (``make reproduce-hard``) drives all three in lockstep through
``trackd sim eval``'s function (:func:`trackd.sim.evaluate.evaluate`), writes
``docs/results/hard-courses.json`` and the page's hard-course block; ``make reproduce`` writes the
same block from the saved file, so the two commands agree on the page. The seed sets were chosen
for this table: no demonstration, correction, selection or scoring course of the pipeline, the
guide or a test uses them. A run is a function of its course and seed, so the table is the same for
any number of worker processes.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

FORMAT = "trackd-hard-courses/1"
DIFFICULTIES = (0.5, 0.8, 1.0)
#: First courses of the three seed sets: random:SEED … SEED+N−1 at each difficulty.
SEED_SETS = (401_000, 502_000, 603_000)
COURSES_PER_SET = 40
DRIVERS = ("learned", "demonstrator", "expert")
DRIVER_NAMES = {"learned": "shipped controllers", "demonstrator": "demonstrator (the teacher)",
                "expert": "scripted expert"}
BEGIN, END = "<!-- hard-courses:begin (make reproduce-hard) -->", "<!-- hard-courses:end -->"


def _driver_config(config_path: str, driver: str) -> Any:
    from trackd.config import load_config
    from trackd.plugins import get_host
    from trackd.sim.session import sim_config

    config = sim_config(load_config(config_path, get_host()), teleop="")
    # The others beside: the same mission, rates and filters; the expert in every mode, or the
    # demonstrator at the sticks (as `trackd sim record` drives it) over idle policies.
    if driver == "expert":
        return sim_config(config, policy="expert")
    if driver == "demonstrator":
        return sim_config(config, policy="idle", teleop="demonstrator")
    return config


def _job(config_path: str, driver: str, difficulty: float, seed: int, n: int) -> dict[str, Any]:
    from trackd.sim.evaluate import evaluate

    report = evaluate(_driver_config(config_path, driver), n, seed, difficulty)
    return {"driver": driver, "difficulty": difficulty, "seed": seed, "courses": n,
            "delivered": sum(r.success for r in report.runs), "failures": report.failures()}


def run_hard_courses(config_path: Path, *, courses: int = COURSES_PER_SET, seed_sets: Sequence[int] = SEED_SETS,
                     difficulties: Sequence[float] = DIFFICULTIES, workers: int | None = None,
                     say: Callable[[str], None] = print) -> dict[str, Any]:
    """Every (driver, difficulty, seed set) as one job, in ``workers`` processes (default: one per core)."""
    jobs = [(str(config_path), driver, d, seed, courses) for driver in DRIVERS for d in difficulties for seed in seed_sets]
    workers = max(1, min(len(jobs), workers or os.cpu_count() or 1))
    start = time.monotonic()
    say(f"hard courses: {len(DRIVERS)} drivers x {len(difficulties)} difficulties x {len(seed_sets)} seed sets of "
        f"{courses} courses, {workers} worker{'s' if workers > 1 else ''}")
    results = []
    if workers == 1:
        for job in jobs:
            results.append(_job(*job))
            say(_job_line(results[-1]))
    else:
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            for result in pool.map(_job, *zip(*jobs)):
                results.append(result)
                say(_job_line(result))
    rows: dict[str, dict[str, Any]] = {}
    for r in results:
        row = rows.setdefault(r["driver"], {}).setdefault(f"{r['difficulty']:g}", {
            "per_set": [], "delivered": 0, "courses": 0, "failures": {}})
        row["per_set"].append(r["delivered"])
        row["delivered"] += r["delivered"]
        row["courses"] += r["courses"]
        for kind, count in r["failures"].items():
            row["failures"][kind] = row["failures"].get(kind, 0) + count
    return {"format": FORMAT, "config": config_path.name, "difficulties": list(difficulties),
            "seed_sets": list(seed_sets), "courses_per_set": courses, "rows": rows,
            "total_s": round(time.monotonic() - start, 1), "workers": workers}


def _job_line(r: dict[str, Any]) -> str:
    return (f"  {r['driver']:>12} difficulty {r['difficulty']:g} random:{r['seed']}…: "
            f"{r['delivered']}/{r['courses']} delivered")


def hard_block(data: dict[str, Any] | None) -> list[str]:
    """The page's block (with its markers) from a saved table, or a note that it was not run."""
    if data is None:
        return [BEGIN, "Not measured yet: `make reproduce-hard` writes this table.", END]
    sets = ", ".join(f"`random:{s}` … `random:{s + data['courses_per_set'] - 1}`" for s in data["seed_sets"])
    drivers = [d for d in DRIVERS if d in data["rows"]]
    lines = [BEGIN,
             f"The drivers on the same courses at each difficulty: {len(data['seed_sets'])} seed sets of {data['courses_per_set']} "
             f"courses ({sets}; a course's difficulty is part of its name, so each difficulty is its own "
             f"{len(data['seed_sets']) * data['courses_per_set']} courses), chosen for this table and used "
             "nowhere else. The shipped controllers are the shipped configuration "
             f"({data['config']}); the demonstrator drives every demo and correction they learned from, on "
             "what the robot senses (the IMU's yaw, its drift included); the scripted expert, under the same "
             "mission, also reads the robot's true lateral position, which no sensor of the robot measures.",
             "",
             "| difficulty | driver | delivered | per seed set | failures |",
             "| --- | --- | --- | --- | --- |"]
    for d in data["difficulties"]:
        for driver in drivers:
            row = data["rows"][driver][f"{d:g}"]
            pct = 100 * row["delivered"] / max(1, row["courses"])
            fails = ", ".join(f"{k} {v}" for k, v in sorted(row["failures"].items(), key=lambda kv: -kv[1])) or "none"
            lines.append(f"| {d:g} | {DRIVER_NAMES.get(driver, driver)} | {row['delivered']}/{row['courses']} "
                         f"({pct:.1f}%) | {' / '.join(str(n) for n in row['per_set'])} | {fails} |")
    lines += teacher_note(data)
    workers = data["workers"]
    lines += ["", f"`make reproduce-hard` rewrites this block and docs/results/hard-courses.json ({workers} worker "
              f"process{'es' if workers > 1 else ''}, {data['total_s'] / 60:.1f} min on a shared 2-core machine).", END]
    return lines


def teacher_note(data: dict[str, Any]) -> list[str]:
    """What the rows say about the gap to the expert, from the numbers themselves."""
    rows = data["rows"]
    if not all(d in rows for d in DRIVERS):
        return []

    def pct(driver: str, d: float) -> float:
        row = rows[driver][f"{d:g}"]
        return 100 * row["delivered"] / max(1, row["courses"])

    parts = [f"at {d:g} the shipped controllers deliver {pct('learned', d):.1f}%, their teacher "
             f"{pct('demonstrator', d):.1f}%, the expert {pct('expert', d):.1f}%" for d in data["difficulties"]]
    return ["", "Side by side: " + "; ".join(parts) + ". A controller cloned from the demonstrator learns "
            "what it does with what the robot senses; the expert's margin over the demonstrator comes "
            "from a sensor the robot lacks (docs/learning.md, \"How far imitation can go\", measures where "
            "the demonstrator's corridor exits come from: `python bench/bench_teacher_ceiling.py`)."]


def splice_hard(page: Path, data: dict[str, Any]) -> Path:
    """Replace the page's hard-course block with ``data``'s, or add it as a section at the end."""
    from trackd_reproduction.markdown import splice

    return splice(page, BEGIN, END, hard_block(data), "Hard courses: the shipped controllers beside their teacher and the expert")


def write_hard(data: dict[str, Any], docs: Path) -> Path:
    (docs / "results").mkdir(parents=True, exist_ok=True)
    (docs / "results" / "hard-courses.json").write_text(json.dumps(data, indent=1) + "\n")
    return splice_hard(docs / "results.md", data)


def load_hard(docs: Path) -> dict[str, Any] | None:
    """docs/results/hard-courses.json, the table the page shows, if it was measured."""
    from trackd.errors import InputError

    path = docs / "results" / "hard-courses.json"
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise InputError(f"{path}: not a hard-course table's JSON ({str(exc)[:80]}); rerun make reproduce-hard") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise InputError(f"{path}: not a hard-course table (its \"format\" is not {FORMAT!r}); rerun make reproduce-hard")
    return data
