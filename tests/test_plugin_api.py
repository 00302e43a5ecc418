"""trackd.api is the one module a plugin author imports from: every name it lists is the object
of its home module, a name it does not list is one clear AttributeError, and taking a declaration's
names from it loads nothing else."""

import importlib
import subprocess
import sys

import pytest

import trackd.api as api


@pytest.mark.parametrize("name", api.__all__)
def test_every_listed_name_is_its_home_modules_object(name):
    home = importlib.import_module(api._HOMES[name])
    assert getattr(api, name) is getattr(home, name)


def test_the_plugin_guide_imports_only_from_the_api_module():
    from pathlib import Path

    guide = (Path(__file__).resolve().parents[1] / "docs" / "plugins.md").read_text()
    imports = [line.strip() for line in guide.splitlines()
               if line.strip().startswith(("from trackd.", "from trackd ", "import trackd.")) or line.strip() == "import trackd"]
    assert imports, "the guide shows no import"
    assert all(line.startswith("from trackd.api import ") for line in imports), imports


def test_an_unknown_name_says_what_the_api_holds():
    with pytest.raises(AttributeError, match="no attribute 'Sensr'; the plugin API is: .*Sensor"):
        api.Sensr  # noqa: B018


def test_a_declaration_from_the_api_loads_no_other_trackd_module():
    code = ("import sys\nfrom trackd.api import Implementation, PluginDeclaration\n"
            "print(sorted(m for m in sys.modules if m.startswith('trackd')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert eval(out) == ["trackd", "trackd.api", "trackd.plugin_declaration"]


def test_dir_lists_the_api():
    assert set(api.__all__) <= set(dir(api))
