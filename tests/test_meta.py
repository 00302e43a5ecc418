"""Project-wide rules: every module imports cleanly, every hook is documented and tested."""

import ast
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
    # The MCU link is the built-in provider of tracks and arm; an actuator plugin stands in for
    # it only on other hardware (tests/runtime/test_channels.py drives through one).
    assert implemented >= set(HOOKS) - {"trackd_register_commands", "trackd_register_actuators"}


# ---------------------------------------------------------------------------------------------
# Layout: no import cycles, no module over ~400 lines (../shared/DESIGN.md, "Layout").

PACKAGES = {"trackd": ROOT / "trackd", "trackd_plugins": ROOT / "plugins",
            "trackd_reproduction": ROOT / "reproduction"}
MAX_LINES = 400
# Modules allowed past MAX_LINES, each with the reason it is not split yet. Keep it empty.
TOO_LONG_ON_PURPOSE: dict[str, str] = {}


def source_modules() -> dict[str, Path]:
    modules = {}
    for package, folder in PACKAGES.items():
        for path in sorted(folder.rglob("*.py")):
            parts = path.relative_to(folder).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            modules[".".join((package, *parts))] = path
    return modules


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _module_level_imports(body: list[ast.stmt]):
    """Imports a module runs when it is imported, and those under ``if TYPE_CHECKING:``: a type
    checker follows both, so a cycle through either is a cycle. Imports inside functions are the
    deliberate way to break one and do not count."""
    for node in body:
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        elif isinstance(node, ast.If):
            yield from _module_level_imports(node.body)
            yield from _module_level_imports(node.orelse)
        elif isinstance(node, ast.Try):
            for block in (node.body, node.orelse, node.finalbody, *(h.body for h in node.handlers)):
                yield from _module_level_imports(block)


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _runtime_imports(body: list[ast.stmt]):
    """Every import that can run: at module level and inside functions and methods alike (an
    import moved into a function still makes the cycle, only later), but not those under
    ``if TYPE_CHECKING:``, which never run."""
    stack: list[ast.AST] = list(body)
    while stack:
        node = stack.pop()
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        elif isinstance(node, ast.If) and _is_type_checking(node.test):
            stack.extend(node.orelse)
        else:
            stack.extend(ast.iter_child_nodes(node))


def import_graph(imports=_module_level_imports) -> dict[str, set[str]]:
    modules = source_modules()
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for name, path in modules.items():
        is_package = path.name == "__init__.py"
        for node in imports(ast.parse(path.read_text(), str(path)).body):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            else:
                if node.level:
                    base = name.split(".")
                    base = base[: len(base) - node.level + (1 if is_package else 0)]
                    stem = ".".join(base + ([node.module] if node.module else []))
                else:
                    stem = node.module or ""
                # `from a import b` names module a.b when there is one, else something in a.
                targets = [f"{stem}.{alias.name}" if f"{stem}.{alias.name}" in modules else stem
                           for alias in node.names]
            for target in targets:
                # `import a.b.c` runs a, a.b and a.b.c; the deepest one we own is the edge.
                while target and target not in modules:
                    target = target.rpartition(".")[0]
                if target and target != name:
                    graph[name].add(target)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        path.pop()
        state[node] = 2
        return None

    for start in sorted(graph):
        if start not in state and (found := visit(start)):
            return found
    return None


def _edge_is_to_a_parent_package(a: str, b: str) -> bool:
    # Importing a.b runs a/__init__.py first; an edge from a.b to a is that, not a choice.
    return a.startswith(b + ".")


def test_the_import_graph_sees_the_imports_it_should():
    graph = import_graph()
    # tick.py names Actuation only under TYPE_CHECKING; that still counts as an edge.
    assert "trackd.core.actuation" in graph["trackd.core.tick"]
    assert "trackd.core.actuation" in graph["trackd.core.controller"]
    assert "trackd.interfaces" in graph["trackd_plugins.serial_link"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_there_are_no_import_cycles():
    graph = import_graph()
    graph = {a: {b for b in targets if not _edge_is_to_a_parent_package(a, b)} for a, targets in graph.items()}
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_there_are_no_import_cycles_counting_imports_inside_functions():
    graph = import_graph(_runtime_imports)
    graph = {a: {b for b in targets if not _edge_is_to_a_parent_package(a, b)} for a, targets in graph.items()}
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle through an import that runs: " + " -> ".join(cycle)


def test_the_runtime_import_graph_sees_function_level_imports_and_skips_type_checking():
    tree = ast.parse("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import a\nelse:\n    import b\n"
                     "def f():\n    import c\n    class K:\n        def g(self):\n            from d import e\n")
    assert sorted(n.names[0].name if isinstance(n, ast.Import) else n.module
                  for n in _runtime_imports(tree.body)) == ["b", "c", "d", "typing"]


def test_no_module_is_over_400_lines():
    too_long = {}
    for name, path in source_modules().items():
        lines = sum(1 for line in path.read_text().splitlines() if line.strip())
        if lines > MAX_LINES and name not in TOO_LONG_ON_PURPOSE:
            too_long[name] = lines
    assert not too_long, f"modules over {MAX_LINES} non-blank lines (split them along a seam): {too_long}"


def test_every_exception_to_the_line_limit_is_still_needed():
    modules = source_modules()
    for name, reason in TOO_LONG_ON_PURPOSE.items():
        assert reason, name
        lines = sum(1 for line in modules[name].read_text().splitlines() if line.strip())
        assert lines > MAX_LINES, f"{name} is {lines} lines now: drop it from TOO_LONG_ON_PURPOSE"


def test_what_the_daemon_imports_never_reaches_the_torch_side():
    # trackd.learn is training (torch); a robot's install runs inference from trackd.inference.
    graph = import_graph()
    starts = [m for m in graph if m.startswith(("trackd.inference", "trackd.runtime", "trackd.core", "trackd.mcu"))]
    seen, todo = set(), list(starts)
    while todo:
        module = todo.pop()
        if module not in seen:
            seen.add(module)
            todo.extend(graph[module])
    assert not {m for m in seen if m.startswith("trackd.learn")}, sorted(m for m in seen if m.startswith("trackd.learn"))
