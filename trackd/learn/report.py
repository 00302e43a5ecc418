"""Training reports: accuracy, per-class recall, confusion matrix, progress (tqdm), and curves."""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from trackd.model.actions import PrimitiveTable


def confusion(labels: np.ndarray, predicted: np.ndarray, classes: int) -> np.ndarray:
    """(classes, classes) counts; row = true class, column = predicted."""
    m = np.zeros((classes, classes), dtype=np.int64)
    np.add.at(m, (labels, predicted), 1)
    return m


def metrics(labels: np.ndarray, predicted: np.ndarray, classes: int) -> dict[str, Any]:
    m = confusion(labels, predicted, classes)
    support = m.sum(axis=1)
    present = [int(c) for c in np.flatnonzero(support | m.sum(axis=0))]
    recall = {int(c): float(m[c, c] / support[c]) for c in present if support[c]}
    majority = int(np.argmax(support)) if support.sum() else 0
    return {
        "accuracy": float(np.trace(m) / max(1, m.sum())),
        "samples": int(m.sum()),
        # The floor any model must beat: always answering the most common true class.
        "majority": {"class": majority, "accuracy": float(support[majority] / max(1, support.sum()))},
        "recall": recall,
        "support": {int(c): int(support[c]) for c in present},
        "classes": present,
        "confusion": m[np.ix_(present, present)].tolist(),
    }


def format_report(report: dict[str, Any], table: PrimitiveTable | None = None) -> str:
    """Plain-text report: accuracies, steps, per-class recall and the confusion matrix."""

    def name(c: int) -> str:
        return table.describe(c) if table is not None and c < table.num_classes else str(c)

    lines = [f"mode {report.get('mode', '?')}: {report.get('steps', 0)} steps, stopped: {report.get('stopped', '?')}"]
    for split in ("train", "val"):
        part = report.get(split)
        if part:
            line = f"{split:5s} accuracy {100 * part['accuracy']:6.2f}% over {part['samples']} windows"
            majority = part.get("majority")
            if majority:
                gain = 100 * (part["accuracy"] - majority["accuracy"])
                line += (f"; always answering {name(majority['class'])} would score "
                         f"{100 * majority['accuracy']:.2f}% ({gain:+.2f} pp)")
            lines.append(line)
        elif split == "val":
            lines.append("val   none (every window trains: a single run, as in the paper, or no run could be held "
                         "out without taking an action out of training)")
    train_part = report.get("train") or {}
    support = train_part.get("support", {})
    labelled = [c for c in train_part.get("classes", []) if support.get(c, support.get(str(c)))]
    if len(labelled) == 1:
        mode = report.get("mode", "?")
        lines.append(f"the {mode} data holds one action ({name(labelled[0])}): every window is that action, so "
                     "these accuracies say nothing of the policy; check it in closed loop instead, that the "
                     "mission's manipulation phase completes: `trackd sim eval --config CONFIG` (failures "
                     "by kind) or `learn train --eval-courses N`")
    for held, lacking in unmirrored(labelled, table):
        lines.append(f"train lacks {lacking}, the mirror of {held}: no window shows it, so the controller cannot "
                     f"learn it; demonstrate it too (on the simulator, `sim record --course teach` courses hold "
                     f"each skill to both sides)")
    missing = report.get("val_missing_actions")
    if missing:
        lines.append("val   lacks " + ", ".join(name(c) for c in missing) + " (only in training runs): their "
                     "recall is not measured")
    closed = report.get("closed_loop")
    if closed:
        chosen = next((c for c in closed["scores"] if c["step"] == closed["exported_step"]), None)
        rate = f" ({chosen['delivered']} of {chosen['courses']} courses)" if chosen else ""
        lines.append(f"to export: the weights of step {closed['exported_step']}, the best delivery rate{rate} of the "
                     f"{len(closed['scores'])} best by validation accuracy (the best of all: step {report.get('best_step')})")
    elif report.get("best_step") is not None:
        lines.append(f"to export: the weights of step {report['best_step']}, the best validation accuracy")
    else:
        lines.append(f"to export: the weights of the last step ({report.get('steps', 0)}; no validation to choose by)")
    if report.get("target_accuracy") is not None:
        reached = report.get("steps_to_target")
        lines.append(f"steps to {100 * report['target_accuracy']:.1f}% validation accuracy: {reached if reached is not None else 'not reached'}")
    part = report.get("val") or report.get("train")
    if part:
        which = "val" if report.get("val") else "train"
        lines.append(f"per-class recall ({which}):")
        for c in part["classes"]:
            if str(c) in part["recall"] or c in part["recall"]:
                r = part["recall"].get(c, part["recall"].get(str(c)))
                s = part["support"].get(c, part["support"].get(str(c)))
                lines.append(f"  {name(c):32s} {100 * r:6.2f}%  (n={s})")
        lines.append(f"confusion ({which}; rows true, columns predicted): " + " ".join(str(c) for c in part["classes"]))
        for c, row in zip(part["classes"], part["confusion"]):
            lines.append(f"  {c:>3} " + " ".join(f"{v:5d}" for v in row))
    return "\n".join(lines)


