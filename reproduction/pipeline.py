"""The reproduction end to end: demos → trimmed and merged demos → controllers → transfer → evaluation.

:func:`run_pipeline` runs every stage with trackd's own functions (the ones behind ``trackd sim``
and ``trackd learn``), writes its artefacts under ``settings.out`` and returns (and saves as
``results.json``) every number docs/results.md shows. Nothing in it is tuned per number: the
settings below are the whole of the experiment.

No hidden path: each stage calls the function behind a command of docs/learning.md —
:func:`trackd.sim.record.record_demo` (``trackd sim record``), :mod:`trackd.learn.edit`
(``trackd learn edit``), :func:`trackd.learn.train.train` with :class:`~trackd.learn.train.TrainSettings`'
defaults, which are ``trackd learn train``'s (tests/learn/test_defaults.py), :func:`trackd.sim.evaluate.evaluate`
(``trackd sim eval``) and :func:`trackd.sim.record.record_corrections` (``trackd sim record --correct``).
"""

from __future__ import annotations

import json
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


def run_pipeline(s: PipelineSettings, say: Callable[[str], None] = print) -> dict[str, Any]:
    from trackd_reproduction import ablations

    host, table, config, st = start(s, say)
    out = s.out
    res: dict[str, Any] = {"settings": s.to_dict(), "paper": PAPER, "targets": TARGETS}

    demos = record_demos(s, st, config, table, host)
    two, combined, with_new, doors = demos.two, demos.combined, demos.with_new, demos.doors
    val_runs, val_new = demos.val_runs, demos.val_new
    res["demos"] = {"train": [d.summary() for d in two.train], "val": [d.summary() for d in two.val]}
    demo_seeds = two.seeds()
    res["edits"] = {**{e.path.name: e.operations for e in combined}, **{e.path.name: e.operations for e in with_new}}

    from trackd.learn.dataset import read_run

    m_mob, m_man = s.windows["mobility"], s.windows["manipulation"]
    man_runs = [read_run(d.path) for d in two.of(["manipulation"])]
    res["mobility_runs"] = [e.path.name for e in with_new] + [r.name for r in doors]
    mob_train = windows_of([e.run for e in combined] + doors, "mobility", m_mob, table)
    new_train = windows_of([e.run for e in with_new] + doors, "mobility", m_mob, table)
    mob_val, new_val = windows_of(val_runs, "mobility", m_mob, table), windows_of(val_new, "mobility", m_mob, table)
    man_train = windows_of(man_runs, "manipulation", m_man, table)
    man_val = windows_of([read_run(d.path) for d in two.of(["manipulation"], "val")], "manipulation", m_man, table)

    base = st.run("train the mobility controller (combined demo)", lambda: fit(
        "mobility-base", mob_train, mob_val, train_settings(s, s.steps_mobility), out, table))
    manip = st.run("train the manipulation controller", lambda: fit(
        "manipulation", man_train, man_val, train_settings(s, s.steps_manipulation, s.manipulation_hidden), out, table,
        mode="manipulation"))
    from trackd.learn.transfer import converged_steps, seeded_curves, seeded_runs, validation_curve

    seeds = comparison_seeds(s)
    compare = train_settings(s, s.steps_mobility)
    scratch_curves = st.run(f"new skill from scratch (combined + slip), {len(seeds)} seeds", lambda: seeded_curves(
        new_train, new_val, compare, seeds))
    transfer_runs = st.run(f"new skill by transfer learning (LSTM layers restored, head re-initialised), {len(seeds)} seeds",
                           lambda: seeded_runs(new_train, new_val, compare, seeds, base["weights"]))
    res["transfer"] = converged_steps(scratch_curves, [validation_curve(r.history) for r in transfer_runs],
                                      s.converged_within)
    # Seed ``seed``'s transfer run (its whole budget, best validation weights) is the controller the
    # corrections start from.
    transfer = exported("mobility-transfer", transfer_runs[0], new_train, new_val, out, table, transfer=True)
    del transfer_runs
    res["transfer_by_skill"] = ablations.held_out_transfer(s, st, two, mob_train, mob_val, doors, table)
    from trackd_reproduction.corrections import run_corrections

    corr = run_corrections(s, st, config, transfer, Path(manip["policy"]), [e.run for e in with_new] + doors, new_val,
                           table, host)
    final = corr["best"]
    res["corrections"] = {k: v for k, v in corr.items() if k != "best"}
    res["training"] = {k: {kk: vv for kk, vv in v.items() if kk not in ("history", "weights")}
                       for k, v in (("mobility-base", base), ("manipulation", manip), ("mobility-transfer", transfer),
                                    ("mobility", final))}

    shipped = {"mobility": Path(final["policy"]), "manipulation": Path(manip["policy"])}
    main_config = learned_config(config, shipped)
    eval_seed = s.eval_seed
    used = set(demo_seeds) | set(corr["seeds"]) | set(corr["selection_seeds"])
    overlap = set(range(eval_seed, eval_seed + s.eval_courses)) & used
    if overlap:
        from trackd.errors import UsageError

        raise UsageError(f"evaluation seeds {sorted(overlap)} were used for demonstrations, corrections or selection; "
                         "pick another --eval-seed")
    res["evaluation"] = st.run(f"evaluate the daemon's configuration on {s.eval_courses} unseen courses", lambda: evaluation(
        main_config, s.eval_courses, eval_seed, s.difficulty, host))
    res["evaluation"]["demo_seeds"] = demo_seeds
    say(f"         {100 * res['evaluation']['success_rate']:.0f}% delivered on {s.eval_courses} unseen courses "
        f"(mobility validation accuracy {100 * (final['val_accuracy'] or 0):.2f}%)")

    res["ablations"] = ablations.run_ablations(s, st, config, main_config, two, combined, with_new, val_new, base,
                                               table, host, transfer=transfer)
    if not s.paper_size:
        res["paper_size_step_s"] = st.run("measure one paper-size training step", lambda: paper_size_step_s(m_mob))
    res["stages_s"] = st.times
    res["total_s"] = st.total
    res["figures"] = st.run("figures", lambda: _figures(s, res, combined[0], two, main_config, shipped, table, host))
    res["demo_course"] = st.run("pick the demo course for trackd run --demo", lambda: demo_course_for(
        main_config, sorted(used), s, host))
    if s.ship is not None:
        _ship(shipped, s.ship)
    res["stages_s"] = st.times
    res["total_s"] = st.total
    (out / "results.json").write_text(json.dumps(res, indent=1, default=str))
    if s.docs is not None:
        from trackd_reproduction.results_doc import write_results

        write_results(res, s.docs)
    say(f"done in {res['total_s']:.0f} s; results in {out / 'results.json'}")
    return res


