"""``trackd sim record|eval|show``: demonstrations, evaluations and pictures on the simulator.

All three run lockstep: the daemon's controller on virtual time, no pseudo-terminal, no sleeping.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

COMMAND = "sim"
HELP = "simulator: record expert demonstrations, evaluate a policy over courses, draw a run"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="sim_command", metavar="ACTION", required=True)

    record = sub.add_parser("record", help="record scripted-expert demonstrations as frame logs",
                            description="Drive COURSE with the scripted expert as teleoperator and write "
                                        "each run as a frame log (the applied action's source is teleop).")
    _course_arguments(record)
    record.add_argument("-o", "--output", required=True, metavar="DIR", help="folder for the .tdlog files")
    record.add_argument("--runs", type=int, default=1, help="how many demonstrations (seeds SEED, SEED+1, ...)")
    record.add_argument("--mistakes", type=float, default=0.0, metavar="P",
                        help="probability of a human mistake per decision (over-steer, late reaction)")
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
    ev.add_argument("--difficulty", type=float, default=None, help="random courses' difficulty 0..1 (default 0.5)")
    ev.add_argument("--course", action="append", default=[], metavar="NAME",
                    help="evaluate on these courses (cycled) instead of random ones (repeatable)")
    ev.add_argument("--json", action="store_true", help="print the report as JSON, with every run")

    show = sub.add_parser("show", help="draw a course and a run to PNG")
    _course_arguments(show)
    show.add_argument("-o", "--output", required=True, metavar="PNG")
    show.add_argument("--policy", default=None,
                      help="policy plugin for every mode (default: --config's [policies], else expert)")
    show.add_argument("--option", action="append", default=[], metavar="KEY=VALUE", help="an option of --policy")
    show.add_argument("--no-run", action="store_true", help="draw the course only")


def _course_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--course", default="paper-demo",
                        help="shipped course name, a file (a path with / or ending in .toml), or random:SEED[:DIFFICULTY] (default paper-demo)")
    parser.add_argument("--seed", type=int, default=0, help="sensor noise and expert seed (default 0)")
    parser.add_argument("--config", metavar="FILE", help="trackd config for rates, filters and the mission")


def run(args: argparse.Namespace) -> int:
    return {"record": _record, "eval": _eval, "show": _show}[args.sim_command](args)


def _parse_options(items: list[str]) -> dict[str, Any]:
    from trackd.errors import UsageError

    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover
        import tomli as tomllib
    options: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise UsageError(f"--option {item!r}: expected KEY=VALUE")
        try:
            options[key.strip()] = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            options[key.strip()] = value  # a bare word: take it as a string
    return options


def _load(args: argparse.Namespace) -> tuple[Any, Any]:
    from trackd.config import Config, load_config
    from trackd.plugins import get_host

    if args.config:
        first = load_config(args.config)
        host = get_host(first.plugins.allow, first.plugins.deny)
        return load_config(args.config, host), host
    return Config(), get_host()


def _record(args: argparse.Namespace) -> int:
    from pathlib import Path

    from trackd.errors import InputError, UsageError
    from trackd.log.header import make_header
    from trackd.log.writer import LogWriter
    from trackd.sim import build_world
    from trackd.sim.course_files import load_course
    from trackd.sim.session import run_course, sim_config

    if args.runs < 1:
        raise UsageError("--runs must be at least 1")
    if not 0.0 <= args.mistakes <= 1.0:
        raise UsageError("--mistakes must lie in 0..1")
    config, host = _load(args)
    course = load_course(args.course)
    out = Path(args.output)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{out}: cannot create the output folder: {exc.strerror}") from None
    failed = 0
    for i in range(args.runs):
        seed = args.seed + i
        run_config = sim_config(config, teleop="expert", teleop_options={"seed": seed, "mistakes": args.mistakes})
        path = out / f"demo-{course.name}-s{seed}.tdlog"
        header = make_header(run_config, course=course.to_dict(), seed=seed, recorder="trackd sim record",
                             expert={"seed": seed, "mistakes": args.mistakes})
        world = build_world(course, seed, primitives=host.primitives())
        with LogWriter(path, header) as writer:
            result = run_course(course, seed, run_config, emit=writer.write, host=host, world=world)
        line = f"{path}: {result.outcome} in {result.time_s:.1f} s, {result.ticks} ticks ({result.reason})"
        if not result.success:
            failed += 1
            if not args.keep_failed:
                path.unlink()
                line += "; removed (use --keep-failed to keep it)"
        print(line)
    return 1 if failed else 0


def _eval(args: argparse.Namespace) -> int:
    from trackd.errors import UsageError
    from trackd.sim.evaluate import evaluate
    from trackd.sim.generator import DEFAULT_DIFFICULTY
    from trackd.sim.session import sim_config

    if args.courses < 1:
        raise UsageError("--courses must be at least 1")
    difficulty = DEFAULT_DIFFICULTY if args.difficulty is None else args.difficulty
    if not 0.0 <= difficulty <= 1.0:
        raise UsageError("--difficulty must lie in 0..1")
    config, host = _load(args)
    policy = args.policy or (None if args.config else "expert")
    if args.option and policy is None:
        raise UsageError("--option needs --policy")
    # The policies are what is judged: a teleop source in the config would drive instead.
    config = sim_config(config, teleop="")
    if policy is not None:
        config = sim_config(config, policy=policy, policy_options=_parse_options(args.option))
    if not config.policies:
        raise UsageError(f"{args.config}: no [policies.*] to evaluate; add them or give --policy")
    report = evaluate(config, args.courses, args.seed, difficulty, args.course, host=host)
    if args.json:
        print(json.dumps(report.to_dict(), indent=2))
    else:
        what = policy or ", ".join(f"{m}={s.plugin}" for m, s in config.policies.items())
        where = ", ".join(args.course) if args.course else f"random courses, difficulty {difficulty:g}"
        print(f"policy {what} on {args.courses} courses ({where}) from seed {args.seed}")
        print(report.render())
    return 0


def _show(args: argparse.Namespace) -> int:
    from trackd.sim.course_files import load_course
    from trackd.sim.session import run_course, sim_config
    from trackd.sim.show import render

    from trackd.errors import UsageError

    config, host = _load(args)
    course = load_course(args.course)
    result = None
    driver = ""
    if not args.no_run:
        # As `sim eval`: --config's policies drive (never its teleop source), else the expert.
        policy = args.policy or (None if args.config else "expert")
        config = sim_config(config, teleop="")
        if policy is not None:
            config = sim_config(config, policy=policy, policy_options=_parse_options(args.option))
        if not config.policies:
            raise UsageError(f"{args.config}: no [policies.*] to drive the shown run; add them or give --policy")
        driver = policy or ", ".join(f"{m}={s.plugin}" for m, s in config.policies.items())
        result = run_course(course, args.seed, config, trace=True, host=host)
    path = render(course, result, args.output)
    print(f"{path}" + ("" if result is None else f": driven by {driver}: {result.outcome} in {result.time_s:.1f} s"))
    return 0
