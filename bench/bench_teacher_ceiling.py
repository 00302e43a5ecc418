"""What a heading-only driver can deliver: the demonstrator (the teacher every demo and correction
comes from) beside the shipped controllers and the scripted expert, on unseen random courses.

The demonstrator steers on what the robot senses: the IMU's yaw, drift included, back to the
start heading (trackd/sim/demonstrator.py). The scripted expert also reads the robot's true lateral
position from the world, which no sensor of the paper's robot measures. So the expert's rate is
not what a controller trained on the robot's observations can reach; the demonstrator's is its
teacher's. Two more rows say where the demonstrator's corridor exits come from: the same runs
with the simulated MPU-6050's constant yaw drift removed (``[link.options.imu]
yaw_drift_deg_per_s = 0``), and on a BNO055, whose heading neither drifts nor walks
(``kind = "bno055"``); the shipped controllers are driven on both IMUs too.

    .venv/bin/python bench/bench_teacher_ceiling.py                      # 3 seed sets x 40, d 0.5 and 1.0
    .venv/bin/python bench/bench_teacher_ceiling.py --sets 707000 810000 913000 --courses 40 --difficulty 1.0

Prints one row per driver and difficulty: delivered per seed set, in all, and the failures by kind
(with the side of the corridor a robot left by, as the world reports it).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
#: Each row's IMU: the sim transport's [link.options.imu] table (docs/simulator.md).
MPU6050: dict[str, object] = {}
DEMONSTRATOR_ROWS: dict[str, dict[str, object]] = {
    "demonstrator (the teacher: the robot's MPU-6050)": MPU6050,
    "demonstrator, MPU-6050 without its constant drift": {"yaw_drift_deg_per_s": 0.0},
    "demonstrator, BNO055 (no drift, no walk)": {"kind": "bno055"},
}
POLICY_ROWS: dict[str, tuple[str, dict[str, object]]] = {
    "shipped controllers (etc/trackd-sim-learned.toml)": ("learned", MPU6050),
    "shipped controllers, BNO055": ("learned", {"kind": "bno055"}),
    "scripted expert (reads the true lateral position)": ("expert", MPU6050),
}


def _side(reason: str) -> str:
    return "right" if "y=-" in reason else "left" if "y=+" in reason else ""


def _failure(outcome: str, reason: str) -> str:
    side = _side(reason) if outcome == "left-corridor" else ""
    return f"{outcome} ({side})" if side else outcome


def _with_imu(config: Any, imu: dict[str, object]) -> Any:
    from dataclasses import replace

    if not imu:
        return config
    return replace(config, link=replace(config.link, options={**config.link.options, "imu": dict(imu)}))


def demonstrator_job(imu: dict[str, object], seed0: int, n: int, difficulty: float) -> tuple[int, dict[str, int]]:
    from trackd.config import load_config
    from trackd.sim.generator import random_course
    from trackd.sim.record import record_demo
    from trackd.sim.session import sim_config

    config = _with_imu(sim_config(load_config(ROOT / "etc/trackd-sim.toml"), policy="idle"), imu)
    delivered, failures = 0, {}
    with tempfile.TemporaryDirectory() as folder:
        for seed in range(seed0, seed0 + n):
            made = record_demo(random_course(seed, difficulty), seed, config, Path(folder) / f"{seed}.tdlog",
                               driver="demonstrator", recorder="bench_teacher_ceiling")
            result = made.result
            if result.success:
                delivered += 1
            else:
                kind = _failure(result.outcome, result.reason)
                failures[kind] = failures.get(kind, 0) + 1
            Path(made.path).unlink(missing_ok=True)
    return delivered, failures


def policy_job(driver: str, imu: dict[str, object], seed0: int, n: int, difficulty: float) -> tuple[int, dict[str, int]]:
    from trackd.config import load_config
    from trackd.plugins import get_host
    from trackd.sim.evaluate import evaluate
    from trackd.sim.session import sim_config

    config = sim_config(load_config(ROOT / "etc/trackd-sim-learned.toml", get_host()), teleop="")
    if driver == "expert":
        config = sim_config(config, policy="expert")
    report = evaluate(_with_imu(config, imu), n, seed0, difficulty)
    failures: dict[str, int] = {}
    for r in report.runs:
        if not r.success:
            kind = _failure(r.outcome, r.reason)
            failures[kind] = failures.get(kind, 0) + 1
    return sum(r.success for r in report.runs), failures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sets", type=int, nargs="+", default=[707000, 810000, 913000])
    parser.add_argument("--courses", type=int, default=40)
    parser.add_argument("--difficulty", type=float, nargs="+", default=[0.5, 1.0])
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = parser.parse_args(argv)
    start = time.monotonic()
    jobs = {}
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        for d in args.difficulty:
            for label, imu in DEMONSTRATOR_ROWS.items():
                for s in args.sets:
                    jobs[(d, label, s)] = pool.submit(demonstrator_job, imu, s, args.courses, d)
            for label, (driver, imu) in POLICY_ROWS.items():
                for s in args.sets:
                    jobs[(d, label, s)] = pool.submit(policy_job, driver, imu, s, args.courses, d)
        print(f"seed sets {', '.join(map(str, args.sets))} x {args.courses} courses (random:SEED...), "
              f"{len(jobs)} jobs on {args.workers} workers")
        print("| difficulty | driver | per seed set | delivered | failures |")
        print("|---|---|---|---|---|")
        for d in args.difficulty:
            for label in (*DEMONSTRATOR_ROWS, *POLICY_ROWS):
                results = [jobs[(d, label, s)].result() for s in args.sets]
                total = sum(r[0] for r in results)
                failures: dict[str, int] = {}
                for _, f in results:
                    for k, v in f.items():
                        failures[k] = failures.get(k, 0) + v
                courses = args.courses * len(args.sets)
                print(f"| {d:g} | {label} | {' / '.join(str(r[0]) for r in results)} | {total}/{courses} "
                      f"({100 * total / courses:.1f}%) | "
                      f"{', '.join(f'{k} {v}' for k, v in sorted(failures.items())) or 'none'} |", flush=True)
    print(f"{time.monotonic() - start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
