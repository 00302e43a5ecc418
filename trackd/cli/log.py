"""``trackd log``: inspect, check, export and plot frame logs (implementation in trackd.log.cli)."""

from __future__ import annotations

import argparse

COMMAND = "log"
HELP = "inspect, verify, export and plot frame logs"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from trackd.log.cli import add_arguments as add

    add(parser)


def run(args: argparse.Namespace) -> int:
    from trackd.log.cli import run as run_log

    return run_log(args)
