"""The transfer study's blocks of docs/results.md (trackd_reproduction.transfer_study): the rows
beside the paper's figures and the transfer section, each between marks, so that ``make
reproduce-transfer`` replaces them and nothing else and ``make reproduce`` writes the same text
from docs/results/transfer.json."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from trackd_reproduction.markdown import met as _met
from trackd_reproduction.markdown import pct as _pct
from trackd_reproduction.markdown import spread as _spread
from trackd_reproduction.markdown import steps as _steps
from trackd_reproduction.markdown import table as _table

BLOCKS = ("summary", "section")


def _marks(name: str) -> tuple[str, str]:
    return f"<!-- transfer-study:{name}:begin (make reproduce-transfer) -->", f"<!-- transfer-study:{name}:end -->"


def _criteria(c: dict[str, Any]) -> tuple[float | None, float | None]:
    return c["fraction"], c["plateau"]["fraction"]


def _ratio(frac: float | None, a: Any, b: Any) -> str:
    return ("not reached" if frac is None else _pct(frac, 0)) + f" ({_steps(b)} vs {_steps(a)})"


def study_block(study: dict[str, Any] | None, name: str) -> list[str]:
    """Block ``name`` of the page (``summary``: rows beside the paper's figures; ``section``: the
    transfer section), between the marks :func:`splice_study` replaces."""
    begin, end = _marks(name)
    if study is None:
        return [begin, "The transfer study has not been run for this page: `make reproduce-transfer` writes this block.",
                end]
    body = _study_summary(study) if name == "summary" else _study_section(study)
    return [begin, *body, end]


def _study_summary(study: dict[str, Any]) -> list[str]:
    from trackd_reproduction.figures import STUDY_TITLES

    target = study["target_fraction"]
    st, model = study["settings"], study["model"]
    rows = []
    for key, c in study["comparisons"].items():
        conv, plat = _criteria(c)
        met = [f is not None and f <= target for f in (conv, plat)]
        verdict = "met under both" if all(met) else ("**missed** under both" if not any(met) else
                                                     "met converged, **missed** plateau" if met[0] else
                                                     "**missed** converged, met plateau")
        rows.append([f"transfer learning, {STUDY_TITLES.get(key, key)}: steps, share of scratch's", "≤ 40% (saves ≥ 60%)",
                     "≤ " + _pct(target, 0), _ratio(conv, c["steps_scratch"], c["steps_transfer"]),
                     _ratio(plat, c["plateau"]["steps_scratch"], c["plateau"]["steps_transfer"]), verdict])
    minutes = study["total_s"] / 60
    rows.append(["transfer study, wall clock on this machine", "—", f"≤ {study['budget_minutes']:g} min",
                 f"{minutes:.1f} min", "", _met(minutes <= study["budget_minutes"])])
    return ["", f"Transfer learning, measured at {model['hidden']} hidden units × {model['layers']} layers "
            f"({st['steps']} steps, mean curves of {len(st['seeds'])} seeds; `make reproduce-transfer`, below). "
            f"*Converged*: within {100 * st['converged_within']:g} pp of scratch's best mean; *plateau*: scratch's "
            "plateau, the mean of the later half of its mean curve.", "",
            *_table(["", "paper", "target", "converged (transfer vs scratch)", "plateau (transfer vs scratch)", ""], rows),
            ""]


def _study_section(study: dict[str, Any]) -> list[str]:
    from trackd_reproduction.figures import STUDY_TITLES

    st, model, comps = study["settings"], study["model"], study["comparisons"]
    seeds = st["seeds"]
    target = study["target_fraction"]
    within = 100 * st["converged_within"]
    co = study.get("corrections") or {}
    lines = ["", f"`make reproduce-transfer` (`trackd reproduce --transfer`, trackd_reproduction.transfer_study) writes "
             f"this section and the rows beside the paper's figures. Every training of it: {model['hidden']} hidden "
             f"units × {model['layers']} layers ({model['parameters']:,} parameters over a window of {model['window']} "
             f"× {model['features']} observations, {model['classes']} classes), {st['steps']} Adam steps, all of them "
             f"(the best validation weights kept), batch {st['batch']}, lr {st['lr']:g}, gradient norm clipped to "
             f"{st['clip_grad_norm']:g}, validated every {st['val_every']} steps; seeds "
             f"{', '.join(map(str, seeds))}. Transfer learning restores the LSTM layers of the source controller (seed "
             f"{seeds[0]} of the same training on the source data) and re-initialises the fully connected layer, as the "
             "paper; scratch trains the same data from a fresh network. These settings and both criteria were fixed "
             "before the study was first run; nothing was tuned after.", "",
             f"- **Converged**: the first validated step at which each mean curve comes within {within:g} pp of the best "
             "mean scratch reached.",
             "- **Plateau**: the first validated step at which each mean curve reaches scratch's plateau, the mean of "
             "the later half of scratch's mean curve (the middle point included when their number is odd).",
             f"- **One seed alone**: the same ratio for each seed's own pair of curves (seed i's transfer against seed "
             f"i's scratch, levels from seed i's scratch), seeds {', '.join(map(str, seeds))} in order: how much one "
             "run could mislead.", ""]
    setup = []
    for key, c in comps.items():
        source = {"slip": "the combined demo", "corrections": f"the slip comparison's seed {seeds[0]} transfer"}.get(
            key, f"the combined demo without {key}")
        data = {"slip": "combined demo + slip", "corrections": "combined demo + slip + the first corrections"}.get(
            key, "the whole combined demo")
        setup.append([STUDY_TITLES.get(key, key), source, _pct(c["source_val_accuracy"], 2), data, f"{c['windows']:,}",
                      f"{c['val_windows']:,}"])
    lines += _table(["comparison", "source controller, trained on", "its val. accuracy", "data of both trainings",
                     "train windows", "val windows"], setup)
    if co:
        lines += ["", f"The first corrections are `make reproduce`'s first round: its demos-only controller at "
                  f"{st['pipeline_hidden']} units drives `random:{co['seeds'][0]}` … `random:{co['seeds'][-1]}` while "
                  f"the demonstrator corrects it ({co['takeovers']} takeovers, {co['corrected_ticks']} of {co['ticks']} "
                  "ticks driven by the operator); the same runs, recorded afresh by this command."]
    conv_rows, plat_rows = [], []
    for key, c in comps.items():
        label = STUDY_TITLES.get(key, key)
        conv_rows.append([label, _pct(c["best_scratch"], 2), _pct(c["target_accuracy"], 2), _steps(c["steps_scratch"]),
                          _steps(c["steps_transfer"]), _spread([c["fraction"]]), _spread(c["per_seed"])])
        p = c["plateau"]
        plat_rows.append([label, _pct(p["plateau"], 2), _steps(p["steps_scratch"]), _steps(p["steps_transfer"]),
                          _spread([p["fraction"]]), _spread(p["per_seed"])])
    lines += ["", f"**Converged** (within {within:g} pp of scratch's best mean); target ≤ {_pct(target, 0)}:", ""]
    lines += _table(["comparison", "scratch's best (mean)", "level", "scratch", "transfer", "transfer / scratch",
                     "one seed alone"], conv_rows)
    lines += ["", f"**Plateau** (the mean of the later half of scratch's mean curve); target ≤ {_pct(target, 0)}:", ""]
    lines += _table(["comparison", "plateau", "scratch", "transfer", "transfer / scratch", "one seed alone"], plat_rows)
    every = st["val_every"]
    floored = sum(1 for c in comps.values() for n in (c["steps_transfer"], c["plateau"]["steps_transfer"]) if n == every)
    if floored:
        below = all(c["plateau"]["plateau"] is not None and c["plateau"]["plateau"] < c["target_accuracy"]
                    for c in comps.values())
        lines += ["", f"Validated every {every} steps, a training can reach a level no earlier than step {every}: "
                  f"{floored} of the {2 * len(comps)} mean-curve ratios above are at that floor ({every} / scratch's "
                  "step), so they bound transfer learning's share from above rather than measure it."
                  + (" Scratch's plateau lies below the converged level in every comparison, so both curves reach it "
                     "sooner." if below else "")]
    slip = comps.get("slip")
    if slip:
        conv, plat = _criteria(slip)
        missed = [n for n, f in (("converged", conv), ("plateau", plat)) if f is None or f > target]
        if missed:
            lines += ["", f"At {model['hidden']} units transfer learning misses the target for slip under "
                      f"{' and '.join(missed)}. Slip is a new dynamic rather than a related skill: on a slippery patch "
                      "the heading drifts fast and the operator answers with short arcs about once a second, a timing "
                      "no other demo holds. Its curves are the first column of the figure."]
        else:
            lines += ["", f"Slip, a new dynamic rather than a related skill, meets the target under both criteria at "
                      f"{model['hidden']} units."]
    jobs = study["jobs"]
    mean_job = sum(j["wall_s"] for j in jobs.values()) / max(1, len(jobs))
    lines += ["", f"Wall clock: {study['total_s'] / 60:.1f} min for the whole command on this machine "
              f"({study['machine']['cores']} cores, {study['workers']} worker processes, torch "
              f"{study['machine']['torch']}), of which {study['training_s'] / 60:.1f} min for the {len(jobs)} trainings "
              f"({mean_job:.0f} s each on average, one thread each) and the first corrections recorded beside them. "
              "The numbers above do not depend on the number of workers: each training is seeded and single-threaded.",
              "", f"![transfer learning vs scratch at {model['hidden']} units](results/{study_figure(study)})", ""]
    return lines


def study_figure(study: dict[str, Any]) -> str:
    """The file name of the study's figure in docs/results/."""
    return f"transfer-{study['model']['hidden']}.png"


