"""Stage 4 of the reproduction: the operator corrects the learned mobility controller.

A controller cloned from demos drifts into states the demos never show (a heading held just off
the target, a back-away begun late, a pause that never ends), and there it has no right action
to copy. In each round the current controller drives ``correction_courses`` random courses
(seeds ``correction_seed`` on, never the evaluation's) while the demonstrator watches and takes
over where it goes wrong (:class:`~trackd.sim.demonstrator.CorrectingTeleop`, what ``trackd sim record --correct`` runs); the runs
are logged as any run is, the operator's ticks being labels, and the controller is retrained on
everything so far by the paper's transfer learning (LSTM layers restored, final layer fresh).

Each round's controller is scored on ``selection_courses`` other random courses (seeds
``selection_seed`` on, also outside the evaluation's) and the best one ships: closed-loop
results swing from round to round more than validation accuracy shows.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from trackd.config import Config


def correction_seeds(s: Any) -> list[int]:
    return list(range(s.correction_seed, s.correction_seed + s.correction_rounds * s.correction_courses))


def selection_seeds(s: Any) -> list[int]:
    return list(range(s.selection_seed, s.selection_seed + s.selection_courses))


def record_round(s: Any, cfg: Config, seeds: list[int], folder: Path, host: Any) -> tuple[list[Any], dict[str, Any]]:
    """One round: ``cfg``'s controllers drive ``random:SEED`` for each of ``seeds`` while the
    demonstrator corrects them; the runs as read back from their logs, and the round's counts."""
    from trackd.learn.dataset import read_run
    from trackd.sim.generator import random_course
    from trackd_reproduction.record import record_corrections

    runs = []
    info: dict[str, Any] = {"takeovers": 0, "ticks": 0, "corrected_ticks": 0, "outcomes": {}}
    for seed in seeds:
        demo, teleop = record_corrections(random_course(seed, s.difficulty), seed, cfg, s.windows, folder, host=host)
        runs.append(read_run(demo.path))
        info["takeovers"] += teleop.takeovers
        info["corrected_ticks"] += teleop.corrected_ticks
        info["ticks"] += demo.result.ticks
        info["outcomes"][demo.result.outcome] = info["outcomes"].get(demo.result.outcome, 0) + 1
    return runs, info


def run_corrections(s: Any, st: Any, config: Config, start: dict[str, Any], manipulation: Path, train_runs: list[Any],
                    val_set: Any, table: Any, host: Any) -> dict[str, Any]:
    """Rounds of corrections from the controller ``start`` (a :func:`~trackd_reproduction.stages.fit`
    result); returns every round's numbers and, under ``"best"``, the fit result that ships."""
    from trackd.learn.transfer import converged_steps, seeded_curves, seeded_runs, validation_curve
    from trackd_reproduction.stages import comparison_seeds, evaluation, exported, fit, learned_config, train_settings, windows_of

    m = s.windows["mobility"]
    folder = s.out / "corrections"
    folder.mkdir(parents=True, exist_ok=True)

    def select(fitted: dict[str, Any]) -> dict[str, Any]:
        cfg = learned_config(config, {"mobility": Path(fitted["policy"]), "manipulation": manipulation})
        return evaluation(cfg, s.selection_courses, s.selection_seed, s.difficulty, host)

    current = start
    sel = st.run(f"corrections: score the demos-only controller on {s.selection_courses} selection courses",
                 lambda: select(start))
    rounds = [{"round": 0, "policy": start["policy"], "val_accuracy": start["val_accuracy"],
               "train_accuracy": start["train_accuracy"], "selection": sel["success_rate"],
               "selection_failures": sel["failures"]}]
    kept = [start]
    runs = list(train_runs)
    courses = iter(correction_seeds(s))
    comparison: dict[str, Any] | None = None
    for r in range(1, s.correction_rounds + 1):
        cfg = learned_config(config, {"mobility": Path(current["policy"]), "manipulation": manipulation})

        seeds = [next(courses) for _ in range(s.correction_courses)]

        def correct(cfg: Config = cfg, seeds: list[int] = seeds) -> dict[str, Any]:
            new, info = record_round(s, cfg, seeds, folder, host)
            runs.extend(new)
            return info

        info = st.run(f"corrections round {r}: the operator corrects the controller on {s.correction_courses} courses",
                      correct)
        train = windows_of(runs, "mobility", m, table)
        if r == 1:
            # The paper's other use of transfer learning: a new, better demo of skills the controller
            # has. Transfer learning against the same windows from scratch, for steps to the same
            # validation accuracy; both once per comparison seed, each for its whole budget. Seed
            # ``seed``'s transfer run is this round's controller.
            runs_of = comparison_seeds(s)
            transfer = st.run(f"corrections round 1: transfer learning on demos + corrections, {len(runs_of)} seeds",
                              lambda: seeded_runs(train, val_set, train_settings(s, s.steps_correction), runs_of,
                                                  current["weights"]))
            scratch = st.run(f"corrections round 1: the same data from scratch, {len(runs_of)} seeds", lambda: seeded_curves(
                train, val_set, train_settings(s, s.steps_mobility), runs_of))
            comparison = {**converged_steps(scratch, [validation_curve(t.history) for t in transfer], s.converged_within),
                          "steps_budget": {"scratch": s.steps_mobility, "transfer": s.steps_correction}}
            current = exported("mobility-c1", transfer[0], train, val_set, s.out, table, transfer=True)
            del transfer
        else:
            current = st.run(f"corrections round {r}: transfer learning on demos + corrections", lambda: fit(
                f"mobility-c{r}", train, val_set, train_settings(s, s.steps_correction), s.out, table,
                init=current["weights"]))
        sel = st.run(f"corrections round {r}: score on {s.selection_courses} selection courses", lambda: select(current))
        st.say(f"         round {r}: {info['takeovers']} takeovers, validation accuracy "
               f"{100 * (current['val_accuracy'] or 0):.2f}%, {100 * sel['success_rate']:.0f}% delivered on the selection courses")
        kept.append(current)
        rounds.append({"round": r, "policy": current["policy"], "val_accuracy": current["val_accuracy"],
                       "train_accuracy": current["train_accuracy"], "windows": len(train), "selection": sel["success_rate"],
                       "selection_failures": sel["failures"], **info})
    # The best on the selection courses; a tie goes to the later round (more corrections seen).
    best = max(range(len(rounds)), key=lambda i: (rounds[i]["selection"], i))
    return {"rounds": rounds, "best_round": best, "best": kept[best], "transfer_vs_scratch": comparison,
            "seeds": correction_seeds(s), "selection_seeds": selection_seeds(s)}
