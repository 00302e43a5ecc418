"""Logs → column arrays (``trackd log export``): one array per field, named ``<type>_<field>``.

Numbers become float64 (None → NaN) or int64 columns (None → -1, e.g. a tick with no proposed
action); equal-length number lists become 2-D arrays (``tick_obs``: N × 4); strings stay strings;
string lists are joined with ","; anything else (event data) is one JSON string per record.
``header`` holds the first file's header as JSON.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Sequence
from dataclasses import fields
from pathlib import Path
from typing import Any

from trackd.log.format import json_safe
from trackd.log.reader import LogReader
from trackd.model.records import RECORD_TYPES, Record

MISSING_INT = -1


def read_records(paths: Sequence[str | Path], report: Callable[[LogReader], None] | None = None,
                 ) -> tuple[dict[str, Any], list[Record]]:
    """Records of one run's files, in the order given; the header is the first file's. ``report``
    is called with each file's reader once it has been read (to say what it skipped)."""
    header: dict[str, Any] = {}
    records: list[Record] = []
    for i, path in enumerate(paths):
        reader = LogReader(path)
        if i == 0:
            header = reader.header
        records.extend(reader)
        if report is not None:
            report(reader)
    return header, records


def columns(records: Iterable[Record]) -> dict[str, Any]:
    import numpy as np

    by_type: dict[str, list[Record]] = {name: [] for name in RECORD_TYPES}
    for record in records:
        by_type[record.TYPE].append(record)
    out: dict[str, Any] = {}
    for name, cls in RECORD_TYPES.items():
        group = by_type[name]
        for f in fields(cls):  # type: ignore[arg-type]
            values = [getattr(r, f.name) for r in group]
            out[f"{name}_{f.name}"] = _column(np, values)
    return out


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _column(np: Any, values: list[Any]) -> Any:
    present = [v for v in values if v is not None]
    if not values:
        return np.zeros(0)
    if all(_is_number(v) for v in present) and present:
        if all(isinstance(v, int) for v in present):
            return np.array([MISSING_INT if v is None else v for v in values], dtype=np.int64)
        return np.array([np.nan if v is None else v for v in values], dtype=np.float64)
    if all(isinstance(v, str) for v in present):
        return np.array(["" if v is None else v for v in values], dtype=str)
    if all(isinstance(v, list) for v in present):
        widths = {len(v) for v in present}
        if all(all(_is_number(x) for x in v) for v in present) and len(widths) == 1 and widths != {0}:
            width = len(present[0])
            rows = [[np.nan] * width if v is None else v for v in values]
            return np.array(rows, dtype=np.float64).reshape(len(values), width)
        if all(all(isinstance(x, str) for x in v) for v in present):
            return np.array([",".join(v or []) for v in values], dtype=str)
    return np.array([json.dumps(json_safe(v), sort_keys=True) for v in values], dtype=str)


def export_npz(paths: Sequence[str | Path], out: str | Path,
               report: Callable[[LogReader], None] | None = None) -> dict[str, Any]:
    """Write the arrays to ``out`` (compressed .npz); returns them."""
    import numpy as np

    header, records = read_records(paths, report)
    arrays = columns(records)
    arrays["header"] = np.array(json.dumps(json_safe(header), sort_keys=True))
    np.savez_compressed(out, **arrays)
    return arrays
