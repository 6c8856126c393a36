"""Field rules shared by every message: numbers, strings, "printable", names and skeletons.

The message classes in ``messages`` and the decoders in ``wire`` and ``osc`` check their
fields with the private helpers here, so that a rule (and the ``reason`` its violation
is counted under) is written once. The public validators, :func:`validate_stream_id`,
:func:`validate_joint_names` and :func:`validate_skeleton`, are for the daemon's control
commands, which take the same names from ``args`` that frames carry. Byte layouts and
topics live in ``wire``; size bounds in ``limits``.

"Printable" is defined by code points, not by Python's ``str.isprintable`` (which also
refuses the no-break space and the zero-width space): a string is printable unless it
holds a C0 or C1 control character (U+0000-U+001F, U+007F-U+009F), a line or paragraph
separator (U+2028, U+2029) or a surrogate (U+D800-U+DFFF). The set is fixed, so every
Unicode version and every language agrees on it. Lengths count code points (``len(str)``),
not bytes and not UTF-16 units.
"""

from __future__ import annotations

import functools
import math
import re
from typing import Any

import numpy as np

from motionwords.protocol.errors import DecodeError, InvalidFrame, LimitExceeded
from motionwords.protocol.limits import DEFAULT_LIMITS, Limits

__all__ = [
    "check_len",
    "NOT_PRINTABLE",
    "is_printable",
    "validate_stream_id",
    "validate_joint_names",
    "validate_skeleton",
]

#: The code points a stream id, joint name or skeleton id may not hold (see the module doc).
NOT_PRINTABLE = re.compile("[\x00-\x1f\x7f-\x9f\u2028\u2029\ud800-\udfff]")

# Control args/results are free-form; this bounds how deep _check_plain walks them.
_MAX_PLAIN_DEPTH = 32
_INT_MIN, _INT_MAX = -(2**63), 2**64 - 1  # what msgpack can carry
_PRINTABLE_RULE = "printable (no U+0000-U+001F, U+007F-U+009F, U+2028, U+2029 or surrogates)"
_NAMES_RULE = "joint names must be non-empty printable str"


def is_printable(text: str) -> bool:
    """Whether ``text`` holds none of the code points of :data:`NOT_PRINTABLE`.

    >>> is_printable("stage 1\u00a0left\u200b"), is_printable("a\\tb"), is_printable("a\u2028b")
    (True, False, False)
    """
    return NOT_PRINTABLE.search(text) is None


def _schema(owner: str, name: str, rule: str, value: Any) -> DecodeError:
    return DecodeError(
        f"{owner}.{name} must be {rule}, got {type(value).__name__} {value!r:.60}",
        reason="bad_schema",
    )


def _bad_value(owner: str, name: str, rule: str, value: Any) -> DecodeError:
    return DecodeError(f"{owner}.{name} must be {rule}, got {value!r:.60}", reason="bad_value")


def _int(owner: str, name: str, value: Any, minimum: int | None = 0) -> int:
    # numpy ints are welcome from local callers; bools are not ints here.
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise _schema(owner, name, "an int", value)
    value = int(value)
    if minimum is not None and value < minimum:
        raise _bad_value(owner, name, f"an int >= {minimum}", value)
    if not _INT_MIN <= value <= _INT_MAX:
        raise _bad_value(owner, name, "an int that fits in 64 bits", value)
    return value


