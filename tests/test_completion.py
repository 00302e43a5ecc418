"""``trackd completion bash|zsh`` and ``trackctl completion bash|zsh``: the scripts a shell sources,
checked in the shell itself (bash), as an operator's Tab would use them."""

from __future__ import annotations

import shutil
import subprocess

import pytest

from trackd.cli import main as trackd_main
from trackd.cli.trackctl import main as trackctl_main

BASH = shutil.which("bash")


def script(capsys, main, shell):
    assert main(["completion", shell]) == 0
    return capsys.readouterr().out


def complete(tmp_path, source, prog, words, cwd=None):
    """COMPREPLY of ``prog``'s completion function for ``words`` (the last one being completed)."""
    path = tmp_path / f"{prog}.bash"
    path.write_text(source)
    quoted = " ".join(f"'{w}'" for w in words)
    line = " ".join(words)
    program = (f"source {path}; complete -p {prog}; COMP_WORDS=({quoted}); COMP_CWORD={len(words) - 1}; "
               f"COMP_LINE='{line}'; COMP_POINT={len(line)}; _shtab_{prog}; printf '%s\\n' \"${{COMPREPLY[@]}}\"")
    done = subprocess.run([BASH, "--norc", "--noprofile", "-c", program], capture_output=True, text=True,
                          cwd=cwd or tmp_path, timeout=30)
    assert done.returncode == 0, done.stderr
    first, *replies = done.stdout.splitlines()
    return first, replies


@pytest.mark.skipif(BASH is None, reason="no bash on this machine")
def test_trackd_bash_completion_registers_and_completes_subcommands_options_and_files(tmp_path, capsys):
    source = script(capsys, trackd_main, "bash")
    registered, replies = complete(tmp_path, source, "trackd", ["trackd", "lo"])
    assert registered == "complete -o bashdefault -F _shtab_trackd trackd"
    assert replies == ["log"]
    assert complete(tmp_path, source, "trackd", ["trackd", "log", "v"])[1] == ["verify", "view"]
    assert complete(tmp_path, source, "trackd", ["trackd", "log", "export", "--format", ""])[1] == ["npz", "mcap", "lerobot"]
    (tmp_path / "run-7.tdlog").write_bytes(b"")
    assert complete(tmp_path, source, "trackd", ["trackd", "log", "view", "run-"])[1] == ["run-7.tdlog"]
    assert "completion" in complete(tmp_path, source, "trackd", ["trackd", "c"])[1]


@pytest.mark.skipif(BASH is None, reason="no bash on this machine")
def test_trackctl_bash_completion_completes_its_commands_and_choices(tmp_path, capsys):
    source = script(capsys, trackctl_main, "bash")
    registered, replies = complete(tmp_path, source, "trackctl", ["trackctl", "es"])
    assert registered == "complete -o bashdefault -F _shtab_trackctl trackctl"
    assert replies == ["estop"]
    assert complete(tmp_path, source, "trackctl", ["trackctl", "mode", ""])[1] == ["auto", "teleop", "hold"]


def test_zsh_scripts_define_the_compdef(capsys):
    assert script(capsys, trackd_main, "zsh").startswith("#compdef trackd\n")
    assert script(capsys, trackctl_main, "zsh").startswith("#compdef trackctl\n")


def test_an_unknown_shell_is_refused_with_the_choices(capsys):
    with pytest.raises(SystemExit) as exit_:
        trackd_main(["completion", "fish"])
    assert exit_.value.code == 2
    assert "invalid choice: 'fish' (choose from 'bash', 'zsh')" in capsys.readouterr().err
