"""Who may use the daemon's sockets: CURVE keys and authentication, the OSC sender allow-list,
the read-only control channel, and the ``motionwords keys`` command (SECURITY.md).

CURVE (``security.curve``) encrypts every ZeroMQ connection and admits only clients whose
public key is in ``security.allowed_clients_dir``: :class:`CurveServer` runs pyzmq's ZAP
handler (``zmq.auth.thread.ThreadAuthenticator``, one thread per daemon) and sets the server
options on each socket before it binds. The daemon's key pair is created on first start
(:func:`ensure_server_keys`), files 0600 in a 0700 folder, in the zcert format that
``zmq.auth.load_certificate`` and czmq read. OSC has no encryption; its only guard is
:class:`SenderAllowList` (``osc.allow_senders``). :func:`check_command` refuses the commands
of :data:`MUTATING_COMMANDS` when ``security.control_read_only`` is set. Nothing here reads
the wire's payloads: that is ``motionwords.protocol``'s job.
"""

from __future__ import annotations

import argparse
import datetime
import ipaddress
import logging
import os
import stat
import sys
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zmq
import zmq.auth

from motionwords.daemon.config import Config, SecurityConfig, is_loopback_endpoint
from motionwords.protocol.errors import ConfigError, MotionwordsError, ProtocolError, UsageError

__all__ = [
    "MUTATING_COMMANDS",
    "READ_ONLY_COMMANDS",
    "REASONS",
    "KeyInfo",
    "CurveServer",
    "SenderAllowList",
    "check_command",
    "key_dir",
    "allowed_clients_dir",
    "write_key_pair",
    "load_key_pair",
    "ensure_server_keys",
    "list_keys",
    "warn_exposure",
    "add_arguments",
    "main",
]

log = logging.getLogger(__name__)

#: Control commands that change the daemon; refused when ``security.control_read_only``.
#: ``declare_skeleton`` and ``forget_skeleton`` are among them: they change a table of the
#: daemon (senders of a read-only deployment send joint names in each frame instead).
MUTATING_COMMANDS = frozenset({"reload", "set_params", "reset_stream", "declare_skeleton", "forget_skeleton"})
#: What a read-only control channel still answers.
READ_ONLY_COMMANDS = ("ping", "status", "list_streams", "list_clips", "get_params")
#: Drop reasons counted here: a control command refused as read-only, an OSC datagram from a
#: sender outside ``osc.allow_senders``, a ZeroMQ client whose CURVE key is not allowed.
REASONS = ("control_read_only", "osc_sender_refused", "curve_client_refused")
SERVER_KEY_NAME = "server"
PUBLIC_SUFFIX = ".key"
SECRET_SUFFIX = ".key_secret"
KEYS_ENV = "MOTIONWORDS_KEYS"
#: Seconds between two warnings about refused CURVE clients (each one is counted).
WARN_INTERVAL_S = 5.0
_SENDER_CACHE_SIZE = 4096


# --------------------------------------------------------------------------- key files

def key_dir(cfg: SecurityConfig) -> Path:
    """The folder of the daemon's key pair: ``security.key_dir``, else $MOTIONWORDS_KEYS, else
    ``~/.config/motionwords/keys``."""
    if cfg.key_dir:
        return Path(cfg.key_dir).expanduser()
    env = os.environ.get(KEYS_ENV)
    return Path(env).expanduser() if env else Path.home() / ".config" / "motionwords" / "keys"


def allowed_clients_dir(cfg: SecurityConfig) -> Path:
    """The folder of allowed client public keys: ``security.allowed_clients_dir`` or ``<key_dir>/clients``."""
    return Path(cfg.allowed_clients_dir).expanduser() if cfg.allowed_clients_dir else key_dir(cfg) / "clients"


def _zcert_text(public: bytes, secret: bytes | None) -> str:
    kind = "Secret" if secret is not None else "Public"
    lines = [f"#   ****  Generated on {datetime.datetime.now().isoformat(timespec='seconds')} by motionwords  ****",
             f"#   ZeroMQ CURVE {kind} Certificate", "", "metadata", "curve",
             f'    public-key = "{public.decode("ascii")}"']
    if secret is not None:
        lines.append(f'    secret-key = "{secret.decode("ascii")}"')
    return "\n".join(lines) + "\n"


