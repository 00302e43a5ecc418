"""The reproduction's settings and the stages its studies share: start-up, the demonstrations,
training, export and evaluation, each through the function behind a command of docs/learning.md.

:mod:`trackd_reproduction.pipeline` runs them end to end; the ablations, the correction rounds and
the transfer study call the same ones, so no study sets up or trains its own way.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from trackd.config import Config, PolicySlot

PAPER = {"mobility_accuracy": 0.9358, "manipulation_accuracy": 0.9537, "transfer_saving": 0.60,
         "mobility_steps": 3500, "manipulation_steps": 800, "transfer_steps": 1500, "hidden": 800}
TARGETS = {"mobility_accuracy": 0.936, "manipulation_accuracy": 0.954, "success_rate": 0.95,
           "transfer_step_fraction": 0.40, "pipeline_minutes": 30.0}

#: The daemon config evaluated: etc/trackd-sim-learned.toml, shipped inside this package (a link in
#: the checkout, a copy in the wheel) so that ``trackd reproduce`` needs no checkout. Its model paths
#: (../trackd/data/policies/) resolve to trackd's shipped controllers from either place.
DEFAULT_CONFIG = Path(__file__).resolve().parent / "trackd-sim-learned.toml"


@dataclass
class PipelineSettings:
    out: Path = Path("runs/reproduce")
    config: Path = DEFAULT_CONFIG
    hidden: int = 64
    #: The manipulation controller's task is simple (deliver at the door): a smaller network keeps
    #: the shipped files small (64 units: 221 KB per file, 32: ~60 KB).
    manipulation_hidden: int = 32
    layers: int = 2
    steps_mobility: int = 3000
    steps_manipulation: int = 300
    batch: int = 64
    lr: float = 1e-3
    #: Learning rate over each training (trackd.learn.train.SCHEDULES).
    schedule: str = "constant"
    #: Class weights = inverse frequency ** power (paper eq. 7 with power 1). Balanced weights buy
    #: rare actions' recall with the common ones' accuracy; 0.5 keeps most of both (measured on the
    #: same data: validation accuracy 89.6% at 1, 94.8% at 0.5, 95.4% at 0).
    class_weight_power: float = 0.5
    #: trackd.learn.train.TrainSettings.clip_grad_norm, for every training here.
    clip_grad_norm: float | None = 5.0
    seed: int = 0
    val_every: int = 100
    #: Validation accuracy is noisy from one evaluation to the next: stop only after a long plateau.
    patience: int = 15
    #: Transfer vs scratch: a training has converged once its validation accuracy comes within this
    #: of the best scratch training reached (validation accuracy swings by a point or more between
    #: evaluations, so the first crossing of scratch's very best is a matter of luck; both are reported).
    converged_within: float = 0.01
    #: Each transfer-vs-scratch comparison trains both this many times (seeds seed, seed + 1, …) and
    #: compares the mean curves: one run's first crossing is mostly luck.
    transfer_seeds: int = 3
    #: Steps of each training when a short skill demo is held out (scratch levels off well within
    #: it: by step ~300 at 64 units, ~1400 at 256).
    steps_held_out: int = 2000
    #: The transfer study (trackd_reproduction.transfer_study, ``make reproduce-transfer``): every
    #: comparison's trainings at this size, each for this many steps.
    study_hidden: int = 256
    study_steps: int = 2000
    windows: dict[str, int] = field(default_factory=lambda: {"mobility": 25, "manipulation": 55})
    #: The single controller's window: long enough to hold the whole 5 s delivery.
    single_window: int = 55
    mistakes: float = 0.15
    #: Door demos (approach, deliver, back away) per training seed, for the mobility controller.
    door_demos: int = 4
    #: Rounds of corrections (trackd_reproduction.corrections), courses per round, their seeds.
    correction_rounds: int = 5
    correction_courses: int = 15
    correction_seed: int = 50_000
    steps_correction: int = 1500
    #: Closed-loop scoring of each round's controller, to pick the one that ships.
    selection_courses: int = 30
    selection_seed: int = 60_000
    train_seeds: tuple[int, ...] = (1, 3, 4, 5)
    val_seeds: tuple[int, ...] = (2,)
    eval_courses: int = 100
    eval_seed: int = 10_000
    difficulty: float = 0.5
    ablation_courses: int = 30
    #: Courses tried, from random:90001 on, for the one ``make demo`` drives.
    demo_tries: int = 20
    #: torch threads. One: these small networks gain nothing from a second thread, and on a
    #: shared 2-core machine two threads spin against each other (measured 80 vs 680 ms per step).
    threads: int | None = 1
    #: Copy the exported controllers here (the package's trackd/data/policies/), if set.
    ship: Path | None = None
    #: Write results.md and its figures here (docs/), if set.
    docs: Path | None = None
    paper_size: bool = False

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        return {k: (str(v) if isinstance(v, Path) else v) for k, v in d.items()}


class Stages:
    """Wall-clock time of each stage, for the results' cost table."""

    def __init__(self, say: Callable[[str], None]) -> None:
        self.say = say
        self.times: dict[str, float] = {}
        self._start = time.perf_counter()

    def run(self, name: str, fn: Callable[[], Any]) -> Any:
        self.say(f"[{time.perf_counter() - self._start:6.0f} s] {name}")
        t = time.perf_counter()
        value = fn()
        self.times[name] = round(time.perf_counter() - t, 1)
        return value

    @property
    def total(self) -> float:
        return round(time.perf_counter() - self._start, 1)