def _figures(s: PipelineSettings, res: dict[str, Any], combined: Any, two: Any, config: Config,
             shipped: dict[str, Path], table: Any, host: Any) -> dict[str, str]:
    from trackd_reproduction import figures

    folder = (s.docs / "results") if s.docs is not None else (s.out / "figures")
    test_seed = s.eval_seed + s.eval_courses  # outside the evaluation range and every demo's seeds
    return figures.draw_all(folder, res, combined, two, config, shipped, table, host, test_seed, s.difficulty,
                            s.windows)


DEMO_FIRST_SEED = 90_001


def demo_course_for(config: Config, demo_seeds: list[int], s: PipelineSettings, host: Any) -> dict[str, Any]:
    """The first course from ``random:90001`` on (never a demonstration's, outside the evaluation's
    range) on which ``config`` delivers in lockstep: what etc/trackd-sim-learned.toml should drive."""
    from trackd_reproduction.record import run_policies
    from trackd.sim.generator import random_course

    tried = []
    for seed in range(DEMO_FIRST_SEED, DEMO_FIRST_SEED + s.demo_tries):
        if seed in demo_seeds or s.eval_seed <= seed < s.eval_seed + s.eval_courses:
            continue
        result = run_policies(random_course(seed, s.difficulty), seed, config, host=host)
        tried.append({"seed": seed, "outcome": result.outcome, "time_s": round(result.time_s, 1)})
        if result.success:
            return {"course": f"random:{seed}", "seed": seed, "tried": tried}
    return {"course": None, "seed": None, "tried": tried}


def _ship(policies: dict[str, Path], folder: Path) -> None:
    import shutil

    folder.mkdir(parents=True, exist_ok=True)
    for mode, path in policies.items():
        shutil.copyfile(path, folder / f"{mode}.npz")
