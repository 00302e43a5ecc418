"""``trackd sim record|eval|show``: demonstrations, evaluations and pictures on the simulator.

All three run lockstep: the daemon's controller on virtual time, no pseudo-terminal, no sleeping.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Any

#: trackd.sim.record.DRIVERS and PEOPLE (not imported: building the parser must stay light).
DRIVERS = ("demonstrator", "expert", "keyboard", "ps4")
PEOPLE = ("keyboard", "ps4")

COMMAND = "sim"
HELP = "simulator: record demonstrations and corrections, evaluate a policy over courses, draw a run"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="sim_command", metavar="ACTION", required=True)

    record = sub.add_parser(
        "record", help="record demonstrations (or correction runs) as frame logs",
        description="Drive COURSE with a simulated operator as teleop source and write each run as a frame log "
                    "(the applied action's source is teleop). The default operator, the demonstrator, drives on "
                    "what the robot senses, stands idle between manoeuvres (where `learn edit` may cut and join) "
                    "and marks its own over-steers (marks 'oversteer' ... 'ok'). With --correct the config's "
                    "policies drive and the demonstrator takes over where they go wrong.")
    _course_arguments(record)
    record.add_argument("-o", "--output", required=True, metavar="DIR", help="folder for the .tdlog files")
    record.add_argument("--runs", type=int, default=1,
                        help="how many runs (seeds SEED, SEED+1, ...; with --course random or teach each on its "
                             "own course random:SEED+i or teach:SEED+i)")
    record.add_argument("--difficulty", default=None, metavar="D|LO..HI",
                        help="with --course random or teach: the runs' difficulty, or a range spread evenly over "
                             "the runs (e.g. 0.3..1; default 0.5)")
    record.add_argument("--driver", choices=DRIVERS, default="demonstrator",
                        help="who drives: demonstrator (default: senses what a policy senses), expert (the stock "
                             "scripted expert, which sees the world's ground truth; its demos teach poorly), or "
                             "you: keyboard (this terminal) or ps4 (a pad), in real time through the teleop plugin "
                             "of that name ([teleop.options] of --config apply when its source is the same)")
    record.add_argument("--mistakes", type=float, default=0.0, metavar="P",
                        help="probability of a human mistake per decision (over-steer, late reaction; default 0)")
    record.add_argument("--correct", action="store_true",
                        help="correction runs: --config's policies drive, the demonstrator (or you, with --driver "
                             "keyboard|ps4, holding the dead-man) takes the sticks where they go wrong (every run "
                             "is kept: its takeovers are the labels)")
    record.add_argument("--keep-failed", action="store_true", help="keep the logs of runs that did not deliver")

    ev = sub.add_parser("eval", help="evaluate a policy configuration over courses",
                        description="Run the policies of --config (or --policy) on N courses from SEED and "
                                    "report the success rate, failures by kind and time to delivery.")
    ev.add_argument("--config", metavar="FILE", help="trackd config whose [mission] and [policies] are evaluated")
    ev.add_argument("--policy", metavar="NAME", help="policy plugin for every mode (default: expert without --config)")
    ev.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                    help="an option of --policy, TOML value (repeatable), e.g. model=\"runs/mobility.tdpol\"")
    ev.add_argument("-n", "--courses", type=int, default=20, help="number of courses (default 20)")
    ev.add_argument("--seed", type=int, default=0, help="first course and noise seed (default 0)")
    ev.add_argument("--difficulty", default=None, metavar="D|LO..HI",
                    help="random courses' difficulty 0..1, or a range spread evenly over the courses, e.g. 0.5..1 "
                         "(default 0.5)")
    ev.add_argument("--course", action="append", default=[], metavar="NAME",
                    help="evaluate on these courses (cycled) instead of random ones (repeatable)")
    ev.add_argument("--json", action="store_true", help="print the report as JSON, with every run")
    ev.add_argument("--workers", type=int, default=1, metavar="N",
                    help="share the courses among N processes (default 1); the report is the same for any N")

    show = sub.add_parser("show", help="draw a course and a run to PNG")
    _course_arguments(show, seed_help="sensor noise and expert seed (default: N of --course random:N[:D], the run "
                                      "`sim eval` scored for that course; else 0)")
    show.add_argument("-o", "--output", required=True, metavar="PNG")
    show.add_argument("--policy", default=None,
                      help="policy plugin for every mode (default: --config's [policies], else expert)")
    show.add_argument("--option", action="append", default=[], metavar="KEY=VALUE", help="an option of --policy")
    show.add_argument("--no-run", action="store_true", help="draw the course only")


def _course_arguments(parser: argparse.ArgumentParser, seed_help: str = "sensor noise and expert seed (default 0)") -> None:
    parser.add_argument("--course", default="paper-demo",
                        help="shipped course name, a file (a path with / or ending in .toml), random:SEED[:DIFFICULTY], "
                             "teach:SEED[:DIFFICULTY] (a random course that holds every skill once: topples to "
                             "both sides, a stair, pushes both ways, ...), or random or teach: the course of that "
                             "kind of each run's seed (default paper-demo)")
    parser.add_argument("--seed", type=int, default=None, help=seed_help)
    parser.add_argument("--config", metavar="FILE", help="trackd config for rates, filters and the mission")


def run(args: argparse.Namespace) -> int:
    return {"record": _record, "eval": _eval, "show": _show}[args.sim_command](args)


def _parse_options(items: list[str]) -> dict[str, Any]:
    from trackd.errors import InputError, UsageError
    from trackd.inputfiles import decode_toml_bounded

    options: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise UsageError(f"--option {item!r}: expected KEY=VALUE")
        where = f"--option {key.strip()}"
        try:
            options[key.strip()] = decode_toml_bounded(f"v = {value}".encode(), where)["v"]
        except InputError as exc:
            if "nested deeper" in str(exc):
                raise
            options[key.strip()] = value  # a bare word: take it as a string
    return options


def _policy_options(policy: str, items: list[str], host: Any) -> dict[str, Any]:
    """--option values for ``policy``; a relative path among them is the command line's, so it
    resolves against the working directory, not against --config's folder."""
    from pathlib import Path

    from trackd.config.paths import resolve_options

    options = _parse_options(items)
    resolve_options([("policies", policy, "", options)], Path.cwd(), host)
    return options


