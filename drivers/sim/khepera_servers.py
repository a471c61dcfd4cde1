"""Serve a simulated Khepera II on a pseudo-terminal or on TCP, in real time.

`PtyServer` makes a pseudo-terminal whose slave end behaves like the robot's
serial port: `KheperaII('/dev/pts/N')`, minicom, picocom or screen can open it.
`TcpServer` listens on 127.0.0.1 for `socket://127.0.0.1:PORT`. Both run the
same loop in a background thread around `SimulatedKhepera.receive/poll`, so
the robot's replies leave at the instant its link model says, on the wall clock.

Pseudo-terminal details that matter: the slave is put in raw mode at once
(otherwise the line discipline would echo the host's commands back to it and
the robot would read its own replies), and the server keeps its own slave
descriptor open so that a client closing and reopening the port is not a
hang-up. The client's line speed is read back from the terminal settings, so a
host at the wrong baud rate gets noise, as from a real robot.

A disconnect fault closes the master (the client sees an I/O error, as when a
USB adapter is pulled) and, after the outage, creates a new pseudo-terminal;
with `link_path` a symbolic link follows it, playing the part of a stable
device name (udev's /dev/serial/by-id/...), so a driver can reopen the port.
"""

from __future__ import annotations

import contextlib
import os
import select
import socket
import termios
import threading
import tty
from pathlib import Path
from typing import Self

from drivers.sim.khepera import LinkDown, SimulatedKhepera

_TICK = 0.05  # s: longest sleep of the server loop when nothing is due
# What a second TCP client reads before it is closed: one cable, one host.
# (Not naming the robot: a line with the word KHEPERA reads as the reset banner.)
BUSY_LINE = b"busy: another client is connected to this simulated robot; try again once it has left\r\n"
_REFUSED_LINGER = 2.0  # s a refused client has to read the busy line and close its end

_BAUD_CONSTANTS = {
    getattr(termios, f"B{rate}"): rate
    for rate in (1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400)
    if hasattr(termios, f"B{rate}")
}


class _Server:
    """The real-time loop shared by both transports."""

    def __init__(self, robot: SimulatedKhepera) -> None:
        self.robot = robot
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._wake_r, self._wake_w = os.pipe()
        self._thread: threading.Thread | None = None

    # subclass hooks
    def _setup(self) -> None: ...
    def _teardown(self) -> None: ...
    def _fds(self) -> list[int]: ...
    def _on_readable(self, fd: int) -> None: ...
    def _send(self, data: bytes) -> None: ...
    def _tend_link(self) -> None: ...

    def start(self) -> Self:
        self._setup()
        self._thread = threading.Thread(target=self._run, name=type(self).__name__, daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"x")
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self._teardown()
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def wait(self) -> None:
        """Block until stopped (or the loop failed; then raise its error)."""
        while self._thread is not None and self._thread.is_alive():
            self._thread.join(timeout=0.2)
        if self.error is not None:
            raise self.error

    def _run(self) -> None:
        clock = self.robot.clock
        try:
            while not self._stop.is_set():
                self._tend_link()
                now = clock.now()
                due = self.robot.next_due()
                timeout = _TICK if due is None else min(_TICK, max(0.0, due - now))
                ready, _, _ = select.select([*self._fds(), self._wake_r], [], [], timeout)
                for fd in ready:
                    if fd != self._wake_r:
                        self._on_readable(fd)
                out = self.robot.poll(clock.now())
                if out:
                    self._send(out)
        except BaseException as exc:  # reported by wait(); a silent dead thread would look like a dead robot
            self.error = exc


