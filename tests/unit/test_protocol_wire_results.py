"""The daemon's fast result paths give what the checked paths give, byte for byte and error for error.

- ``wire.encode`` of a Rank or a Skeleton (packed directly by ``wire_results``) against
  ``msgpack.packb(wire.to_map(msg))``, the general packer, on edge values: every msgpack
  int width, -0.0, denormals, the largest doubles, long and non-ASCII names, nil labels and
  durations, 0 to 20 entries (past 15 the general path runs), and after the clip cache fills.
- ``RankEntry.fast``, ``Rank.fast`` and ``Skeleton.fast`` against the checking constructors:
  the same fields (values and types) for anything accepted, the same error (class, reason,
  text) for anything refused.
"""

from __future__ import annotations

import math
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from motionwords.protocol import wire, wire_results
from motionwords.protocol.errors import ProtocolError
from motionwords.protocol.messages import Rank, RankEntry, Skeleton

INTS = [0, 1, 127, 128, 255, 256, 65_535, 65_536, 2**32 - 1, 2**32, 2**63 - 1, 2**63, 2**64 - 1]
FLOATS = [0.0, -0.0, 5e-324, 2.2250738585072014e-308, 1e-300, 0.1, 1.0, 3.0, 1e300, 1.7976931348623157e308]
NAMES = ["a", "x" * 31, "x" * 32, "y" * 255, "y" * 256, "z" * 70_000, "é", "走る", "wave 🙋"]
LABELS = [None, "", "walk", "l" * 40]


def reference(msg: Any) -> list[bytes]:
    """The general path: the payload map, packed by msgpack."""
    return [wire.topic_of(msg), msgpack.packb(wire.to_map(msg), use_bin_type=True)]


def entry(i: int, score: float = 0.5, **kw: Any) -> RankEntry:
    fields: dict[str, Any] = dict(clip=i, name=f"clip{i}", label="walk", score=score, start_s=0.25, end_s=1.5,
                                  clip_duration_s=2.0)
    fields.update(kw)
    return RankEntry(**fields)


# --------------------------------------------------------------------------- encode


@pytest.mark.parametrize("n_entries", [0, 1, 5, 15, 16, 20])
def test_rank_bytes_for_any_number_of_entries(n_entries: int) -> None:
    rank = Rank("s1", 7, 1.25, 0.5, tuple(entry(i, 1.0 - i / 32) for i in range(n_entries)), 3.0)
    assert wire.encode(rank) == reference(rank)
    assert wire.decode(wire.encode(rank)).results == rank.results


@pytest.mark.parametrize("value", INTS)
def test_rank_bytes_for_every_int_width(value: int) -> None:
    rank = Rank("s", value, 0.0, 0.0, (entry(value),), 0.0)
    assert wire.encode(rank) == reference(rank)


@pytest.mark.parametrize("value", FLOATS)
def test_rank_bytes_for_edge_floats(value: float) -> None:
    # t may be anything finite (negative too); the others >= 0; score <= 1; span within the clip.
    score = min(value, 1.0)
    e = RankEntry(3, "c", None, score, value, value, None)
    e2 = RankEntry(4, "d", "", score, 0.0, value, value if value > 0 else None)
    for rank in (Rank("s", 1, value, value, (e, e2), value), Rank("s", 1, -value, 0.0, (e,), 0.0)):
        assert wire.encode(rank) == reference(rank)


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("label", LABELS)
def test_rank_bytes_for_names_and_labels(name: str, label: str | None) -> None:
    rank = Rank(name, 3, 0.5, 0.1, (entry(1, name=name, label=label), entry(2, 0.25, clip_duration_s=None)), 1.0)
    assert wire.encode(rank) == reference(rank)


