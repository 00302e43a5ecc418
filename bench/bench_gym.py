"""The Gymnasium environment's speed beside `trackd sim eval`'s lockstep, in one process.

    .venv/bin/python bench/bench_gym.py [--courses 3] [--repeats 3] [--seed 500]
    .venv/bin/python bench/bench_gym.py --compare 100 [--seed 90001] [--difficulty 0.5]

Speed: the same courses, in turns (so both share the machine's load), by

  eval/expert    `sim eval` in-process (trackd.sim.evaluate), the expert in both modes
  env/expert     the environment driving both modes, the expert as its agent (trackd.gym.agents)
  eval/learned   `sim eval --config etc/trackd-sim-learned.toml`
  env/learned    trackd/Delivery-v0's default: the env drives mobility with the shipped mobility
                 controller as its agent, the shipped manipulation controller inside the run
  env/random     the env driving mobility with uniformly random actions (its runs end early: no ratio)

Each env row's runs are checked to end as the eval row's. Figures: env steps per second, lockstep
ticks per second (a step is a tick whose policy the env decides; env/learned's manipulation ticks
run inside), by wall and by CPU time (all threads), medians of --repeats; the ratio is the env's
ticks/s over the eval's for the same controllers.

--compare N: the delivery rate of the shipped controllers and of the expert (--controllers) over
N courses from --seed, through the env and by `sim eval`, and how many courses ended the same (docs/gym.md).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from trackd.config import Config, load_config  # noqa: E402
from trackd.gym import DeliveryEnv  # noqa: E402
from trackd.gym.agents import ConfigAgent  # noqa: E402
from trackd.sim.evaluate import evaluate  # noqa: E402
from trackd.sim.session import sim_config  # noqa: E402

LEARNED = ROOT / "etc" / "trackd-sim-learned.toml"
BOTH = ("mobility", "manipulation")


def learned_config() -> Config:
    return sim_config(load_config(LEARNED), teleop="")


def expert_config() -> Config:
    return sim_config(Config(), policy="expert")


def through_env(env: DeliveryEnv, seeds: range, difficulty: float, agent: ConfigAgent | None) -> tuple[list, int]:
    """Each course's final info and the steps taken; ``agent`` None: random actions."""
    infos, steps = [], 0
    env.action_space.seed(seeds.start)
    for seed in seeds:
        obs, info = env.reset(seed=seed, options={"difficulty": difficulty})
        if agent is not None:
            agent.start()
        done = False
        while not done:
            action = agent.act(obs, info) if agent is not None else env.action_space.sample()
            obs, _, terminated, truncated, info = env.step(action)
            steps += 1
            done = terminated or truncated
        infos.append(info)
    return infos, steps


def timed(fn):
    wall, cpu = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - wall, time.process_time() - cpu


def same_ends(report, infos) -> int:
    return sum({k: info[k] for k in run.summary()} == run.summary() for run, info in zip(report.runs, infos))


