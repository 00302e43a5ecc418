"""Training: class-weighted cross-entropy, Adam, seeded and deterministic, resumable, early stopping.

One step draws a batch of windows (with replacement, from a seeded generator whose state is in
the checkpoint, so a resumed run continues exactly as an uninterrupted one); its gradient norm is
recorded, and the gradient clipped to ``clip_grad_norm``. Validation runs every ``val_every``
steps; training stops when validation accuracy has not improved for ``patience`` evaluations, and
the best weights are kept. With one run there is no validation set (the paper's
case): every window trains and training runs its ``steps``.

Under ``torchrun`` (``torch.distributed`` initialised) the model is wrapped in
DistributedDataParallel: every rank draws its own batches (generator seeded with seed + rank),
gradients are averaged, and rank 0 alone writes checkpoints and prints progress.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from trackd.errors import InputError
from trackd.learn.dataset import WindowSet, class_weights, mirrored, normalisation
from trackd.learn.model import DEFAULT_HIDDEN, DEFAULT_LAYERS, ModelSpec, PolicyNet, default_fill
from trackd.learn.report import metrics

CHECKPOINT_FORMAT = "trackd-train-checkpoint/1"
SCHEDULES = ("constant", "cosine")


@dataclass
class TrainSettings:
    """Every default is what the reproduction (reproduction/pipeline.py) trains its shipped
    mobility controller with, so ``trackd learn train`` with no tuning trains the same way
    (tests/learn/test_defaults.py holds the two, and the CLI's defaults, together)."""

    steps: int = 3000
    batch: int = 64
    lr: float = 1e-3
    seed: int = 0
    hidden: int = DEFAULT_HIDDEN
    layers: int = DEFAULT_LAYERS
    #: Validation accuracy is noisy from one evaluation to the next: validate every 100 steps and
    #: stop only after a long plateau (15 validations, 1500 steps).
    val_every: int = 100
    patience: int = 15
    #: How many of the best validation checkpoints to keep (``TrainResult.candidates``): the ones
    #: ``--eval-courses`` scores in closed loop. 1 keeps only the best.
    keep_best: int = 1
    #: Validation accuracy whose first crossing is reported (transfer vs scratch); None: not tracked.
    target_accuracy: float | None = None
    #: Stop as soon as the target is reached (comparisons of steps-to-target).
    stop_at_target: bool = False
    checkpoint: str | None = None
    checkpoint_every: int = 100
    #: torch threads for training (None: torch's own, all cores). One: these small networks gain
    #: nothing from a second thread, and on a shared 2-core machine two threads spin against each
    #: other (measured 80 vs 680 ms per step).
    threads: int | None = 1
    #: bf16 autocast for the training forward pass (weights, optimiser and evaluation stay fp32):
    #: ~2.4x faster on a CPU with AMX at paper size. The exported policy is fp32 either way.
    bf16: bool = False
    #: Paper eq. 7: scale each class's loss by a weight, here its inverse training frequency raised
    #: to ``class_weight_power`` (1: fully balanced; 0.5: tempered, which keeps rare actions'
    #: recall without giving up so much accuracy on the common ones; 0 or ``class_weighted``
    #: False: plain cross-entropy).
    class_weighted: bool = True
    #: Balanced weights buy rare actions' recall with the common ones' accuracy; 0.5 keeps most of
    #: both (measured on the reproduction's data: validation accuracy 89.6% at 1, 94.8% at 0.5).
    class_weight_power: float = 0.5
    #: "cpu", or "cuda" (under torchrun each rank takes the GPU of its LOCAL_RANK).
    device: str = "cpu"
    #: Learning rate over the run: "constant" (the paper's Adam at ``lr``) or "cosine" (from ``lr``
    #: down to zero at ``steps``: the last steps settle instead of jumping around the minimum).
    schedule: str = "constant"
    #: Scale a step's gradient down to this total norm when it is larger (None: never). The LSTM's
    #: gradient norms are heavy-tailed (median ~2, 1 step in 1000 over 50 at 64 units): each such
    #: spike knocked validation accuracy down by up to 6 pp; at 5 only the top tenth of steps is
    #: touched, and validation swings half as much.
    clip_grad_norm: float | None = 5.0
    #: Observation-noise augmentation: Gaussian noise of this many of each feature's training
    #: standard deviations, drawn afresh for every element of every batch from the batch
    #: generator (0: none, and the batch stream is the same as without the option).
    obs_noise: float = 0.0
    #: Mirror augmentation: the arm primitive each becomes in the mirror
    #: (:func:`trackd.learn.dataset.mirror_arms`); when given, every training window is also
    #: trained on mirrored left for right (:func:`trackd.learn.dataset.mirrored`). Empty: none.
    mirror: tuple[int, ...] = ()


@dataclass
class TrainResult:
    net: PolicyNet
    history: list[dict[str, Any]]
    report: dict[str, Any]
    settings: TrainSettings
    provenance: dict[str, Any] = field(default_factory=dict)
    #: The ``keep_best`` best validation checkpoints, best first: (step, val accuracy, state dict).
    candidates: list[tuple[int, float, dict[str, Any]]] = field(default_factory=list)


def _distributed() -> tuple[int, int]:
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


def build_net(train_set: WindowSet, settings: TrainSettings, init_from: Any = None) -> PolicyNet:
    """A fresh seeded network; with ``init_from`` (LstmWeights) its LSTM layers are restored."""
    torch.manual_seed(settings.seed)
    spec = ModelSpec(classes=train_set.classes, window=train_set.window, hidden=settings.hidden,
                     layers=settings.layers, features=train_set.features)
    fill = default_fill(train_set.features)
    mean, std = normalisation(train_set.x, fill)
    net = PolicyNet(spec, mean, std, fill)
    if init_from is not None:
        try:
            net.load_lstm(init_from)  # the fully connected layer keeps its fresh seeded initialisation
        except ValueError as exc:
            raise InputError(f"--init-from: {exc}; train with --hidden/--layers of the source policy") from None
    return net


def device_for(settings: TrainSettings) -> torch.device:
    if settings.device.startswith("cuda"):
        if not torch.cuda.is_available():
            raise InputError("--device cuda: no CUDA GPU is available here; train with --device cpu")
        import os

        return torch.device(f"cuda:{int(os.environ.get('LOCAL_RANK', 0))}" if settings.device == "cuda" else settings.device)
    return torch.device(settings.device)


def evaluate(net: nn.Module, data: WindowSet, weights: torch.Tensor, batch: int = 1024) -> tuple[float, float, np.ndarray]:
    """(weighted loss, accuracy, predictions) over all of ``data``."""
    device = next(net.parameters()).device
    weights = weights.to(device)
    loss_fn = nn.CrossEntropyLoss(weight=weights, reduction="sum")
    preds = []
    total_loss = 0.0
    net.eval()
    with torch.no_grad():
        for i in range(0, len(data), batch):
            x = torch.from_numpy(data.x[i : i + batch]).to(device)
            y = torch.from_numpy(data.y[i : i + batch]).to(device)
            logits = net(x)
            total_loss += float(loss_fn(logits, y))
            preds.append(logits.argmax(1).cpu().numpy())
    net.train()
    pred = np.concatenate(preds) if preds else np.zeros(0, dtype=np.int64)
    norm = float(weights.cpu()[torch.from_numpy(data.y)].sum()) if len(data) else 1.0
    return total_loss / max(norm, 1e-12), float((pred == data.y).mean()) if len(data) else 0.0, pred


def train(train_set: WindowSet, val_set: WindowSet | None, settings: TrainSettings, *, init_from: Any = None,
          resume: bool = False, progress: Callable[[int, float, float, float | None], None] | None = None) -> TrainResult:
    if len(train_set) == 0:
        raise InputError(f"no {train_set.mode} training windows: the runs hold no teleop ticks in that mode "
                         f"with {train_set.window} consecutive ticks")
    if settings.schedule not in SCHEDULES:
        raise InputError(f"schedule must be one of {', '.join(SCHEDULES)}, got {settings.schedule!r}")
    if settings.clip_grad_norm is not None and not settings.clip_grad_norm > 0:
        raise InputError(f"gradient clipping norm must be > 0, got {settings.clip_grad_norm:g} (0 on the command line: no clipping)")
    if not (math.isfinite(settings.obs_noise) and settings.obs_noise >= 0.0):
        raise InputError(f"observation noise must be >= 0 standard deviations, got {settings.obs_noise:g}")
    if settings.mirror:
        train_set = mirrored(train_set, settings.mirror)
    rank, world = _distributed()
    if settings.threads:
        torch.set_num_threads(settings.threads)
    device = device_for(settings)
    if device.type == "cuda":
        import os

        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
    torch.use_deterministic_algorithms(True, warn_only=device.type != "cpu")
    if settings.bf16:
        check_bf16(device)
    net = build_net(train_set, settings, init_from).to(device)
    if not 0.0 <= settings.class_weight_power <= 1.0:
        raise InputError(f"class weight power must be in 0..1, got {settings.class_weight_power:g}")
    inverse = class_weights(train_set.y, train_set.classes)
    raw = np.where(inverse > 0, inverse ** settings.class_weight_power, 0.0)
    weights = torch.as_tensor(raw, dtype=torch.float32)
    if not settings.class_weighted:
        weights = (weights > 0).float()
    loss_fn = nn.CrossEntropyLoss(weight=weights.to(device))
    model: nn.Module = net
    if world > 1:
        model = nn.parallel.DistributedDataParallel(net, device_ids=[device.index] if device.type == "cuda" else None)
    optim = torch.optim.Adam(model.parameters(), lr=settings.lr)
    gen = torch.Generator().manual_seed(settings.seed * 1000 + rank)
    state = {"step": 0, "history": [], "best": None, "best_acc": -1.0, "best_step": None, "since_best": 0,
             "steps_to_target": None, "stopped": "steps", "top": []}
    ckpt = Path(settings.checkpoint) if settings.checkpoint else None
    if resume and ckpt is not None and ckpt.exists():
        saved = load_checkpoint(ckpt)
        if saved["spec"] != net.spec.to_dict() or saved["world"] != world:
            raise InputError(f"{ckpt}: checkpoint is for another model ({saved['spec']}, {saved['world']} processes); "
                             "delete it or train with its settings")
        net.load_state_dict(saved["model"])  # load_state_dict copies onto the net's device
        optim.load_state_dict(saved["optim"])
        gen.set_state(saved["generators"][rank])
        state.update(saved["state"])
    x_all = torch.from_numpy(train_set.x)
    y_all = torch.from_numpy(train_set.y)
    noise_std = net.norm_std.detach().cpu() * settings.obs_noise
    val_acc: float | None = None
    while state["step"] < settings.steps:
        if settings.schedule == "cosine":
            for group in optim.param_groups:
                group["lr"] = settings.lr * 0.5 * (1.0 + math.cos(math.pi * state["step"] / settings.steps))
        idx = torch.randint(len(train_set), (settings.batch,), generator=gen)
        x, y = x_all[idx], y_all[idx]
        if settings.obs_noise > 0:
            x = x + torch.randn(x.shape, generator=gen) * noise_std
        x, y = x.to(device), y.to(device)
        optim.zero_grad(set_to_none=True)
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=settings.bf16):
            logits = model(x).float()
        loss = loss_fn(logits, y)
        loss.backward()
        grad_norm = float(nn.utils.clip_grad_norm_(model.parameters(), settings.clip_grad_norm or math.inf))
        optim.step()
        state["step"] += 1
        step = state["step"]
        entry: dict[str, Any] = {"step": step, "loss": float(loss.detach()),
                                 "accuracy": float((logits.detach().argmax(1) == y).float().mean()),
                                 "grad_norm": grad_norm}
        stop = False
        if val_set is not None and len(val_set) and (step % settings.val_every == 0 or step == settings.steps):
            entry["val_loss"], val_acc, _ = evaluate(net, val_set, weights)
            entry["val_accuracy"] = val_acc
            if val_acc > state["best_acc"]:
                state.update(best={k: v.detach().cpu().clone() for k, v in net.state_dict().items()}, best_acc=val_acc,
                             best_step=step, since_best=0)
            else:
                state["since_best"] += 1
            _keep_top(state["top"], settings.keep_best, step, val_acc, net)
            target = settings.target_accuracy
            if target is not None and state["steps_to_target"] is None and val_acc >= target:
                state["steps_to_target"] = step
                if settings.stop_at_target:
                    state["stopped"], stop = "target", True
            if state["since_best"] >= settings.patience:
                state["stopped"], stop = "early (validation stopped improving)", True
        state["history"].append(entry)
        if progress is not None and rank == 0:
            progress(step, entry["loss"], entry["accuracy"], val_acc)
        if world > 1:  # every rank stops together, on rank 0's decision
            flag = torch.tensor([1 if stop else 0], device=device)
            torch.distributed.broadcast(flag, 0)
            stop = bool(flag.item())
        if ckpt is not None and (step % settings.checkpoint_every == 0 or stop or step == settings.steps):
            save_checkpoint(ckpt, net, optim, gen, state, world)
        if stop:
            break
    if state["best"] is not None:
        net.load_state_dict(state["best"])
    net = net.cpu()
    report = _report(net, train_set, val_set, weights, state, settings)
    candidates = [(int(c["step"]), float(c["val_accuracy"]), c["weights"]) for c in state.get("top", [])]
    return TrainResult(net, state["history"], report, settings, candidates=candidates)


