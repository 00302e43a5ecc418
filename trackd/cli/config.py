"""``trackd config check FILE``: validate a config and print the effective settings."""

from __future__ import annotations

import argparse
import json

from trackd.config import check_ready, load_config
from trackd.errors import ConfigErrors
from trackd.plugins import get_host

COMMAND = "config"
HELP = "check a config file and print the effective settings"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="config_command", metavar="ACTION", required=True)
    check = sub.add_parser(
        "check",
        help="validate FILE as `trackd run` would: syntax, types, ranges, plugin names and options, "
        "the files it names (each model loaded against the running primitive table: features, actions, "
        "window, mode), the daemon's directories and socket paths",
        description="Validate FILE as `trackd run` would and print the effective settings. Every relative "
        "path in a config (models, course files, directories, sockets) resolves against FILE's folder, "
        "never the current directory; the effective settings show each path resolved.",
    )
    check.add_argument("file")
    check.add_argument("--json", action="store_true", help="print the effective config as JSON")


def run(args: argparse.Namespace) -> int:
    try:  # [plugins] decides which plugins load; then everything is checked and reported at once
        first = load_config(args.file)
        host = get_host(first.plugins.allow, first.plugins.deny)
    except ConfigErrors:
        host = get_host()
    config = load_config(args.file, host)
    notes = check_ready(config, host)
    data = config.to_dict()
    if args.json:
        print(json.dumps(data, indent=2, sort_keys=True))
    else:
        print(f"# {args.file}: ok")
        for note in notes:
            print(f"# note: {note}")
        from trackd.config import Config
        from trackd.config.settings import octal_keys

        print(to_toml(data, octal=octal_keys(Config)).rstrip())
    return 0


def to_toml(data: dict, prefix: str = "", *, octal: frozenset[str] | set[str] = frozenset()) -> str:
    """The effective config in TOML's own syntax (scalars first, then sub-tables); the dotted keys
    in ``octal`` (file modes) in base 8, as TOML writes them (``mode = 0o660``)."""
    scalars = {k: v for k, v in data.items() if not isinstance(v, dict)}
    tables = {k: v for k, v in data.items() if isinstance(v, dict)}
    out = []
    if prefix and (scalars or not tables):
        out.append(f"\n[{prefix}]")
    for key, value in scalars.items():
        dotted = f"{prefix}.{key}" if prefix else key
        if value is None:
            out.append(f"# {key} unset")  # TOML has no null: an unset optional setting is a comment
        elif dotted in octal and isinstance(value, int) and not isinstance(value, bool):
            out.append(f"{key} = {value:#o}")
        else:
            out.append(f"{key} = {_toml_value(value)}")
    for key, value in tables.items():
        out.append(to_toml(value, f"{prefix}.{key}" if prefix else key, octal=octal))
    return "\n".join(out)


def _toml_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return json.dumps(value)
