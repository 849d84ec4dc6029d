"""The test socketcand hub: what it forwards, what it refuses, and the grace period of new clients."""

from __future__ import annotations

import socket
import time

from taps_gym.deploy.hub import _GRACE_S, SocketcandHub


def _client(port: int) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", port), timeout=5)
    assert s.recv(64) == b"< hi >"
    s.sendall(b"< open can0 >")
    assert s.recv(64) == b"< ok >"
    s.sendall(b"< rawmode >")
    assert s.recv(64) == b"< ok >"
    return s


def _read_for(s: socket.socket, seconds: float) -> bytes:
    s.settimeout(0.05)
    out = b""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            out += s.recv(4096)
        except TimeoutError:
            pass
    return out


def test_frames_are_forwarded_to_others_and_bad_ids_are_refused():
    with SocketcandHub(max_lifetime=30, idle_exit=5) as hub:
        a, b = _client(hub.port), _client(hub.port)
        time.sleep(_GRACE_S + 0.05)
        a.sendall(b"< send 110 2 01 02 >< send 1G0 2 01 02 >")
        got_b = _read_for(b, 0.3)
        got_a = _read_for(a, 0.3)
        assert got_b.count(b"< frame ") == 1 and b"< frame 110 " in got_b and got_b.endswith(b" 0102 >")
        assert got_a == b"< error bad send >"  # the non-hex id, answered to its sender only
        a.close()
        b.close()


def test_a_misbehaving_hub_forwards_bad_ids_when_asked():
    with SocketcandHub(max_lifetime=30, idle_exit=5, check_ids=False) as hub:
        a, b = _client(hub.port), _client(hub.port)
        time.sleep(_GRACE_S + 0.05)
        a.sendall(b"< send 1G0 2 01 02 >")
        assert b"< frame 1G0 " in _read_for(b, 0.3)
        a.close()
        b.close()


def test_a_new_client_is_neither_heard_nor_answered_during_its_grace_period():
    """Frames a client sends before it can receive are dropped, so no answer to them is lost."""
    with SocketcandHub(max_lifetime=30, idle_exit=5) as hub:
        old = _client(hub.port)
        time.sleep(_GRACE_S + 0.05)
        new = _client(hub.port)
        new.sendall(b"< send 120 1 07 >")  # within its grace: not forwarded
        old.sendall(b"< send 121 1 08 >")  # the newcomer cannot hear it yet
        assert _read_for(old, 0.1) == b"" and _read_for(new, 0.05) == b""
        time.sleep(_GRACE_S)
        new.sendall(b"< send 122 1 09 >")
        old.sendall(b"< send 123 1 0A >")
        assert b"< frame 122 " in _read_for(old, 0.3)
        assert b"< frame 123 " in _read_for(new, 0.3)
        old.close()
        new.close()
