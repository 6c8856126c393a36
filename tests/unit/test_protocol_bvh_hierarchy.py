"""The HIERARCHY parser's cursor: every early end is a BvhError naming the open block, never an IndexError."""

from __future__ import annotations

import pytest

from motionwords.protocol.bvh_hierarchy import parse_hierarchy
from motionwords.protocol.errors import BvhError

HEADER = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Left Arm
  {
    OFFSET 1 0 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    End Site
    {
      OFFSET 0 5 0
    }
  }
}
"""


def _open_block(tokens: list[str]) -> str:
    """Which block the first ``len(tokens)`` tokens of HEADER leave open, worked out by hand."""
    depth_names = []
    for k, tok in enumerate(tokens):
        if tok == "{":
            prev = tokens[k - 1]
            depth_names.append("an End Site" if prev == "Site"
                               else "joint 'Left Arm'" if prev == "Arm" else "joint 'Hips'")
        elif tok == "}":
            depth_names.pop()
    return depth_names[-1] if depth_names else "the ROOT line"


@pytest.mark.parametrize("has_motion, tail", [(True, "before MOTION (missing '}'?)"),
                                              (False, "and the file has no MOTION section")])
def test_every_cut_of_the_hierarchy_is_an_end_of_input_error(has_motion, tail):
    tokens = HEADER.split()
    parse_hierarchy.cache_clear()
    for n in range(2, len(tokens)):
        text = " ".join(tokens[:n])
        with pytest.raises(BvhError) as info:
            parse_hierarchy(text, has_motion)
        message = str(info.value)
        # A cut inside a statement with its last words missing reads as an end of input; a
        # cut that leaves a complete statement is refused by the rule it breaks, never by accident.
        if "ends inside" in message:
            assert message == f"the hierarchy ends inside {_open_block(tokens[:n])} {tail}", (n, message)
            assert info.value.line == 1  # one line of text: the end is on it
        else:
            assert message in ("joint 'Hips' has no OFFSET", "joint 'Left Arm' has no OFFSET",
                               "End Site has no OFFSET", "the hierarchy declares no CHANNELS at all") \
                or message.startswith(("OFFSET needs 3 numbers", "CHANNELS count must be", "unknown channel",
                                       "expected '{' after", "a channel is repeated")), (n, message)
    skeleton = parse_hierarchy(HEADER, True)
    assert skeleton.names == ("Hips", "Left Arm") and skeleton.end_sites == ((1, (0.0, 5.0, 0.0)),)


def test_a_channel_count_int_cannot_read_is_a_bvh_error():
    # '²' is a digit to str.isdigit but not to int(): once a ValueError escaped from here.
    with pytest.raises(BvhError, match=r"CHANNELS count must be an integer 0\.\.6, got '²'"):
        parse_hierarchy("HIERARCHY ROOT a { OFFSET 0 0 0 CHANNELS ² Xrotation }", True)
    # Digits int() reads (any script's decimals) keep working.
    assert (parse_hierarchy("HIERARCHY ROOT a { OFFSET 0 0 0 CHANNELS \u0661 Xrotation }", True).channels
            == (("Xrotation",),))
