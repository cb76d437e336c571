"""Client against the emulator on a pty, loopback fakes and injected link faults."""

from __future__ import annotations

import numpy as np
import pytest

from hmdo_geom.capture.client import (
    ClientOptions,
    DeviceError,
    DisconnectedError,
    GarbageReplyError,
    NoDeviceError,
    NoReplyError,
    TriggerClient,
    WrongDeviceError,
)
from hmdo_geom.capture.emulator import DeviceLogic, EmulatorOptions, TriggerEmulator
from hmdo_geom.capture.protocol import DeviceState, ErrorCode, Verb, command, decode_line

FAST = ClientOptions(timeout_s=0.2, retries=1)


def test_pulse_train_over_a_pty():
    n, rate = 12, 100.0
    got = []
    with TriggerEmulator() as emu:
        emu.subscribe(lambda k, t: got.append(k))
        with TriggerClient(emu.port) as c:
            ident = c.identify()
            assert (ident.model, ident.serial) == ("HMDO-TRIG", "EMU0001")
            c.configure(rate_hz=rate, count=n)
            c.arm()
            assert c.status().state is DeviceState.ARMED
            c.start()
            assert c.wait_done(30)
            st = c.status()
    assert [p.index for p in c.pulses] == list(range(n)) and got == list(range(n))
    assert c.sent_total == n and st.sent == n and st.state is DeviceState.IDLE
    t = np.array([p.device_time_s for p in c.pulses])
    # absolute deadlines: a pulse is never early, however loaded the machine is
    assert np.all(t >= np.arange(n) / rate - 1e-6)
    assert np.all(np.diff(t) >= 0)


def test_loopback_is_a_wrong_device():
    with TriggerClient("loop://", FAST) as c, pytest.raises(WrongDeviceError, match="echoed"):
        c.identify()


def test_missing_port_is_no_device():
    with pytest.raises(NoDeviceError, match="/dev/does-not-exist"):
        TriggerClient("/dev/does-not-exist").open()


@pytest.mark.parametrize(("opts", "error", "match"), [
    (EmulatorOptions(silent=True), NoReplyError, "no reply"),
    (EmulatorOptions(corrupt_replies=True), GarbageReplyError, "garbled"),
    (EmulatorOptions(model="OTHER-GEN"), WrongDeviceError, "OTHER-GEN"),
])
def test_bad_devices(opts, error, match):
    with TriggerEmulator(opts) as emu, TriggerClient(emu.port, FAST) as c, pytest.raises(error, match=match):
        c.identify()


def test_retry_recovers_from_a_noise_burst():
    with TriggerEmulator(EmulatorOptions(corrupt_first=1)) as emu, \
            TriggerClient(emu.port, ClientOptions(timeout_s=0.3, retries=2)) as c:
        assert c.identify().model == "HMDO-TRIG"


def test_error_replies():
    with TriggerEmulator() as emu, TriggerClient(emu.port, FAST) as c:
        with pytest.raises(DeviceError) as exc:
            c.start()  # not armed
        assert exc.value.code == ErrorCode.STATE
        with pytest.raises(DeviceError) as exc:
            c.request(command(Verb.RATE, 500.0), expect=Verb.OK)  # the device checks ranges too
        assert exc.value.code == ErrorCode.RANGE
        with pytest.raises(ValueError, match="rate"):
            c.configure(rate_hz=500, count=3)


def test_cable_pulled_mid_train():
    with TriggerEmulator(EmulatorOptions(disconnect_after=4)) as emu, TriggerClient(emu.port, FAST) as c:
        c.configure(rate_hz=50, count=20)
        c.arm()
        c.start()
        assert not c.wait_done(10)
        assert c.disconnected.is_set()
        # a pty drops what the master wrote last when it closes: the report of pulse 3 may be lost with it
        assert [p.index for p in c.pulses] in ([0, 1, 2, 3], [0, 1, 2])
        assert emu.logic.sent == 4
        with pytest.raises(DisconnectedError):
            c.status()


def test_device_logic_state_machine():
    dev = DeviceLogic()

    def ask(body):
        return [m.body for m in dev.handle(decode_line(command(*body).encode()))]

    assert ask((Verb.RATE, 110.0)) == ["OK RATE 110"]
    assert ask((Verb.COUNT, 7)) == ["OK COUNT 7"]
    assert ask((Verb.START,))[0].startswith("ERR STATE")
    assert ask((Verb.ARM,)) == ["OK ARM"]
    assert ask((Verb.RATE, 20.0))[0].startswith("ERR BUSY")
    assert ask((Verb.START,)) == ["OK START"]
    assert ask((Verb.STATUS_Q,)) == ["STATUS RUNNING 110 7 0"]
    assert ask((Verb.STOP,)) == ["OK STOP 0"]
    assert ask((Verb.COUNT, 0))[0].startswith("ERR RANGE")


def test_socket_url_and_disconnect():
    with TriggerEmulator(EmulatorOptions(disconnect_after=2), tcp=True) as emu:
        assert emu.port.startswith("socket://127.0.0.1:")
        with TriggerClient(emu.port, FAST) as c:
            assert c.identify().model == "HMDO-TRIG"
        with TriggerClient(emu.port, FAST) as c:  # a second connection after the first hung up
            c.configure(rate_hz=50, count=10)
            c.arm()
            c.start()
            assert not c.wait_done(10) and c.disconnected.is_set()
            assert [p.index for p in c.pulses] == [0, 1]
            with pytest.raises(DisconnectedError):
                c.status()
