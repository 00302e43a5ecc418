"""What starting a command costs in imports: ``trackd run --help`` and ``trackctl status``
against ``python -c pass``.

    .venv/bin/python bench/bench_imports.py [--tree DIR] [--repeats 9]

Each command runs ``--repeats`` times in a fresh interpreter (this one); the wall time of each run
is taken and the median printed, with its ratio to the median of ``python -c pass`` measured in
the same run. ``--tree DIR`` runs the commands on another checkout — its ``trackd`` package, its
``plugins/`` as ``trackd_plugins`` and the entry points of its ``pyproject.toml``, put before the
installed ones on the path — so a worktree of an older commit is measured beside this one:
``git worktree add /tmp/before <commit>``. The commands read
the robot's config (etc/trackd.toml) where they take one; ``trackctl status`` finds no daemon on
a socket that does not exist and exits 3, which costs what the operator's first try costs.
Each row also gives how many modules the command imported and whether a simulator module
(``trackd.sim``) was among them.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ROBOT = str(ROOT / "etc" / "trackd.toml")
NO_DAEMON = os.path.join(tempfile.gettempdir(), "no-such-trackd", "ctl.sock")

#: name -> (program's main, its arguments)
COMMANDS = {
    "trackd run --help": ("trackd.cli", ["run", "--help"]),
    "trackd run --help --config etc/trackd.toml": ("trackd.cli", ["run", "--help", "--config", ROBOT]),
    "trackctl status --config etc/trackd.toml": ("trackctl", ["--config", ROBOT, "--socket", NO_DAEMON, "status"]),
}

#: Run as ``python -c``: the command; at exit, the modules it loaded, as JSON into ``out``.
PROBE = """
import sys, json, atexit
def _report():
    names = sorted(sys.modules)
    with open({out!r}, "w") as f:
        json.dump(names, f)
atexit.register(_report)
module = {module!r}
if module == "trackctl":
    from trackd.ctl.cli import main
else:
    from trackd.cli import main
try:
    sys.exit(main({args!r}))
except SystemExit:
    raise
"""


def run_once(argv: list[str], cwd: str | None) -> float:
    start = time.perf_counter()
    subprocess.run(argv, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=False)
    return time.perf_counter() - start


def command_argv(module: str, args: list[str], out: str) -> list[str]:
    return [sys.executable, "-c", PROBE.format(out=out, module=module, args=args)]


def tree_path(tree: Path, shim: Path) -> str:
    """A folder that makes ``tree`` what is installed: its plugins and its entry points."""
    project = tomllib.loads((tree / "pyproject.toml").read_text())["project"]
    (shim / "trackd_plugins").symlink_to(tree / "plugins")
    info = shim / f"trackd-{project['version']}.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: trackd\nVersion: {project['version']}\n")
    groups = dict(project.get("entry-points", {}))
    groups["console_scripts"] = project.get("scripts", {})
    (info / "entry_points.txt").write_text("".join(
        f"[{group}]\n" + "".join(f"{name} = {value}\n" for name, value in eps.items()) + "\n"
        for group, eps in groups.items()))
    return str(shim)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tree", default=None, help="a checkout whose trackd package is measured (default: this one)")
    parser.add_argument("--repeats", type=int, default=9)
    args = parser.parse_args()
    cwd = str(Path(args.tree).resolve()) if args.tree else str(ROOT)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "modules.json")
        if args.tree:
            shim = Path(tmp) / "shim"
            shim.mkdir()
            os.environ["PYTHONPATH"] = tree_path(Path(cwd), shim)
        baseline_argv = [sys.executable, "-c", "pass"]
        runs = [run_once(baseline_argv, cwd) for _ in range(args.repeats)]
        base = statistics.median(runs)
        rows.append(("python -c pass", base, None))
        for name, (module, cmd_args) in COMMANDS.items():
            argv = command_argv(module, cmd_args, out)
            runs = [run_once(argv, cwd) for _ in range(args.repeats)]
            with open(out) as f:
                modules = json.load(f)
            rows.append((name, statistics.median(runs), modules))
    print(f"tree: {cwd}  (median of {args.repeats} runs each)")
    width = max(len(r[0]) for r in rows)
    for name, seconds, modules in rows:
        extra = ""
        if modules is not None:
            sim = any(m == "trackd.sim" or m.startswith("trackd.sim.") for m in modules)
            plugins = sorted(m.split(".", 1)[1] for m in modules if m.startswith("trackd_plugins."))
            extra = f"  {len(modules):4d} modules, trackd.sim {'imported' if sim else 'not imported'}, plugins: {', '.join(plugins) or '-'}"
        print(f"{name:<{width}}  {seconds * 1000:7.1f} ms  x{seconds / base:5.2f}{extra}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
