"""The paper's transfer-learning claim at a size where it can be measured: 256 hidden units.

``make reproduce-transfer`` (``trackd reproduce --transfer``) runs it and writes the transfer
section of docs/results.md. At the pipeline's 64 units scratch levels off within a few hundred
steps, so there is little training for transfer learning to save and the ratio is validation
noise; here every comparison is trained at 256 units.

Fixed before any result, and not tuned after:

- **Every training**: 256 hidden units × 2 layers, 2000 Adam steps, all of them (the best
  validation weights kept, no early stopping), seeds 0, 1 and 2; otherwise the pipeline's settings
  (batch 64, lr 1e-3, class weights at power 0.5, gradient clipped to norm 5, validated every 100
  steps). A source controller is seed 0 of the same training on its own data.
- **Five comparisons**, each transfer learning (LSTM layers restored, fully connected layer fresh)
  against the same data from scratch:

  - ``slip``, the new skill: source, the combined demo; data, the combined demo + slip.
  - ``topples``, ``pushes``, ``one-track``, the paper's setting: source, the combined demo without
    that short skill demo; data, the whole combined demo.
  - ``corrections``, a new demo of known skills: the first round of corrections of ``make
    reproduce`` (its demos-only 64-unit controller drives ``random:50000`` … ``random:50014`` while
    the demonstrator corrects it), added to the demos + slip; source, the slip comparison's seed 0
    transfer controller (the demos-only controller at this size).
- **Two criteria**, both reported, neither replacing the other: *converged*, the first step at which
  each mean curve comes within 1 pp of the best mean scratch reached
  (:func:`trackd.learn.transfer.converged_steps`); and *plateau*, the first step at which each mean
  curve reaches scratch's plateau, the mean of the later half of scratch's mean curve
  (:func:`trackd.learn.transfer.plateau_steps`). The paper's target under each: transfer learning
  needs at most 40 % of scratch's steps.

The 27 trainings are independent but for their sources, so they run in worker processes, one per
core; each is seeded and single-threaded, so the numbers do not depend on how many workers ran
them (tests/reproduction/test_transfer_study.py holds one worker and two equal).
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: The study's fixed settings (the pipeline's PipelineSettings holds the rest).
HIDDEN = 256
STEPS = 2000
BUDGET_MINUTES = 75.0
COMPARISONS = ("slip", "topples", "pushes", "one-track", "corrections")


@dataclass(frozen=True)
class Job:
    """One training: ``data``'s windows, ``seed``, from ``source``'s LSTM layers if set."""

    key: str
    data: str
    seed: int
    source: str | None = None
    #: Lower runs first among the jobs that are ready: the chain slip → corrections first.
    priority: int = 5


def plan(seeds: list[int], skills: tuple[str, ...]) -> list[Job]:
    """Every training of the study, sources before the trainings that start from them."""
    first = seeds[0]
    jobs = [Job(f"scratch/combined/{i}", "combined", i, priority=0 if i == first else 5) for i in seeds]
    jobs += [Job(f"base/without-{k}", f"without-{k}", first, priority=2) for k in skills]
    jobs += [Job(f"transfer/slip/{i}", "combined+slip", i, f"scratch/combined/{first}", 1 if i == first else 4)
             for i in seeds]
    jobs += [Job(f"scratch/slip/{i}", "combined+slip", i) for i in seeds]
    jobs += [Job(f"transfer/{k}/{i}", "combined", i, f"base/without-{k}", 3) for k in skills for i in seeds]
    jobs += [Job(f"transfer/corrections/{i}", "corrections", i, f"transfer/slip/{first}", 1) for i in seeds]
    jobs += [Job(f"scratch/corrections/{i}", "corrections", i, priority=6) for i in seeds]
    return jobs


def train_job(train_set: Any, val_set: Any, settings: Any, init: Any) -> dict[str, Any]:
    """One training, in a worker process: its validation curve, best weights and figures."""
    from trackd.learn.train import train
    from trackd.learn.transfer import validation_curve

    t = time.perf_counter()
    r = train(train_set, val_set, settings, init_from=init)
    return {"curve": validation_curve(r.history), "weights": r.net.to_weights(),
            "val_accuracy": (r.report.get("val") or {}).get("accuracy"), "best_step": r.report["best_step"],
            "wall_s": round(time.perf_counter() - t, 1)}


def run_jobs(jobs: list[Job], data: Callable[[str], tuple[Any, Any]], settings_for: Callable[[Job], Any],
             workers: int, say: Callable[[str], None], before_wait: Callable[[], None] = lambda: None) -> dict[str, Any]:
    """Run ``jobs`` (each once its source is done, the ready ones by priority) on ``workers``
    processes (1: here, one after another); ``data(name)`` gives a dataset's (train, val) windows,
    called only once a job needs it. ``before_wait`` runs here while the first jobs train."""
    results: dict[str, Any] = {}
    pending = list(jobs)
    started = time.perf_counter()

    order = {j.key: i for i, j in enumerate(jobs)}

    def ready() -> list[Job]:
        return sorted((j for j in pending if j.source is None or j.source in results),
                      key=lambda j: (j.priority, order[j.key]))

    def args(job: Job) -> tuple[Any, ...]:
        train_set, val_set = data(job.data)
        init = results[job.source]["weights"] if job.source else None
        return train_set, val_set, settings_for(job), init

    def done(job: Job, value: dict[str, Any]) -> None:
        results[job.key] = value
        say(f"[{time.perf_counter() - started:6.0f} s] {job.key}: best validation accuracy "
            f"{100 * (value['val_accuracy'] or 0):.2f}% at step {value['best_step']} ({value['wall_s']:.0f} s)")

    if workers <= 1:
        prepared = False
        while pending:
            job = next((j for j in ready() if prepared or j.data != "corrections"), None)
            if job is None:
                before_wait()
                prepared = True
                continue
            pending.remove(job)
            done(job, train_job(*args(job)))
        if not prepared:
            before_wait()
        return results

    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    # spawn: a worker starts clean, never a fork of a process that has run torch.
    with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        running: dict[Any, Job] = {}
        prepared = False

        def fill(depth: int) -> None:
            for job in ready():
                if len(running) >= depth:
                    return
                if job.data == "corrections" and not prepared:
                    continue
                pending.remove(job)
                running[pool.submit(train_job, *args(job))] = job

        fill(2 * workers)  # queued beyond the workers: none idles while the corrections are recorded
        before_wait()
        prepared = True
        while running or pending:
            fill(workers + 1)
            finished, _ = wait(list(running), return_when=FIRST_COMPLETED)
            for future in finished:
                done(running.pop(future), future.result())
    return results


def default_workers() -> int:
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    return max(1, cores)


def run_study(s: Any, say: Callable[[str], None] = print, workers: int | None = None) -> dict[str, Any]:
    """The study under ``s`` (a PipelineSettings: its ``study_hidden``/``study_steps`` and
    everything else); writes ``s.out``/transfer.json and returns it."""
    import torch

    from trackd.learn.dataset import read_run
    from trackd.learn.transfer import converged_steps, plateau_steps, seeded_runs
    from trackd_reproduction import demos as demo_stage
    from trackd_reproduction.corrections import correction_seeds, record_round
    from trackd_reproduction.courses import SKILLS
    from trackd_reproduction.stages import (
        comparison_seeds,
        exported,
        fit,
        learned_config,
        record_demos,
        start,
        train_settings,
        windows_of,
    )
    from trackd_reproduction.study_doc import FORMAT

    workers = workers or default_workers()
    host, table, config, st = start(s, say)
    out = s.out
    m = s.windows["mobility"]
    seeds = comparison_seeds(s)
    demos = record_demos(s, st, config, table, host)
    two, combined, with_new, doors = demos.two, demos.combined, demos.with_new, demos.doors
    val_runs, val_new = demos.val_runs, demos.val_new

    sets: dict[str, tuple[Any, Any]] = {}
    builders: dict[str, Callable[[], tuple[Any, Any]]] = {
        "combined": lambda: (windows_of([e.run for e in combined] + doors, "mobility", m, table),
                             windows_of(val_runs, "mobility", m, table)),
        "combined+slip": lambda: (windows_of([e.run for e in with_new] + doors, "mobility", m, table),
                                  windows_of(val_new, "mobility", m, table)),
    }
    for skill in SKILLS:
        def without(skill: str = skill) -> tuple[Any, Any]:
            others = tuple(k for k in SKILLS if k != skill)
            merged = demo_stage.merge_each(two, lambda g: demo_stage.mobility_order(g, others), table, out / "edited",
                                           f"without-{skill}")
            val = [read_run(d.path) for d in two.of(("mobility", *others), "val")]
            return windows_of([e.run for e in merged] + doors, "mobility", m, table), windows_of(val, "mobility", m, table)
        builders[f"without-{skill}"] = without

    def data(name: str) -> tuple[Any, Any]:
        if name not in sets:
            sets[name] = builders[name]()
        return sets[name]

    corrections: dict[str, Any] = {}

    def first_corrections() -> None:
        """make reproduce's first round of corrections: its demos-only controllers at the pipeline's
        size (the same trainings, seeds and courses), then the demonstrator correcting them."""
        mob_train, mob_val = data("combined")
        new_train, new_val = data("combined+slip")
        base = st.run(f"corrections: the {s.hidden}-unit mobility controller (combined demo), as make reproduce",
                      lambda: fit("mobility-base", mob_train, mob_val, train_settings(s, s.steps_mobility), out, table))
        man_runs = [read_run(d.path) for d in two.of(["manipulation"])]
        mw = s.windows["manipulation"]
        manip = st.run("corrections: the manipulation controller, as make reproduce", lambda: fit(
            "manipulation", windows_of(man_runs, "manipulation", mw, table),
            windows_of([read_run(d.path) for d in two.of(["manipulation"], "val")], "manipulation", mw, table),
            train_settings(s, s.steps_manipulation, s.manipulation_hidden), out, table, mode="manipulation"))
        transfer = st.run(f"corrections: the {s.hidden}-unit demos-only controller (slip by transfer, seed {seeds[0]})",
                          lambda: exported("mobility-transfer", seeded_runs(
                              new_train, new_val, train_settings(s, s.steps_mobility), seeds[:1], base["weights"])[0],
                              new_train, new_val, out, table, transfer=True))
        cfg = learned_config(config, {"mobility": Path(transfer["policy"]), "manipulation": Path(manip["policy"])})
        round_seeds = correction_seeds(s)[: s.correction_courses]
        folder = out / "corrections"
        folder.mkdir(parents=True, exist_ok=True)
        runs, info = st.run(f"corrections round 1 on {len(round_seeds)} courses, as make reproduce", lambda: record_round(
            s, cfg, round_seeds, folder, host))
        sets["corrections"] = (windows_of([e.run for e in with_new] + doors + runs, "mobility", m, table), new_val)
        corrections.update(seeds=round_seeds, demos_only_val_accuracy=transfer["val_accuracy"], **info)

    def settings_for(job: Job) -> Any:
        base = train_settings(s, s.study_steps, s.study_hidden)
        return dataclasses.replace(base, seed=job.seed, patience=s.study_steps + 1, target_accuracy=None,
                                   stop_at_target=False, checkpoint=None)

    jobs = plan(seeds, SKILLS)
    say(f"{len(jobs)} trainings of {s.study_steps} steps at {s.study_hidden} units on {workers} worker process(es)")
    t = time.perf_counter()
    trained = st.run("the study's trainings", lambda: run_jobs(jobs, data, settings_for, workers, say,
                                                               before_wait=first_corrections))
    training_s = time.perf_counter() - t

    def comparison(name: str, data_name: str, source: str) -> dict[str, Any]:
        scratch_key = "combined" if data_name == "combined" else name
        sc = [trained[f"scratch/{scratch_key}/{i}"]["curve"] for i in seeds]
        tl = [trained[f"transfer/{name}/{i}"]["curve"] for i in seeds]
        train_set, val_set = data(data_name)
        return {**converged_steps(sc, tl, s.converged_within), "plateau": plateau_steps(sc, tl),
                "scratch_curves": sc, "transfer_curves": tl, "source": source, "data": data_name,
                "source_val_accuracy": trained[source]["val_accuracy"], "windows": len(train_set),
                "val_windows": len(val_set)}

    first = seeds[0]
    comps = {"slip": comparison("slip", "combined+slip", f"scratch/combined/{first}")}
    for skill in SKILLS:
        comps[skill] = comparison(skill, "combined", f"base/without-{skill}")
    comps["corrections"] = comparison("corrections", "corrections", f"transfer/slip/{first}")

    from trackd.learn.model import ModelSpec, PolicyNet

    probe = data("combined")[0]
    net = PolicyNet(ModelSpec(classes=probe.classes, window=probe.window, hidden=s.study_hidden, layers=s.layers,
                              features=probe.features))
    study = {
        "format": FORMAT,
        "settings": {"hidden": s.study_hidden, "layers": s.layers, "steps": s.study_steps, "seeds": seeds,
                     "batch": s.batch, "lr": s.lr, "clip_grad_norm": s.clip_grad_norm, "val_every": s.val_every,
                     "class_weight_power": s.class_weight_power, "converged_within": s.converged_within,
                     "window": m, "pipeline_hidden": s.hidden, "train_seeds": list(s.train_seeds),
                     "val_seeds": list(s.val_seeds), "correction_courses": s.correction_courses},
        "model": {"hidden": s.study_hidden, "layers": s.layers, "window": probe.window, "features": len(probe.features),
                  "classes": probe.classes, "parameters": int(sum(p.numel() for p in net.parameters()))},
        "target_fraction": 0.40,
        "budget_minutes": BUDGET_MINUTES,
        "comparisons": comps,
        "corrections": corrections,
        "jobs": {k: {"val_accuracy": v["val_accuracy"], "best_step": v["best_step"], "wall_s": v["wall_s"]}
                 for k, v in trained.items()},
        "workers": workers,
        "machine": {"cores": default_workers(), "processor": platform.processor() or platform.machine(),
                    "torch": torch.__version__},
        "stages_s": st.times,
        "training_s": round(training_s, 1),
        "total_s": st.total,
    }
    (out / "transfer.json").write_text(json.dumps(study, indent=1))
    say(f"done in {study['total_s'] / 60:.1f} min; results in {out / 'transfer.json'}")
    return study


def write_study(study: dict[str, Any], docs: Path) -> Path:
    """docs/results/transfer.json, the figure, and the study's blocks of docs/results.md."""
    from trackd_reproduction.figures import study_curves
    from trackd_reproduction.study_doc import splice_study, study_figure

    folder = docs / "results"
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "transfer.json").write_text(json.dumps(study, indent=1))
    study_curves(folder / study_figure(study), study)
    page = docs / "results.md"
    return splice_study(page, study)
