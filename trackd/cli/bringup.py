"""``trackd bringup``: take a builder through their own robot, step by step (trackd/bringup/)."""

from __future__ import annotations

import argparse

COMMAND = "bringup"
HELP = ("check a newly built robot step by step: the link, the firmware, the rates, the IMU's signs, the sonar, "
        "each track and arm pose on a stand, the dead-man and the e-stop; writes the results as TOML "
        "(docs/robot-setup.md)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from trackd.bringup.command import add_arguments as bringup_arguments

    bringup_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from trackd.bringup.command import run as bringup

    return bringup(args)
