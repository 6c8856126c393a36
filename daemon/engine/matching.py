"""Match events: a hysteresis state machine turning one stream's successive rankings into start/end events.

The scorer (``window.py`` over ``scoring.py``) publishes the best clips of a stream every hop; here
:class:`Matcher` decides when a motion starts and ends, with an ``enter``/``exit``
threshold pair and a minimum hold time so that noise cannot make events flicker.
Candidates are grouped by ``key`` (the clip's label when it has one, else its name,
see :func:`candidates_from_top`), so library clips sharing a label count as one
motion, and the leading motion of a ranking is chosen by a soft vote of its candidates
(``vote_width``) rather than by the single nearest clip. Scoring, ranking and publishing
live elsewhere; this module only consumes rankings and has no clock of its own (times
are stream times, seconds).
"""

from __future__ import annotations

import itertools
import logging
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from numbers import Real
from typing import Literal

from motionwords.protocol.errors import ParameterError
from motionwords.protocol.fields import check_range

__all__ = ["MatchParams", "MatchEvent", "Candidate", "Matcher", "candidates_from_top"]

log = logging.getLogger(__name__)

#: One ranked candidate: (key, clip, label, score), best first in a ranking.
Candidate = tuple[str, int, str | None, float]

#: Slack on the hold comparison, seconds. BVH stores frame times with 7 digits
#: (0.0333333 s at 30 Hz), so six 0.1 s hops last 0.5999994 s: without a slack wider
#: than that rounding a hold of 0.6 s would wait for a seventh hop.
_TIME_EPS_S = 1e-4


@dataclass(frozen=True)
class MatchParams:
    """Thresholds of the hysteresis.

    Parameters
    ----------
    enter : float
        Score a key must reach (and keep, as the leading key) to start, in (0, 1].
    exit : float
        Score below which an active key must stay to end, in [0, enter].
    min_hold_s : float
        Seconds each condition must hold before it acts, >= 0.
    switch_margin : float
        How far the active key must trail a new leading key for a switch, in [0, 1].
    vote_width : float
        Width of the soft vote that picks a ranking's leading key, in score (cosine)
        units, >= 0: each candidate votes ``exp((score - top score) / vote_width)`` for
        its key. 0 makes the key of the first (best) candidate the leader.

    Raises
    ------
    ParameterError
        For a value that is not a finite number in its range; ``parameter`` is the field
        (the config layer reports it as ``match.<field>``).
    """

    enter: float = 0.6
    exit: float = 0.35
    min_hold_s: float = 0.7
    switch_margin: float = 0.05
    vote_width: float = 0.25

    def __post_init__(self) -> None:
        check_range("enter", self.enter, lo=0.0, hi=1.0, lo_open=True, error=ParameterError)  # a cosine
        check_range("exit", self.exit, lo=0.0, hi=self.enter, error=ParameterError)
        check_range("min_hold_s", self.min_hold_s, lo=0.0, error=ParameterError)
        check_range("switch_margin", self.switch_margin, lo=0.0, hi=1.0, error=ParameterError)
        check_range("vote_width", self.vote_width, lo=0.0, error=ParameterError)  # 0: the best candidate leads


@dataclass(frozen=True, slots=True)
class MatchEvent:
    """A match starting or ending on one stream.

    ``score`` is the key's score at the transition: at the start, or at the end (the
    score that ended it: below ``exit``, or trailing the new lead by the switch margin;
    for a :meth:`Matcher.flush`, the last score it had). ``clip`` is the clip of the
    key that had that score. ``t_s`` is the stream time of the decision, seconds;
    ``duration_s`` is set on ends only.
    """

    kind: Literal["start", "end"]
    event_id: int
    key: str
    clip: int
    label: str | None
    score: float
    t_s: float
    duration_s: float | None = None


@dataclass(slots=True)
class _Lead:
    key: str
    since_s: float
    peak: float
    peak_clip: int


@dataclass(slots=True)
class _Active:
    event_id: int
    key: str
    label: str | None
    start_s: float
    peak: float
    peak_clip: int
    score: float  # the key's score at the last update (the end's score)
    clip: int  # the clip that had it