def train_settings(s: PipelineSettings, steps: int, hidden: int | None = None, **extra: Any) -> Any:
    from trackd.learn.train import TrainSettings

    return TrainSettings(steps=steps, batch=s.batch, lr=s.lr, seed=s.seed, hidden=hidden or s.hidden, layers=s.layers,
                         val_every=s.val_every, patience=s.patience, threads=s.threads, schedule=s.schedule,
                         class_weight_power=s.class_weight_power, clip_grad_norm=s.clip_grad_norm, **extra)


def windows_of(runs: list[Any], mode: str, window: int, table: Any) -> Any:
    from trackd.learn.dataset import build_windows

    return build_windows(runs, mode=mode, window=window, classes=table.num_classes)


def fit(name: str, train_set: Any, val_set: Any, settings: Any, out: Path, table: Any, *, init: Any = None,
        mode: str = "mobility") -> dict[str, Any]:
    """Train, export the policy file and return a summary (the report's numbers, without the net)."""
    from trackd.learn.train import train

    return exported(name, train(train_set, val_set, settings, init_from=init), train_set, val_set, out, table,
                    transfer=init is not None, mode=mode)


def exported(name: str, result: Any, train_set: Any, val_set: Any, out: Path, table: Any, *, transfer: bool,
             mode: str = "mobility") -> dict[str, Any]:
    """:func:`fit`'s export and summary of a training already run (a ``TrainResult``)."""
    from trackd.learn.export import export_policy
    from trackd.learn.report import save_history

    settings = result.settings
    path = out / "policies" / f"{name}.npz"
    path.parent.mkdir(parents=True, exist_ok=True)
    report = result.report
    export_policy(result.net, path, mode=mode, primitives=table, provenance={
        "experiment": name, "runs": train_set.runs, "steps": report["steps"], "hidden": settings.hidden,
        "seed": settings.seed, "transfer": transfer,
        "train_accuracy": report["train"]["accuracy"], "val_accuracy": (report.get("val") or {}).get("accuracy"),
    })
    (out / "reports").mkdir(parents=True, exist_ok=True)
    save_history(out / "reports" / f"{name}.json", result.history, report)
    return {"name": name, "policy": str(path), "windows": len(train_set), "val_windows": len(val_set) if val_set else 0,
            "steps": report["steps"], "best_step": report["best_step"], "stopped": report["stopped"],
            "steps_to_target": report["steps_to_target"], "train_accuracy": report["train"]["accuracy"],
            "val_accuracy": (report.get("val") or {}).get("accuracy"), "val_recall": (report.get("val") or {}).get("recall"),
            "history": result.history, "weights": result.net.to_weights()}


def paper_size_step_s(window: int, steps: int = 3) -> float:
    """Seconds per Adam step of the paper's 800-unit network on a batch of 64 windows (median of ``steps``)."""
    import statistics

    import torch

    from trackd.learn.model import PAPER_HIDDEN, ModelSpec, PolicyNet

    torch.manual_seed(0)
    net = PolicyNet(ModelSpec(classes=45, window=window, hidden=PAPER_HIDDEN))
    optim = torch.optim.Adam(net.parameters(), lr=1e-3)
    x, y = torch.randn(64, window, 4), torch.randint(0, 45, (64,))
    times = []
    for _ in range(steps + 1):
        t = time.perf_counter()
        optim.zero_grad(set_to_none=True)
        torch.nn.functional.cross_entropy(net(x), y).backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), PipelineSettings.clip_grad_norm or math.inf)
        optim.step()
        times.append(time.perf_counter() - t)
    return statistics.median(times[1:])


