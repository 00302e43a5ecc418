"""Policy tick latency at paper size: exact sliding-window numpy vs naive torch full-window recompute.

Both run on one thread in the same process, on the same random paper-size weights (800 hidden,
2 layers, 45 classes); the first run's logits are checked against the torch recompute.

    .venv/bin/python bench/bench_policy.py                 # m = 25 and 55, 100 ticks each
    .venv/bin/python bench/bench_policy.py --ticks 1000 --windows 25
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import numpy as np  # noqa: E402
import torch  # noqa: E402

from trackd.inference.sliding import SlidingWindowLSTM  # noqa: E402
from trackd.inference.threads import limit_blas_threads  # noqa: E402
from trackd.learn.model import PAPER_HIDDEN, ModelSpec, PolicyNet  # noqa: E402


def percentile(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(round(q / 100 * (len(s) - 1))))]


def run(window: int, ticks: int, hidden: int, naive_ticks: int) -> None:
    torch.manual_seed(0)
    net = PolicyNet(ModelSpec(classes=45, window=window, hidden=hidden)).eval()
    rng = np.random.default_rng(0)
    obs = np.column_stack([rng.normal(0, 20, ticks + window), rng.normal(0, 8, ticks + window),
                           rng.normal(0, 8, ticks + window), rng.uniform(5, 300, ticks + window)]).astype(np.float32)
    runner = SlidingWindowLSTM(net.to_weights(), window)
    for o in obs[: window - 1]:
        runner.push(o)
    # Interleaved, one of each per tick, so that load from other processes hits both alike.
    ours, whole, naive = [], [], []
    max_err = 0.0
    with torch.inference_mode():
        for t in range(window - 1, window - 1 + ticks):
            t0 = time.perf_counter()
            out = runner.act(obs[t])
            t1 = time.perf_counter()
            runner.advance()
            t2 = time.perf_counter()
            ours.append((t1 - t0) * 1e3)
            whole.append((t2 - t0) * 1e3)
            if len(naive) < naive_ticks:
                x = torch.from_numpy(obs[t - window + 1 : t + 1][None])
                t0 = time.perf_counter()
                ref = net(x)
                naive.append((time.perf_counter() - t0) * 1e3)
                max_err = max(max_err, float(np.max(np.abs(ref.numpy()[0] - out))))
    med, p99 = statistics.median(ours), percentile(ours, 99)
    nmed, np99 = statistics.median(naive), percentile(naive, 99)
    wmed, wp99 = statistics.median(whole), percentile(whole, 99)
    print(f"m={window:3d} hidden={hidden} ({len(ours)} ticks; naive {len(naive)} ticks)")
    print(f"  observation→action (act):       median {med:6.2f} ms  p99 {p99:6.2f} ms  speed-up {nmed / med:5.1f}x")
    print(f"  whole tick (act + advance):     median {wmed:6.2f} ms  p99 {wp99:6.2f} ms  speed-up {nmed / wmed:5.1f}x")
    print(f"  torch eager full-window recompute: median {nmed:6.2f} ms  p99 {np99:6.2f} ms")
    print(f"  max |logit difference| vs torch: {max_err:.2e}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--windows", type=int, nargs="+", default=[25, 55])
    parser.add_argument("--ticks", type=int, default=100)
    parser.add_argument("--naive-ticks", type=int, default=100)
    parser.add_argument("--hidden", type=int, default=PAPER_HIDDEN)
    args = parser.parse_args()
    torch.set_num_threads(1)
    how = limit_blas_threads(1)
    print(f"one thread (torch.set_num_threads(1); BLAS via {how}); numpy {np.__version__}, torch {torch.__version__}")
    for window in args.windows:
        run(window, args.ticks, args.hidden, args.naive_ticks)
    print("reproduce: .venv/bin/python bench/bench_policy.py " + " ".join(f"--windows {' '.join(map(str, args.windows))} --ticks {args.ticks}".split()))


if __name__ == "__main__":
    main()
