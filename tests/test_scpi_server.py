"""The SCPI TCP servers and serial pty servers: framing, robustness, clean shutdown."""

import os
import socket
import threading
import time

import pytest
import serial
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sim_stub import make_rig


def _addr(resource):
    _, host, port, _ = resource.split("::")
    return host, int(port)


def _query(sock, data: bytes, timeout=2.0) -> bytes:
    sock.sendall(data)
    sock.settimeout(timeout)
    buf = b""
    while not buf.endswith(b"\n"):
        chunk = sock.recv(4096)
        if not chunk:
            raise ConnectionError("closed")
        buf += chunk
    return buf


@pytest.fixture(scope="module")
def srig():
    r = make_rig(fast=True).start()
    yield r
    r.stop()
    assert r.internal_errors() == 0


def test_resources_are_loopback_visa_strings_and_ptys(srig):
    res = srig.resources()
    assert set(res) == {"generator", "digitizer", "amplifier", "laser"}
    for name in ("generator", "digitizer"):
        host, port = _addr(res[name])
        assert res[name].startswith("TCPIP0::127.0.0.1::") and res[name].endswith("::SOCKET")
        assert host == "127.0.0.1" and port > 0
    for name in ("amplifier", "laser"):
        assert res[name].startswith("/dev/pts/") and os.path.exists(res[name])


def test_plain_socket_queries_and_several_connections(srig):
    addr = _addr(srig.resources()["generator"])
    with socket.create_connection(addr) as a, socket.create_connection(addr) as b:
        assert _query(a, b"*IDN?\n").startswith(b"rigctl,SIM-33500B")
        assert _query(b, b"FREQ 321;FREQ?\n") == b"+3.21000000000000E+02\n"
        # instrument state is shared between connections, like a real instrument
        assert _query(a, b"FREQ?\r\n") == b"+3.21000000000000E+02\n"
        # two messages in one TCP segment, split replies
        a.sendall(b"*OPC?\n*OPC?\n")
        a.settimeout(2)
        got = b""
        while got.count(b"\n") < 2:
            got += a.recv(100)
        assert got == b"1\n1\n"


def test_input_buffer_overrun_is_363_and_the_server_recovers(srig):
    addr = _addr(srig.resources()["generator"])
    with socket.create_connection(addr) as s:
        s.sendall(b"*CLS\n" + b"A" * 10000 + b"\n")
        assert _query(s, b"SYST:ERR?\n").startswith(b"-363,")
        assert _query(s, b"*IDN?\n").startswith(b"rigctl,")


def test_serial_pty_raw_bytes(srig):
    port = srig.resources()["amplifier"]
    with serial.Serial(port, 115200, timeout=1) as s:
        s.write(b"*IDN?\r\n")
        assert s.read_until(b"\n") == b"IDN rigctl,SIM-PA100,SIM0003,1.0\n"
        s.write(b"X" * 200 + b"\n")
        assert s.read_until(b"\n") == b"ERR 5 LINE TOO LONG\n"
        s.write(b"GAIN?\nOUT?\n")          # pipelined: one reply each, in order
        assert s.read_until(b"\n").startswith(b"GAIN ")
        assert s.read_until(b"\n") == b"OUT OFF\n"
    with serial.Serial(srig.resources()["laser"], 9600, timeout=1) as s:
        s.write(b"ID\r")
        assert s.read_until(b"\r") == b"ID,rigctl,SIM-LDS10,SIM0004,1.0\r"


socket_fuzz = st.lists(st.binary(max_size=40), min_size=1, max_size=4).map(lambda xs: b"\n".join(xs) + b"\n")


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=socket_fuzz)
def test_fuzz_over_the_socket_never_sticks_the_server(srig, data):
    addr = _addr(srig.resources()["generator"])
    with socket.create_connection(addr, timeout=2) as s:
        s.sendall(data)
        # a unique marker query: everything sent before is handled first
        s.sendall(b"\n*RST;*CLS;*IDN?\n")
        s.settimeout(2)
        buf = b""
        while b"rigctl,SIM-33500B" not in buf:
            chunk = s.recv(65536)
            assert chunk, "server closed the connection"
            buf += chunk
    assert srig.internal_errors() == 0


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=socket_fuzz)
def test_fuzz_over_the_pty_never_sticks_the_server(srig, data):
    with serial.Serial(srig.resources()["amplifier"], 115200, timeout=2) as s:
        s.write(data)
        s.write(b"\n*IDN?\n")
        buf = b""
        deadline = time.monotonic() + 3
        while b"IDN rigctl" not in buf and time.monotonic() < deadline:
            buf += s.read(max(1, s.in_waiting))
        assert b"IDN rigctl" in buf
    assert srig.internal_errors() == 0


def test_stop_closes_ports_and_joins_threads():
    before = set(threading.enumerate())
    rig = make_rig(fast=False).start()
    res = rig.resources()
    addr = _addr(res["generator"])
    s = socket.create_connection(addr)            # a client left connected
    assert _query(s, b"*IDN?\n").startswith(b"rigctl")
    t0 = time.monotonic()
    rig.stop()
    assert time.monotonic() - t0 < 3
    deadline = time.monotonic() + 3
    while set(threading.enumerate()) - before and time.monotonic() < deadline:
        time.sleep(0.02)
    assert not (set(threading.enumerate()) - before)
    s.settimeout(1)
    assert s.recv(10) == b""                       # the server closed our connection
    s.close()
    with pytest.raises(OSError):
        socket.create_connection(addr, timeout=1).close()
    rig.stop()                                     # idempotent


def test_servers_refuse_non_loopback():
    from rigctl.sim.servers import ScpiTcpServer
    from rigctl.sim.scpi import ScpiDevice
    with pytest.raises(ValueError):
        ScpiTcpServer("x", ScpiDevice(), host="0.0.0.0")
