"""Where a course comes from: a shipped name, a TOML file, or a random spec.

The rule, as ``--course`` takes it: ``random:SEED[:DIFFICULTY]`` is generated; a text with a
``/`` in it or ending in ``.toml`` (and any :class:`~pathlib.Path`) is a file; anything else is
a shipped name. So ``paper-demo`` is always the shipped course, even in a folder that holds a
file called ``paper-demo``: that file is ``./paper-demo``. The model itself
(:mod:`trackd.sim.course`) is data and reads nothing.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from trackd.config.settings import decode_toml
from trackd.errors import InputError
from trackd.inputfiles import COURSE, read_toml
from trackd.sim.course import Course, parse_course
from trackd.sim.generator import parse_random_spec


def course_names() -> list[str]:
    """The shipped courses, by the name ``load_course`` takes."""
    folder = resources.files("trackd.sim") / "courses"
    return sorted(p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml"))


def is_course_file(name_or_path: str | Path) -> bool:
    """Whether ``load_course`` reads this as a file rather than a shipped name or random spec."""
    if isinstance(name_or_path, Path):
        return True
    return not name_or_path.startswith(("random:", "teach:")) and ("/" in name_or_path or name_or_path.endswith(".toml"))


def load_course(name_or_path: str | Path) -> Course:
    """A shipped course by name (``paper-demo``), ``random:SEED[:DIFFICULTY]``,
    ``teach:SEED[:DIFFICULTY]`` (a random course holding every skill), or a TOML file."""
    text = str(name_or_path)
    if is_course_file(name_or_path):
        path = Path(text)
        return parse_course(read_toml(path, COURSE), str(path))  # a regular file, bounded in size and nesting
    if text.startswith(("random:", "teach:")):
        return parse_random_spec(text)
    resource = resources.files("trackd.sim") / "courses" / f"{text}.toml"
    if not resource.is_file():
        hint = f"; the file here is ./{text}" if Path(text).is_file() else ""
        raise InputError(
            f"unknown course {text!r}; shipped: {', '.join(course_names())}; "
            f"or give a file (a path with / or ending in .toml), random:SEED[:DIFFICULTY] "
            f"or teach:SEED[:DIFFICULTY]{hint}"
        )
    where = f"{text}.toml"
    return parse_course(decode_toml(resource.read_bytes(), where), where)
