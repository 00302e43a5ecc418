from dataclasses import dataclass, field
from typing import Any

import pytest

from trackd.config.settings import Parser, parse_options, setting, to_plain
from trackd.errors import ConfigErrors


@dataclass
class Inner:
    gain: float = setting(1.0, ge=0, le=10)


@dataclass
class Outer:
    name: str
    tags: list[str] = setting([])
    inner: Inner = field(default_factory=Inner)
    limit: int | None = None
    extra: dict[str, Any] = setting({})
    slots: dict[str, Inner] = setting({})


def parse(table):
    parser = Parser("f.toml")
    value = parser.parse(Outer, table, "sec")
    return value, [str(e) for e in parser.errors]


def test_a_good_table():
    value, errors = parse({"name": "a", "tags": ["x"], "inner": {"gain": 2}, "limit": 3, "slots": {"k": {"gain": 4}}})
    assert errors == []
    assert value.inner.gain == 2.0 and isinstance(value.inner.gain, float)
    assert value.slots["k"].gain == 4.0 and value.limit == 3


def test_missing_required_key():
    value, errors = parse({})
    assert errors == ["f.toml: sec.name: missing; expected a string"]


def test_list_items_are_typed_with_their_index():
    _, errors = parse({"name": "a", "tags": ["x", 3]})
    assert errors == ["f.toml: sec.tags[1]: expected a string, got integer 3"]


def test_nested_bounds_and_unknown_keys_in_nested_tables():
    _, errors = parse({"name": "a", "inner": {"gain": 11, "bias": 0}, "slots": {"k": {"gian": 1}}})
    assert errors == [
        "f.toml: sec.inner.bias: unknown key; expected one of: gain",
        "f.toml: sec.inner.gain: expected a value <= 10, got 11.0",
        "f.toml: sec.slots.k.gian: unknown key; expected one of: gain",
    ]


def test_a_scalar_where_a_table_belongs():
    _, errors = parse({"name": "a", "inner": 5})
    assert errors == ["f.toml: sec.inner: expected a table, got integer 5"]


def test_invalid_values_fall_back_to_defaults_so_checking_goes_on():
    value, errors = parse({"name": "a", "inner": {"gain": -1}})
    assert value.inner.gain == 1.0 and len(errors) == 1


def test_parse_options_raises_with_every_error():
    with pytest.raises(ConfigErrors) as exc:
        parse_options(Inner, {"gain": "high", "x": 1}, "link.options", "robot.toml")
    assert [e.key for e in exc.value.errors] == ["link.options.x", "link.options.gain"]


def test_to_plain():
    value, _ = parse({"name": "a", "slots": {"k": {"gain": 4}}})
    assert to_plain(value) == {"name": "a", "tags": [], "inner": {"gain": 1.0}, "limit": None, "extra": {}, "slots": {"k": {"gain": 4.0}}}


def test_list_defaults_are_not_shared_between_instances():
    a, _ = parse({"name": "a"})
    b, _ = parse({"name": "b"})
    a.tags.append("x")
    assert b.tags == []
