"""Exact sliding-window LSTM inference in numpy: the paper's semantics at matrix-product speed.

The paper's policy output at tick t is ``LSTM(X_t)`` with ``X_t = o_{t-m+1..t}``, run from a zero
state. Recomputing that window every tick is m chained matrix-vector products per layer, bound by
memory bandwidth. But the m windows that will end at ticks t..t+m-1 are all "in flight" at tick t:
the window that started k ticks ago is at its step k, and every one of them consumes the same o_t
next. So each tick advances all m in-flight windows together — one matrix product per layer over
m rows — the oldest one completes and yields the tick's logits, and its row is reset to zero to
start the newest window. (What does not depend on the new observation — the recurrent products —
is computed after the action has gone out; see :meth:`SlidingWindowLSTM.act`.) Every window still sees exactly its own m observations from a zero state,
so the numbers are those of full recomputation (up to float summation order).

Rows are kept in a ring: the window that starts at tick t lives in row ``t % m``.

No torch here: the daemon runs policies with numpy only (small RSS, fast start-up).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LstmWeights:
    """Weights in torch's own layout (``nn.LSTM`` gate order i, f, g, o).

    ``w_ih[l]``: (4h, in_l), ``w_hh[l]``: (4h, h), ``b_ih[l]``, ``b_hh[l]``: (4h,);
    ``fc_w``: (classes, h), ``fc_b``: (classes,). The normalisation maps a raw observation x to
    ``(x' - mean) / std`` where x' is x with each non-finite feature replaced by ``fill``
    (a sonar that heard no echo reads NaN: it means "nothing in range").

    The policy file stores the two LSTM matrices transposed (``lstm.{l}.w_ih_t``: (in_l, 4h),
    ``lstm.{l}.w_hh_t``: (h, 4h)), the layout the runtime multiplies by, so loading a file
    yields arrays the runtime uses as they are, with no second copy of 30 MB of weights; the
    torch-layout matrices here are then transposed views of them.
    """

    w_ih: Sequence[np.ndarray]
    w_hh: Sequence[np.ndarray]
    b_ih: Sequence[np.ndarray]
    b_hh: Sequence[np.ndarray]
    fc_w: np.ndarray
    fc_b: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    fill: np.ndarray

    @property
    def layers(self) -> int:
        return len(self.w_ih)

    @property
    def hidden(self) -> int:
        return int(self.w_hh[0].shape[1])

    @property
    def features(self) -> int:
        return int(self.w_ih[0].shape[1])

    @property
    def classes(self) -> int:
        return int(self.fc_w.shape[0])

    def to_arrays(self) -> dict[str, np.ndarray]:
        arrays = {"fc.w": self.fc_w, "fc.b": self.fc_b, "norm.mean": self.mean, "norm.std": self.std, "norm.fill": self.fill}
        for layer in range(self.layers):
            arrays[f"lstm.{layer}.w_ih_t"] = self.w_ih[layer].T
            arrays[f"lstm.{layer}.w_hh_t"] = self.w_hh[layer].T
            arrays[f"lstm.{layer}.b_ih"] = self.b_ih[layer]
            arrays[f"lstm.{layer}.b_hh"] = self.b_hh[layer]
        return {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in arrays.items()}

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> LstmWeights:
        """Inverse of :meth:`to_arrays`; raises KeyError/ValueError on missing or misshapen arrays."""
        layers = 0
        while f"lstm.{layers}.w_ih_t" in arrays:
            layers += 1
        if layers == 0:
            raise KeyError("lstm.0.w_ih_t")
        weights = cls(
            w_ih=[np.asarray(arrays[f"lstm.{i}.w_ih_t"]).T for i in range(layers)],
            w_hh=[np.asarray(arrays[f"lstm.{i}.w_hh_t"]).T for i in range(layers)],
            b_ih=[np.asarray(arrays[f"lstm.{i}.b_ih"]) for i in range(layers)],
            b_hh=[np.asarray(arrays[f"lstm.{i}.b_hh"]) for i in range(layers)],
            fc_w=np.asarray(arrays["fc.w"]),
            fc_b=np.asarray(arrays["fc.b"]),
            mean=np.asarray(arrays["norm.mean"]),
            std=np.asarray(arrays["norm.std"]),
            fill=np.asarray(arrays["norm.fill"]),
        )
        weights.check()
        return weights

    def check(self) -> None:
        h, f = self.hidden, self.features
        for layer in range(self.layers):
            inputs = f if layer == 0 else h
            _shape(self.w_ih[layer], (4 * h, inputs), f"lstm.{layer}.w_ih")
            _shape(self.w_hh[layer], (4 * h, h), f"lstm.{layer}.w_hh")
            _shape(self.b_ih[layer], (4 * h,), f"lstm.{layer}.b_ih")
            _shape(self.b_hh[layer], (4 * h,), f"lstm.{layer}.b_hh")
        _shape(self.fc_w, (self.classes, h), "fc.w")
        _shape(self.fc_b, (self.classes,), "fc.b")
        for name, arr in (("norm.mean", self.mean), ("norm.std", self.std), ("norm.fill", self.fill)):
            _shape(arr, (f,), name)
        for name, arr in self._named():
            if arr.dtype.kind != "f":
                raise ValueError(f"{name} has dtype {arr.dtype}, expected floating point")
            if not np.isfinite(arr).all():
                raise UnfitWeights(f"array {name!r} holds non-finite values")
            low, high = _LIMITS.get(name, (-WEIGHT_LIMIT, WEIGHT_LIMIT))
            if arr.size and not (arr.min() >= low and arr.max() <= high):
                worst = float(arr.max()) if arr.max() > high else float(arr.min())
                raise UnfitWeights(f"array {name!r} holds {worst:.4g}, outside [{low:g}, {high:g}] (no trained policy has such values)")

    def _named(self) -> list[tuple[str, np.ndarray]]:
        named = [("fc.w", self.fc_w), ("fc.b", self.fc_b), ("norm.mean", self.mean), ("norm.std", self.std), ("norm.fill", self.fill)]
        for k in range(self.layers):  # the matrices by the names a policy file stores them under
            named += [(f"lstm.{k}.w_ih_t", self.w_ih[k]), (f"lstm.{k}.w_hh_t", self.w_hh[k]),
                      (f"lstm.{k}.b_ih", self.b_ih[k]), (f"lstm.{k}.b_hh", self.b_hh[k])]
        return named


#: Largest |w| accepted in an LSTM or output matrix or bias. Inputs are normalised and hidden
#: states lie in [-1, 1], so a pre-activation beyond ~20 already saturates its gate and its
#: gradient vanishes: training cannot push a weight far past that (the shipped policies' largest
#: is 1.55). 1e3 is ~650x that, and keeps every product in float32 far from overflow
#: (|logit| <= 1e3 * (hidden + 1)). Beyond it a file is damaged or hand-made, not trained.
WEIGHT_LIMIT = 1e3
#: The normalisation is in feature units: degrees and centimetres, |x| <= 1000 for every sensor
#: (sonar max_cm <= 1000). 1e5 is 100x that. The dataset floors std at 1e-6 (a constant feature).
NORM_LIMIT = 1e5
STD_MIN = 1e-6
_LIMITS = {"norm.mean": (-NORM_LIMIT, NORM_LIMIT), "norm.fill": (-NORM_LIMIT, NORM_LIMIT), "norm.std": (STD_MIN, NORM_LIMIT)}


class UnfitWeights(ValueError):
    """Well-formed weights whose values no trained policy has (non-finite or out of bounds)."""


def _shape(arr: np.ndarray, expected: tuple[int, ...], name: str) -> None:
    if arr.shape != expected:
        raise ValueError(f"{name} has shape {arr.shape}, expected {expected}")


class SlidingWindowLSTM:
    """Per-tick logits of a stacked LSTM over the last ``window`` observations, from a zero state.

    ``push(observation)`` returns the logits of the window ending at this observation, or None
    while fewer than ``window`` observations have arrived since construction or :meth:`reset`.

    ``push`` is ``act`` then ``advance``. Most of a tick's arithmetic does not depend on the next
    observation: the recurrent products ``h_l(t) · W_hh_l`` of every in-flight window, and the
    upper layers of the windows that are not completing. ``act`` does only what the action needs
    — layer 0 of all windows (the new observation's input product is a single row) and the upper
    layers of the one completing window (row-vector products) — and ``advance`` does the rest,
    one matrix product per weight matrix over all m windows, once the action has gone out.
    """

    def __init__(self, weights: LstmWeights, window: int, dtype: type = np.float32) -> None:
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        weights.check()
        self.window = m = window
        self.layers = weights.layers
        self.hidden = h = weights.hidden
        self.classes = weights.classes
        self.dtype = dt = np.dtype(dtype)
        self._mean = weights.mean.astype(np.float64)
        self._std = weights.std.astype(np.float64)
        self._fill = weights.fill.astype(np.float64)

        def prep(w: np.ndarray) -> np.ndarray:
            # A policy file's matrices are already stored this way: no copy is made then.
            return np.ascontiguousarray(w.T, dtype=dt)

        self._w_ih = [prep(w) for w in weights.w_ih]  # (in_l, 4h)
        self._w_hh = [prep(w) for w in weights.w_hh]  # (h, 4h)
        self._bias = [(weights.b_ih[k].astype(np.float64) + weights.b_hh[k]).astype(dt) for k in range(self.layers)]
        self._fc_w = prep(weights.fc_w)
        self._fc_b = np.ascontiguousarray(weights.fc_b, dtype=dt)
        L = self.layers
        self._h = np.zeros((L, m, h), dtype=dt)
        self._c = np.zeros((L, m, h), dtype=dt)
        # _rec[l] = h_l · W_hh_l + b_l for every window: the part of the next gates known in advance.
        self._rec = np.zeros((L, m, 4 * h), dtype=dt)
        self._gates = np.empty((m, 4 * h), dtype=dt)
        self._tmp = np.empty((m, h), dtype=dt)
        self._xrow = np.empty((4 * h,), dtype=dt)
        self._count = 0
        self._pending = False
        self.reset()

    @property
    def filled(self) -> bool:
        """Whether the next push completes a window (enough observations have arrived)."""
        return self._count >= self.window - 1

    @property
    def pending(self) -> bool:
        """Whether the last ``act`` still awaits its ``advance``."""
        return self._pending

    def reset(self) -> None:
        """Forget every in-flight window (a mode switch starts afresh)."""
        self._h.fill(0)
        self._c.fill(0)
        self._rec[:] = np.stack(self._bias)[:, None, :]
        self._count = 0
        self._pending = False

    def normalise(self, observation: np.ndarray) -> np.ndarray:
        x = np.asarray(observation, dtype=np.float64).reshape(-1)
        if x.shape[0] != self._mean.shape[0]:
            raise ValueError(f"observation has {x.shape[0]} features, the model takes {self._mean.shape[0]}")
        x = np.where(np.isfinite(x), x, self._fill)
        return (x - self._mean) / self._std

    def push(self, observation: np.ndarray) -> np.ndarray | None:
        logits = self.act(observation)
        self.advance()
        return logits

    def act(self, observation: np.ndarray) -> np.ndarray | None:
        """Consume one observation; return the completing window's logits (None while filling)."""
        if self._pending:
            self.advance()
        h, m = self.hidden, self.window
        x = self.normalise(observation).astype(self.dtype)
        gates = self._gates
        np.matmul(x, self._w_ih[0], out=self._xrow)
        np.add(self._rec[0], self._xrow, out=gates)
        _cell(gates, self._c[0], self._h[0], self._tmp, h)
        tick = self._count
        self._count += 1
        self._pending = True
        if tick < m - 1:
            return None
        oldest = (tick + 1) % m  # started at tick - m + 1: it has now seen exactly m observations
        below = self._h[0, oldest]
        for layer in range(1, self.layers):
            g = below @ self._w_ih[layer] + self._rec[layer, oldest]
            c = self._c[layer, oldest].copy()
            out = np.empty((h,), dtype=self.dtype)
            _cell(g[None], c[None], out[None], np.empty((1, h), dtype=self.dtype), h)
            below = out
        logits: np.ndarray = below @ self._fc_w + self._fc_b
        return logits

    def advance(self) -> None:
        """Finish the tick: upper layers of every window, start the next window, precompute."""
        if not self._pending:
            return
        h, m = self.hidden, self.window
        gates = self._gates
        for layer in range(1, self.layers):
            np.matmul(self._h[layer - 1], self._w_ih[layer], out=gates)
            gates += self._rec[layer]
            _cell(gates, self._c[layer], self._h[layer], self._tmp, h)
        start = self._count % m  # the window that begins with the next observation
        self._h[:, start] = 0
        self._c[:, start] = 0
        for layer in range(self.layers):
            np.matmul(self._h[layer], self._w_hh[layer], out=self._rec[layer])
            self._rec[layer] += self._bias[layer]
        self._pending = False


def _cell(gates: np.ndarray, c: np.ndarray, h_out: np.ndarray, tmp: np.ndarray, h: int) -> None:
    """LSTM cell update in place; ``gates`` holds pre-activations in torch's (i, f, g, o) order.

    sigmoid(z) = (1 + tanh(z/2)) / 2: one vectorised tanh serves both nonlinearities.
    """
    i_f, g, o = gates[:, : 2 * h], gates[:, 2 * h : 3 * h], gates[:, 3 * h :]
    for sig in (i_f, o):
        sig *= 0.5
        np.tanh(sig, out=sig)
        sig *= 0.5
        sig += 0.5
    np.tanh(g, out=g)
    c *= gates[:, h : 2 * h]
    np.multiply(gates[:, :h], g, out=tmp)
    c += tmp
    np.tanh(c, out=tmp)
    np.multiply(o, tmp, out=h_out)


def window_logits(weights: LstmWeights, windows: np.ndarray, dtype: type = np.float64) -> np.ndarray:
    """Plain numpy full-window recomputation: (N, m, F) → (N, classes). For checks and tools.

    ``dtype`` float64 (default) is the reference; float32 is the runtime's arithmetic, what a
    load-time probe must see finite.
    """
    n, m, _ = windows.shape
    h = weights.hidden
    dt = np.dtype(dtype)
    windows = np.asarray(windows, dtype=np.float64)
    x = np.where(np.isfinite(windows), windows, weights.fill.astype(np.float64))
    x = ((x - weights.mean.astype(np.float64)) / weights.std.astype(np.float64)).astype(dt)
    w_ih = [np.ascontiguousarray(w.T, dtype=dt) for w in weights.w_ih]
    w_hh = [np.ascontiguousarray(w.T, dtype=dt) for w in weights.w_hh]
    bias = [(weights.b_ih[k].astype(np.float64) + weights.b_hh[k]).astype(dt) for k in range(weights.layers)]
    hs = [np.zeros((n, h), dtype=dt) for _ in range(weights.layers)]
    cs = [np.zeros((n, h), dtype=dt) for _ in range(weights.layers)]
    for step in range(m):
        inp = x[:, step]
        for k in range(weights.layers):
            z = inp @ w_ih[k] + hs[k] @ w_hh[k]
            z += bias[k]
            i, f, g, o = np.split(z, 4, axis=1)
            i, f, o = (1 / (1 + np.exp(-v)) for v in (i, f, o))
            cs[k] = f * cs[k] + i * np.tanh(g)
            hs[k] = o * np.tanh(cs[k])
            inp = hs[k]
    return hs[-1] @ np.ascontiguousarray(weights.fc_w.T, dtype=dt) + weights.fc_b.astype(dt)
