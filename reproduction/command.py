"""``trackd reproduce``: the paper end to end on the simulator, with its ablations and its results page.

Registered through ``trackd_register_commands`` (entry point ``reproduction``), like a third
party's command. Nothing here is read from the current directory or a checkout: the evaluated
config ships in this package; what is written goes where the arguments say.

    trackd reproduce                                         # reduced model size (64 units) into
                                                             # runs/reproduce/, results.md included
    trackd reproduce --ship trackd/data/policies --docs docs # what `make reproduce` runs in a checkout
    trackd reproduce --paper-size                            # 800 units, as the paper
    trackd reproduce --out /tmp/r --tiny                     # wiring check: tiny model, few steps, 3 courses
    trackd reproduce --transfer --out runs/reproduce-transfer --docs docs
                                                             # the transfer study at 256 units
                                                             # (`make reproduce-transfer`): its blocks of
                                                             # results.md and results/transfer*.

This module is imported whenever the ``trackd`` command is (to build its parser), on installs
without torch too: it imports nothing heavy; :func:`run` does.
"""

from __future__ import annotations

import argparse
import importlib
from pathlib import Path

COMMAND = "reproduce"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default=None,
                        help="folder for demos, policies, reports, results.json (default runs/reproduce, "
                             "in the current directory; with --transfer runs/reproduce-transfer)")
    parser.add_argument("--config", default=None,
                        help="the daemon config evaluated (rates, filters, mission); default: the copy of "
                             "etc/trackd-sim-learned.toml shipped in this package")
    parser.add_argument("--paper-size", action="store_true", help="800 hidden units and the paper's step counts")
    parser.add_argument("--tiny", action="store_true", help="a wiring check: 8 units, 20 steps, 3 courses")
    parser.add_argument("--transfer", action="store_true",
                        help="run only the transfer study (trackd_reproduction.transfer_study: every transfer-vs-scratch "
                             "comparison at 256 units) and write its blocks of DOCS/results.md and DOCS/results/")
    parser.add_argument("--hard-courses", action="store_true",
                        help="run only the hard-course table (trackd_reproduction.hard_courses: --config's controllers "
                             "and the expert at difficulties 0.5, 0.8, 1.0 on three seed sets of 40) and write its "
                             "block of DOCS/results.md and DOCS/results/hard-courses.json")
    parser.add_argument("--workers", type=int, default=None,
                        help="with --transfer or --hard-courses: processes at once (default: one per core; the "
                             "numbers do not depend on it)")
    parser.add_argument("--hidden", type=int, default=None,
                        help="hidden units per LSTM layer (default 64; with --transfer, the study's: 256)")
    parser.add_argument("--steps", type=int, default=None,
                        help="most Adam steps of each mobility training (with --transfer, of each of the study's: 2000)")
    parser.add_argument("--courses", type=int, default=None,
                        help="evaluation courses (default 100; with --hard-courses, courses per seed set, default 40)")
    parser.add_argument("--ablation-courses", type=int, default=None, help="courses per ablation (default 30)")
    parser.add_argument("--eval-seed", type=int, default=None, help="first evaluation course random:SEED (default 10000)")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default 1)")
    parser.add_argument("--ship", metavar="DIR", default="",
                        help="also copy the trained controllers here as mobility.npz and manipulation.npz "
                             "(default: nowhere, they stay in OUT/policies/; `make reproduce`: trackd/data/policies)")
    parser.add_argument("--docs", metavar="DIR", default=None,
                        help="write results.md and its results/ figures here (default: OUT; '' for nowhere, "
                             "the figures then go to OUT/figures/; `make reproduce`: docs)")


def settings_from(args: argparse.Namespace) -> object:
    from trackd.errors import UsageError
    from trackd_reproduction.stages import DEFAULT_CONFIG, PipelineSettings

    if args.out is None:
        args.out = ("runs/reproduce-transfer" if args.transfer else
                    "runs/reproduce-hard" if args.hard_courses else "runs/reproduce")
    if args.transfer and args.ship:
        raise UsageError("--ship copies the pipeline's controllers; --transfer trains none to ship")
    s = PipelineSettings(out=Path(args.out), config=Path(args.config) if args.config else DEFAULT_CONFIG)
    if args.threads is not None:
        s.threads = args.threads
    if args.paper_size and args.tiny:
        raise UsageError("--paper-size and --tiny exclude each other")
    if args.paper_size:
        s.hidden, s.manipulation_hidden, s.steps_mobility, s.steps_manipulation, s.paper_size = 800, 800, 3500, 800, True
    if args.tiny:
        s.hidden, s.manipulation_hidden, s.steps_mobility, s.steps_manipulation = 8, 8, 20, 10
        s.val_every, s.eval_courses, s.ablation_courses, s.train_seeds, s.demo_tries = 10, 3, 2, (1,), 1
        s.door_demos, s.correction_rounds, s.correction_courses, s.steps_correction, s.selection_courses = 1, 1, 1, 10, 1
        s.steps_held_out, s.transfer_seeds = 20, 2
        s.study_hidden, s.study_steps = 8, 20
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers must be positive, got {args.workers}")
    if args.workers is not None and not (args.transfer or args.hard_courses):
        raise UsageError("--workers applies to --transfer and --hard-courses only")
    if args.transfer and args.hard_courses:
        raise UsageError("--transfer and --hard-courses are two runs: give one")
    if args.hard_courses and args.ship:
        raise UsageError("--ship copies the pipeline's controllers; --hard-courses trains none to ship")
    if args.transfer:
        if args.paper_size:
            raise UsageError("--paper-size and --transfer exclude each other: the study's size is --hidden (default 256)")
        # --hidden and --steps are the study's own with --transfer; the pipeline's stay as they are,
        # so the first corrections it records are make reproduce's.
        for name, value in (("study_hidden", args.hidden), ("study_steps", args.steps)):
            if value is not None:
                if value < 1:
                    raise UsageError(f"--{'hidden' if name == 'study_hidden' else 'steps'} must be positive, got {value}")
                setattr(s, name, value)
        args.hidden = args.steps = None
    for name, value in (("hidden", args.hidden), ("steps_mobility", args.steps), ("eval_courses", args.courses),
                        ("ablation_courses", args.ablation_courses), ("eval_seed", args.eval_seed)):
        if value is not None:
            if value < (0 if name == "eval_seed" else 1):
                raise UsageError(f"--{name.replace('_', '-')} must be positive, got {value}")
            setattr(s, name, value)
    docs = args.docs if args.docs is not None else args.out
    s.ship = Path(args.ship) if args.ship else None
    s.docs = Path(docs) if docs else None
    return s


