"""The ``trackctl`` command: status and overrides of a running daemon."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from trackd import __version__


def build_parser() -> argparse.ArgumentParser:
    from trackd.plugins import get_host

    parser = argparse.ArgumentParser(prog="trackctl", description="Status and overrides of the running trackd.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument("--log-level", default=None, help=argparse.SUPPRESS)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for command in get_host().commands("trackctl"):
        p = sub.add_parser(command.name, help=command.help, description=command.help)
        command.add_arguments(p)
        p.set_defaults(_run=command.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    from trackd.cli import run_cli

    return run_cli("trackctl", build_parser, argv)


if __name__ == "__main__":
    sys.exit(main())