def _write_new_file(path: Path, text: str) -> None:
    """Write ``path`` with mode 0600, atomically and never over an existing file."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        with os.fdopen(fd, "w", encoding="ascii") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.link(tmp, path)  # fails if path exists: a key is never overwritten
    finally:
        tmp.unlink(missing_ok=True)


def write_key_pair(directory: str | Path, name: str) -> tuple[Path, Path]:
    """Make a CURVE key pair ``<name>.key`` (public) and ``<name>.key_secret`` in ``directory``.

    The folder is created with mode 0700, both files with 0600; neither is ever overwritten.

    Returns
    -------
    public_path, secret_path : Path

    Raises
    ------
    MotionwordsError
        A bad name, or one of the files exists already.
    """
    if not name or name.startswith(".") or any(c in name for c in "/\\\0") or not name.isprintable():
        raise UsageError(f"a key name must be a plain file name, got {name!r}")
    folder = Path(directory)
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    public_path, secret_path = folder / f"{name}{PUBLIC_SUFFIX}", folder / f"{name}{SECRET_SUFFIX}"
    for path in (public_path, secret_path):
        if path.exists():
            raise MotionwordsError(f"{path} exists already; keys are never overwritten (remove it first)")
    public, secret = zmq.curve_keypair()
    _write_new_file(secret_path, _zcert_text(public, secret))
    _write_new_file(public_path, _zcert_text(public, None))
    return public_path, secret_path


def load_key_pair(secret_path: str | Path) -> tuple[bytes, bytes]:
    """The ``(public, secret)`` Z85 keys of a ``.key_secret`` file, refused if others may read it.

    Raises
    ------
    ConfigError
        Missing or unreadable file, no secret key in it, or a mode that lets group or others
        read it (like ssh, a readable secret is refused rather than used).
    """
    path = Path(secret_path)
    try:
        mode = path.stat().st_mode
        public, secret = zmq.auth.load_certificate(path)
    except (OSError, ValueError) as exc:
        raise ConfigError(f"cannot read the key pair {path}: {exc}", key="security.key_dir") from exc
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ConfigError(f"{path} has mode {stat.S_IMODE(mode):04o}: a secret key must be readable by its "
                          f"owner only (chmod 600 {path})", key="security.key_dir")
    if not secret:
        raise ConfigError(f"{path} holds no secret key (a {SECRET_SUFFIX} file is needed)", key="security.key_dir")
    return public, secret


def ensure_server_keys(cfg: SecurityConfig) -> tuple[bytes, bytes]:
    """The daemon's ``(public, secret)`` keys, the pair created first if ``key_dir`` has none."""
    folder = key_dir(cfg)
    secret_path = folder / f"{SERVER_KEY_NAME}{SECRET_SUFFIX}"
    if not secret_path.exists():
        public_path, _ = write_key_pair(folder, SERVER_KEY_NAME)
        log.info("created the daemon's CURVE key pair in %s; clients need its public key %s", folder, public_path)
    return load_key_pair(secret_path)


@dataclass(frozen=True, slots=True)
class KeyInfo:
    """One key file found by :func:`list_keys`."""

    name: str
    public_key: str
    path: Path
    has_secret: bool


def list_keys(directory: str | Path) -> list[KeyInfo]:
    """Every ``*.key`` / ``*.key_secret`` pair or single file in ``directory``, by name."""
    folder = Path(directory)
    if not folder.is_dir():
        return []
    found: dict[str, KeyInfo] = {}
    for path in sorted(folder.iterdir()):
        if path.suffix not in (PUBLIC_SUFFIX, SECRET_SUFFIX) or not path.is_file():
            continue
        try:
            public, secret = zmq.auth.load_certificate(path)
        except (OSError, ValueError):
            continue
        info = KeyInfo(path.stem, public.decode("ascii", "replace"), path, bool(secret))
        if path.stem not in found or info.has_secret:
            found[path.stem] = info
    return list(found.values())


# --------------------------------------------------------------------------- CURVE server

