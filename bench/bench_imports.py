"""What starting a command costs in imports: ``trackd run --help`` and ``trackctl status``
against ``python -c pass``.

    .venv/bin/python bench/bench_imports.py [--against OLD_CHECKOUT] [--tree DIR] [--repeats 9]

Each command runs ``--repeats`` times in a fresh interpreter (this one); the wall time of each run
and its CPU time (user + system) are taken, and their medians printed with their ratios to those
of ``python -c pass`` measured in the same run. ``--tree DIR`` runs the commands on another
checkout — its ``trackd`` package, its ``plugins/`` as ``trackd_plugins`` and the entry points of
its ``pyproject.toml``, put before the installed ones on the path; ``--against DIR`` measures DIR
that way beside this tree, the two trees' runs interleaved so that they share whatever else loads
the machine: ``git worktree add /tmp/before <commit>``, then ``--against /tmp/before``. The commands read
the robot's config (etc/trackd.toml) where they take one; ``trackctl status`` finds no daemon on
a socket that does not exist and exits 3, which costs what the operator's first try costs.
Each row also gives how many modules the command imported and whether a simulator module
(``trackd.sim``) was among them.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path
from typing import Any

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
    from trackd.cli.trackctl import main
else:
    from trackd.cli import main
try:
    sys.exit(main({args!r}))
except SystemExit:
    raise
"""


def run_once(argv: list[str], cwd: str | None) -> tuple[float, float]:
    """(wall seconds, CPU seconds) of one run; the CPU time (user + system of the child) moves
    far less than the wall time when other work shares the machine's cores."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(argv, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=False)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def medians(runs: list[tuple[float, float]]) -> tuple[float, float]:
    return statistics.median(r[0] for r in runs), statistics.median(r[1] for r in runs)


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


def measure(trees: list[tuple[str, dict[str, str]]], repeats: int, out: str) -> list[list[tuple[str, Any, Any]]]:
    """Per tree, (name, (wall, cpu) medians, modules) of each command; the trees' runs
    interleave, so a load that comes and goes falls on all of them alike."""
    names = ["python -c pass", *COMMANDS]
    runs: dict[tuple[int, str], list[tuple[float, float]]] = {(i, n): [] for i in range(len(trees)) for n in names}
    modules: dict[tuple[int, str], list[str]] = {}
    for _ in range(repeats):
        for i, (cwd, env) in enumerate(trees):
            os.environ.clear()
            os.environ.update(env)
            runs[(i, names[0])].append(run_once([sys.executable, "-c", "pass"], cwd))
            for name, (module, cmd_args) in COMMANDS.items():
                runs[(i, name)].append(run_once(command_argv(module, cmd_args, out), cwd))
                with open(out) as f:
                    modules[(i, name)] = json.load(f)
    return [[(n, medians(runs[(i, n)]), modules.get((i, n))) for n in names] for i in range(len(trees))]


def show(cwd: str, rows: list[tuple[str, Any, Any]], repeats: int) -> None:
    print(f"tree: {cwd}  (median of {repeats} runs each: wall time, CPU time, each x python -c pass)")
    width = max(len(r[0]) for r in rows)
    base = rows[0][1]
    for name, (wall, cpu), modules in rows:
        extra = ""
        if modules is not None:
            sim = any(m == "trackd.sim" or m.startswith("trackd.sim.") for m in modules)
            plugins = sorted(m.split(".", 1)[1] for m in modules if m.startswith("trackd_plugins."))
            extra = (f"  {len(modules):4d} modules, trackd.sim {'imported' if sim else 'not imported'}, "
                     f"plugins: {', '.join(plugins) or '-'}")
        print(f"{name:<{width}}  wall {wall * 1000:7.1f} ms x{wall / base[0]:5.2f}  "
              f"cpu {cpu * 1000:7.1f} ms x{cpu / base[1]:5.2f}{extra}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tree", default=None, help="a checkout to measure instead of this one")
    parser.add_argument("--against", default=None, metavar="DIR",
                        help="also measure this checkout (an older commit), its runs interleaved with this tree's")
    parser.add_argument("--repeats", type=int, default=9)
    args = parser.parse_args()
    env = dict(os.environ)
    with tempfile.TemporaryDirectory() as tmp:
        trees: list[tuple[str, dict[str, str]]] = []
        for i, tree in enumerate(t for t in (args.against, args.tree) if t):
            shim = Path(tmp) / f"shim{i}"
            shim.mkdir()
            trees.append((str(Path(tree).resolve()), {**env, "PYTHONPATH": tree_path(Path(tree).resolve(), shim)}))
        if not args.tree:
            trees.append((str(ROOT), env))
        results = measure(trees, args.repeats, os.path.join(tmp, "modules.json"))
        os.environ.clear()
        os.environ.update(env)
    for (cwd, _env), rows in zip(trees, results):
        show(cwd, rows, args.repeats)
    return 0


if __name__ == "__main__":
    sys.exit(main())
