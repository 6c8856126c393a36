"""The tables of the configuration: one frozen dataclass per TOML table, its defaults and its rules.

Each class holds its table's defaults (``config/default.toml`` is the documented copy, a test
checks they agree) and validates its values in ``__post_init__``, raising
:class:`~motionwords.protocol.errors.ConfigError` with the TOML key path (``window.hop_s``). The
whole configuration (:class:`~motionwords.daemon.config.Config`, which also holds the engine's
``MatchParams``, ``RerankParams`` and the protocol's ``Limits``), its cross-table rules and the
TOML loading are in ``config.py``, which re-exports every class here.
"""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass, field

from motionwords.protocol.endpoints import parse_host_port
from motionwords.protocol.errors import ConfigError
from motionwords.protocol.fields import check_range, is_printable

__all__ = ["SCALINGS", "UP_AXES", "BuildConfig", "ZmqConfig", "OscConfig", "VmcConfig", "WindowConfig",
           "StreamsConfig", "ServiceConfig", "SecurityConfig"]

SCALINGS = ("raw", "zscore")
UP_AXES = ("auto", "y", "z", "-y", "-z", "x", "-x")


@dataclass(frozen=True, slots=True)
class BuildConfig:
    """``[build]``: how a library becomes an index (features, vocabulary, documents)."""

    rate_hz: float = 30.0
    n_words: int = 200
    scaling: str = "zscore"
    root_weight: float = 4.0
    root_smooth_s: float = 0.5
    limb_words: int = 200
    limb_vocab_weight: float = 0.5
    root_words: int = 32
    root_vocab_weight: float = 0.7
    soft_words: int = 3
    soft_width: float = 1.5
    seed: int = 0
    max_fit_frames: int = 100_000
    kmeans_n_init: int = 3
    kmeans_init_frames: int = 20000
    kmeans_max_iter: int = 20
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
        check_range("build.rate_hz", self.rate_hz, lo=1.0, hi=1000.0)
        check_range("build.n_words", self.n_words, lo=2, hi=65_536)
        _check_choice("build.scaling", self.scaling, SCALINGS)
        check_range("build.root_weight", self.root_weight, lo=0.01, hi=100.0)
        check_range("build.root_smooth_s", self.root_smooth_s, lo=0.0, hi=5.0)
        for key, words in (("build.limb_words", self.limb_words), ("build.root_words", self.root_words)):
            if words != 0:  # 0 leaves that vocabulary out
                check_range(key, words, lo=2, hi=65_536)
        check_range("build.limb_vocab_weight", self.limb_vocab_weight, lo=0.01, hi=100.0)
        check_range("build.root_vocab_weight", self.root_vocab_weight, lo=0.01, hi=100.0)
        check_range("build.soft_words", self.soft_words, lo=1, hi=16)
        smallest = min(w for w in (self.n_words, self.limb_words, self.root_words) if w)
        if self.soft_words > smallest:
            raise ConfigError(f"must be <= the smallest vocabulary ({smallest} words); got {self.soft_words}",
                              key="build.soft_words")
        check_range("build.soft_width", self.soft_width, lo=0.01, hi=100.0)
        check_range("build.max_fit_frames", self.max_fit_frames, lo=100, hi=100_000_000)
        check_range("build.kmeans_n_init", self.kmeans_n_init, lo=1, hi=100, integer=True)
        check_range("build.kmeans_init_frames", self.kmeans_init_frames, lo=0, hi=100_000_000, integer=True)
        largest = max(self.n_words, self.limb_words, self.root_words)
        if 0 < self.kmeans_init_frames < largest:
            raise ConfigError(f"must be 0 (seed on every frame) or >= the largest vocabulary ({largest} words); "
                              f"got {self.kmeans_init_frames}", key="build.kmeans_init_frames")
        check_range("build.kmeans_max_iter", self.kmeans_max_iter, lo=1, hi=100_000, integer=True)
        check_range("build.minibatch_above_frames", self.minibatch_above_frames, lo=100, hi=10**12)
        check_range("build.stop_share", self.stop_share, lo=0.0, hi=1.0, lo_open=True)
        _check_choice("build.doc_tf", self.doc_tf, ("linear", "sublinear", "bm25"))
        check_range("build.segment_window_s", self.segment_window_s, lo=0.1, hi=3600.0)
        check_range("build.segment_hop_s", self.segment_hop_s, lo=0.01, hi=3600.0)
        _check_choice("build.up", self.up, UP_AXES)
        check_range("build.n_jobs", self.n_jobs, lo=0, hi=1024)
        if self.pose_rate_hz != 0:  # 0 stores no poses
            check_range("build.pose_rate_hz", self.pose_rate_hz, lo=1.0, hi=240.0)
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
    receive_buffer_bytes: int = 4_194_304
    allow_senders: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        parse_host_port(self.listen, key="osc.listen")
        for i, dest in enumerate(self.destinations):
            parse_host_port(dest, key=f"osc.destinations[{i}]")
        for i, sender in enumerate(self.allow_senders):
            try:
                ipaddress.ip_network(sender, strict=False)
            except ValueError as exc:
                raise ConfigError(f"must be an IP address or network (192.0.2.7, 10.1.0.0/16), got {sender!r}",
                                  key=f"osc.allow_senders[{i}]") from exc
        check_range("osc.receive_buffer_bytes", self.receive_buffer_bytes, lo=65_536, hi=256 * 1_048_576)


@dataclass(frozen=True, slots=True)
class VmcConfig:
    """``[vmc]``: VMC protocol input (OSC bone transforms over UDP, protocol/vmc.py); off by default."""

    enabled: bool = False
    listen: str = "127.0.0.1:39539"
    stream_id: str = ""
    max_senders: int = 16

    def __post_init__(self) -> None:
        parse_host_port(self.listen, key="vmc.listen")
        check_range("vmc.max_senders", self.max_senders, lo=1, hi=1024)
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
        check_range("window.event_min_fill", self.event_min_fill, lo=0.0, hi=1.0)
        check_range("window.window_s", self.window_s, lo=0.1, hi=600.0)
        check_range("window.hop_s", self.hop_s, lo=0.01, hi=60.0)
        check_range("window.top_k", self.top_k, lo=1, hi=100)
        check_range("window.min_fill", self.min_fill, lo=0.0, hi=1.0, lo_open=True)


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
        check_range("streams.idle_timeout_s", self.idle_timeout_s, lo=0.1, hi=86_400.0)
        check_range("streams.establish_frames", self.establish_frames, lo=1, hi=1000)
        check_range("streams.max_frame_rate_hz", self.max_frame_rate_hz, lo=1.0, hi=1_000_000.0)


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
        check_range("service.results_sndhwm", self.results_sndhwm, lo=1, hi=1_000_000)
        check_range("service.status_interval_s", self.status_interval_s, lo=0.05, hi=3600.0)
        check_range("service.max_batch", self.max_batch, lo=1, hi=1_000_000)
        _check_choice("service.log_level", self.log_level, ("DEBUG", "INFO", "WARNING", "ERROR"))


@dataclass(frozen=True, slots=True)
class SecurityConfig:
    """``[security]``: CURVE on the ZeroMQ sockets, and a read-only control channel (SECURITY.md)."""

    curve: bool = False
    key_dir: str = ""
    allowed_clients_dir: str = ""
    control_read_only: bool = False


def _check_choice(key: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ConfigError(f"must be one of {', '.join(choices)}; got {value!r}", key=key)