def _load(args: argparse.Namespace) -> tuple[Any, Any]:
    from trackd.config import Config, load_config
    from trackd.plugins import get_host

    if args.config:
        first = load_config(args.config)
        host = get_host(first.plugins.allow, first.plugins.deny)
        return load_config(args.config, host), host
    return Config(), get_host()


#: ``--course`` names that stand for one generated course per run, on the run's seed.
PER_RUN = ("random", "teach")


def _course_for(name: str, seed: int, difficulty: float | None = None) -> Any:
    from trackd.sim.course_files import load_course

    if name in PER_RUN:
        return load_course(f"{name}:{seed}" + ("" if difficulty is None else f":{difficulty:g}"))
    return load_course(name)


def record_difficulties(text: str | None, course: str, runs: int) -> list[float | None]:
    """Each run's difficulty from ``--difficulty D`` or ``LO..HI`` (spread evenly over the runs,
    LO first, HI last); None where it was not given (the generator's default)."""
    from trackd.errors import UsageError
    from trackd.sim.generator import parse_difficulty, spread_difficulty

    if text is None:
        return [None] * runs
    if course not in PER_RUN:
        raise UsageError(f"--difficulty is for --course random or teach (one generated course per run); "
                         f"{course} has its own: drop --difficulty")
    difficulty = parse_difficulty("--difficulty", text)
    return [spread_difficulty(difficulty, i, runs) for i in range(runs)]


