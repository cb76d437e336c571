"""The line protocol: checksum, framing, every message round-trips, noise is caught."""

from __future__ import annotations

import pytest

from hmdo_geom.capture.protocol import (
    DeviceState,
    DeviceStatus,
    Message,
    ProtocolError,
    Verb,
    check_count,
    check_rate,
    checksum,
    command,
    decode_line,
    encode_line,
)


def test_checksum_is_xor_of_body_bytes():
    # 'I' 0x49 ^ 'D' 0x44 ^ '?' 0x3F = 0x32
    assert checksum("ID?") == "32"
    assert encode_line("ID?") == b"ID?*32\n"


@pytest.mark.parametrize("msg", [
    command(Verb.IDENTIFY), command(Verb.RATE, 110.0), command(Verb.COUNT, 1000), command(Verb.ARM),
    command(Verb.START), command(Verb.STOP), command(Verb.STATUS_Q),
    Message(verb=Verb.ID, args=("HMDO-TRIG", "1.0", "SN42")), Message(verb=Verb.OK, args=("RATE", "110")),
    Message(verb=Verb.STATUS, args=("RUNNING", "110", "1000", "17")), Message(verb=Verb.ERR, args=("RANGE", "bad")),
    Message(verb=Verb.PULSE, args=("3", "27272")), Message(verb=Verb.DONE, args=("1000",)),
])
def test_round_trip(msg):
    assert decode_line(msg.encode()) == msg
    assert decode_line(msg.encode().replace(b"\n", b"\r\n")) == msg


def test_every_single_bit_flip_of_the_body_is_caught():
    line = command(Verb.RATE, 110.0).encode()
    body_len = line.index(b"*")
    for i in range(body_len):
        for bit in range(7):
            bad = bytearray(line)
            bad[i] ^= 1 << bit
            with pytest.raises(ProtocolError):
                decode_line(bytes(bad))


@pytest.mark.parametrize("line", [b"ID?\n", b"ID?*3\n", b"\xff\xfe*00\n", b"FOO*" + checksum("FOO").encode(),
                                  encode_line("RATE"), encode_line("PULSE x 1"), encode_line("STATUS WEIRD 1 1 1")])
def test_malformed_lines_raise(line):
    with pytest.raises(ProtocolError):
        decode_line(line)


def test_encode_rejects_star_and_non_ascii():
    for body in ("A*B", "RATE é", ""):
        with pytest.raises(ProtocolError):
            encode_line(body)
    with pytest.raises(ProtocolError):
        command(Verb.OK)


def test_ranges_and_status():
    assert check_rate(110) == 110.0
    assert check_count(5) == 5
    for bad in (0.5, 201, "x"):
        with pytest.raises(ValueError):
            check_rate(bad)
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ValueError):
            check_count(bad)
    st = DeviceStatus.from_message(decode_line(encode_line("STATUS ARMED 30 10 0")))
    assert st == DeviceStatus(state=DeviceState.ARMED, rate_hz=30.0, count=10, sent=0)
