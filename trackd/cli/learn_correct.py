"""``trackd learn correct RUN... --init POLICY --out NEW``: the command over
:mod:`trackd.learn.corrections` (docs/learning.md, "Correct")."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from typing import Any

import numpy as np

from trackd.cli.learn_options import TOP_K, check_selection, closed_loop_setup, primitives, say_skipped, train_settings
from trackd.errors import TrackdError, UsageError
from trackd.learn.corrections import (
    accepted_windows,
    accuracy,
    count_corrections,
    joined,
    load_init,
    predict,
    split_by_kind,
)
from trackd.learn.dataset import build_windows
from trackd.learn.report import unmirrored


def correct_command(args: argparse.Namespace) -> int:
    """``trackd learn correct``."""
    from trackd.learn.dataset import read_runs
    from trackd.learn.export import export_policy
    from trackd.learn.report import ProgressBar
    from trackd.learn.train import rescore, train

    check_selection(args)
    table = primitives()
    policy, before_net, class_map = load_init(args.init, table)
    mode = policy.mode or "mobility"
    check_shape(args, policy.weights)
    runs = read_runs(args.runs)
    say_skipped("correct", runs)
    eval_config = closed_loop_setup(args, [r.name for r in runs]) if args.eval_courses else None
    who = count_corrections(runs, mode)
    if who.corrected_ticks == 0:
        names = ", ".join(r.name for r in who.runs)
        raise TrackdError(
            f"{names}: no {mode} tick driven by an operator while a policy drove, nothing to correct; take over with "
            "the pad's dead-man (L1) or the keyboard (Enter) where the policy goes wrong, or record corrections with "
            "`trackd sim record --correct --config CONFIG`")
    for r in who.runs:
        if r.operator_ticks == 0:
            print(f"trackd learn correct: {r.name}: no operator ticks in {mode} ({r.policy_ticks} driven by the policy); "
                  "it adds no windows", file=sys.stderr)
    ws = build_windows(runs, mode=mode, window=policy.window, classes=table.num_classes)
    corrected = np.isin(ws.run, who.correction_indices())
    if not corrected.any():
        raise TrackdError(f"{who.corrected_ticks} operator ticks, but none ends a window of m = {policy.window} "
                          f"{mode} ticks; take over later in the run, or for longer")
    demos = [r.name for r in who.runs if r.operator_ticks and not r.policy_ticks]
    if not demos and not args.accepted:
        print("trackd learn correct: only correction runs: the new policy learns only the corrected moments; give the "
              f"demos {args.init} learned from too, or --accepted", file=sys.stderr)
    train_idx, val_idx = split_by_kind(who, val_fraction=args.val_fraction, seed=args.seed, val_names=args.val)
    fixes = ws.subset([i for i in who.correction_indices() if i in train_idx])
    accepted = None
    if args.accepted:
        accepted = accepted_windows(runs, who.correction_indices(), mode=mode, window=policy.window,
                                    classes=table.num_classes)
        ws = joined(ws, accepted)
    tr, va = ws.subset(train_idx), (ws.subset(val_idx) if val_idx else None)
    for held, lacking in unmirrored(sorted({int(c) for c in tr.y}), table):
        print(f"trackd learn correct: the demos and corrections lack {lacking}, the mirror of {held}: the new policy "
              "cannot learn it; demonstrate it too (`sim record --course teach` courses hold each skill to both sides)",
              file=sys.stderr)
    settings = replace(train_settings(args, keep_best=TOP_K if eval_config is not None else 1),
                       hidden=policy.weights.hidden, layers=policy.weights.layers)
    bar = ProgressBar(settings.steps) if not args.no_progress else None
    result = train(tr, va, settings, init_from=policy.weights, progress=bar.update if bar else None)
    if bar:
        bar.close()
    closed = None
    if eval_config is not None:
        closed = closed_loop_gate(args, result, mode, table, eval_config)
        rescore(result, tr, va)
    before = class_map[predict(before_net, fixes)] if len(fixes) else np.zeros(0, dtype=np.int64)
    after = predict(result.net, fixes)
    before_all, after_all = class_map[predict(before_net, tr)], predict(result.net, tr)
    report = {
        "corrected_ticks": who.corrected_ticks, "takeovers": who.takeovers,
        "actions": {table.describe(a): n for a, n in sorted(who.actions().items())},
        "windows": {"corrected": int(len(fixes)), "train": len(tr), "val": len(va) if va is not None else 0,
                    "accepted": 0 if accepted is None else len(accepted.subset(train_idx))},
        "accuracy_corrected": {"before": accuracy(before, fixes.y), "after": accuracy(after, fixes.y)},
        "accuracy_train": {"before": accuracy(before_all, tr.y), "after": accuracy(after_all, tr.y)},
        "steps": result.report["steps"], "best_step": result.report.get("best_step"),
        **({"closed_loop": closed} if closed is not None else {}),
    }
    print(format_correction_report(report, args.init, args.out))
    if closed is not None and not closed["beats_init"]:
        best, init = closed["chosen"], closed["init"]
        saturated = ("; it delivered on every one, so nothing can beat it there: score on more or harder courses "
                     "(--eval-courses 50, --eval-difficulty 1)" if init["delivered"] == init["courses"] else "")
        print(f"trackd learn correct: no corrected checkpoint beat {args.init} in closed loop: the best delivered on "
              f"{best['delivered']} of {best['courses']} courses random:{closed['first_seed']}…, {args.init} on "
              f"{init['delivered']}{saturated}; {args.out} was not written, keep {args.init}", file=sys.stderr)
        return 1
    if closed is None:
        print(f"trackd learn correct: not compared with {args.init} in closed loop (--eval-courses 0): evaluate "
              f"{args.out} beside it with `trackd sim eval` before you deploy it", file=sys.stderr)
    provenance = {
        "runs": [ws.runs[i] for i in train_idx], "val_runs": [ws.runs[i] for i in val_idx],
        "run_digests": dict(zip(ws.runs, ws.run_digests)), "init_from": args.init, "corrections": report,
        "steps": result.report["steps"], "seed": settings.seed, "hidden": settings.hidden, "lr": settings.lr,
        "batch": settings.batch, "train_accuracy": result.report["train"]["accuracy"],
        "val_accuracy": (result.report.get("val") or {}).get("accuracy"),
        **({"closed_loop": closed} if closed is not None else {}),
    }
    digest = export_policy(result.net, args.out, mode=mode, primitives=table, provenance=provenance)
    print(f"{args.out}: exported (sha256 {digest[:16]}…)")
    return 0


def closed_loop_gate(args: argparse.Namespace, result: Any, mode: str, table: Any, config: Any) -> dict[str, Any]:
    """Drive ``--init`` and then the best checkpoints on the same ``--eval-courses`` courses; load
    the one that delivers most into ``result.net``. Beating ``--init`` means delivering on more of
    them: a tie is no evidence that the round helped."""
    from trackd.sim.scoring import score_policy_file, select_by_delivery

    say = lambda line: print(line, flush=True)  # noqa: E731
    if not result.candidates:  # no validation run to rank checkpoints by: the last weights are the one
        val = (result.report.get("val") or {}).get("accuracy") or 0.0
        result.candidates = [(result.report["steps"], val, {k: v.clone() for k, v in result.net.state_dict().items()})]
    init = score_policy_file(args.init, mode=mode, config=config, courses=args.eval_courses, seed=args.eval_seed,
                             difficulty=args.eval_difficulty)
    say(f"closed loop: {args.init} delivered on {init['delivered']} of {args.eval_courses} courses "
        f"random:{args.eval_seed} … {args.eval_seed + args.eval_courses - 1}")
    closed = select_by_delivery(result, mode=mode, table=table, config=config, courses=args.eval_courses,
                                seed=args.eval_seed, difficulty=args.eval_difficulty, say=say,
                                chosen_as="best corrected checkpoint")
    chosen = next(s for s in closed["scores"] if s["step"] == closed["exported_step"])
    return {**closed, "init": init, "chosen": chosen, "beats_init": chosen["delivered"] > init["delivered"]}


def format_correction_report(report: dict[str, Any], init: str, out: str) -> str:
    corrected, acc = report["windows"]["corrected"], report["accuracy_corrected"]
    n = report["takeovers"]
    lines = [f"corrections: {report['corrected_ticks']} operator ticks in {n} takeover{'' if n == 1 else 's'}, per action:"]
    lines += [f"  {name:32s} {n}" for name, n in sorted(report["actions"].items(), key=lambda kv: -kv[1])]
    w = report["windows"]
    lines.append(f"windows: {corrected} corrected (each an operator tick with the m - 1 ticks before it), "
                 + (f"{w['accepted']} accepted (the policy's own ticks), " if w.get("accepted") else "")
                 + f"{w['train']} trained on in all" + (f", {w['val']} validating" if w["val"] else ""))
    lines.append(f"accuracy on the corrected windows: {100 * acc['before']:.1f}% before ({init}), "
                 f"{100 * acc['after']:.1f}% after ({out})")
    whole = report["accuracy_train"]
    lines.append(f"accuracy on every training window: {100 * whole['before']:.1f}% before, {100 * whole['after']:.1f}% after"
                 f" ({report['steps']} steps" + (f", weights of step {report['best_step']}" if report["best_step"] else "")
                 + ")")
    return "\n".join(lines)


def check_shape(args: argparse.Namespace, weights: Any) -> None:
    """Transfer keeps --init's LSTM layers, so its shape is the new policy's."""
    asked = []
    if args.paper_size or (args.hidden and args.hidden != weights.hidden):
        asked.append(f"--hidden {args.hidden or 'of --paper-size'}")
    if args.layers != weights.layers and args.layers != 2:
        asked.append(f"--layers {args.layers}")
    if asked:
        raise UsageError(f"{', '.join(asked)}: the new policy keeps --init's LSTM layers, "
                         f"{weights.layers} x {weights.hidden} units; leave the size out")
