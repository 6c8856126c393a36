"""Configuration: nested frozen dataclasses holding every default, TOML loading and validation.

The dataclasses (one per TOML table in ``config_sections.py``, gathered here in :class:`Config`)
are the single source of the defaults; ``config/default.toml`` is the
documented copy users edit (a test checks the two agree). ``load_config`` reads a TOML file,
merges it over the defaults, applies command-line overrides (``"window.window_s=1.5"``) and
validates every value, raising :class:`ConfigError` that names the key path. Sockets are not
opened here; binding off loopback needs ``service.allow_remote = true`` (the service logs a
warning when it does). Writing a configuration back as TOML is ``config_text.py``'s
(``config_to_dict`` and ``config_to_toml`` are re-exported here).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from motionwords.daemon.config_sections import (
    SCALINGS,
    UP_AXES,
    BuildConfig,
    OscConfig,
    SecurityConfig,
    ServiceConfig,
    StreamsConfig,
    VmcConfig,
    WindowConfig,
    ZmqConfig,
)
from motionwords.daemon.config_text import config_to_dict, config_to_toml
from motionwords.daemon.engine.matching import MatchParams
from motionwords.daemon.engine.order import RerankParams
from motionwords.protocol.endpoints import is_loopback_endpoint
from motionwords.protocol.errors import ConfigError, ParameterError
from motionwords.protocol.limits import Limits
from motionwords.protocol.safe_files import read_regular

__all__ = [
    "SCALINGS",
    "UP_AXES",
    "BuildConfig",
    "ZmqConfig",
    "OscConfig",
    "VmcConfig",
    "WindowConfig",
    "StreamsConfig",
    "ServiceConfig",
    "SecurityConfig",
    "Config",
    "load_config",
    "parse_overrides",
    "build_config_from_index",
    "config_to_dict",
    "config_to_toml",
    "is_loopback_endpoint",
]

#: Largest configuration file read, bytes.
MAX_CONFIG_BYTES = 1 << 20


@dataclass(frozen=True, slots=True)
class Config:
    """The whole configuration; one attribute per TOML table."""

    build: BuildConfig = field(default_factory=BuildConfig)
    zmq: ZmqConfig = field(default_factory=ZmqConfig)
    osc: OscConfig = field(default_factory=OscConfig)
    vmc: VmcConfig = field(default_factory=VmcConfig)
    window: WindowConfig = field(default_factory=WindowConfig)
    match: MatchParams = field(default_factory=MatchParams)
    rerank: RerankParams = field(default_factory=RerankParams)
    limits: Limits = field(default_factory=Limits)
    streams: StreamsConfig = field(default_factory=StreamsConfig)
    service: ServiceConfig = field(default_factory=ServiceConfig)
    security: SecurityConfig = field(default_factory=SecurityConfig)

    def __post_init__(self) -> None:
        if not self.service.allow_remote:
            for key, endpoint in self.listen_endpoints():
                if not is_loopback_endpoint(endpoint):
                    raise ConfigError(
                        f"binds {endpoint!r}, which is not loopback; set service.allow_remote = true "
                        "to accept connections from other machines", key=key)

    def listen_endpoints(self) -> list[tuple[str, str]]:
        """``(config key, endpoint)`` of every socket the daemon may bind: the one list for the
        loopback rule here and the service's start-up warnings."""
        return [("zmq.frames", self.zmq.frames), ("zmq.results", self.zmq.results),
                ("zmq.control", self.zmq.control), ("osc.listen", self.osc.listen), ("vmc.listen", self.vmc.listen)]


# --------------------------------------------------------------------------- loading

