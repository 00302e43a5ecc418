"""Corrections: the ticks an operator drove while a policy drove, as training data for that policy.

While a learned controller drives, the operator takes over where it goes wrong (the pad's or the
keyboard's dead-man: teleop wins over the policy in the arbiter) and hands back when it is right
again. In the run's log those ticks are ``source == "teleop"``: they are labels, and the m
observations up to each of them — what the policy itself saw on its way there, its own history
— are their windows, exactly as :func:`trackd.learn.dataset.build_windows` cuts every teleop
window. That is the pipeline's correction round (reproduction/corrections.py), as a command:

    trackd learn correct DEMOS... CORRECTIONS... --init POLICY.npz --out NEW.npz

The new policy is trained by the paper's transfer learning from ``--init`` (its LSTM layers
restored, the final layer fresh) on every window of the runs given: the corrections, and the
demos the policy was trained on if they are given too. The final layer starts afresh, so what
the policy did well must be in the data: trained on correction runs alone it learns only the
corrected moments. Give the demos, or ``--accepted``: the ticks the policy drove while the
operator watched and let it are labels too, with the policy's own action (the operator accepted
it by not taking over), so the runs themselves carry what it did right. Measured on the shipped
mobility controller, 6 correction runs by the simulator's demonstrator (``trackd sim record
--correct``, courses random:61000…61005) and 30 unseen courses (random:80000…80029): the
controller delivered on 28; corrected from the correction runs alone, on 0 of the first 10;
with ``--accepted``, on 29.

The report counts the corrected ticks per action and the windows, and puts the accuracy of
``--init`` and of the new policy on the corrected windows side by side.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from trackd.errors import TrackdError, UsageError
from trackd.learn.dataset import Run, WindowSet, build_windows
from trackd.records import SOURCE_POLICY, SOURCE_TELEOP

__all__ = ["CorrectionRuns", "count_corrections", "correct_command", "predict"]


@dataclass
class RunCorrections:
    """Who drove one run's ticks of one mode."""

    name: str
    policy_ticks: int
    operator_ticks: int
    #: Times the operator took over from the policy (a policy tick followed by an operator tick).
    takeovers: int
    #: Applied action ID -> operator ticks, in the runs where the policy drove too.
    actions: Counter[int]

    @property
    def is_correction(self) -> bool:
        """The policy drove and the operator took over: its operator ticks are corrections."""
        return self.policy_ticks > 0 and self.operator_ticks > 0


@dataclass
class CorrectionRuns:
    runs: list[RunCorrections]

    @property
    def corrected_ticks(self) -> int:
        return sum(r.operator_ticks for r in self.runs if r.is_correction)

    @property
    def takeovers(self) -> int:
        return sum(r.takeovers for r in self.runs)

    def actions(self) -> Counter[int]:
        total: Counter[int] = Counter()
        for r in self.runs:
            total.update(r.actions)
        return total

    def correction_indices(self) -> list[int]:
        return [i for i, r in enumerate(self.runs) if r.is_correction]


def count_corrections(runs: Sequence[Run], mode: str) -> CorrectionRuns:
    """Who drove each run's ``mode`` ticks."""
    out = []
    for run in runs:
        ticks = [t for t in run.ticks if t.mode == mode]
        policy = sum(1 for t in ticks if t.source == SOURCE_POLICY)
        operator = [t for t in ticks if t.source == SOURCE_TELEOP]
        takeovers = sum(1 for a, b in zip(ticks, ticks[1:]) if a.source == SOURCE_POLICY and b.source == SOURCE_TELEOP)
        actions: Counter[int] = Counter(int(t.applied) for t in operator) if policy else Counter()
        out.append(RunCorrections(run.name, policy, len(operator), takeovers, actions))
    return CorrectionRuns(out)


def accepted_windows(runs: Sequence[Run], indices: Sequence[int], *, mode: str, window: int, classes: int) -> WindowSet:
    """Windows ending at the ticks the policy drove in the runs ``indices`` of ``runs``, labelled
    with the action it applied (``build_windows``' rules otherwise: one mode, no gap)."""
    from trackd.learn.dataset import segments

    xs, ys, owners = [], [], []
    for index in indices:
        for seg in segments(runs[index].ticks):
            if seg[0].mode != mode or len(seg) < window:
                continue
            obs = np.asarray([t.obs for t in seg], dtype=np.float32)
            for end in range(window - 1, len(seg)):
                if seg[end].source == SOURCE_POLICY and 0 <= seg[end].applied < classes:
                    xs.append(obs[end - window + 1 : end + 1])
                    ys.append(int(seg[end].applied))
                    owners.append(index)
    width = len(runs[0].ticks[0].obs) if runs and runs[0].ticks else 4
    x = np.stack(xs) if xs else np.zeros((0, window, width), dtype=np.float32)
    return WindowSet(x, np.asarray(ys, dtype=np.int64), np.asarray(owners, dtype=np.int32), [r.name for r in runs],
                     mode, window, classes, run_digests=[r.digest() for r in runs])


def _joined(a: WindowSet, b: WindowSet) -> WindowSet:
    return replace(a, x=np.concatenate([a.x, b.x]), y=np.concatenate([a.y, b.y]), run=np.concatenate([a.run, b.run]))


