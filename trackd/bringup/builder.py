"""The person at the robot: what the bring-up tells them and asks them.

A question has an id (what it is about, so a script can answer it), its text, and either the
answers it accepts or none (press Enter when done). While the builder thinks, the link goes on
being pumped: the MCU's session must not time out while someone turns the robot, and nothing
moves meanwhile (no command is sent while a question waits).
"""

from __future__ import annotations

import queue
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, TextIO

from trackd.bringup.link import BringupError

#: How long the link is pumped between two looks at the builder's answer.
WAIT_SLICE_S = 0.05


@dataclass(frozen=True, slots=True)
class Question:
    id: str
    text: str
    #: (key, meaning) of each answer accepted; empty: the builder presses Enter when done.
    choices: tuple[tuple[str, str], ...] = ()

    def prompt(self) -> str:
        if not self.choices:
            return f"{self.text} [Enter] "
        keys = "/".join(k for k, _ in self.choices)
        listed = "; ".join(f"{k}: {meaning}" for k, meaning in self.choices)
        return f"{self.text}\n  ({listed}) [{keys}] "


YES_NO = (("y", "yes"), ("n", "no"))


class Builder(Protocol):
    def say(self, text: str) -> None: ...

    def ask(self, question: Question, wait: Callable[[float], None]) -> str:
        """The key of the answer chosen ("" for Enter). ``wait(seconds)`` lets time pass on the
        link (the session is kept, the reports keep coming) while the builder acts."""
        ...


class TerminalBuilder:
    """Questions on ``out``, answers read from ``inp`` (the terminal, or a pipe of answers)."""

    def __init__(self, inp: TextIO | None = None, out: TextIO | None = None) -> None:
        self.inp = inp if inp is not None else sys.stdin
        self.out = out if out is not None else sys.stdout
        self._lines: queue.Queue[str | None] = queue.Queue()
        self._reader: threading.Thread | None = None

    def say(self, text: str) -> None:
        print(text, file=self.out, flush=True)

    def ask(self, question: Question, wait: Callable[[float], None]) -> str:
        keys = {k for k, _ in question.choices}
        while True:
            print(question.prompt(), end="", file=self.out, flush=True)
            line = self._next_line(wait, question)
            answer = line.strip().lower()
            if not keys:
                return ""
            if answer in keys:
                return answer
            print(f"  please answer one of: {', '.join(sorted(keys))}", file=self.out, flush=True)

    def _next_line(self, wait: Callable[[float], None], question: Question) -> str:
        if self._reader is None:
            # A daemon thread: a Ctrl-C in the main thread (which pumps the link) ends the
            # bring-up at once, with its SafeStop, however long the read would still block.
            self._reader = threading.Thread(target=self._read_lines, name="bringup-stdin", daemon=True)
            self._reader.start()
        while True:
            try:
                line = self._lines.get_nowait()
            except queue.Empty:
                wait(WAIT_SLICE_S)
                continue
            if line is None:
                raise BringupError(f"the input ended before an answer to: {question.text}")
            return line

    def _read_lines(self) -> None:
        try:
            for line in self.inp:
                self._lines.put(line)
        except (OSError, ValueError):
            pass
        self._lines.put(None)
