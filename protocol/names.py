"""Stream ids, skeleton ids and joint names: the rules and length limits frames and commands share.

A frame names its stream and its joints (or a skeleton declared on the control channel);
``declare_skeleton`` takes the same names from its ``args``. Both go through the checks
here, so a name a frame would be refused with is refused by the command with the same
``reason``: ``bad_schema``/``bad_value`` (from :mod:`~motionwords.protocol.fields`),
``too_long`` and ``too_many_joints`` (:class:`~motionwords.protocol.limits.Limits`),
``bad_joints`` (empty, not printable, repeated). Scalar field rules live in ``fields``,
the bounds themselves in ``limits``.
"""

from __future__ import annotations

import functools
from typing import Any

from motionwords.protocol.errors import InvalidFrame, LimitExceeded
from motionwords.protocol.fields import check_id, check_stream, is_printable, schema_error
from motionwords.protocol.limits import DEFAULT_LIMITS, Limits

__all__ = [
    "NAMES_RULE",
    "check_len",
    "joint_names_problem",
    "validate_stream_id",
    "validate_joint_names",
    "validate_skeleton",
]

#: How error messages state the rule for joint names.
NAMES_RULE = "joint names must be non-empty printable str"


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
        return NAMES_RULE
    if len(set(joints)) != len(joints):
        dup = next(name for i, name in enumerate(joints) if name in joints[:i])
        return f"joint names must be unique; {dup!r} appears twice"
    return None


def joint_names_problem(joints: tuple[Any, ...]) -> str | None:
    """What is wrong with the joint names ``joints`` (a sentence), or ``None`` if nothing.

    Each must be a non-empty printable str, no two equal. Lengths and counts are the
    caller's (:func:`validate_joint_names`). Cached per distinct tuple.

    >>> joint_names_problem(("hips", "head")), joint_names_problem(("hips", "hips"))
    (None, "joint names must be unique; 'hips' appears twice")
    """
    try:
        return _joint_names_problem(joints)
    except TypeError:  # an unhashable element: certainly not a str
        return NAMES_RULE


def validate_stream_id(stream: Any, limits: Limits = DEFAULT_LIMITS) -> str:
    """``stream`` if it is a valid stream id, as a frame's ``stream`` must be.

    Raises
    ------
    DecodeError
        ``bad_schema`` (not a str), ``bad_value`` (empty or not printable).
    LimitExceeded
        ``too_long``: more than ``limits.max_stream_id_len`` code points.
    """
    text = check_stream("stream id", stream)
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
        raise schema_error(owner, "joints", "an array of str", joints)
    if len(joints) > limits.max_joints:
        raise LimitExceeded(f"{owner} names {len(joints)} joints; the limit is max_joints={limits.max_joints}",
                            reason="too_many_joints")
    names = tuple(joints)
    if not names:
        raise InvalidFrame(f"{owner} names no joints; at least one is needed", reason="bad_joints")
    problem = joint_names_problem(names)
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
    motionwords.protocol.errors.InvalidFrame: skeleton 'rig-a': joint names must be unique; 'hips' appears twice,
    got ('hips', 'hips')
    """
    sk = check_id("declare_skeleton", "skeleton", skeleton)
    check_len(sk, "skeleton id", limits.max_name_len, "max_name_len")
    return validate_joint_names(joints, limits, owner=f"skeleton {sk!r:.60}")
