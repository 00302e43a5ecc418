"""The teach loop's measurements on the results page: the guide's loop (bench/teach_loop.sh) on
seed sets of its own, one row per seed set and lever setting, before and after each correction
round, the scripted expert on the same courses; and the study of one ungated round
(bench/correction_round_study.sh).

    python -m trackd_reproduction.teach_loop_doc LOOP_DIR... --docs docs

reads the folders those scripts wrote, saves ``docs/results/teach-loop.json`` and rewrites the
page's teach-loop block; ``make reproduce`` writes the same block from the saved file.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path
from typing import Any

BEGIN, END = "<!-- teach-loop:begin (bench/teach_loop.sh) -->", "<!-- teach-loop:end -->"
RATE = re.compile(r"success rate: [\d.]+% \((\d+)/(\d+) delivered\)")
FAILURES = re.compile(r"^failures: (.*)$", re.M)
STUDY = (("old", "the round as it was: 3000 steps, nothing held out"),
         ("held-out", "a quarter of each kind of run held out, early stopping"),
         ("unweighted", "nothing held out, plain cross-entropy"),
         ("fixes-only", "nothing held out, the corrections without the demos"),
         ("old-seed1", "the round as it was, from training seed 1"),
         ("old-seed2", "the round as it was, from training seed 2"),
         ("held-out-unweighted", "held out and early stopping, plain cross-entropy"))


def _eval(path: Path) -> dict[str, Any] | None:
    if not path.exists():
        return None
    text = path.read_text(errors="replace")
    m = RATE.search(text)
    if m is None:
        return None
    f = FAILURES.search(text)
    return {"delivered": int(m.group(1)), "courses": int(m.group(2)), "failures": f.group(1) if f else "none"}


def read_levers(path: Path) -> dict[str, str]:
    """levers.txt's KEY=VALUE words; anything else is one line naming the file and the word."""
    from trackd.errors import InputError

    try:
        words = path.read_text().split()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read it ({exc.__class__.__name__}); rerun bench/teach_loop.sh") from None
    bad = [w for w in words if "=" not in w or not w.split("=", 1)[0]]
    if bad:
        raise InputError(f"{path}: {bad[0][:40]!r} is not KEY=VALUE; this file is written by bench/teach_loop.sh, rerun it")
    return dict(w.split("=", 1) for w in words)


def read_loop(folder: Path) -> dict[str, Any]:
    """One finished teach loop: its levers, its evaluations and what each round's gate decided."""
    levers = read_levers(folder / "levers.txt")
    seed = int(folder.name.rsplit("-", 1)[-1])
    row: dict[str, Any] = {"folder": folder.name, "seed": seed, "levers": levers, "evals": {}, "rounds": []}
    tags = ["before", "expert"] + [f"after-{k}" for k in range(1, 10)] + [f"study-{v}" for v, _ in STUDY]
    for tag in tags + [f"spp-{t}" for t in tags[:3]]:
        for d in ("05", "10"):
            ev = _eval(folder / f"eval-{tag}-{d}.txt")
            if ev is not None:
                row["evals"][f"{tag}-{d}"] = ev
    for k in range(1, 10):
        log = folder / f"correct-{k}.log"
        if not log.exists():
            break
        text = log.read_text(errors="replace")
        scores = re.findall(r"delivered on (\d+) of (\d+) courses", text)
        row["rounds"].append({"kept": "correct exit 0" in text, "init_delivered": int(scores[0][0]) if scores else None,
                              "best_delivered": max((int(s[0]) for s in scores[1:]), default=None),
                              "scoring_courses": int(scores[0][1]) if scores else None})
    done = folder / "done.txt"
    row["total_s"] = int(done.read_text().split()[1]) if done.exists() else None
    return row


def _rate(ev: dict[str, Any] | None) -> str:
    return "—" if ev is None else f"{ev['delivered']}/{ev['courses']}"


def _pooled(rows: list[dict[str, Any]], tag: str) -> str:
    return _pooled_evals([r["evals"].get(tag) for r in rows])


def _last_after(row: dict[str, Any], d: str, upto: int = 9) -> dict[str, Any] | None:
    """The controller the loop has after round ``upto`` (default: the one it ends with): after
    its last kept round by then, else the demos' own."""
    kept = [k for k in range(1, upto + 1) if f"after-{k}-{d}" in row["evals"]]
    return row["evals"][f"after-{kept[-1]}-{d}"] if kept else row["evals"].get(f"before-{d}")


def _tagged(row: dict[str, Any], tag: str, d: str) -> dict[str, Any] | None:
    """An evaluation of ``row``'s controller: ``end`` is the one the loop ends with,
    ``spp-end`` that controller's evaluation over the SPP link (``spp-after-K``, or
    ``spp-before`` when no round was kept)."""
    if tag == "end":
        return _last_after(row, d)
    if tag == "spp-end":
        kept = [k for k in range(1, 10) if f"after-{k}-{d}" in row["evals"]]
        return row["evals"].get(f"spp-after-{kept[-1]}-{d}" if kept else f"spp-before-{d}")
    return row["evals"].get(f"{tag}-{d}")  # type: ignore[no-any-return]


