"""The MOTION block reader: the C text reader's path and the ``np.fromstring`` path agree, errors name lines.

``np.loadtxt`` reads a block of plain numbers; anything else (ragged rows, NaN words,
stray bytes) goes the way it always went. Either way the values are those of
``np.fromstring(sep=" ")`` and a bad block is refused on the line it was refused on.
"""

from __future__ import annotations

import numpy as np
import pytest

from motionwords.protocol.bvh import parse_bvh, parse_bvh_bytes
from motionwords.protocol.errors import BvhError

HEAD = ("HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 3 Xposition Yrotation Zrotation\n}\n"
        "MOTION\nFrames: 2\nFrame Time: 0.5\n")


@pytest.mark.parametrize("block, expected", [
    ("1 2 3\n4 5 6\n", [[1, 2, 3], [4, 5, 6]]),
    ("1 2 3\r\n4 5 6\r\n\r\n", [[1, 2, 3], [4, 5, 6]]),
    ("\t-0.5e-3 +2. .25\n\n4E2 5 6   \n", [[-0.0005, 2, 0.25], [400, 5, 6]]),
    ("1 2 3 4\n5 6\n", [[1, 2, 3], [4, 5, 6]]),  # ragged rows whose counts cancel out: read across lines, as before
    ("0.1 0.2 0.30000000000000004\n1e-320 -0 123456789012345678901\n",
     [[0.1, 0.2, 0.30000000000000004], [1e-320, -0.0, 123456789012345678901.0]]),
])
def test_blocks_read_to_the_values_of_np_fromstring(block, expected):
    motion = parse_bvh(HEAD + block)
    ref = np.fromstring(block.encode(), dtype=np.float64, sep=" ").reshape(2, 3)
    assert motion.values.tobytes() == ref.tobytes()
    assert motion.values.tolist() == expected
    assert parse_bvh_bytes((HEAD + block).encode()).values.tobytes() == ref.tobytes()


@pytest.mark.parametrize("block, line, words", [
    ("1 2 3\n4 5\n", 11, "frame 2 has 2 values"),
    ("1 2 3\n", 11, "MOTION block ends after 1 frames"),
    ("1 2 3\n4 nan 6\n", 11, "non-finite value 'nan'"),
    ("1 2 3\n4 x 6\n", 11, "non-numeric token 'x'"),
    ("1 2 3\n4 5 6\n7 8 9\n", 12, "more frame lines"),
    ("1 2 3\n4 1e999 6\n", 11, "non-finite value '1e999'"),
    ("1 2 3\n4 5-1 6\n", 11, ""),
])
def test_bad_blocks_are_refused_on_their_line(block, line, words):
    for parse in (lambda: parse_bvh(HEAD + block, path="f.bvh"),
                  lambda: parse_bvh_bytes((HEAD + block).encode(), path="f.bvh")):
        with pytest.raises(BvhError) as info:
            parse()
        assert (info.value.path, info.value.line) == ("f.bvh", line) and words in str(info.value)


def test_no_frames_reads_an_empty_block():
    motion = parse_bvh(HEAD.replace("Frames: 2", "Frames: 0") + "\n  \n")
    assert motion.values.shape == (0, 3)