class PtyServer(_Server):
    """The robot behind a pseudo-terminal; `path` is what a serial program opens."""

    def __init__(self, robot: SimulatedKhepera, *, link_path: str | Path | None = None) -> None:
        super().__init__(robot)
        self.link_path = Path(link_path) if link_path is not None else None
        self._master: int | None = None
        self._slave: int | None = None
        self._tty_path = ""
        self._generation = 0

    @property
    def path(self) -> str:
        return str(self.link_path) if self.link_path is not None else self._tty_path

    @property
    def tty_path(self) -> str:
        """The current /dev/pts/N (changes after a simulated disconnect)."""
        return self._tty_path

    def _setup(self) -> None:
        self._open_pty()

    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        attrs = termios.tcgetattr(slave)
        speed = getattr(termios, f"B{self.robot.link.baud}")
        attrs[4] = attrs[5] = speed
        attrs[2] |= termios.CSTOPB  # 2 stop bits, as the robot: a terminal that keeps them is right
        termios.tcsetattr(slave, termios.TCSANOW, attrs)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self._tty_path = os.ttyname(slave)
        if self.link_path is not None:
            tmp = self.link_path.with_name(self.link_path.name + ".new")
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
            os.symlink(self._tty_path, tmp)
            os.replace(tmp, self.link_path)
        self._generation = self.robot.connect()

    def _close_pty(self) -> None:
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None

    def _teardown(self) -> None:
        self._close_pty()
        if self.link_path is not None:
            with contextlib.suppress(FileNotFoundError):
                self.link_path.unlink()

    def _fds(self) -> list[int]:
        return [] if self._master is None else [self._master]

    def _client_baud(self) -> int | None:
        try:
            attrs = termios.tcgetattr(self._slave)
        except (termios.error, OSError, TypeError):
            return None
        return _BAUD_CONSTANTS.get(attrs[5])

    def _on_readable(self, fd: int) -> None:
        try:
            data = os.read(fd, 4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            return  # EIO: no slave open (cannot happen while we hold one)
        if data:
            self.robot.receive(data, self.robot.clock.now(), baud=self._client_baud())

    def _send(self, data: bytes) -> None:
        if self._master is None:
            return
        # Nobody reading the port: the bytes are lost, as from a real robot's UART.
        with contextlib.suppress(BlockingIOError, OSError):
            os.write(self._master, data)

    def _tend_link(self) -> None:
        robot = self.robot
        if self._master is not None and robot.generation != self._generation:
            self._close_pty()  # the client sees EIO: the cable was pulled
            if self.link_path is not None:
                # The device name goes too, as udev's does: a stale link could otherwise
                # lead to whichever pseudo-terminal the kernel hands out next under that number.
                with contextlib.suppress(FileNotFoundError):
                    self.link_path.unlink()
        if self._master is None and robot.clock.now() >= robot.down_until:
            self._open_pty()


class TcpServer(_Server):
    """The robot on 127.0.0.1:port (port 0: any free port); one client at a time.

    A second client, while one is connected, reads `BUSY_LINE` and is closed (it
    is not reset: its end is shut down only after the line, and closed once the
    client closes or after `_REFUSED_LINGER`). When a client leaves, replies
    still on their way to it are dropped: the next client never reads them.
    """

    def __init__(self, robot: SimulatedKhepera, port: int = 0, host: str = "127.0.0.1") -> None:
        if not 0 <= port <= 65535:
            raise ValueError(f"a TCP port is from 0 to 65535, got {port}")
        super().__init__(robot)
        self.host = host
        self.port = port
        self._listener: socket.socket | None = None
        self._client: socket.socket | None = None
        self._refused: dict[socket.socket, float] = {}  # refused clients, until when they may linger
        self._generation = 0

    @property
    def url(self) -> str:
        return f"socket://{self.host}:{self.port}"

    def _setup(self) -> None:
        self._listen()

    def _listen(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((self.host, self.port))
            s.listen(1)
            s.setblocking(False)
        except OSError:
            s.close()
            raise
        self.port = s.getsockname()[1]
        self._listener = s

    def _drop_client(self) -> None:
        if self._client is not None:
            with contextlib.suppress(OSError):
                self._client.close()
            self._client = None
            self.robot.disconnect()  # what was on its way to this client is not the next one's

    def _teardown(self) -> None:
        self._drop_client()
        for conn in list(self._refused):
            self._close_refused(conn)
        if self._listener is not None:
            with contextlib.suppress(OSError):
                self._listener.close()
            self._listener = None

    def _fds(self) -> list[int]:
        # The client first: a client that left is dropped before a new one is accepted.
        fds = [] if self._client is None else [self._client.fileno()]
        fds += [conn.fileno() for conn in self._refused]
        if self._listener is not None:
            fds.append(self._listener.fileno())
        return fds

    def _client_left(self) -> bool:
        """Whether the client has closed its end (checked before refusing a new one as busy)."""
        assert self._client is not None
        try:
            return self._client.recv(1, socket.MSG_PEEK) == b""
        except (BlockingIOError, InterruptedError):
            return False
        except OSError:
            return True

    def _refuse(self, conn: socket.socket) -> None:
        """Tell a second client that the robot is taken, then close without resetting it."""
        try:
            conn.setblocking(False)
            conn.send(BUSY_LINE)  # a fresh socket's buffer takes one short line at once
            conn.shutdown(socket.SHUT_WR)
        except OSError:
            conn.close()
            return
        # Closing now, with bytes from the client unread, would send a reset that can destroy
        # the line before it is read: wait for the client to close its end (or the linger time).
        self._refused[conn] = self.robot.clock.now() + _REFUSED_LINGER

    def _close_refused(self, conn: socket.socket) -> None:
        self._refused.pop(conn, None)
        with contextlib.suppress(OSError):
            conn.close()

    def _on_readable(self, fd: int) -> None:
        refused = next((c for c in self._refused if c.fileno() == fd), None)
        if refused is not None:
            try:
                data = refused.recv(4096)  # whatever it sends is discarded
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                data = b""
            if not data:
                self._close_refused(refused)
            return
        if self._listener is not None and fd == self._listener.fileno():
            try:
                conn, _ = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            if self._client is not None and self._client_left():
                self._drop_client()
            if self._client is not None:
                self._refuse(conn)  # one cable, one host
                return
            try:
                self._generation = self.robot.connect()
            except LinkDown:
                conn.close()
                return
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._client = conn
            return
        if self._client is not None and fd == self._client.fileno():
            try:
                data = self._client.recv(4096)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                data = b""
            if not data:
                self._drop_client()
                return
            self.robot.receive(data, self.robot.clock.now())

    def _send(self, data: bytes) -> None:
        if self._client is None:
            return
        with contextlib.suppress(BlockingIOError, OSError):
            self._client.send(data)

    def _tend_link(self) -> None:
        robot = self.robot
        now = robot.clock.now()
        for conn, until in list(self._refused.items()):
            if now >= until:
                self._close_refused(conn)
        if robot.generation != self._generation and self._client is not None:
            self._drop_client()
        down = robot.clock.now() < robot.down_until
        if down and self._listener is not None:
            self._listener.close()  # refused connections while the cable is out
            self._listener = None
        elif not down and self._listener is None:
            self._listen()
