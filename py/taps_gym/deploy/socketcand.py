"""The deploy path's socketcand client: a python-can bus that survives garbage on the wire.

python-can's own socketcand client raises on a line it cannot parse (an id that is not hex, a
data field of odd length, a frame without data), and it keeps that line in its buffer, so every
later receive raises again: one bad line on the bus ended a deploy session. This client skips a
line it cannot read and counts it in :attr:`SocketcandBus.errors`, as ``taps-deploy``'s client
does (the report's ``bus_errors``); only a socket that fails or closes is an error of the bus.

It speaks the raw mode of socketcand's protocol: ``< hi >`` from the server, ``< open CHANNEL >``
and ``< rawmode >`` each answered by ``< ok >``, then ``< send ID LEN B0 B1 ... >`` out and
``< frame ID SECONDS HEXDATA >`` in. ``taps can-hub`` serves the same protocol.
"""

from __future__ import annotations

import math
import select
import socket
import time
from collections import deque
from typing import Any

import can

__all__ = ["MAX_LINE", "SOCKETCAND_HOST", "SOCKETCAND_PORT", "SocketcandBus", "parse_frame"]

SOCKETCAND_HOST = "127.0.0.1"
SOCKETCAND_PORT = 29536
"""socketcand's host and port when ``--bus-arg`` names none (``taps-deploy`` has the same defaults)."""

MAX_LINE = 4096
"""Bytes after a ``<`` without its ``>`` that make the rest garbage (a frame line is < 60)."""


def parse_frame(words: list[str]) -> can.Message | None:
    """The message of a ``< frame ID SECONDS [HEXDATA] >`` line split into words, or None when
    the line is not one (a bad id, time or data field)."""
    if len(words) not in (3, 4) or words[0] != "frame" or len(words[1]) not in (3, 8):
        return None
    try:
        can_id = int(words[1], 16)
        stamp = float(words[2])
        data = bytes.fromhex(words[3]) if len(words) == 4 else b""
    except ValueError:
        return None
    extended = len(words[1]) == 8
    if not math.isfinite(stamp) or len(data) > 8 or can_id > (0x1FFFFFFF if extended else 0x7FF):
        return None
    return can.Message(timestamp=stamp, arbitration_id=can_id, data=data, is_extended_id=extended, is_rx=True)


