"""The ``[bringup]`` table of a config: what ``trackd bringup`` found on this robot.

A record for the builder (docs/robot-setup.md, "Bring-up"), which ``trackd config check`` notes
where a step failed; the daemon reads none of it. ``trackd bringup`` (trackd/bringup) writes it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from trackd.config.settings import setting


@dataclass
class BringupSection:
    date: str = ""
    device: str = ""
    firmware_id: str = ""
    passed: list[str] = setting([])
    failed: list[str] = setting([])
    skipped: list[str] = setting([])
    aborted: str = ""
    exit_stop: str = ""
    details: dict[str, Any] = setting({})
    hints: dict[str, Any] = setting({})
    measured: dict[str, Any] = setting({})

    def notes(self) -> list[str]:
        """One line for each step that failed, and for a run that stopped early."""
        notes = [f"bringup: {step} failed on {self.date or 'an earlier run'}: "
                 f"{self.hints.get(step) or self.details.get(step) or 'run trackd bringup again'}"
                 for step in self.failed]
        if self.aborted:
            notes.append(f"bringup: stopped early ({self.aborted}); run trackd bringup again")
        return notes
