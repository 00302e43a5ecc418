"""``trackd log``: inspect, check, export and plot frame logs (docs/log-format.md).

The readers, exporters and views themselves live in trackd.log; this module is the command.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from trackd.errors import UsageError
from trackd.log.summary import skip_summary
from trackd.model.records import RECORD_TYPES

COMMAND = "log"
HELP = "inspect, verify, export and plot frame logs"

EXPORT_FORMATS = ("npz", "mcap", "lerobot")

if TYPE_CHECKING:
    from trackd.log.reader import LogReader


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="log_command", metavar="ACTION", required=True)
    info = sub.add_parser("info", help="duration, records per type, marks, idle spans (where a demo may be cut), outcome, gaps and skipped bytes of each FILE")
    info.add_argument("files", nargs="+", metavar="FILE")
    info.add_argument("--json", action="store_true", help="one JSON object per file")

    cat = sub.add_parser("cat", help="records as JSON lines (NaN as null), in file order")
    cat.add_argument("files", nargs="+", metavar="FILE", help="one run's files, in order")
    cat.add_argument("--type", action="append", default=[], metavar="TYPE",
                     help=f"only these types ({', '.join(RECORD_TYPES)}); repeat or comma-separate")
    cat.add_argument("--since", type=float, default=None, metavar="S", help="seconds after the first record")
    cat.add_argument("--until", type=float, default=None, metavar="S", help="seconds after the first record")
    cat.add_argument("--header", action="store_true", help="print the header first, as one JSON line")
    cat.add_argument("--offsets", action="store_true", help="add each record's byte offset as \"_offset\"")

    verify = sub.add_parser("verify", help="exit 1 if any FILE has bytes that could not be read")
    verify.add_argument("files", nargs="+", metavar="FILE")

    export = sub.add_parser("export", help="arrays for analysis (.npz), MCAP for Foxglove and PlotJuggler, or a "
                                           "LeRobot dataset (see docs/log-format.md, docs/lerobot.md)")
    export.add_argument("files", nargs="+", metavar="FILE",
                        help="one run's files, in order (lerobot: several runs, each an episode)")
    export.add_argument("-o", "--output", required=True, metavar="OUT", help="OUT.npz, OUT.mcap or a new directory")
    export.add_argument("--format", choices=EXPORT_FORMATS, default=None,
                        help="npz: column arrays; mcap: one JSON channel per record type; lerobot: a LeRobotDataset "
                             "(v3.0) directory (default: by OUT's suffix, else npz)")

    plot = sub.add_parser("plot", help="yaw, pitch, roll, distance with action shading; proposed vs applied")
    plot.add_argument("files", nargs="+", metavar="FILE", help="one run's files, in order")
    plot.add_argument("-o", "--output", required=True, metavar="OUT.png")
    plot.add_argument("--title", default=None)

    view = sub.add_parser("view", help="one self-contained HTML page of runs: outcome, marks, idle spans; scrub "
                                       "through a run's signals, actions and (simulated) path; where a cut is allowed")
    view.add_argument("files", nargs="+", metavar="RUN", help="log files, one run each")
    view.add_argument("-o", "--output", default="view.html", metavar="OUT.html", help="default view.html")
    view.add_argument("--open", action="store_true", help="open the page in the default browser")


def run(args: argparse.Namespace) -> int:
    return {"info": run_info, "cat": run_cat, "verify": run_verify, "export": run_export, "plot": run_plot,
            "view": run_view}[args.log_command](args)


def run_info(args: argparse.Namespace) -> int:
    from trackd.log.summary import format_summary, summarise

    for i, path in enumerate(args.files):
        summary = summarise(path)
        if args.json:
            print(json.dumps(summary.to_dict(), sort_keys=True))
        else:
            print(("\n" if i else "") + format_summary(summary))
    return 0


def _types(requested: list[str]) -> set[str] | None:
    names = {n.strip() for item in requested for n in item.split(",") if n.strip()}
    unknown = names - set(RECORD_TYPES)
    if unknown:
        raise UsageError(f"--type {', '.join(sorted(unknown))}: unknown record type; known: {', '.join(RECORD_TYPES)}")
    return names or None


def _report_skips(verb: str) -> Callable[[LogReader], None]:
    """A one-line account on stderr of what a file's reader skipped, for tools that go on without it."""
    def report(reader: LogReader) -> None:
        line = skip_summary(reader)
        if line:
            print(f"trackd log {verb}: {reader.path}: {line}", file=sys.stderr)
    return report


