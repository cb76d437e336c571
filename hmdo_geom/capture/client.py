"""A pyserial client for the trigger generator: any port or URL, timeouts, retries, clear errors.

``port`` is anything :func:`serial.serial_for_url` opens: ``/dev/ttyUSB0``, ``/dev/rfcomm0``
(Bluetooth SPP bound with ``rfcomm bind``), ``COM3``, ``socket://host:port``, ``loop://``, a pty.
A reader thread splits the input into replies and events (``PULSE``/``DONE``), so pulse reports
arriving during a command never confuse it.

Errors (all :class:`TriggerError`): :class:`NoDeviceError` (the port cannot be opened),
:class:`NoReplyError` (nothing answers), :class:`WrongDeviceError` (something else answers, or the
port echoes), :class:`GarbageReplyError` (replies fail the checksum), :class:`DeviceError` (an ``ERR``
reply), :class:`DisconnectedError` (the link went away).
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from hmdo_geom.capture.protocol import (
    COMMANDS,
    DEFAULT_BAUD,
    DEVICE_MODEL,
    DeviceStatus,
    ErrorCode,
    Message,
    ProtocolError,
    Pulse,
    Verb,
    check_count,
    check_rate,
    command,
    decode_line,
)

log = logging.getLogger(__name__)


class TriggerError(RuntimeError):
    """Base of every trigger-link failure."""


class NoDeviceError(TriggerError):
    """The port or URL cannot be opened (absent, busy or no permission)."""


class NoReplyError(TriggerError):
    """The port opened but nothing answered within the timeout, after every retry."""


class WrongDeviceError(TriggerError):
    """Something answered, but not a compatible trigger generator (or the port echoes our commands)."""


class GarbageReplyError(TriggerError):
    """Every reply failed the checksum or framing (baud-rate mismatch or line noise)."""


class DeviceError(TriggerError):
    """The device answered ``ERR <code> ...``; ``code`` holds the :class:`ErrorCode`."""

    def __init__(self, code: str, text: str) -> None:
        super().__init__(f"trigger device error {code}: {text}")
        self.code = code


class DisconnectedError(TriggerError):
    """The serial link went away (cable pulled, Bluetooth dropped, device reset)."""


@dataclass(frozen=True, kw_only=True)
class ClientOptions:
    """Link settings.

    Attributes
    ----------
    baudrate : int
    timeout_s : float, wait for one reply, seconds
    retries : int, extra attempts after a timeout or a garbled reply
    expected_model : str, the model ``ID?`` must answer (empty: accept any)
    """

    baudrate: int = DEFAULT_BAUD
    timeout_s: float = 0.5
    retries: int = 2
    expected_model: str = DEVICE_MODEL

    def __post_init__(self) -> None:
        if self.timeout_s <= 0:
            raise ValueError(f"timeout_s: expected > 0, got {self.timeout_s}")
        if self.retries < 0:
            raise ValueError(f"retries: expected >= 0, got {self.retries}")


@dataclass(frozen=True, kw_only=True)
class DeviceIdentity:
    model: str
    firmware: str
    serial: str


_GARBAGE = object()
_GONE = object()


class TriggerClient:
    """Talks to one trigger generator; use as a context manager.

    Parameters
    ----------
    port : str, device path or pyserial URL
    options : ClientOptions
    on_pulse : callable(Pulse), optional, called from the reader thread for every ``PULSE`` report
    on_done : callable(int), optional, called with the number of pulses sent when the train ends
    """

    def __init__(self, port: str, options: ClientOptions | None = None, *,
                 on_pulse: Callable[[Pulse], None] | None = None,
                 on_done: Callable[[int], None] | None = None) -> None:
        self.port = port
        self.options = options or ClientOptions()
        self.on_pulse = on_pulse
        self.on_done = on_done
        self.pulses: list[Pulse] = []
        self.done = threading.Event()
        self.sent_total: int | None = None
        self.disconnected = threading.Event()
        self.identity: DeviceIdentity | None = None
        self._ser = None
        self._replies: queue.Queue = queue.Queue()
        self._stop = threading.Event()
        self._reader: threading.Thread | None = None
        self._write_lock = threading.Lock()
        self._garbage_lines = 0

    # -- life cycle ---------------------------------------------------------------------------------
    def open(self) -> TriggerClient:
        import serial

        try:
            self._ser = serial.serial_for_url(self.port, baudrate=self.options.baudrate, timeout=0.05)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise NoDeviceError(f"{self.port}: cannot open the trigger port ({exc})") from None
        self._reader = threading.Thread(target=self._read_loop, name="trigger-client", daemon=True)
        self._reader.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._reader is not None:
            self._reader.join(timeout=2)
        if self._ser is not None:
            try:
                self._ser.close()
            except Exception:  # closing a dead port may fail; nothing to keep
                pass
            self._ser = None

    def __enter__(self) -> TriggerClient:
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    # -- commands -----------------------------------------------------------------------------------
    def identify(self) -> DeviceIdentity:
        """Ask ``ID?``; WrongDeviceError unless the model matches ``options.expected_model``."""
        reply = self.request(command(Verb.IDENTIFY), expect=Verb.ID)
        ident = DeviceIdentity(model=reply.args[0], firmware=reply.args[1], serial=reply.args[2])
        if self.options.expected_model and ident.model != self.options.expected_model:
            raise WrongDeviceError(f"{self.port}: device identifies as {ident.model!r}, "
                                   f"expected {self.options.expected_model!r}")
        self.identity = ident
        return ident

    def configure(self, *, rate_hz: float, count: int) -> None:
        """Set the pulse rate (Hz) and the number of pulses (frames)."""
        self.request(command(Verb.RATE, check_rate(rate_hz)), expect=Verb.OK)
        self.request(command(Verb.COUNT, check_count(count)), expect=Verb.OK)

    def arm(self) -> None:
        self.pulses = []
        self.done.clear()
        self.sent_total = None
        self.request(command(Verb.ARM), expect=Verb.OK)

    def start(self) -> None:
        self.request(command(Verb.START), expect=Verb.OK, retry_ok_codes=(ErrorCode.STATE,))

    def stop(self) -> int | None:
        """Stop the pulse train; returns the pulses sent (as the device reports)."""
        reply = self.request(command(Verb.STOP), expect=Verb.OK)
        return int(reply.args[1]) if len(reply.args) > 1 else None

    def status(self) -> DeviceStatus:
        return DeviceStatus.from_message(self.request(command(Verb.STATUS_Q), expect=Verb.STATUS))

    def request(self, msg: Message, *, expect: Verb, retry_ok_codes: tuple = ()) -> Message:
        """Send ``msg`` and wait for its reply, retrying on timeouts and garbled lines.

        ``retry_ok_codes``: ERR codes that, on a retry, mean the first attempt did get through
        (START answered STATE because it is already running); they return the last good reply.
        """
        if self._ser is None:
            raise TriggerError(f"{self.port}: client is not open")
        o = self.options
        timeouts = garbage = 0
        for attempt in range(o.retries + 1):
            self._drain_replies()
            self._write(msg.encode())
            deadline = time.monotonic() + o.timeout_s
            while True:
                left = deadline - time.monotonic()
                if left <= 0:
                    timeouts += 1
                    break
                try:
                    item = self._replies.get(timeout=left)
                except queue.Empty:
                    timeouts += 1
                    break
                if item is _GONE:
                    raise DisconnectedError(f"{self.port}: link lost while waiting for the reply to {msg.verb}")
                if item is _GARBAGE:
                    garbage += 1
                    break
                reply: Message = item
                if reply.verb in COMMANDS:
                    raise WrongDeviceError(f"{self.port}: the port echoed our {msg.verb!s} command back "
                                           f"(a loopback or a modem, not a trigger generator)")
                if reply.verb is Verb.ERR:
                    code = reply.args[0]
                    if code == ErrorCode.CHECKSUM:
                        garbage += 1
                        break
                    if attempt > 0 and code in retry_ok_codes:
                        return Message(verb=Verb.OK, args=(str(msg.verb),))
                    raise DeviceError(code, " ".join(reply.args[1:]))
                if reply.verb is not expect:
                    raise WrongDeviceError(f"{self.port}: expected a {expect} reply to {msg.verb}, got {reply.body!r}")
                return reply
            log.debug("%s: %s attempt %d failed (timeouts %d, garbage %d)", self.port, msg.verb, attempt + 1,
                      timeouts, garbage)
        if garbage and not timeouts:
            raise GarbageReplyError(f"{self.port}: {garbage} garbled replies to {msg.verb} (checksum or framing "
                                    f"errors: wrong baud rate or line noise?)")
        if garbage:
            raise GarbageReplyError(f"{self.port}: no valid reply to {msg.verb}: {garbage} garbled, {timeouts} timed "
                                    f"out")
        raise NoReplyError(f"{self.port}: no reply to {msg.verb} within {o.timeout_s:g} s after {o.retries + 1} "
                           f"attempts (is the trigger generator connected and powered?)")

    def wait_done(self, timeout_s: float) -> bool:
        """Wait for ``DONE`` (or a disconnect); True when the train ended normally."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.done.wait(0.05):
                return True
            if self.disconnected.is_set():
                return False
        return self.done.is_set()

    # -- internals ----------------------------------------------------------------------------------
    def _write(self, data: bytes) -> None:
        import serial

        try:
            with self._write_lock:
                self._ser.write(data)
                self._ser.flush()
        except (serial.SerialException, OSError) as exc:
            self.disconnected.set()
            raise DisconnectedError(f"{self.port}: write failed, link lost ({exc})") from None

    def _drain_replies(self) -> None:
        while True:
            try:
                item = self._replies.get_nowait()
            except queue.Empty:
                return
            if item is _GONE:
                self._replies.put(_GONE)
                raise DisconnectedError(f"{self.port}: link lost")

    def _read_loop(self) -> None:
        import serial

        buf = b""
        while not self._stop.is_set():
            try:
                chunk = self._ser.read(self._ser.in_waiting or 1)  # returns as soon as a byte is in
            except (serial.SerialException, OSError, TypeError, AttributeError) as exc:
                if not self._stop.is_set():
                    log.warning("%s: trigger link lost: %s", self.port, exc)
                    self.disconnected.set()
                    self._replies.put(_GONE)
                return
            if not chunk:
                continue
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                if line.strip():
                    self._on_line(line, time.perf_counter())
            if len(buf) > 1024:  # no line ending in 1 kB: noise
                buf = b""
                self._garbage_lines += 1
                self._replies.put(_GARBAGE)

    def _on_line(self, line: bytes, host_t: float) -> None:
        try:
            msg = decode_line(line)
        except ProtocolError as exc:
            self._garbage_lines += 1
            log.debug("%s: garbled line: %s", self.port, exc)
            self._replies.put(_GARBAGE)
            return
        if msg.verb is Verb.PULSE:
            p = Pulse(index=int(msg.args[0]), device_time_s=int(msg.args[1]) * 1e-6, host_time_s=host_t)
            self.pulses.append(p)
            if self.on_pulse is not None:
                self.on_pulse(p)
        elif msg.verb is Verb.DONE:
            self.sent_total = int(msg.args[0])
            self.done.set()
            if self.on_done is not None:
                self.on_done(self.sent_total)
        else:
            self._replies.put(msg)
