"""``trackd plugins``: what is loaded, from which distribution, implementing which hooks."""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict

from trackd.plugins import get_host

COMMAND = "plugins"
HELP = "list the installed plugins: distributions, hooks and what each declares (their code is not imported)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print JSON")


def run(args: argparse.Namespace) -> int:
    host = get_host()
    infos = host.describe()
    table = host.primitives()
    if args.json:
        print(json.dumps({
            "plugins": [asdict(i) for i in infos],
            "arm_primitives": table.names,
            "action_classes": table.num_classes,
        }, indent=2))
        return 0
    width = max((len(i.name) for i in infos), default=4)
    dists = [f"{i.distribution} {i.version}" if i.distribution else "(registered in code)" for i in infos]
    dist_width = max((len(d) for d in dists), default=20)
    for info, dist in zip(infos, dists):
        hooks = ", ".join(h.removeprefix("trackd_") for h in info.hooks)
        offers = f"  ({', '.join(info.implementations)})" if info.implementations else ""
        print(f"{info.name:<{width}}  {dist:<{dist_width}}  {hooks}{offers}")
    print(f"arm primitives: {', '.join(table.names)} -> {table.num_classes} action classes")
    return 0