def _keep_top(top: list[dict[str, Any]], k: int, step: int, val_acc: float, net: nn.Module) -> None:
    """Keep the ``k`` best validation checkpoints, best first (a tie goes to the earlier step)."""
    if k < 1 or (len(top) >= k and val_acc <= top[-1]["val_accuracy"]):
        return
    top.append({"step": step, "val_accuracy": val_acc,
                "weights": {name: v.detach().cpu().clone() for name, v in net.state_dict().items()}})
    top.sort(key=lambda c: (-c["val_accuracy"], c["step"]))
    del top[k:]


def check_bf16(device: torch.device) -> None:
    """Refuse ``--bf16`` in one line where this machine's kernels cannot run an LSTM in bf16
    (oneDNN on a CPU without bf16 support raises deep inside the first step otherwise)."""
    probe = nn.LSTM(4, 4, batch_first=True).to(device)
    try:
        with torch.autocast(device.type, dtype=torch.bfloat16):
            probe(torch.zeros(1, 2, 4, device=device))
    except RuntimeError as exc:
        raise InputError(f"--bf16: this machine cannot run an LSTM in bf16 ({str(exc).split('.')[0]}); "
                         "train without --bf16") from None


def rescore(result: TrainResult, train_set: WindowSet, val_set: WindowSet | None) -> None:
    """Recompute ``result.report``'s accuracies for the weights ``result.net`` holds now: after a
    closed-loop choice loaded another checkpoint, the report and the exported file's provenance
    describe the weights that are exported, not the best by validation."""
    ones = torch.ones(train_set.classes)
    _, _, pred = evaluate(result.net, train_set, ones)
    result.report["train"] = metrics(train_set.y, pred, train_set.classes)
    if val_set is not None and len(val_set):
        _, _, pred = evaluate(result.net, val_set, ones)
        result.report["val"] = metrics(val_set.y, pred, val_set.classes)


