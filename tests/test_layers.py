"""Layer contracts: what may import what, counting every import that can run (module level and
inside functions alike; only ``if TYPE_CHECKING:`` imports are left out, as they never run).

The layers, from the bottom: the data model; the sans-IO core; the robot's link and the policy's
inference; the runtime that runs them; and beside it the simulator, learning, the web view and the
commands. A lower layer never reaches up, and the robot's daemon never reaches the simulator, the
training side or the research tools. An edge that breaks a contract on purpose is listed in
EXCEPTIONS with its reason; keep it short.
"""

from __future__ import annotations

import pytest

from tests.test_meta import _runtime_imports, import_graph

#: layer -> the only packages (besides itself) it may import
ONLY = {
    "trackd.model": {"trackd.errors"},
    "trackd.core": {"trackd.config", "trackd.errors", "trackd.interfaces", "trackd.logsetup", "trackd.model"},
    "trackd.mcu": {"trackd.errors", "trackd.interfaces", "trackd.model"},
    "trackd.inference": {"trackd.errors", "trackd.inputfiles", "trackd.npzinput"},
    "trackd.bringup": {"trackd.errors", "trackd.mcu", "trackd.model"},
}
#: layer -> packages it must never import
NEVER = {
    "trackd.runtime": {"trackd.sim", "trackd.learn", "trackd.cli", "trackd.web", "trackd.gym", "trackd.bringup",
                       "trackd.inference", "trackd.mcu", "trackd_reproduction"},
    "trackd.config": {"trackd.runtime", "trackd.cli", "trackd.learn", "trackd.log", "trackd.web", "trackd.gym"},
    "trackd.ctl": {"trackd.runtime", "trackd.sim", "trackd.learn", "trackd.web", "trackd.gym"},
    "trackd.log": {"trackd.runtime", "trackd.cli", "trackd.web", "trackd.gym"},
}
#: packages only the named importers may import (a command, a research tool, an optional extra)
ONLY_FROM = {
    "trackd.cli": {"trackd.cli", "trackd.__main__"},
    "trackd.gym": {"trackd.gym"},
    "trackd_reproduction": {"trackd_reproduction"},
}
#: (importer, imported) edges allowed against the contracts above, each with why
EXCEPTIONS = {
    ("trackd.config.paths", "trackd.sim.course_files"):
        "a course option names a shipped course or a course file; only the simulator knows which "
        "(imported when a config names a course)",
    ("trackd.learn.distributed", "trackd.cli"):
        "the torchrun worker process runs `trackd learn train` itself",
}


def layer_of(module: str, layers) -> str | None:
    return next((layer for layer in sorted(layers, key=len, reverse=True)
                 if module == layer or module.startswith(layer + ".")), None)


def package_of(module: str) -> str:
    parts = module.split(".")
    return ".".join(parts[:2]) if parts[0] == "trackd" and len(parts) > 1 else parts[0]


@pytest.fixture(scope="module")
def edges():
    graph = import_graph(_runtime_imports)
    return {(a, b) for a, targets in graph.items() for b in targets if package_of(a) != package_of(b)}


def excepted(a: str, b: str) -> bool:
    return (a, b) in EXCEPTIONS or (a, package_of(b)) in EXCEPTIONS


def broken(edges, rule) -> list[str]:
    return sorted(f"{a} -> {b}" for a, b in edges if rule(a, b) and not excepted(a, b))


def test_each_lower_layer_imports_only_what_is_below_it(edges):
    def rule(a, b):
        layer = layer_of(a, ONLY)
        return layer is not None and package_of(b) not in ONLY[layer]

    assert broken(edges, rule) == []


def test_the_runtime_config_control_and_log_never_reach_up(edges):
    def rule(a, b):
        layer = layer_of(a, NEVER)
        return layer is not None and package_of(b) in NEVER[layer]

    assert broken(edges, rule) == []


def test_commands_research_tools_and_extras_are_imported_by_nobody_else(edges):
    def rule(a, b):
        owners = ONLY_FROM.get(package_of(b))
        return owners is not None and package_of(a) not in owners and a not in owners

    assert broken(edges, rule) == []


def test_the_contracts_catch_an_edge_that_breaks_them():
    fake = {("trackd.core.tick", "trackd.sim.world"), ("trackd.runtime.daemon", "trackd.learn.train"),
            ("trackd.log.view", "trackd.cli.log"), ("trackd.config.paths", "trackd.sim.course_files")}

    def only(a, b):
        layer = layer_of(a, ONLY)
        return layer is not None and package_of(b) not in ONLY[layer]

    def never(a, b):
        layer = layer_of(a, NEVER)
        return layer is not None and package_of(b) in NEVER[layer]

    def only_from(a, b):
        owners = ONLY_FROM.get(package_of(b))
        return owners is not None and package_of(a) not in owners and a not in owners

    assert broken(fake, only) == ["trackd.core.tick -> trackd.sim.world"]
    assert broken(fake, never) == ["trackd.log.view -> trackd.cli.log", "trackd.runtime.daemon -> trackd.learn.train"]
    assert broken(fake, only_from) == ["trackd.log.view -> trackd.cli.log"]


def test_every_exception_is_still_an_edge(edges):
    for a, b in EXCEPTIONS:
        assert any(x == a and (y == b or package_of(y) == b) for x, y in edges), (
            f"{a} -> {b} no longer exists: remove it from EXCEPTIONS")
