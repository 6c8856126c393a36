"""Frame bundles laid out as before: read with numpy when only the joint values changed.

A sender's bundles for one stream repeat one layout: the frame's header message, then one
message per joint, ``head + name + x y z`` (three big-endian float32), and from frame to
frame only the header's fields and those values change. :class:`JointBlock` keeps every
byte of the joint messages except the values, learnt from a bundle the general reader
(:class:`~motionwords.protocol.osc.OscFrameAssembler`'s element walk) accepted;
:class:`FrameLayouts` keeps one block per stream and reads a later bundle of that stream,
whose bytes after its header match the block's, with two numpy gathers instead of one
Python step per joint. Anything else is *not recognised* (``None``) and goes the general
way, so a bundle read here is one the general reader accepts, read to the same frame:
same header (parsed by the caller's own function), same names, same float32 values.
No addresses live here: the caller passes its header address and the joint messages' head.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from motionwords.protocol.errors import ProtocolError
from motionwords.protocol.limits import Limits
from motionwords.protocol.messages import Frame
from motionwords.protocol.osc_codec import parse_message, read_string

__all__ = ["JointBlock", "FrameLayouts", "Header"]

_BUNDLE_PREFIX = b"#bundle\x00"
_FIRST_ELEMENT = 20  # "#bundle\0", the 8-byte time tag (ignored), then the first element's size
_WORD = np.dtype(np.uint32)
_BIG_F32 = np.dtype(">f4")
_XYZ_BYTES = 12


class Header(Protocol):
    """A frame's header fields as the caller's header parser returns them."""

    stream: str
    seq: int
    t: float
    units: str
    up: str | None


@dataclass(frozen=True, slots=True, eq=False)
class JointBlock:
    """The joint messages of one bundle layout: every 4-byte word but the values, and where the values are.

    Attributes
    ----------
    n_words : int
        Length of the block (from the end of the header element to the end of the bundle), 4-byte words.
    joints : tuple of str
        Joint names, in message order.
    fixed : intp (n_fixed,)
        Indices of the words that must match (sizes, heads, names and their padding).
    fixed_bytes : bytes
        Those words as learnt.
    xyz : intp (3 * n_joints,)
        Indices of the value words, joint by joint, x y z.
    """

    n_words: int
    joints: tuple[str, ...]
    fixed: NDArray[np.intp]
    fixed_bytes: bytes
    xyz: NDArray[np.intp]

    @classmethod
    def learn(cls, datagram: bytes, offset: int, head: bytes) -> JointBlock | None:
        """The block of ``datagram`` from byte ``offset`` (4-aligned) to its end, or None if it is not one.

        A block is one or more bundle elements ``size, head, name (padded), x y z`` (float32),
        sizes positive multiples of 4, nothing else; bytes after ``x y z`` inside an element
        are kept as fixed bytes.
        """
        n_bytes = len(datagram)
        if offset % 4 or (n_bytes - offset) % 4 or offset >= n_bytes:
            return None
        names: list[str] = []
        xyz: list[int] = []
        i = offset
        while i < n_bytes:
            size = int.from_bytes(datagram[i:i + 4], "big", signed=True)
            element = datagram[i + 4:i + 4 + size]
            if size <= 0 or size % 4 or len(element) != size or not element.startswith(head):
                return None
            name = read_string(element, len(head))
            if name is None or name[1] + _XYZ_BYTES > size:
                return None
            names.append(name[0])
            first = (i + 4 + name[1] - offset) // 4
            xyz += (first, first + 1, first + 2)
            i += 4 + size
        n_words = (n_bytes - offset) // 4
        values = np.array(xyz, dtype=np.intp)
        fixed = np.setdiff1d(np.arange(n_words, dtype=np.intp), values)
        words = np.frombuffer(datagram, dtype=_WORD, offset=offset)
        return cls(n_words, tuple(names), fixed, words[fixed].tobytes(), values)

    def positions(self, datagram: bytes, offset: int) -> NDArray[np.float32] | None:
        """float32 (n_joints, 3), read-only: the values, when ``datagram[offset:]`` matches the block; else None."""
        if len(datagram) - offset != 4 * self.n_words or offset % 4:
            return None
        if np.frombuffer(datagram, dtype=_WORD, offset=offset)[self.fixed].tobytes() != self.fixed_bytes:
            return None
        values = np.frombuffer(datagram, dtype=_BIG_F32, offset=offset)[self.xyz].astype(np.float32)
        values = values.reshape(len(self.joints), 3)
        values.flags.writeable = False
        return values


class FrameLayouts:
    """The last :class:`JointBlock` of each stream, and bundles read with them.

    Parameters
    ----------
    header_address : str
        Address of a bundle's first message, the frame header.
    joint_head : bytes
        First bytes of every joint message: its address and type tags (``,sfff``), padded.
    header : callable
        ``args -> Header``: the caller's own parser of the header's arguments (raising
        ``ProtocolError`` for any it refuses), so that header fields are read one way.

    At most ``limits.max_streams`` blocks are kept (the oldest learnt goes first); they are
    forgotten when :meth:`read` is given other limits than those they were learnt under.
    """

    def __init__(self, header_address: str, joint_head: bytes, header: Callable[[list[Any]], Header]) -> None:
        self._addresses = (header_address,)
        self._head = joint_head
        self._header = header
        self._blocks: dict[str, JointBlock] = {}
        self._limits: Limits | None = None

    @property
    def n_blocks(self) -> int:
        """Streams whose layout is known."""
        return len(self._blocks)

    def read(self, datagram: bytes, limits: Limits) -> Frame | None:
        """The one frame of bundle ``datagram`` if its stream's block matches it, else None (read it the general way).

        Never raises for the bytes: anything but ``bytes``, a header the caller's parser refuses,
        a block that does not match, or values that make no valid frame (NaN) are all None.
        """
        if limits is not self._limits:
            self._blocks.clear()
            self._limits = limits
        if type(datagram) is not bytes or len(datagram) > limits.max_message_bytes \
                or not datagram.startswith(_BUNDLE_PREFIX):
            return None
        offset = _FIRST_ELEMENT + int.from_bytes(datagram[16:_FIRST_ELEMENT], "big")
        if offset >= len(datagram):
            return None
        try:
            header = self._header(parse_message(datagram[_FIRST_ELEMENT:offset], self._addresses)[1])
        except ProtocolError:
            return None
        block = self._blocks.get(header.stream)
        positions = None if block is None else block.positions(datagram, offset)
        if block is None or positions is None:
            return None
        try:
            return Frame.decoded(header.stream, header.seq, header.t, positions, block.joints, None, header.units,
                                 header.up)
        except ProtocolError:
            return None

    def learn(self, datagram: bytes, frames: list[Frame], limits: Limits) -> None:
        """Record the block of ``datagram``, a bundle the general reader read to ``frames``, if it has one.

        Only a bundle of one frame, its header then its joint messages and nothing else,
        has a block; its names must be the frame's.
        """
        if len(frames) != 1 or limits is not self._limits or type(datagram) is not bytes \
                or not datagram.startswith(_BUNDLE_PREFIX):
            return
        offset = _FIRST_ELEMENT + int.from_bytes(datagram[16:_FIRST_ELEMENT], "big")
        block = JointBlock.learn(datagram, offset, self._head)
        frame = frames[0]
        if block is None or block.joints != frame.joints:
            return
        self._blocks.pop(frame.stream, None)
        if len(self._blocks) >= limits.max_streams:
            del self._blocks[next(iter(self._blocks))]
        self._blocks[frame.stream] = block
