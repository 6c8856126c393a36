"""``Frame``'s fast check (fields already valid and normal) accepts exactly what the full checks accept, unchanged.

The full checks are what ``Frame.__post_init__`` runs when the fast one declines; here the
fast one is switched off to get them, and both must give the same frame (fields, array
bytes, dtype, read-only) or the same error class, reason and text, over generated fields.
``Frame.decoded`` must agree with the constructor too.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from motionwords.protocol import frame_message as messages
from motionwords.protocol.errors import ProtocolError
from motionwords.protocol.messages import Frame


def _ro(a: np.ndarray) -> np.ndarray:
    a = np.array(a)
    a.flags.writeable = False
    return a


F3 = np.arange(9, dtype=np.float32).reshape(3, 3)
POSITIONS: list[Any] = [
    _ro(F3), F3.copy(), _ro(F3.astype(np.float64)), _ro(F3.astype(">f4")), _ro(F3[:2]), _ro(F3.reshape(1, 9)),
    _ro(np.where(F3 == 4, np.nan, F3).astype(np.float32)), _ro(np.where(F3 == 4, np.inf, F3).astype(np.float32)),
    _ro(np.full((3, 3), 1e39)), _ro(np.zeros((0, 3), np.float32)), _ro(F3.T), F3.tolist(), "x", None,
]
STREAMS = ["s1", "", "a\x00b", "stage\u00a01", 7, None]
SEQS = [0, 5, -1, 2**64 - 1, 2**64, True, 3.0, np.int64(4), None]
TIMES = [0.5, 0.0, -1e300, float("nan"), float("inf"), 1, np.float64(0.25), np.float32(0.5), True, "0", 10**400]
JOINTS = [("a", "b", "c"), ["a", "b", "c"], ("a", "a", "c"), ("a", "", "c"), ("a", 1, "c"), ("a", "b"), None,
          ("a", "b\u2028", "c")]
SKELETONS = [None, "rig", "", "r\x7f", 3]
UNITS = ["m", "cm", "unknown", "", "M", None, 1]
UPS = [None, "y", "z", "", "x", 1]


def _outcome(make) -> tuple:
    try:
        f = make()
    except ProtocolError as exc:
        return ("error", type(exc).__name__, exc.reason, str(exc))
    pos = f.positions
    return ("frame", f.stream, type(f.stream), f.seq, type(f.seq), repr(f.t), type(f.t), f.joints, type(f.joints),
            f.skeleton, f.units, f.up, pos.dtype.str, pos.shape, pos.tobytes(), pos.flags.writeable)


@settings(max_examples=600, deadline=None)
@given(stream=st.sampled_from(STREAMS), seq=st.sampled_from(SEQS), t=st.sampled_from(TIMES),
       pos=st.sampled_from(range(len(POSITIONS))), joints=st.sampled_from(JOINTS),
       skeleton=st.sampled_from(SKELETONS), units=st.sampled_from(UNITS), up=st.sampled_from(UPS))
def test_fast_and_full_checks_agree(stream, seq, t, pos, joints, skeleton, units, up):
    args = (stream, seq, t, POSITIONS[pos], joints, skeleton, units, up)
    fast = _outcome(lambda: Frame(*args))
    decoded = _outcome(lambda: Frame.decoded(*args))
    original = messages._is_normal_frame
    messages._is_normal_frame = lambda *a: False  # type: ignore[assignment]
    try:
        full = _outcome(lambda: Frame(*args))
    finally:
        messages._is_normal_frame = original
    assert fast == full == decoded, args


def test_the_common_frame_takes_the_fast_check():
    assert messages._is_normal_frame("s1", 1, 0.5, _ro(F3), ("a", "b", "c"), None, "m", None)
    assert messages._is_normal_frame("s1", 1, 0.5, _ro(F3), None, "rig", "m", "y")
    assert not messages._is_normal_frame("s1", 1, 0.5, F3, ("a", "b", "c"), None, "m", None)  # writeable


@pytest.mark.parametrize("value", [np.float32(1e38), -np.float32(3.4e38)])
def test_large_finite_positions_pass_either_way(value):
    pos = _ro(np.full((3, 3), value, np.float32))
    assert Frame("s", 0, 0.0, pos, joints=("a", "b", "c")).positions is pos