def load_config(path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> Config:
    """Return the configuration: defaults, then the TOML file at ``path``, then ``overrides``.

    Parameters
    ----------
    path : path or None
        A TOML file; ``None`` uses the built-in defaults only.
    overrides : dict or None
        Dotted key path -> value (``{"window.window_s": 1.5}``), applied last (command-line flags).

    Raises
    ------
    ConfigError
        Unreadable file, TOML syntax error, unknown key, wrong type or out-of-range value; the
        message names the key path.
    """
    data: dict[str, Any] = {}
    if path is not None:
        try:
            # A regular file of bounded size only: a FIFO named by mistake must not hang the CLI.
            data = tomllib.loads(read_regular(path, MAX_CONFIG_BYTES).decode("utf-8"))
        except OSError as exc:
            raise ConfigError(f"cannot read config file {path}: {exc.strerror or exc}") from exc
        except UnicodeDecodeError as exc:
            raise ConfigError(f"{path} is not UTF-8 text: {exc}") from exc
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{path} is not valid TOML: {exc}") from exc
    for dotted, value in (overrides or {}).items():
        node = data
        *parents, leaf = dotted.split(".")
        for part in parents:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError("is not a table", key=dotted)
        node[leaf] = value
    return _build(Config, data, "")


def build_config_from_index(settings: Any) -> BuildConfig:
    """The build settings an index records (its manifest's ``config``), validated as ``[build]``.

    Takes the flat form ``motionwords build`` writes (``BuildConfig`` fields; missing ones get
    their defaults) or a whole configuration's nested form (``{"build": {...}, ...}``; the
    other tables are ignored). An index may come from a stranger: every value gets the rules
    of the ``[build]`` table (so ``soft_words`` is an int in 1..16, ``rate_hz`` in 1..1000).

    Raises
    ------
    ConfigError
        Not a table, an unknown key, a wrong type or a value out of range (names ``build.<key>``).
    """
    if not isinstance(settings, dict):
        raise ConfigError(f"must be a table, got {type(settings).__name__}", key="build")
    build = settings["build"] if isinstance(settings.get("build"), dict) else settings
    # A key the index does not record was not there when it was built: it was built the way
    # the code then did, which is not necessarily today's default.
    return _build(BuildConfig, {**BUILD_VALUES_BEFORE_THE_KEY, **build}, "build")


#: ``[build]`` keys added after indexes were first written whose default has since changed,
#: with the value an index that does not record them was built with.
BUILD_VALUES_BEFORE_THE_KEY: dict[str, Any] = {"root_smooth_s": 0.0, "kmeans_init_frames": 0, "kmeans_max_iter": 300}


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """Parse ``KEY=VALUE`` strings; VALUE is read as a TOML value, else taken as a string."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"override {item!r} is not of the form section.key=value")
        try:
            value = tomllib.loads(f"x = {raw}")["x"]
        except tomllib.TOMLDecodeError:
            value = raw
        out[key.strip()] = value
    return out


def _build(cls: type, data: Any, prefix: str) -> Any:
    if not isinstance(data, dict):
        raise ConfigError(f"must be a table, got {type(data).__name__}", key=prefix or "<root>")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = typing.get_type_hints(cls)
    unknown = sorted(set(data) - set(fields))
    if unknown:
        key = f"{prefix}.{unknown[0]}" if prefix else unknown[0]
        raise ConfigError(f"unknown key; known keys here: {', '.join(sorted(fields))}", key=key)
    kwargs = {}
    for name, value in data.items():
        key = f"{prefix}.{name}" if prefix else name
        hint = hints[name]
        if isinstance(hint, type) and dataclasses.is_dataclass(hint):
            kwargs[name] = _build(hint, value, key)
        else:
            kwargs[name] = _coerce(key, value, hint)
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except ParameterError as exc:  # an engine parameter (MatchParams): its key is this table's
        raise ConfigError(str(exc).removeprefix(f"{exc.parameter} "),
                          key=f"{prefix}.{exc.parameter}" if prefix else exc.parameter) from exc
    except (TypeError, ValueError) as exc:
        raise ConfigError(str(exc), key=prefix or "<root>") from exc


def _coerce(key: str, value: Any, hint: Any) -> Any:
    origin = typing.get_origin(hint)
    if origin in (list, tuple):
        (item_type,) = typing.get_args(hint)[:1]
        if not isinstance(value, list):
            raise ConfigError(f"must be a list, got {type(value).__name__}", key=key)
        return [_coerce(f"{key}[{i}]", v, item_type) for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"must be a table, got {type(value).__name__}", key=key)
        return {str(k): v for k, v in value.items()}
    if origin in (typing.Union, types.UnionType):
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"must be true or false, got {value!r}", key=key)
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"must be an integer, got {value!r}", key=key)
        return value
    if hint is float:
        # An int beyond float range (TOML ints are unbounded) is not finite either.
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(
                value if isinstance(value, float) or abs(value) < 2**1023 else math.inf):
            raise ConfigError(f"must be a finite number, got {value!r:.40}", key=key)
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"must be a string, got {value!r}", key=key)
        return value
    return value