class _AllowedKeys:
    """The ZAP credentials callback: a client key is allowed when a ``*.key`` of the folder holds it.

    The folder is read again when its modification time changes, so a key added or removed
    takes effect at the next connection, no restart needed.
    """

    def __init__(self, folder: Path, drops: Counter[str]) -> None:
        self.folder = folder
        self.drops = drops
        self._mtime_ns: int | None = None
        self._keys: frozenset[bytes] = frozenset()
        self._last_warn = -1e9

    def keys(self) -> frozenset[bytes]:
        try:
            mtime = self.folder.stat().st_mtime_ns
        except OSError:
            return frozenset()
        if mtime != self._mtime_ns:
            self._keys = frozenset(zmq.auth.load_certificates(self.folder))
            self._mtime_ns = mtime
        return self._keys

    def callback(self, domain: str, client_key: bytes) -> bool:  # called on the authenticator thread
        if client_key in self.keys():
            return True
        self.drops["curve_client_refused"] += 1
        now = time.monotonic()
        if now - self._last_warn >= WARN_INTERVAL_S:
            self._last_warn = now
            log.warning("refused a ZeroMQ client whose CURVE key %s is not in %s (%d so far)",
                        client_key.decode("ascii", "replace"), self.folder, self.drops["curve_client_refused"])
        return False


class CurveServer:
    """CURVE on the daemon's ZeroMQ sockets: the server key pair and a ZAP authenticator thread.

    Parameters
    ----------
    context : zmq.Context
        The daemon's context (the authenticator binds its ZAP socket there: one per context).
    cfg : SecurityConfig
    drops : Counter
        The daemon's drop counters; refused clients count as ``curve_client_refused``.

    Call :meth:`apply` on each socket before it binds, and :meth:`stop` before the context
    is terminated.
    """

    def __init__(self, context: zmq.Context, cfg: SecurityConfig, drops: Counter[str]) -> None:
        from zmq.auth.thread import ThreadAuthenticator

        self.public_key, self._secret_key = ensure_server_keys(cfg)
        clients = allowed_clients_dir(cfg)
        clients.mkdir(mode=0o700, parents=True, exist_ok=True)
        self.allowed = _AllowedKeys(clients, drops)
        n_keys = len(self.allowed.keys())
        if n_keys == 0:
            log.warning("CURVE is on but %s holds no client key: every ZeroMQ client is refused "
                        "(add one with `motionwords keys client NAME --allow`)", clients)
        self.auth = ThreadAuthenticator(context, log=logging.getLogger(f"{__name__}.zap"))
        self.auth.start()
        self.auth.configure_curve_callback("*", credentials_provider=self.allowed)
        log.info("CURVE on: server key %s, %d allowed client key(s) in %s",
                 self.public_key.decode("ascii"), n_keys, clients)

    def apply(self, sock: zmq.Socket) -> None:
        """Make ``sock`` a CURVE server (before it binds: options apply to later connections)."""
        sock.curve_secretkey = self._secret_key
        sock.curve_publickey = self.public_key
        sock.curve_server = True

    def stop(self) -> None:
        self.auth.stop()


# --------------------------------------------------------------------------- OSC and control

class SenderAllowList:
    """``osc.allow_senders``: the addresses OSC datagrams are taken from (empty: every sender).

    >>> allow = SenderAllowList(["127.0.0.1", "10.1.0.0/16"])
    >>> allow.allows(("127.0.0.1", 9000)), allow.allows(("10.1.2.3", 9000)), allow.allows(("127.0.0.2", 9000))
    (True, True, False)
    """

    def __init__(self, entries: list[str]) -> None:
        self.networks = [ipaddress.ip_network(e, strict=False) for e in entries]
        self._seen: dict[str, bool] = {}

    def allows(self, sender: tuple[Any, ...]) -> bool:
        """Whether a datagram from ``sender`` (a ``recvfrom`` address) may be read."""
        if not self.networks:
            return True
        host = str(sender[0])
        known = self._seen.get(host)
        if known is not None:
            return known
        try:
            addr = ipaddress.ip_address(host.split("%", 1)[0])
        except ValueError:
            ok = False
        else:
            if isinstance(addr, ipaddress.IPv6Address) and addr.ipv4_mapped is not None:
                addr = addr.ipv4_mapped  # a dual-stack socket reports IPv4 senders as ::ffff:a.b.c.d
            ok = any(addr in net for net in self.networks)
        if len(self._seen) >= _SENDER_CACHE_SIZE:  # many spoofed sources must not grow it
            self._seen.clear()
        self._seen[host] = ok
        return ok