def speed(args: argparse.Namespace) -> int:
    seeds = range(args.seed, args.seed + args.courses)
    learned_env = DeliveryEnv()
    learned_agent = ConfigAgent(learned_env)
    expert_env = DeliveryEnv(expert_config(), modes=BOTH)
    expert_agent = ConfigAgent(expert_env)
    random_env = DeliveryEnv()
    # name -> (steps/s, ticks/s) by wall, then by CPU time
    rows: dict[str, list[tuple[float, float, float, float]]] = {}

    def record(name: str, steps: int, ticks: int, wall: float, cpu: float) -> None:
        rows.setdefault(name, []).append((steps / wall, ticks / wall, steps / cpu, ticks / cpu))

    for _ in range(args.repeats):
        for label, config, env, agent in (("expert", expert_config(), expert_env, expert_agent),
                                          ("learned", learned_config(), learned_env, learned_agent)):
            report, wall, cpu = timed(lambda config=config: evaluate(config, args.courses, args.seed, args.difficulty))
            ticks = sum(r.ticks for r in report.runs)
            record(f"eval/{label}", ticks, ticks, wall, cpu)
            (infos, steps), wall, cpu = timed(lambda env=env, agent=agent: through_env(env, seeds, args.difficulty, agent))
            if same_ends(report, infos) != len(infos):
                print(f"env/{label}: a run did not end as sim eval's", file=sys.stderr)
                return 1
            record(f"env/{label}", steps, sum(i["ticks"] for i in infos), wall, cpu)
        (infos, steps), wall, cpu = timed(lambda: through_env(random_env, seeds, args.difficulty, None))
        record("env/random", steps, sum(i["ticks"] for i in infos), wall, cpu)
    for env in (learned_env, expert_env, random_env):
        env.close()

    med = {name: [statistics.median(v[i] for v in values) for i in range(4)] for name, values in rows.items()}
    print(f"{args.courses} courses from seed {args.seed} at difficulty {args.difficulty:g}, medians of "
          f"{args.repeats} turns (Python {sys.version.split()[0]}, {os.cpu_count()} CPUs)")
    print(f"{'':14} {'steps/s':>9} {'ticks/s':>9} {'ticks/cpu-s':>12} {'ratio (wall)':>13} {'ratio (cpu)':>12}")
    for name, (steps_w, ticks_w, _steps_c, ticks_c) in med.items():
        base = med.get("eval/" + name.split("/")[1]) if name.startswith("env/") else None
        ratio = "" if base is None else f"{ticks_w / base[1]:13.2f} {ticks_c / base[3]:12.2f}"
        steps = "" if name.startswith("eval/") else f"{steps_w:9.0f}"
        print(f"{name:14} {steps:>9} {ticks_w:9.0f} {ticks_c:12.0f} {ratio}")
    print("ratio: the env's ticks/s over sim eval's with the same controllers (env/random: steps/s only, "
          "its runs end early)")
    return 0


def compare(args: argparse.Namespace) -> int:
    seeds = range(args.seed, args.seed + args.compare)
    status = 0
    cases = {"learned": ("shipped controllers", learned_config, lambda: DeliveryEnv()),
             "expert": ("expert", expert_config, lambda: DeliveryEnv(expert_config(), modes=BOTH))}
    for name in args.controllers.split(","):
        label, make_config, make_env = cases[name]
        config, env = make_config(), make_env()
        report = evaluate(config, args.compare, args.seed, args.difficulty, workers=args.workers)
        agent = ConfigAgent(env)
        infos, _ = through_env(env, seeds, args.difficulty, agent)
        agent.close()
        env.close()
        delivered = sum(i["outcome"] == "delivered" for i in infos)
        same = same_ends(report, infos)
        print(f"{label}: env {delivered}/{len(infos)} delivered, sim eval {sum(r.success for r in report.runs)}/"
              f"{len(report.runs)}; {same} of {len(infos)} courses ended the same (outcome, reason, times, ticks)")
        status |= same != len(infos)
    return status


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--courses", type=int, default=3, help="courses per turn (default 3)")
    parser.add_argument("--repeats", type=int, default=3, help="turns (default 3)")
    parser.add_argument("--seed", type=int, default=500, help="first course and noise seed (default 500)")
    parser.add_argument("--difficulty", type=float, default=0.5, help="random courses' difficulty (default 0.5)")
    parser.add_argument("--compare", type=int, default=0, metavar="N",
                        help="instead of speed: delivery rates over N courses through the env and by sim eval")
    parser.add_argument("--workers", type=int, default=1, help="sim eval's processes for --compare (default 1)")
    parser.add_argument("--controllers", default="learned,expert", choices=("learned,expert", "learned", "expert"),
                        help="whose rates --compare measures (default both)")
    args = parser.parse_args()
    return compare(args) if args.compare else speed(args)


if __name__ == "__main__":
    sys.exit(main())
