"""What `trackd install-service` puts on the companion computer, and the commands that make it live.

The files are the checkout's own (systemd/, etc/trackd.toml), shipped in the wheel as
trackd/data/service (links to them in a checkout), so a robot's install needs no checkout. One
change is made on the way: the unit's ExecStart names the trackd that is installed, since pip,
a venv or pipx each put it elsewhere. A file the builder edits (/etc/trackd/trackd.toml) is
installed once and never overwritten.
"""

from __future__ import annotations

import os
import re
import subprocess
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path, PurePosixPath

from trackd.errors import TrackdError, UsageError

#: The path the shipped unit's ExecStart names; replaced by the installed trackd.
SHIPPED_TRACKD = "/usr/local/bin/trackd"
RFCOMM_CONF = "/etc/trackd/rfcomm.conf"
CONFIG = "/etc/trackd/trackd.toml"
#: The unit's ProtectHome=yes and PrivateTmp=yes hide these from the daemon: a trackd installed
#: under one of them (pipx's default ~/.local, a checkout in a home folder) cannot start there.
HIDDEN_FROM_THE_UNIT = ("/home", "/root", "/run/user", "/tmp", "/var/tmp")
_ADDRESS = re.compile(r"[0-9A-Fa-f]{2}(:[0-9A-Fa-f]{2}){5}")


@dataclass(frozen=True)
class ServiceFile:
    source: str  # its name in trackd/data/service
    target: str  # where it goes on the robot
    keep: bool = False  # the builder's to edit: installed only when absent


FILES = (
    ServiceFile("trackd.service", "/etc/systemd/system/trackd.service"),
    ServiceFile("trackd-rfcomm.service", "/etc/systemd/system/trackd-rfcomm.service"),
    ServiceFile("trackd.sysusers", "/etc/sysusers.d/trackd.conf"),
    ServiceFile("trackd.tmpfiles", "/etc/tmpfiles.d/trackd.conf"),
    ServiceFile("90-trackd.rules", "/etc/udev/rules.d/90-trackd.rules"),
    ServiceFile("trackd.toml", CONFIG, keep=True),
)

#: Run after the files are in place on the running system (not for a staging --root).
ACTIVATE = (
    ("systemd-sysusers", "/etc/sysusers.d/trackd.conf"),
    ("systemd-tmpfiles", "--create", "/etc/tmpfiles.d/trackd.conf"),
    ("udevadm", "control", "--reload"),
    ("udevadm", "trigger", "--action=add", "--subsystem-match=tty"),
    ("systemctl", "daemon-reload"),
)


@dataclass(frozen=True)
class Step:
    """One file to write (``path``, ``text``) or one command to run (``argv``)."""

    what: str  # "install", "update", "unchanged", "keep", "run"
    path: str = ""
    text: str = ""
    argv: tuple[str, ...] = ()
    note: str = ""

    def line(self, root: str) -> str:
        if self.argv:
            return f"{'run':<10}{' '.join(self.argv)}"
        where = os.path.join(root, self.path.lstrip("/")) if root != "/" else self.path
        return f"{self.what:<10}{where}{f'  ({self.note})' if self.note else ''}"


def shipped(name: str) -> str:
    return resources.files("trackd.data.service").joinpath(name).read_text(encoding="utf-8")


def default_trackd() -> str:
    """The trackd of this install: the script beside this interpreter (a venv's, pipx's)."""
    import sys

    return str(Path(sys.executable).with_name("trackd"))


def interpreter_of(script: str) -> str | None:
    """The real path of the Python a console script starts (its #! line), or None."""
    try:
        with open(script, "rb") as f:
            first = f.readline(4096)
    except OSError:
        return None
    if not first.startswith(b"#!") or not first[2:].split():
        return None
    return os.path.realpath(first[2:].split()[0].decode("utf-8", "replace"))


def check_trackd(path: str, *, package_dir: str | None) -> None:
    """Refuse a trackd the unit could not run: relative, or under a folder the unit hides. For
    this install's own trackd (``package_dir`` given), its package and its Python are checked too
    (a venv in /opt over a pyenv Python in a home folder cannot start either)."""
    if not PurePosixPath(path).is_absolute():
        raise UsageError(f"--trackd {path}: must be an absolute path, as ExecStart= needs")
    places = [("trackd", path)]
    if package_dir is not None:
        places += [("its package", package_dir), ("its Python", interpreter_of(path))]
    for what, where in places:
        if where is None:
            continue
        hidden = next((h for h in HIDDEN_FROM_THE_UNIT if where == h or where.startswith(h + "/")), None)
        if hidden is not None:
            raise UsageError(
                f"{what} is at {where}, under {hidden}, which the unit hides from the daemon (ProtectHome=, "
                "PrivateTmp=): install trackd into /opt/trackd (python3 -m venv /opt/trackd; /opt/trackd/bin/pip install "
                "'trackd[ps4]'; docs/robot-setup.md) and run its trackd install-service, or name it with --trackd PATH")