def comparison_seeds(s: PipelineSettings) -> list[int]:
    return list(range(s.seed, s.seed + s.transfer_seeds))


def learned_config(config: Config, policies: dict[str, Path]) -> Config:
    """``config`` with the lstm policy of each mode loaded from ``policies``."""
    return replace(config, policies={mode: PolicySlot("lstm", {"model": str(path.resolve()), "mode": mode})
                                     for mode, path in policies.items()})


def evaluation(config: Config, n: int, seed: int, difficulty: float, host: Any, overrides: Any = None) -> dict[str, Any]:
    """Lockstep runs on random courses ``random:seed … seed+n−1`` → success rate, failures by kind:
    ``trackd sim eval``'s :func:`trackd.sim.evaluate.evaluate` (with ``overrides``, policies built
    in code for an ablation, run under the same controller)."""
    from trackd.sim.evaluate import EvalReport, eval_courses, evaluate
    from trackd.sim.record import run_policies
    from trackd.sim.session import sim_config

    if overrides is None:
        report = evaluate(sim_config(config, teleop=""), n, seed, difficulty, host=host)
    else:
        report = EvalReport()
        for course, run_seed in eval_courses(n, seed, difficulty):
            report.runs.append(run_policies(course, run_seed, config, overrides(), host=host))
    d = report.to_dict(runs=True)
    d["first_course"] = f"random:{seed}:{difficulty:g}"
    return d


@dataclass
class Demos:
    """The demonstrations the trainings start from: recorded, trimmed and merged."""

    two: Any  #: every recorded demo (trackd_reproduction.demos.DemoSet)
    combined: list[Any]  #: the combined mobility demos (one per training seed)
    with_new: list[Any]  #: the same, with the new skill (slip) merged in
    doors: list[Any]  #: the door demos' runs
    val_runs: list[Any]  #: the mobility validation runs
    val_new: list[Any]  #: the same and the slip validation runs


def start(s: PipelineSettings, say: Callable[[str], None]) -> tuple[Any, Any, Config, Stages]:
    """(plugin host, primitive table, the evaluated config, the stage clock) of a run under ``s``;
    torch's threads set and ``s.out`` made."""
    from trackd.config import load_config
    from trackd.plugins import get_host

    if s.threads:
        import torch

        torch.set_num_threads(s.threads)
    host = get_host()
    s.out.mkdir(parents=True, exist_ok=True)
    return host, host.primitives(), load_config(s.config, host), Stages(say)


def record_demos(s: PipelineSettings, st: Stages, config: Config, table: Any, host: Any) -> Demos:
    """Record the demonstrations (two controllers + state machine) into ``s.out``/demos, trim and
    merge the combined demos with and without the new skill into ``s.out``/edited."""
    from trackd.learn.dataset import read_run
    from trackd_reproduction import demos as demo_stage
    from trackd_reproduction.courses import SKILLS

    out = s.out
    kinds = ("mobility", *SKILLS, "manipulation", "slip")
    two = st.run("record the demonstrations (two controllers + state machine)", lambda: demo_stage.record_set(
        config, s.windows, out / "demos", kinds, train_seeds=s.train_seeds, val_seeds=s.val_seeds,
        mistakes=s.mistakes, host=host, doors=s.door_demos))
    combined = st.run("trim and merge: the combined mobility demo", lambda: demo_stage.merge_each(
        two, demo_stage.mobility_order, table, out / "edited", "combined"))
    with_new = st.run("trim and merge: combined + the new skill (slip)", lambda: demo_stage.merge_each(
        two, lambda g: g.of(["slip"]) + demo_stage.mobility_order(g), table, out / "edited", "combined+slip"))
    val_runs = [read_run(d.path) for d in two.of(("mobility", *SKILLS), "val")]
    val_new = val_runs + [read_run(d.path) for d in two.of(["slip"], "val")]
    return Demos(two, combined, with_new, demo_stage.door_runs(two), val_runs, val_new)
