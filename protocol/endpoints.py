"""Where a socket listens: whether a ZeroMQ endpoint or an OSC ``HOST:PORT`` stays on this machine.

One rule for the daemon's config check, its start-up warnings and the clients that bind
(``proxy``, ``view``): loopback addresses (127.0.0.0/8, ``::1``), ``localhost`` and the
machine-local transports ``ipc://`` and ``inproc://``. Parsing ``HOST:PORT`` with its error
messages stays with the config (``daemon/config.py``); nothing here opens a socket.
"""

from __future__ import annotations

import ipaddress

__all__ = ["is_loopback_endpoint"]


def is_loopback_endpoint(endpoint: str) -> bool:
    """True when a ZeroMQ endpoint, a ``HOST:PORT`` or a bare host only listens on this machine.

    >>> is_loopback_endpoint("tcp://127.0.0.1:5770"), is_loopback_endpoint("[::1]:5773")
    (True, True)
    >>> is_loopback_endpoint("tcp://0.0.0.0:5770"), is_loopback_endpoint("localhost")
    (False, True)
    """
    if endpoint.startswith(("ipc://", "inproc://")):
        return True
    text = endpoint.split("://", 1)[-1]
    # A bare host first ("::1", "localhost"), then the host of HOST:PORT ("[::1]:5773").
    for candidate in (text, text.rpartition(":")[0]):
        host = candidate.strip("[]")
        if host == "localhost":
            return True
        try:
            return ipaddress.ip_address(host).is_loopback
        except ValueError:
            continue
    return False