def unmirrored(labelled: list[int], table: PrimitiveTable | None) -> list[tuple[str, str]]:
    """(held, lacking) for each arm primitive or steering direction the labels ``labelled`` hold
    on one side only: ``recover-right`` without ``recover-left`` (a topple to the left would go
    unanswered), a left turn without a right one. The robot is symmetric; its demos must be too."""
    if table is None or not labelled:
        return []
    actions = [table.decode(c) for c in labelled if c < table.num_classes]
    used = {table[a.arm].name for a in actions}
    out = []
    for name in sorted(used):
        for side, other in (("left", "right"), ("right", "left")):
            mirror = name.replace(side, other)
            if side in name and mirror in table.names and mirror not in used:
                out.append((name, mirror))
    steers = {a.steer for a in actions}
    if steers & {-1, 1} and not {-1, 1} <= steers:
        held = "a left turn" if -1 in steers else "a right turn"
        out.append((held, "a right turn" if held == "a left turn" else "a left turn"))
    return out


class ProgressBar:
    """Training progress with loss, accuracy and an ETA (tqdm), printed by rank 0 alone.

    On a terminal it is a bar redrawn in place. Into a file or a pipe (a CI log, journald, `tee`)
    it is a plain line every ``interval_s`` seconds, since carriage returns make such a log one
    unreadable line. :meth:`close` ends with one line naming the steps done (fewer than planned
    when training stopped early), the time taken and the last loss and accuracy.
    """

    def __init__(self, total: int, stream: TextIO | None = None, *, interval_s: float = 5.0,
                 rank: int | None = None, clock: Callable[[], float] = time.monotonic) -> None:
        self.total = max(1, total)
        self.stream = stream or sys.stderr
        self.interval_s = interval_s
        #: Under torchrun every rank runs the same loop; one voice is enough.
        self.enabled = (_rank() if rank is None else rank) == 0
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._clock = clock
        self._start = clock()
        self._next_line = self._start + interval_s
        self._step = 0
        self._postfix = ""
        self._closed = False
        self._bar: Any = None
        if self.enabled and self.tty:
            from tqdm import tqdm

            self._bar = tqdm(total=self.total, file=self.stream, desc="train", unit="step", dynamic_ncols=True)

    def update(self, step: int, loss: float, accuracy: float, val_accuracy: float | None = None) -> None:
        if not self.enabled:
            return
        val = f" val {100 * val_accuracy:5.1f}%" if val_accuracy is not None else ""
        self._postfix = f"loss {loss:.4f} acc {100 * accuracy:5.1f}%{val}"
        self._step = step
        if self._bar is not None:
            self._bar.set_postfix_str(self._postfix, refresh=False)
            self._bar.update(step - self._bar.n)  # tqdm redraws at most ten times a second
            return
        now = self._clock()
        if now >= self._next_line:
            self._next_line = now + self.interval_s
            self.stream.write(self._meter(now) + "\n")
            self.stream.flush()

    def close(self) -> None:
        if not self.enabled or self._closed:
            return
        self._closed = True
        if self._bar is not None:
            self._bar.close()
        from tqdm import tqdm

        elapsed = self._clock() - self._start
        rate = f", {self._step / elapsed:.1f} steps/s" if elapsed > 0 else ""
        self.stream.write(f"trained {self._step} of {self.total} steps in {tqdm.format_interval(elapsed)}{rate}"
                          + (f"; {self._postfix}" if self._postfix else "") + "\n")
        self.stream.flush()

    def _meter(self, now: float) -> str:
        from tqdm import tqdm

        return tqdm.format_meter(min(self._step, self.total), self.total, now - self._start, prefix="train",
                                 unit="step", postfix=self._postfix)


