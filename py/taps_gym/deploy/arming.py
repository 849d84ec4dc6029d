"""Where a deploy session may arm by itself (docs/deploy.md, "Arming and the operator heartbeat").

Automatic arming (once STANDBY has held ``arm_delay``) is for buses that cannot reach a car: the
in-process ``virtual`` bus, and a socketcand hub at a loopback address (``taps can-hub`` with
``taps sim-car``). Everywhere else (SocketCAN, Kvaser, PCAN, ..., and a socketcand daemon on
another host, which bridges a real bus) the session arms only on an operator's OPERATOR_CMD ARM.

:func:`auto_arm_allowed` is the one rule: ``DeployConfig`` and ``taps deploy`` apply it, and
``taps deploy --runtime rust`` passes its decision to ``taps-deploy`` (``--no-arm``), whose own
default is the same rule.
"""

from __future__ import annotations

import ipaddress
from collections.abc import Mapping
from typing import Any

from taps_gym.errors import ConfigError

__all__ = ["ALLOWED", "auto_arm_allowed", "loopback_host", "resolve_arm"]

#: Where automatic arming is allowed, in the words of the error message.
ALLOWED = "the virtual bus and socketcand at a loopback host (127.0.0.0/8, ::1, localhost)"

_LOOPBACK_V4 = ipaddress.ip_network("127.0.0.0/8")
_LOOPBACK_V6 = ipaddress.ip_address("::1")
#: socketcand's host when the bus arguments name none (as ``deploy.socketcand.SOCKETCAND_HOST``).
_DEFAULT_HOST = "127.0.0.1"


def loopback_host(host: object) -> bool:
    """Whether ``host`` names this machine's loopback: an address in 127.0.0.0/8, ``::1`` or
    ``localhost``. Anything else, a hostname or an address that is not a string included, is not."""
    if not isinstance(host, str):
        return False
    h = host.strip()
    if h.isascii() and h.lower() == "localhost":
        return True
    try:
        addr = ipaddress.ip_address(h)
    except ValueError:
        return False
    if isinstance(addr, ipaddress.IPv4Address):
        return addr in _LOOPBACK_V4
    return addr == _LOOPBACK_V6


def auto_arm_allowed(interface: str, bus_kwargs: Mapping[str, Any] | None = None) -> bool:
    """Whether a session on ``interface`` (with the bus arguments ``bus_kwargs``) may arm by
    itself: on ``virtual``, and on ``socketcand`` at a loopback host (the default host,
    127.0.0.1, is one). Every other interface arms only on an operator request."""
    if interface == "virtual":
        return True
    if interface == "socketcand":
        return loopback_host((bus_kwargs or {}).get("host", _DEFAULT_HOST))
    return False


def resolve_arm(arm: bool | None, interface: str, bus_kwargs: Mapping[str, Any] | None = None) -> bool:
    """The session's automatic arming: ``None`` (the default) arms automatically where
    :func:`auto_arm_allowed`, else waits for the operator; ``False`` always waits for the
    operator; ``True`` where it is not allowed raises :class:`ConfigError` naming ``arm``."""
    allowed = auto_arm_allowed(interface, bus_kwargs)
    if arm is None:
        return allowed
    if arm and not allowed:
        where = interface
        if interface == "socketcand":
            where += f" at {(bus_kwargs or {}).get('host', _DEFAULT_HOST)}"
        raise ConfigError(
            f"invalid value for `arm`: True on {where} (allowed: automatic arming only on {ALLOWED}; "
            "on any other bus the car arms on an operator's OPERATOR_CMD ARM: leave out --arm)"
        )
    return bool(arm)