def check_command(cmd: str, read_only: bool) -> None:
    """Refuse a command that changes the daemon when the control channel is read-only.

    Raises
    ------
    ProtocolError
        reason ``control_read_only``.
    """
    if read_only and cmd in MUTATING_COMMANDS:
        raise ProtocolError(f"control command {cmd!r} refused: this daemon's control channel is read-only "
                            f"(security.control_read_only); it answers {', '.join(READ_ONLY_COMMANDS)}",
                            reason="control_read_only")


def warn_exposure(config: Config) -> None:
    """Log, at every start, what an off-loopback setting exposes (SECURITY.md)."""
    zmq_remote = [k for k, e in (("zmq.frames", config.zmq.frames), ("zmq.results", config.zmq.results),
                                 ("zmq.control", config.zmq.control)) if not is_loopback_endpoint(e)]
    if zmq_remote and not config.security.curve:
        log.warning("%s off loopback without CURVE: anyone who reaches them can send frames, read every "
                    "result and use the control channel (security.curve)", ", ".join(zmq_remote))
    if config.osc.enabled and not is_loopback_endpoint(config.osc.listen) and not config.osc.allow_senders:
        log.warning("osc.listen %s takes frames from any host (OSC has no authentication; set osc.allow_senders)",
                    config.osc.listen)


# --------------------------------------------------------------------------- `motionwords keys`

def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``motionwords keys`` flags: ``server``, ``client NAME [--allow]``, ``list``."""
    from motionwords.daemon.cli import add_config_arguments

    sub = parser.add_subparsers(dest="keys_command", metavar="ACTION", required=True)
    p = sub.add_parser("server", help="make the daemon's key pair in security.key_dir (if it has none)")
    add_config_arguments(p)
    p = sub.add_parser("client", help="make a client key pair NAME.key / NAME.key_secret")
    p.add_argument("name", metavar="NAME")
    p.add_argument("-o", "--output", metavar="DIR", default=".", help="where to write it (default: here)")
    p.add_argument("--allow", action="store_true", help="also copy NAME.key into security.allowed_clients_dir")
    add_config_arguments(p)
    p = sub.add_parser("list", help="the daemon's key and the allowed client keys")
    add_config_arguments(p)


def main(argv: list[str] | None = None) -> int:
    """``motionwords keys`` on its own; exit 0, 1 (a key exists already) or 2 (usage: a bad name)."""
    from motionwords.daemon.cli import main as cli_main

    return cli_main(["keys", *(sys.argv[1:] if argv is None else argv)])


def run(args: argparse.Namespace) -> int:
    """Make or list the keys; 0 when done (errors raise: see ``motionwords.clients.command``)."""
    from motionwords.daemon.cli import load_cli_config

    cfg = load_cli_config(args).security
    if args.keys_command == "server":
        existed = (key_dir(cfg) / f"{SERVER_KEY_NAME}{SECRET_SUFFIX}").exists()
        public, _ = ensure_server_keys(cfg)
        allowed_clients_dir(cfg).mkdir(mode=0o700, parents=True, exist_ok=True)
        print(f"{'existing' if existed else 'new'} server key {public.decode('ascii')}: give clients "
              f"{key_dir(cfg) / (SERVER_KEY_NAME + PUBLIC_SUFFIX)} (--server-key)")
    elif args.keys_command == "client":
        public_path, secret_path = write_key_pair(args.output, args.name)
        print(f"client key pair {secret_path} (--client-key; keep it private) and {public_path}")
        if args.allow:
            clients = allowed_clients_dir(cfg)
            clients.mkdir(mode=0o700, parents=True, exist_ok=True)
            _write_new_file(clients / public_path.name, public_path.read_text(encoding="ascii"))
            print(f"allowed: {clients / public_path.name}")
    else:
        for title, folder in (("server", key_dir(cfg)), ("allowed clients", allowed_clients_dir(cfg))):
            keys = [k for k in list_keys(folder) if title != "server" or k.name == SERVER_KEY_NAME]
            print(f"{title} ({folder}): {len(keys)} key(s)")
            for k in keys:
                print(f"  {k.name:24s} {k.public_key}  {k.path}")
    sys.stdout.flush()
    return 0