def _rank() -> int:
    """This process's torch.distributed rank; torchrun's RANK before the process group is up."""
    try:
        import torch.distributed as dist
    except ImportError:
        dist = None  # type: ignore[assignment]
    if dist is not None and dist.is_available() and dist.is_initialized():
        return int(dist.get_rank())
    return int(os.environ.get("RANK", "0") or 0)


def save_history(path: str | Path, history: Sequence[dict[str, Any]], report: dict[str, Any]) -> None:
    Path(path).write_text(json.dumps({"history": list(history), "report": report}, indent=1))


def load_history(path: str | Path) -> dict[str, Any]:
    from trackd.errors import InputError
    from trackd.inputfiles import REPORT, read_regular

    raw = read_regular(path, REPORT)  # a FIFO or /dev/zero is one line, not a hang
    try:
        data = json.loads(raw.decode("utf-8"))
    except RecursionError:
        raise InputError(f"{path}: not a training report (nested too deep)") from None
    except (ValueError, UnicodeDecodeError) as exc:  # JSONDecodeError is a ValueError
        raise InputError(f"{path}: not a training report ({str(exc)[:120]})") from None
    if not isinstance(data, dict) or "history" not in data:
        raise InputError(f"{path}: not a training report (no 'history')")
    return data


def plot_curves(histories: dict[str, Sequence[dict[str, Any]]], out: str | Path, *,
                baselines: dict[str, float] | None = None) -> None:
    """Loss and accuracy against step for one or more trainings (e.g. transfer vs scratch)."""
    import matplotlib.pyplot as plt

    fig = draw_curves(histories, baselines=baselines)
    fig.savefig(out, dpi=100)
    plt.close(fig)


def draw_curves(histories: dict[str, Sequence[dict[str, Any]]], *,
                baselines: dict[str, float] | None = None) -> Any:
    """The figure of :func:`plot_curves`, not yet saved. Each training has one colour, its train
    curve solid and its validation curve dashed; the accuracy axis spans 0..100 %, so that two
    trainings are never made to look further apart than they are. ``baselines`` (label → the
    majority-class accuracy, 0..1) are drawn dotted."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from trackd.colors import BASELINE_STYLE, ROLE_STYLES, run_colour

    fig, (ax_loss, ax_acc) = plt.subplots(1, 2, figsize=(10, 4))
    for index, (label, history) in enumerate(histories.items()):
        colour = run_colour(index)
        # A mean validation curve over seeds (trackd.learn.transfer) has no per-batch entries.
        batches = [h for h in history if "loss" in h]
        if batches:
            steps = [h["step"] for h in batches]
            # Per-batch figures are noisy: draw their running mean over ~2 % of the steps.
            span = max(1, len(batches) // 50)
            style = {"color": colour, "linestyle": ROLE_STYLES["train"]}
            ax_loss.plot(steps, _running_mean([h["loss"] for h in batches], span), label=f"{label} train", **style)
            ax_acc.plot(steps, _running_mean([100 * h["accuracy"] for h in batches], span), label=f"{label} train",
                        **style)
        val = [(h["step"], h.get("val_loss"), h["val_accuracy"]) for h in history if h.get("val_accuracy") is not None]
        if val:
            style = {"color": colour, "linestyle": ROLE_STYLES["val"]}
            if all(v[1] is not None for v in val):
                ax_loss.plot([v[0] for v in val], [v[1] for v in val], label=f"{label} val", **style)
            ax_acc.plot([v[0] for v in val], [100 * v[2] for v in val], label=f"{label} val", **style)
        if baselines and label in baselines:
            ax_acc.axhline(100 * baselines[label], color=colour, linestyle=BASELINE_STYLE, linewidth=1.0,
                           label=f"{label}: always the majority class")
    ax_loss.set(xlabel="step", ylabel="class-weighted cross-entropy", title="loss")
    ax_acc.set(xlabel="step", ylabel="accuracy [%]", title="accuracy")
    ax_acc.set_ylim(0, 100)
    for ax in (ax_loss, ax_acc):
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def _running_mean(values: Sequence[float], span: int) -> np.ndarray:
    v = np.asarray(values, dtype=float)
    if span <= 1 or len(v) < span:
        return v
    c = np.cumsum(np.insert(v, 0, 0.0))
    head = c[1:span] / np.arange(1, span)
    return np.concatenate([head, (c[span:] - c[:-span]) / span])
