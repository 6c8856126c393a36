"""Field rules shared by every message and setting: numbers, ranges, strings, "printable", poses.

Each check takes the field's owner and name, returns the value normalised (``int``,
``float``, ``str``) and raises a :class:`~motionwords.protocol.errors.DecodeError` whose
``reason`` is the one its violation is counted under (``bad_schema``: the wrong type;
``bad_value``: the right type, a value not allowed), so that a rule is written once for
the message classes in ``messages``, the decoders in ``wire`` and ``osc`` and the daemon's
control commands. :func:`check_range` is the one range rule for configuration and engine
parameters too: it raises the error class its caller names. Stream ids, joint names and
the ``Limits`` that bound them live in ``names``; byte layouts and topics in ``wire``.

"Printable" is defined by code points, not by Python's ``str.isprintable`` (which also
refuses the no-break space and the zero-width space): a string is printable unless it
holds a C0 or C1 control character (U+0000-U+001F, U+007F-U+009F), a line or paragraph
separator (U+2028, U+2029) or a surrogate (U+D800-U+DFFF). The set is fixed, so every
Unicode version and every language agrees on it. Lengths count code points (``len(str)``),
not bytes and not UTF-16 units.
"""

from __future__ import annotations

import math
import re
from typing import Any

import numpy as np
from numpy.typing import NDArray

from motionwords.protocol.errors import ConfigError, DecodeError, InvalidFrame, ParameterError

__all__ = [
    "NOT_PRINTABLE",
    "PRINTABLE_RULE",
    "is_printable",
    "check_range",
    "schema_error",
    "value_error",
    "check_int",
    "check_float",
    "check_str",
    "check_id",
    "check_stream",
    "check_plain",
    "check_positions",
]

#: The code points a stream id, joint name or skeleton id may not hold (see the module doc).
NOT_PRINTABLE = re.compile("[\x00-\x1f\x7f-\x9f\u2028\u2029\ud800-\udfff]")
#: How error messages state the rule of :func:`is_printable`.
PRINTABLE_RULE = "printable (no U+0000-U+001F, U+007F-U+009F, U+2028, U+2029 or surrogates)"

# Control args/results are free-form; this bounds how deep check_plain walks them.
_MAX_PLAIN_DEPTH = 32
_INT_MIN, _INT_MAX = -(2**63), 2**64 - 1  # what msgpack can carry


def is_printable(text: str) -> bool:
    """Whether ``text`` holds none of the code points of :data:`NOT_PRINTABLE`.

    >>> is_printable("stage 1\u00a0left\u200b"), is_printable("a\\tb"), is_printable("a\u2028b")
    (True, False, False)
    """
    return NOT_PRINTABLE.search(text) is None


def _interval(lo: float | None, hi: float | None, lo_open: bool, hi_open: bool) -> str:
    if lo is not None and hi is not None:
        return f"in {'(' if lo_open else '['}{lo}, {hi}{')' if hi_open else ']'}"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {lo}"
    if hi is not None:
        return f"{'<' if hi_open else '<='} {hi}"
    return "finite"


