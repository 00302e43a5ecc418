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
from collections.abc import Callable
from pathlib import Path
from typing import Any

from trackd.config import Config
from trackd_reproduction.stages import (
    PAPER,
    TARGETS,
    PipelineSettings,
    comparison_seeds,
    evaluation,
    exported,
    fit,
    learned_config,
    paper_size_step_s,
    record_demos,
    start,
    train_settings,
    windows_of,
)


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
    from trackd.learn.transfer import (
        converged_steps,
        seeded_curves,
        seeded_runs,
        validation_curve,
    )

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
    from trackd.sim.generator import random_course
    from trackd_reproduction.record import run_policies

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
