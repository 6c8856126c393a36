"""The HIERARCHY section of a BVH file: :class:`Skeleton` and its parser.

A small cursor over the section's tokens reads one statement at a time (``ROOT name {``,
``JOINT name {``, ``OFFSET x y z``, ``CHANNELS n ...``, ``End Site {``, ``}``); reading
past the last token is an explicit "the hierarchy ends inside ..." error, never an
``IndexError``. The MOTION block, whole files and writing live in
:mod:`motionwords.protocol.bvh`, forward kinematics in :mod:`motionwords.protocol.kinematics`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from motionwords.protocol.errors import BvhError

__all__ = ["CHANNEL_NAMES", "Skeleton", "parse_hierarchy"]

#: Channel names, lower-cased as matched -> the spelling stored in :attr:`Skeleton.channels`.
CHANNEL_NAMES: dict[str, str] = {
    f"{axis}{kind}": f"{axis.upper()}{kind}" for kind in ("position", "rotation") for axis in "xyz"
}
#: Exact spellings first (the common case), lower-case spellings as the fallback.
_CHANNEL_SPELLING = {v: v for v in CHANNEL_NAMES.values()} | CHANNEL_NAMES
_KEYWORDS = {w: w for w in ("ROOT", "JOINT", "OFFSET", "CHANNELS", "END", "{", "}")} | {"End": "END"}
_END_SITE = -1  # on the stack of open blocks: an End Site (joints are >= 0)


@dataclass(frozen=True, slots=True, eq=False)
class Skeleton:
    """A BVH HIERARCHY.

    Attributes
    ----------
    names : tuple of str, length n_joints
        Joint names in file order (the ROOT first). End Sites are not joints.
    parents : int32 (n_joints,)
        Index of each joint's parent, ``-1`` for the root. ``parents[j] < j``.
    offsets : float64 (n_joints, 3)
        OFFSET of each joint from its parent, in file units.
    channels : tuple of tuple of str, length n_joints
        Each joint's CHANNELS in file order, e.g. ``("Xposition", "Yposition",
        "Zposition", "Zrotation", "Xrotation", "Yrotation")``. 0, 3 or 6 entries.
    end_sites : tuple of (int, (float, float, float))
        ``(parent joint index, offset)`` of every End Site, in file order.
    """

    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    end_sites: tuple[tuple[int, tuple[float, float, float]], ...] = ()

    @property
    def n_joints(self) -> int:
        return len(self.names)

    @property
    def n_channels(self) -> int:
        return sum(len(c) for c in self.channels)


@functools.lru_cache(maxsize=32)
def parse_hierarchy(header: str, has_motion: bool) -> Skeleton:
    """The :class:`Skeleton` of a HIERARCHY section (the text before ``MOTION``).

    Cached on the text, since a library is mostly files of one rig (the arrays of the
    shared Skeleton are read-only); so errors carry a line but no path (the caller adds
    it). ``has_motion`` only words the error of a section that ends too early.

    Raises
    ------
    BvhError
        With ``line``: a missing or extra brace, an unknown or repeated channel, a bad
        CHANNELS count, an OFFSET that is not 3 finite numbers or is missing or repeated,
        a second ROOT, no CHANNELS at all.

    Examples
    --------
    >>> sk = parse_hierarchy("HIERARCHY\\nROOT hips\\n{\\nOFFSET 0 0 0\\nCHANNELS 1 Yrotation\\n"
    ...                      "End Site\\n{\\nOFFSET 0 1 0\\n}\\n}\\n", True)
    >>> sk.names, sk.channels, sk.end_sites
    (('hips',), (('Yrotation',),), ((0, (0.0, 1.0, 0.0)),))
    """
    return _HierarchyParser(header, has_motion).parse()


class _HierarchyParser:
    """One pass over the tokens of one HIERARCHY section, one statement a step.

    Tokens come from one ``str.split`` (braces padded with spaces first); a statement is
    consumed by advancing ``i``, and line numbers are recovered only when raising.
    ``stack`` holds the open blocks: joint indices, :data:`_END_SITE` for an End Site.
    """

    def __init__(self, header: str, has_motion: bool) -> None:
        self.header = header.removeprefix("\ufeff").replace("{", " { ").replace("}", " } ")
        self.tokens = self.header.split()
        self.has_motion = has_motion
        self.i = 0
        self.names: list[str] = []
        self.parents: list[int] = []
        self.offsets: list[tuple[float, float, float] | None] = []
        self.channels: list[tuple[str, ...]] = []
        self.end_sites: list[list] = []  # [parent, offset or None]
        self.stack: list[int] = []

    # -- the cursor -----------------------------------------------------------------
    def fail(self, message: str, at: int) -> BvhError:
        """The error for ``message`` at token ``at`` (its line found now, not while scanning)."""
        return BvhError(message, line=_line_of_token(self.header, at))

    def token(self, k: int = 0) -> str:
        """The token ``k`` after the cursor; past the last one, the end-of-input error."""
        at = self.i + k
        if at >= len(self.tokens):
            raise self._ended()
        return self.tokens[at]

    def _ended(self) -> BvhError:
        stack, names = self.stack, self.names
        where = ("the ROOT line" if not stack else "an End Site" if stack[-1] == _END_SITE
                 else f"joint {names[stack[-1]]!r}")
        tail = "before MOTION (missing '}'?)" if self.has_motion else "and the file has no MOTION section"
        return self.fail(f"the hierarchy ends inside {where} {tail}", len(self.tokens))

    # -- statements -----------------------------------------------------------------
    def parse(self) -> Skeleton:
        tokens = self.tokens
        if not tokens or tokens[0].upper() != "HIERARCHY":
            raise self.fail(f"expected HIERARCHY, got {tokens[0] if tokens else 'an empty file'!r}", 0)
        if len(tokens) < 2 or tokens[1].upper() != "ROOT":
            raise self.fail(f"expected ROOT after HIERARCHY, got {tokens[1] if len(tokens) > 1 else 'nothing'!r}", 1)
        self.i = 1
        while self._statement():
            pass
        if self.i < len(tokens):
            raise self.fail(f"unexpected {tokens[self.i]!r} after the root joint closed (only one ROOT is supported)",
                            self.i)
        return self._skeleton()

    def _statement(self) -> bool:
        """Read one statement; False once the root's block has closed."""
        word = self.token()
        kind = _KEYWORDS.get(word) or _KEYWORDS.get(word.upper())
        j = self.stack[-1] if self.stack else None  # None: before the ROOT
        joint = j if j is not None and j >= 0 else None  # the open block is a joint
        if kind == "OFFSET" and j is not None:
            self._offset(j)
        elif kind == "CHANNELS" and joint is not None:
            self._channels(joint)
        elif kind == "JOINT" and joint is not None or kind == "ROOT" and self.i == 1:
            self._joint(word, -1 if j is None else j)
        elif kind == "END" and joint is not None:
            self._end_site(joint)
        elif kind == "}" and j is not None:
            self._close(j)
            return bool(self.stack)
        else:
            where = ("an End Site" if j == _END_SITE
                     else f"joint {self.names[j]!r}" if j is not None else "the ROOT line")
            raise self.fail(f"unexpected {word!r} inside {where}", self.i)
        return True

    def _offset(self, j: int) -> None:
        i = self.i
        try:
            xyz = (float(self.token(1)), float(self.token(2)), float(self.token(3)))
        except ValueError:
            raise self.fail(f"OFFSET needs 3 numbers, got {' '.join(self.tokens[i + 1 : i + 4])!r}", i) from None
        if j >= 0 and self.offsets[j] is not None or j == _END_SITE and self.end_sites[-1][1] is not None:
            raise self.fail("a second OFFSET in the same block", i)
        if j >= 0:
            self.offsets[j] = xyz
        else:
            self.end_sites[-1][1] = xyz
        self.i += 4

    def _channels(self, j: int) -> None:
        i, name = self.i, self.names[j]
        if self.channels[j]:
            raise self.fail(f"joint {name!r} has two CHANNELS lines", i)
        count = self.token(1)
        if not count.isdecimal() or int(count) > 6:  # what int() reads; '²' is a digit it refuses
            raise self.fail(f"CHANNELS count must be an integer 0..6, got {count!r}", i + 1)
        words = self.tokens[i + 2 : i + 2 + int(count)]
        chans = tuple(_CHANNEL_SPELLING.get(w) or self._channel_name(w, name, i + 2 + k) for k, w in enumerate(words))
        if len(set(chans)) != len(chans):
            raise self.fail(f"a channel is repeated for joint {name!r}: {' '.join(words)}", i)
        if len(chans) < int(count):
            raise self._ended()
        self.channels[j] = chans
        self.i += 2 + len(chans)

    def _channel_name(self, word: str, joint: str, at: int) -> str:
        name = CHANNEL_NAMES.get(word.lower())
        if name is None:
            raise self.fail(f"unknown channel {word!r} for joint {joint!r} "
                            f"(expected {', '.join(CHANNEL_NAMES.values())};"
                            " or the CHANNELS count is too large)", at)
        return name

    def _joint(self, word: str, parent: int) -> None:
        """``ROOT name {`` or ``JOINT name {``; a name may hold spaces, up to the brace."""
        self.i += 1
        start = self.i
        if self.token() in ("{", "}"):
            raise self.fail(f"{word} has no name", self.i)
        self.i += 1  # the first word is the name even if it reads "Root" or "End"
        while self.token() != "{":
            if _KEYWORDS.get(self.token().upper()):
                raise self.fail(f"expected '{{' after {word} {' '.join(self.tokens[start:self.i])}", self.i)
            self.i += 1
        self.names.append(" ".join(self.tokens[start:self.i]))
        self.parents.append(parent)
        self.offsets.append(None)
        self.channels.append(())
        self.stack.append(len(self.names) - 1)
        self.i += 1

    def _end_site(self, j: int) -> None:
        if self.token(1).upper() != "SITE" or self.token(2) != "{":
            raise self.fail(f"expected 'End Site {{', got {' '.join(self.tokens[self.i : self.i + 3])!r}", self.i)
        self.end_sites.append([j, None])
        self.stack.append(_END_SITE)
        self.i += 3

    def _close(self, j: int) -> None:
        if j >= 0 and self.offsets[j] is None or j == _END_SITE and self.end_sites[-1][1] is None:
            raise self.fail(f"{'End Site' if j == _END_SITE else 'joint ' + repr(self.names[j])} has no OFFSET", self.i)
        self.stack.pop()
        self.i += 1

    def _skeleton(self) -> Skeleton:
        names = self.names
        skeleton = Skeleton(
            names=tuple(names),
            parents=np.asarray(self.parents, dtype=np.int32),
            offsets=np.asarray(self.offsets, dtype=np.float64).reshape(len(names), 3),
            channels=tuple(self.channels),
            end_sites=tuple((parent, offset) for parent, offset in self.end_sites),
        )
        tokens = self.tokens
        if not (np.isfinite(skeleton.offsets).all() and np.isfinite([o for _, o in self.end_sites]).all()):
            at = next(k for k, w in enumerate(tokens) if w.upper() == "OFFSET"
                      and not all(np.isfinite(float(v)) for v in tokens[k + 1 : k + 4]))
            raise self.fail(f"OFFSET must be finite, got {' '.join(tokens[at + 1 : at + 4])}", at)
        if skeleton.n_channels == 0:
            raise self.fail("the hierarchy declares no CHANNELS at all", len(tokens))
        skeleton.parents.flags.writeable = False
        skeleton.offsets.flags.writeable = False
        return skeleton


def _line_of_token(header: str, index: int) -> int:
    """1-based line of the ``index``-th token of ``header`` (tokenised as in the scan)."""
    seen = 0
    lines = header.split("\n")
    for line_no, line in enumerate(lines, start=1):
        seen += len(line.split())
        if seen > index:
            return line_no
    return len(lines)
