"""The trigger generator's line protocol (``docs/trigger-protocol.md``).

Every line, in both directions, is ASCII ``BODY*CK\\n`` where ``CK`` is the XOR of the bytes of
``BODY`` as two upper-case hex digits (the NMEA 0183 checksum), so line noise is caught. ``BODY`` is a
verb followed by space-separated arguments.

Host → device: ``ID?``, ``RATE <hz>``, ``COUNT <n>``, ``ARM``, ``START``, ``STOP``, ``STATUS?``.
Device → host replies: ``ID <model> <firmware> <serial>``, ``OK <verb> [args]``,
``STATUS <state> <rate_hz> <count> <sent>``, ``ERR <code> <message>``; and unsolicited events
``PULSE <index> <t_us>`` (one per trigger edge, device clock in microseconds since START) and
``DONE <sent>`` when the pulse train ends.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

#: The model string a compatible generator answers to ``ID?``.
DEVICE_MODEL = "HMDO-TRIG"
PROTOCOL_VERSION = 1
RATE_MIN_HZ = 1.0
RATE_MAX_HZ = 200.0
COUNT_MAX = 10_000_000
MAX_LINE = 120
DEFAULT_BAUD = 115200


class Verb(StrEnum):
    """Message verbs (host commands, device replies and events)."""

    IDENTIFY = "ID?"
    RATE = "RATE"
    COUNT = "COUNT"
    ARM = "ARM"
    START = "START"
    STOP = "STOP"
    STATUS_Q = "STATUS?"
    ID = "ID"
    OK = "OK"
    STATUS = "STATUS"
    ERR = "ERR"
    PULSE = "PULSE"
    DONE = "DONE"


COMMANDS = frozenset({Verb.IDENTIFY, Verb.RATE, Verb.COUNT, Verb.ARM, Verb.START, Verb.STOP, Verb.STATUS_Q})
EVENTS = frozenset({Verb.PULSE, Verb.DONE})
REPLIES = frozenset({Verb.ID, Verb.OK, Verb.STATUS, Verb.ERR})


class ErrorCode(StrEnum):
    """Codes of ``ERR`` replies."""

    CHECKSUM = "CHECKSUM"      # the command's checksum did not match
    UNKNOWN = "UNKNOWN"        # unknown verb
    RANGE = "RANGE"            # argument out of range or not a number
    STATE = "STATE"            # command not allowed in the current state (e.g. START before ARM)
    BUSY = "BUSY"              # configuration change while running


class DeviceState(StrEnum):
    """States of the generator: IDLE → (ARM) → ARMED → (START) → RUNNING → (STOP or done) → IDLE."""

    IDLE = "IDLE"
    ARMED = "ARMED"
    RUNNING = "RUNNING"


class ProtocolError(ValueError):
    """A line that is not a valid protocol message (bad checksum, framing, verb or arguments)."""


@dataclass(frozen=True, kw_only=True)
class Message:
    """One protocol message.

    Attributes
    ----------
    verb : Verb
    args : tuple of str
    """

    verb: Verb
    args: tuple[str, ...] = ()

    @property
    def body(self) -> str:
        return " ".join((str(self.verb), *self.args))

    def encode(self) -> bytes:
        return encode_line(self.body)


def checksum(body: str) -> str:
    """XOR of the bytes of ``body`` as two upper-case hex digits."""
    c = 0
    for b in body.encode("ascii"):
        c ^= b
    return f"{c:02X}"


def encode_line(body: str) -> bytes:
    """``BODY*CK\\n`` as bytes; ``body`` must be printable ASCII without ``*``."""
    if not body or "*" in body or not body.isascii() or not body.isprintable():
        raise ProtocolError(f"message body: expected printable ASCII without '*', got {body!r}")
    if len(body) + 4 > MAX_LINE:
        raise ProtocolError(f"message body: expected at most {MAX_LINE - 4} characters, got {len(body)}")
    return f"{body}*{checksum(body)}\n".encode("ascii")


def decode_line(line: bytes | str) -> Message:
    """Parse one line (with or without its line ending) into a :class:`Message`.

    Raises
    ------
    ProtocolError
        Non-ASCII bytes, a missing or wrong checksum, an unknown verb or malformed arguments.
    """
    if isinstance(line, bytes):
        try:
            text = line.decode("ascii")
        except UnicodeDecodeError:
            raise ProtocolError(f"line: expected ASCII, got {line[:40]!r}") from None
    else:
        text = line
    text = text.strip("\r\n")
    body, star, ck = text.rpartition("*")
    if not star:
        raise ProtocolError(f"line: expected 'BODY*CK', got {text[:40]!r} (no checksum)")
    if len(ck) != 2 or ck.upper() != checksum(body):
        raise ProtocolError(f"line: checksum mismatch in {text[:40]!r} (expected {checksum(body)})")
    parts = body.split(" ")
    try:
        verb = Verb(parts[0])
    except ValueError:
        raise ProtocolError(f"line: unknown verb {parts[0]!r} in {text[:40]!r}") from None
    msg = Message(verb=verb, args=tuple(p for p in parts[1:] if p))
    _check_args(msg, text)
    return msg


_ARITY = {Verb.IDENTIFY: (0, 0), Verb.RATE: (1, 1), Verb.COUNT: (1, 1), Verb.ARM: (0, 0), Verb.START: (0, 0),
          Verb.STOP: (0, 0), Verb.STATUS_Q: (0, 0), Verb.ID: (3, 3), Verb.OK: (1, 3), Verb.STATUS: (4, 4),
          Verb.ERR: (1, 99), Verb.PULSE: (2, 2), Verb.DONE: (1, 1)}


def _check_args(msg: Message, text: str) -> None:
    lo, hi = _ARITY[msg.verb]
    if not lo <= len(msg.args) <= hi:
        raise ProtocolError(f"line: {msg.verb} expects {lo}..{hi} arguments, got {len(msg.args)} in {text[:40]!r}")
    try:
        if msg.verb in (Verb.PULSE,):
            int(msg.args[0]), int(msg.args[1])
        elif msg.verb in (Verb.DONE, Verb.COUNT):
            int(msg.args[0])
        elif msg.verb is Verb.RATE:
            float(msg.args[0])
        elif msg.verb is Verb.STATUS:
            DeviceState(msg.args[0]), float(msg.args[1]), int(msg.args[2]), int(msg.args[3])
    except ValueError:
        raise ProtocolError(f"line: malformed arguments in {text[:40]!r}") from None


def command(verb: Verb, *args: object) -> Message:
    """A host command message (``RATE``/``COUNT`` values formatted for the wire)."""
    if verb not in COMMANDS:
        raise ProtocolError(f"command: {verb} is not a host command (expected one of {sorted(COMMANDS)})")
    return Message(verb=verb, args=tuple(format_value(a) for a in args))


def format_value(v: object) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def check_rate(rate_hz: float) -> float:
    """``rate_hz`` as float when inside [RATE_MIN_HZ, RATE_MAX_HZ]; ValueError otherwise."""
    r = float(rate_hz)
    if not RATE_MIN_HZ <= r <= RATE_MAX_HZ:
        raise ValueError(f"rate: expected {RATE_MIN_HZ:g}..{RATE_MAX_HZ:g} Hz, got {rate_hz!r}")
    return r


def check_count(n: int) -> int:
    """``n`` when 1 <= n <= COUNT_MAX; ValueError otherwise."""
    if isinstance(n, bool) or int(n) != n or not 1 <= int(n) <= COUNT_MAX:
        raise ValueError(f"frame count: expected an integer in 1..{COUNT_MAX}, got {n!r}")
    return int(n)


@dataclass(frozen=True, kw_only=True)
class Pulse:
    """One trigger edge as reported by the generator.

    Attributes
    ----------
    index : int, 0-based pulse (= frame) index
    device_time_s : float, seconds on the device clock since START
    host_time_s : float, seconds (``time.perf_counter``) when the host received the report
    """

    index: int
    device_time_s: float
    host_time_s: float

    def to_dict(self) -> dict:
        return {"index": self.index, "device_time_s": self.device_time_s, "host_time_s": self.host_time_s}


@dataclass(frozen=True, kw_only=True)
class DeviceStatus:
    """Reply to ``STATUS?``: state, rate (Hz), frame count and pulses sent so far."""

    state: DeviceState
    rate_hz: float
    count: int
    sent: int

    @classmethod
    def from_message(cls, msg: Message) -> DeviceStatus:
        return cls(state=DeviceState(msg.args[0]), rate_hz=float(msg.args[1]), count=int(msg.args[2]),
                   sent=int(msg.args[3]))
