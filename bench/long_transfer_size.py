"""Transfer learning vs scratch by network size: the reproduction's held-out-skill comparison at
several LSTM sizes, the first size being the baseline.

    .venv/bin/python bench/long_transfer_size.py                   # 64 and 256 units: about 1 h here
    .venv/bin/python bench/long_transfer_size.py --sizes 64,128 --seeds 2

For each size and each of the paper's three short skill demos: a base controller trained on the
combined demos without it, then transfer learning on the whole combined demo against the same demo
from scratch, once per seed, compared on the mean validation curves
(trackd_reproduction.ablations.held_out_transfer, exactly as `make reproduce` runs it; at the
pipeline's own size the numbers equal its results.json). The demos are recorded afresh into
--out with the pipeline's settings (deterministic, a few seconds).

The claim itself, every comparison at 256 units under both of its criteria, is measured by
`make reproduce-transfer` (trackd_reproduction.transfer_study); this bench shows how the held-out
ratio moves with the size.

Why: at 64 units scratch converges within a few hundred steps, so there is little training time
for transfer learning to save and the ratio is decided by validation noise; the paper's network
(800 units) took 3500 steps from scratch.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", default="64,256", help="hidden units per LSTM layer, comma-separated; the first is the baseline")
    p.add_argument("--seeds", type=int, default=3, help="trainings per comparison (default 3, as the pipeline)")
    p.add_argument("--steps", type=int, default=None, help="steps per comparison training (default: the pipeline's)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default=None, help="folder for the recorded demos (default: a temporary one)")
    args = p.parse_args()
    sizes = [int(x) for x in args.sizes.split(",") if x.strip()]

    import torch

    from trackd.config import load_config
    from trackd.learn.dataset import read_run
    from trackd.plugins import get_host
    from trackd_reproduction import ablations
    from trackd_reproduction import demos as demo_stage
    from trackd_reproduction.courses import SKILLS
    from trackd_reproduction.stages import PipelineSettings, Stages, windows_of

    torch.set_num_threads(args.threads)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="trackd-bench-transfer-"))
    s = PipelineSettings(out=out, threads=args.threads, transfer_seeds=args.seeds)
    if args.steps:
        s = dataclasses.replace(s, steps_held_out=args.steps)
    host = get_host()
    table = host.primitives()
    config = load_config(s.config, host)
    st = Stages(lambda line: print(line, flush=True))
    kinds = ("mobility", *SKILLS, "manipulation", "slip")
    two = demo_stage.record_set(config, s.windows, out / "demos", kinds, train_seeds=s.train_seeds, val_seeds=s.val_seeds,
                                mistakes=s.mistakes, host=host, doors=s.door_demos)
    combined = demo_stage.merge_each(two, demo_stage.mobility_order, table, out / "edited", "combined")
    doors = demo_stage.door_runs(two)
    m = s.windows["mobility"]
    train = windows_of([e.run for e in combined] + doors, "mobility", m, table)
    val = windows_of([read_run(d.path) for d in two.of(("mobility", *SKILLS), "val")], "mobility", m, table)

    results = {}
    for size in sizes:
        t = time.perf_counter()
        results[size] = ablations.held_out_transfer(dataclasses.replace(s, hidden=size), st, two, train, val, doors, table)
        results[size]["wall_s"] = time.perf_counter() - t

    def pct(x: float | None) -> str:
        return "—" if x is None else f"{100 * x:.0f}%"

    base = sizes[0]
    print(f"\ntransfer vs scratch, skills held out in turn: {s.transfer_seeds} seeds, {s.steps_held_out} steps, "
          f"validated every {s.val_every}; converged = within {100 * s.converged_within:g} pp of scratch's best mean")
    print(f"{'units':>5}  {'held out':<10} {'base val':>8} {'scratch':>8} {'transfer':>8} {'TL/scratch':>10}  per seed")
    for size in sizes:
        for skill, v in results[size]["skills"].items():
            print(f"{size:>5}  {skill:<10} {100 * v['base_val_accuracy']:7.2f}% {v['steps_scratch'] or '—':>8} "
                  f"{v['steps_transfer'] or '—':>8} {pct(v['fraction']):>10}  {', '.join(pct(f) for f in v['per_seed'])}")
    print()
    for size in sizes:
        worst = results[size]["worst_fraction"]
        print(f"{size:>5} units: worst held-out ratio {pct(worst)}, {results[size]['wall_s'] / 60:.1f} min "
              f"({results[size]['wall_s'] / results[base]['wall_s']:.1f}x the {base}-unit run)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
