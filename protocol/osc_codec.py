"""Generic OSC datagrams, no addresses: the bounded walker (in) and python-osc's builders (out).

Inbound datagrams are split by our own walker and only the messages are handed to
python-osc's ``OscMessage``: its ``OscBundle`` loops forever on a negative element size
(a 20-byte datagram hangs it), recurses once per nested bundle and logs to the root
logger; ``OscMessage`` raises a bare ``UnicodeDecodeError`` on non-UTF-8 strings and
silently skips unknown type tags. Here every failure is a ``DecodeError`` (``osc_parse``,
``osc_address``, ``osc_args``) or ``LimitExceeded`` (``too_large``), nesting is bounded and
bundle time tags are ignored. What the addresses mean is the caller's: motionwords' own
in :mod:`motionwords.protocol.osc`, VMC's in :mod:`motionwords.protocol.vmc`.
"""

from __future__ import annotations

import functools
import re
import struct
from typing import Any

from pythonosc import osc_message
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message_builder import OscMessageBuilder
from pythonosc.parsing import osc_types

from motionwords.protocol.errors import DecodeError, LimitExceeded
from motionwords.protocol.limits import DEFAULT_LIMITS, Limits

__all__ = ["is_bundle", "split_datagram", "message_address", "parse_message", "read_string", "is_number",
           "build_message", "build_bundle", "int_arg", "osc_name"]

_BUNDLE_PREFIX = b"#bundle\x00"
_BUNDLE_HEADER_BYTES = 16  # "#bundle\0" + 8-byte time tag
_MAX_BUNDLE_DEPTH = 8
_INT32_MAX = 2**31 - 1
_UNSAFE_OSC_CHARS = re.compile(r"[^A-Za-z0-9_-]")
_ARG_TAGS = frozenset("ifhds")  # all motionwords and VMC messages need; arrays, blobs, T/F/N are refused
# python-osc's ParseErrors and, from OscMessage, bare UnicodeDecodeError (a ValueError);
# the rest guard against other python-osc versions. Translated once, in parse_message.
_OSC_ERRORS = (osc_types.ParseError, osc_message.ParseError, ValueError, IndexError, TypeError,
               struct.error, OverflowError)


def _split_bundle(dgram: bytes, depth: int, out: list[bytes]) -> None:
    """Append the message elements of bundle ``dgram`` to ``out``, depth-first, in order."""
    if len(dgram) < _BUNDLE_HEADER_BYTES:
        raise DecodeError(f"OSC bundle is {len(dgram)} bytes, shorter than its 16-byte header",
                          reason="osc_parse")
    i = _BUNDLE_HEADER_BYTES
    while i < len(dgram):
        if i + 4 > len(dgram):
            raise DecodeError(f"OSC bundle element size truncated at byte {i}", reason="osc_parse")
        size = int.from_bytes(dgram[i:i + 4], "big", signed=True)
        i += 4
        if size <= 0 or size % 4 or i + size > len(dgram):
            raise DecodeError(f"OSC bundle element at byte {i - 4} has size {size}; it must be a positive "
                              f"multiple of 4 within the {len(dgram)}-byte bundle", reason="osc_parse")
        element = dgram[i:i + size]
        i += size
        if element.startswith(b"/"):
            out.append(element)
        elif element.startswith(_BUNDLE_PREFIX):
            if depth >= _MAX_BUNDLE_DEPTH:
                raise DecodeError(f"OSC bundles nest deeper than {_MAX_BUNDLE_DEPTH}", reason="osc_parse")
            _split_bundle(element, depth + 1, out)
        else:
            raise DecodeError(f"OSC bundle element {element[:16]!r} is neither a message nor a bundle",
                              reason="osc_parse")


def parse_message(element: bytes, addresses: tuple[str, ...] | None = None) -> tuple[str, list[Any]]:
    """(address, args) of one OSC message from :func:`split_datagram`.

    Only the ``addresses`` given pass (any when ``None``); another is ``osc_address``. Type
    tags outside ``ifhds`` are ``osc_args``; anything that does not parse ``osc_parse``.
    Strings and arguments are read as python-osc reads them; a message whose every part
    is complete is read here directly (``struct``), anything else by python-osc itself,
    so values, refusals and their texts are python-osc's either way.
    """
    # OSC pads every part to 4 bytes; python-osc would zero-fill a cut-off final float.
    if len(element) % 4:
        raise DecodeError(f"OSC message of {len(element)} bytes; OSC messages are a multiple of 4 bytes",
                          reason="osc_parse")
    head = _head(element)
    if head is None:  # python-osc raises what it raises
        try:
            address, index = osc_types.get_string(element, 0)
            tags, index = osc_types.get_string(element, index) if index < len(element) else (",", index)
        except _OSC_ERRORS as exc:
            raise DecodeError(f"OSC message {element[:24]!r} does not parse: {exc}", reason="osc_parse") from exc
    else:
        address, tags, index = head
    if addresses is not None and address not in addresses:
        raise DecodeError(f"OSC address {address!r:.60} is not one of {', '.join(addresses)}", reason="osc_address")
    if not tags.startswith(",") or not _ARG_TAGS.issuperset(tags[1:]):
        raise DecodeError(f"{address}: type tags {tags!r:.40} must be ',' then only i, h, f, d, s",
                          reason="osc_args")
    args = _arguments(element, index, tags) if head is not None else None
    if args is not None:
        return address, args
    try:
        return address, osc_message.OscMessage(element).params
    except _OSC_ERRORS as exc:
        raise DecodeError(f"{address}: arguments do not parse: {exc}", reason="osc_parse") from exc


