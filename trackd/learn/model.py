"""The policy network (torch, training side): normalisation → 2-layer LSTM → fully connected → logits.

Softmax is applied by the loss when training and by argmax when acting, so the network returns
logits. The numpy runtime (:mod:`trackd.inference.sliding`) computes the same function per tick.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from trackd.inference.sliding import LstmWeights
from trackd.model.records import OBSERVATION_FEATURES

#: Paper size: 800 hidden units per layer; windows of 25 (mobility) and 55 (manipulation) ticks.
PAPER_HIDDEN = 800
PAPER_WINDOWS = {"mobility": 25, "manipulation": 55}
#: Default for this project's tools: 64 hidden units. The paper's size costs ~0.5–0.65 s per Adam
#: step (batch 64, m = 25) on this project's 2-core CPU, ~30–40 min for the paper's 3,500 steps
#: (~0.27 s with ``--bf16``); 64 units train in a minute or two and fit the simulator's demos about
#: as well (validation accuracy ~75 %). ``--paper-size`` restores 800.
DEFAULT_HIDDEN = 64
DEFAULT_LAYERS = 2
#: A sonar with no echo reads NaN; the network sees the sensor's far limit instead.
NO_ECHO_CM = 400.0


@dataclass(frozen=True)
class ModelSpec:
    classes: int
    window: int = PAPER_WINDOWS["mobility"]
    hidden: int = DEFAULT_HIDDEN
    layers: int = DEFAULT_LAYERS
    features: tuple[str, ...] = OBSERVATION_FEATURES

    def to_dict(self) -> dict[str, object]:
        d = asdict(self)
        d["features"] = list(self.features)
        return d

    @classmethod
    def from_dict(cls, data: dict[str, object]) -> ModelSpec:
        return cls(
            classes=int(data["classes"]),  # type: ignore[arg-type]
            window=int(data["window"]),  # type: ignore[arg-type]
            hidden=int(data["hidden"]),  # type: ignore[arg-type]
            layers=int(data["layers"]),  # type: ignore[arg-type]
            features=tuple(data["features"]),  # type: ignore[arg-type]
        )


def default_fill(features: tuple[str, ...]) -> np.ndarray:
    return np.array([NO_ECHO_CM if name == "distance_cm" else 0.0 for name in features], dtype=np.float32)


class PolicyNet(nn.Module):
    """Observation windows (B, m, F) → logits (B, classes)."""

    def __init__(self, spec: ModelSpec, mean: np.ndarray | None = None, std: np.ndarray | None = None,
                 fill: np.ndarray | None = None) -> None:
        super().__init__()
        self.spec = spec
        n = len(spec.features)
        self.register_buffer("norm_mean", torch.as_tensor(np.zeros(n) if mean is None else mean, dtype=torch.float32))
        self.register_buffer("norm_std", torch.as_tensor(np.ones(n) if std is None else std, dtype=torch.float32))
        self.register_buffer("norm_fill", torch.as_tensor(default_fill(spec.features) if fill is None else fill, dtype=torch.float32))
        self.lstm = nn.LSTM(n, spec.hidden, num_layers=spec.layers, batch_first=True)
        self.fc = nn.Linear(spec.hidden, spec.classes)

    def normalise(self, x: torch.Tensor) -> torch.Tensor:
        x = torch.where(torch.isfinite(x), x, self.norm_fill)
        return (x - self.norm_mean) / self.norm_std

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out, _ = self.lstm(self.normalise(x))
        return self.fc(out[:, -1])

    def reset_head(self) -> None:
        """Re-initialise the final layer (transfer learning keeps the LSTM layers)."""
        self.fc.reset_parameters()

    def to_weights(self) -> LstmWeights:
        def a(t: torch.Tensor) -> np.ndarray:
            return t.detach().cpu().to(torch.float32).numpy().copy()

        layers = range(self.spec.layers)
        return LstmWeights(
            w_ih=[a(getattr(self.lstm, f"weight_ih_l{k}")) for k in layers],
            w_hh=[a(getattr(self.lstm, f"weight_hh_l{k}")) for k in layers],
            b_ih=[a(getattr(self.lstm, f"bias_ih_l{k}")) for k in layers],
            b_hh=[a(getattr(self.lstm, f"bias_hh_l{k}")) for k in layers],
            fc_w=a(self.fc.weight),
            fc_b=a(self.fc.bias),
            mean=a(self.norm_mean),
            std=a(self.norm_std),
            fill=a(self.norm_fill),
        )

    @classmethod
    def from_weights(cls, spec: ModelSpec, weights: LstmWeights) -> PolicyNet:
        net = cls(spec, weights.mean, weights.std, weights.fill)
        net.load_lstm(weights)
        with torch.no_grad():
            net.fc.weight.copy_(torch.as_tensor(weights.fc_w))
            net.fc.bias.copy_(torch.as_tensor(weights.fc_b))
        return net

    def load_lstm(self, weights: LstmWeights) -> None:
        """Copy the LSTM layers (and normalisation) from ``weights``; the head is untouched."""
        if weights.layers != self.spec.layers or weights.hidden != self.spec.hidden or weights.features != len(self.spec.features):
            raise ValueError(
                f"LSTM shape differs: {weights.layers} layers × {weights.hidden} units over {weights.features} features, "
                f"this model has {self.spec.layers} × {self.spec.hidden} over {len(self.spec.features)}"
            )
        with torch.no_grad():
            for k in range(self.spec.layers):
                for name, src in (("weight_ih", weights.w_ih), ("weight_hh", weights.w_hh), ("bias_ih", weights.b_ih), ("bias_hh", weights.b_hh)):
                    getattr(self.lstm, f"{name}_l{k}").copy_(torch.as_tensor(src[k]))
            self.norm_mean.copy_(torch.as_tensor(weights.mean))
            self.norm_std.copy_(torch.as_tensor(weights.std))
            self.norm_fill.copy_(torch.as_tensor(weights.fill))
