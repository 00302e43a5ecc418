"""The ``lstm`` policy: an exported LSTM policy file run with exact sliding-window numpy inference.

Each tick's action is the argmax of the LSTM run over the last m observations from a zero state
(the paper's ``Y_t = LSTM(X_t)``), computed by :class:`trackd.inference.sliding.SlidingWindowLSTM`.

Before m observations have arrived — after start-up and after every ``reset()`` (the mission
switches mode) — there is no complete window yet, and the policy answers the idle action
(``trackd.model.actions.IDLE_ID``: arm middle, no steering, stopped), the one state the robot is stable in.

The file is checked against the running config: observation features, number of classes and the
primitive table fingerprint, and optionally the window and mode the config names. A mismatch or a
damaged file is refused with a one-line error, and so is one whose values no trained policy has
(see :func:`trackd.inference.policyfile.load_policy_file`: bounded weights, finite probe logits). A
tick whose logits are not finite all the same raises (the watchdog's policy error, a safe stop)
rather than acting on them. No torch is imported: the daemon stays small.

Latency: ``step`` does only the arithmetic the action depends on (``SlidingWindowLSTM.act``) and
hands the rest of the tick (``advance``: the recurrent products of every in-flight window) to one
worker thread of its own, which finishes long before the next tick; the next ``step`` waits for
it, so a stuck or failed advance shows up as a slow or failing policy tick (the watchdog's job).
Option ``defer_advance = false`` does the whole tick inside ``step``.

BLAS threads are limited (option ``threads``, default 1) from each thread that runs inference, on
its first tick there (see :mod:`trackd.inference.threads`).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from trackd import hookimpl
from trackd.config.settings import setting
from trackd.errors import InputError
from trackd.inference.policyfile import check_schema, load_policy_file
from trackd.inference.sliding import SlidingWindowLSTM
from trackd.inference.threads import limit_blas_threads
from trackd.interfaces import PluginContext
from trackd.model.actions import IDLE_ID
from trackd.model.records import OBSERVATION_FEATURES
from trackd.registry import OptionError


@dataclass
class LstmOptions:
    #: Path of an exported policy file (`trackd learn export`); relative to the config file's folder.
    model: str = setting(doc="exported policy file (.npz)")
    #: m expected by the config; 0 takes the file's own.
    window: int = setting(0, ge=0, le=10_000)
    #: Mode the policy is meant for ("" to skip the check).
    mode: str = setting("", choices=("", "mobility", "manipulation"))
    threads: int = setting(1, ge=1, le=64)
    precision: str = setting("float32", choices=("float32", "float64"))
    defer_advance: bool = True


class LstmPolicy:
    """A loaded policy file as a :class:`trackd.interfaces.Policy`."""

    def __init__(
        self,
        policy_file: Any,
        *,
        class_map: Any = None,
        threads: int = 1,
        precision: str = "float32",
        defer_advance: bool = True,
    ) -> None:
        """``class_map``: the file's class → the running table's action ID (see
        :func:`trackd.inference.policyfile.class_mapping`); None: the same numbering."""
        self.path: str = policy_file.path
        self.meta: dict[str, Any] = policy_file.meta
        self.window: int = policy_file.window
        self.model_sha256: str = policy_file.file_sha256
        self._np = np
        self._class_map = np.arange(policy_file.classes) if class_map is None else np.asarray(class_map)
        self._runner = SlidingWindowLSTM(policy_file.weights, self.window, dtype=getattr(np, precision))
        # The runner holds its own (re-laid-out) copy; the file's arrays are not kept.
        self._threads = threads
        self._threads_set: set[int] = set()
        self._lock = threading.Lock()
        self.thread_control = ""
        self._worker: Any = None
        self._future: Any = None
        if defer_advance:
            self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="lstm-advance")
        #: Logits of the last completed window (None while the window fills).
        self.last_logits: Any = None

    def _bound_threads(self) -> None:
        ident = threading.get_ident()
        if ident not in self._threads_set:
            with self._lock:
                self.thread_control = limit_blas_threads(self._threads)
                self._threads_set.add(ident)

    def _advance(self) -> None:
        self._bound_threads()
        self._runner.advance()

    def _settle(self) -> None:
        """Wait for the previous tick's deferred work; re-raises its failure."""
        future, self._future = self._future, None
        if future is not None:
            future.result()

    def reset(self) -> None:
        self._settle()
        self._runner.reset()
        self.last_logits = None

    def step(self, observation: Any) -> int:
        self._settle()
        self._bound_threads()
        logits = self._runner.act(observation)
        if self._worker is not None:
            self._future = self._worker.submit(self._advance)
        else:
            self._runner.advance()
        self.last_logits = logits
        if logits is None:
            return IDLE_ID
        if not self._np.isfinite(logits).all():
            # argmax of NaN is an arbitrary action: raising makes the watchdog latch a
            # policy error and safe-stop instead.
            bad = int((~self._np.isfinite(logits)).sum())
            raise FloatingPointError(
                f"{self.path}: {bad} of {logits.shape[0]} logits are not finite at this tick; "
                "the policy is unfit: re-export it with `trackd learn export` or retrain"
            )
        return int(self._class_map[int(self._np.argmax(logits))])

    def close(self) -> None:
        self._settle()
        if self._worker is not None:
            self._worker.shutdown(wait=True)
            self._worker = None


def load_checked(options: LstmOptions, context: PluginContext) -> tuple[Any, Any]:
    """The policy file the options name, verified and checked against the running config, and
    its class → running action ID map."""
    policy_file = load_policy_file(context.config.resolve_path(options.model))
    class_map = check_schema(
        policy_file,
        features=OBSERVATION_FEATURES,
        primitives_fingerprint=context.primitives.fingerprint(),
        window=options.window or None,
        mode=options.mode or None,
    )
    return policy_file, class_map


def check_lstm(options: LstmOptions, context: PluginContext) -> None:
    """What ``trackd config check`` runs: the factory's own loading, nothing started."""
    try:
        load_checked(options, context)
    except InputError as exc:
        raise OptionError("model", str(exc)) from None


def make_lstm(options: LstmOptions, context: PluginContext) -> LstmPolicy:
    policy_file, class_map = load_checked(options, context)
    return LstmPolicy(
        policy_file, class_map=class_map, threads=options.threads, precision=options.precision,
        defer_advance=options.defer_advance,
    )


@hookimpl
def trackd_register_policies(register: Callable[..., None]) -> None:
    register("lstm", make_lstm, options=LstmOptions, check=check_lstm,
             description="exported LSTM policy file, exact sliding-window inference (numpy)")
