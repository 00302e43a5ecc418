"""Markdown pieces of the results page: percentages, verdicts, tables, steps."""

from __future__ import annotations

from pathlib import Path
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


def splice(page: Path, begin: str, end: str, block: list[str], section: str) -> Path:
    """Replace the part of ``page`` from the marker ``begin`` to ``end`` with ``block`` (which
    carries both markers), or add it at the end under the heading ``section``; the rest of the
    page is kept as it is."""
    text = page.read_text() if page.exists() else "# Results\n"
    joined = "\n".join(block)
    a, b = text.find(begin), text.find(end)
    if a >= 0 and b > a:
        text = text[:a] + joined + text[b + len(end):]
    else:
        text = text.rstrip("\n") + f"\n\n## {section}\n\n" + joined + "\n"
    page.write_text(text)
    return page
