"""Configuration: nested frozen dataclasses holding every default, TOML loading and validation.

The dataclasses below are the single source of the defaults; ``config/default.toml`` is the
documented copy users edit (a test checks the two agree). ``load_config`` reads a TOML file,
merges it over the defaults, applies command-line overrides (``"window.window_s=1.5"``) and
validates every value, raising :class:`ConfigError` that names the key path. Sockets are not
opened here; binding off loopback needs ``service.allow_remote = true`` (the service logs a
warning when it does).
"""

from __future__ import annotations

import dataclasses
import ipaddress
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from motionwords.daemon.engine.matching import MatchParams
from motionwords.protocol.endpoints import is_loopback_endpoint
from motionwords.protocol.errors import ConfigError
from motionwords.protocol.fields import is_printable
from motionwords.protocol.limits import Limits
from motionwords.protocol.safe_files import read_regular

__all__ = [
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

SCALINGS = ("raw", "zscore")
#: Largest configuration file read, bytes.
MAX_CONFIG_BYTES = 1 << 20
UP_AXES = ("auto", "y", "z", "-y", "-z", "x", "-x")


@dataclass(frozen=True, slots=True)
class BuildConfig:
    """``[build]``: how a library becomes an index (features, vocabulary, documents)."""

    rate_hz: float = 30.0
    n_words: int = 200
    scaling: str = "zscore"
    root_weight: float = 4.0
    limb_words: int = 200
    limb_vocab_weight: float = 0.5
    root_words: int = 32
    root_vocab_weight: float = 0.7
    soft_words: int = 3
    soft_width: float = 1.5
    seed: int = 0
    max_fit_frames: int = 100_000
    minibatch_above_frames: int = 5_000_000
    stop_share: float = 0.5
    doc_tf: str = "linear"
    segment_window_s: float = 2.0
    segment_hop_s: float = 0.5
    up: str = "auto"
    joint_map: dict[str, str] = field(default_factory=dict)
    n_jobs: int = 0
    strict: bool = False
    cache_dir: str = ""
    pose_rate_hz: float = 15.0

    def __post_init__(self) -> None:
        _check_range("build.rate_hz", self.rate_hz, 1.0, 1000.0)
        _check_range("build.n_words", self.n_words, 2, 65_536)
        _check_choice("build.scaling", self.scaling, SCALINGS)
        _check_range("build.root_weight", self.root_weight, 0.01, 100.0)
        for key, words in (("build.limb_words", self.limb_words), ("build.root_words", self.root_words)):
            if words != 0:  # 0 leaves that vocabulary out
                _check_range(key, words, 2, 65_536)
        _check_range("build.limb_vocab_weight", self.limb_vocab_weight, 0.01, 100.0)
        _check_range("build.root_vocab_weight", self.root_vocab_weight, 0.01, 100.0)
        _check_range("build.soft_words", self.soft_words, 1, 16)
        smallest = min(w for w in (self.n_words, self.limb_words, self.root_words) if w)
        if self.soft_words > smallest:
            raise ConfigError(f"must be <= the smallest vocabulary ({smallest} words); got {self.soft_words}",
                              key="build.soft_words")
        _check_range("build.soft_width", self.soft_width, 0.01, 100.0)
        _check_range("build.max_fit_frames", self.max_fit_frames, 100, 100_000_000)
        _check_range("build.minibatch_above_frames", self.minibatch_above_frames, 100, 10**12)
        _check_range("build.stop_share", self.stop_share, 0.0, 1.0, low_open=True)
        _check_choice("build.doc_tf", self.doc_tf, ("linear", "sublinear", "bm25"))
        _check_range("build.segment_window_s", self.segment_window_s, 0.1, 3600.0)
        _check_range("build.segment_hop_s", self.segment_hop_s, 0.01, 3600.0)
        _check_choice("build.up", self.up, UP_AXES)
        _check_range("build.n_jobs", self.n_jobs, 0, 1024)
        if self.pose_rate_hz != 0:  # 0 stores no poses
            _check_range("build.pose_rate_hz", self.pose_rate_hz, 1.0, 240.0)
        for k, v in self.joint_map.items():
            if not isinstance(v, str):
                raise ConfigError(f"must map to a joint name (str), got {type(v).__name__}", key=f"build.joint_map.{k}")


@dataclass(frozen=True, slots=True)
class ZmqConfig:
    """``[zmq]``: the three ZeroMQ endpoints the daemon binds."""

    frames: str = "tcp://127.0.0.1:5770"
    results: str = "tcp://127.0.0.1:5771"
    control: str = "tcp://127.0.0.1:5772"


@dataclass(frozen=True, slots=True)
class OscConfig:
    """``[osc]``: OSC frames in (UDP) and result destinations out."""

    enabled: bool = True
    listen: str = "127.0.0.1:5773"
    destinations: list[str] = field(default_factory=lambda: ["127.0.0.1:5775"])
    receive_buffer_bytes: int = 1_048_576
    allow_senders: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        _parse_host_port("osc.listen", self.listen)
        for i, dest in enumerate(self.destinations):
            _parse_host_port(f"osc.destinations[{i}]", dest)
        for i, sender in enumerate(self.allow_senders):
            try:
                ipaddress.ip_network(sender, strict=False)
            except ValueError as exc:
                raise ConfigError(f"must be an IP address or network (192.0.2.7, 10.1.0.0/16), got {sender!r}",
                                  key=f"osc.allow_senders[{i}]") from exc
        _check_range("osc.receive_buffer_bytes", self.receive_buffer_bytes, 65_536, 256 * 1_048_576)


@dataclass(frozen=True, slots=True)
class VmcConfig:
    """``[vmc]``: VMC protocol input (OSC bone transforms over UDP, protocol/vmc.py); off by default."""

    enabled: bool = False
    listen: str = "127.0.0.1:39539"
    stream_id: str = ""
    max_senders: int = 16

    def __post_init__(self) -> None:
        _parse_host_port("vmc.listen", self.listen)
        _check_range("vmc.max_senders", self.max_senders, 1, 1024)
        if len(self.stream_id) > 128 or not is_printable(self.stream_id):  # SPEC 2: one rule
            raise ConfigError(f"must be printable and at most 128 characters, got {self.stream_id!r:.60}",
                              key="vmc.stream_id")


@dataclass(frozen=True, slots=True)
class WindowConfig:
    """``[window]``: the live sliding window and how often rankings are published."""

    window_s: float = 2.5
    hop_s: float = 0.1
    top_k: int = 5
    min_fill: float = 0.3
    event_min_fill: float = 0.6

    def __post_init__(self) -> None:
        _check_range("window.event_min_fill", self.event_min_fill, 0.0, 1.0)
        _check_range("window.window_s", self.window_s, 0.1, 600.0)
        _check_range("window.hop_s", self.hop_s, 0.01, 60.0)
        _check_range("window.top_k", self.top_k, 1, 100)
        _check_range("window.min_fill", self.min_fill, 0.0, 1.0, low_open=True)


@dataclass(frozen=True, slots=True)
class StreamsConfig:
    """``[streams]``: stream lifetime."""

    idle_timeout_s: float = 10.0
    max_frame_rate_hz: float = 1000.0
    establish_frames: int = 3
    prefixes: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        for i, prefix in enumerate(self.prefixes):
            if not isinstance(prefix, str) or not prefix or not is_printable(prefix) or len(prefix) > 128:
                raise ConfigError(f"must be a non-empty printable stream-id prefix of at most 128 characters; "
                                  f"got {prefix!r}", key=f"streams.prefixes[{i}]")
        _check_range("streams.idle_timeout_s", self.idle_timeout_s, 0.1, 86_400.0)
        _check_range("streams.establish_frames", self.establish_frames, 1, 1000)
        _check_range("streams.max_frame_rate_hz", self.max_frame_rate_hz, 1.0, 1_000_000.0)


@dataclass(frozen=True, slots=True)
class ServiceConfig:
    """``[service]``: the loop itself."""

    allow_remote: bool = False
    status_interval_s: float = 1.0
    max_batch: int = 1024
    log_level: str = "INFO"
    results_sndhwm: int = 1000
    skeleton_topic: bool = True

    def __post_init__(self) -> None:
        _check_range("service.results_sndhwm", self.results_sndhwm, 1, 1_000_000)
        _check_range("service.status_interval_s", self.status_interval_s, 0.05, 3600.0)
        _check_range("service.max_batch", self.max_batch, 1, 1_000_000)
        _check_choice("service.log_level", self.log_level, ("DEBUG", "INFO", "WARNING", "ERROR"))


@dataclass(frozen=True, slots=True)
class SecurityConfig:
    """``[security]``: CURVE on the ZeroMQ sockets, and a read-only control channel (SECURITY.md)."""

    curve: bool = False
    key_dir: str = ""
    allowed_clients_dir: str = ""
    control_read_only: bool = False


@dataclass(frozen=True, slots=True)
class Config:
    """The whole configuration; one attribute per TOML table."""

    build: BuildConfig = field(default_factory=BuildConfig)
    zmq: ZmqConfig = field(default_factory=ZmqConfig)
    osc: OscConfig = field(default_factory=OscConfig)
    vmc: VmcConfig = field(default_factory=VmcConfig)
    window: WindowConfig = field(default_factory=WindowConfig)
    match: MatchParams = field(default_factory=MatchParams)
    limits: Limits = field(default_factory=Limits)
    streams: StreamsConfig = field(default_factory=StreamsConfig)
    service: ServiceConfig = field(default_factory=ServiceConfig)
    security: SecurityConfig = field(default_factory=SecurityConfig)

    def __post_init__(self) -> None:
        if not self.service.allow_remote:
            for key, endpoint in (("zmq.frames", self.zmq.frames), ("zmq.results", self.zmq.results),
                                  ("zmq.control", self.zmq.control), ("osc.listen", self.osc.listen),
                                  ("vmc.listen", self.vmc.listen)):
                if not is_loopback_endpoint(endpoint):
                    raise ConfigError(
                        f"binds {endpoint!r}, which is not loopback; set service.allow_remote = true "
                        "to accept connections from other machines", key=key)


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
    return _build(BuildConfig, build, "build")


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


def _check_range(key: str, value: float, low: float, high: float, *, low_open: bool = False) -> None:
    bad = value <= low if low_open else value < low
    if bad or value > high:
        lo = "(" if low_open else "["
        raise ConfigError(f"must be in {lo}{low}, {high}], got {value!r}", key=key)


def _check_choice(key: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ConfigError(f"must be one of {', '.join(choices)}; got {value!r}", key=key)


def _parse_host_port(key: str, text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ConfigError(f"must be HOST:PORT, got {text!r}", key=key)
    return host.strip("[]"), int(port)


# --------------------------------------------------------------------------- printing

def config_to_dict(config: Any) -> dict[str, Any]:
    """Return ``config`` as nested plain dicts (TOML/JSON-able)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        out[f.name] = config_to_dict(value) if dataclasses.is_dataclass(value) else value
    return out


def config_to_toml(config: Config) -> str:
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