class SocketcandBus(can.BusABC):
    """A socketcand client in raw mode (``interface="socketcand"`` in :func:`~taps_gym.deploy.loop.open_bus`).

    Args:
        channel: the CAN interface on the server (``can0``).
        host, port: the server (default 127.0.0.1:29536).
        tcp_tune: TCP_NODELAY and TCP_QUICKACK (small frames, sent at once).
        connect_timeout: seconds for the connection and each handshake answer.
    """

    def __init__(
        self,
        channel: Any = "can0",
        host: str = SOCKETCAND_HOST,
        port: int = SOCKETCAND_PORT,
        tcp_tune: bool = True,
        connect_timeout: float = 5.0,
        can_filters: Any = None,
        **kwargs: Any,
    ):
        self.errors = 0
        """Lines that could not be read (skipped), and ``< error ... >`` answers of the server."""
        self._tcp_tune = bool(tcp_tune)
        self._buf = bytearray()
        self._frames: deque[can.Message] = deque()
        self._sock = socket.create_connection((host, int(port)), timeout=connect_timeout)
        try:
            self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, int(self._tcp_tune))
            self._handshake(str(channel), connect_timeout)
            self._sock.settimeout(1.0)  # a send that waits longer than this is a bus that failed
        except BaseException:
            self._sock.close()
            raise
        self.channel_info = f"socketcand {host}:{port} {channel}"
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)

    # -- the handshake -----------------------------------------------------------------------------
    def _handshake(self, channel: str, timeout: float) -> None:
        self._expect("hi", timeout)
        self._sock.sendall(f"< open {channel} >".encode("ascii", "replace"))
        self._expect("ok", timeout, f"open {channel}")
        self._sock.sendall(b"< rawmode >")
        self._expect("ok", timeout, "rawmode")

    def _expect(self, word: str, timeout: float, after: str = "connect") -> None:
        end = time.monotonic() + timeout
        while (line := self._next_line()) is None:
            left = end - time.monotonic()
            if left <= 0:
                raise can.CanInitializationError(
                    f"socketcand: no `< {word} >` within {timeout} s after `{after}`"
                )
            self._read(left, can.CanInitializationError, f" after `{after}`")
        if line[:1] != [word]:
            raise can.CanInitializationError(
                f"socketcand: after `{after}` the server said `< {' '.join(line)} >`, not `< {word} >`"
            )

    def _read(self, timeout: float | None, error: type[can.CanError], when: str = "") -> None:
        """Waits up to ``timeout`` s for data and adds it to the buffer (none: the time ran out);
        a socket that fails or closes raises ``error``."""
        try:
            ready, _, _ = select.select([self._sock], [], [], timeout)
            if not ready:
                return
            data = self._sock.recv(65536)
        except (TimeoutError, BlockingIOError, InterruptedError):
            return
        except OSError as e:
            raise error(f"socketcand: receive failed{when}: {e}") from e
        if not data:
            raise error(f"socketcand: the server closed the connection{when}")
        if self._tcp_tune and hasattr(socket, "TCP_QUICKACK"):  # Linux clears it after each ack
            try:
                self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_QUICKACK, 1)
            except OSError:
                pass
        self._buf += data

    # -- lines ---------------------------------------------------------------------------------------
    def _next_line(self) -> list[str] | None:
        """The words of the next whole ``< ... >`` in the buffer (None: none yet); what lies
        outside the brackets, or an unterminated run over :data:`MAX_LINE`, is counted and dropped."""
        buf = self._buf
        while True:
            start = buf.find(b"<")
            if start < 0:
                if buf.strip():
                    self.errors += 1
                buf.clear()
                return None
            if buf[:start].strip():
                self.errors += 1
            del buf[:start]
            end = buf.find(b">")
            if end < 0:
                if len(buf) > MAX_LINE:
                    self.errors += 1
                    buf.clear()
                return None
            inner = bytes(buf[1:end])
            del buf[: end + 1]
            if b"<" in inner:  # a line cut short by the next one: drop the broken part
                self.errors += 1
                buf[:0] = inner[inner.rfind(b"<") :] + b">"
                continue
            return inner.decode("ascii", "replace").split()

    def _take_lines(self) -> None:
        while (words := self._next_line()) is not None:
            if words[:1] == ["frame"]:
                msg = parse_frame(words)
                if msg is None:
                    self.errors += 1
                else:
                    msg.channel = self.channel_info
                    self._frames.append(msg)
            elif words[:1] == ["error"]:
                self.errors += 1
            # `< ok >`, `< echo >` and the like carry no frame

    # -- python-can --------------------------------------------------------------------------------
    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        end = None if timeout is None else time.monotonic() + max(0.0, timeout)
        while not self._frames:
            self._read(None if end is None else max(0.0, end - time.monotonic()), can.CanOperationError)
            self._take_lines()
            if end is not None and time.monotonic() >= end:
                break
        return (self._frames.popleft() if self._frames else None), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.is_extended_id:
            can_id = f"{msg.arbitration_id & 0x1FFFFFFF:08X}"
        else:
            can_id = f"{msg.arbitration_id & 0x7FF:03X}"
        data = bytes(msg.data[: msg.dlc])
        line = f"< send {can_id} {len(data):X} {' '.join(f'{b:02X}' for b in data)} >"
        try:
            self._sock.sendall(line.encode("ascii"))
        except OSError as e:
            raise can.CanOperationError(f"socketcand: send failed: {e}") from e

    def shutdown(self) -> None:
        super().shutdown()
        try:
            self._sock.close()
        except OSError:
            pass
