"""A small typed-settings engine: TOML tables → dataclasses, with every problem reported.

A field's type annotation is the contract (``int``, ``float``, ``str``, ``bool``, ``list[str]``,
``dict[str, Any]`` for a free table, ``X | None``, or a nested dataclass); ``setting()`` adds
bounds and choices. Problems are collected as :class:`~trackd.errors.ConfigError`, one per key,
so a user sees all of them at once.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Sequence
from typing import Any, TypeVar

from trackd.errors import ConfigError, ConfigErrors, InputError

T = TypeVar("T")

_MISSING = dataclasses.MISSING


def setting(
    default: Any = _MISSING,
    *,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    choices: Sequence[Any] | None = None,
    doc: str = "",
    octal: bool = False,
) -> Any:
    """A dataclass field with bounds and a description; ``octal``: a file mode, written and shown in
    base 8 (``0o660``) in errors and in ``trackd config check``'s output."""
    meta = {"ge": ge, "gt": gt, "le": le, "lt": lt, "choices": choices, "doc": doc, "octal": octal}
    if isinstance(default, (list, dict)):
        value = default
        return dataclasses.field(default_factory=lambda: type(value)(value), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


_TYPE_NAMES = {int: "an integer", float: "a number", str: "a string", bool: "true or false"}


def _describe(tp: Any) -> str:
    if tp in _TYPE_NAMES:
        return _TYPE_NAMES[tp]
    origin = typing.get_origin(tp)
    if origin is list:
        (item,) = typing.get_args(tp)
        return f"a list of {_describe(item).removeprefix('an ').removeprefix('a ')}s"
    if origin is dict or dataclasses.is_dataclass(tp):
        return "a table"
    return str(tp)


def _got(value: Any) -> str:
    kind = {bool: "boolean", int: "integer", float: "number", str: "string", list: "list", dict: "table"}
    return f"{kind.get(type(value), type(value).__name__)} {value!r}"


class Parser:
    def __init__(self, file: str) -> None:
        self.file = file
        self.errors: list[ConfigError] = []

    def error(self, key: str, message: str) -> None:
        self.errors.append(ConfigError(self.file, key, message))

    def parse(self, cls: type[T], table: Any, path: str) -> T:
        """Build ``cls`` from ``table``; on a problem record it and fall back to the default."""
        if not isinstance(table, dict):
            self.error(path, f"expected a table, got {_got(table)}")
            table = {}
        hints = typing.get_type_hints(cls)
        known = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
        for key in table:
            if key not in known:
                choices = ", ".join(sorted(known)) or "none"
                self.error(_join(path, key), f"unknown key; expected one of: {choices}")
        values: dict[str, Any] = {}
        for name, f in known.items():
            key = _join(path, name)
            if name in table:
                values[name] = self._value(hints[name], table[name], key, f.metadata)
            elif f.default is _MISSING and f.default_factory is _MISSING:  # type: ignore[misc]
                self.error(key, f"missing; expected {_describe(hints[name])}")
                values[name] = None
        for name, value in values.items():
            f = known[name]
            if value is _INVALID and f.default is _MISSING and f.default_factory is _MISSING:  # type: ignore[misc]
                values[name] = None
        instance = cls(**{k: v for k, v in values.items() if v is not _INVALID})
        check = getattr(instance, "check", None)
        if check is not None:
            for sub, message in check():
                self.error(_join(path, sub), message)
        return instance

    def _value(self, tp: Any, value: Any, key: str, meta: Any) -> Any:
        origin = typing.get_origin(tp)
        if origin in (typing.Union, types.UnionType):
            options = [a for a in typing.get_args(tp) if a is not type(None)]
            if value is None:
                return None
            tp = options[0]
            origin = typing.get_origin(tp)
        if dataclasses.is_dataclass(tp):
            return self.parse(tp, value, key)  # type: ignore[arg-type]
        if origin is dict:
            if not isinstance(value, dict):
                self.error(key, f"expected a table, got {_got(value)}")
                return _INVALID
            _, item_tp = typing.get_args(tp)
            if dataclasses.is_dataclass(item_tp):
                return {k: self.parse(item_tp, v, _join(key, k)) for k, v in value.items()}  # type: ignore[arg-type]
            return dict(value)
        if origin is list:
            (item_tp,) = typing.get_args(tp)
            if not isinstance(value, list):
                self.error(key, f"expected {_describe(tp)}, got {_got(value)}")
                return _INVALID
            items = [self._scalar(item_tp, v, f"{key}[{i}]", meta) for i, v in enumerate(value)]
            return _INVALID if _INVALID in items else items
        return self._scalar(tp, value, key, meta)

    def _scalar(self, tp: Any, value: Any, key: str, meta: Any) -> Any:
        ok = isinstance(value, tp) and not (tp in (int, float) and isinstance(value, bool))
        if tp is float and isinstance(value, int) and not isinstance(value, bool):
            value, ok = float(value), True
        if tp is Any:
            ok = True
        if not ok:
            self.error(key, f"expected {_describe(tp)}, got {_got(value)}")
            return _INVALID
        if isinstance(value, float) and not math.isfinite(value):
            self.error(key, f"expected a finite number, got {value!r}")
            return _INVALID
        problem = _bounds(value, meta)
        if problem:
            self.error(key, problem)
            return _INVALID
        return value

    def raise_if_errors(self) -> None:
        if self.errors:
            raise ConfigErrors(self.errors)


def _bounds(value: Any, meta: Any) -> str | None:
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        return f"expected one of {', '.join(map(repr, choices))}, got {value!r}"
    for bound, test, words in (
        ("ge", lambda v, b: v >= b, ">="),
        ("gt", lambda v, b: v > b, ">"),
        ("le", lambda v, b: v <= b, "<="),
        ("lt", lambda v, b: v < b, "<"),
    ):
        b = meta.get(bound)
        if b is not None and not test(value, b):
            if meta.get("octal"):
                return f"expected a file mode {words} {b:#o}, got {value:#o} (write modes in octal, e.g. 0o660)"
            return f"expected a value {words} {b}, got {value!r}"
    return None


def octal_keys(cls: Any, prefix: str = "") -> set[str]:
    """The dotted keys of ``cls`` (a settings dataclass, nested ones walked) that hold file modes."""
    keys: set[str] = set()
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        key = f"{prefix}{f.name}"
        if f.metadata.get("octal"):
            keys.add(key)
        elif dataclasses.is_dataclass(hints.get(f.name)):
            keys |= octal_keys(hints[f.name], key + ".")
    return keys


_INVALID = object()


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def parse_options(cls: type[T] | None, table: dict[str, Any], where: str, file: str = "<options>") -> T | None:
    """Validate a plugin's options table; raises :class:`ConfigErrors` listing every problem."""
    if cls is None:
        if table:
            raise ConfigErrors([ConfigError(file, where, "this plugin takes no options")])
        return None
    parser = Parser(file)
    result = parser.parse(cls, table, where)
    parser.raise_if_errors()
    return result


def to_plain(obj: Any) -> Any:
    """A dataclass tree as plain TOML/JSON/msgpack-friendly data."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj) if not f.name.startswith("_")}
    if isinstance(obj, dict):
        return {k: to_plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_plain(v) for v in obj]
    return obj


def decode_toml(raw: bytes, where: str) -> dict[str, Any]:
    """Parse TOML bytes; a bad encoding or syntax is one line naming ``where`` and the position."""
    import tomllib

    try:
        return tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise InputError(f"{where}: not UTF-8 at byte {exc.start}; save the file as UTF-8") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{where}: invalid TOML: {exc}") from None
