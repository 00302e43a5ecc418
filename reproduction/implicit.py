"""The paper's first ablation: an LSTM fed one observation per tick, its state carried (implicit memory).

Same network as the windowed policy (:class:`trackd.learn.model.PolicyNet`), trained
many-to-many: chunks of consecutive ticks of one mode, a class-weighted loss at every tick,
each chunk from a zero state. Acting, the state is carried from the start of the mode (the
controller's ``reset`` at each switch clears it), so the policy's memory is only what the LSTM
keeps — not the explicit window of m observations the paper recommends.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from trackd.inference.sliding import LstmWeights
from trackd.learn.dataset import Run, class_weights, normalisation, segments
from trackd.model.records import OBSERVATION_FEATURES, SOURCE_TELEOP


@dataclass
class Sequences:
    """Per-tick observations and labels of one mode; ``label`` −1 where no teleop action was applied."""

    obs: list[np.ndarray]
    label: list[np.ndarray]

    def flat_labels(self) -> np.ndarray:
        labels = np.concatenate(self.label) if self.label else np.zeros(0, np.int64)
        return labels[labels >= 0]


def sequences(runs: Sequence[Run], mode: str) -> Sequences:
    obs, labels = [], []
    for run in runs:
        for seg in segments(run.ticks):
            if seg[0].mode != mode or len(seg) < 2:
                continue
            obs.append(np.asarray([t.obs for t in seg], dtype=np.float32))
            labels.append(np.asarray([t.applied if t.source == SOURCE_TELEOP else -1 for t in seg], dtype=np.int64))
    return Sequences(obs, labels)


def _chunks(data: Sequences, length: int) -> tuple[np.ndarray, np.ndarray]:
    xs, ys = [], []
    for o, y in zip(data.obs, data.label):
        for start in range(0, max(1, len(o) - length + 1), length // 2):
            xo, yo = o[start : start + length], y[start : start + length]
            if len(xo) < length:  # pad a short segment; padded ticks carry no label
                pad = length - len(xo)
                xo = np.concatenate([xo, np.repeat(xo[-1:], pad, 0)])
                yo = np.concatenate([yo, np.full(pad, -1)])
            xs.append(xo)
            ys.append(yo)
    return np.stack(xs), np.stack(ys)


def train_implicit(train: Sequences, val: Sequences, *, classes: int, hidden: int, layers: int, steps: int,
                   batch: int, lr: float, seed: int, chunk: int = 50, val_every: int = 50, skip: int = 0,
                   clip_grad_norm: float | None = None) -> dict[str, Any]:
    """Train; returns {"weights", "history", "val_accuracy", "train_accuracy", "steps"} (best validation kept)."""
    import torch
    from torch import nn

    from trackd.learn.model import ModelSpec, PolicyNet, default_fill

    torch.manual_seed(seed)
    x, y = _chunks(train, chunk)
    fill = default_fill(OBSERVATION_FEATURES)
    mean, std = normalisation(x, fill)
    net = PolicyNet(ModelSpec(classes=classes, window=1, hidden=hidden, layers=layers), mean, std, fill)
    weights = torch.as_tensor(class_weights(train.flat_labels(), classes), dtype=torch.float32)
    loss_fn = nn.CrossEntropyLoss(weight=weights, ignore_index=-1)
    optim = torch.optim.Adam(net.parameters(), lr=lr)
    gen = torch.Generator().manual_seed(seed)
    xt, yt = torch.from_numpy(x), torch.from_numpy(y)
    history: list[dict[str, Any]] = []
    best: tuple[float, int, Any] = (-1.0, 0, None)
    for step in range(1, steps + 1):
        idx = torch.randint(len(xt), (batch,), generator=gen)
        out, _ = net.lstm(net.normalise(xt[idx]))
        logits = net.fc(out)
        loss = loss_fn(logits.reshape(-1, classes), yt[idx].reshape(-1))
        optim.zero_grad(set_to_none=True)
        loss.backward()
        if clip_grad_norm is not None:
            nn.utils.clip_grad_norm_(net.parameters(), clip_grad_norm)
        optim.step()
        entry: dict[str, Any] = {"step": step, "loss": float(loss.detach())}
        if step % val_every == 0 or step == steps:
            acc = accuracy(net.to_weights(), val, skip=skip)
            entry["val_accuracy"] = acc
            if acc > best[0]:
                best = (acc, step, net.to_weights())
        history.append(entry)
    final = best[2] if best[2] is not None else net.to_weights()
    return {"weights": final, "history": history, "val_accuracy": best[0], "best_step": best[1],
            "train_accuracy": accuracy(final, train, skip=skip), "steps": steps}


def accuracy(weights: LstmWeights, data: Sequences, *, skip: int = 0) -> float:
    """Per-tick accuracy with the state carried through each segment, on ticks ≥ ``skip`` of it
    (``skip`` = m − 1 compares on the same ticks a window of m is scored on)."""
    right = total = 0
    for o, y in zip(data.obs, data.label):
        policy = StatefulLstmPolicy(weights)
        for k, (obs, label) in enumerate(zip(o, y)):
            action = policy.step(obs)
            if k >= skip and label >= 0:
                total += 1
                right += int(action == label)
    return right / total if total else 0.0


def _sigmoid(z: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * z))


class StatefulLstmPolicy:
    """A :class:`trackd.interfaces.Policy`: one LSTM step per tick, the state carried until ``reset``."""

    window = 1

    def __init__(self, weights: LstmWeights) -> None:
        self.w = weights
        self.reset()

    def reset(self) -> None:
        h = self.w.hidden
        self._h = [np.zeros(h, np.float32) for _ in range(self.w.layers)]
        self._c = [np.zeros(h, np.float32) for _ in range(self.w.layers)]

    def logits(self, observation: Any) -> np.ndarray:
        w = self.w
        x = np.asarray(observation, dtype=np.float32)
        x = (np.where(np.isfinite(x), x, w.fill) - w.mean) / w.std
        n = w.hidden
        for k in range(w.layers):
            z = w.w_ih[k] @ x + w.b_ih[k] + w.w_hh[k] @ self._h[k] + w.b_hh[k]
            i, f, g, o = _sigmoid(z[:n]), _sigmoid(z[n : 2 * n]), np.tanh(z[2 * n : 3 * n]), _sigmoid(z[3 * n :])
            self._c[k] = f * self._c[k] + i * g
            self._h[k] = o * np.tanh(self._c[k])
            x = self._h[k]
        return w.fc_w @ x + w.fc_b

    def step(self, observation: Any) -> int:
        return int(np.argmax(self.logits(observation)))
