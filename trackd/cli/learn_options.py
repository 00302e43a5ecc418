"""The options every ``trackd learn`` command that trains shares, and what they become: the
TrainSettings of one training, the action table, and the line per run whose log had damage.

Nothing here imports torch: building the parser must not.
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Any

from trackd.plugins import get_host

#: trackd.learn.train.TrainSettings' defaults (not imported: building the parser must not import torch;
#: tests/learn/test_defaults.py holds them equal).
TRAIN_DEFAULTS = {"steps": 3000, "batch": 64, "lr": 1e-3, "seed": 0, "layers": 2, "val_every": 100, "patience": 15,
                  "class_weight_power": 0.5, "clip_grad_norm": 5.0, "threads": 1, "obs_noise": 0.0}
#: trackd.sim.scoring.TOP_K and DEFAULT_EVAL_SEED, for the same reason.
TOP_K, DEFAULT_EVAL_SEED = 3, 70_000


def add_train_options(p: argparse.ArgumentParser) -> None:
    """The options of one training (model, optimiser, validation, class weights, device), shared by
    every command that trains; :func:`train_settings` turns them into TrainSettings."""
    d = TRAIN_DEFAULTS
    p.add_argument("--hidden", type=int, default=None, help="hidden units per LSTM layer (default 64)")
    p.add_argument("--layers", type=int, default=d["layers"], help="stacked LSTM layers (default 2, the paper's)")
    p.add_argument("--paper-size", action="store_true", help="800 hidden units, as in the paper (~0.5 s/step on 2 cores)")
    p.add_argument("--steps", type=int, default=d["steps"], help=f"most Adam steps (default {d['steps']})")
    p.add_argument("--batch", type=int, default=d["batch"], help=f"windows per Adam step (default {d['batch']})")
    p.add_argument("--lr", type=float, default=d["lr"], help="Adam learning rate (default 1e-3, the paper's)")
    p.add_argument("--seed", type=int, default=d["seed"], help="seed of the initial weights and the batch order (default 0)")
    p.add_argument("--val-every", type=int, default=d["val_every"],
                   help=f"steps between validations (default {d['val_every']})")
    p.add_argument("--patience", type=int, default=d["patience"],
                   help=f"validations without improvement before stopping (default {d['patience']})")
    p.add_argument("--bf16", action="store_true", help="bf16 autocast for training (about 2.4x faster at paper size on AMX CPUs)")
    p.add_argument("--no-class-weights", action="store_true", help="plain cross-entropy instead of the paper's class weighting")
    p.add_argument("--class-weight-power", type=float, default=d["class_weight_power"], metavar="P",
                   help="class weights = inverse frequency ** P (default 0.5: tempered; 1 balanced; 0 none)")
    p.add_argument("--schedule", choices=("constant", "cosine"), default="constant",
                   help="learning rate over the run: constant (the paper's, default) or cosine down to zero")
    p.add_argument("--clip-grad-norm", type=float, default=d["clip_grad_norm"], metavar="N",
                   help="scale a step's gradient down to total norm N when it is larger (default 5; 0: never)")
    p.add_argument("--obs-noise", type=float, default=d["obs_noise"], metavar="S",
                   help="observation-noise augmentation: add Gaussian noise of S standard deviations of each "
                        "feature (yaw, pitch, roll, distance) to every training window (default 0: none)")
    p.add_argument("--mirror", action="store_true",
                   help="mirror augmentation: also train on every window mirrored left for right (yaw and roll "
                        "negated, steering reversed, recover-left and recover-right swapped), so that the policy "
                        "prefers no side")
    p.add_argument("--threads", type=int, default=d["threads"],
                   help="torch threads (default 1: on a shared machine one thread is often several times faster; "
                        "0: torch's own, all cores)")
    p.add_argument("--device", default="cpu", help="cpu or cuda (under torchrun: one GPU per rank)")


def train_settings(args: argparse.Namespace, **extra: Any) -> Any:
    """TrainSettings from :func:`add_train_options`' options (``extra``: other fields)."""
    from trackd.learn.dataset import mirror_arms
    from trackd.learn.model import DEFAULT_HIDDEN, PAPER_HIDDEN
    from trackd.learn.train import TrainSettings

    hidden = args.hidden or (PAPER_HIDDEN if args.paper_size else DEFAULT_HIDDEN)
    return TrainSettings(steps=args.steps, batch=args.batch, lr=args.lr, seed=args.seed, hidden=hidden, layers=args.layers,
                         val_every=args.val_every, patience=args.patience, threads=args.threads or None,
                         device=args.device, class_weighted=not args.no_class_weights,
                         class_weight_power=args.class_weight_power, schedule=args.schedule, bf16=args.bf16,
                         clip_grad_norm=args.clip_grad_norm or None, obs_noise=args.obs_noise,
                         mirror=mirror_arms(primitives().names) if args.mirror else (), **extra)


