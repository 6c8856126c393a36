"""Where a socket listens or sends: ``HOST:PORT`` parsing and the loopback rule.

:func:`parse_host_port` is the one reader of ``HOST:PORT`` (the OSC and VMC ``listen``
keys, OSC destinations, the clients' ``--listen`` and ``--osc``): IPv6 hosts go in
brackets, the port is a decimal in range, and an error names the setting, the rule and
what arrived. :func:`is_loopback_endpoint` is the one loopback rule for the daemon's config
check, its start-up warnings and the clients that bind (``proxy``, ``view``): loopback
addresses (127.0.0.0/8, ``::1``), ``localhost`` and the machine-local transports
``ipc://`` and ``inproc://``. Nothing here opens a socket or resolves a name.
"""

from __future__ import annotations

import ipaddress

from motionwords.protocol.errors import ConfigError

__all__ = ["parse_host_port", "is_loopback_endpoint"]


def parse_host_port(text: str, *, key: str = "address", port_zero: bool = True,
                    error: type[Exception] = ConfigError) -> tuple[str, int]:
    """``"HOST:PORT"`` -> ``(host, port)``; an IPv6 host in brackets (``"[::1]:5773"``).

    Parameters
    ----------
    text : str
        What the user wrote. The host is returned without its brackets; it is not
        resolved (a name such as ``localhost`` passes as it is).
    key : str
        The setting, for the message (a config key such as ``"osc.listen"``, or a flag).
    port_zero : bool
        Whether port 0 (let the system pick a free port: fine to bind, not to send to)
        is allowed; the port range is 0..65535 with it, 1..65535 without.
    error : type of Exception
        The class raised. :class:`~motionwords.protocol.errors.ConfigError` (the default)
        gets ``key=key``; any other class gets ``"<key> must be ..."`` as its message.

    Raises
    ------
    error
        Not a str, no ``:``, an empty host, an IPv6 address without brackets (``::1:5773``
        reads two ways), unbalanced brackets, or a port that is not a decimal in range.

    Examples
    --------
    >>> parse_host_port("127.0.0.1:5773"), parse_host_port("[::1]:0")
    (('127.0.0.1', 5773), ('::1', 0))
    >>> parse_host_port("localhost:70000", key="osc.listen")
    Traceback (most recent call last):
    ...
    motionwords.protocol.errors.ConfigError: config key 'osc.listen': must be HOST:PORT with a port in 0..65535,
    got 'localhost:70000'
    """
    lowest = 0 if port_zero else 1
    rule = f"HOST:PORT with a port in {lowest}..65535"
    if not isinstance(text, str):
        problem, shown = "a str " + rule, f"{type(text).__name__} {text!r:.60}"
    else:
        shown = repr(text)
        host, sep, port = text.rpartition(":")
        bracketed = host.startswith("[") and host.endswith("]") and len(host) > 2
        if bracketed:
            host = host[1:-1]
        if not sep or not host or not (port.isascii() and port.isdigit() and len(port) <= 5) \
                or not lowest <= int(port) <= 65535:
            problem = rule
        elif not bracketed and ("[" in host or "]" in host):
            problem = rule + " (brackets around the whole host only)"
        elif not bracketed and ":" in host:
            problem = rule + " (an IPv6 host goes in brackets: [::1]:5773)"
        elif bracketed and ("[" in host or "]" in host):
            problem = rule
        else:
            return host, int(port)
    message = f"must be {problem}, got {shown}"
    if issubclass(error, ConfigError):
        raise error(message, key=key)
    raise error(f"{key} {message}")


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
