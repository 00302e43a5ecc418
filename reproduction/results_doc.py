"""docs/results.md from a pipeline's results (``results.json``): every number here comes from a run.

``python -m trackd_reproduction.results_doc runs/reproduce/results.json docs`` rewrites the page
from a saved run without re-running it. The transfer blocks come from the transfer study's
docs/results/transfer.json (``make reproduce-transfer``, which replaces only those blocks;
``python -m trackd_reproduction.results_doc --study runs/reproduce-transfer/transfer.json docs``
does the same from a saved study).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from trackd_reproduction.hard_courses import hard_block, load_hard
from trackd_reproduction.markdown import met as _met
from trackd_reproduction.markdown import pct as _pct
from trackd_reproduction.markdown import spread as _spread
from trackd_reproduction.markdown import steps as _steps
from trackd_reproduction.markdown import table as _table
from trackd_reproduction.study_doc import load_study, study_block
from trackd_reproduction.teach_loop_doc import block as teach_block
from trackd_reproduction.teach_loop_doc import load as load_teach


def _by(value: float | None, target: float, higher: bool = True, unit: str = "pp") -> str:
    if value is None:
        return ""
    gap = (target - value) if higher else (value - target)
    if gap <= 0:
        return ""
    return f" ({'short' if higher else 'over'} by {100 * gap:.1f} pp)"


def summary_rows(res: dict[str, Any]) -> list[list[str]]:
    p, t, tr, ev = res["paper"], res["targets"], res["training"], res["evaluation"]
    mob, man = tr["mobility"], tr["manipulation"]
    minutes = res["total_s"] / 60
    rows = [
        ["mobility controller, validation accuracy", _pct(p["mobility_accuracy"], 2) + " (training)",
         "≥ " + _pct(t["mobility_accuracy"]), _pct(mob["val_accuracy"], 2) + _by(mob["val_accuracy"], t["mobility_accuracy"]),
         _met(None if mob["val_accuracy"] is None else mob["val_accuracy"] >= t["mobility_accuracy"])],
        ["mobility controller, training accuracy", _pct(p["mobility_accuracy"], 2), "", _pct(mob["train_accuracy"], 2), ""],
        ["manipulation controller, validation accuracy", _pct(p["manipulation_accuracy"], 2) + " (training)",
         "≥ " + _pct(t["manipulation_accuracy"]), _pct(man["val_accuracy"], 2) + _by(man["val_accuracy"], t["manipulation_accuracy"]),
         _met(None if man["val_accuracy"] is None else man["val_accuracy"] >= t["manipulation_accuracy"])],
        ["manipulation controller, training accuracy", _pct(p["manipulation_accuracy"], 2), "", _pct(man["train_accuracy"], 2), ""],
    ]
    rows += [
        [f"deliveries on {ev['courses']} unseen random courses (difficulty {res['settings']['difficulty']:g})", "not measured (real arena)",
         "≥ " + _pct(t["success_rate"], 0), _pct(ev["success_rate"]) + _by(ev["success_rate"], t["success_rate"]),
         _met(ev["success_rate"] >= t["success_rate"])],
        ["whole pipeline, wall clock on this machine", "—", f"≤ {t['pipeline_minutes']:g} min", f"{minutes:.1f} min",
         _met(minutes <= t["pipeline_minutes"])],
    ]
    return rows


def _eval_row(name: str, ev: dict[str, Any], acc: float | None = None) -> list[str]:
    failures = ", ".join(f"{k} {v}" for k, v in ev["failures"].items()) or "none"
    t = ev.get("time_to_delivery_s")
    return [name, _pct(acc, 2), f"{_pct(ev['success_rate'])} ({ev['delivered']}/{ev['courses']})", failures,
            "—" if not t else f"{t['median']:.1f} s"]


def render(res: dict[str, Any], study: dict[str, Any] | None = None, hard: dict[str, Any] | None = None,
           teach: dict[str, Any] | None = None) -> str:
    """The page from a pipeline's results and, for its transfer blocks, the transfer study's
    (trackd_reproduction.transfer_study; None: not run yet, and the blocks say so); the hard-course
    block from ``hard`` (trackd_reproduction.hard_courses), likewise."""
    s, tr, ev, ab = res["settings"], res["training"], res["evaluation"], res["ablations"]
    co = res.get("corrections")
    size = "paper size" if s.get("paper_size") else "reduced size"
    lines = [
        "# Results: the paper reproduced on the simulator",
        "",
        f"Written by `trackd reproduce` ({size}: {s['hidden']} hidden units × {s['layers']} layers "
        f"({s.get('manipulation_hidden', s['hidden'])} for manipulation), windows "
        f"m = {s['windows']['mobility']} mobility / {s['windows']['manipulation']} manipulation, at most "
        f"{s['steps_mobility']} Adam steps per mobility training, batch {s['batch']}, lr {s['lr']:g}). "
        f"Every number on this page comes from that run's `results.json`; `make reproduce` rewrites it. "
        f"The run took {res['total_s'] / 60:.1f} min of wall clock on this machine (2 shared cores).",
        "",
        "## The paper's figures and this run",
        "",
    ]
    lines += _table(["", "paper", "target", "this run", ""], summary_rows(res))
    lines += [""] + study_block(study, "summary")
    lines += ["", "The paper reports training accuracy on its single demo (it had no validation set); here the "
              "accuracy that counts is on held-out validation demos recorded on other seeds, without mistakes.", ""]

    lines += ["## Deliveries on unseen courses", "",
              f"The shipped configuration (etc/trackd-sim-learned.toml: the `delivery` state machine, the `lstm` "
              f"mobility and manipulation controllers, no teleop) in lockstep on courses "
              f"`random:{s['eval_seed']}` … `random:{s['eval_seed'] + ev['courses'] - 1}` at difficulty "
              f"{s['difficulty']:g}. Demonstration seeds: {', '.join(map(str, ev['demo_seeds']))} (demo courses "
              "are built by trackd_reproduction.courses, not by the random generator)"
              + (f"; correction courses `random:{co['seeds'][0]}` … `random:{co['seeds'][-1]}`, selection courses "
                 f"`random:{co['selection_seeds'][0]}` … `random:{co['selection_seeds'][-1]}`" if co and co["seeds"] else "")
              + ".", ""]
    lines += _table(["configuration", "val. accuracy", "delivered", "failures by kind", "median time to delivery"],
                    [_eval_row("two controllers + state machine (shipped)", ev, tr["mobility"]["val_accuracy"])])
    failed = [r for r in ev["runs"] if r["outcome"] != "delivered"]
    if failed:
        lines += ["", "Failed runs:", ""] + [f"- `{r['course']}`: {r['outcome']} — {r['reason']}" for r in failed[:20]]
        if len(failed) > 20:
            lines.append(f"- … and {len(failed) - 20} more (see results.json)")
    lines.append("")

    lines += ["## Hard courses: the shipped controllers beside their teacher and the expert", ""] + hard_block(hard) + [""]
    lines += ["## The teach loop, on seed sets of its own", ""] + teach_block(teach) + [""]

    dc = res.get("demo_course")
    if dc:
        tried = ", ".join(f"{t['seed']}: {t['outcome']}" for t in dc["tried"])
        lines += ["", "`make demo` drives " + (f"`{dc['course']}`" if dc["course"] else "no course (none delivered)")
                  + f": the first course from `random:90001` on which the shipped configuration delivers in lockstep "
                  f"(tried {len(dc['tried'])}: {tried}).", ""]

    if co:
        lines += ["## Corrections", "",
                  f"{len(co['rounds']) - 1} rounds: the current mobility controller drives {s.get('correction_courses')} "
                  "random courses while the demonstrator watches and takes the sticks where it goes wrong "
                  "(trackd.sim.demonstrator.CorrectingTeleop, what `trackd sim record --correct` runs; its ticks are labels, the controller's own ticks "
                  "before them are the windows' history), then transfer learning on the demos plus every correction so "
                  f"far ({s.get('steps_correction')} steps). Each round's controller is scored on "
                  f"{s.get('selection_courses')} selection courses; round {co['best_round']} ships.", ""]
        rows = []
        for r in co["rounds"]:
            took = "—" if r["round"] == 0 else f"{r['takeovers']} ({r['corrected_ticks']} of {r['ticks']} ticks)"
            outcomes = "—" if r["round"] == 0 else ", ".join(f"{k} {v}" for k, v in r["outcomes"].items())
            rows.append([str(r["round"]) + (" (shipped)" if r["round"] == co["best_round"] else ""), took, outcomes,
                         str(r.get("windows", tr["mobility-transfer"]["windows"])), _pct(r["val_accuracy"], 2),
                         _pct(r["selection"])])
        lines += _table(["round", "takeovers (ticks the operator drove)", "correction runs' outcomes", "train windows",
                         "val. accuracy", "delivered on selection courses"], rows)
        lines.append("")

    lines += ["## Ablations", "",
              f"Each on the first {ab['courses']} courses of the evaluation (`random:{s['eval_seed']}` on). None of the "
              "alternatives gets corrections, so the paper's claims compare them with the demos-only row.", ""]
    imp = ab["implicit"]
    single = ab["single"]
    lines += _table(["configuration", "val. accuracy", "delivered", "failures by kind", "median time to delivery"], [
        _eval_row(f"explicit window, m = {s['windows']['mobility']}, demos + corrections (shipped)", ab["windowed"],
                  tr["mobility"]["val_accuracy"]),
    ] + ([_eval_row(f"explicit window, m = {s['windows']['mobility']}, demos only", ab["demos_only"],
                    ab["demos_only"]["val_accuracy"])] if "demos_only" in ab else []) + [
        _eval_row("implicit memory: one observation per tick, state carried", imp, imp["training"]["val_accuracy"]),
        _eval_row(f"one controller, m = {s['single_window']}, no state machine", single, single["training"]["val_accuracy"]),
        _eval_row("mobility controller before the new skill (slip)", ab["before_new_skill"], tr["mobility-base"]["val_accuracy"]),
    ] + ([_eval_row("demos by the simulator's stock expert (ground-truth cues)", ab["stock_expert"],
                    ab["stock_expert"]["training"]["val_accuracy"])] if "stock_expert" in ab else []))
    lines += ["", "Validation accuracies of the ablations are per tick on the same held-out demos (the implicit-memory "
              f"LSTM scored on the ticks a window of m = {s['windows']['mobility']} is scored on; the single controller on its own "
              "demos, recorded without the state machine, so its number also covers the delivery).", ""]

    lines += ["## Transfer learning", ""] + study_block(study, "section") + [""] + _shipped_size_transfer(res)

    lines += ["## Training", ""]
    rows = []
    for name, t in tr.items():
        rows.append([name, str(t["windows"]), str(t["val_windows"]), str(t["steps"]), str(t["best_step"]), t["stopped"],
                     _pct(t["train_accuracy"], 2), _pct(t["val_accuracy"], 2)])
    lines += _table(["policy", "train windows", "val windows", "steps", "best step", "stopped", "train acc.", "val acc."], rows)
    lines.append("")

    lines += ["## Demonstrations, trimmed and merged", ""]
    for d in res["demos"]["train"]:
        lines.append(f"- `{d['file']}` ({d['kind']}, mistakes {d['mistakes']:g}): {d['time_s']} s, "
                     f"{len(d['mistake_spans'])} over-steered corrections")
    lines += ["", "Edits (cuts and joints only at idle states):", ""]
    for name, ops in res["edits"].items():
        lines += [f"- **{name}**: " + "; ".join(ops)]
    lines += ["", "Validation demos: " + ", ".join(f"`{d['file']}`" for d in res["demos"]["val"]) + ".", ""]

    tc = res.get("test_course")
    lines += ["## Figures", "",
              "The first combined mobility demo: observations (black) and the demonstrator's actions (shading).", "",
              "![combined mobility demo](results/demo-mobility.png)", "",
              "The manipulation demo.", "", "![manipulation demo](results/demo-manipulation.png)", ""]
    if tc:
        lines += [f"A test course no controller saw (`random:{tc['seed']}`): the demonstrator's actions against the trained "
                  f"mobility controller's on the same observation windows ({_pct(tc['agreement'])} agree over "
                  f"{tc['windows']} windows); the shipped configuration on that course in closed loop: "
                  f"{tc['closed_loop']['outcome']} ({tc['closed_loop']['reason']}).", "", "![test course](results/test-course.png)", ""]

    lines += ["## Cost", ""]
    lines += _table(["stage", "wall clock [s]"], [[k, f"{v:.1f}"] for k, v in res["stages_s"].items()])
    ps = res.get("paper_size_step_s")
    if ps:
        rounds = len(co["rounds"]) - 1 if co else 0
        n = res["transfer"].get("seeds", 1)
        held = len((res.get("transfer_by_skill") or {}).get("skills", {}))
        # base, three ablations, the held-out bases; scratch and transfer per seed for the new skill
        # (the first seed's transfer ships) and the held-out skills; scratch per seed for the first
        # corrections round, whose transfers are one per seed (the first is the round's controller).
        mobility_sized = 4 + held + 2 * n + (held + 1) * n + (n if co else 0)
        transfers = (rounds - 1 + n) if co and rounds else 0
        est = ps * (mobility_sized * res["paper"]["mobility_steps"] + res["paper"]["manipulation_steps"]
                    + transfers * res["paper"]["transfer_steps"]) / 60
        lines += ["", f"`--paper-size` (800 hidden units, the paper's 3,500 / 800 steps): one Adam step measured at "
                  f"{ps * 1000:.0f} ms in this run, so its trainings ({mobility_sized} mobility-sized: the base, the "
                  f"three ablations, the held-out skills' bases, and scratch and transfer per seed for each comparison, "
                  f"the first seed's transfer being the controller the corrections start from; one manipulation; "
                  f"{transfers} correction trainings at the paper's 1,500 transfer steps, {n} of them the first "
                  f"round's seeded transfers) cost about {est:.0f} min of training alone "
                  "on this machine, before early stopping."]
    lines += ["", "## How this differs from the paper", "",
              "- **Demonstrator.** The simulated sonar sees only the door, so nothing the policy observes announces a "
              "large obstacle or a stair; the stock scripted expert raises the arm from ground truth just before them, "
              "which no policy can copy. The demonstrator here (trackd.sim.demonstrator, `trackd sim record`'s default driver) drives with the arm "
              "braced at `back` (action 14), brings it to the middle only to steer, recover or deliver, braces again "
              "standing still (13), and releases the sticks (idle, 4) between manoeuvres — the paper's ten actions, and "
              "cuts at idle states become possible around each correction.",
              "- **Steering.** The stock expert aims at the corridor's centre from the robot's lateral position, which no "
              "sensor measures. The demonstrator steers back to the original heading, as the paper's operators did; a turn "
              "in place moves 4.2° per 0.1 s tick, too coarse to hold the corridor over a 10–14 m course, so small errors "
              "are corrected on the move with one track stopped (forward + turn, the paper's eq. 2; IDs 11 and 17, beyond "
              "the paper's table of ten).",
              "- **A steady hand.** The demonstrator's reaction time is always 0.3 s (the stock expert draws 0.2–0.4 s "
              "each time, which makes the tick a label changes on a coin toss) and it steers on the heading the robot "
              "reports, gyro drift included: every label follows from what the policy sees.",
              f"- **Door demos.** {s.get('door_demos', 0)} short door demos (approach, deliver, back away) per training "
              "seed join the mobility controller's data; the long demo ends at one door only, and without them the "
              "controller drives on into the wall after a delivery.",
              "- **Corrections.** The paper retrains by transfer learning on new near-optimal demos; here the new "
              "demos are the operator's corrections of the learned controller on training courses (DAgger-style), "
              "because a controller cloned from demos alone drifts into states no demo shows.",
              f"- **Several combined demos.** One combined demo per training seed ({', '.join(map(str, s['train_seeds']))}), "
              "each merged like the paper's single one; the backing away from the door exists only at a demo's end, so one "
              "combined demo holds only one example of it.",
              f"- **Windows at a mode switch.** trackd's controller restarts a policy's window at every switch, so the "
              f"manipulation controller (m = {s['windows']['manipulation']}) acts only after m − 1 ticks; the state "
              f"machine's timer covers that, and the demonstrator waits the same m − 1 ticks after each switch.",
              "- **Validation.** Accuracy is measured on held-out demos; the paper reported training accuracy.",
              f"- **Training.** Class weights are the inverse frequency raised to {s.get('class_weight_power', 1.0):g} "
              "(the paper's eq. 7 leaves the weights' form open; fully balanced ones give up accuracy on the common "
              f"actions), and the learning rate follows a {s.get('schedule', 'constant')} schedule from {s['lr']:g}."
              + (f" Each step's gradient is scaled down to norm {s['clip_grad_norm']:g} when larger: the LSTM's gradient "
                 "norms are heavy-tailed, and an unclipped spike knocks validation accuracy down by several points."
                 if s.get("clip_grad_norm") else ""),
              ""]
    return "\n".join(lines)



def _shipped_size_transfer(res: dict[str, Any]) -> list[str]:
    """The same comparisons as ``make reproduce`` runs them at the shipped size, for context."""
    s, tl = res["settings"], res["transfer"]
    co = res.get("corrections") or {}
    rows = [["new skill (slip)", _pct(tl["best_scratch"], 2), _steps(tl["steps_scratch"]), _steps(tl["steps_transfer"]),
             _pct(tl["fraction"], 0), _spread(tl.get("per_seed", []))]]
    for k, v in ((res.get("transfer_by_skill") or {}).get("skills") or {}).items():
        rows.append([f"{k} held out", _pct(v["best_scratch"], 2), _steps(v["steps_scratch"]), _steps(v["steps_transfer"]),
                     _pct(v["fraction"], 0), _spread(v.get("per_seed", []))])
    tc = co.get("transfer_vs_scratch")
    if tc:
        rows.append(["first corrections", _pct(tc["best_scratch"], 2), _steps(tc["steps_scratch"]),
                     _steps(tc["steps_transfer"]), _pct(tc["fraction"], 0), _spread(tc.get("per_seed", []))])
    lines = [f"### At the shipped size ({s['hidden']} units)", "",
             f"`make reproduce` still runs these comparisons at {s['hidden']} units, the size of the shipped controllers "
             f"(the first seed's slip transfer is the controller the corrections start from), with the converged "
             f"criterion only ({tl.get('seeds', 1)} seeds; slip and the corrections' scratch {s['steps_mobility']} steps, "
             f"the held-out skills {s.get('steps_held_out')}, the corrections' transfer {s.get('steps_correction')}). "
             "Here every curve is near its plateau within a few hundred steps, so there is little training for "
             "transfer learning to save and the ratio is decided by validation noise: these rows are not the claim's "
             "measurement.", ""]
    lines += _table(["comparison", "scratch's best (mean)", "scratch converged", "transfer converged",
                     "transfer / scratch", "one seed alone"], rows)
    return lines + ["", f"![transfer learning vs scratch at {s['hidden']} units](results/transfer.png)", ""]


def write_results(res: dict[str, Any], docs: Path) -> Path:
    docs.mkdir(parents=True, exist_ok=True)
    path = docs / "results.md"
    path.write_text(render(res, load_study(docs), load_hard(docs), load_teach(docs)))
    return path


def main(argv: list[str] | None = None) -> int:
    from trackd.errors import InputError

    argv = sys.argv[1:] if argv is None else argv
    try:
        if len(argv) == 3 and argv[0] == "--study":
            # The transfer study's blocks (and DOCS_DIR/results/transfer*) from a saved transfer.json.
            from trackd_reproduction.study_doc import read_study
            from trackd_reproduction.transfer_study import write_study

            print(write_study(read_study(Path(argv[1])), Path(argv[2])))
            return 0
        if len(argv) != 2:
            print("usage: python -m trackd_reproduction.results_doc RESULTS.json DOCS_DIR\n"
                  "       python -m trackd_reproduction.results_doc --study TRANSFER.json DOCS_DIR", file=sys.stderr)
            return 2
        try:
            res = json.loads(Path(argv[0]).read_text())
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise InputError(f"{argv[0]}: not a results.json ({str(exc)[:80]}); rerun make reproduce") from None
        print(write_results(res, Path(argv[1])))
    except InputError as exc:
        print(f"results_doc: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
