"""A trigger-generator emulator on a pseudo-terminal: the protocol, real-timed pulses, subscribers.

:class:`DeviceLogic` is the generator's state machine (pure: a message in, replies out), shared by
the emulator and mirrored by the reference firmware in ``tools/firmware/``. :class:`TriggerEmulator`
serves it on a pty (``os.openpty``; the slave path is what a client opens, like ``/dev/ttyUSB0``),
fires pulses at the set rate against absolute deadlines (``time.perf_counter``), reports each as a
``PULSE`` line and calls in-process subscribers, the stand-in for the trigger cables to the cameras.

What it reports as a pulse's device time (``PULSE <k> <t_us>``, the trigger log) is when it really fired
that pulse, on its own clock (``time.perf_counter`` since START), as a hardware generator reports its
timer at the edge. A crystal-timed generator is microseconds behind ``k / rate``; this one, a Python timer,
is milliseconds behind on a loaded host (``pulse_times`` − schedule; benchmarks/capture.py). That
lateness is the emulator's, not a real device's, and is reported as it is: the audit notes it (every
camera still exposes on the one edge, at the time logged) and fails only a stall, an early pulse or
pulses out of order (:mod:`hmdo_geom.capture.audit`).

Fault injection (for tests and demos): ``disconnect_after`` pulls the cable (closes the pty, pulses
stop) after that many pulses; ``corrupt_replies`` flips a byte in every reply; ``silent`` never answers.

Note: a pty has no modem lines, so nothing here (or in the client) sets RTS/DTR (errno 25).
"""

from __future__ import annotations

import logging
import os
import select
import socket
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass

from hmdo_geom.capture.protocol import (
    COUNT_MAX,
    DEVICE_MODEL,
    RATE_MAX_HZ,
    RATE_MIN_HZ,
    DeviceState,
    ErrorCode,
    Message,
    ProtocolError,
    Verb,
    decode_line,
)

log = logging.getLogger(__name__)

PulseCallback = Callable[[int, float], None]


#: the emulator's ``ID?`` firmware: the suffix ``-emu`` tells a recorded session (``capture.trigger.firmware``
#: in its manifest) that its pulses came from this Python timer, not from a crystal-timed generator
EMULATOR_FIRMWARE = "1.0-emu"


def is_emulated(firmware: str) -> bool:
    """Whether a trigger's ``ID?`` firmware string is the emulator's (ends in ``-emu``)."""
    return str(firmware).endswith("-emu")


@dataclass(frozen=True, kw_only=True)
class EmulatorOptions:
    """Identity and fault injection of the emulated generator.

    Attributes
    ----------
    model, firmware, serial : str, what ``ID?`` answers
    report_pulses : bool, send a ``PULSE`` line per edge
    disconnect_after : int or None, close the link (and stop pulsing) after this many pulses
    corrupt_replies : bool, corrupt one byte of every line sent (garbage on the wire)
    corrupt_first : int, corrupt only the first this many lines sent (a burst of line noise)
    silent : bool, never answer (a port with no generator behind it)
    """

    model: str = DEVICE_MODEL
    firmware: str = EMULATOR_FIRMWARE
    serial: str = "EMU0001"
    report_pulses: bool = True
    disconnect_after: int | None = None
    corrupt_replies: bool = False
    corrupt_first: int = 0
    silent: bool = False