def check_range(name: str, value: Any, *, lo: float | None = None, hi: float | None = None,
                lo_open: bool = False, hi_open: bool = False, integer: bool = False,
                error: type[Exception] = ConfigError) -> Any:
    """``value`` if it is a number (an int when ``integer``) within the bounds, else ``error``.

    The one range rule of the project: configuration keys, engine parameters and limits
    all state it the same way. ``lo``/``hi`` are inclusive unless ``lo_open``/``hi_open``;
    ``None`` leaves that side unbounded. ``bool`` is never a number here (``true`` in TOML
    is a mistake, not 1), and NaN lies in no range.

    Parameters
    ----------
    name : str
        A config key (``"window.hop_s"``) or parameter name. ``value`` is returned unchanged.
    integer : bool
        Require an int (numpy integers count), not a float such as ``2.0``.
    error : type of Exception
        The class raised. :class:`~motionwords.protocol.errors.ConfigError` (the default)
        gets ``key=name`` and the message ``"must be <rule>, got <value>"``; any other class
        gets ``"<name> must be <rule>, got <value>"`` (a ``ProtocolError`` with reason
        ``bad_value``, or ``bad_schema`` for a value of the wrong type).

    Raises
    ------
    error
        The message names the key, the rule and what arrived.

    Examples
    --------
    >>> check_range("window.top_k", 5, lo=1, integer=True)
    5
    >>> check_range("window.hop_s", 0.0, lo=0.0, hi=10.0, lo_open=True)
    Traceback (most recent call last):
    ...
    motionwords.protocol.errors.ConfigError: config key 'window.hop_s': must be in (0.0, 10.0], got 0.0
    >>> check_range("limits.max_joints", True, lo=1, integer=True)
    Traceback (most recent call last):
    ...
    motionwords.protocol.errors.ConfigError: config key 'limits.max_joints': must be an int >= 1, got bool True
    """
    kind = (int, np.integer) if integer else (int, float, np.integer, np.floating)
    wrong_type = isinstance(value, bool) or not isinstance(value, kind)
    if not wrong_type:
        below = lo is not None and not (value > lo if lo_open else value >= lo)
        above = hi is not None and not (value < hi if hi_open else value <= hi)
        # NaN compares false with everything: with no bound at all it still fails here.
        if not (below or above or (isinstance(value, (float, np.floating)) and not math.isfinite(value))):
            return value
    rule = ("an int " if integer else "a number " if wrong_type else "") + _interval(lo, hi, lo_open, hi_open)
    raise _range_error(name, value, "a finite number" if rule == "finite" else rule, wrong_type, error)


def _range_error(name: str, value: Any, rule: str, wrong_type: bool, error: type[Exception]) -> Exception:
    got = f"{type(value).__name__} {value!r:.60}" if wrong_type else f"{value!r:.60}"
    if issubclass(error, ConfigError):
        return error(f"must be {rule}, got {got}", key=name)
    if issubclass(error, DecodeError):
        return error(f"{name} must be {rule}, got {got}", reason="bad_schema" if wrong_type else "bad_value")
    if issubclass(error, ParameterError):
        return error(f"{name} must be {rule}, got {got}", parameter=name)
    return error(f"{name} must be {rule}, got {got}")


def schema_error(owner: str, name: str, rule: str, value: Any) -> DecodeError:
    """``bad_schema``: ``owner.name`` has the wrong type (the error, to raise)."""
    return DecodeError(
        f"{owner}.{name} must be {rule}, got {type(value).__name__} {value!r:.60}",
        reason="bad_schema",
    )


def value_error(owner: str, name: str, rule: str, value: Any) -> DecodeError:
    """``bad_value``: ``owner.name`` has the right type and a value not allowed (the error, to raise)."""
    return DecodeError(f"{owner}.{name} must be {rule}, got {value!r:.60}", reason="bad_value")


def check_int(owner: str, name: str, value: Any, minimum: int | None = 0) -> int:
    """``value`` as an int >= ``minimum`` (``None``: any) that msgpack can carry (64 bits).

    numpy integers are welcome from local callers; ``bool`` is not an int here.
    """
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise schema_error(owner, name, "an int", value)
    value = int(value)
    if minimum is not None and value < minimum:
        raise value_error(owner, name, f"an int >= {minimum}", value)
    if not _INT_MIN <= value <= _INT_MAX:
        raise value_error(owner, name, "an int that fits in 64 bits", value)
    return value