def splice_study(page: Path, study: dict[str, Any]) -> Path:
    """Replace the study's blocks of ``page`` (written by :func:`render`) with ``study``'s; every
    other line stays as the pipeline's run wrote it. With no page yet, one of the study alone."""
    from trackd.errors import InputError

    if not page.exists():
        # No pipeline page here yet: one of the study alone, which `make reproduce` later completes.
        page.write_text("\n".join(["# Results: transfer learning", "", *study_block(None, "summary"), "",
                                   "## Transfer learning", "", *study_block(None, "section"), ""]))
    text = page.read_text()
    for name in BLOCKS:
        begin, end = _marks(name)
        a, b = text.find(begin), text.find(end)
        if a < 0 or b < a:
            raise InputError(f"{page}: no {begin!r} … {end!r} block; regenerate the page with `make reproduce` "
                             "(or python -m trackd_reproduction.results_doc RESULTS.json DOCS_DIR)")
        text = text[:a] + "\n".join(study_block(study, name)) + text[b + len(end):]
    page.write_text(text)
    return page


FORMAT = "trackd-transfer-study/1"


def read_study(path: Path) -> dict[str, Any]:
    """A saved study (transfer.json); InputError, one line, for a file that is not one."""
    from trackd.errors import InputError

    try:
        study = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise InputError(f"{path}: not a transfer study's JSON ({str(exc)[:80]}); rerun make reproduce-transfer") from None
    if not isinstance(study, dict) or study.get("format") != FORMAT:
        raise InputError(f"{path}: not a transfer study (its \"format\" is not {FORMAT!r}); rerun make reproduce-transfer")
    return study


def load_study(docs: Path) -> dict[str, Any] | None:
    """docs/results/transfer.json, the study the page's transfer blocks show, if it was run."""
    path = docs / "results" / "transfer.json"
    return read_study(path) if path.exists() else None
