"""Training throughput at paper size: trackd's training step beside a plain nn.LSTM fp32 loop.

Same run, same data (random windows), same batch, m and threads. trackd's step is
``trackd.learn.train.train`` (normalisation inside the model, class-weighted CE, Adam, seeded
sampling, deterministic algorithms); the baseline is the bare loop. Steps are interleaved (one of
each in turn) and per-step times are medians, the first (warm-up) step excluded.

    .venv/bin/python bench/bench_train.py --bf16                # 800 hidden, m = 25, batch 64, 1 thread, 4 steps
    .venv/bin/python bench/bench_train.py --steps 10 --hidden 64
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

import numpy as np
import torch
from torch import nn

from trackd.learn.dataset import WindowSet
from trackd.learn.model import PAPER_HIDDEN
from trackd.learn.train import TrainSettings, train


def random_windows(n: int, window: int, classes: int = 45, seed: int = 0) -> WindowSet:
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, window, 4)).astype(np.float32) * np.array([20, 8, 8, 80], np.float32) + np.array([0, 0, 0, 150], np.float32)
    y = rng.choice([1, 3, 4, 5, 7, 13, 14, 22, 31, 40], size=n).astype(np.int64)
    return WindowSet(x, y, np.zeros(n, np.int32), ["bench"], "mobility", window, classes)


class PlainLoop:
    """The baseline: bare nn.LSTM + Linear, CrossEntropyLoss, Adam."""

    def __init__(self, data: WindowSet, args: argparse.Namespace, bf16: bool = False) -> None:
        torch.manual_seed(0)
        self.lstm = nn.LSTM(4, args.hidden, num_layers=2, batch_first=True)
        self.fc = nn.Linear(args.hidden, data.classes)
        self.optim = torch.optim.Adam(list(self.lstm.parameters()) + list(self.fc.parameters()), lr=1e-3)
        self.loss_fn = nn.CrossEntropyLoss()
        self.x, self.y = torch.from_numpy(data.x), torch.from_numpy(data.y)
        self.batch, self.bf16 = args.batch, bf16

    def step(self) -> float:
        t0 = time.perf_counter()
        idx = torch.randint(len(self.y), (self.batch,))
        self.optim.zero_grad()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.bf16):
            out, _ = self.lstm(self.x[idx])
            loss = self.loss_fn(self.fc(out[:, -1]).float(), self.y[idx])
        loss.backward()
        self.optim.step()
        return time.perf_counter() - t0


def interleaved_step_times(data: WindowSet, args: argparse.Namespace) -> dict[str, list[float]]:
    """One trackd step, then one step of each baseline, repeated: load on a shared machine hits all alike."""
    baselines = {"plain nn.LSTM fp32 loop": PlainLoop(data, args)}
    if args.bf16:
        baselines["plain nn.LSTM bf16 autocast"] = PlainLoop(data, args, bf16=True)
    times: dict[str, list[float]] = {"trackd train()": [], **{k: [] for k in baselines}}
    last: list[float] = []

    def on_step(*_: object) -> None:
        now = time.perf_counter()
        if last:  # the first trackd step includes set-up: not timed
            times["trackd train()"].append(now - last[0])
        for name, loop in baselines.items():
            t = loop.step()
            if last:
                times[name].append(t)
        last[:] = [time.perf_counter()]

    settings = TrainSettings(steps=args.steps + 1, batch=args.batch, hidden=args.hidden, threads=args.threads, val_every=10**9)
    train(data, None, settings, progress=on_step)
    if args.bf16:  # trackd's own bf16 option, interleaved with the fp32 baseline again
        ours = "trackd train(bf16=True)"
        times[ours] = []
        last.clear()
        base = baselines["plain nn.LSTM fp32 loop"]

        def on_bf16_step(*_: object) -> None:
            now = time.perf_counter()
            if last:
                times[ours].append(now - last[0])
            t = base.step()
            if last:
                times["plain nn.LSTM fp32 loop"].append(t)
            last[:] = [time.perf_counter()]

        train(data, None, dataclasses.replace(settings, bf16=True), progress=on_bf16_step)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=4)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--window", type=int, default=25)
    parser.add_argument("--hidden", type=int, default=PAPER_HIDDEN)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (on a shared 2-core machine 1 beats 2)")
    parser.add_argument("--bf16", action="store_true", help="also time bf16 autocast: the plain loop and trackd --bf16")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    data = random_windows(max(512, args.batch * 4), args.window)
    print(f"hidden {args.hidden}, m = {args.window}, batch {args.batch}, {args.threads} threads, {args.steps} steps each; torch {torch.__version__}")
    rows = list(interleaved_step_times(data, args).items())
    base = statistics.median(rows[1][1])
    for name, times in rows:
        med = statistics.median(times)
        print(f"  {name:30s} {1e3 * med:8.1f} ms/step  {args.batch / med:8.1f} samples/s  ({base / med:4.2f}x plain fp32)")
    print(f"reproduce: .venv/bin/python bench/bench_train.py --steps {args.steps} --hidden {args.hidden} --batch {args.batch} "
          f"--window {args.window} --threads {args.threads}" + (" --bf16" if args.bf16 else ""))


if __name__ == "__main__":
    main()
