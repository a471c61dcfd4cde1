"""`labtool mock-robot`: a simulated Khepera II on a pseudo-terminal or on 127.0.0.1.

The first line on stdout is what to open -- a device path (`--pty`, the
default) or a `socket://` URL (`--tcp PORT`) -- flushed at once so that a
script can read it and start its client; progress goes to stderr. The robot
answers the Khepera II protocol at the chosen baud rate, in real time, over the
simulated world, until Ctrl-C, SIGTERM or SIGHUP, which end it normally (exit 0).
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import signal
import sys
from collections.abc import Iterator
from pathlib import Path
from types import FrameType

from drivers.sim.khepera import RECOVERABLE_FAULTS, LinkModel, SimulatedKhepera
from drivers.sim.khepera_servers import PtyServer, TcpServer
from drivers.sim.world import World, WorldParams
from labtool.commands.numbers import baud, number, seed, true_params
from labtool.errors import BadInput, RobotFailure
from protocols.khepera import BAUD_RATES

MAX_TCP_PORT = 65535


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "mock-robot",
        help="serve a simulated Khepera II on a pseudo-terminal or on 127.0.0.1",
        description="Serve a simulated Khepera II that speaks its serial protocol, in real time. "
        "Prints the device path (or socket:// URL) on the first line of stdout.",
    )
    where = p.add_mutually_exclusive_group()
    where.add_argument("--pty", action="store_true", help="on a pseudo-terminal (the default)")
    # A string, checked in run(): a bad port gets one sentence and exit 2, not argparse's usage.
    where.add_argument("--tcp", metavar="PORT", help="on 127.0.0.1:PORT (0: any free port)")
    p.add_argument(
        "--link",
        type=Path,
        metavar="PATH",
        help="with --pty: also create a symbolic link PATH to the device (a stable name)",
    )
    p.add_argument("--seed", type=seed, default=None, help="random seed (noise, faults)")
    p.add_argument(
        "--true",
        type=true_params,
        default=None,
        metavar="R_RIGHT,R_LEFT,WHEELBASE",
        help="true parameters, metres or with a unit (default 0.00795,0.00803,0.0542)",
    )
    p.add_argument(
        "--baud", type=baud, default=38400, help=f"line speed, one of {BAUD_RATES} (default 38400)"
    )
    p.add_argument(
        "--latency",
        type=number("--latency", unit="s", minimum=0.0, maximum=1.0, example="0.002"),
        default=0.002,
        help="robot processing time, s (default 0.002)",
    )
    p.add_argument(
        "--jitter",
        type=number("--jitter", unit="s", minimum=0.0, maximum=1.0, example="0.001"),
        default=0.001,
        help="extra random processing time, s",
    )
    p.add_argument(
        "--fault-rate",
        type=number("--fault-rate", unit="(a probability)", minimum=0.0, maximum=1.0, example="0.01"),
        default=0.0,
        help="probability per command of a dropped reply, garbled bytes, a garbled command or a stall",
    )
    p.add_argument(
        "--slip",
        type=number("--slip", unit="m per sqrt(m)", minimum=0.0, maximum=0.1, example="0.0005"),
        default=0.0,
        help="wheel slip, m per sqrt(m) rolled (default 0)",
    )
    p.set_defaults(func=run)


class _Stop(Exception):
    pass


@contextlib.contextmanager
def _stop_on_signals() -> Iterator[None]:
    """SIGTERM and SIGHUP end the server like Ctrl-C does."""

    def handler(signum: int, frame: FrameType | None) -> None:
        raise _Stop()

    previous = {s: signal.signal(s, handler) for s in (signal.SIGTERM, signal.SIGHUP)}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def build_robot(args: argparse.Namespace) -> SimulatedKhepera:
    if args.baud not in BAUD_RATES:
        raise BadInput(f"--baud {args.baud}: the Khepera II runs at one of {', '.join(map(str, BAUD_RATES))}")
    if args.latency < 0 or args.jitter < 0:
        raise BadInput("--latency and --jitter must be zero or positive")
    if not 0.0 <= args.fault_rate <= 1.0:
        raise BadInput(f"--fault-rate {args.fault_rate}: give a probability between 0 and 1")
    if args.slip < 0:
        raise BadInput("--slip must be zero or positive")
    true = args.true
    params = WorldParams(slip=args.slip) if true is None else WorldParams(
        r_right=true.r_right, r_left=true.r_left, wheelbase=true.wheelbase, slip=args.slip
    )
    return SimulatedKhepera(
        World(params, seed=args.seed),
        link=LinkModel(baud=args.baud, latency=args.latency, jitter=args.jitter),
        seed=args.seed,
        fault_rate=args.fault_rate,
        fault_kinds=RECOVERABLE_FAULTS,
    )


def tcp_port(text: str) -> int:
    """`--tcp PORT`: a TCP port number, 0 for any free one."""
    port = int(text) if text.isascii() and text.isdigit() else -1
    if not 0 <= port <= MAX_TCP_PORT:
        raise BadInput(f"--tcp {text}: give a port number from 0 to {MAX_TCP_PORT} (0: any free port)")
    return port


def _start(server: PtyServer | TcpServer, args: argparse.Namespace) -> None:
    try:
        server.start()
    except OSError as exc:
        server.stop()  # releases what the server had made (its wake-up pipe)
        if isinstance(server, PtyServer):
            raise RobotFailure(f"cannot serve the simulated robot on a pseudo-terminal ({exc}): "
                               "check that /dev/pts is available") from None
        if exc.errno == errno.EADDRINUSE:
            why = "is in use by another program (or another mock-robot)"
        elif exc.errno in (errno.EACCES, errno.EPERM):
            why = "needs privileges (ports below 1024 do)"
        else:
            why = f"cannot be listened on ({exc.strerror or exc})"
        raise BadInput(f"--tcp {args.tcp}: port {server.port} on 127.0.0.1 {why}: choose another port, "
                       "or 0 for any free one") from None


def run(args: argparse.Namespace) -> int:
    port = tcp_port(args.tcp) if args.tcp is not None else None
    robot = build_robot(args)
    if args.link is not None and port is not None:
        raise BadInput("--link names a device path: use it with --pty")
    server: PtyServer | TcpServer = (
        TcpServer(robot, port=port) if port is not None else PtyServer(robot, link_path=args.link)
    )
    _start(server, args)
    where = server.url if isinstance(server, TcpServer) else server.path
    print(where, flush=True)
    print(
        f"labtool: simulated Khepera II on {where} at {args.baud} baud (8N2); Ctrl-C to stop",
        file=sys.stderr,
        flush=True,
    )
    try:
        with _stop_on_signals():
            server.wait()
    except (KeyboardInterrupt, _Stop):
        pass
    except OSError as exc:
        raise RobotFailure(f"the simulated robot stopped ({exc})") from None
    finally:
        server.stop()
    print(f"labtool: served {len(robot.log)} commands; stopped", file=sys.stderr)
    return 0
