"""The ``trackd`` command.

Each subcommand is a module in this package defining ``COMMAND``, ``HELP``,
``add_arguments(parser)`` and ``run(args) -> int``; plugins add more through
``trackd_register_commands``. Modules keep their heavy imports inside ``run`` so that
``trackd --help`` stays fast and never imports torch.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Callable, Sequence
from types import ModuleType
from typing import Any

from trackd import __version__
from trackd.config import LOG_LEVELS
from trackd.errors import TrackdError
from trackd.logsetup import configure_logging
from trackd.plugins import get_host_for_argv

#: Modules of the optional extras -> the extra that installs them. The robot's install has none of
#: them; a command that needs one says which extra to install instead of a traceback.
OPTIONAL_MODULES = {"torch": "learn", "matplotlib": "plot", "mcap": "mcap", "pyarrow": "lerobot", "evdev": "ps4", "scipy": "test"}


def builtin_command_modules() -> list[ModuleType]:
    modules = []
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda i: i.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        if hasattr(module, "COMMAND"):
            modules.append(module)
    return modules


def build_parser(argv: Sequence[str] | None = None, prog: str = "trackd") -> argparse.ArgumentParser:
    """``argv`` is read for ``--config`` first, so a plugin the config denies is never imported."""
    parser = argparse.ArgumentParser(
        prog=prog,
        description="Learning-from-demonstration autonomy for a small tracked robot.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument("--log-level", choices=LOG_LEVELS, default=None, help="overrides [daemon] log_level")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for module in builtin_command_modules():
        p = sub.add_parser(module.COMMAND, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    add_plugin_commands(sub, get_host_for_argv(argv).commands("trackd"), argv)
    add_completion_command(parser, sub)
    return parser


def add_plugin_commands(sub: Any, commands: Sequence[Any], argv: Sequence[str] | None) -> None:
    """A plugin's subcommands. A declared one (``CommandDeclaration``) gets its options, and its
    module is imported, only when ``argv`` may invoke it or asks for a completion script; every
    other command is listed by name and help, so ``trackd run`` imports no plugin's command."""
    words = set(sys.argv[1:] if argv is None else argv)
    for command in commands:
        p = sub.add_parser(command.name, help=command.help, description=command.help)
        p.set_defaults(_run=command.run)
        if getattr(command.add_arguments, "lazy", False) and command.name not in words and "completion" not in words:
            continue
        command.add_arguments(p)


#: Arguments named like these complete as paths (shtab's FILE / DIRECTORY completers).
_FILE_WORDS = ("FILE", "RUN", "OUT", "PNG", "PATH", "LOG", "REPORT", "POLICY", "CONFIG", ".")
_DIR_WORDS = ("DIR",)


def add_completion_command(parser: argparse.ArgumentParser, sub: Any) -> None:
    """``PROG completion bash|zsh``: print a shell completion script of ``parser`` (shtab), with
    its subcommands, options and choices, and paths where an argument names a file or folder."""
    help = "print a bash or zsh completion script (see README: Shell completion)"
    p = sub.add_parser("completion", help=help, description=help)
    p.add_argument("shell", choices=("bash", "zsh"))

    def run(args: argparse.Namespace) -> int:
        import shtab

        _mark_paths(parser, shtab)
        print(shtab.complete(parser, shell=args.shell), end="")
        return 0

    p.set_defaults(_run=run)


def _mark_paths(parser: argparse.ArgumentParser, shtab: Any) -> None:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in set(action.choices.values()):
                _mark_paths(child, shtab)
            continue
        words = " ".join(str(w) for w in (action.metavar, action.dest) if w).upper()
        if action.choices is None and action.nargs != 0 and hasattr(action, "complete") is False:
            if any(w in words for w in _DIR_WORDS):
                action.complete = shtab.DIRECTORY  # type: ignore[attr-defined]
            elif any(w in words for w in _FILE_WORDS) or action.dest in ("files", "output", "out", "socket"):
                action.complete = shtab.FILE  # type: ignore[attr-defined]


def run_cli(
    prog: str, make_parser: Callable[[Sequence[str] | None], argparse.ArgumentParser], argv: Sequence[str] | None
) -> int:
    """Parse and run; a :class:`TrackdError` becomes its one-line message and its exit status."""
    try:
        parser = make_parser(argv)
        args = parser.parse_args(argv)
        configure_logging(args.log_level or "warning")
        return int(args._run(args) or 0)
    except TrackdError as exc:
        for line in str(exc).splitlines() or [type(exc).__name__]:
            print(f"{prog}: error: {line}", file=sys.stderr)
        return exc.exit_code
    except ModuleNotFoundError as exc:
        package = (exc.name or "").split(".")[0]
        extra = OPTIONAL_MODULES.get(package)
        if extra is None:
            raise
        print(
            f"{prog}: error: this command needs {package}, which this install lacks: "
            f"pip install 'trackd[{extra}]'",
            file=sys.stderr,
        )
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return 0


def main(argv: Sequence[str] | None = None) -> int:
    return run_cli("trackd", build_parser, argv)


if __name__ == "__main__":
    sys.exit(main())
