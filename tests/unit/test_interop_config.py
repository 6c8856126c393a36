"""The [vmc] section: off by default, loopback, and refused off loopback without allow_remote."""

from __future__ import annotations

import pytest

from motionwords.daemon.config import load_config
from motionwords.protocol import vmc
from motionwords.protocol.errors import ConfigError


def test_vmc_is_off_by_default_on_loopback_port_39539():
    cfg = load_config(None).vmc
    assert (cfg.enabled, cfg.listen, cfg.stream_id) == (False, f"127.0.0.1:{vmc.VMC_PORT}", "")


def test_vmc_off_loopback_needs_allow_remote():
    with pytest.raises(ConfigError) as info:
        load_config(None, {"vmc.listen": "0.0.0.0:39539"})
    assert info.value.key == "vmc.listen"
    remote = load_config(None, {"vmc.listen": "0.0.0.0:39539", "service.allow_remote": True})
    assert remote.vmc.listen == "0.0.0.0:39539"


@pytest.mark.parametrize("key, value", [("vmc.listen", "39539"), ("vmc.max_senders", 0), ("vmc.stream_id", "a\nb")])
def test_vmc_values_are_checked(key, value):
    with pytest.raises(ConfigError) as info:
        load_config(None, {key: value})
    assert info.value.key == key
