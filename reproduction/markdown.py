"""Markdown pieces of the results page: percentages, verdicts, tables, steps."""

from __future__ import annotations

from typing import Any


def pct(x: float | None, digits: int = 1) -> str:
    return "—" if x is None else f"{100 * x:.{digits}f}%"


def met(ok: bool | None) -> str:
    return "—" if ok is None else ("met" if ok else "**missed**")


def table(header: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return out


def steps(n: Any) -> str:
    return "never" if n is None else f"step {n}"


def spread(fractions: list[float | None]) -> str:
    return ", ".join("not reached" if f is None else pct(f, 0) for f in fractions)