class DeviceLogic:
    """The generator's state machine: configuration, arming and the pulse counter.

    ``handle`` takes one decoded command and returns the reply bodies; it is pure apart from its
    own state, so the firmware's behaviour can be tested without any port.
    """

    def __init__(self, options: EmulatorOptions | None = None, *, tcp: bool = False) -> None:
        self.options = options or EmulatorOptions()
        self.tcp = tcp
        self._listener: socket.socket | None = None
        self._conn: socket.socket | None = None
        self.state = DeviceState.IDLE
        self.rate_hz = 30.0
        self.count = 1
        self.sent = 0

    def handle(self, msg: Message) -> list[Message]:
        o = self.options
        v = msg.verb
        if v is Verb.IDENTIFY:
            return [Message(verb=Verb.ID, args=(o.model, o.firmware, o.serial))]
        if v is Verb.STATUS_Q:
            return [self.status()]
        if v in (Verb.RATE, Verb.COUNT):
            if self.state is not DeviceState.IDLE:
                return [_err(ErrorCode.BUSY, f"{v} while {self.state}")]
            if v is Verb.RATE:
                r = float(msg.args[0])
                if not RATE_MIN_HZ <= r <= RATE_MAX_HZ:
                    return [_err(ErrorCode.RANGE, f"rate {msg.args[0]} outside {RATE_MIN_HZ:g}..{RATE_MAX_HZ:g}")]
                self.rate_hz = r
                return [Message(verb=Verb.OK, args=(str(v), msg.args[0]))]
            n = int(msg.args[0])
            if not 1 <= n <= COUNT_MAX:
                return [_err(ErrorCode.RANGE, f"count {n} outside 1..{COUNT_MAX}")]
            self.count = n
            return [Message(verb=Verb.OK, args=(str(v), str(n)))]
        if v is Verb.ARM:
            if self.state is DeviceState.RUNNING:
                return [_err(ErrorCode.STATE, "ARM while RUNNING")]
            self.state, self.sent = DeviceState.ARMED, 0
            return [Message(verb=Verb.OK, args=(str(v),))]
        if v is Verb.START:
            if self.state is not DeviceState.ARMED:
                return [_err(ErrorCode.STATE, f"START while {self.state} (ARM first)")]
            self.state = DeviceState.RUNNING
            return [Message(verb=Verb.OK, args=(str(v),))]
        if v is Verb.STOP:
            self.state = DeviceState.IDLE
            return [Message(verb=Verb.OK, args=(str(v), str(self.sent)))]
        return [_err(ErrorCode.UNKNOWN, f"{v} is not a command")]

    def status(self) -> Message:
        return Message(verb=Verb.STATUS, args=(str(self.state), f"{self.rate_hz:.6g}", str(self.count),
                                               str(self.sent)))


def _err(code: ErrorCode, text: str) -> Message:
    return Message(verb=Verb.ERR, args=(str(code), *text.replace("*", "x").split()))


def wait_until(deadline: float, *, spin_s: float = 0.0005) -> None:
    """Sleep until ``time.perf_counter() >= deadline``, spinning only the last ``spin_s`` seconds."""
    while True:
        left = deadline - time.perf_counter()
        if left <= 0:
            return
        time.sleep(left - spin_s if left > spin_s else 0)