def _report(net: PolicyNet, train_set: WindowSet, val_set: WindowSet | None, weights: torch.Tensor,
            state: dict[str, Any], settings: TrainSettings) -> dict[str, Any]:
    report: dict[str, Any] = {"mode": train_set.mode, "steps": state["step"], "stopped": state["stopped"],
                              "best_step": state["best_step"], "target_accuracy": settings.target_accuracy,
                              "steps_to_target": state["steps_to_target"], "settings": dataclasses.asdict(settings)}
    _, _, pred = evaluate(net, train_set, weights)
    report["train"] = metrics(train_set.y, pred, train_set.classes)
    if val_set is not None and len(val_set):
        _, _, pred = evaluate(net, val_set, weights)
        report["val"] = metrics(val_set.y, pred, val_set.classes)
    return report


def save_checkpoint(path: Path, net: PolicyNet, optim: torch.optim.Optimizer, gen: torch.Generator,
                    state: dict[str, Any], world: int) -> None:
    rank, _ = _distributed()
    gens = [gen.get_state()]
    if world > 1:
        gathered: list[Any] = [None] * world
        torch.distributed.all_gather_object(gathered, gen.get_state())
        gens = gathered
    if rank != 0:
        return
    payload = {"format": CHECKPOINT_FORMAT, "spec": net.spec.to_dict(), "model": net.state_dict(),
               "optim": optim.state_dict(), "generators": gens, "state": state, "world": world}
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    from trackd.inputfiles import CHECKPOINT, open_regular

    try:
        with open_regular(path, CHECKPOINT) as f:  # a FIFO or device would hang torch.load
            saved = torch.load(f, map_location="cpu", weights_only=True)
    except InputError:
        raise
    except Exception as exc:  # torch raises many kinds for a damaged file
        raise InputError(f"{path}: not a readable checkpoint ({type(exc).__name__}: {str(exc)[:120]})") from None
    if not isinstance(saved, dict) or saved.get("format") != CHECKPOINT_FORMAT:
        raise InputError(f"{path}: not a trackd training checkpoint")
    return saved


def net_from_checkpoint(path: str | Path) -> PolicyNet:
    saved = load_checkpoint(path)
    net = PolicyNet(ModelSpec.from_dict(saved["spec"]))
    state = saved["state"]["best"] or saved["model"]
    net.load_state_dict(state)
    return net
