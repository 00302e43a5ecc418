"""What each step found, and the TOML file the bring-up writes.

The file is a config fragment: ``[link.options]`` holds the settings the serial link honours
that the bring-up measured (the port, each track's sign), and ``[bringup]`` what every step
found, with the fix for each that failed. ``trackd config check FILE`` reads it as it reads any
config (and notes the failed steps); copied into the robot's config, the track signs drive.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from trackd.errors import TrackdError

PASS, FAIL, SKIP = "pass", "fail", "skip"


@dataclass
class StepResult:
    name: str
    status: str
    #: What was seen, in one line ("yaw +88.5 deg when turned left").
    detail: str
    #: What to do about a failure, in one line.
    hint: str = ""
    #: Figures worth keeping (rates, distances, times), under the step's name in the file.
    measured: Mapping[str, float | int | str] = field(default_factory=dict)

    def line(self) -> str:
        mark = {PASS: "PASS", FAIL: "FAIL", SKIP: "skip"}[self.status]
        text = f"[{mark}] {self.name}: {self.detail}"
        return text + (f"\n       fix: {self.hint}" if self.hint else "")


@dataclass
class Findings:
    """The whole run: the steps' results, and the settings they decided."""

    device: str
    date: str
    firmware_id: str = ""
    steps: list[StepResult] = field(default_factory=list)
    #: [link.options] keys the steps determined (invert_left, invert_right).
    link_options: dict[str, bool] = field(default_factory=dict)
    #: How the run ended when it did not end by itself ("interrupted", a lost link).
    aborted: str = ""
    #: The signal that ended the run (SIGINT for Ctrl-C), 0 when none did.
    interrupted: int = 0
    #: How the last SafeStop on the way out went.
    exit_stop: str = ""

    def of(self, status: str) -> list[str]:
        return [s.name for s in self.steps if s.status == status]

    def step(self, name: str) -> StepResult | None:
        return next((s for s in self.steps if s.name == name), None)

    @property
    def passed(self) -> bool:
        return not self.aborted and not self.of(FAIL)

    def summary(self) -> str:
        text = f"{len(self.of(PASS))} passed, {len(self.of(FAIL))} failed, {len(self.of(SKIP))} skipped"
        return text + (f"; stopped early: {self.aborted}" if self.aborted else "")


def to_toml(findings: Findings) -> str:
    lines = [
        _comment(f"# trackd bringup on {findings.device}, {findings.date}: {findings.summary()}."),
        "# `trackd config check` reads this file; copy [link.options] and [bringup] into the robot's",
        "# config (/etc/trackd/trackd.toml) to drive with these track signs (docs/robot-setup.md).",
        "",
        "[link]",
        'transport = "serial"',
        "",
        "[link.options]",
        f"device = {_value(findings.device)}",
    ]
    lines += [f"{key} = {_value(value)}" for key, value in sorted(findings.link_options.items())]
    lines += [
        "",
        "[bringup]",
        f"date = {_value(findings.date)}",
        f"device = {_value(findings.device)}",
        f"firmware_id = {_value(findings.firmware_id)}",
        f"passed = {_value(findings.of(PASS))}",
        f"failed = {_value(findings.of(FAIL))}",
        f"skipped = {_value(findings.of(SKIP))}",
    ]
    if findings.aborted:
        lines.append(f"aborted = {_value(findings.aborted)}")
    if findings.exit_stop:
        lines.append(f"exit_stop = {_value(findings.exit_stop)}")
    lines += ["", "[bringup.details]"]
    lines += [f"{s.name} = {_value(s.detail)}" for s in findings.steps]
    hints = [s for s in findings.steps if s.hint]
    if hints:
        lines += ["", "[bringup.hints]"]
        lines += [f"{s.name} = {_value(s.hint)}" for s in hints]
    measured = [s for s in findings.steps if s.measured]
    if measured:
        lines += ["", "[bringup.measured]"]
        for s in measured:
            for key, value in s.measured.items():
                lines.append(f"{s.name}.{key} = {_value(value)}")
    return "\n".join(lines) + "\n"


def write_results(findings: Findings, path: str | Path) -> Path:
    """Written whole or not at all (a temporary file renamed over it)."""
    path = Path(path)
    text = to_toml(findings)
    folder = path.parent if str(path.parent) else Path(".")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=folder)
        with os.fdopen(fd, "w", encoding="utf-8") as out:
            out.write(text)
        os.replace(tmp, path)
    except OSError as exc:
        raise TrackdError(f"{path}: cannot write the bring-up's results ({exc.strerror or exc}); "
                          "choose another file with --out") from None
    return path


def _comment(text: str) -> str:
    # A TOML comment may hold no control character; the text may carry the wire's bytes.
    return "".join(c if c.isprintable() else "?" for c in text)


def _value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(round(value, 3)) if math.isfinite(value) else '"nan"'
    if isinstance(value, list):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    # JSON's string escapes are TOML's basic-string escapes; TOML also refuses a bare DEL (an MCU's
    # firmware id is bytes from the wire: anything may be in it).
    return json.dumps(str(value), ensure_ascii=False).replace("\x7f", "\\u007f")