def run_cat(args: argparse.Namespace) -> int:
    from trackd.log.format import json_safe
    from trackd.log.reader import LogReader

    types = _types(args.type)
    if args.since is not None and args.until is not None and args.until < args.since:
        raise UsageError(f"--until {args.until:g} is before --since {args.since:g}")
    out = sys.stdout
    origin: float | None = None
    for i, path in enumerate(args.files):
        reader = LogReader(path)
        if args.header and i == 0:
            out.write(json.dumps({"type": "header", **json_safe(reader.header)}) + "\n")
        for offset, record in reader.entries():
            if origin is None:
                origin = record.t
            rel = record.t - origin
            if (args.since is not None and rel < args.since) or (args.until is not None and rel > args.until):
                continue
            if types is not None and record.TYPE not in types:
                continue
            line = {"type": record.TYPE, **json_safe(record.to_dict())}
            if args.offsets:
                line["_offset"] = offset
                if len(args.files) > 1:
                    line["_file"] = str(path)
            out.write(json.dumps(line, ensure_ascii=False) + "\n")
        for skip in reader.skipped:
            print(f"trackd log cat: {path}: skipped {skip}", file=sys.stderr)
    return 0


def run_verify(args: argparse.Namespace) -> int:
    from trackd.log.reader import LogReader

    damaged = 0
    for path in args.files:
        reader = LogReader(path)
        records = sum(1 for _ in reader)
        if reader.skipped or reader.header_problems:
            damaged += 1
            bad = f", {len(reader.bad_records)} of them bad records" if reader.bad_records else ""
            print(f"{path}: DAMAGED: {records} records read, {reader.skipped_bytes} bytes skipped in "
                  f"{len(reader.skipped)} ranges{bad}")
            for skip in reader.skipped:
                print(f"  {skip}")
            for problem in reader.header_problems:
                print(f"  {problem}")
        else:
            unknown = reader.unknown_records
            note = f"; {unknown} records of types this version does not know, not checked" if unknown else ""
            print(f"{path}: ok: {records} records, {reader.size} bytes{note}")
    return 1 if damaged else 0


def run_export(args: argparse.Namespace) -> int:
    from trackd.log.export import export_npz

    out = Path(args.output)
    fmt = args.format or ("mcap" if out.suffix.lower() == ".mcap" else "npz")
    if fmt == "lerobot":
        from trackd.log.lerobot_export import export_lerobot

        done = export_lerobot(args.files, out, report=_report_skips("export"))
        for note in done.notes:
            print(f"trackd log export: {note}", file=sys.stderr)
        print(f"{out}: LeRobot dataset, {done.episodes} episodes, {done.frames} frames; tasks {', '.join(done.tasks)}")
        return 0
    if fmt == "mcap":
        from trackd.log.mcap_export import export_mcap, topic

        counts = export_mcap(args.files, out, report=_report_skips("export"))
        print(f"{out}: {sum(counts.values())} messages; " + ", ".join(f"{topic(k)} {n}" for k, n in counts.items()))
        return 0
    arrays = export_npz(args.files, out, report=_report_skips("export"))
    counts = {k.removesuffix("_t"): len(v) for k, v in arrays.items() if k.endswith("_t") and k.count("_") == 1}
    print(f"{out}: {len(arrays)} arrays; " + ", ".join(f"{k} {n}" for k, n in counts.items()))
    return 0


def run_plot(args: argparse.Namespace) -> int:
    from trackd.log.plot import plot_run

    drawn = plot_run(args.files, args.output, title=args.title, report=_report_skips("plot"))
    print(f"{args.output}: {drawn['ticks']} ticks, {drawn['imu']} IMU and {drawn['sonar']} sonar samples, "
          f"{drawn['differ']} ticks where applied differs from proposed")
    return 0


def run_view(args: argparse.Namespace) -> int:
    from trackd.log.view import write_view

    out = Path(args.output)
    data = write_view(args.files, out, report=_report_skips("view"))
    paths = sum(1 for r in data["runs"] if r["path_xy"])
    print(f"{out}: {len(data['runs'])} runs ({paths} with the robot's path), {out.stat().st_size} bytes; "
          f"open it in a browser (file://{out.resolve()})")
    if args.open:
        import webbrowser

        if not webbrowser.open(out.resolve().as_uri()):
            print(f"trackd log view: no browser to open here; open {out.resolve()} yourself", file=sys.stderr)
    return 0
