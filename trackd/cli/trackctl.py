"""The ``trackctl`` command: status and overrides of a running daemon.

Exit statuses: 0 done, 1 refused (the reason is printed), 2 usage, 3 daemon unreachable.
The socket is ``--socket``, else ``$TRACKD_SOCKET``, else ``--config FILE``'s ``[control] socket``,
else ``/run/trackd/ctl.sock``. Plugins add subcommands through ``trackd_register_commands``.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

from trackd import __version__
from trackd.cli import add_completion_command, add_plugin_commands, run_cli
from trackd.core.operator_modes import OPERATOR_MODES
from trackd.ctl.protocol import MAX_OVERRIDE_S
from trackd.plugins import get_host, get_host_for_argv

if TYPE_CHECKING:
    from trackd.ctl.client import ControlClient

MOVES = {"forward": 1, "stop": 0, "back": -1}
STEERS = {"left": -1, "none": 0, "right": 1}


def _positive_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0 < value <= MAX_OVERRIDE_S:
        raise argparse.ArgumentTypeError(f"must be in (0, {MAX_OVERRIDE_S:g}] seconds")
    return value


def _connection_options(parser: argparse.ArgumentParser, *, defaults: bool) -> None:
    # Accepted before or after the subcommand; a subcommand's copy only wins when given.
    kw = {} if defaults else {"default": argparse.SUPPRESS}
    parser.add_argument("--socket", metavar="PATH", help="the daemon's control socket", **({"default": None} | kw))
    parser.add_argument("--config", metavar="FILE", help="take the socket from this config's [control] socket", **({"default": None} | kw))
    parser.add_argument("--timeout", type=_positive_seconds, metavar="S", help="seconds to wait for the daemon (default 3)", **({"default": 3.0} | kw))


def _client(args: argparse.Namespace) -> ControlClient:
    from trackd.ctl.client import ControlClient, resolve_socket

    return ControlClient(resolve_socket(args.socket, args.config), timeout_s=args.timeout)


def _describer() -> Callable[[int], str] | None:
    try:
        return get_host().primitives().describe
    except Exception:  # a broken plugin must not stop the operator from reading the status
        return None


def _request(args: argparse.Namespace, cmd: str, payload: dict[str, Any] | None = None) -> dict[str, Any]:
    with _client(args) as client:
        return client.request(cmd, payload)


# ---------------------------------------------------------------------------------------------
# Subcommands


def cmd_status(args: argparse.Namespace) -> int:
    status = _request(args, "status")
    if args.json:
        json.dump(status, sys.stdout, indent=2, sort_keys=True)
        sys.stdout.write("\n")
        return 0
    from trackd.ctl.render import render_status

    print("\n".join(render_status(status, _describer())))
    return 0


def cmd_watch(args: argparse.Namespace) -> int:
    from trackd.ctl.watch import watch

    with _client(args) as client:
        return watch(client, _describer(), interval_s=args.interval)


def cmd_override(args: argparse.Namespace) -> int:
    from trackd.model.actions import action_id
    table = get_host().primitives()
    arm = table.index(args.arm) if args.arm else 0  # UnknownNameError lists the known ones (exit 2)
    ident = action_id(arm, STEERS[args.steer], MOVES[args.move])
    _request(args, "override", {"action_id": ident, "seconds": args.seconds})
    print(f"override {table.describe(ident)} for {args.seconds:g} s")
    return 0


def cmd_estop(args: argparse.Namespace) -> int:
    from trackd.ctl.client import resolve_estop_socket, resolve_socket
    from trackd.ctl.estop_client import send_estop
    from trackd.ctl.protocol import clean_reason

    # Never refused for its reason: a long or odd one is shortened and cleaned up here.
    reason = clean_reason(" ".join(args.reason))
    path = resolve_socket(args.socket, args.config)
    send_estop(path, reason, timeout_s=args.timeout, estop_socket=resolve_estop_socket(path, args.config))
    print(f"e-stop latched ({reason}); clear it with: trackctl resume")
    return 0


def cmd_resume(args: argparse.Namespace) -> int:
    result = _request(args, "resume")
    print(result.get("message") or "resumed")
    return 0


def cmd_mode(args: argparse.Namespace) -> int:
    _request(args, "mode", {"name": args.name})
    print(f"mode {args.name}")
    return 0


def cmd_mark(args: argparse.Namespace) -> int:
    label = " ".join(args.label)
    if not label.strip() or len(label) > 200 or not label.isprintable():
        from trackd.errors import UsageError

        raise UsageError("a mark label is 1 to 200 printable characters")
    _request(args, "mark", {"label": label})
    print(f"marked {label!r}")
    return 0


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """``argv`` is read for ``--config`` first, so a plugin the config denies is never imported."""
    parser = argparse.ArgumentParser(
        prog="trackctl",
        description="Status and overrides of the running trackd.",
        epilog="Exit status: 0 done, 1 refused, 2 usage, 3 daemon unreachable.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument("--log-level", default=None, help=argparse.SUPPRESS)
    _connection_options(parser, defaults=True)
    common = argparse.ArgumentParser(add_help=False)
    _connection_options(common, defaults=False)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    def add(name: str, run: Callable[[argparse.Namespace], int], help: str) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help, description=help, parents=[common])
        p.set_defaults(_run=run)
        return p

    p = add("status", cmd_status, "mode, health, link, tasks, last actions, policy latency, log, uptime")
    p.add_argument("--json", action="store_true", help="print the daemon's status as JSON")
    p = add("watch", cmd_watch, "the status, live and full-screen (q or Ctrl-C quits)")
    p.add_argument("--interval", type=_positive_seconds, default=0.25, metavar="S", help="seconds between refreshes (default 0.25)")
    p = add("override", cmd_override, "drive with one action for a while (below e-stop and teleop, above the policy)")
    p.add_argument("--move", choices=list(MOVES), default="stop", help="u_m (default stop)")
    p.add_argument("--steer", choices=list(STEERS), default="none", help="u_s (default none)")
    p.add_argument("--arm", metavar="NAME", default=None, help="arm primitive by name (default: the first, middle)")
    p.add_argument("--for", dest="seconds", type=_positive_seconds, required=True, metavar="SECONDS", help="how long it lasts")
    p = add("estop", cmd_estop, "stop the motors now and latch until trackctl resume (retried until --timeout)")
    p.add_argument("reason", nargs="*", help="why (goes in the log)")
    add("resume", cmd_resume, "clear a latched e-stop")
    p = add("mode", cmd_mode, "auto: the policy drives; teleop: only the operator; hold: stand still")
    p.add_argument("name", choices=OPERATOR_MODES)
    p = add("mark", cmd_mark, "put a labelled event in the run's log (to find demo spans later)")
    p.add_argument("label", nargs="+")

    add_plugin_commands(sub, get_host_for_argv(argv).commands("trackctl"), argv)
    add_completion_command(parser, sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    return run_cli("trackctl", build_parser, argv)


if __name__ == "__main__":
    sys.exit(main())