def _pooled_evals(evs: list[dict[str, Any] | None]) -> str:
    if not evs or any(e is None for e in evs):
        return "—"
    got, of = sum(e["delivered"] for e in evs), sum(e["courses"] for e in evs)  # type: ignore[index]
    return f"{got}/{of} ({100 * got / of:.1f}%)"


def block(data: dict[str, Any] | None) -> list[str]:
    """The page's block (with its markers), or a note that it was not measured."""
    if not data or not data.get("loops"):
        return [BEGIN, "Not measured yet: `bench/teach_loop.sh` and `python -m trackd_reproduction.teach_loop_doc` "
                "write this block.", END]
    loops = data["loops"]
    seeds = sorted({r["seed"] for r in loops})
    lines = [BEGIN, "The guide's loop (docs/learning.md, steps 1–7) run by `bash bench/teach_loop.sh SEED DIR` on seed "
             f"sets {', '.join(map(str, seeds))}, chosen for this and used in no example or test: 5 demos by the "
             "demonstrator (courses SEED+1 …), a mobility controller chosen on 20 scoring courses (random:SEED+800 …), "
             "correction rounds of 5 runs each (random:SEED+311 …, SEED+321 …), each trained on the demos and every "
             "round so far and kept only when it beats the controller it corrected on the scoring courses; unseen "
             "courses: 50 at difficulty 0.5 (random:SEED+600 …) and 40 at 1.0 (random:SEED+700 …). The scripted "
             "expert delivers "
             + ", ".join(f"{_rate(r['evals'].get('expert-05'))} and {_rate(r['evals'].get('expert-10'))}"
                         for r in loops if "expert-05" in r["evals"])
             + " of the same courses (0.5 and 1.0, per seed set).", "",
             "Each row names the levers it changes from the loop this ablation started from: demos all at "
             "difficulty 0.5 on random courses, no mistakes, scoring and corrections at 0.5, one round, class weight "
             "power 0.5, no observation noise, no mirroring, over a wire, on the MPU-6050 (`levers.txt` in each folder). The guide now records its "
             "demos across difficulties 0.3 to 1 (the rows \"difficulty 0.3..1\").", ""]
    lines += ["| levers | seed set | demos only, 0.5 / 1.0 | rounds kept | after round 1 | after round 2 | after round 3 |",
              "| --- | --- | --- | --- | --- | --- | --- |"]
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in loops:
        groups.setdefault(_lever_name(r["levers"]), []).append(r)
    for name, rows in groups.items():
        for r in sorted(rows, key=lambda r: r["seed"]):
            kept = "".join("✓" if x["kept"] else "✗" for x in r["rounds"]) or "—"
            after = [f"{_rate(r['evals'].get(f'after-{k}-05'))} / {_rate(r['evals'].get(f'after-{k}-10'))}"
                     if f"after-{k}-05" in r["evals"] else ("refused: the one before kept" if k <= len(r["rounds"]) else "—")
                     for k in (1, 2, 3)]
            lines.append(f"| {name} | {r['seed']} | {_rate(r['evals'].get('before-05'))} / "
                         f"{_rate(r['evals'].get('before-10'))} | {kept} | " + " | ".join(after) + " |")
    lines += ["", "Pooled over the seed sets: the demos' controller, the one after the first round (the demos' own "
              "where the round was refused) and the one each loop ends with (after its last kept round):", "",
              "| levers | seed sets | demos only, 0.5 | demos only, 1.0 | after round 1, 0.5 | after round 1, 1.0 "
              "| at the end, 0.5 | at the end, 1.0 |",
              "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name, rows in groups.items():
        first = [_pooled_evals([_last_after(r, d, 1) for r in rows]) for d in ("05", "10")]
        ends = [_pooled_evals([_last_after(r, d) for r in rows]) for d in ("05", "10")]
        lines.append(f"| {name} | {len(rows)} | {_pooled(rows, 'before-05')} | {_pooled(rows, 'before-10')} | "
                     f"{first[0]} | {first[1]} | {ends[0]} | {ends[1]} |")
    radio = [r for r in loops if "spp-before-05" in r["evals"]]
    if radio:
        lines += ["", "The same controllers (trained over a wire) driven over the Bluetooth SPP link model "
                  "(`[link.options.radio] kind = \"spp\"`: 10–60 ms each way, a 150–250 ms gap every 30 s on "
                  "average), on the same unseen courses, 0.5 / 1.0:", "",
                  "| levers | seed set | demos only, wire | over SPP | at the end, wire | over SPP |",
                  "| --- | --- | --- | --- | --- | --- |"]
        for r in sorted(radio, key=lambda r: (_lever_name(r["levers"]), r["seed"])):
            cells = [f"{_rate(_tagged(r, t, '05'))} / {_rate(_tagged(r, t, '10'))}"
                     for t in ("before", "spp-before", "end", "spp-end")]
            lines.append(f"| {_lever_name(r['levers'])} | {r['seed']} | " + " | ".join(cells) + " |")
        by_levers: dict[str, list[dict[str, Any]]] = {}
        for r in radio:
            by_levers.setdefault(_lever_name(r["levers"]), []).append(r)
        lines.append("")
        for name, rows in by_levers.items():
            lines.append(f"Pooled, {name}: " + "; ".join(
                f"{label} {_pooled_evals([_tagged(r, t, '05') for r in rows])} at 0.5, "
                f"{_pooled_evals([_tagged(r, t, '10') for r in rows])} at 1.0"
                for label, t in (("demos only over a wire", "before"), ("over SPP", "spp-before"),
                                 ("at the end over a wire", "end"), ("over SPP", "spp-end"))) + ".")
            lines.append("")
        lines.pop()
    studied = [r for r in loops if any(k.startswith("study-") for k in r["evals"])]
    if studied:
        lines += ["", "One correction round trained again, ungated, in several ways on the same demos and corrections "
                  "(`bash bench/correction_round_study.sh SEED DIR`), against the controller it corrected and the "
                  "gated round; unseen courses at 0.5 / 1.0:", "",
                  "| seed set | corrected controller | gated round | " + " | ".join(v for v, _ in STUDY) + " |",
                  "| --- | --- | --- | " + " | ".join("---" for _ in STUDY) + " |"]
        for r in sorted(studied, key=lambda r: r["seed"]):
            gated = (f"{_rate(r['evals'].get('after-1-05'))} / {_rate(r['evals'].get('after-1-10'))}"
                     if "after-1-05" in r["evals"] else "refused")
            cells = [f"{_rate(r['evals'].get(f'study-{v}-05'))} / {_rate(r['evals'].get(f'study-{v}-10'))}" for v, _ in STUDY]
            lines.append(f"| {r['seed']} ({_lever_name(r['levers'])}) | {_rate(r['evals'].get('before-05'))} / "
                         f"{_rate(r['evals'].get('before-10'))} | {gated} | " + " | ".join(cells) + " |")
        lines += [""] + [f"- {v}: {what}" for v, what in STUDY]
    if data.get("finding"):
        lines += [""] + data["finding"]
    lines.append(END)
    return lines


#: Each lever of bench/teach_loop.sh after the demos' courses: its key, the values of the loop the
#: ablation started from, and how a row names another value.
LEVERS = (("DIFFICULTY", ("0.5",), "difficulty {}"), ("MISTAKES", ("0", "0.0"), "mistakes {}"),
          ("CWP", ("0.5",), "class weight power {}"), ("CORRECT_COURSE", ("random",), "corrections on {} courses"),
          ("CORRECT_DIFFICULTY", ("0.5",), "corrections at difficulty {}"),
          ("EVAL_DIFFICULTY", ("0.5",), "scored at difficulty {}"), ("OBS_NOISE", ("0", "0.0"), "observation noise {}"),
          ("RADIO", ("direct",), "everything over the {} link"), ("IMU", ("mpu6050",), "a {} IMU"),
          ("MIRROR", ("0",), "mirrored windows"))


def _lever_name(levers: dict[str, str]) -> str:
    course = levers.get("COURSE", "random")
    parts = ["teaching courses" if course == "teach" else f"{course} courses"]
    for key, baseline, name in LEVERS:
        value = levers.get(key, baseline[0])
        if value not in baseline:
            parts.append(name.format(value.upper() if key in ("RADIO", "IMU") else value))
    return ", ".join(parts)


def splice(page: Path, data: dict[str, Any]) -> Path:
    """Replace the page's teach-loop block with ``data``'s, or add it as a section at the end."""
    from trackd_reproduction.markdown import splice as splice_block

    return splice_block(page, BEGIN, END, block(data), "The teach loop, on seed sets of its own")


def load(docs: Path) -> dict[str, Any] | None:
    path = docs / "results" / "teach-loop.json"
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())  # type: ignore[no-any-return]
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        from trackd.errors import InputError

        raise InputError(f"{path}: not a teach-loop table's JSON ({str(exc)[:80]}); rerun its command") from None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m trackd_reproduction.teach_loop_doc",
                                     description="Put finished teach loops (bench/teach_loop.sh folders) on the results page.")
    parser.add_argument("loops", nargs="+", type=Path, metavar="LOOP_DIR")
    parser.add_argument("--docs", type=Path, default=Path("docs"))
    parser.add_argument("--finding", type=Path, help="a Markdown file whose lines close the block")
    args = parser.parse_args(argv)
    missing = [str(p) for p in args.loops if not (p / "levers.txt").is_file()]
    if missing:
        print(f"teach_loop_doc: {missing[0]}: no levers.txt, not a bench/teach_loop.sh folder", file=sys.stderr)
        return 2
    from trackd.errors import InputError

    try:
        loops = [read_loop(p) for p in args.loops]
    except InputError as exc:
        print(f"teach_loop_doc: {exc}", file=sys.stderr)
        return 2
    data = {"loops": loops,
            "finding": args.finding.read_text().splitlines() if args.finding else []}
    (args.docs / "results").mkdir(parents=True, exist_ok=True)
    (args.docs / "results" / "teach-loop.json").write_text(json.dumps(data, indent=1) + "\n")
    print(splice(args.docs / "results.md", data))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
