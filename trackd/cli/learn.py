"""``trackd learn``: logged runs → dataset → edit → train (transfer) → export → plot.

    trackd learn dataset RUN.tlog... --mode mobility -o windows.npz
    trackd learn edit RUN.tlog --cut 12.5:20 --cut @oversteer:@ok -o trimmed.tlog
    trackd learn edit a.tlog b.tlog -o merged.tlog               # merge at idle states
    trackd learn train RUN.tlog... --mode mobility -o mobility.npz --report report.json
    trackd learn train NEW.tlog... --init-from mobility.npz --target-accuracy 0.9 --compare-scratch
    trackd learn train NEW.tlog... --init-from mobility.npz --target-accuracy 0.9 --compare-scratch --compare-seeds 3
    trackd learn export checkpoint.pt --mode mobility -o mobility.npz
    trackd learn plot report.json -o curves.png                  # or --run RUN.tlog for sensor curves
    torchrun --nproc-per-node 2 -m trackd.learn.distributed RUN.tlog... -o mobility.npz

docs/learning.md walks the whole loop: demonstrate, trim, train, evaluate, correct, deploy.

The default model is small (64 hidden units, see trackd.learn.model) so that training takes
minutes on a 2-core CPU; ``--paper-size`` gives the paper's 800 units.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from trackd.cli.learn_options import (
    TOP_K,
    add_selection_options,
    add_train_options,
    check_selection,
    closed_loop_setup,
    primitives,
    say_skipped,
    train_settings,
)

COMMAND = "learn"
HELP = "build datasets from logged runs, edit demos, train, export and plot LSTM policies"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="learn_command", metavar="ACTION", required=True)

    p = sub.add_parser("dataset", help="windows of m observations labelled with the teleop action")
    p.add_argument("runs", nargs="+", metavar="RUN",
                   help="log files, or LeRobot dataset directories (one run per episode; docs/lerobot.md)")
    _mode_args(p)
    p.add_argument("-o", "--out", required=True, help="dataset file (.npz)")

    p = sub.add_parser("edit", help="cut spans of a demo or merge demos, only at idle states")
    p.add_argument("runs", nargs="+", metavar="RUN", help="log files; several are merged in order")
    p.add_argument("--cut", action="append", default=[], metavar="[RUN=]START:END",
                   help="remove a span: seconds from the run's start, @mark, @mark#N, or empty for start/end")
    p.add_argument("--keep", metavar="[RUN=]START:END", action="append", default=[],
                   help="keep only this span (applied before --cut, whose times then count from the span's start)")
    p.add_argument("--cut-marks", action="append", default=[], metavar="START:END",
                   help="remove every span from a mark labelled START to the next mark labelled END, in each run "
                        "(e.g. oversteer:ok, the marks the simulator's demonstrator puts around its mistakes)")
    p.add_argument("--snap", action="store_true",
                   help="move each cut, kept span or joint that is not at an idle state to the nearest one, and say how far")
    p.add_argument("-o", "--out", required=True, help="the edited run's log file")

    p = sub.add_parser("train", help="train a policy (class-weighted CE, Adam), report, export")
    p.add_argument("runs", nargs="+", metavar="RUN",
                   help="log files or LeRobot dataset directories, or one dataset file from `learn dataset`")
    _mode_args(p)
    add_train_options(p)
    add_selection_options(p, eval_courses=0, val_fraction=0.25)
    p.add_argument("--checkpoint", help="checkpoint file, written as training goes")
    p.add_argument("--resume", action="store_true", help="continue from --checkpoint")
    p.add_argument("--init-from", metavar="POLICY", help="transfer learning: restore LSTM layers from a policy or checkpoint")
    p.add_argument("--target-accuracy", type=float, help="report the steps to reach this validation accuracy")
    p.add_argument("--compare-scratch", action="store_true", help="with --init-from: also train from scratch, compare steps")
    p.add_argument("--compare-seeds", type=int, default=1, metavar="N",
                   help="with --compare-scratch: train both N times (seeds SEED…SEED+N-1, every step) and compare "
                        "their mean validation curves; one run's first crossing is mostly luck; -o keeps seed SEED's "
                        "transfer run (default 1)")
    p.add_argument("--report", help="write history and report (JSON) here, for `learn plot`")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress on stderr (otherwise: a bar with ETA on a terminal, a line every 5 s in a log; rank 0 only)")
    p.add_argument("-o", "--out", help="export the trained policy here (.npz)")

    p = sub.add_parser(
        "correct", help="train a policy on where an operator took over from it (transfer from --init), export",
        description="The ticks an operator drove while the --init policy drove (the pad's or keyboard's dead-man, "
                    "or `trackd sim record --correct`) are labels, the policy's own observations before each are "
                    "their windows; the new policy is trained on every window of RUN... (give the demos too) by "
                    "transfer from --init (its LSTM layers and size kept, final layer fresh), and the report puts "
                    "--init's and the new policy's accuracy on the corrected windows side by side. Exit 1 when no "
                    "run has an operator tick while a policy drove.")
    p.add_argument("runs", nargs="+", metavar="RUN", help="log files: correction runs, and the demos the policy learned from")
    p.add_argument("--init", required=True, metavar="POLICY", help="the policy file (.npz) that drove the correction runs")
    p.add_argument("--out", "-o", required=True, metavar="NEW", help="export the corrected policy here (.npz)")
    add_train_options(p)
    add_selection_options(p, eval_courses=20, val_fraction=0.25)
    p.add_argument("--accepted", action="store_true",
                   help="also train on the ticks the policy drove in the correction runs, labelled with its own "
                        "action (the operator let it drive): keeps what it did right when the demos are not given")
    p.add_argument("--no-progress", action="store_true", help="no progress on stderr")

    p = sub.add_parser("export", help="export a training checkpoint as a policy file")
    p.add_argument("checkpoint", help="a checkpoint file written by `learn train --checkpoint`")
    p.add_argument("--mode", required=True, choices=("mobility", "manipulation"), help="the mode the policy drives")
    p.add_argument("-o", "--out", required=True, help="the policy file to write (.npz)")

    p = sub.add_parser("info", help="print a policy file's schema, hash and provenance")
    p.add_argument("policy", help="a policy file (.npz)")

    p = sub.add_parser("plot", help="draw training curves, or a run's sensors with action shading")
    p.add_argument("reports", nargs="*", metavar="REPORT", help="training reports (JSON from --report)")
    p.add_argument("--run", help="a log file: sensor curves with the applied actions shaded")
    p.add_argument("-o", "--out", required=True, help="image file (.png, .svg, .pdf)")


def _mode_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mode", default="mobility", choices=("mobility", "manipulation"),
                   help="which mode's ticks make the windows (default mobility)")
    p.add_argument("--window", type=int, default=None, help="m (default 25 mobility, 55 manipulation)")


def run(args: argparse.Namespace) -> int:
    handler = {"dataset": _dataset, "edit": _edit, "train": _train, "export": _export, "info": _info, "plot": _plot,
               "correct": _correct}
    return handler[args.learn_command](args)


def _correct(args: argparse.Namespace) -> int:
    from trackd.cli.learn_correct import correct_command

    return correct_command(args)


def _window(args: argparse.Namespace) -> int:
    from trackd.errors import UsageError
    from trackd.learn.model import PAPER_WINDOWS

    window = args.window or PAPER_WINDOWS[args.mode]
    if window < 1:
        raise UsageError(f"--window must be >= 1, got {window}")
    return window


def _windows(args: argparse.Namespace) -> Any:
    from trackd.errors import InputError
    from trackd.learn.dataset import (
        WindowSet,
        build_windows,
        read_runs,
        require_windows,
    )

    table = primitives()
    if len(args.runs) == 1 and args.runs[0].endswith(".npz"):
        ws = WindowSet.load(args.runs[0])
        if ws.mode != args.mode or (args.window and ws.window != args.window) or ws.classes != table.num_classes:
            raise InputError(f"{args.runs[0]}: dataset is mode {ws.mode}, m = {ws.window}, {ws.classes} classes; "
                             f"asked for {args.mode}, m = {args.window or ws.window}, {table.num_classes} classes")
        if not len(ws):
            raise InputError(f"{args.runs[0]}: the dataset holds no windows; rebuild it from runs with teleop ticks")
        return ws, table
    from trackd.learn.lerobot_dataset import read_dataset_dir

    runs = read_runs(args.runs, directory=read_dataset_dir)
    say_skipped(args.learn_command, runs)
    ws = build_windows(runs, mode=args.mode, window=_window(args), classes=table.num_classes)
    return require_windows(ws, runs), table


def _dataset(args: argparse.Namespace) -> int:
    ws, table = _windows(args)
    ws.save(args.out)
    counts = ws.class_counts()
    print(f"{args.out}: {len(ws)} {ws.mode} windows of m = {ws.window} from {len(ws.runs)} runs")
    for c in counts.nonzero()[0]:
        print(f"  {table.describe(int(c)):32s} {counts[c]}")
    return 0


def _edit(args: argparse.Namespace) -> int:
    from trackd.errors import UsageError
    from trackd.learn.dataset import read_runs
    from trackd.learn.edit import (
        keep_span,
        merge_runs,
        parse_span,
        remove_spans,
        snap_joint_ends,
        snap_span,
        write_run,
    )

    table = primitives()
    runs = read_runs(args.runs)
    say_skipped("edit", runs)
    names = [Path(p).name for p in args.runs]

    def specs_for(options: list[str], name: str) -> list[str]:
        out = []
        for spec in options:
            target, sep, span = spec.partition("=")
            if not sep:
                out.append(spec)
            elif target not in names:
                raise UsageError(f"{spec!r}: {target!r} is not one of the runs ({', '.join(names)})")
            elif target == name:
                out.append(span)
        return out

    def span(run: Any, spec: str) -> tuple[float, float]:
        parsed = parse_span(run, spec)
        if not args.snap:
            return parsed
        snapped, notes = snap_span(run, parsed)
        for note in notes:
            print(note)
        return snapped

    edited = []
    for i, (run, name) in enumerate(zip(runs, names)):
        for spec in specs_for(args.keep, name):
            run = keep_span(run, span(run, spec), table)
        cuts = [span(run, s) for s in specs_for(args.cut, name)]
        for labels in args.cut_marks:
            marked = marked_spans(run, labels)
            print(f"{name}: {len(marked)} marked spans {labels} to cut" + "".join(f"; {a:.1f}–{b:.1f} s" for a, b in marked))
            cuts += [span(run, f"{a!r}:{b!r}") for a, b in marked]
        if cuts:
            run = remove_spans(run, cuts, table)
        if args.snap and len(runs) > 1:
            run, notes = snap_joint_ends(run, start=i > 0, end=i < len(runs) - 1)
            for note in notes:
                print(note)
        edited.append(run)
    if not args.cut and not args.keep and not args.cut_marks and len(edited) == 1:
        raise UsageError("nothing to do: give --cut, --cut-marks or --keep, or several runs to merge")
    result = merge_runs(edited, table=table) if len(edited) > 1 else edited[0]
    write_run(result, args.out)
    # --cut-marks with no marks in the run leaves it as it was: written unchanged, and said so.
    ops = "; ".join((result.header.get("edit") or {}).get("operations") or ["nothing cut: unchanged"])
    print(f"{args.out}: {len(result.ticks)} ticks ({ops})")
    return 0


def marked_spans(run: Any, labels: str) -> list[tuple[float, float]]:
    """(start, end) seconds from the run's start of each span from a mark ``START`` to the next
    mark ``END`` (``labels`` = "START:END"); a START with no END after it is an error."""
    from trackd.errors import UsageError

    first, sep, last = labels.partition(":")
    if not sep or not first or not last:
        raise UsageError(f"--cut-marks {labels!r}: expected START:END, two mark labels, e.g. oversteer:ok")
    origin = min(r.t for r in run.records)

    def label(e: Any) -> str:
        return e.message or str(e.data.get("label", ""))

    marks = sorted((e.t - origin, label(e)) for e in run.events if e.kind == "mark")
    spans, start = [], None
    for t, name in marks:
        if name == first and start is None:
            start = t
        elif name == last and start is not None:
            spans.append((start, t))
            start = None
    if start is not None:
        raise UsageError(f"{run.name}: mark {first!r} at {start:.2f} s has no {last!r} after it; "
                         f"cut that span with --cut {start:.2f}:END")
    return spans


def _settings(args: argparse.Namespace) -> Any:
    return train_settings(args, target_accuracy=args.target_accuracy, checkpoint=args.checkpoint,
                          keep_best=TOP_K if args.eval_courses else 1)


def _train(args: argparse.Namespace) -> int:
    from trackd.errors import UsageError
    from trackd.learn.distributed import init_from_environment, is_main_process
    from trackd.learn.export import export_policy, load_init_weights
    from trackd.learn.report import ProgressBar, format_report, save_history
    from trackd.learn.train import rescore, train
    from trackd.learn.transfer import compare_transfer, seeded_comparison
    from trackd.learn.validation import choose_validation

    if args.resume and not args.checkpoint:
        raise UsageError("--resume needs --checkpoint")
    if args.compare_scratch and not (args.init_from and args.target_accuracy):
        raise UsageError("--compare-scratch needs --init-from and --target-accuracy")
    if args.compare_seeds < 1 or (args.compare_seeds > 1 and not args.compare_scratch):
        raise UsageError(f"--compare-seeds must be 1 or more and needs --compare-scratch, got {args.compare_seeds}")
    check_selection(args)
    if args.eval_courses and args.compare_scratch:
        raise UsageError("--eval-courses and --compare-scratch exclude each other: compare first, then evaluate")
    init_from_environment(args.device)
    ws, table = _windows(args)
    split = choose_validation(ws, val_fraction=args.val_fraction, seed=args.seed, val_names=args.val)
    train_idx, val_idx = split.train, split.val
    tr, va = ws.subset(train_idx), (ws.subset(val_idx) if val_idx else None)
    eval_config = closed_loop_setup(args, ws.runs) if args.eval_courses else None
    settings = _settings(args)
    init = load_init_weights(args.init_from) if args.init_from else None
    main = is_main_process()
    bar = ProgressBar(settings.steps) if main and not args.no_progress else None
    progress = bar.update if bar else None
    if args.compare_scratch:
        if va is None:
            raise UsageError("--compare-scratch needs validation runs (give several runs or --val)")
        if args.compare_seeds > 1:
            comparison = seeded_comparison(tr, va, settings, init, args.target_accuracy, args.compare_seeds)
        else:
            comparison = compare_transfer(tr, va, settings, init, args.target_accuracy, progress=progress)
        result = comparison["transfer"]
        result.report["comparison"] = {"steps_to_target": comparison["steps"], "saving": comparison["saving"],
                                       **({"per_seed": comparison["per_seed"]} if "per_seed" in comparison else {})}
    else:
        result = train(tr, va, settings, init_from=init, resume=args.resume, progress=progress)
    if bar:
        bar.close()
    if not main:
        return 0
    result.report["val_runs"] = [ws.runs[i] for i in val_idx]
    if split.missing:
        result.report["val_missing_actions"] = split.missing
    # Closed loop first, so the report names the step that is exported: the best by delivery.
    if eval_config is not None:
        _closed_loop(args, result, table, eval_config)
        rescore(result, tr, va)
    print(format_report(result.report, table))
    if args.compare_scratch:
        s = comparison["steps"]
        saving = comparison["saving"]
        mean = f" (mean of {args.compare_seeds} seeds)" if args.compare_seeds > 1 else ""
        print(f"steps to {100 * args.target_accuracy:.1f}%{mean}: transfer {s['transfer']}, scratch {s['scratch']}"
              + (f" ({100 * saving:.0f}% fewer)" if saving is not None else ""))
        if "per_seed" in comparison:
            print("each seed alone: " + ", ".join(f"transfer {t}, scratch {c}" for t, c in comparison["per_seed"]))
    if args.report:
        histories = None
        if args.compare_scratch:
            histories = comparison["curves"] if "curves" in comparison else {
                "transfer": comparison["transfer"].history, "scratch": comparison["scratch"].history}
        save_history(args.report, result.history, {**result.report, "histories": histories} if histories else result.report)
    if args.out:
        provenance = {
            "runs": [ws.runs[i] for i in train_idx], "val_runs": [ws.runs[i] for i in val_idx],
            "run_digests": {ws.runs[i]: ws.run_digests[i] for i in range(len(ws.runs)) if i < len(ws.run_digests)},
            "steps": result.report["steps"], "seed": settings.seed, "hidden": settings.hidden, "lr": settings.lr,
            "batch": settings.batch, "init_from": args.init_from,
            "train_accuracy": result.report["train"]["accuracy"],
            "val_accuracy": (result.report.get("val") or {}).get("accuracy"),
            **({"closed_loop": result.report["closed_loop"]} if "closed_loop" in result.report else {}),
        }
        digest = export_policy(result.net, args.out, mode=args.mode, primitives=table, provenance=provenance)
        print(f"{args.out}: exported (sha256 {digest[:16]}…)")
    return 0


def _closed_loop(args: argparse.Namespace, result: Any, table: Any, config: Any) -> None:
    from trackd.sim.scoring import select_by_delivery

    select_by_delivery(result, mode=args.mode, table=table, config=config, courses=args.eval_courses,
                       seed=args.eval_seed, difficulty=args.eval_difficulty, say=lambda line: print(line, flush=True))


def _export(args: argparse.Namespace) -> int:
    from trackd.learn.export import export_policy
    from trackd.learn.train import net_from_checkpoint

    net = net_from_checkpoint(args.checkpoint)
    digest = export_policy(net, args.out, mode=args.mode, primitives=primitives(), provenance={"checkpoint": args.checkpoint})
    print(f"{args.out}: exported (sha256 {digest[:16]}…)")
    return 0


def _info(args: argparse.Namespace) -> int:
    from trackd.inference.policyfile import load_policy_file

    pf = load_policy_file(args.policy)
    meta = {k: v for k, v in pf.meta.items() if k != "primitives"}
    meta["primitives"] = [p["name"] for p in pf.meta["primitives"]]
    meta["file_sha256"] = pf.file_sha256
    json.dump(meta, sys.stdout, indent=1, sort_keys=True)
    print()
    return 0


def _plot(args: argparse.Namespace) -> int:
    from trackd.errors import UsageError
    from trackd.learn.report import load_history, plot_curves

    if args.run:
        from trackd.learn.dataset import read_run
        from trackd.log.plot import plot_records

        run = read_run(args.run)
        say_skipped("plot", [run])
        plot_records(run.header, run.records, args.out, title=run.name, table=primitives())
    elif args.reports:
        histories: dict[str, Any] = {}
        baselines: dict[str, float] = {}
        for path in args.reports:
            data = load_history(path)
            inner = data["report"].get("histories")
            labels = [f"{Path(path).stem} {k}" for k in inner] if inner else [Path(path).stem]
            histories.update(dict(zip(labels, inner.values())) if inner else {labels[0]: data["history"]})
            # Always answering the commonest action: the floor an accuracy curve is read against.
            part = data["report"].get("val") or data["report"].get("train") or {}
            if part.get("majority"):
                baselines.update({label: part["majority"]["accuracy"] for label in labels})
        plot_curves(histories, args.out, baselines=baselines)
    else:
        raise UsageError("give training reports to plot, or --run LOG")
    print(f"{args.out}: written")
    return 0
