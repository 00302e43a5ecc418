"""``trackd install-service``: the unit, the rfcomm unit, sysusers, tmpfiles, the udev rule and the
robot's config, in place on the companion computer with one command (docs/robot-setup.md)."""

from __future__ import annotations

import argparse

COMMAND = "install-service"
HELP = ("install trackd's systemd units, sysusers and tmpfiles files, udev rule and /etc/trackd/trackd.toml "
        "(--root DIR to stage them, --dry-run to see what it would do)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--root", default="/", metavar="DIR",
                        help="install under DIR instead of / (a staging tree or an SD card's root): files only, no command run")
    parser.add_argument("--trackd", default=None, metavar="PATH",
                        help="the trackd the unit runs (default: this install's, beside this Python, whose package and "
                             "Python are checked to be visible to the unit; a PATH given is taken as it is)")
    parser.add_argument("--mcu-address", default=None, metavar="MAC",
                        help="the HC-05's Bluetooth address (bluetoothctl devices): writes /etc/trackd/rfcomm.conf, "
                             "which trackd-rfcomm.service binds as /dev/rfcomm0 at boot")
    parser.add_argument("--rfcomm-channel", type=int, default=1, metavar="N",
                        help="the HC-05's RFCOMM channel (default 1, its serial port service)")
    parser.add_argument("--enable", action="store_true",
                        help="then enable and start trackd-rfcomm.service (when its address is known) and trackd.service")
    parser.add_argument("--dry-run", action="store_true", help="print what would be written and run; change nothing")


def run(args: argparse.Namespace) -> int:
    import os

    import trackd
    from trackd import service_install as si
    from trackd.errors import UsageError

    root = os.path.abspath(args.root)
    if root != "/" and args.enable:
        raise UsageError("--enable: only for the running system (without --root); a staged tree is enabled on the robot")
    if not 1 <= args.rfcomm_channel <= 30:
        raise UsageError(f"--rfcomm-channel {args.rfcomm_channel}: RFCOMM channels are 1..30")
    binary = args.trackd or si.default_trackd()
    si.check_trackd(binary, package_dir=None if args.trackd else os.path.dirname(os.path.abspath(trackd.__file__)))
    if args.trackd is None and not os.path.exists(binary):
        raise UsageError(f"no trackd at {binary} beside this Python; name the one the unit runs with --trackd PATH")
    address = None if args.mcu_address is None else si.check_address(args.mcu_address)
    if root == "/" and not args.dry_run and os.geteuid() != 0:
        raise UsageError("install-service writes /etc and runs systemctl: run it as root (sudo), "
                         "or stage the files with --root DIR, or see them with --dry-run")
    steps = si.plan(root, binary, address, args.rfcomm_channel, enable=args.enable)
    for step in steps:
        print(("would " if args.dry_run else "") + step.line(root))
        if not args.dry_run:
            si.carry_out([step], root)
    if args.dry_run:
        return 0
    if address is None and not os.path.exists(os.path.join(root, si.RFCOMM_CONF.lstrip("/"))):
        print(f"note: no {si.RFCOMM_CONF}: run again with --mcu-address MAC (bluetoothctl devices) for the HC-05 "
              "to be bound as /dev/rfcomm0 at boot")
    if root == "/" and not args.enable:
        print("next: systemctl enable --now trackd-rfcomm.service trackd.service")
    return 0