def check_address(address: str) -> str:
    if not _ADDRESS.fullmatch(address):
        raise UsageError(f"--mcu-address {address!r}: not a Bluetooth address; expected six hex pairs such as "
                         "98:D3:31:F5:1A:2B (bluetoothctl devices lists the HC-05's)")
    return address.upper()


def unit_text(trackd: str) -> str:
    text = shipped("trackd.service")
    old = f"ExecStart={SHIPPED_TRACKD} "
    if text.count(old) != 1:
        raise TrackdError(f"the shipped trackd.service has no single 'ExecStart={SHIPPED_TRACKD} ...' line to point at {trackd}")
    return text.replace(old, f"ExecStart={trackd} ")


def rfcomm_text(address: str, channel: int) -> str:
    return ("# The robot's HC-05, read by trackd-rfcomm.service (written by trackd install-service --mcu-address).\n"
            f"MCU_ADDRESS={address}\nRFCOMM_CHANNEL={channel}\n")


def plan(root: str, trackd: str, address: str | None, channel: int, *, enable: bool) -> list[Step]:
    """Every file to write and command to run, in order; reads ``root``, changes nothing."""
    wanted: list[tuple[ServiceFile, str]] = []
    for f in FILES:
        wanted.append((f, unit_text(trackd) if f.source == "trackd.service" else shipped(f.source)))
    if address is not None:
        wanted.append((ServiceFile("", RFCOMM_CONF), rfcomm_text(address, channel)))
    steps = []
    for f, text in wanted:
        target = Path(root, f.target.lstrip("/"))
        try:
            current: str | None = target.read_text(encoding="utf-8")
        except FileNotFoundError:
            current = None
        except (OSError, UnicodeDecodeError) as exc:
            raise TrackdError(f"cannot read {target}: {getattr(exc, 'strerror', None) or exc}") from None
        if current is None:
            steps.append(Step("install", f.target, text, note=_note(f, trackd)))
        elif f.keep:
            steps.append(Step("keep", f.target, note="yours: never overwritten"))
        elif current == text:
            steps.append(Step("unchanged", f.target))
        else:
            steps.append(Step("update", f.target, text, note=_note(f, trackd)))
    if root == "/":
        steps += [Step("run", argv=argv) for argv in ACTIVATE]
        if enable:
            units = ["trackd.service"]
            if address is not None or Path(RFCOMM_CONF).exists():
                units.insert(0, "trackd-rfcomm.service")
            steps.append(Step("run", argv=("systemctl", "enable", "--now", *units)))
    return steps


def _note(f: ServiceFile, trackd: str) -> str:
    return f"ExecStart={trackd}" if f.source == "trackd.service" else ""


def carry_out(steps: list[Step], root: str, run: Callable[[tuple[str, ...]], None] | None = None) -> None:
    """Write the files (each through a temporary file and a rename) and run the commands."""
    for step in steps:
        if step.argv:
            (run or run_command)(step.argv)
        elif step.what in ("install", "update"):
            target = Path(root, step.path.lstrip("/"))
            try:
                target.parent.mkdir(parents=True, exist_ok=True)
                tmp = target.with_name(f".{target.name}.trackd-install")
                tmp.write_text(step.text, encoding="utf-8")
                tmp.chmod(0o644)
                os.replace(tmp, target)
            except OSError as exc:
                raise TrackdError(f"cannot write {target}: {exc.strerror or exc}") from None


def run_command(argv: tuple[str, ...]) -> None:
    try:
        done = subprocess.run(argv, capture_output=True, text=True, timeout=120, check=False)
    except FileNotFoundError:
        raise TrackdError(f"{argv[0]}: not found; trackd install-service needs systemd and udev (a systemd-based OS)") from None
    except subprocess.TimeoutExpired:
        raise TrackdError(f"{' '.join(argv)}: no answer in 120 s") from None
    if done.returncode != 0:
        said = (done.stderr.strip().splitlines() or done.stdout.strip().splitlines() or [f"exit status {done.returncode}"])[-1]
        raise TrackdError(f"{' '.join(argv)} failed: {said}")