class Matcher:
    """Hysteresis over successive rankings of one stream.

    With ``score(K)`` the best score among the candidates of key ``K`` (0 when it is
    absent) and ``lead`` the key that wins the ranking's vote (below)::

                     lead is K, score(K) >= enter, for min_hold_s
            IDLE ─────────────────────────────────────────────▶ ACTIVE(K)   start(K)
             ▲                                                   │    │
             │            score(K) < exit, for min_hold_s        │    │
             └───────────────────────────────────────────────────┘    │   end(K)
                                                                      │
               lead is J != K, score(J) >= enter and                  │
               score(K) < score(J) - switch_margin, for min_hold_s    ▼
                                                                 ACTIVE(J)   end(K), start(J)

    *Vote*: with ``s_1`` the first (best) candidate's score and ``w = vote_width``, each
    candidate ``c`` votes ``exp((s_c - s_1) / w)`` for its key (1 for the best, less the
    further it trails); the lead is the key with the largest sum, ties going to the
    higher ``score`` and then to the earlier candidate. A key whose several library
    clips all score close to the top so beats a near-duplicate that has one clip a hair
    ahead (walk against walk-left, bye against guide), while a clip ahead by several
    ``w`` still leads alone: ``exp(-3) = 0.05``. With ``w = 0`` the first candidate's
    key leads. Only the lead changes; thresholds and margins compare ``score``. Every
    candidate passed votes: the daemon passes max(top_k, 10) per ranking.

    Exactly, at each :meth:`update` at time ``t``:

    1. *Lead*: if the vote's key scores >= ``enter`` it is the lead, timed from the
       first consecutive update where it was (any other lead, or a lead below
       ``enter``, restarts the timer).
    2. *Idle*: start the lead's key once its timer reaches ``min_hold_s``.
    3. *Active K*: a switch timer runs while the lead ``J != K`` and
       ``score(K) < score(J) - switch_margin``; a low timer runs while
       ``score(K) < exit``. A switch timer reaching ``min_hold_s`` ends K and starts
       J at ``t``. Otherwise a low timer reaching it ends K, and rule 2 is applied
       at once (a lead already held long enough starts at the same ``t``).

    "For ``min_hold_s``" means the condition held at every update from its first,
    ``t0``, to ``t`` with ``t - t0 >= min_hold_s`` (less 0.1 ms, so frame times rounded
    to BVH's 7 digits, 0.0333333 s, do not lose a hop). Scores between ``exit`` and ``enter``
    change nothing, whatever the state. Events carry the decision time ``t_s`` (the
    onset was about ``min_hold_s`` earlier). A start's ``score`` is the key's score
    at ``t``; an end carries its start's ``event_id``, the key's score at the update
    that ended it (0 when the key left the candidates; for :meth:`flush`, its score at
    the last update) with the clip that had it, and ``duration_s`` = end ``t_s`` -
    start ``t_s``. ``event_id`` counts 1, 2, ... per Matcher (or takes the next of the
    shared ``event_ids``) and is never reused, not even after :meth:`reset`.

    Parameters
    ----------
    params : MatchParams
    event_ids : iterator of int or None
        Source of event ids, shared by several matchers so that ids stay unique and
        increasing across them (the daemon's streams); None counts 1, 2, ... here.

    Examples
    --------
    >>> m = Matcher(MatchParams(enter=0.5, exit=0.3, min_hold_s=0.5))
    >>> m.update(0.0, [("walk", 3, "walk", 0.8)])
    []
    >>> [(e.kind, e.event_id, e.t_s) for e in m.update(0.5, [("walk", 3, "walk", 0.7)])]
    [('start', 1, 0.5)]
    >>> [(e.kind, e.score, e.duration_s) for e in m.flush(2.0)]
    [('end', 0.7, 1.5)]

    The vote: bye's single clip is first, but guide's two clips just below outvote it
    (1 against exp(-0.1) + exp(-0.2) = 1.72 for ``w = 0.1``):

    >>> ranking = [("bye", 1, "bye", 0.9), ("guide", 2, "guide", 0.89), ("guide", 5, "guide", 0.88)]
    >>> m = Matcher(MatchParams(min_hold_s=0.0, vote_width=0.1))
    >>> [(e.kind, e.key, e.score) for e in m.update(0.0, ranking)]
    [('start', 'guide', 0.89)]
    """

    def __init__(self, params: MatchParams | None = None, event_ids: Iterator[int] | None = None) -> None:
        self.params = MatchParams() if params is None else params
        # Never rewound, not even by reset(): ids stay unique per Matcher (or per shared source).
        self._event_ids = itertools.count(1) if event_ids is None else event_ids
        self.reset()

    @property
    def active_key(self) -> str | None:
        """Key of the match in progress, or None when idle."""
        return None if self._active is None else self._active.key

    def reset(self) -> None:
        """Forget the match in progress, every timer and the last time, emitting nothing.

        Call :meth:`flush` first to close an active match; after a reset the stream's
        clock may start again from any value. Event ids keep counting.
        """
        self._active: _Active | None = None
        self._lead: _Lead | None = None  # leading key >= enter, since t
        self._challenger: tuple[str, float] | None = None  # switch condition, since t
        self._low_since: float | None = None  # active key < exit, since t
        self._last_t: float | None = None

    def update(self, t_s: float, candidates: Sequence[Candidate]) -> list[MatchEvent]:
        """Feed one ranking taken at stream time ``t_s``; return the events it causes.

        Parameters
        ----------
        t_s : float
            Stream time of the ranking, seconds, non-decreasing across calls.
        candidates : sequence of (key, clip, label, score)
            Best first (scores non-increasing); may be empty.

        Returns
        -------
        list of MatchEvent
            Empty, ``[start]``, ``[end]`` or ``[end, start]`` (a switch).

        Raises
        ------
        ValueError
            If time goes backwards or the candidates are malformed or unsorted.
        """
        self._check_time(t_s)
        best = _best_by_key(candidates)
        self._last_t = float(t_s)
        return self._update(float(t_s), candidates, best)

    def flush(self, t_s: float) -> list[MatchEvent]:
        """End the match in progress at ``t_s`` (stream stopped or evicted) and go idle.

        A ``t_s`` before the last update is taken as the last update's time: ending is
        always possible (the stream's last accepted frame can be older than a refused frame
        that already ended the match), and time never goes back.
        """
        if isinstance(t_s, bool) or not isinstance(t_s, Real) or not math.isfinite(t_s):
            raise ValueError(f"match time must be a finite number of seconds; got {t_s!r}")
        t = float(t_s) if self._last_t is None else max(float(t_s), self._last_t)
        events = [] if self._active is None else [self._end(t)]
        self.reset()
        self._last_t = t
        return events

    def _check_time(self, t_s: float) -> None:
        if isinstance(t_s, bool) or not isinstance(t_s, Real) or not math.isfinite(t_s):
            raise ValueError(f"match time must be a finite number of seconds; got {t_s!r}")
        if self._last_t is not None and t_s < self._last_t:
            raise ValueError(f"match time went backwards: {t_s} s after {self._last_t} s")

    def _held(self, since: float | None, t_s: float) -> bool:
        return since is not None and t_s - since >= self.params.min_hold_s - _TIME_EPS_S

    def _update(self, t_s: float, candidates: Sequence[Candidate],
                best: dict[str, tuple[float, int, str | None]]) -> list[MatchEvent]:
        p = self.params
        lead_key = _vote(candidates, best, p.vote_width) if candidates else None
        lead_score, lead_clip, _ = best[lead_key] if lead_key is not None else (0.0, -1, None)
        if lead_score < p.enter:
            lead_key = None
        if lead_key is None:
            self._lead = None
        elif self._lead is None or self._lead.key != lead_key:
            self._lead = _Lead(lead_key, t_s, lead_score, lead_clip)
        elif lead_score > self._lead.peak:
            self._lead.peak, self._lead.peak_clip = lead_score, lead_clip
        active = self._active
        if active is None:
            return self._maybe_start(t_s, best)
        score, clip, _ = best.get(active.key, (0.0, active.clip, active.label))
        if score > active.peak:
            active.peak, active.peak_clip = score, clip
        active.score, active.clip = score, clip
        if score >= p.exit:
            self._low_since = None
        elif self._low_since is None:
            self._low_since = t_s
        if lead_key is None or lead_key == active.key or score >= lead_score - p.switch_margin:
            self._challenger = None
        elif self._challenger is None or self._challenger[0] != lead_key:
            self._challenger = (lead_key, t_s)
        switch = self._challenger is not None and self._held(self._challenger[1], t_s)
        if switch or self._held(self._low_since, t_s):
            # A switch starts the challenger at once (it leads, held); after a plain
            # exit, a lead already held long enough starts at the same t as well.
            return [self._end(t_s), *self._maybe_start(t_s, best)]
        return []

    def _maybe_start(self, t_s: float, best: dict[str, tuple[float, int, str | None]]) -> list[MatchEvent]:
        lead = self._lead
        if lead is None or not self._held(lead.since_s, t_s):
            return []
        key = lead.key
        score, clip, label = best[key]
        event_id = next(self._event_ids)
        # The peak counts from the onset: the hold period is part of the motion.
        self._active = _Active(event_id, key, label, t_s, lead.peak, lead.peak_clip, score, clip)
        log.debug("match %d start: %s (clip %d) score %.3f at %.3f s", event_id, key, clip, score, t_s)
        return [MatchEvent("start", event_id, key, clip, label, score, t_s, None)]

    def _end(self, t_s: float) -> MatchEvent:
        a = self._active
        assert a is not None  # callers check; an invariant, not input
        self._active, self._challenger, self._low_since = None, None, None
        duration = t_s - a.start_s
        log.debug("match %d end: %s score %.3f (peak %.3f) after %.3f s", a.event_id, a.key, a.score, a.peak,
                  duration)
        return MatchEvent("end", a.event_id, a.key, a.clip, a.label, a.score, t_s, duration)


