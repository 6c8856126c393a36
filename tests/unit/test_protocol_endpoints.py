"""``endpoints.parse_host_port``: the one HOST:PORT reader (IPv6 brackets, port range, messages)."""

from __future__ import annotations

import pytest

from motionwords.protocol.endpoints import is_loopback_endpoint, parse_host_port
from motionwords.protocol.errors import ConfigError, MotionwordsError


@pytest.mark.parametrize("text, expected", [
    ("127.0.0.1:5773", ("127.0.0.1", 5773)),
    ("localhost:0", ("localhost", 0)),
    ("[::1]:9000", ("::1", 9000)),
    ("[fe80::1%eth0]:65535", ("fe80::1%eth0", 65535)),
    ("stage-pc.local:39539", ("stage-pc.local", 39539)),
])
def test_parse_host_port_reads_hosts_and_ports(text, expected):
    assert parse_host_port(text) == expected


@pytest.mark.parametrize("text, hint", [
    ("127.0.0.1", ""), ("127.0.0.1:", ""), (":5773", ""), ("host:port", ""), ("host:-1", ""),
    ("host:65536", ""), ("host:" + "1" * 5000, ""), ("host:\uff11", ""),
    ("::1:5773", " (an IPv6 host goes in brackets: [::1]:5773)"),
    ("[::1:5773", " (brackets around the whole host only)"), ("[]:5773", " (brackets around the whole host only)"),
])
def test_parse_host_port_refuses_with_the_key_the_rule_and_the_text(text, hint):
    with pytest.raises(ConfigError) as info:
        parse_host_port(text, key="osc.listen")
    assert info.value.key == "osc.listen"
    assert str(info.value) == f"config key 'osc.listen': must be HOST:PORT with a port in 0..65535{hint}, got {text!r}"


def test_parse_host_port_port_zero_and_other_error_classes():
    assert parse_host_port("h:0") == ("h", 0)
    with pytest.raises(MotionwordsError, match=r"^--osc must be HOST:PORT with a port in 1\.\.65535, got 'h:0'$"):
        parse_host_port("h:0", key="--osc", port_zero=False, error=MotionwordsError)
    with pytest.raises(ConfigError, match="must be a str HOST:PORT"):
        parse_host_port(5773)  # type: ignore[arg-type]


def test_every_parsed_loopback_host_is_loopback():
    for text in ("127.0.0.1:1", "[::1]:2", "localhost:3"):
        host, _ = parse_host_port(text)
        assert is_loopback_endpoint(host) and is_loopback_endpoint(text)
    assert not is_loopback_endpoint(parse_host_port("0.0.0.0:1")[0])
