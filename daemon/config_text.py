"""A configuration as plain data and as TOML text: what ``--print-config`` shows and an index records.

Works on any nesting of dataclasses (``daemon/config.py``'s :class:`~motionwords.daemon.config.Config`
and its tables), so it imports nothing of the configuration itself; reading TOML and
validating it stay in ``config.py``. ``config_to_toml(load_config(...))`` is valid TOML that
loads back to the same configuration.
"""

from __future__ import annotations

import dataclasses
from typing import Any

__all__ = ["config_to_dict", "config_to_toml"]


def config_to_dict(config: Any) -> dict[str, Any]:
    """Return ``config`` as nested plain dicts (TOML/JSON-able)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        out[f.name] = config_to_dict(value) if dataclasses.is_dataclass(value) else value
    return out


def config_to_toml(config: Any) -> str:
    """Return ``config`` as TOML text (what ``--print-config`` shows)."""
    lines: list[str] = []
    for section, table in config_to_dict(config).items():
        lines.append(f"[{section}]")
        sub_tables = []
        for key, value in table.items():
            if isinstance(value, dict):
                sub_tables.append((key, value))
            else:
                lines.append(f"{key} = {_toml_value(value)}")
        for key, value in sub_tables:
            lines.append(f"\n[{section}.{key}]")
            lines.extend(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in value.items())
        lines.append("")
    return "\n".join(lines)


def _toml_key(key: str) -> str:
    return key if key.replace("_", "").replace("-", "").isalnum() else _toml_value(key)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} as TOML")
