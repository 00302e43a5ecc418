"""A config or course that is not a regular file, is over its size bound, or nests deeper than any
trackd file (a 20k-deep TOML array) is one line naming the file: never a hang, a MemoryError or a
RecursionError."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from trackd.config import load_config
from trackd.errors import InputError
from trackd.inputfiles import MAX_TOML_DEPTH, decode_toml_bounded, nesting_depth
from trackd.sim.course_files import load_course

TRACKD = str(Path(sys.executable).parent / "trackd")

DEEP = {
    "a 20k-deep array": "a = " + "[" * 20_000 + "]" * 20_000 + "\n",
    "a 100-deep array": "[tick]\nrate_hz = " + "[" * 100 + "1" + "]" * 100 + "\n",
    "a 2000-deep inline table": "a = " + "{b = " * 2000 + "1" + "}" * 2000 + "\n",
    "a 100-deep dotted key": "a" + ".a" * 100 + " = 1\n",
    "a 100-deep table header": "[" + ".".join(["t"] * 100) + "]\nx = 1\n",
    "4 MiB of [": "a = " + "[" * ((4 << 20) - 8),
}


def not_a_file(tmp_path, kind):
    if kind == "fifo":
        path = tmp_path / "fifo.toml"
        os.mkfifo(path)
        return path, "is a FIFO, not a regular file"
    if kind == "zero":
        return Path("/dev/zero"), "is a character device, not a regular file"
    return tmp_path, "is a directory, not a regular file"


@pytest.mark.parametrize("name", sorted(DEEP))
def test_toml_nested_past_the_bound_is_one_line(tmp_path, name):
    path = tmp_path / "deep.toml"
    path.write_text(DEEP[name])
    for load in (load_config, load_course):
        with pytest.raises(InputError) as exc:
            load(path)
        text = str(exc.value)
        assert "\n" not in text and text.startswith(f"{path}: nested deeper than {MAX_TOML_DEPTH} levels"), text


def test_nesting_at_the_bound_decodes():
    text = "a = " + "[" * (MAX_TOML_DEPTH - 1) + "1" + "]" * (MAX_TOML_DEPTH - 1)
    assert nesting_depth(decode_toml_bounded(text.encode(), "x.toml"), 10**6) == MAX_TOML_DEPTH


@pytest.mark.parametrize("kind", ["fifo", "zero", "directory"])
def test_a_config_or_course_that_is_not_a_regular_file_is_one_line(tmp_path, kind):
    path, expected = not_a_file(tmp_path, kind)
    for load in (load_config, load_course):
        with pytest.raises(InputError) as exc:
            load(path)
        assert str(exc.value).startswith(f"{path}: {expected}; give the ")


def test_a_config_over_its_size_bound_is_one_line(tmp_path):
    path = tmp_path / "big.toml"
    path.write_bytes(b"# " + b"x" * (4 << 20) + b"\n")
    with pytest.raises(InputError, match=r"big.toml: 4194307 bytes, over the 4 MiB a config may have"):
        load_config(path)


@pytest.mark.parametrize("kind", ["fifo", "zero"])
@pytest.mark.parametrize("argv", [["config", "check", "{c}"], ["run", "--config", "{c}"],
                                  ["sim", "eval", "--config", "{c}", "--courses", "1"]])
def test_every_command_taking_a_config_refuses_one_that_is_not_a_file(tmp_path, kind, argv):
    path, expected = not_a_file(tmp_path, kind)
    # A hang would be the bug: the timeout only keeps the suite from waiting for ever on it.
    out = subprocess.run([TRACKD, *(a.format(c=path) for a in argv)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2, out.stderr
    assert out.stderr.splitlines() == [f"trackd: error: {path}: {expected}; give the config itself"]


def test_config_check_refuses_a_20k_deep_array_in_one_line(tmp_path):
    path = tmp_path / "deep.toml"
    path.write_text(DEEP["a 20k-deep array"])
    out = subprocess.run([TRACKD, "config", "check", str(path)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert out.stderr.splitlines() == [
        f"trackd: error: {path}: nested deeper than {MAX_TOML_DEPTH} levels (arrays, tables or dotted keys); "
        "no trackd file nests like that: is this the file you meant?"
    ]