def _head(element: bytes) -> tuple[str, str, int] | None:
    """(address, type tags, index of the first argument) as python-osc reads them, or None where it raises."""
    address = read_string(element, 0)
    if address is None:
        return None
    if address[1] >= len(element):
        return address[0], ",", address[1]
    tags = read_string(element, address[1])
    return None if tags is None else (address[0], tags[0], tags[1])


def read_string(data: bytes, index: int) -> tuple[str, int] | None:
    """python-osc's ``get_string`` (text up to the NUL, padded to 4 bytes), or None where it raises."""
    nul = data.find(b"\x00", index)
    if nul < 0:
        return None
    end = index + ((nul - index) // 4 + 1) * 4
    if end > len(data):
        return None
    try:
        return data[index:nul].decode("utf-8"), end
    except UnicodeDecodeError:
        return None


_FIXED = {"i": ("i", 4), "h": ("q", 8), "f": ("f", 4), "d": ("d", 8)}
_MAX_PLANNED_TAGS = 64  # type tags (with the comma) of the messages read by a cached plan


@functools.lru_cache(maxsize=256)
def _plan(tags: str) -> tuple[struct.Struct | None, ...]:
    """How to read the arguments of ``tags`` (``ifhds`` only): runs of fixed-size ones as one
    big-endian ``struct``, ``None`` for each string."""
    plan: list[struct.Struct | None] = []
    run = ""
    for tag in tags[1:]:
        if tag == "s":
            if run:
                plan.append(struct.Struct(">" + run))
                run = ""
            plan.append(None)
        else:
            run += _FIXED[tag][0]
    if run:
        plan.append(struct.Struct(">" + run))
    return tuple(plan)


def _arguments(data: bytes, index: int, tags: str) -> list[Any] | None:
    """The arguments python-osc reads for ``tags`` (``ifhds`` only) from ``index``; None if one is cut off."""
    if len(tags) > _MAX_PLANNED_TAGS:
        return None  # a sender's own long lists: python-osc reads them, and the plans stay small
    args: list[Any] = []
    n_bytes = len(data)
    for part in _plan(tags):
        if part is None:
            text = read_string(data, index)
            if text is None:
                return None
            args.append(text[0])
            index = text[1]
        else:
            if index + part.size > n_bytes:
                return None  # python-osc zero-fills a float here and refuses the others
            args.extend(part.unpack_from(data, index))
            index += part.size
    return args


def is_bundle(datagram: bytes) -> bool:
    """True when ``datagram`` is an OSC bundle (starts with ``#bundle\\0``)."""
    return bytes(datagram[:8]) == _BUNDLE_PREFIX


def split_datagram(datagram: bytes, limits: Limits = DEFAULT_LIMITS) -> list[bytes]:
    """The OSC messages of one datagram, in order: itself, or a bundle's messages depth-first.

    Raises ``LimitExceeded`` (``too_large``: over ``max_message_bytes``) or ``DecodeError``
    (``osc_parse``: neither a message nor a well-framed bundle, nesting > 8). Bundle time
    tags are ignored. The messages are not parsed: see :func:`message_address` and
    :func:`parse_message`.
    """
    n_bytes = memoryview(datagram).nbytes
    if n_bytes > limits.max_message_bytes:
        raise LimitExceeded(f"OSC datagram is {n_bytes} bytes; the limit is max_message_bytes="
                            f"{limits.max_message_bytes}", reason="too_large")
    datagram = bytes(datagram)
    if datagram.startswith(_BUNDLE_PREFIX):
        out: list[bytes] = []
        _split_bundle(datagram, 0, out)
        return out
    if not datagram.startswith(b"/"):
        raise DecodeError(f"datagram {datagram[:16]!r} is neither an OSC message nor a bundle", reason="osc_parse")
    return [datagram]


def message_address(element: bytes) -> str:
    """The address of one OSC message from :func:`split_datagram`; ``DecodeError`` ``osc_parse`` if none."""
    if len(element) % 4:
        raise DecodeError(f"OSC message of {len(element)} bytes; OSC messages are a multiple of 4 bytes",
                          reason="osc_parse")
    head = read_string(element, 0)
    if head is not None:
        return head[0]
    try:
        return osc_types.get_string(element, 0)[0]
    except _OSC_ERRORS as exc:
        raise DecodeError(f"OSC message {element[:24]!r} does not parse: {exc}", reason="osc_parse") from exc


def is_number(x: Any) -> bool:
    """An OSC numeric argument as parsed: int or float, never bool."""
    return type(x) is int or type(x) is float


# -- out ---------------------------------------------------------------------------


def build_message(address: str, *args: tuple[Any, str]) -> osc_message.OscMessage:
    """One OSC message from ``(value, type tag)`` pairs (python-osc's builder)."""
    builder = OscMessageBuilder(address=address)
    for value, tag in args:
        builder.add_arg(value, tag)
    return builder.build()


def build_bundle(messages: list[osc_message.OscMessage]) -> bytes:
    """One bundle datagram of ``messages``, time tag "immediately"."""
    builder = OscBundleBuilder(IMMEDIATELY)
    for msg in messages:
        builder.add_content(msg)
    return builder.build().dgram


def int_arg(value: int) -> tuple[int, str]:
    """``value`` tagged ``i`` (int32) when it fits, else ``h`` (int64)."""
    return (value, "i") if -_INT32_MAX - 1 <= value <= _INT32_MAX else (value, "h")


@functools.lru_cache(maxsize=256)
def osc_name(stream: str) -> str:
    """``stream`` made safe for one OSC address part: ``[A-Za-z0-9_-]``, others become ``_``.

    TouchDesigner turns addresses into channel names, so only the plainest
    characters survive. Distinct ids can collide ("a b", "a_b"); ``/mw/match``
    carries the exact id.

    >>> osc_name("stage 1/left")
    'stage_1_left'
    """
    return _UNSAFE_OSC_CHARS.sub("_", stream)