def predict(net: Any, windows: WindowSet, batch: int = 1024) -> np.ndarray:
    """``net``'s action for each window (a :class:`~trackd.learn.model.PolicyNet`'s classes)."""
    import torch

    net.eval()
    out = []
    with torch.no_grad():
        for i in range(0, len(windows), batch):
            out.append(net(torch.from_numpy(windows.x[i : i + batch])).argmax(1).numpy())
    return np.concatenate(out) if out else np.zeros(0, dtype=np.int64)


def _accuracy(predicted: np.ndarray, labels: np.ndarray) -> float:
    return float((predicted == labels).mean()) if len(labels) else 0.0


def _load_init(path: str, table: Any) -> tuple[Any, Any, np.ndarray]:
    """(policy file, its network, its class -> running action ID map), refused in one line when
    it does not fit the running primitive table."""
    from trackd.inference.policyfile import check_schema, load_policy_file
    from trackd.learn.model import ModelSpec, PolicyNet
    from trackd.records import OBSERVATION_FEATURES

    if not path.endswith(".npz"):
        raise UsageError(f"--init {path}: expected the policy file (.npz) that drove the correction runs")
    policy = load_policy_file(path)
    class_map = check_schema(policy, features=OBSERVATION_FEATURES, primitives_fingerprint=table.fingerprint())
    w = policy.weights
    spec = ModelSpec(classes=policy.classes, window=policy.window, hidden=w.hidden, layers=w.layers, features=policy.features)
    return policy, PolicyNet.from_weights(spec, w), class_map


def _check_shape(args: argparse.Namespace, weights: Any) -> None:
    """Transfer keeps --init's LSTM layers, so its shape is the new policy's."""
    asked = []
    if args.paper_size or (args.hidden and args.hidden != weights.hidden):
        asked.append(f"--hidden {args.hidden or 'of --paper-size'}")
    if args.layers != weights.layers and args.layers != 2:
        asked.append(f"--layers {args.layers}")
    if asked:
        raise UsageError(f"{', '.join(asked)}: the new policy keeps --init's LSTM layers, "
                         f"{weights.layers} x {weights.hidden} units; leave the size out")


def correct_command(args: argparse.Namespace) -> int:
    """``trackd learn correct``: the command behind trackd/cli/learn.py's ``correct`` block."""
    from trackd.cli.learn import _primitives, _say_skipped, train_settings
    from trackd.learn.dataset import read_runs, split_runs
    from trackd.learn.export import export_policy
    from trackd.learn.report import ProgressBar
    from trackd.learn.train import train

    table = _primitives()
    policy, before_net, class_map = _load_init(args.init, table)
    mode = policy.mode or "mobility"
    _check_shape(args, policy.weights)
    runs = read_runs(args.runs)
    _say_skipped("correct", runs)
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
    train_idx, val_idx = split_runs(ws.runs, val_fraction=0.0, val_names=args.val)
    fixes = ws.subset([i for i in who.correction_indices() if i in train_idx])
    accepted = None
    if args.accepted:
        accepted = accepted_windows(runs, who.correction_indices(), mode=mode, window=policy.window,
                                    classes=table.num_classes)
        ws = _joined(ws, accepted)
    tr, va = ws.subset(train_idx), (ws.subset(val_idx) if val_idx else None)
    settings = replace(train_settings(args), hidden=policy.weights.hidden, layers=policy.weights.layers)
    bar = ProgressBar(settings.steps) if not args.no_progress else None
    result = train(tr, va, settings, init_from=policy.weights, progress=bar.update if bar else None)
    if bar:
        bar.close()
    before = class_map[predict(before_net, fixes)] if len(fixes) else np.zeros(0, dtype=np.int64)
    after = predict(result.net, fixes)
    before_all, after_all = class_map[predict(before_net, tr)], predict(result.net, tr)
    report = {
        "corrected_ticks": who.corrected_ticks, "takeovers": who.takeovers,
        "actions": {table.describe(a): n for a, n in sorted(who.actions().items())},
        "windows": {"corrected": int(len(fixes)), "train": len(tr), "val": len(va) if va is not None else 0,
                    "accepted": 0 if accepted is None else len(accepted.subset(train_idx))},
        "accuracy_corrected": {"before": _accuracy(before, fixes.y), "after": _accuracy(after, fixes.y)},
        "accuracy_train": {"before": _accuracy(before_all, tr.y), "after": _accuracy(after_all, tr.y)},
        "steps": result.report["steps"], "best_step": result.report.get("best_step"),
    }
    print(format_correction_report(report, args.init, args.out))
    provenance = {
        "runs": [ws.runs[i] for i in train_idx], "val_runs": [ws.runs[i] for i in val_idx],
        "run_digests": dict(zip(ws.runs, ws.run_digests)), "init_from": args.init, "corrections": report,
        "steps": result.report["steps"], "seed": settings.seed, "hidden": settings.hidden, "lr": settings.lr,
        "batch": settings.batch, "train_accuracy": result.report["train"]["accuracy"],
        "val_accuracy": (result.report.get("val") or {}).get("accuracy"),
    }
    digest = export_policy(result.net, args.out, mode=mode, primitives=table, provenance=provenance)
    print(f"{args.out}: exported (sha256 {digest[:16]}…)")
    return 0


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