def _best_by_key(candidates: Sequence[Candidate]) -> dict[str, tuple[float, int, str | None]]:
    """Best (score, clip, label) of each key; validates shape and order of the ranking."""
    best: dict[str, tuple[float, int, str | None]] = {}
    previous = math.inf
    for i, cand in enumerate(candidates):
        if len(cand) != 4:
            raise ValueError(f"candidate {i} must be (key, clip, label, score); got {cand!r}")
        key, clip, label, score = cand
        if not isinstance(key, str) or not key:
            raise ValueError(f"candidate {i} needs a non-empty str key; got {key!r}")
        if isinstance(score, bool) or not isinstance(score, Real) or not math.isfinite(score):
            raise ValueError(f"candidate {i} ({key!r}) has score {score!r}; scores must be finite")
        if score > previous:
            raise ValueError(f"candidates must be best first: candidate {i} ({key!r}) scores {score} after {previous}")
        previous = score
        best.setdefault(key, (float(score), int(clip), label))
    return best


def _vote(candidates: Sequence[Candidate], best: dict[str, tuple[float, int, str | None]],
          width: float) -> str:
    """Key of the soft vote's winner (see :class:`Matcher`); ``candidates`` valid and non-empty."""
    if width == 0.0:
        return candidates[0][0]
    top = candidates[0][3]
    votes: dict[str, float] = {}
    for key, _, _, score in candidates:
        # score <= top, so every term is in (0, 1]: no overflow, and underflow to 0 is harmless.
        votes[key] = votes.get(key, 0.0) + math.exp((score - top) / width)
    # max() keeps the first of equal keys, and votes iterates in ranking order.
    return max(votes, key=lambda k: (votes[k], best[k][0]))


def candidates_from_top(clips: Sequence[int], scores: Sequence[float], clip_names: Sequence[str],
                        clip_labels: Sequence[str | None]) -> list[Candidate]:
    """Turn a ranking (e.g. ``scoring_tables.TopK``'s clips and scores) into matcher candidates.

    The key is the clip's label when it has one, else its name, so clips sharing a
    label are one motion to the :class:`Matcher`.

    Examples
    --------
    >>> candidates_from_top([2, 0], [0.9, 0.4], ["a.bvh", "b.bvh", "c.bvh"], ["walk", None, "walk"])
    [('walk', 2, 'walk', 0.9), ('walk', 0, 'walk', 0.4)]
    """
    out: list[Candidate] = []
    for clip, score in zip(clips, scores):
        c = int(clip)
        label = clip_labels[c]
        out.append((label if label else clip_names[c], c, label, float(score)))
    return out
