"""A simulated Khepera II: the robot's firmware over the simulated world, behind a modelled serial link.

It exists so that every test exercises the real driver (`drivers.khepera`)
end to end. The firmware part parses commands with `protocols.khepera` (the
same module the driver encodes with) and answers exactly as the robot does:
values in lower-case replies, bare letters for setters, `Command not found`,
`z,Protocol error`, and its banner after a reset. The link part models what a
serial cable does to timing -- a fixed processing latency plus jitter, and the
wire time of every byte at the baud rate (8N2: 11 bits a byte) -- and injects
faults on request: a dropped reply, garbled bytes, a garbled command, a stall,
a disconnect, a reset.

Time is explicit: transports call `receive(data, t)` when bytes arrive and
`poll(t)` for the bytes due by `t`, and `next_due()` says when to call again.
The world is advanced to the instant each command is processed, never to "now",
so the same robot runs in step with the wall clock behind a pseudo-terminal or a
TCP socket (drivers/sim/khepera_servers.py) and far faster than real time
behind the in-process `sim://` transport with a `SimulatedClock`
(drivers/sim/protocol_sim.py). Tests read `truth()`, `log` and `faults`.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from drivers.clock import Clock, MonotonicClock
from drivers.sim.world import World, WorldParams
from protocols.khepera import (
    BAUD_RATES,
    COMMAND_NOT_FOUND,
    PROTOCOL_ERROR,
    Ack,
    Ambient,
    Command,
    Counters,
    GarbledLine,
    InvalidArgument,
    LineFramer,
    LineTooLong,
    MotionStatus,
    Proximity,
    ReadAmbient,
    ReadCounters,
    ReadMotionStatus,
    ReadProximity,
    ReadSpeed,
    ReadVersion,
    Reply,
    SetCounters,
    SetLed,
    SetPositionPid,
    SetPositionTargets,
    SetProfile,
    SetSpeed,
    SetSpeedPid,
    UnknownCommand,
    Version,
    WheelMotion,
    WheelSpeeds,
    encode_line,
    encode_reply,
    parse_command,
    wire_time,
)

# What the ROM prints after a reset. The first words are the ones the note
# records; the rest is our own filler of a plausible length.
BANNER = (
    "ROM of minirobot KHEPERA II version 5.01 (simulated)",
    "K-Team S.A., serial protocol ready",
)
DEFAULT_VERSION = ("5.01", "5.00")
# K-Team defaults (docs/background/khepera-protocol.md).
DEFAULT_PROFILE = (20, 64, 20, 64)
DEFAULT_SPEED_PID = (3800, 800, 100)
DEFAULT_POSITION_PID = (3000, 20, 4000)
# One speed unit is one pulse per 10 ms; J accelerations are (pulse/256) per (10 ms)^2.
_PULSES_PER_S_PER_UNIT = 100.0
_PULSES_PER_S2_PER_ACC_UNIT = 1e4 / 256.0


class Fault(StrEnum):
    DROP = "drop"  # the reply is lost on the wire (the command took effect)
    GARBLE = "garble"  # bytes of the reply get their high bit set (noise, framing errors)
    GARBLE_COMMAND = "garble_command"  # the command is corrupted before the robot parses it
    STALL = "stall"  # the robot stops answering for a while, then answers everything queued
    DISCONNECT = "disconnect"  # the link goes away (adapter unplugged) and comes back later
    RESET = "reset"  # the robot restarts: motors stop, counters zero, banner after boot


# Random faults: those a driver is expected to recover from without operator action.
RECOVERABLE_FAULTS = (Fault.DROP, Fault.GARBLE, Fault.GARBLE_COMMAND, Fault.STALL)


class LinkDown(Exception):
    """A transport tried to connect while the simulated link is unplugged."""


@dataclass(frozen=True)
class LinkModel:
    """Timing of the simulated serial link."""

    baud: int = 38400
    latency: float = 0.002  # s the firmware takes to process a command
    jitter: float = 0.001  # s, uniform extra processing time in [0, jitter)

    def __post_init__(self) -> None:
        if self.baud not in BAUD_RATES:
            raise ValueError(f"baud must be one of {BAUD_RATES}")
        if self.latency < 0 or self.jitter < 0:
            raise ValueError("latency and jitter must be >= 0")


@dataclass
class CommandRecord:
    """One line the robot received, and what became of it."""

    t_received: float  # the line's last byte reached the robot
    line: str  # as received; bytes outside ASCII shown as \\xNN
    t_processed: float | None = None  # when the firmware acted (None while queued)
    reply: bytes | None = None  # what was put on the wire (after any garbling); None: nothing
    fault: Fault | None = None


@dataclass(frozen=True)
class FaultRecord:
    t: float
    kind: Fault
    line: str  # the command it hit
    duration: float = 0.0


@dataclass(frozen=True)
class Truth:
    """The simulated robot's ground truth at time `t`."""

    t: float
    pose: tuple[float, float, float]  # x, y, theta (unwrapped) of the axle midpoint
    counts: tuple[int, int]  # the robot's (left, right) 32-bit counters
    wheel_angles: tuple[float, float]  # true continuous shaft angles, rad
    wheel_speeds: tuple[float, float]  # rad/s
    leds: tuple[bool, bool]
    params: WorldParams


