"""What a decoded record's fields may hold: every verb downstream of the reader relies on it.

A frame can pass its CRC and still carry nonsense — a buggy or hostile writer, a foreign tool —
a string where a time belongs, a list for ``obs``, a tick number of 2**63, a NaN time. Each record
is checked here, once, as it is decoded (:class:`trackd.log.format.RecordDecoder`), so that no
tool has to guard every field itself. A record that fails raises :class:`FieldError` naming the
field; the reader turns it into a bad record at that frame's byte offset.

The rules (docs/log-format.md, "Field values"):

- times (``t``): a finite number, |t| <= 1e12 s;
- integers (``t_mcu_ms``, ``tick``, ``applied``; ``proposed`` or nil): an int, |n| < 2**53;
- values (angles, distances, ages, latency): a number, NaN allowed (a missing reading), otherwise
  finite with |v| <= 1e12;
- ``obs`` and ``obs_age_s``: a list of exactly 4 values; ``health``: a list of strings;
- text (``mode``, ``source``, ``kind``, ``message``): a string; ``data``: a map nested at most
  32 deep.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from trackd.model.records import OBSERVATION_FEATURES

#: Beyond these a value is taken as corrupt rather than measured (and float32/int64 conversions,
#: plots and JSON stay exact).
MAX_ABS_VALUE = 1e12
MAX_ABS_INT = 2**53
VECTOR_LENGTH = len(OBSERVATION_FEATURES)


class FieldError(ValueError):
    """One field of one record holds what its type does not allow."""

    def __init__(self, record_type: str, field: str, problem: str) -> None:
        self.record_type = record_type
        self.field = field
        self.problem = problem
        super().__init__(f"{record_type} field {field!r}: {problem}")


def describe(value: Any) -> str:
    """A short account of a value for an error line (type and a clipped repr)."""
    text = repr(value)
    if len(text) > 40:
        text = text[:37] + "..."
    return f"{type(value).__name__} {text}"


def _is_number(v: Any) -> bool:
    return type(v) is float or type(v) is int


def _time(v: Any) -> str | None:
    if not _is_number(v):
        return f"expected a number of seconds, got {describe(v)}"
    if not (isinstance(v, int) or math.isfinite(v)) or abs(v) > MAX_ABS_VALUE:
        return f"expected a finite time within ±{MAX_ABS_VALUE:g} s, got {describe(v)}"
    return None


def _int(v: Any) -> str | None:
    if type(v) is not int:
        return f"expected an integer, got {describe(v)}"
    if abs(v) >= MAX_ABS_INT:
        return f"expected an integer within ±2**53, got {describe(v)}"
    return None


def _optional_int(v: Any) -> str | None:
    return None if v is None else _int(v)


def _value(v: Any) -> str | None:
    if not _is_number(v):
        return f"expected a number, got {describe(v)}"
    if isinstance(v, float) and math.isnan(v):
        return None
    if abs(v) > MAX_ABS_VALUE:  # ±inf included
        return f"expected NaN or a number within ±{MAX_ABS_VALUE:g}, got {describe(v)}"
    return None


def _vector(v: Any) -> str | None:
    if type(v) is not list or len(v) != VECTOR_LENGTH:
        return f"expected a list of {VECTOR_LENGTH} numbers, got {describe(v)}"
    for i, x in enumerate(v):
        problem = _value(x)
        if problem is not None:
            return f"element {i}: {problem}"
    return None


def _text(v: Any) -> str | None:
    return None if type(v) is str else f"expected a string, got {describe(v)}"


def _texts(v: Any) -> str | None:
    if type(v) is not list:
        return f"expected a list of strings, got {describe(v)}"
    for i, x in enumerate(v):
        if type(x) is not str:
            return f"element {i}: expected a string, got {describe(x)}"
    return None


#: Deeper event data is taken as hostile: tools walk it recursively (JSON output, exports).
MAX_DEPTH = 32


def shallow(value: Any, limit: int = MAX_DEPTH) -> bool:
    """Whether lists and maps nest at most ``limit`` deep inside ``value``."""
    level = [value]
    for _ in range(limit + 1):
        inner: list[Any] = []
        for v in level:
            if isinstance(v, dict):
                inner += v.values()
                inner += [k for k in v if isinstance(k, (tuple, list, dict))]
            elif isinstance(v, (list, tuple)):
                inner += v
        if not inner:
            return True
        level = inner
    return False


def _map(v: Any) -> str | None:
    if type(v) is not dict:
        return f"expected a map, got {describe(v)}"
    if not shallow(v):
        return f"expected a map nested at most {MAX_DEPTH} deep, got a deeper one"
    return None


Check = Callable[[Any], "str | None"]

#: Per record type, each field's rule (every field of trackd.model.records, by name).
FIELD_RULES: dict[str, dict[str, Check]] = {
    "imu": {"t": _time, "t_mcu_ms": _int, "yaw_deg": _value, "pitch_deg": _value, "roll_deg": _value},
    "sonar": {"t": _time, "t_mcu_ms": _int, "distance_cm": _value},
    "tick": {"t": _time, "tick": _int, "mode": _text, "obs": _vector, "obs_age_s": _vector, "proposed": _optional_int,
             "applied": _int, "source": _text, "policy_latency_ms": _value, "health": _texts},
    "event": {"t": _time, "kind": _text, "message": _text, "data": _map},
}

def _checker(name: str) -> Callable[[Any], Any]:
    rules = FIELD_RULES[name]

    def check(record: Any) -> Any:
        for field, rule in rules.items():
            problem = rule(getattr(record, field))
            if problem is not None:
                raise FieldError(name, field, problem)
        return record
    return check


#: Record type name -> function returning the record, or raising FieldError naming the field.
CHECKS: dict[str, Callable[[Any], Any]] = {name: _checker(name) for name in FIELD_RULES}

L = MAX_ABS_VALUE
I = MAX_ABS_INT  # noqa: E741


def positional_builder(cls: type, fields: int) -> Callable[[list[Any]], Any]:
    """Payload values (code first, fields in today's order) → checked record, for the usual
    schema. The common case — every field of its usual Python type and in range — is tested
    inline, on locals, so that checking costs a fraction of decoding; anything else goes through
    :data:`CHECKS`, which accepts it (an int where a float is usual) or names the field."""
    name = cls.TYPE  # type: ignore[attr-defined]
    slow = CHECKS[name]

    def wrong_count(values: list[Any]) -> ValueError:
        return ValueError(f"{name} record has {len(values) - 1} fields, schema says {fields}")

    if name == "imu":
        def build(values: list[Any]) -> Any:
            if len(values) != 6:
                raise wrong_count(values)
            _, t, mcu, yaw, pitch, roll = values
            if (type(t) is float and -L <= t <= L and type(mcu) is int and -I < mcu < I
                    and type(yaw) is float and (-L <= yaw <= L or yaw != yaw)
                    and type(pitch) is float and (-L <= pitch <= L or pitch != pitch)
                    and type(roll) is float and (-L <= roll <= L or roll != roll)):
                return cls(t, mcu, yaw, pitch, roll)
            return slow(cls(t, mcu, yaw, pitch, roll))
    elif name == "sonar":
        def build(values: list[Any]) -> Any:
            if len(values) != 4:
                raise wrong_count(values)
            _, t, mcu, d = values
            if (type(t) is float and -L <= t <= L and type(mcu) is int and -I < mcu < I
                    and type(d) is float and (-L <= d <= L or d != d)):
                return cls(t, mcu, d)
            return slow(cls(t, mcu, d))
    elif name == "tick":
        def build(values: list[Any]) -> Any:
            if len(values) != 11:
                raise wrong_count(values)
            record = cls(*values[1:])
            _, t, tick, mode, obs, age, proposed, applied, source, latency, health = values
            if (type(t) is float and -L <= t <= L and type(tick) is int and -I < tick < I and type(mode) is str
                    and type(applied) is int and -I < applied < I and type(source) is str
                    and (proposed is None or (type(proposed) is int and -I < proposed < I))
                    and type(latency) is float and -L <= latency <= L
                    and type(obs) is list and len(obs) == 4 and type(age) is list and len(age) == 4
                    and type(health) is list):
                o0, o1, o2, o3 = obs
                a0, a1, a2, a3 = age
                if (type(o0) is float and (-L <= o0 <= L or o0 != o0) and type(o1) is float and (-L <= o1 <= L or o1 != o1)
                        and type(o2) is float and (-L <= o2 <= L or o2 != o2) and type(o3) is float and (-L <= o3 <= L or o3 != o3)
                        and type(a0) is float and -L <= a0 <= L and type(a1) is float and -L <= a1 <= L
                        and type(a2) is float and -L <= a2 <= L and type(a3) is float and -L <= a3 <= L
                        and (not health or all([type(h) is str for h in health]))):
                    return record
            return slow(record)
    elif name == "event":
        def build(values: list[Any]) -> Any:
            if len(values) != 5:
                raise wrong_count(values)
            _, t, kind, message, data = values
            if (type(t) is float and -L <= t <= L and type(kind) is str and type(message) is str and type(data) is dict
                    and shallow(data)):
                return cls(t, kind, message, data)
            return slow(cls(t, kind, message, data))
    else:
        def build(values: list[Any]) -> Any:
            if len(values) != fields + 1:
                raise wrong_count(values)
            return slow(cls(*values[1:]))
    return build