def test_rank_bytes_after_the_clip_cache_fills(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(wire_results, "MAX_CACHED_CLIPS", 3)
    for i in range(10):  # the cache is emptied twice on the way; the bytes never change
        names = [dict(name=f"cached {j}") for j in (i, i + 1, i % 2)]  # names no other test packs
        rank = Rank("s", i, 0.5, 0.1, (entry(i, **names[0]), entry(i + 1, 0.25, **names[1]),
                                       entry(i % 2, 0.125, **names[2])), 1.0)
        assert wire.encode(rank) == reference(rank)
    assert wire_results.n_cached_clips() <= 3


@pytest.mark.parametrize("body_size", [None, 5e-324, 0.3, 1.0, 1.7976931348623157e308])
@pytest.mark.parametrize("seq", [0, 127, 128, 2**16, 2**64 - 1])
def test_skeleton_bytes(body_size: float | None, seq: int) -> None:
    rng = np.random.default_rng(seq % 97)
    pos = rng.normal(size=(15, 3)).astype(np.float32)
    pos[0] = (-0.0, np.float32(1e-45), np.finfo(np.float32).max)
    skeleton = Skeleton("perf é", seq, -2.5, pos, body_size)
    assert wire.encode(skeleton) == reference(skeleton)
    back = wire.decode(wire.encode(skeleton))
    assert np.array_equal(back.positions, skeleton.positions) and back.body_size == skeleton.body_size


finite = st.floats(allow_nan=False, allow_infinity=False)
unit = st.floats(0.0, 1.0)
text = st.text(min_size=1, max_size=40).filter(lambda s: s.isprintable())


@st.composite
def ranks(draw: Any) -> Rank:
    scores = sorted(draw(st.lists(unit, max_size=18)), reverse=True)
    entries = []
    for score in scores:
        start, end = sorted(draw(st.lists(st.floats(0.0, 1e6), min_size=2, max_size=2)))
        duration = draw(st.one_of(st.none(), st.floats(end, 1e7).filter(lambda d: d > 0)))
        entries.append(RankEntry(draw(st.integers(0, 2**64 - 1)), draw(text), draw(st.one_of(st.none(), text)),
                                 score, start, end, duration))
    return Rank(draw(text), draw(st.integers(0, 2**64 - 1)), draw(finite), draw(st.floats(0.0, 1e9)),
                tuple(entries), draw(st.floats(0.0, 1e9)))


@settings(max_examples=150, deadline=None)
@given(ranks())
def test_rank_bytes_property(rank: Rank) -> None:
    assert wire.encode(rank) == reference(rank)


# --------------------------------------------------------------------------- fast constructors


def outcome(make: Any, *args: Any) -> tuple:
    """What a constructor gives: every field with its type (arrays as bytes, dtype, writeable), or its error."""
    try:
        msg = make(*args)
    except ProtocolError as exc:
        return ("error", type(exc), exc.reason, str(exc))
    fields = []
    for name in type(msg).__slots__:
        value = getattr(msg, name)
        if isinstance(value, np.ndarray):
            value = (value.tobytes(), value.dtype.str, value.shape, value.flags.writeable)
        elif isinstance(value, tuple):
            value = tuple(outcome(lambda e: e, e) if isinstance(e, RankEntry) else e for e in value)
        fields.append((name, type(value), value if not isinstance(value, float) or not math.isnan(value) else "nan"))
    return ("ok", type(msg), fields)


ENTRY_CASES = [
    (1, "n", "walk", 0.5, 0.25, 1.5, 2.0),
    (0, "n", None, 0.0, 0.0, 0.0, None),
    (2**63 - 1, "n", "", 1.0, -0.0, 0.0, 5e-324),
    (2**63, "n", "", 1.0, 0.0, 0.0, None),  # beyond the fast ints: the checks take it
    (2**64, "n", "", 1.0, 0.0, 0.0, None),
    (np.int64(3), "n", None, np.float64(0.5), np.float32(0.25), 1, 2),  # numpy scalars, ints: converted
    (True, "n", None, 0.5, 0.0, 1.0, None),
    (-1, "n", None, 0.5, 0.0, 1.0, None),
    (1, "", None, 0.5, 0.0, 1.0, None),
    (1, b"n", None, 0.5, 0.0, 1.0, None),
    (1, "n", 3, 0.5, 0.0, 1.0, None),
    (1, "n", None, math.nan, 0.0, 1.0, None),
    (1, "n", None, 1.0000001, 0.0, 1.0, None),
    (1, "n", None, -0.0, 0.0, 1.0, None),
    (1, "n", None, 0.5, -1e-300, 1.0, None),
    (1, "n", None, 0.5, 2.0, 1.0, None),
    (1, "n", None, 0.5, 0.0, math.inf, None),
    (1, "n", None, 0.5, 0.0, 1.0, 0.0),
    (1, "n", None, 0.5, 0.0, 1.0, 0.5),
    (1, "n", None, 0.5, 0.0, 1.0, math.inf),
    (1, "n", None, 0.5, 0.0, 1.0, -0.0),
]


@pytest.mark.parametrize("args", ENTRY_CASES)
def test_rank_entry_fast_matches_the_checks(args: tuple) -> None:
    assert outcome(RankEntry.fast, *args) == outcome(RankEntry, *args)


E1, E2 = entry(1, 0.75), entry(2, 0.5)
RANK_CASES = [
    ("s1", 3, 0.5, 0.1, (E1, E2), 1.0),
    ("s1", 0, -0.0, 0.0, (), 0.0),
    ("s1", 3, 0.5, 0.1, [E1, E2], 1.0),  # a list: the checks make it a tuple
    ("s1", 3, 0.5, 0.1, (E2, E1), 1.0),  # not by decreasing score
    ("s1", 3, 0.5, 0.1, (E1, "x"), 1.0),
    ("s1", 3, 0.5, 0.1, "ab", 1.0),
    ("", 3, 0.5, 0.1, (E1,), 1.0),
    ("a\tb", 3, 0.5, 0.1, (E1,), 1.0),
    (7, 3, 0.5, 0.1, (E1,), 1.0),
    ("s1", -1, 0.5, 0.1, (E1,), 1.0),
    ("s1", 2**63, 0.5, 0.1, (E1,), 1.0),
    ("s1", 3.0, 0.5, 0.1, (E1,), 1.0),
    ("s1", 3, math.inf, 0.1, (E1,), 1.0),
    ("s1", 3, 1, 0, (E1,), 0),
    ("s1", 3, 0.5, -0.5, (E1,), 1.0),
    ("s1", 3, 0.5, 0.1, (E1,), math.nan),
]


@pytest.mark.parametrize("args", RANK_CASES)
def test_rank_fast_matches_the_checks(args: tuple) -> None:
    assert outcome(Rank.fast, *args) == outcome(Rank, *args)


def _pose(dtype: Any = np.float32, writeable: bool = False, shape: tuple = (15, 3), fill: float | None = None):
    pos = np.arange(np.prod(shape), dtype=np.float64).reshape(shape).astype(dtype) / 7
    if fill is not None:
        pos.flat[4] = fill
    pos.flags.writeable = writeable
    return pos


SKELETON_CASES = [
    ("s", 1, 0.5, _pose(), 0.3),
    ("s", 0, -0.0, _pose(), None),
    ("s", 1, 0.5, _pose(writeable=True), 0.3),  # copied by the checks
    ("s", 1, 0.5, _pose(np.float64), 0.3),
    ("s", 1, 0.5, _pose(np.dtype(">f4")), 0.3),
    ("s", 1, 0.5, _pose(shape=(14, 3)), 0.3),
    ("s", 1, 0.5, _pose(shape=(15, 2)), 0.3),
    ("s", 1, 0.5, _pose(fill=math.nan), 0.3),
    ("s", 1, 0.5, _pose(fill=math.inf), 0.3),
    ("s", 1, 0.5, _pose(np.float64, fill=1e39), 0.3),  # beyond float32: non_finite
    ("s", 1, 0.5, _pose().tolist(), 0.3),
    ("s", 1, 0.5, _pose(), 0.0),
    ("s", 1, 0.5, _pose(), -1.0),
    ("s", 1, 0.5, _pose(), math.inf),
    ("s", 1, 0.5, _pose(), 1),
    ("", 1, 0.5, _pose(), 0.3),
    ("s", -1, 0.5, _pose(), 0.3),
    ("s", 1, math.nan, _pose(), 0.3),
]


@pytest.mark.parametrize("args", SKELETON_CASES)
def test_skeleton_fast_matches_the_checks(args: tuple) -> None:
    assert outcome(Skeleton.fast, *args) == outcome(Skeleton, *args)


def test_skeleton_fast_keeps_a_read_only_array_and_the_checks_copy_a_writeable_one() -> None:
    pos = _pose()
    assert Skeleton.fast("s", 1, 0.5, pos, 0.3).positions is pos
    mine = _pose(writeable=True)
    kept = Skeleton.fast("s", 1, 0.5, mine, 0.3).positions
    assert kept is not mine and not kept.flags.writeable
