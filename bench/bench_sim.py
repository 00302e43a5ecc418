"""Lockstep speed of the simulator on one core: virtual seconds per wall second (× real time).

    .venv/bin/python bench/bench_sim.py [--repeats 5] [--no-lstm]

Cases, all on the paper-demo course (~66 s of virtual time with the expert driving):
  world+expert      the expert's hands straight on the world (no daemon objects): the floor
  lockstep/teleop   the daemon's Controller, the expert as teleop source (as `trackd sim record`)
  lockstep/record   the same, every record framed into a .tdlog file by LogWriter
  lockstep/expert   the expert as the policy of both modes (as `trackd sim eval --policy expert`)
  lockstep/lstm-64  an LSTM policy (random weights, hidden 64, m=25) through the lstm plugin
  lockstep/lstm-800 the paper's size (2 × 800 hidden, m=25, 45 classes)
A random LSTM drives the robot nowhere in particular, so its runs end early or time out; the
figure is still virtual seconds over wall seconds. Medians of ``--repeats`` runs; ratios are
against world+expert measured in the same process.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402


def _one_core() -> str:
    try:
        cpu = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})
        return f"pinned to CPU {cpu}"
    except (AttributeError, OSError):
        return "not pinned"


def _random_policy_file(path: Path, hidden: int, window: int = 25) -> Path:
    import numpy as np

    from trackd.inference.policyfile import write_policy_file
    from trackd.inference.sliding import LstmWeights
    from trackd.model.actions import PrimitiveTable
    from trackd.model.records import OBSERVATION_FEATURES

    rng = np.random.default_rng(0)
    table = PrimitiveTable.default()
    n_in = len(OBSERVATION_FEATURES)
    scale = 1.0 / np.sqrt(hidden)

    def m(*shape):
        return (rng.standard_normal(shape) * scale).astype(np.float32)

    weights = LstmWeights(
        w_ih=[m(4 * hidden, n_in), m(4 * hidden, hidden)],
        w_hh=[m(4 * hidden, hidden), m(4 * hidden, hidden)],
        b_ih=[m(4 * hidden), m(4 * hidden)],
        b_hh=[m(4 * hidden), m(4 * hidden)],
        fc_w=m(table.num_classes, hidden),
        fc_b=m(table.num_classes),
        mean=np.zeros(n_in, np.float32),
        std=np.ones(n_in, np.float32),
        fill=np.array([0.0, 0.0, 0.0, 400.0], np.float32),
    )
    write_policy_file(path, weights, window=window, mode="mobility", features=OBSERVATION_FEATURES,
                      primitives_fingerprint=table.fingerprint())
    return path


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--no-lstm", action="store_true", help="skip the LSTM cases (no trackd.learn needed)")
    args = parser.parse_args()
    pinned = _one_core()

    from trackd.log.header import make_header
    from trackd.log.writer import LogWriter
    from trackd.plugins import get_host
    from trackd.sim import build_world
    from trackd.sim.expert import ScriptedExpert, drive_with_expert
    from trackd.sim.session import run_course, sim_config

    host = get_host()
    course = "paper-demo"

    def world_expert() -> float:
        world = build_world(course, 0)
        drive_with_expert(world, ScriptedExpert(world))
        return world.time_s

    def lockstep(config, emit=None) -> float:
        return run_course(course, 0, config, host=host, emit=emit).time_s

    tmp = Path(tempfile.mkdtemp(prefix="bench-sim-"))

    def record() -> float:
        config = sim_config(teleop="expert")
        with LogWriter(tmp / "demo.tdlog", make_header(config)) as writer:
            return lockstep(config, writer.write)

    cases = [
        ("world+expert", world_expert, args.repeats),
        ("lockstep/teleop", lambda: lockstep(sim_config(teleop="expert")), args.repeats),
        ("lockstep/record", record, args.repeats),
        ("lockstep/expert", lambda: lockstep(sim_config(policy="expert")), args.repeats),
    ]
    if not args.no_lstm:
        for hidden, repeats in ((64, args.repeats), (800, 1)):
            model = _random_policy_file(tmp / f"lstm-{hidden}.npz", hidden)
            config = sim_config(policy="lstm", policy_options={"model": str(model)})
            cases.append((f"lockstep/lstm-{hidden}", lambda c=config: lockstep(c), repeats))

    print(f"bench_sim: {course}, one core ({pinned}), python {sys.version.split()[0]}")
    print(f"{'case':<18} {'virtual s':>9} {'wall s (median)':>16} {'x real time':>12} {'vs world+expert':>16}")
    base = None
    for name, fn, repeats in cases:
        fn()  # warm: imports, plugin factories, first-call caches
        walls, virtual = [], 0.0
        for _ in range(repeats):
            start = time.perf_counter()
            virtual = fn()
            walls.append(time.perf_counter() - start)
        wall = statistics.median(walls)
        speed = virtual / wall
        base = base or speed
        print(f"{name:<18} {virtual:>9.1f} {wall:>16.4f} {speed:>11.0f}x {speed / base:>15.2f}x")
    print("reproduce: .venv/bin/python bench/bench_sim.py --repeats", args.repeats)
    return 0


if __name__ == "__main__":
    sys.exit(main())
