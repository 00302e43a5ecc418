"""The reproduction is its own package beside the runtime: registered through the commands hook,
usable outside a checkout, torch-free until it runs, and never imported by trackd itself."""

from __future__ import annotations

import argparse
import ast
import subprocess
import sys
from pathlib import Path

import pytest

import trackd
import trackd_reproduction
from trackd.cli import builtin_command_modules
from trackd.config import load_config
from trackd.plugins import get_host
from trackd_reproduction.command import add_arguments, settings_from
from trackd_reproduction.stages import DEFAULT_CONFIG

ROOT = Path(__file__).resolve().parents[2]
TRACKD_CLI = str(Path(sys.executable).parent / "trackd")

#: trackd's CLI in a process where the named modules cannot be imported, as on an install without
#: their extra.
WITHOUT = (
    "import sys\n"
    "for name in sys.argv[1].split(','):\n"
    "    sys.modules[name] = None  # import raises ModuleNotFoundError, as when not installed\n"
    "from trackd.cli import main\n"
    "sys.exit(main(sys.argv[2:]))\n"
)


def test_reproduce_comes_from_the_reproduction_plugin_not_from_trackd_cli(installed_host):
    assert "reproduce" not in {m.COMMAND for m in builtin_command_modules()}
    assert [c.name for c in installed_host.commands("trackd")].count("reproduce") == 1
    info = next(i for i in installed_host.describe() if i.name == "reproduction")
    assert info.hooks == ("trackd_register_commands",) and info.distribution == "trackd-reproduction"


def test_the_robots_wheel_does_not_ship_the_reproduction():
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    setuptools = project["tool"]["setuptools"]
    assert not [p for p in setuptools["packages"] if p.startswith("trackd_reproduction")]
    assert "trackd_reproduction" not in setuptools["package-dir"]
    assert "reproduction" not in project["project"]["entry-points"]["trackd"]
    own = tomllib.loads((ROOT / "reproduction" / "pyproject.toml").read_text())
    assert own["project"]["entry-points"]["trackd"] == {"reproduction": "trackd_reproduction.declaration:plugin"}
    assert own["project"]["dependencies"] == ["trackd[learn,plot]"]


def test_no_other_command_imports_the_reproduction(tmp_path):
    # Its command is declared: `trackd reproduce` imports it, `trackd run --help` and the rest never.
    probe = ("import sys\nfrom trackd.cli import main\ntry:\n    main(sys.argv[1:])\nexcept SystemExit:\n    pass\n"
             "print(sorted(m for m in sys.modules if m.startswith('trackd_reproduction')))\n")
    for argv, expected in ((["run", "--help"], "['trackd_reproduction', 'trackd_reproduction.declaration']"),
                           (["--help"], "['trackd_reproduction', 'trackd_reproduction.declaration']"),
                           (["reproduce", "--help"], "trackd_reproduction.command")):
        out = subprocess.run([sys.executable, "-c", probe, *argv], cwd=tmp_path, capture_output=True, text=True,
                             timeout=60)
        assert expected in out.stdout.splitlines()[-1], (argv, out.stdout[-500:], out.stderr[-500:])
        if argv[0] != "reproduce":
            assert "trackd_reproduction.command" not in out.stdout.splitlines()[-1]
    out = subprocess.run([TRACKD_CLI, "--help"], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert "reproduce" in out.stdout  # listed by its declared help


def test_the_runtime_package_never_imports_the_reproduction():
    importers = []
    for path in Path(trackd.__file__).parent.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            if any(n == "trackd_reproduction" or n.startswith("trackd_reproduction.") for n in names):
                importers.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert importers == []
    assert not (Path(trackd.__file__).parent / "experiments").exists()


def test_every_module_imports_cleanly_without_torch_or_matplotlib():
    modules = sorted(f"trackd_reproduction.{p.stem}" for p in Path(trackd_reproduction.__file__).parent.glob("*.py")
                     if p.stem != "__init__")
    code = ("import importlib, sys\n"
            "for m in sys.argv[1:]:\n"
            "    importlib.import_module(m)\n"
            "print(','.join(m for m in ('torch', 'matplotlib') if m in sys.modules))\n")
    out = subprocess.run([sys.executable, "-W", "error", "-c", code, *modules], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == ""
    assert len(modules) >= 10


def test_reproduce_help_works_outside_a_checkout(tmp_path):
    out = subprocess.run([TRACKD_CLI, "reproduce", "--help"], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "--ship DIR" in out.stdout and "--docs DIR" in out.stdout
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(("missing", "extra"), [("torch,scipy,matplotlib", "learn"), ("matplotlib", "plot")])
def test_reproduce_without_its_extras_says_which_to_install(tmp_path, missing, extra):
    # The robot's install (no torch) still lists the command, and running it is one line, before any work.
    run = [sys.executable, "-c", WITHOUT, missing]
    assert subprocess.run([*run, "reproduce", "--help"], cwd=tmp_path, capture_output=True, timeout=60).returncode == 0
    out = subprocess.run([*run, "reproduce", "--tiny", "--out", str(tmp_path / "r")], cwd=tmp_path,
                         capture_output=True, text=True, timeout=60)
    module = missing.split(",")[0]
    assert out.returncode == 2, out.stderr[-2000:]
    assert out.stderr.strip().splitlines() == [
        f"trackd: error: this command needs {module}, which this install lacks: pip install 'trackd[{extra}]'"
    ]
    assert not (tmp_path / "r").exists()


def test_the_default_config_is_the_shipped_learned_config_and_finds_the_shipped_controllers():
    assert DEFAULT_CONFIG.is_absolute() and DEFAULT_CONFIG.parent == Path(trackd_reproduction.__file__).resolve().parent
    assert DEFAULT_CONFIG.read_bytes() == (ROOT / "etc" / "trackd-sim-learned.toml").read_bytes()
    config = load_config(DEFAULT_CONFIG, get_host())
    shipped = Path(trackd.__file__).resolve().parent / "data" / "policies"
    for mode in ("mobility", "manipulation"):
        assert config.resolve_path(config.policies[mode].options["model"]).resolve() == shipped / f"{mode}.npz"


def parsed(*argv: str):
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return settings_from(parser.parse_args(argv))


def test_by_default_everything_is_written_under_out_and_nothing_is_shipped():
    s = parsed()
    assert s.out == Path("runs/reproduce") and s.docs == Path("runs/reproduce") and s.ship is None
    assert s.config == DEFAULT_CONFIG
    s = parsed("--out", "/tmp/x", "--ship", "trackd/data/policies", "--docs", "docs", "--config", "my.toml")
    assert (s.docs, s.ship, s.config) == (Path("docs"), Path("trackd/data/policies"), Path("my.toml"))
    assert parsed("--docs", "").docs is None