def check_float(owner: str, name: str, value: Any, lo: float | None = None, hi: float | None = None) -> float:
    """``value`` as a finite float in ``[lo, hi]`` (either side ``None``: unbounded)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise schema_error(owner, name, "a number", value)
    try:
        value = float(value)
    except OverflowError:  # an int beyond float range, from a local caller
        raise value_error(owner, name, "a finite number", value) from None
    if not math.isfinite(value):
        raise value_error(owner, name, "a finite number", value)
    if lo is not None and value < lo:
        raise value_error(owner, name, f"a number >= {lo}" if hi is None else f"in [{lo}, {hi}]", value)
    if hi is not None and value > hi:
        raise value_error(owner, name, f"a number <= {hi}" if lo is None else f"in [{lo}, {hi}]", value)
    return value


def check_str(owner: str, name: str, value: Any, *, optional: bool = False, empty: bool = False) -> str | None:
    """``value`` if it is a str (non-empty unless ``empty``; or ``None`` when ``optional``)."""
    if value is None and optional:
        return None
    if not isinstance(value, str):
        raise schema_error(owner, name, "a str" + (" or None" if optional else ""), value)
    if not value and not empty:
        raise value_error(owner, name, "a non-empty str", value)
    return value


def check_id(owner: str, name: str, value: Any) -> str:
    """A non-empty printable str: stream ids and skeleton ids (lengths are checked by the caller)."""
    text = check_str(owner, name, value)
    assert text is not None  # check_str without optional never returns None
    # Ids end up in topics, OSC addresses and log lines.
    if not is_printable(text):
        raise value_error(owner, name, PRINTABLE_RULE, text)
    return text


def check_stream(owner: str, value: Any) -> str:
    """``owner.stream``: :func:`check_id` of a stream id."""
    return check_id(owner, "stream", value)


def check_plain(value: Any, where: str, depth: int = 0) -> None:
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
            check_plain(item, f"{where}[{i}]", depth + 1)
        return
    if isinstance(value, dict):
        for key, item in value.items():
            if not isinstance(key, str):
                raise DecodeError(f"{where} has a {type(key).__name__} key {key!r:.40}; keys must be str",
                                  reason="bad_schema")
            check_plain(item, f"{where}[{key!r}]", depth + 1)
        return
    raise DecodeError(
        f"{where} is a {type(value).__module__}.{type(value).__name__}; only None, bool, int, float, "
        "str, bytes, list and dict with str keys cross the wire (convert numpy scalars with .item())",
        reason="bad_schema",
    )


def check_positions(pos: Any, owner: str, n_joints: int | None) -> NDArray[np.float32]:
    """``pos`` as a read-only float32 (n, 3) array, n >= 1 (= ``n_joints`` when given), all finite.

    ``InvalidFrame``: ``bad_shape`` (not numbers of that shape), ``non_finite`` (NaN, inf,
    or beyond float32). The caller's array is copied unless it is already read-only float32.
    """
    try:
        # float64 input beyond float32 range becomes inf here; non_finite reports it.
        with np.errstate(over="ignore", invalid="ignore"):
            pos = np.asarray(pos, dtype=np.float32)
    except (TypeError, ValueError, OverflowError) as exc:
        raise InvalidFrame(f"{owner}: positions are not numeric (n_joints, 3): {exc}",
                           reason="bad_shape") from exc
    if pos.ndim != 2 or pos.shape[1] != 3 or pos.shape[0] == 0:
        raise InvalidFrame(f"{owner}: positions must have shape (n_joints >= 1, 3), got {pos.shape}",
                           reason="bad_shape")
    if n_joints is not None and pos.shape[0] != n_joints:
        raise InvalidFrame(f"{owner} names {n_joints} joints but carries {pos.shape[0]} positions",
                           reason="bad_shape")
    if not np.isfinite(pos).all():
        bad = int(np.flatnonzero(~np.isfinite(pos).all(axis=1))[0])
        raise InvalidFrame(f"{owner}: position of joint {bad} is not finite ({pos[bad].tolist()})",
                           reason="non_finite")
    if pos.flags.writeable:
        pos = pos.copy()  # the caller keeps its array; ours must not change under us
        pos.flags.writeable = False
    return pos
