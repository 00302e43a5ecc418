"""Which plugins load, decided by name before import; collisions and broken plugins are one line."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from trackd import hookimpl
from trackd.errors import TrackdError
from trackd.plugins import PluginFilter, PluginHost, config_path_in, get_host_for_argv

TRACKD = str(Path(sys.executable).parent / "trackd")
CONFIG = '[daemon]\nruntime_dir = "run"\nstate_dir = "state"\n[link]\ntransport = "sim"\n[control]\nsocket = "run/ctl.sock"\ngroup = ""\n'


def dist(site: Path, dist_name: str, entry: str, module: str, source: str) -> None:
    """A distribution as pip would leave it: dist-info metadata and its module on the path."""
    info = site / f"{dist_name.replace('-', '_')}-1.0.dist-info"  # pip's escaping of the name
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist_name}\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(f"[trackd]\n{entry} = {module}\n")
    (site / f"{module}.py").write_text(source)


@pytest.fixture
def broken_site(tmp_path):
    """A plugin whose import leaves a marker file and then raises."""
    site = tmp_path / "site"
    marker = tmp_path / "imported"
    dist(site, "broken", "broken", "trackd_broken_mod", f"open({str(marker)!r}, 'w').close()\nraise RuntimeError('oops')\n")
    return site, marker


def run(args, site, cwd):
    env = {**os.environ, "PYTHONPATH": str(site)}
    return subprocess.run([TRACKD, *args], capture_output=True, text=True, env=env, cwd=cwd)


def test_config_deny_lets_check_and_run_succeed_past_a_broken_plugin(broken_site, tmp_path):
    site, _ = broken_site
    config = tmp_path / "trackd.toml"
    config.write_text(CONFIG + '[plugins]\ndeny = ["broken"]\n')
    out = run(["config", "check", str(config)], site, tmp_path)
    assert out.returncode == 0, out.stderr
    assert out.stderr == ""
    assert not broken_site[1].exists()  # the CLI's parser took the config's deny: never imported
    config.write_text(CONFIG)
    out = run(["config", "check", str(config)], site, tmp_path)
    assert out.returncode == 1
    assert out.stderr.splitlines() == [
        "trackd: error: plugin 'broken' (distribution broken 1.0, trackd_broken_mod) failed to import: "
        'RuntimeError: oops; fix it, or disable it with [plugins] deny = ["broken"] or TRACKD_PLUGINS_DENY=broken'
    ]


def test_a_denied_entry_point_is_never_imported(broken_site, monkeypatch):
    site, marker = broken_site
    monkeypatch.syspath_prepend(str(site))
    host = PluginHost(plugin_filter=PluginFilter.from_sources(deny=["broken"]))
    assert "broken" not in {i.name for i in host.describe()}
    assert not marker.exists() and "trackd_broken_mod" not in sys.modules


def test_the_host_for_a_command_line_takes_its_configs_deny(broken_site, tmp_path, monkeypatch):
    site, marker = broken_site
    monkeypatch.syspath_prepend(str(site))
    config = tmp_path / "trackd.toml"
    config.write_text(CONFIG + '[plugins]\ndeny = ["broken"]\n')
    for argv in (["run", "--config", str(config)], [f"--config={config}"], ["config", "check", str(config), "--json"]):
        host = get_host_for_argv(argv)
        assert host.filter.deny == {"broken"} and not host.failures
    assert not marker.exists()


@pytest.mark.parametrize("argv", [["log", "show", "x.tdlog"], ["run", "--config"], ["config", "check"]])
def test_a_command_line_without_a_config_names_none(argv):
    assert config_path_in(argv) is None


def test_a_broken_plugin_fails_the_host_on_use_not_the_cli_parser(broken_site, monkeypatch):
    site, marker = broken_site
    monkeypatch.syspath_prepend(str(site))
    host = PluginHost(plugin_filter=PluginFilter())
    assert marker.exists()
    host.commands("trackd")  # the parser of a command whose config may deny it
    with pytest.raises(TrackdError, match=r"^plugin 'broken' \(distribution broken 1.0, trackd_broken_mod\) failed to import"):
        host.policies()


def test_two_distributions_declaring_one_name_is_an_error_naming_both(tmp_path):
    site = tmp_path / "site"
    dist(site, "wave-a", "wave", "wave_a", "")
    dist(site, "wave-b", "wave", "wave_b", "")
    out = run(["plugins"], site, tmp_path)
    assert out.returncode == 1
    assert out.stderr.splitlines() == [
        "trackd: error: plugin name 'wave' is declared by two distributions: distribution wave-a 1.0 (wave_a) "
        "and distribution wave-b 1.0 (wave_b); uninstall one (denying 'wave' with [plugins] deny or "
        "TRACKD_PLUGINS_DENY keeps both out)"
    ]


def test_a_hook_that_raises_is_one_line_naming_the_plugin_and_the_traceback_is_at_debug(tmp_path):
    site = tmp_path / "site"
    source = "from trackd import hookimpl\n\n@hookimpl\ndef trackd_register_policies(register):\n    raise KeyError('model')\n"
    dist(site, "bad-hook", "badhook", "bad_hook_mod", source)
    config = tmp_path / "trackd.toml"
    config.write_text(CONFIG + '[policies.mobility]\nplugin = "idle"\n')
    out = run(["config", "check", str(config)], site, tmp_path)
    assert out.returncode == 1
    assert out.stderr.splitlines() == [
        "trackd: error: plugin 'badhook' (bad-hook 1.0) raised in trackd_register_policies: KeyError: 'model'; "
        'fix it, or disable it with [plugins] deny = ["badhook"] or TRACKD_PLUGINS_DENY=badhook'
    ]
    debug = run(["--log-level", "debug", "config", "check", str(config)], site, tmp_path)
    assert "Traceback" in debug.stderr and "bad_hook_mod.py" in debug.stderr


def test_a_hook_raising_in_a_code_registered_plugin_names_it(plugin_host, register_plugin):
    class Bad:
        @hookimpl
        def trackd_register_sinks(self, register):
            raise ValueError("no disk")

    register_plugin(Bad(), "bad")
    with pytest.raises(TrackdError, match=r"^plugin 'bad' \(registered in code\) raised in trackd_register_sinks: ValueError: no disk;"):
        plugin_host.sinks()


def test_a_hookimpl_for_no_hook_in_an_installed_plugin_is_one_line(tmp_path):
    site = tmp_path / "site"
    source = "from trackd import hookimpl\n\n@hookimpl\ndef trackd_register_policy(register):\n    pass\n"
    dist(site, "typo", "typo", "typo_mod", source)
    out = run(["plugins"], site, tmp_path)
    assert out.returncode == 1
    (line,) = out.stderr.splitlines()
    assert line.startswith("trackd: error: plugin 'typo' (distribution typo 1.0, typo_mod) is invalid: PluginValidationError: ")
    assert "trackd_register_policy" in line and line.endswith("TRACKD_PLUGINS_DENY=typo")


DECLARATION = """
from trackd.plugin_declaration import Implementation, PluginDeclaration

