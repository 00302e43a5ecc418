"""Project-wide rules: every module imports cleanly, every hook is documented and tested."""

import importlib
import pkgutil
import re
import subprocess
import sys
from pathlib import Path

import pytest

import trackd
import trackd_plugins
from trackd import hookspecs

ROOT = Path(__file__).resolve().parent.parent
HOOKS = sorted(name for name in dir(hookspecs) if name.startswith("trackd_"))


def all_modules():
    for package in (trackd, trackd_plugins):
        yield package.__name__
        for info in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
            if not info.name.endswith("__main__"):
                yield info.name


def test_there_are_hooks():
    assert "trackd_register_primitives" in HOOKS and len(HOOKS) >= 7


def test_every_module_imports_with_warnings_as_errors():
    modules = list(all_modules())
    code = "import importlib, sys\nfor m in sys.argv[1:]:\n    importlib.import_module(m)\n"
    out = subprocess.run([sys.executable, "-W", "error", "-c", code, *modules], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]


@pytest.mark.parametrize("hook", HOOKS)
def test_every_hook_is_documented_in_the_plugin_guide(hook):
    guide = (ROOT / "docs" / "plugins.md").read_text()
    assert re.search(rf"^### `{hook}\(", guide, re.M), f"docs/plugins.md has no '### `{hook}(' section"


@pytest.mark.parametrize("hook", HOOKS)
def test_every_hook_has_a_docstring_with_its_param(hook):
    doc = getattr(hookspecs, hook).__doc__ or ""
    assert ":param register:" in doc


@pytest.mark.parametrize("hook", HOOKS)
def test_every_hook_has_a_test_that_implements_it(hook):
    sources = [p.read_text() for p in (ROOT / "tests").rglob("test_*.py") if p.name != "test_meta.py"]
    assert any(f"def {hook}(" in s for s in sources), f"no test implements {hook}"


def test_every_hook_config_chooses_from_has_a_builtin_plugin():
    implemented = set()
    for name in all_modules():
        if name.startswith("trackd_plugins."):
            module = importlib.import_module(name)
            implemented |= {h for h in HOOKS if hasattr(module, h)}
    # Extra subcommands are for third parties; trackd's own live in trackd/cli and trackd/ctl.
    assert implemented >= set(HOOKS) - {"trackd_register_commands"}