def add_selection_options(p: argparse.ArgumentParser, *, eval_courses: int, val_fraction: float) -> None:
    """How a training picks the weights it exports: held-out validation runs (early stopping and
    the best checkpoints) and, with ``--eval-courses``, the checkpoint that delivers most in
    closed loop. ``learn train`` and ``learn correct`` share them."""
    p.add_argument("--val", action="append", default=[], metavar="RUN", help="a validation run by file name (repeatable)")
    p.add_argument("--val-fraction", type=float, default=val_fraction,
                   help=f"share of runs held out for validation when --val is not given (default {val_fraction:g})")
    p.add_argument("--eval-courses", type=int, default=eval_courses, metavar="N",
                   help=f"drive the {TOP_K} best checkpoints by validation accuracy on N random simulator courses "
                        "no training run used, report each one's delivery rate and export the one that delivers "
                        f"most (default {eval_courses}" + (": export the best by validation accuracy)" if not eval_courses else ")"))
    p.add_argument("--eval-seed", type=int, default=DEFAULT_EVAL_SEED, metavar="SEED",
                   help=f"with --eval-courses: the courses are random:SEED … SEED+N-1 (default {DEFAULT_EVAL_SEED}); "
                        "refused if a training run drove one of them")
    p.add_argument("--eval-difficulty", default="0.5", metavar="D|LO..HI",
                   help="with --eval-courses: the scoring courses' difficulty 0..1, or a range spread evenly over "
                        "them, e.g. 0.5..1 (default 0.5; harder ones tell apart controllers that deliver on every "
                        "easy one)")
    p.add_argument("--eval-config", metavar="FILE",
                   help="with --eval-courses: the config whose mission and other mode's policy the checkpoints drive "
                        "under (default: the delivery state machine with the controllers shipped with trackd)")


def check_selection(args: argparse.Namespace) -> None:
    from trackd.errors import UsageError

    if args.eval_courses < 0:
        raise UsageError(f"--eval-courses must be 0 or more, got {args.eval_courses}")
    if not 0.0 <= args.val_fraction < 1.0:
        raise UsageError(f"--val-fraction must be at least 0 and below 1, got {args.val_fraction:g}")
    from trackd.sim.generator import parse_difficulty

    if isinstance(args.eval_difficulty, str):
        args.eval_difficulty = parse_difficulty("--eval-difficulty", args.eval_difficulty)
    if args.eval_courses and args.device != "cpu":
        raise UsageError("--eval-courses drives on the CPU simulator; train with --device cpu, or evaluate the "
                         "exported policy afterwards with `trackd sim eval`")


def closed_loop_setup(args: argparse.Namespace, run_names: Any) -> Any:
    """The config ``--eval-courses`` drives under, checked before any training: a bad
    ``--eval-config`` or scoring courses the runs drove on are one line now."""
    from trackd.sim.scoring import closed_loop_config

    datasets = [path for path in args.runs if os.path.isdir(path)]
    paths = [path for path in args.runs if not path.endswith(".npz") and path not in datasets]
    names = list(run_names)
    if datasets:  # a LeRobot dataset keeps each run's header, and with it the course it drove
        from trackd.learn.lerobot_dataset import read_headers
        from trackd.sim.scoring import used_course_seeds

        names += [f"random:{seed}" for seed in sorted(used_course_seeds(h for d in datasets for h in read_headers(d)))]
    return closed_loop_config(paths, names, args.eval_seed, args.eval_courses, args.eval_config)


def primitives() -> Any:
    return get_host().primitives()


def say_skipped(verb: str, runs: Any) -> None:
    """One stderr line per run whose log had bytes or records that could not be used."""
    for run in runs:
        if run.skip_summary:
            print(f"trackd learn {verb}: {run.name}: {run.skip_summary}", file=sys.stderr)
