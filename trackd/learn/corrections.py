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

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from trackd.errors import UsageError
from trackd.learn.dataset import Run, WindowSet
from trackd.model.records import SOURCE_POLICY, SOURCE_TELEOP

__all__ = ["CorrectionRuns", "accepted_windows", "accuracy", "count_corrections", "joined", "load_init", "predict",
           "split_by_kind"]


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


def split_by_kind(who: CorrectionRuns, *, val_fraction: float, seed: int,
                  val_names: Sequence[str] = ()) -> tuple[list[int], list[int]]:
    """(train, validation) run indices, held out within each kind of run on its own: correction
    runs, demos (the operator drove alone) and the rest. Validation then measures the corrected
    moments and the demos alike, and no kind is held out whole: one correction run always trains."""
    from trackd.learn.dataset import split_runs

    names = [r.name for r in who.runs]
    if val_names:
        return split_runs(names, val_names=val_names)
    kinds: dict[str, list[int]] = {}
    for i, r in enumerate(who.runs):
        kind = "correction" if r.is_correction else "demo" if r.operator_ticks else "other"
        kinds.setdefault(kind, []).append(i)
    train: list[int] = []
    val: list[int] = []
    for members in kinds.values():
        t, v = split_runs([names[i] for i in members], val_fraction=val_fraction, seed=seed)
        train += [members[i] for i in t]
        val += [members[i] for i in v]
    return sorted(train), sorted(val)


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


def joined(a: WindowSet, b: WindowSet) -> WindowSet:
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


def accuracy(predicted: np.ndarray, labels: np.ndarray) -> float:
    return float((predicted == labels).mean()) if len(labels) else 0.0


def load_init(path: str, table: Any) -> tuple[Any, Any, np.ndarray]:
    """(policy file, its network, its class -> running action ID map), refused in one line when
    it does not fit the running primitive table."""
    from trackd.inference.policyfile import check_schema, load_policy_file
    from trackd.learn.model import ModelSpec, PolicyNet
    from trackd.model.records import OBSERVATION_FEATURES

    if not path.endswith(".npz"):
        raise UsageError(f"--init {path}: expected the policy file (.npz) that drove the correction runs")
    policy = load_policy_file(path)
    class_map = check_schema(policy, features=OBSERVATION_FEATURES, primitives_fingerprint=table.fingerprint())
    w = policy.weights
    spec = ModelSpec(classes=policy.classes, window=policy.window, hidden=w.hidden, layers=w.layers, features=policy.features)
    return policy, PolicyNet.from_weights(spec, w), class_map
