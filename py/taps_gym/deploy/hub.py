"""A minimal socketcand-protocol CAN hub on 127.0.0.1, so separate processes share a bus without vcan.

It speaks what python-can's ``socketcand`` interface needs (raw mode)::

    server: < hi >          client: < open CHANNEL >   server: < ok >
    client: < rawmode >     server: < ok >
    client: < send ID LEN B0 B1 ... >
    server: < frame ID SEC.USEC HEXDATA >   (to every other client on the channel)

Frames a client sends go to every *other* client of the same channel, as on a real
bus (a sender does not receive its own frames). The hub stops by itself after
``max_lifetime`` seconds, or ``idle_exit`` seconds after its last client left.

Use it from tests (``with SocketcandHub() as hub: hub.port``), or from a shell with
``taps can-hub --port 29536`` and ``--interface socketcand --bus-arg host=127.0.0.1
--bus-arg port=29536`` on both taps commands.
"""

from __future__ import annotations

import selectors
import socket
import threading
import time
from dataclasses import dataclass, field

__all__ = ["SocketcandHub"]

# New clients get frames only after this long in raw mode: python-can's client reads the
# handshake replies with single recv() calls, which a frame right behind "< ok >" would break.
# A client's own frames are not forwarded during that time either, so that nobody answers a
# node that cannot hear the answer yet (the car's first commands would otherwise be lost).
_GRACE_S = 0.2


@dataclass
class _Client:
    sock: socket.socket
    addr: tuple[str, int]
    buf: bytes = b""
    channel: str | None = None
    raw_since: float | None = None
    frames_in: int = 0
    frames_out: int = 0
    #: Frames sent during the client's grace period (not forwarded).
    frames_early: int = 0
    out: bytearray = field(default_factory=bytearray)


class SocketcandHub:
    """The hub; ``start()`` runs it in a daemon thread, ``stop()`` ends it.

    ``check_ids=False`` forwards ``send`` commands whose id is not hex (a misbehaving daemon),
    to test that clients survive them; a real socketcand, and the default, answer an error.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 0,
        *,
        max_lifetime: float = 120.0,
        idle_exit: float = 10.0,
        check_ids: bool = True,
    ):
        if host not in ("127.0.0.1", "localhost", "::1"):
            raise ValueError("the test hub serves loopback only (host 127.0.0.1)")
        self._server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._server.bind(("127.0.0.1", port))
        self._server.listen(16)
        self._server.setblocking(False)
        self.host = "127.0.0.1"
        self.port: int = self._server.getsockname()[1]
        self.max_lifetime = max_lifetime
        self.idle_exit = idle_exit
        self.check_ids = check_ids
        self._sel = selectors.DefaultSelector()
        self._sel.register(self._server, selectors.EVENT_READ, None)
        self._clients: dict[int, _Client] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.frames = 0
        self.clients_seen = 0
        self.stopped_reason = ""

    # -- lifecycle -----------------------------------------------------------------------------
    def start(self) -> SocketcandHub:
        self._thread = threading.Thread(target=self.serve, name="socketcand-hub", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)

    def __enter__(self) -> SocketcandHub:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def bus_kwargs(self) -> dict[str, object]:
        """The python-can keyword arguments of a client bus."""
        return {"host": self.host, "port": self.port}

    # -- the server ----------------------------------------------------------------------------
    def serve(self) -> None:
        started = time.monotonic()
        empty_since = started
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if now - started > self.max_lifetime:
                    self.stopped_reason = f"max_lifetime {self.max_lifetime} s"
                    break
                if self._clients:
                    empty_since = now
                elif now - empty_since > self.idle_exit:
                    self.stopped_reason = f"no clients for {self.idle_exit} s"
                    break
                for key, mask in self._sel.select(timeout=0.05):
                    if key.data is None:
                        self._accept()
                    else:
                        client: _Client = key.data
                        if mask & selectors.EVENT_READ:
                            self._read(client)
                        if mask & selectors.EVENT_WRITE and client.sock.fileno() in self._clients:
                            self._flush(client)
        finally:
            for c in list(self._clients.values()):
                self._drop(c)
            self._sel.unregister(self._server)
            self._server.close()
            self._sel.close()
            if not self.stopped_reason:
                self.stopped_reason = "stopped"

    def _accept(self) -> None:
        try:
            sock, addr = self._server.accept()
        except BlockingIOError:
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        c = _Client(sock, addr)
        self._clients[sock.fileno()] = c
        self._sel.register(sock, selectors.EVENT_READ, c)
        self.clients_seen += 1
        self._queue(c, b"< hi >")

    def _drop(self, c: _Client) -> None:
        fd = c.sock.fileno()
        if fd in self._clients:
            del self._clients[fd]
            try:
                self._sel.unregister(c.sock)
            except (KeyError, ValueError):
                pass
        try:
            c.sock.close()
        except OSError:
            pass

    def _queue(self, c: _Client, data: bytes) -> None:
        c.out += data
        self._flush(c)

    def _flush(self, c: _Client) -> None:
        if not c.out:
            return
        try:
            n = c.sock.send(c.out)
            del c.out[:n]
        except BlockingIOError:
            pass
        except OSError:
            self._drop(c)
            return
        events = selectors.EVENT_READ | (selectors.EVENT_WRITE if c.out else 0)
        try:
            self._sel.modify(c.sock, events, c)
        except (KeyError, ValueError):
            pass
        if len(c.out) > 4_000_000:  # a client that stopped reading
            self._drop(c)

    def _read(self, c: _Client) -> None:
        try:
            data = c.sock.recv(65536)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            self._drop(c)
            return
        c.buf += data
        while True:
            start = c.buf.find(b"<")
            end = c.buf.find(b">", start + 1)
            if start < 0 or end < 0:
                if start < 0:
                    c.buf = b""
                break
            command = c.buf[start + 1 : end].decode("ascii", "replace").split()
            c.buf = c.buf[end + 1 :]
            self._command(c, command)

    def _command(self, c: _Client, words: list[str]) -> None:
        if not words:
            return
        op = words[0]
        if op == "open" and len(words) == 2 and c.channel is None:
            c.channel = words[1]
            self._queue(c, b"< ok >")
        elif op == "rawmode" and c.channel is not None:
            c.raw_since = time.monotonic()
            self._queue(c, b"< ok >")
        elif op == "send" and c.raw_since is not None and len(words) >= 3:
            try:
                can_id = words[1].upper()
                if self.check_ids:
                    int(can_id, 16)  # a real socketcand rejects ids that are not hex
                length = int(words[2], 16)
                payload = bytes(int(b, 16) for b in words[3 : 3 + length])
            except ValueError:
                self._queue(c, b"< error bad send >")
                return
            if len(payload) != length or length > 8 or len(can_id) not in (3, 8):
                self._queue(c, b"< error bad send >")
                return
            c.frames_in += 1
            self.frames += 1
            now = time.monotonic()
            if now - c.raw_since < _GRACE_S:
                c.frames_early += 1
                return
            line = f"< frame {can_id} {time.time():.6f} {payload.hex().upper()} >".encode()
            for other in list(self._clients.values()):
                if (
                    other is not c
                    and other.channel == c.channel
                    and other.raw_since is not None
                    and now - other.raw_since >= _GRACE_S
                ):
                    other.frames_out += 1
                    self._queue(other, line)
        elif op == "echo":
            self._queue(c, b"< echo >")
        else:
            self._queue(c, b"< error unknown command >")