plugin = PluginDeclaration(
    Implementation("policy", "forward", "forward_impl:make", options="forward_impl:ForwardOptions",
                   description="always forward"),
)
"""

IMPLEMENTATION = """
from dataclasses import dataclass
open({marker!r}, "w").close()
{body}

@dataclass
class ForwardOptions:
    speed: int = 1

class Forward:
    window = 1
    def reset(self): pass
    def step(self, observation): return 7

def make(options, context):
    return Forward()
"""


@pytest.fixture
def declared_site(tmp_path):
    """A distribution whose entry point names a declaration; importing its implementation leaves a marker."""
    site = tmp_path / "site"
    marker = tmp_path / "imported"
    dist(site, "trackd-forward", "forward", "forward_decl", DECLARATION)
    info = next(site.glob("*.dist-info"))
    (info / "entry_points.txt").write_text("[trackd]\nforward = forward_decl:plugin\n")
    (site / "forward_impl.py").write_text(IMPLEMENTATION.format(marker=str(marker), body=""))
    return site, marker


def _config(tmp_path, policy):
    config = tmp_path / "trackd.toml"
    config.write_text(CONFIG + f'[policies.mobility]\nplugin = "{policy}"\n[policies.mobility.options]\n' +
                      ("speed = 2\n" if policy == "forward" else ""))
    return config


def test_a_declared_plugin_is_listed_without_importing_its_code(declared_site, tmp_path):
    site, marker = declared_site
    out = run(["plugins"], site, tmp_path)
    assert out.returncode == 0, out.stderr
    assert any(line.split()[:3] == ["forward", "trackd-forward", "1.0"] for line in out.stdout.splitlines()), out.stdout
    assert not marker.exists()
    assert run(["config", "check", str(_config(tmp_path, "idle"))], site, tmp_path).returncode == 0
    assert not marker.exists()  # a config that does not pick it leaves it unimported


def test_a_declared_plugin_is_imported_when_the_config_picks_it(declared_site, tmp_path):
    site, marker = declared_site
    out = run(["config", "check", str(_config(tmp_path, "forward"))], site, tmp_path)
    assert out.returncode == 0, out.stderr
    assert marker.exists()


def test_a_declared_plugins_options_are_checked_against_its_schema(declared_site, tmp_path):
    site, _marker = declared_site
    config = _config(tmp_path, "forward")
    config.write_text(config.read_text().replace("speed = 2", 'speed = "fast"'))
    out = run(["config", "check", str(config)], site, tmp_path)
    assert out.returncode != 0 and "policies.mobility.options.speed" in out.stderr


def test_a_chosen_declared_plugin_that_fails_to_import_is_one_line(declared_site, tmp_path):
    site, marker = declared_site
    (site / "forward_impl.py").write_text(IMPLEMENTATION.format(marker=str(marker), body="raise ImportError('no libfoo')"))
    out = run(["config", "check", str(_config(tmp_path, "forward"))], site, tmp_path)
    assert out.returncode == 1
    assert out.stderr.splitlines() == [
        "trackd: error: plugin 'forward' (distribution trackd-forward 1.0, forward_impl:make) failed to import: "
        'ImportError: no libfoo; fix it, or disable it with [plugins] deny = ["forward"] or TRACKD_PLUGINS_DENY=forward'
    ]
    assert run(["plugins"], site, tmp_path).returncode == 0  # unchosen, it is still only listed


def test_a_plugin_written_before_declarations_still_loads(tmp_path):
    # An entry point naming a module of @hookimpl functions, as docs/plugins.md once showed.
    site = tmp_path / "site"
    source = ("from trackd import hookimpl\nfrom trackd.model.actions import ArmPrimitive\n\n@hookimpl\n"
              "def trackd_register_primitives(register):\n"
              "    register(ArmPrimitive('wave', (90, 100, 80, 90, 60, 40), moving_time_s=0.5, duration_s=1.5))\n")
    dist(site, "old-wave", "wave", "old_wave", source)
    out = run(["plugins"], site, tmp_path)
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines()[-1].endswith("deliver, wave -> 54 action classes")
