"""The simulator's socketcand-protocol server: handshake, raw-mode frames, bus semantics, fuzz.

Real TCP on 127.0.0.1, free ports; the python-can ``socketcand`` client as the reference peer.
"""

from __future__ import annotations

import random
import socket
import time

import can
import pytest
from can.interfaces.socketcand.socketcand import convert_ascii_message_to_can_message

from tube_common.errors import StateError
from yumi_sim.can_gripper import SocketcandServer, format_frame, parse_send_command


@pytest.fixture
def server():
    srv = SocketcandServer("127.0.0.1", 0, "can0", handshake_holdoff_s=0.05, max_clients=4)
    try:
        yield srv
    finally:
        srv.close()


class Raw:
    """A hand-written socketcand peer that reads whole ``< ... >`` lines."""

    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=2.0)
        self.buf = b""

    def line(self) -> str:
        while b">" not in self.buf:
            chunk = self.sock.recv(4096)
            if not chunk:
                raise ConnectionError("closed")
            self.buf += chunk
        end = self.buf.index(b">") + 1
        out, self.buf = self.buf[:end], self.buf[end:]
        return out.decode().strip()

    def send(self, text: str) -> None:
        self.sock.sendall(text.encode())

    def close(self) -> None:
        self.sock.close()


def _raw_client(port: int) -> Raw:
    c = Raw(port)
    assert c.line() == "< hi >"
    c.send("< open can0 >")
    assert c.line() == "< ok >"
    c.send("< rawmode >")
    assert c.line() == "< ok >"
    return c


def _wait(pred, timeout_s: float = 3.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise TimeoutError("condition not met")
        time.sleep(0.005)


@pytest.mark.parametrize(
    "body, expected",
    [
        ("send 201 8 3 7 40 6 e8 3 0 0", (0x201, bytes([3, 7, 0x40, 6, 0xE8, 3, 0, 0]), False)),
        ("send 12345678 2 ff 0", (0x12345678, bytes([0xFF, 0]), True)),  # 8 digits: extended
        ("send 7ff 0", (0x7FF, b"", False)),  # DLC 0
        ("send 201 2 1", "DLC"),  # fewer bytes than DLC
        ("send 201 9 1 2 3 4 5 6 7 8 9", "DLC"),
        ("send 800 1 0", "out of range"),  # beyond 11 bits
        ("send 1234 1 0", "neither 3 nor 8"),
        ("send 2x1 1 0", "non-hex"),
        ("frame 201 1.0 00", "not a send"),
    ],
)
def test_parse_send_command(body, expected):
    result = parse_send_command(body)
    if isinstance(expected, tuple):
        assert result == expected
    else:
        assert isinstance(result, str) and expected in result


def test_frame_line_format_is_what_python_can_parses():
    line = format_frame(0x181, bytes([0x40, 0x06, 0, 0, 0x0A, 7, 3, 0]), False, 12.5).decode()
    assert line == "< frame 181 12.500000 400600000A070300 >"
    msg = convert_ascii_message_to_can_message(line)
    assert msg.arbitration_id == 0x181 and not msg.is_extended_id
    assert bytes(msg.data) == bytes([0x40, 0x06, 0, 0, 0x0A, 7, 3, 0]) and msg.timestamp == 12.5
    empty = convert_ascii_message_to_can_message(
        format_frame(0x1ABCDEF0, b"", True, 1.0).decode()
    )
    assert empty.is_extended_id and empty.arbitration_id == 0x1ABCDEF0 and empty.dlc == 0


def test_handshake_errors_and_echo(server):
    c = Raw(server.port)
    try:
        assert c.line() == "< hi >"
        c.send("< rawmode >")  # no bus yet
        assert c.line().startswith("< error")
        c.send("< open can1 >")
        assert c.line() == "< error unknown bus can1 >"
        c.send("< echo >")
        assert c.line() == "< echo >"
        c.send("< open can0 >")
        assert c.line() == "< ok >"
        c.send("< subscribe 0 0 123 >")  # broadcast-manager mode is not served
        assert c.line().startswith("< error")
        c.send("< rawmode >")
        assert c.line() == "< ok >"
    finally:
        c.close()


def test_python_can_client_sends_and_receives(server):
    bus = can.Bus(interface="socketcand", channel="can0", host="127.0.0.1", port=server.port)
    try:
        bus.send(can.Message(arbitration_id=0x201, data=[3, 7, 0x40, 6, 0xE8, 3, 0, 0], is_extended_id=False))
        bus.send(can.Message(arbitration_id=0x1ABCDEF0, data=[], is_extended_id=True))
        _wait(lambda: server.rx_frames == 2)
        assert server.take_received() == [
            (0x201, bytes([3, 7, 0x40, 6, 0xE8, 3, 0, 0]), False),
            (0x1ABCDEF0, b"", True),
        ]
        time.sleep(0.1)  # past the hand-shake hold-off
        server.broadcast(0x701, bytes([1, 42]))
        msg = bus.recv(timeout=2.0)
        assert msg is not None and msg.arbitration_id == 0x701 and bytes(msg.data) == bytes([1, 42])
    finally:
        bus.shutdown()


def test_frames_reach_other_clients_not_the_sender(server):
    a, b = _raw_client(server.port), _raw_client(server.port)
    try:
        time.sleep(0.1)
        a.send("< send 202 8 1 1 d0 7 0 0 0 0 >")
        line = b.line()
        assert line.startswith("< frame 202 ") and line.endswith(" 0101D00700000000 >")
        server.broadcast(0x182, bytes(8))
        assert a.line().startswith("< frame 182 ")  # a's next line is the broadcast, not its own frame
    finally:
        a.close()
        b.close()


def test_fuzzed_input_never_kills_the_server(server):
    rng = random.Random(7)
    fuzzer = _raw_client(server.port)
    alphabet = b"<> sendframe0123456789abcdefABCDEFxyz\n\t\x00\xff"
    try:
        for _ in range(2000):
            n = rng.randrange(1, 60)
            junk = bytes(rng.choice(alphabet) for _ in range(n))
            if rng.random() < 0.3:
                junk = b"< send " + junk + b" >"
            fuzzer.sock.sendall(junk)
        fuzzer.sock.sendall(b"< send 201 8 1 1 d0 7 0 0 0 0 >")
        _wait(lambda: (0x201, bytes([1, 1, 0xD0, 7, 0, 0, 0, 0]), False) in server.take_received())
    except (BrokenPipeError, ConnectionResetError):
        pass  # the server may drop a client that floods it with garbage; it must survive
    finally:
        fuzzer.close()
    assert server.rx_malformed > 0
    ok = _raw_client(server.port)  # still serving
    ok.send("< echo >")
    assert ok.line() == "< echo >"
    ok.close()


def test_client_limit_and_port_in_use(server):
    clients = [Raw(server.port) for _ in range(4)]
    try:
        assert all(c.line() == "< hi >" for c in clients)
        extra = socket.create_connection(("127.0.0.1", server.port), timeout=2.0)
        assert extra.recv(64) == b""  # closed at once
        extra.close()
    finally:
        for c in clients:
            c.close()
    with pytest.raises(StateError, match="cannot bind"):
        SocketcandServer("127.0.0.1", server.port, "can0", 0.0, 1)