def _record(args: argparse.Namespace) -> int:
    from pathlib import Path

    from trackd.errors import InputError, UsageError
    from trackd.sim.record import record_corrections, record_demo
    from trackd.sim.session import sim_config

    if args.runs < 1:
        raise UsageError("--runs must be at least 1")
    if not 0.0 <= args.mistakes <= 1.0:
        raise UsageError("--mistakes must lie in 0..1")
    person = args.driver in PEOPLE
    if person and args.mistakes:
        raise UsageError(f"--mistakes is the demonstrator's; with --driver {args.driver} the mistakes are yours: "
                         "drop --mistakes")
    if args.correct and (args.driver == "expert" or args.mistakes):
        raise UsageError("--correct: the demonstrator (or you: --driver keyboard|ps4) corrects, without mistakes; "
                         "drop --driver expert/--mistakes")
    config, host = _load(args)
    if not args.config:
        from dataclasses import replace

        from trackd.sim.demonstrator import delivery_mission

        config = replace(config, mission=delivery_mission(tick_hz=config.tick.rate_hz))
    else:
        from trackd.sim.demonstrator import short_timer_warning

        warning = short_timer_warning(config)
        if warning:
            print(f"trackd sim record: warning: {warning}", file=sys.stderr)
    if args.correct and not any(slot.plugin not in ("idle", "expert") for slot in config.policies.values()):
        raise UsageError("--correct needs --config FILE whose [policies.*] are learned controllers (plugin = \"lstm\") "
                         "to correct")
    by_hand = _by_hand(args, config, host) if person else None
    failed, driven, takeovers, runs = 0, 0.0, 0, 0

    def settle(made: Any, line: str) -> None:
        """A demonstration that did not deliver is removed, unless --keep-failed."""
        nonlocal failed, driven
        if not made.result.success and not args.keep_failed:
            failed += 1
            made.path.unlink()
            line += "; removed (use --keep-failed to keep it)"
        else:
            driven += made.result.time_s
        print(line)

    out = Path(args.output)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{out}: cannot create the output folder: {exc.strerror}") from None
    difficulties = record_difficulties(args.difficulty, args.course, args.runs)
    for i in range(args.runs):
        seed = (args.seed or 0) + i
        course = _course_for(args.course, seed, difficulties[i])
        name = f"{'corrections' if args.correct else 'demo'}-{course.name}-s{seed}.tdlog"
        if by_hand is not None:
            made = by_hand(course, seed, out / name)
            if made is None:
                print(f"stopped before the start of seed {seed}: nothing recorded for it")
                break
            runs += 1
            result = made.result
            line = (f"{made.path}: {result.outcome} in {result.time_s:.1f} s, {result.ticks} ticks ({result.reason}); "
                    f"you drove {made.corrected_ticks} of them")
            if args.correct:
                takeovers += made.takeovers
                print(line + f", taking over {made.takeovers} time{'' if made.takeovers == 1 else 's'}")
            else:
                settle(made, line)
            if result.outcome == "stopped":
                break  # Ctrl-C: the driver is done for now
            continue
        runs += 1
        if args.correct:
            made = record_corrections(course, seed, config, out / name, host=host)
            takeovers += made.takeovers
            print(f"{made.path}: {made.result.outcome} in {made.result.time_s:.1f} s; the demonstrator took over "
                  f"{made.takeovers} times and drove {made.corrected_ticks} of {made.result.ticks} ticks")
            continue
        made = record_demo(course, seed, sim_config(config, teleop=""), out / name,
                           driver=args.driver, mistakes=args.mistakes, host=host)
        result = made.result
        line = f"{made.path}: {result.outcome} in {result.time_s:.1f} s, {result.ticks} ticks ({result.reason})"
        if made.mistake_spans:
            line += f"; {len(made.mistake_spans)} over-steers marked (cut them with `learn edit --cut-marks oversteer:ok`)"
        settle(made, line)
    if args.correct:
        print(f"{runs} correction runs, {takeovers} takeovers; train on them with `trackd learn correct`")
        return 0 if runs else 1
    kept = runs - failed
    print(f"{kept} of {runs} runs kept, {driven / 60:.1f} min of driving")
    if failed and not args.keep_failed:
        # The kept runs are good demonstrations: keep them, and record the missing ones on the
        # next seeds (the ones already tried would fail the same way: a run is a function of its seed).
        first = (args.seed or 0) + runs
        print(f"trackd sim record: {failed} run{'' if failed == 1 else 's'} did not deliver and "
              f"{'was' if failed == 1 else 'were'} not kept; for {'another' if failed == 1 else failed} in "
              f"{out}, run the same command with --seed {first} --runs {failed}", file=sys.stderr)
    # Status 1 only when nothing usable was recorded: some kept runs are a result, not a failure.
    return 0 if kept else 1