def _float(owner: str, name: str, value: Any, lo: float | None = None, hi: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise _schema(owner, name, "a number", value)
    try:
        value = float(value)
    except OverflowError:  # an int beyond float range, from a local caller
        raise _bad_value(owner, name, "a finite number", value) from None
    if not math.isfinite(value):
        raise _bad_value(owner, name, "a finite number", value)
    if lo is not None and value < lo:
        raise _bad_value(owner, name, f"a number >= {lo}" if hi is None else f"in [{lo}, {hi}]", value)
    if hi is not None and value > hi:
        raise _bad_value(owner, name, f"a number <= {hi}" if lo is None else f"in [{lo}, {hi}]", value)
    return value


def _str(owner: str, name: str, value: Any, *, optional: bool = False, empty: bool = False) -> str | None:
    if value is None and optional:
        return None
    if not isinstance(value, str):
        raise _schema(owner, name, "a str" + (" or None" if optional else ""), value)
    if not value and not empty:
        raise _bad_value(owner, name, "a non-empty str", value)
    return value


def _id(owner: str, name: str, value: Any) -> str:
    """A non-empty printable str: stream ids and skeleton ids (lengths are checked by the caller)."""
    text = _str(owner, name, value)
    assert text is not None  # _str without optional never returns None
    # Ids end up in topics, OSC addresses and log lines.
    if not is_printable(text):
        raise _bad_value(owner, name, _PRINTABLE_RULE, text)
    return text


def _stream(owner: str, value: Any) -> str:
    return _id(owner, "stream", value)


def check_len(value: Any, what: str, limit: int, limit_name: str) -> None:
    """Refuse a string longer than ``limit`` code points as ``too_long``, naming ``limit_name``."""
    if isinstance(value, str) and len(value) > limit:
        raise LimitExceeded(f"{what} {value[:40]!r}... is {len(value)} characters; the limit is "
                            f"{limit_name}={limit}", reason="too_long")


# A stream sends the same names with every frame: checking each distinct tuple once
# takes the name loop off the hot path.
@functools.lru_cache(maxsize=256)
def _joint_names_problem(joints: tuple[Any, ...]) -> str | None:
    # Printable: names are written into OSC strings, where a NUL would end them.
    if not all(isinstance(name, str) and name and is_printable(name) for name in joints):
        return _NAMES_RULE
    if len(set(joints)) != len(joints):
        dup = next(name for i, name in enumerate(joints) if name in joints[:i])
        return f"joint names must be unique; {dup!r} appears twice"
    return None


def _names_problem(joints: tuple[Any, ...]) -> str | None:
    try:
        return _joint_names_problem(joints)
    except TypeError:  # an unhashable element: certainly not a str
        return _NAMES_RULE


def _check_plain(value: Any, where: str, depth: int = 0) -> None:
    """Refuse anything msgpack cannot carry as plain data (numpy scalars, objects)."""
    if depth > _MAX_PLAIN_DEPTH:
        raise DecodeError(f"{where} nests deeper than {_MAX_PLAIN_DEPTH} levels", reason="bad_schema")
    if value is None or isinstance(value, (bool, float, str, bytes)):
        return
    if type(value) is int:
        if not _INT_MIN <= value <= _INT_MAX:
            raise DecodeError(f"{where} = {value} does not fit in 64 bits", reason="bad_value")
        return
    if isinstance(value, (list, tuple)):
        for i, item in enumerate(value):
            _check_plain(item, f"{where}[{i}]", depth + 1)
        return
    if isinstance(value, dict):
        for key, item in value.items():
            if not isinstance(key, str):
                raise DecodeError(f"{where} has a {type(key).__name__} key {key!r:.40}; keys must be str",
                                  reason="bad_schema")
            _check_plain(item, f"{where}[{key!r}]", depth + 1)
        return
    raise DecodeError(
        f"{where} is a {type(value).__module__}.{type(value).__name__}; only None, bool, int, float, "
        "str, bytes, list and dict with str keys cross the wire (convert numpy scalars with .item())",
        reason="bad_schema",
    )


def validate_stream_id(stream: Any, limits: Limits = DEFAULT_LIMITS) -> str:
    """``stream`` if it is a valid stream id, as a frame's ``stream`` must be.

    Raises
    ------
    DecodeError
        ``bad_schema`` (not a str), ``bad_value`` (empty or not printable).
    LimitExceeded
        ``too_long``: more than ``limits.max_stream_id_len`` code points.
    """
    text = _stream("stream id", stream)
    check_len(text, "stream id", limits.max_stream_id_len, "max_stream_id_len")
    return text


def validate_joint_names(joints: Any, limits: Limits = DEFAULT_LIMITS, *, owner: str = "joints") -> tuple[str, ...]:
    """``joints`` as a tuple if it is a valid joint-name list, as a frame's ``joints`` must be.

    Checked in this order: a list or tuple (``bad_schema``); at most ``limits.max_joints``
    names (``too_many_joints``); at least one, each a non-empty printable str, no two equal
    (``bad_joints``); each at most ``limits.max_name_len`` code points (``too_long``).

    Raises
    ------
    DecodeError, LimitExceeded, InvalidFrame
        With the reasons above.
    """
    if not isinstance(joints, (list, tuple)):
        raise _schema(owner, "joints", "an array of str", joints)
    if len(joints) > limits.max_joints:
        raise LimitExceeded(f"{owner} names {len(joints)} joints; the limit is max_joints={limits.max_joints}",
                            reason="too_many_joints")
    names = tuple(joints)
    if not names:
        raise InvalidFrame(f"{owner} names no joints; at least one is needed", reason="bad_joints")
    problem = _names_problem(names)
    if problem is not None:
        raise InvalidFrame(f"{owner}: {problem}, got {names!r:.80}", reason="bad_joints")
    longest = max(names, key=len)
    check_len(longest, "joint name", limits.max_name_len, "max_name_len")
    return names


def validate_skeleton(skeleton: Any, joints: Any, limits: Limits = DEFAULT_LIMITS) -> tuple[str, ...]:
    """The joint names of a ``declare_skeleton`` command, checked as a frame's are.

    Parameters
    ----------
    skeleton : str
        The skeleton id: non-empty, printable, at most ``limits.max_name_len`` code points.
    joints : list of str
        Its joint names, with the rules of :func:`validate_joint_names`.
    limits : Limits

    Returns
    -------
    tuple of str
        The names, ready to store.

    Raises
    ------
    ProtocolError
        ``DecodeError`` (``bad_schema``, ``bad_value``), ``LimitExceeded`` (``too_long``,
        ``too_many_joints``) or ``InvalidFrame`` (``bad_joints``): the reasons a frame
        carrying the same id or names would be refused with. The id is checked first.

    Examples
    --------
    >>> validate_skeleton("rig-a", ["hips", "head"])
    ('hips', 'head')
    >>> validate_skeleton("rig-a", ["hips", "hips"])
    Traceback (most recent call last):
    ...
    motionwords.protocol.errors.InvalidFrame: skeleton 'rig-a': joint names must be unique; 'hips' appears twice, got ('hips', 'hips')
    """
    sk = _id("declare_skeleton", "skeleton", skeleton)
    check_len(sk, "skeleton id", limits.max_name_len, "max_name_len")
    return validate_joint_names(joints, limits, owner=f"skeleton {sk!r:.60}")

