"""Paths in a config: every relative one resolves against the config file's folder.

A config and the files it names move together, and the working directory ``trackd run``, ``trackd
sim`` or ``trackctl`` start in never changes what a config means. :func:`trackd.config.parse_config`
makes the paths absolute once, as the file is read: the daemon's own (:data:`CORE_PATHS`) and each
plugin option that names a path — marked with :func:`path_setting` in its options class, or, for
the shipped plugins whose classes predate the marker, listed in :data:`SHIPPED_PATH_OPTIONS`.
``trackd config check`` then asks of each path what its kind says (:data:`PATH_KINDS`).
"""

from __future__ import annotations

import dataclasses
import os
import types
from pathlib import Path
from typing import TYPE_CHECKING, Any

from trackd.config.settings import setting
from trackd.errors import UnknownNameError

if TYPE_CHECKING:
    from trackd.plugins import PluginHost

#: The daemon's own path settings, (section, key).
CORE_PATHS = (("daemon", "runtime_dir"), ("daemon", "state_dir"), ("control", "socket"), ("control", "estop_socket"))
#: What a path option names, which decides what ``config check`` asks of it: "file" must exist,
#: "dir" must be or be able to become a directory, "device" is only noted when absent (a pad may
#: be plugged in later), "new" is created by its plugin, "course" is a file when it reads as one
#: (``trackd.sim.course_files.is_course_file``) and otherwise a course name.
PATH_KINDS = ("file", "dir", "device", "new", "course")
#: Path options of the shipped plugins whose option classes do not carry :func:`path_setting`'s
#: marker, by (registry, plugin name).
SHIPPED_PATH_OPTIONS: dict[tuple[str, str], dict[str, str]] = {
    ("transports", "sim"): {"course": "course", "link_path": "new"},
    ("transports", "serial"): {"device": "device"},
    ("sinks", "msgpack"): {"directory": "dir"},
    ("policies", "lstm"): {"model": "file"},
}


def path_setting(default: str = "", *, kind: str = "file", doc: str = "") -> Any:
    """A plugin option that names a path: relative to the config file's folder, checked by
    ``config check`` as ``kind`` says (one of :data:`PATH_KINDS`)."""
    if kind not in PATH_KINDS:
        raise ValueError(f"path kind {kind!r}; expected one of: {', '.join(PATH_KINDS)}")
    f = setting(default, doc=doc)
    f.metadata = types.MappingProxyType({**f.metadata, "path": kind})
    return f


def config_folder(file: str) -> Path | None:
    """The folder relative paths of the config ``file`` resolve against (None: built in code)."""
    if not file or file.startswith("<"):
        return None
    return Path(file).resolve().parent


def under(folder: Path, value: str) -> str:
    path = Path(value).expanduser()
    return value if path.is_absolute() else os.path.normpath(folder / path)


def resolve_core(data: dict[str, Any], folder: Path) -> dict[str, Any]:
    data = dict(data)
    for section, key in CORE_PATHS:
        table = data.get(section)
        if isinstance(table, dict) and isinstance(table.get(key), str) and table[key]:
            data[section] = {**table, key: under(folder, table[key])}
    return data


def path_options(registry: str, name: str, options: type | None = None) -> dict[str, str]:
    """option name -> path kind, for the plugin ``name`` of ``registry`` (options: its class)."""
    kinds = dict(SHIPPED_PATH_OPTIONS.get((registry, name), {}))
    if options is not None and dataclasses.is_dataclass(options):
        kinds.update({f.name: f.metadata["path"] for f in dataclasses.fields(options) if "path" in f.metadata})
    return kinds


def is_path(kind: str, value: Any) -> bool:
    if not isinstance(value, str) or not value:
        return False
    if kind != "course":
        return True
    try:
        from trackd.sim.course_files import is_course_file
    except ImportError:  # no simulator in this install: nothing reads a course
        return False
    return is_course_file(value)


def resolve_options(slots: list[tuple[str, str, str, Any]], folder: Path, host: PluginHost | None) -> None:
    """The plugin options of ``slots`` (``trackd.config._slots``) that name paths, made absolute
    in place."""
    for registry, name, _key, options in slots:
        if not isinstance(options, dict):
            continue  # reported by the parser
        cls = None
        if host is not None:
            try:
                cls = getattr(host, registry)().get(name).options
            except UnknownNameError:
                continue  # check_plugins reports the name
        for option, kind in path_options(registry, name, cls).items():
            if is_path(kind, options.get(option)):
                options[option] = under(folder, options[option])


def nul_problem(value: object) -> str:
    """Why a path setting cannot name a file because of a NUL byte, or ""."""
    if isinstance(value, str) and "\0" in value:
        return f"contains a NUL byte at offset {value.index(chr(0))}; no path can hold one"
    return ""


def socket_parent_problem(value: str) -> str:
    """Why a Unix socket cannot be bound at ``value`` because of its folder, or ""."""
    path = Path(value).absolute().parent
    while not os.path.lexists(path) and path != path.parent:
        path = path.parent
    if os.path.lexists(path) and not path.is_dir():
        return f"{value} cannot be made: {path} is not a directory; choose another path"
    return ""


def path_problem(kind: str, value: str, source: str) -> tuple[str, str]:
    """(problem, note) for a path option of ``kind`` (already absolute when the config has a file)."""
    if nul_problem(value):
        return nul_problem(value), ""
    if kind == "dir":
        return directory_problem(value)
    exists = os.path.exists(value)
    if kind in ("file", "course") and not exists:
        folder = config_folder(source)
        # Said where it explains the path: one beside the config's folder (/dev/... is not).
        near = folder is not None and os.path.commonpath([value, str(folder)]) != os.sep
        rule = f" (a relative path in a config resolves against its folder, {folder})" if near else ""
        return f"{value} does not exist{rule}; fix the path, or put the file there", ""
    if kind in ("file", "course") and os.path.isdir(value):
        return f"{value} is a directory, not a file; name the file", ""
    if kind == "device" and not exists:
        return "", f"{value} does not exist now; the device must be there when the daemon runs"
    return "", ""


def directory_problem(value: str) -> tuple[str, str]:
    """(problem, note) for a directory the daemon creates if missing."""
    path = Path(value)
    if path.exists():
        if not path.is_dir():
            return f"{value} exists and is not a directory; remove it or choose another path", ""
        if not os.access(path, os.W_OK | os.X_OK):
            return "", f"{value} is not writable by this user; the daemon's user must be able to write it"
        return "", ""
    parent = path.absolute().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        return f"{value} cannot be created: {parent} is not a directory; choose another path", ""
    if not os.access(parent, os.W_OK | os.X_OK):
        return "", f"{value} does not exist; run creates it, which needs write access to {parent} (systemd: StateDirectory=/RuntimeDirectory=)"
    return "", f"{value} does not exist yet; run creates it"