def run(args: argparse.Namespace) -> int:
    if args.hard_courses:  # evaluation alone: no training, no figure, no extra needed
        return run_hard(settings_from(args), args.workers, args.courses)
    # The extras first, learn (every training) before plot (the figures): a missing one is the
    # CLI's one line now, not after minutes of recording.
    for extra_module in ("torch", "matplotlib"):
        importlib.import_module(extra_module)

    from trackd_reproduction.pipeline import run_pipeline
    from trackd_reproduction.stages import TARGETS

    s = settings_from(args)
    if args.transfer:
        return run_transfer(s, args.workers)
    res = run_pipeline(s, say=lambda line: print(line, flush=True))  # type: ignore[arg-type]
    ev = res["evaluation"]
    tr = res["training"]
    print(f"mobility val accuracy {100 * (tr['mobility']['val_accuracy'] or 0):.2f}% "
          f"(target {100 * TARGETS['mobility_accuracy']:.1f}%), manipulation "
          f"{100 * (tr['manipulation']['val_accuracy'] or 0):.2f}% (target {100 * TARGETS['manipulation_accuracy']:.1f}%)")

    def steps(frac: float | None) -> str:
        return f"{100 * frac:.0f}% of the scratch steps" if frac is not None else "did not reach the target"

    known = (res.get("corrections") or {}).get("transfer_vs_scratch") or {}
    held = res.get("transfer_by_skill") or {}
    print(f"transfer learning at {s.hidden} units (context only: `make reproduce-transfer` measures the claim at "  # type: ignore[attr-defined]
          f"256): new skill (slip) {steps(res['transfer']['fraction'])}, each short skill demo held out "
          f"(worst) {steps(held.get('worst_fraction'))}, new demo of known skills {steps(known.get('fraction'))}")
    print(f"deliveries on {ev['courses']} unseen courses: {100 * ev['success_rate']:.1f}% "
          f"(target {100 * TARGETS['success_rate']:.0f}%); failures: {ev['failures'] or 'none'}")
    return 0


def run_hard(s: object, workers: int | None, courses: int | None) -> int:
    from trackd_reproduction.hard_courses import COURSES_PER_SET, run_hard_courses, write_hard

    data = run_hard_courses(s.config, courses=courses or COURSES_PER_SET, workers=workers,  # type: ignore[attr-defined]
                            say=lambda line: print(line, flush=True))
    for driver, rows in data["rows"].items():
        print(f"{driver:>7}: " + ", ".join(f"difficulty {d} {r['delivered']}/{r['courses']}" for d, r in rows.items()))
    docs = s.docs  # type: ignore[attr-defined]
    if docs is not None:
        print(write_hard(data, docs))
    return 0


def run_transfer(s: object, workers: int | None) -> int:
    from trackd_reproduction.transfer_study import run_study, write_study

    def pct(f: float | None) -> str:
        return "not reached" if f is None else f"{100 * f:.0f}%"

    study = run_study(s, say=lambda line: print(line, flush=True), workers=workers)  # type: ignore[arg-type]
    for name, c in study["comparisons"].items():
        p = c["plateau"]
        print(f"{name:>12}: converged {pct(c['fraction'])} of scratch's steps (seeds: "
              f"{', '.join(pct(f) for f in c['per_seed'])}); plateau {pct(p['fraction'])} (seeds: "
              f"{', '.join(pct(f) for f in p['per_seed'])})")
    print(f"transfer study: {study['total_s'] / 60:.1f} min (target ≤ {study['budget_minutes']:g} min), "
          f"{study['workers']} workers; results in {s.out / 'transfer.json'}")  # type: ignore[attr-defined]
    docs = s.docs  # type: ignore[attr-defined]
    if docs is not None:
        print(write_study(study, docs))
    return 0