@dataclass
class _Pending:
    t_process: float
    line: str | GarbledLine | LineTooLong
    record: CommandRecord
    fault: Fault | None
    duration: float
    orphan: bool = False  # the host that sent it left: the command takes effect, its reply goes nowhere


@dataclass
class _Firmware:
    """The robot's state that commands change, apart from the world itself."""

    leds: list[bool] = field(default_factory=lambda: [False, False])
    profile: tuple[int, int, int, int] = DEFAULT_PROFILE
    speed_pid: tuple[int, int, int] = DEFAULT_SPEED_PID
    position_pid: tuple[int, int, int] = DEFAULT_POSITION_PID
    mode: str = "speed"
    target_speed: tuple[int, int] = (0, 0)
    target_counts: tuple[int, int] = (0, 0)


class SimulatedKhepera:
    """A Khepera II with its firmware, its world and its serial link.

    Thread-safe: a transport thread and a test may call it at once.
    """

    def __init__(
        self,
        world: World | None = None,
        *,
        clock: Clock | None = None,
        link: LinkModel | None = None,
        seed: int | None = None,
        fault_rate: float = 0.0,
        fault_kinds: tuple[Fault, ...] = RECOVERABLE_FAULTS,
        stall_duration: float = 0.4,
        disconnect_duration: float = 0.5,
        boot_time: float = 0.3,
        version: tuple[str, str] = DEFAULT_VERSION,
        log_size: int = 200_000,
        number_format: str = "%d",
    ) -> None:
        if not 0.0 <= fault_rate <= 1.0:
            raise ValueError("fault_rate must be in [0, 1]")
        self.clock: Clock = clock or MonotonicClock()
        self.world = world or World(seed=seed, t0=self.clock.now())
        self.link = link or LinkModel()
        self.fault_rate = fault_rate
        self.fault_kinds = tuple(Fault(k) for k in fault_kinds)
        self.stall_duration = stall_duration
        self.disconnect_duration = disconnect_duration
        self.boot_time = boot_time
        self.version = version
        self.number_format = number_format  # the firmware's printf for numbers: K-Team's "%d"
        self.log: deque[CommandRecord] = deque(maxlen=log_size)
        self.faults: list[FaultRecord] = []
        self._rng = np.random.default_rng(seed)
        self._lock = threading.RLock()
        self._fw = _Firmware()
        self._framer = LineFramer()
        self._injected: deque[tuple[Fault, float | None]] = deque()
        self._pending: deque[_Pending] = deque()
        self._outbox: deque[tuple[float, bytes]] = deque()
        self._rx_free = -math.inf  # when the robot's receiver finishes the bytes already sent
        self._tx_free = -math.inf  # when its transmitter is free again
        self._busy_until = -math.inf  # when the firmware finishes the queued commands
        self._boot_until = -math.inf
        self._generation = 0
        self._down_until = -math.inf
        tpr = self.world.params.ticks_per_rev
        self._rad_per_tick = 2.0 * math.pi / tpr
        self.speed_unit = _PULSES_PER_S_PER_UNIT * self._rad_per_tick  # rad/s per D unit

    # ------------------------------------------------------------------ test API

    def inject(self, kind: Fault | str, *, duration: float | None = None, count: int = 1) -> None:
        """Make the next `count` commands the robot processes suffer `kind`.

        `duration` applies to stalls and disconnects (defaults: `stall_duration`,
        `disconnect_duration`).
        """
        with self._lock:
            for _ in range(count):
                self._injected.append((Fault(kind), duration))

    def truth(self) -> Truth:
        """Ground truth now: the world is advanced to the clock's present first."""
        with self._lock:
            self.world.advance_to(self.clock.now())
            return self._truth()

    def _truth(self) -> Truth:
        w = self.world
        return Truth(
            t=w.t,
            pose=w.pose(),
            counts=w.counts(),
            wheel_angles=w.wheel_angles(),
            wheel_speeds=w.wheel_speeds(),
            leds=(self._fw.leds[0], self._fw.leds[1]),
            params=w.params,
        )

    def pose_at(self, t: float) -> tuple[float, float, float]:
        """The true pose at time t, under the robot's lock: what a simulated camera photographs.

        A camera thread may ask while a transport thread drives the world, so
        the world is only ever touched under this lock.
        """
        with self._lock:
            return self.world.pose_at(t)

    def received(self) -> list[str]:
        """The lines the robot received, in order (the command log as text)."""
        with self._lock:
            return [r.line for r in self.log]

    # ------------------------------------------------------------------ link (transports)

    @property
    def generation(self) -> int:
        """Changes whenever the link is cut; a transport holding an older one is disconnected."""
        return self._generation

    @property
    def down_until(self) -> float:
        return self._down_until

    def connect(self, t: float | None = None) -> int:
        """A host end attaches. Bytes the robot sent with nobody listening are gone."""
        with self._lock:
            t = self.clock.now() if t is None else t
            if t < self._down_until:
                raise LinkDown(f"link down for {self._down_until - t:.3f} s more")
            self._generation += 1
            self._outbox.clear()
            self._framer.reset()
            return self._generation

    def disconnect(self) -> None:
        """The host end detached (a TCP client left): replies on their way to it are dropped.

        Commands it sent that are still being processed take effect -- a stop sent
        just before leaving still stops the robot -- but their replies go nowhere,
        so the next host to connect never reads an answer to someone else's command.
        """
        with self._lock:
            self._outbox.clear()
            self._framer.reset()
            for pending in self._pending:
                pending.orphan = True

    def receive(self, data: bytes, t: float, baud: int | None = None) -> None:
        """Bytes from the host reached the robot's end of the cable at `t`.

        `baud` is the host's line speed when the transport knows it; a mismatch
        turns everything into noise both ways, as on a real UART.
        """
        with self._lock:
            if baud is not None and baud != self.link.baud:
                self._answer_noise(data, t)
                return
            for item in self._framer.feed(data):
                self._queue_line(item, t)

    def poll(self, t: float) -> bytes:
        """Process what is due by `t`; return the bytes that have fully arrived at the host by `t`."""
        with self._lock:
            while self._pending and self._pending[0].t_process <= t:
                self._process(self._pending.popleft())
            out = bytearray()
            while self._outbox and self._outbox[0][0] <= t:
                out += self._outbox.popleft()[1]
            return bytes(out)

    def next_due(self) -> float | None:
        """When `poll` next has something to do, or None."""
        with self._lock:
            times = []
            if self._pending:
                times.append(self._pending[0].t_process)
            if self._outbox:
                times.append(self._outbox[0][0])
            return min(times) if times else None

    def power_on(self, t: float | None = None) -> None:
        """Start as after switching on: the banner follows the boot time."""
        with self._lock:
            self._reset(self.clock.now() if t is None else t)

    # ------------------------------------------------------------------ scheduling

    def _queue_line(self, item: str | GarbledLine | LineTooLong, t: float) -> None:
        raw_len = len(item) if isinstance(item, str) else (
            len(item.raw) if isinstance(item, GarbledLine) else item.discarded
        )
        # The host's UART needs the wire time to deliver the line (and its terminator).
        t_in = max(t, self._rx_free) + wire_time(raw_len + 1, self.link.baud)
        self._rx_free = t_in
        text = item if isinstance(item, str) else (
            item.raw.decode("latin-1").encode("unicode_escape").decode("ascii")
            if isinstance(item, GarbledLine) else f"<{item.discarded} bytes without a line end>"
        )
        record = CommandRecord(t_received=t_in, line=text)
        self.log.append(record)
        fault, duration = self._draw_fault()
        t_process = max(t_in, self._busy_until) + self.link.latency + self._jitter()
        if fault is Fault.STALL:
            duration = self.stall_duration if duration is None else duration
            t_process += duration
        self._busy_until = t_process
        self._pending.append(_Pending(t_process, item, record, fault, duration or 0.0))

    def _draw_fault(self) -> tuple[Fault | None, float | None]:
        if self._injected:
            return self._injected.popleft()
        if self.fault_rate > 0 and self.fault_kinds and self._rng.random() < self.fault_rate:
            return self.fault_kinds[int(self._rng.integers(len(self.fault_kinds)))], None
        return None, None

    def _jitter(self) -> float:
        return float(self._rng.random()) * self.link.jitter if self.link.jitter else 0.0

    def _send(self, data: bytes, t: float) -> None:
        start = max(t, self._tx_free)
        done = start + wire_time(len(data), self.link.baud)
        self._tx_free = done
        self._outbox.append((done, data))

    def _answer_noise(self, data: bytes, t: float) -> None:
        # A UART at the wrong speed sees framing errors: the robot answers (or not)
        # with bytes the host cannot read. Keep one line end so the host sees
        # unreadable lines rather than silence.
        self.log.append(CommandRecord(t_received=t, line=f"<{len(data)} bytes at the wrong baud rate>"))
        noise = bytearray(self._rng.integers(0x80, 0x100, size=len(data) + 4, dtype=np.uint8).tobytes())
        noise[-1] = 0x0A
        self._send(bytes(noise), t + self.link.latency)

    # ------------------------------------------------------------------ processing

    def _process(self, p: _Pending) -> None:
        t = p.t_process
        rec = p.record
        rec.t_processed = t
        rec.fault = p.fault
        if t < self._boot_until:
            return  # still booting: the ROM is not listening yet
        if p.fault is not None:
            self.faults.append(FaultRecord(t, p.fault, rec.line, p.duration))
        if p.fault is Fault.RESET:
            self._reset(t)
            return
        if p.fault is Fault.DISCONNECT:
            duration = self.disconnect_duration if p.duration == 0.0 else p.duration
            self._cut(t, duration)
            return
        line = p.line
        if p.fault is Fault.GARBLE_COMMAND:
            line = self._garble_command(line)
        reply = self._firmware(line, t)
        if reply is None or p.orphan:
            return
        if p.fault is Fault.DROP:
            return
        if p.fault is Fault.GARBLE:
            reply = self._garble(reply)
        rec.reply = reply
        self._send(reply, t)

    def _garble(self, data: bytes) -> bytes:
        out = bytearray(data)
        hits = min(len(out), 1 + int(self._rng.integers(2)))
        for i in self._rng.choice(len(out), size=hits, replace=False):
            out[int(i)] ^= 0x80
        return bytes(out)

    def _garble_command(self, line: str | GarbledLine | LineTooLong) -> str | GarbledLine | LineTooLong:
        if not isinstance(line, str) or not line:
            return line
        raw = bytearray(line.encode("ascii"))
        raw[int(self._rng.integers(len(raw)))] ^= 0x80
        return GarbledLine(bytes(raw))

    def _cut(self, t: float, duration: float) -> None:
        self._generation += 1
        self._down_until = t + duration
        self._pending.clear()
        self._outbox.clear()
        self._framer.reset()

    def _reset(self, t: float) -> None:
        self.world.advance_to(t)
        self.world.stop()
        self.world.set_counts(0, 0)
        self._fw = _Firmware()
        self._pending.clear()
        self._outbox.clear()
        self._framer.reset()
        self._boot_until = t + self.boot_time
        self._tx_free = self._boot_until
        for text in BANNER:
            self._send(encode_line(text), self._boot_until)

    def _firmware(self, item: str | GarbledLine | LineTooLong, t: float) -> bytes | None:
        """The robot's answer to one received line, with its side effects on the world at `t`."""
        if isinstance(item, LineTooLong):
            return encode_line(COMMAND_NOT_FOUND)
        text = item if isinstance(item, str) else item.raw.decode("latin-1")
        try:
            command = parse_command(text)
        except UnknownCommand:
            return encode_line(COMMAND_NOT_FOUND)
        except InvalidArgument:
            return encode_line(PROTOCOL_ERROR)
        self.world.advance_to(t)
        reply = self._execute(command)
        return encode_reply(reply, self.number_format)

    def _execute(self, c: Command) -> Reply:
        """One branch per command, like the firmware's own dispatch."""
        w, fw, k = self.world, self._fw, self._rad_per_tick
        if isinstance(c, ReadVersion):
            return Version(*self.version)
        if isinstance(c, SetSpeed):
            fw.mode, fw.target_speed = "speed", (c.left, c.right)
            w.set_wheel_speeds(c.left * self.speed_unit, c.right * self.speed_unit)
        elif isinstance(c, ReadSpeed):
            left, right = (self._measured_units(s) for s in w.wheel_speeds())
            return WheelSpeeds(left, right)
        elif isinstance(c, SetCounters):
            w.set_counts(c.left, c.right)
        elif isinstance(c, ReadCounters):
            return Counters(*w.counts())
        elif isinstance(c, SetPositionTargets):
            fw.mode, fw.target_counts = "position", (c.left, c.right)
            max_l, acc_l, max_r, acc_r = fw.profile
            # The world drives both wheels with one profile; use the slower of the two.
            max_speed = min(max_l, max_r) * self.speed_unit
            accel = min(acc_l, acc_r) * _PULSES_PER_S2_PER_ACC_UNIT * k
            w.set_position_targets(c.left * k, c.right * k, max_speed, accel)
        elif isinstance(c, SetProfile):
            fw.profile = (c.max_left, c.acc_left, c.max_right, c.acc_right)
        elif isinstance(c, ReadMotionStatus):
            return self._motion_status()
        elif isinstance(c, SetLed):
            fw.leds[c.led] = {0: False, 1: True, 2: not fw.leds[c.led]}[c.action]
        elif isinstance(c, ReadProximity):
            # Nothing near the robot on an empty floor: a small noisy floor reading.
            return Proximity(tuple(int(v) for v in self._rng.integers(0, 30, size=8)))
        elif isinstance(c, ReadAmbient):
            return Ambient(tuple(int(v) for v in self._rng.integers(470, 491, size=8)))
        elif isinstance(c, SetSpeedPid):
            fw.speed_pid = (c.kp, c.ki, c.kd)
        elif isinstance(c, SetPositionPid):
            fw.position_pid = (c.kp, c.ki, c.kd)
        return Ack(c.letter)

    def _measured_units(self, speed: float) -> int:
        # The robot measures speed over 10 ms windows: quantised, with a pulse of noise.
        return round(speed / self.speed_unit + float(self._rng.normal(0.0, 0.5)))

    def _motion_status(self) -> MotionStatus:
        fw, w = self._fw, self.world
        wheels = []
        if fw.mode == "position":
            reached = w.position_reached()
            counts = w.counts()
            for i in range(2):
                wheels.append(WheelMotion(reached[i], 0, fw.target_counts[i] - counts[i]))
        else:
            for i, speed in enumerate(w.wheel_speeds()):
                err = fw.target_speed[i] - round(speed / self.speed_unit)
                wheels.append(WheelMotion(abs(err) <= 1, 1, err))
        return MotionStatus(wheels[0], wheels[1])
