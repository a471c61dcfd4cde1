"""pyserial URL handler `replay://NAME` (see the package's docstring)."""

from __future__ import annotations

from serial.serialutil import PortNotOpenError, SerialBase, SerialException, SerialTimeoutException

from drivers.wire_log import PORT, RECEIVED, SENT
from wire_replay import ReplayMismatch, Transcript, lookup


class Serial(SerialBase):
    def __init__(self, *args: object, **kwargs: object) -> None:
        self._state: Transcript | None = None
        super().__init__(*args, **kwargs)

    def open(self) -> None:
        state = lookup(str(self._port))
        chunk = state.current
        if chunk is not None and chunk.direction == PORT and chunk.text.startswith("open"):
            state.take()
        self._state = state
        self.is_open = True

    def close(self) -> None:
        state, self._state = self._state, None
        self.is_open = False
        chunk = state.current if state is not None else None
        if state is not None and chunk is not None and chunk.direction == PORT and chunk.text == "close":
            state.take()

    def _reconfigure_port(self, *args: object, **kwargs: object) -> None:
        pass

    def _live(self) -> Transcript:
        if not self.is_open or self._state is None:
            raise PortNotOpenError()
        state = self._state
        chunk = state.current
        if chunk is not None and chunk.direction == PORT and chunk.text.startswith("lost"):
            state.take()
            raise SerialException(5, f"the recorded port was {chunk.text}")
        return state

    def _due_bytes(self, state: Transcript) -> bytes:
        """What the robot has sent by now: the robot's chunks from here up to one not yet due."""
        out = bytearray()
        now = state.clock.now()
        recorded, replayed = state.anchor
        for k in range(state.pos, len(state.chunks)):
            chunk = state.chunks[k]
            if chunk.direction != RECEIVED or now < replayed + chunk.t - recorded - 1e-9:
                break
            out += chunk.data[state.partial :] if k == state.pos else chunk.data
        return bytes(out)

    def _consume(self, state: Transcript, n: int) -> None:
        while n > 0:
            chunk = state.current
            assert chunk is not None
            take = min(n, len(chunk.data) - state.partial)
            state.partial += take
            n -= take
            if state.partial >= len(chunk.data):
                state.take()

    @property
    def in_waiting(self) -> int:
        return len(self._due_bytes(self._live()))

    def read(self, size: int = 1) -> bytes:
        state = self._live()
        clock = state.clock
        deadline = clock.now() + (self._timeout or 0.0)
        while True:
            data = self._due_bytes(state)[:size]
            if data:
                self._consume(state, len(data))
                return data
            chunk = state.current
            now = clock.now()
            if now >= deadline:
                return b""
            wait = deadline - now
            if chunk is not None and chunk.direction == RECEIVED:
                wait = min(wait, max(state.due(chunk) - now, 0.0))
            clock.sleep(max(wait, 1e-6))

    def write(self, data: bytes) -> int:
        state = self._live()
        data = bytes(data)
        chunk = state.current
        if chunk is not None and chunk.direction == PORT and chunk.text == "write blocked":
            state.take()
            raise SerialTimeoutException("Write timeout (as recorded)")
        offset = 0
        while offset < len(data):
            chunk = state.current
            if chunk is None or chunk.direction != SENT:
                got = "the end" if chunk is None else f"{chunk.direction} {chunk.data or chunk.text!r}"
                raise ReplayMismatch(
                    f"the driver wrote {data!r} where the recording has {got} ({state.where()})"
                )
            expected = chunk.data[state.partial :]
            part = data[offset : offset + len(expected)]
            if not expected.startswith(part):
                raise ReplayMismatch(
                    f"the driver wrote {data!r} where the recording has {chunk.data!r} ({state.where()})"
                )
            state.partial += len(part)
            offset += len(part)
            if state.partial >= len(chunk.data):
                state.take()
        state.writes.append(data)
        return len(data)

    def reset_input_buffer(self) -> None:
        self._live()

    def reset_output_buffer(self) -> None:
        self._live()

    def flush(self) -> None:
        self._live()

    @property
    def cts(self) -> bool:
        return True

    @property
    def dsr(self) -> bool:
        return True

    @property
    def ri(self) -> bool:
        return False

    @property
    def cd(self) -> bool:
        return True

    def _update_rts_state(self) -> None:
        pass

    def _update_dtr_state(self) -> None:
        pass

    def _update_break_state(self) -> None:
        pass