def _by_hand(args: argparse.Namespace, config: Any, host: Any) -> Any:
    """``record(course, seed, path)`` for a person at the sticks: checks first that the sticks
    are there (the keyboard reads a terminal), then the key map and a driving line on it."""
    from trackd.errors import UsageError
    from trackd.sim.record import record_by_hand

    options = dict(config.teleop.options) if config.teleop.source == args.driver else {}
    if args.driver == "keyboard" and not options.get("tty") and not _is_terminal(sys.stdin):
        raise UsageError("--driver keyboard reads the keys from the terminal, and standard input is not one: run it "
                         "in a terminal (or set [teleop.options] tty in --config)")
    tty = _is_terminal(sys.stdout)

    def say(line: str) -> None:
        print(("\r\x1b[2K" if tty else "") + line, flush=True)

    def record(course: Any, seed: int, path: Any) -> Any:
        return record_by_hand(course, seed, config, path, driver=args.driver, correct=args.correct,
                              teleop_options=options, host=host, say=say, screen=sys.stdout if tty else None)

    return record


def _is_terminal(stream: Any) -> bool:
    try:
        return os.isatty(stream.fileno())
    except (AttributeError, ValueError, OSError):
        return False


def _eval(args: argparse.Namespace) -> int:
    from trackd.errors import UsageError
    from trackd.sim.evaluate import EvalProgress, evaluate
    from trackd.sim.generator import DEFAULT_DIFFICULTY, parse_difficulty
    from trackd.sim.session import sim_config

    if args.courses < 1:
        raise UsageError("--courses must be at least 1")
    if args.workers < 1:
        raise UsageError(f"--workers must be at least 1, got {args.workers}")
    difficulty = DEFAULT_DIFFICULTY if args.difficulty is None else parse_difficulty("--difficulty", args.difficulty)
    config, host = _load(args)
    policy = args.policy or (None if args.config else "expert")
    if args.option and policy is None:
        raise UsageError("--option needs --policy")
    # The policies are what is judged: a teleop source in the config would drive instead.
    config = sim_config(config, teleop="")
    if policy is not None:
        config = sim_config(config, policy=policy, policy_options=_policy_options(policy, args.option, host))
    if not config.policies:
        raise UsageError(f"{args.config}: no [policies.*] to evaluate; add them or give --policy")
    # Progress on stderr: stdout holds the report (--json's stays parseable).
    progress = EvalProgress(args.courses, sys.stderr)
    try:
        report = evaluate(config, args.courses, args.seed, difficulty, args.course, host=host, progress=progress,
                          workers=args.workers)
    finally:
        progress.close()
    if args.json:
        print(json.dumps(report.to_dict(), indent=2))
    else:
        what = policy or ", ".join(f"{m}={s.plugin}" for m, s in config.policies.items())
        spread = f"{difficulty[0]:g}..{difficulty[1]:g}" if isinstance(difficulty, tuple) else f"{difficulty:g}"
        where = ", ".join(args.course) if args.course else f"random courses, difficulty {spread}"
        print(f"policy {what} on {args.courses} courses ({where}) from seed {args.seed}")
        print(report.render())
    return 0


def show_seed(course: str, seed: int | None) -> int:
    """The noise seed ``sim show`` drives with: ``--seed``, else the N of ``random:N[:D]``, which
    is the seed ``sim eval`` gave that course (``sim eval --seed N`` drives random:N with seed N)."""
    if seed is not None:
        return seed
    parts = course.split(":")
    if parts[0] in PER_RUN and len(parts) in (2, 3) and parts[1].strip().isdigit():
        return int(parts[1])
    return 0


def _show(args: argparse.Namespace) -> int:
    from trackd.errors import UsageError
    from trackd.sim.session import run_course, sim_config
    from trackd.sim.show import render

    args.seed = show_seed(args.course, args.seed)
    config, host = _load(args)
    course = _course_for(args.course, args.seed)
    result = None
    driver = ""
    if not args.no_run:
        # As `sim eval`: --config's policies drive (never its teleop source), else the expert.
        policy = args.policy or (None if args.config else "expert")
        config = sim_config(config, teleop="")
        if policy is not None:
            config = sim_config(config, policy=policy, policy_options=_policy_options(policy, args.option, host))
        if not config.policies:
            raise UsageError(f"{args.config}: no [policies.*] to drive the shown run; add them or give --policy")
        driver = policy or ", ".join(f"{m}={s.plugin}" for m, s in config.policies.items())
        result = run_course(course, args.seed, config, trace=True, host=host)
    title = None if result is None else f"{course.name}: driven by {driver}: {result.outcome} in {result.time_s:.1f} s"
    path = render(course, result, args.output, title=title)
    print(f"{path}" + ("" if result is None else f": driven by {driver}: {result.outcome} in {result.time_s:.1f} s"))
    return 0
