"""The deploy path's socketcand client (`taps_gym.deploy.socketcand`) against a scripted server:
garbage on the wire is counted and skipped, never fatal; a closed connection is."""

from __future__ import annotations

import socket
import threading

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from taps_gym.deploy.socketcand import SocketcandBus, parse_frame

GOOD = b"< frame 110 1700000000.250000 0102030405060708 >"


def _server(script: list[bytes]) -> tuple[int, threading.Thread, list[bytes]]:
    """A one-client server: the handshake, then `script`'s chunks, then it reads until closed."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    got: list[bytes] = []

    def run() -> None:
        conn, _ = srv.accept()
        with conn, srv:
            conn.sendall(b"< hi >")
            got.append(conn.recv(256))
            conn.sendall(b"< ok >")
            got.append(conn.recv(256))
            conn.sendall(b"< ok >")
            for chunk in script:
                conn.sendall(chunk)
            conn.settimeout(2.0)
            try:
                while data := conn.recv(4096):
                    got.append(data)
            except OSError:
                pass

    th = threading.Thread(target=run, daemon=True)
    th.start()
    return srv.getsockname()[1], th, got


def _frames(bus: SocketcandBus, n: int) -> list[can.Message]:
    out = []
    for _ in range(n):
        msg = bus.recv(timeout=2.0)
        assert msg is not None, f"{len(out)} of {n} frames"
        out.append(msg)
    return out


GARBAGE = [
    b"< frame 1G0 1.0 0102 >",  # id not hex (python-can raised, then raised on every receive)
    b"< frame 110 1.0 010 >",  # odd data
    b"< frame 110 1.0 " + b"00" * 9 + b" >",  # 9 bytes
    b"< frame 110 nan 0102 >",
    b"< frame 1234 1.0 0102 >",  # an id of 4 digits
    b"< frame 800 1.0 0102 >",  # over 11 bits
    b"< frame >",
    b"< error something >",
    b"junk outside brackets \xff\xfe\x00",
    b"< frame 110 1.0 01 < frame 111 1.0 02 >",  # a line cut by the next: the second is kept
]


def test_garbage_lines_are_counted_and_the_good_frames_around_them_arrive():
    port, th, got = _server([GOOD, *GARBAGE, GOOD, b"< frame 7FF 2.5 >"])
    bus = SocketcandBus("can0", port=port)
    try:
        frames = _frames(bus, 4)
        assert [f.arbitration_id for f in frames] == [0x110, 0x111, 0x110, 0x7FF]
        assert frames[0].data == bytes(range(1, 9)) and frames[0].timestamp == 1700000000.25
        assert frames[3].dlc == 0 and not frames[3].is_extended_id
        # Each bad line once; junk outside the brackets once per read it arrives in (loopback: one).
        assert len(GARBAGE) <= bus.errors <= len(GARBAGE) + 1, bus.errors
        bus.send(can.Message(arbitration_id=0x101, data=[1, 0xAB], is_extended_id=False))
    finally:
        bus.shutdown()
    th.join(timeout=5)
    assert got[:2] == [b"< open can0 >", b"< rawmode >"]
    assert b"".join(got[2:]) == b"< send 101 2 01 AB >"


def test_a_closed_connection_is_an_error_of_the_bus():
    port, th, _ = _server([GOOD])
    bus = SocketcandBus("can0", port=port)
    try:
        assert bus.recv(timeout=2.0) is not None
        # The server reads until the client stops writing, then closes its side.
        bus._sock.shutdown(socket.SHUT_WR)
        th.join(timeout=5)
        with pytest.raises(can.CanOperationError, match="closed the connection"):
            bus.recv(timeout=2.0)
    finally:
        bus.shutdown()


def test_a_server_that_does_not_answer_the_handshake_is_an_init_error():
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    with srv, pytest.raises(can.CanInitializationError, match="< hi >"):
        SocketcandBus("can0", port=srv.getsockname()[1], connect_timeout=0.3)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.text(alphabet="0123456789abcdefABCDEFG.-+ xn", max_size=20), max_size=5))
def test_parse_frame_never_raises(words):
    msg = parse_frame(["frame", *words])
    if msg is not None:
        assert len(msg.data) <= 8 and msg.arbitration_id <= 0x1FFFFFFF
