"""`labtool ports`: the serial ports present, for the operator to choose the robot's.

With `--check PORT` it opens that port with the Khepera II driver and prints the
robot's firmware version, which is the quickest way to find out whether the
cable, the baud rate and the mode switch are right before a run.
"""

from __future__ import annotations

import argparse
import json
import sys

from serial.tools import list_ports

from drivers.khepera import DEFAULT_BAUD, KheperaII
from labtool.commands.numbers import baud
from labtool.errors import BadInput, device_errors
from protocols.khepera import BAUD_RATES


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "ports",
        help="list serial ports (and check that a Khepera II answers on one)",
        description="List the serial ports present. With --check PORT, open PORT with the "
        "Khepera II driver and print the robot's version.",
    )
    p.add_argument("--json", action="store_true", help="one JSON object per port on stdout")
    p.add_argument("--all", action="store_true", help="include symbolic links (/dev/serial/by-id/...)")
    p.add_argument("--check", metavar="PORT", help="device path or URL to check for a Khepera II")
    p.add_argument("--baud", type=baud, default=DEFAULT_BAUD, help="baud rate for --check (default 38400)")
    p.add_argument(
        "--rtscts", action="store_true", help="RTS/CTS flow control for --check (the K-Team radio base)"
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.check:
        return _check(args.check, args.baud, args.json, rtscts=args.rtscts)
    ports = sorted(list_ports.comports(include_links=args.all), key=lambda p: p.device)
    if not ports:
        print(
            "labtool: no serial ports found: plug in the robot's cable or USB adapter "
            "(or start 'labtool mock-robot --pty')",
            file=sys.stderr,
        )
        return 0
    for p in ports:
        if args.json:
            print(json.dumps({"device": p.device, "description": p.description, "hwid": p.hwid}))
        else:
            print(f"{p.device}\t{p.description}\t{p.hwid}")
    return 0


def _check(port: str, baud: int, as_json: bool, *, rtscts: bool = False) -> int:
    if baud not in BAUD_RATES:
        raise BadInput(f"--baud {baud}: the Khepera II runs at one of {', '.join(map(str, BAUD_RATES))}")
    with device_errors(), KheperaII(port, baud=baud, rtscts=rtscts) as robot:
        identity = robot.version()
        reading = robot.read_encoders()
    if as_json:
        print(json.dumps({"device": port, "baud": baud, "robot": identity,
                          "counters": [reading.left, reading.right], "rtt": reading.rtt}))
    else:
        print(f"{port}\t{identity}\tcounters {reading.left},{reading.right}\t"
              f"round trip {reading.rtt * 1000:.1f} ms")
    return 0
