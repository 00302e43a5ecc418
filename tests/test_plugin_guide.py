"""docs/plugins.md against the code: a plugin author writes from the guide alone, so every name
it tells them to import, every constructor it shows and every register() keyword must be real."""

from __future__ import annotations

import dataclasses
import inspect
import re
import typing
from pathlib import Path

import pytest

from trackd import hookspecs, interfaces
from trackd.model import records
from trackd.registry import Registry

ROOT = Path(__file__).resolve().parents[1]
GUIDE = (ROOT / "docs" / "plugins.md").read_text()


def _names_table() -> list[str]:
    """Every name of the guide's 'The names an author uses' table (all imported from trackd.api)."""
    section = GUIDE.split("## The names an author uses", 1)[1].split("\n## ", 1)[0]
    assert "`trackd.api`" in section, "the table must say which module its names come from"
    names = []
    for row in section.splitlines():
        if row.startswith("| `"):
            cells = [c.strip() for c in row.strip("|").split("|")]
            names += re.findall(r"`(\w+)", cells[0])
    return names


def test_every_name_in_the_guides_table_is_in_the_plugin_api():
    import trackd.api

    missing = [n for n in _names_table() if n not in trackd.api.__all__]
    assert not missing, f"docs/plugins.md names these, but trackd.api has none of them: {missing}"
    assert set(trackd.api.__all__) <= set(_names_table()), "the table leaves out names of trackd.api"


def test_every_protocol_a_factory_returns_is_in_the_guides_table():
    # What a factory returns is "a structural protocol in trackd/interfaces.py": an author who
    # writes a mission, teleop or sink needs its protocol's name as much as one who writes a policy.
    listed = set(_names_table())
    protocols = {
        name for name, obj in vars(interfaces).items()
        if inspect.isclass(obj) and getattr(obj, "_is_protocol", False) and obj.__module__ == interfaces.__name__
    }
    assert protocols - listed == set(), f"docs/plugins.md's table leaves out {sorted(protocols - listed)}"


@pytest.mark.parametrize("cls", [records.ImuSample, records.SonarSample])
def test_the_sample_constructors_the_guide_shows_use_the_real_field_names(cls):
    shown = re.findall(rf"{cls.__name__}\(([^)]*)\)", GUIDE)
    assert shown, f"docs/plugins.md shows no {cls.__name__}(...)"
    fields = [f.name for f in dataclasses.fields(cls)]
    for args in shown:
        names = [a.split("=")[0].strip() for a in args.split(",") if a.strip()]
        if len(names) == 1 and "=" in args:  # a keyword example, e.g. SonarSample(distance_cm=nan)
            assert names[0] in fields, f"{cls.__name__}({args}): no field {names[0]!r}; fields are {fields}"
        else:
            assert names == fields, f"docs/plugins.md shows {cls.__name__}({args}); the fields are {fields}"


@pytest.mark.parametrize(
    "hook", [n for n in dir(hookspecs) if n.startswith("trackd_register_") and n not in
             ("trackd_register_primitives", "trackd_register_commands")],
)
def test_each_registration_hook_documents_every_keyword_register_takes(hook):
    keywords = [p.name for p in inspect.signature(Registry.register).parameters.values()
                if p.kind is inspect.Parameter.KEYWORD_ONLY and p.name != "provides"]
    doc = getattr(hookspecs, hook).__doc__
    missing = [k for k in keywords if f"{k}=" not in doc]
    assert not missing, f"{hook}'s docstring leaves out register's {missing}"


def test_a_mission_controllers_update_is_annotated_with_what_it_gets():
    # The guide: "A mission controller's update gets the same four values as a list of floats,
    # NaN where never measured" — the protocol must say the same.
    hints = typing.get_type_hints(interfaces.MissionController.update, vars(interfaces) | {"np": None})
    assert hints["observation"] == list[float]


def test_the_example_says_what_the_guide_says_about_trained_policies():
    # The guide: adding a primitive "leaves every trained policy working"; an author copying the
    # example must not read the opposite in it.
    source = (ROOT / "examples" / "trackd-wave" / "trackd_wave.py").read_text()
    docstring = source.split('"""')[1]
    assert "keep working" in docstring and "refused" not in docstring, docstring


def test_the_guides_declaration_table_gives_every_field_of_an_implementation():
    from trackd.plugin_declaration import Implementation

    section = GUIDE.split("## How a plugin is found", 1)[1].split("\n## ", 1)[0]
    rows = [r for r in section.splitlines() if r.startswith("| `")]
    listed = [re.match(r"\| `(\w+)`", r).group(1) for r in rows]
    assert listed == [f.name for f in dataclasses.fields(Implementation)]


def test_the_guides_declaration_example_is_a_valid_declaration():
    from trackd.plugin_declaration import PluginDeclaration

    block = next(b for b in re.findall(r"```python\n(.*?)```", GUIDE, re.S) if "PluginDeclaration(" in b)
    namespace: dict = {}
    exec(block, namespace)
    declaration = namespace["plugin"]
    assert isinstance(declaration, PluginDeclaration)
    (impl,) = declaration.implementations
    assert (impl.kind, impl.name) == ("policy", "forward")
