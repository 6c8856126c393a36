"""CURVE for the clients: the keys a client needs to reach a daemon with ``security.curve`` on.

A client of such a daemon holds its own key pair (``NAME.key_secret``, made by ``motionwords
keys client NAME``; its public half must be in the daemon's allowed folder) and the daemon's
public key (``server.key``). :class:`CurveClient` reads both and sets them on a socket before
it connects; :func:`add_arguments` and :func:`from_args` give every client command the same
``--server-key`` / ``--client-key`` flags. Uses only pyzmq (``zmq.auth`` reads the zcert files):
clients never import the daemon.
"""

from __future__ import annotations

import argparse
import stat
from dataclasses import dataclass
from pathlib import Path

import zmq
import zmq.auth

from motionwords.protocol.errors import MotionwordsError, UsageError

__all__ = ["CurveClient", "add_arguments", "from_args"]


@dataclass(frozen=True, slots=True)
class CurveClient:
    """A client's CURVE keys (Z85 bytes): the daemon's public key and the client's own pair."""

    server_key: bytes
    public_key: bytes
    secret_key: bytes

    @classmethod
    def from_files(cls, server_key_file: str | Path, client_key_file: str | Path) -> CurveClient:
        """Read ``server.key`` (public) and the client's ``NAME.key_secret``.

        Raises
        ------
        MotionwordsError
            A missing or unreadable file, no key in it, or a secret file that group or others may read.
        """
        try:
            server_key, _ = zmq.auth.load_certificate(server_key_file)
            mode = Path(client_key_file).stat().st_mode
            public_key, secret_key = zmq.auth.load_certificate(client_key_file)
        except (OSError, ValueError) as exc:
            raise MotionwordsError(f"cannot read the CURVE keys: {exc}") from exc
        if not secret_key:
            raise MotionwordsError(f"{client_key_file} holds no secret key (--client-key takes a .key_secret file)")
        if mode & (stat.S_IRWXG | stat.S_IRWXO):
            raise MotionwordsError(f"{client_key_file} has mode {stat.S_IMODE(mode):04o}: a secret key must be "
                                   f"readable by its owner only (chmod 600 {client_key_file})")
        return cls(server_key, public_key, secret_key)

    def apply(self, sock: zmq.Socket) -> None:
        """Make ``sock`` a CURVE client of the daemon (call before ``connect``)."""
        sock.curve_serverkey = self.server_key
        sock.curve_publickey = self.public_key
        sock.curve_secretkey = self.secret_key


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``--server-key FILE`` and ``--client-key FILE`` (both, for a daemon with CURVE on)."""
    parser.add_argument("--server-key", metavar="FILE",
                        help="the daemon's public key (server.key): connect with CURVE (needs --client-key)")
    parser.add_argument("--client-key", metavar="FILE",
                        help="this client's key pair (NAME.key_secret from `motionwords keys client NAME`)")


def from_args(args: argparse.Namespace) -> CurveClient | None:
    """The keys named by the flags of :func:`add_arguments`; None when neither is given."""
    server, client = getattr(args, "server_key", None), getattr(args, "client_key", None)
    if server is None and client is None:
        return None
    if server is None or client is None:
        raise UsageError("CURVE needs both --server-key (the daemon's server.key) and --client-key "
                         "(this client's .key_secret)")
    return CurveClient.from_files(server, client)