class TriggerEmulator:
    """The emulated generator on a pty; use as a context manager.

    Attributes
    ----------
    port : str, what a client opens: the pty slave path (``/dev/pts/N``), or ``socket://127.0.0.1:N``
        with ``tcp=True`` (a serial-over-TCP bridge such as ser2net, one client at a time)
    logic : DeviceLogic
    pulse_times : list of float, device seconds since START of every pulse fired (when it really fired)
    """

    def __init__(self, options: EmulatorOptions | None = None, *, tcp: bool = False) -> None:
        self.options = options or EmulatorOptions()
        self.tcp = tcp
        self._listener: socket.socket | None = None
        self._conn: socket.socket | None = None
        self.logic = DeviceLogic(self.options)
        self.pulse_times: list[float] = []
        self._subscribers: list[PulseCallback] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._pulse_stop = threading.Event()
        self._pulse_thread: threading.Thread | None = None
        self._master: int | None = None
        self._slave: int | None = None
        self._reader: threading.Thread | None = None
        self.port = ""
        self._n_sent_lines = 0
        self._pulse_stop_forever = False
        self.connected = False
        self.done = threading.Event()

    # -- life cycle ---------------------------------------------------------------------------------
    def start(self) -> TriggerEmulator:
        if self.tcp:
            self._listener = socket.create_server(("127.0.0.1", 0))
            self._listener.settimeout(0.05)
            self.port = f"socket://127.0.0.1:{self._listener.getsockname()[1]}"
        else:
            self._master, self._slave = os.openpty()
            tty.setraw(self._slave)
            self.port = os.ttyname(self._slave)
            self.connected = True
        self._reader = threading.Thread(target=self._read_loop, name="trigger-emulator", daemon=True)
        self._reader.start()
        log.info("trigger emulator on %s", self.port)
        return self

    def close(self) -> None:
        self._stop.set()
        self._pulse_stop.set()
        for t in (self._pulse_thread, self._reader):
            if t is not None and t is not threading.current_thread():
                t.join(timeout=2)
        self._disconnect()
        if self._slave is not None:
            os.close(self._slave)
            self._slave = None
        if self._listener is not None:
            self._listener.close()
            self._listener = None

    def __enter__(self) -> TriggerEmulator:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def subscribe(self, callback: PulseCallback) -> None:
        """Call ``callback(index, device_time_s)`` on every pulse (from the pulse thread: keep it short)."""
        self._subscribers.append(callback)

    def pull_cable(self) -> None:
        """Fault injection: the link goes away now (pulses stop, the client reads EIO or EOF)."""
        self._pulse_stop.set()
        self._pulse_stop_forever = True
        self._disconnect()

    # -- internals ----------------------------------------------------------------------------------
    def _disconnect(self) -> None:
        with self._lock:
            if self._conn is not None:
                self._conn.close()
                self._conn = None
            elif self._master is not None:
                os.close(self._master)
            self._master = None
            self.connected = False

    def _send(self, msg: Message) -> None:
        if self.options.silent:
            return
        line = msg.encode()
        self._n_sent_lines += 1
        if self.options.corrupt_replies or self._n_sent_lines <= self.options.corrupt_first:
            b = bytearray(line)
            b[0] ^= 0x20
            line = bytes(b)
        with self._lock:
            if self._master is None:
                return
            try:
                os.write(self._master, line)
            except OSError as exc:
                log.debug("emulator write failed: %s", exc)

    def _accept(self) -> bool:
        """TCP: wait for a client (False when stopping or the cable was pulled)."""
        while not self._stop.is_set() and self._listener is not None and not self._pulse_stop_forever:
            try:
                conn, _ = self._listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return False
            with self._lock:
                self._conn, self._master, self.connected = conn, conn.fileno(), True
            return True
        return False

    def _read_loop(self) -> None:
        buf = b""
        while not self._stop.is_set():
            fd = self._master
            if fd is None:
                if self.tcp and self._accept():
                    buf = b""
                    continue
                return
            try:
                ready, _, _ = select.select([fd], [], [], 0.05)
                if not ready:
                    continue
                chunk = os.read(fd, 1024)
            except (OSError, ValueError):
                return
            if not chunk:
                if self.tcp:  # the client hung up: wait for the next one
                    self._disconnect()
                continue
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                if line.strip():
                    self._on_line(line)
            if len(buf) > 4096:
                buf = b""

    def _on_line(self, line: bytes) -> None:
        try:
            msg = decode_line(line)
        except ProtocolError as exc:
            code = ErrorCode.CHECKSUM if b"*" in line else ErrorCode.UNKNOWN
            self._send(_err(code, str(exc)[:60]))
            return
        was = self.logic.state
        for reply in self.logic.handle(msg):
            self._send(reply)
        if msg.verb is Verb.START and self.logic.state is DeviceState.RUNNING and was is DeviceState.ARMED:
            self._pulse_stop.clear()
            self.done.clear()
            self._pulse_thread = threading.Thread(target=self._pulse_loop, name="trigger-pulses", daemon=True)
            self._pulse_thread.start()
        elif msg.verb is Verb.STOP:
            self._pulse_stop.set()

    def _pulse_loop(self) -> None:
        logic = self.logic
        period = 1.0 / logic.rate_hz
        self.pulse_times = []
        t0 = time.perf_counter()
        for k in range(logic.count):
            wait_until(t0 + k * period)
            if self._pulse_stop.is_set():
                break
            t = time.perf_counter() - t0
            self.pulse_times.append(t)
            logic.sent = k + 1
            for cb in self._subscribers:
                try:
                    cb(k, t)
                except Exception:  # a subscriber's bug must not stop the trigger
                    log.exception("pulse subscriber failed at pulse %d", k)
            if self.options.report_pulses:
                self._send(Message(verb=Verb.PULSE, args=(str(k), str(round(t * 1e6)))))
            if self.options.disconnect_after is not None and k + 1 >= self.options.disconnect_after:
                log.info("emulator: cable pulled after %d pulses", k + 1)
                self.pull_cable()
                break
        else:
            logic.state = DeviceState.IDLE  # idle before DONE goes out: a STATUS after DONE never reads RUNNING
            self._send(Message(verb=Verb.DONE, args=(str(logic.sent),)))
        logic.state = DeviceState.IDLE
        self.done.set()
