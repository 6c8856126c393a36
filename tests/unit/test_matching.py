"""Hysteresis state machine: one occurrence, no flicker, spikes, switches, the vote, flush, ids, validation."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from motionwords.daemon.config import load_config
from motionwords.daemon.engine.matching import Matcher, MatchEvent, MatchParams, candidates_from_top
from motionwords.protocol.errors import ConfigError, ParameterError

#: Updates every 0.125 s and a hold of 0.375 s (three steps): binary fractions, so the
#: hold arithmetic below is exact.
DT_S = 0.125
PARAMS = MatchParams(enter=0.5, exit=0.35, min_hold_s=0.375, switch_margin=0.05)


def run(matcher: Matcher, rankings: list[list[tuple]], t0_s: float = 0.0) -> list[tuple[int, MatchEvent]]:
    """Feed one ranking per step; return (step, event) for every event."""
    out = []
    for step, ranking in enumerate(rankings):
        for event in matcher.update(t0_s + step * DT_S, ranking):
            out.append((step, event))
    return out


def walk(score: float, clip: int = 3) -> tuple:
    return ("walk", clip, "walk", score)


def test_one_occurrence_gives_one_start_and_one_end() -> None:
    # Steps 0-3 low, 4-13 high (peak 0.9 at step 6), 14+ low.
    # Start: first >= enter at step 4 (0.5 s), held 0.375 s at step 7 (0.875 s).
    # End: first < exit at step 14 (1.75 s), held at step 17 (2.125 s); duration 1.25 s.
    scores = [0.1] * 4 + [0.8, 0.8, 0.9] + [0.7] * 7 + [0.1] * 8
    events = run(Matcher(PARAMS), [[walk(s)] for s in scores])
    assert [(step, e.kind) for step, e in events] == [(7, "start"), (17, "end")]
    start, end = events[0][1], events[1][1]
    assert (start.event_id, start.key, start.clip, start.label, start.t_s) == (1, "walk", 3, "walk", 0.875)
    assert start.score == 0.7 and start.duration_s is None  # the score at the decision
    # The end's score is the key's score at the transition (SPEC 4.3), not the match's peak.
    assert (end.event_id, end.t_s, end.duration_s, end.score) == (1, 2.125, 1.25, 0.1)


def test_noise_between_exit_and_enter_does_not_flicker() -> None:
    # Once active, 0.36/0.55 alternating never stays below exit (0.35): no end until the drop.
    scores = [0.8] * 4 + [0.36, 0.55] * 20 + [0.1] * 4
    events = run(Matcher(PARAMS), [[walk(s)] for s in scores])
    assert [e.kind for _, e in events] == ["start", "end"]
    # Idle, alternating across enter (0.55/0.2) is never >= enter for 0.375 s: nothing starts.
    assert run(Matcher(PARAMS), [[walk(s)] for s in [0.55, 0.2] * 20]) == []
    # A score resting between exit and enter keeps the match as long as it lasts.
    events = run(Matcher(PARAMS), [[walk(s)] for s in [0.8] * 4 + [0.4] * 20])
    assert [e.kind for _, e in events] == ["start"]
    # A dip below exit shorter than the hold (two steps = 0.25 s) does not end the match.
    events = run(Matcher(PARAMS), [[walk(s)] for s in [0.8] * 4 + [0.2, 0.2] + [0.8] * 4])
    assert [e.kind for _, e in events] == ["start"]


def test_spike_shorter_than_hold_gives_nothing() -> None:
    # Three steps >= enter span only 0.25 s (steps 2..4): one step short of the hold.
    scores = [0.1, 0.1, 0.95, 0.95, 0.95, 0.1, 0.1, 0.1]
    assert run(Matcher(PARAMS), [[walk(s)] for s in scores]) == []
    # Four steps span 0.375 s: exactly the hold, so it starts.
    assert len(run(Matcher(PARAMS), [[walk(s)] for s in [0.1, 0.95, 0.95, 0.95, 0.95]])) == 1


def test_switching_motions_gives_end_then_start_at_the_same_time() -> None:
    # Steps 0-3: walk 0.8 alone -> start walk at step 3.
    # Steps 4+: kick 0.8 on top, walk 0.6 second: 0.6 < 0.8 - 0.05 and walk stays >= exit,
    # so only the switch rule can fire: from step 4, held at step 7 -> end walk, start kick.
    rankings = [[walk(0.8)]] * 4 + [[("kick", 9, "kick", 0.8), walk(0.6)]] * 6
    events = run(Matcher(PARAMS), rankings)
    assert [(step, e.kind, e.key, e.event_id) for step, e in events] == [
        (3, "start", "walk", 1), (7, "end", "walk", 1), (7, "start", "kick", 2)]
    assert events[1][1].t_s == events[2][1].t_s == 7 * DT_S


def test_close_challenger_within_margin_does_not_switch() -> None:
    # kick 0.8 on top but walk 0.78 is not below 0.8 - 0.05 = 0.75: walk stays.
    rankings = [[walk(0.8)]] * 4 + [[("kick", 9, "kick", 0.8), walk(0.78)]] * 10
    events = run(Matcher(PARAMS), rankings)
    assert [(e.kind, e.key) for _, e in events] == [("start", "walk")]


def test_after_an_exit_end_a_held_lead_starts_at_once() -> None:
    # A wide margin (0.3) keeps the switch rule out: from step 4 kick leads at 0.55 and
    # walk is 0.3, not below 0.55 - 0.3 = 0.25, but below exit. The low timer ends walk
    # at step 7, and kick, lead since step 4, has held 0.375 s: it starts at step 7 too.
    params = MatchParams(enter=0.5, exit=0.35, min_hold_s=0.375, switch_margin=0.3)
    rankings = [[walk(0.8)]] * 4 + [[("kick", 9, "kick", 0.55), walk(0.3)]] * 4
    events = run(Matcher(params), rankings)
    assert [(step, e.kind, e.key) for step, e in events] == [
        (3, "start", "walk"), (7, "end", "walk"), (7, "start", "kick")]
    # Without the lead's history, the end comes alone.
    rankings = [[walk(0.8)]] * 4 + [[walk(0.3)]] * 3 + [[("kick", 9, "kick", 0.55), walk(0.3)]] * 2
    events = run(Matcher(params), rankings)
    assert [(step, e.kind, e.key) for step, e in events] == [(3, "start", "walk"), (7, "end", "walk")]


def test_clips_sharing_a_label_are_one_motion() -> None:
    # Clips 3 and 4 (both "walk") alternate as top: the key never changes, so one start;
    # the end reports the key's score at the transition: 0, absent from the ranking, with
    # the clip that last scored for it (clip 4).
    rankings = [[walk(0.8, clip=3 + i % 2 * 1), walk(0.6, clip=4 - i % 2)] for i in range(6)]
    rankings[5] = [walk(0.9, clip=4)]
    events = run(Matcher(PARAMS), rankings + [[]] * 4)
    assert [(e.kind, e.key) for _, e in events] == [("start", "walk"), ("end", "walk")]
    assert (events[1][1].clip, events[1][1].score) == (4, 0.0)
    # The active key's score is its best candidate anywhere in the ranking, 0 when absent:
    # an empty ranking is 0 < exit, so the end comes three steps (0.375 s) after step 6.
    assert events[1][0] == 9


def ranked(*pairs: tuple[str, float]) -> list[tuple]:
    """A ranking from (key, score) pairs, best first; clip ids 10, 11, ... in that order."""
    return [(key, 10 + i, key, score) for i, (key, score) in enumerate(pairs)]


def test_vote_starts_the_key_whose_clips_agree_over_a_lone_nearest_clip() -> None:
    # bye's one clip is first (0.90), guide's two follow (0.89, 0.88). With w = 0.1 the
    # votes are bye 1 and guide exp(-0.1) + exp(-0.2) = 0.905 + 0.819 = 1.724: guide leads
    # and starts after the hold (step 3) with its own best score, 0.89. With w = 0 the first
    # candidate leads, as before the vote: bye.
    rankings = [ranked(("bye", 0.90), ("guide", 0.89), ("guide", 0.88))] * 4
    events = run(Matcher(replace(PARAMS, vote_width=0.1)), rankings)
    assert [(step, e.kind, e.key, e.clip, e.score) for step, e in events] == [(3, "start", "guide", 11, 0.89)]
    events = run(Matcher(replace(PARAMS, vote_width=0.0)), rankings)
    assert [(step, e.kind, e.key) for step, e in events] == [(3, "start", "bye")]


def test_a_clip_well_ahead_still_leads_a_crowd_alone() -> None:
    # guide 0.82 against four bow clips 0.18 to 0.28 below: with w = 0.1, bow gets
    # exp(-1.8) + exp(-2.1) + exp(-2.7) + exp(-2.8) = 0.165 + 0.122 + 0.067 + 0.061 = 0.416 < 1.
    rankings = [ranked(("guide", 0.82), ("bow", 0.64), ("bow", 0.61), ("bow", 0.55), ("bow", 0.54))] * 4
    events = run(Matcher(replace(PARAMS, vote_width=0.1)), rankings)
    assert [(e.kind, e.key) for _, e in events] == [("start", "guide")]
    # A count vote (w = 1: bow 4 x ~0.8 against 1) would elect bow: the width is what keeps guide.
    events = run(Matcher(replace(PARAMS, vote_width=1.0)), rankings)
    assert [(e.kind, e.key) for _, e in events] == [("start", "bow")]


def test_vote_switches_out_of_a_flicker_the_first_candidate_rule_never_resolves() -> None:
    # walk starts at step 3. From step 4 the first place flickers between guide (A) and bye (B),
    # both far above walk (0.5, still >= exit). First-candidate rule: the lead changes every
    # step, so no switch timer ever holds and the wrong walk stays active.
    # Vote, w = 0.1: A gives bye 2 exp(-0.1) = 1.810 > guide 1; B gives bye 1 + exp(-0.2) = 1.819
    # > guide exp(-0.1) = 0.905. bye leads from step 4, walk 0.5 < 0.80 - 0.05, held at step 7
    # (0.375 s): end walk, start bye with its best score at step 7 (a B ranking), 0.81.
    a = ranked(("guide", 0.81), ("bye", 0.80), ("bye", 0.80), ("walk", 0.5))
    b = ranked(("bye", 0.81), ("guide", 0.80), ("bye", 0.79), ("walk", 0.5))
    rankings = [[walk(0.8)]] * 4 + [a, b] * 5
    events = run(Matcher(replace(PARAMS, vote_width=0.0)), rankings)
    assert [(step, e.kind, e.key) for step, e in events] == [(3, "start", "walk")]
    events = run(Matcher(replace(PARAMS, vote_width=0.1)), rankings)
    assert [(step, e.kind, e.key) for step, e in events] == [(3, "start", "walk"), (7, "end", "walk"),
                                                               (7, "start", "bye")]
    assert events[2][1].score == 0.81


def test_vote_keeps_the_active_key_against_a_lone_clip_ahead() -> None:
    # walk active; then kick's one clip at 0.80 above three walk clips (0.74, 0.74, 0.73).
    # First-candidate rule: kick leads and walk 0.74 < 0.80 - 0.05 = 0.75, so it switches at
    # step 7. Vote, w = 0.1: walk 2 exp(-0.6) + exp(-0.7) = 1.098 + 0.497 = 1.594 > kick 1,
    # so walk still leads and nothing switches.
    rankings = [[walk(0.8)]] * 4 + [ranked(("kick", 0.80), ("walk", 0.74), ("walk", 0.74), ("walk", 0.73))] * 6
    events = run(Matcher(replace(PARAMS, vote_width=0.0)), rankings)
    assert [(step, e.kind, e.key) for step, e in events] == [(3, "start", "walk"), (7, "end", "walk"),
                                                               (7, "start", "kick")]
    events = run(Matcher(replace(PARAMS, vote_width=0.1)), rankings)
    assert [(step, e.kind, e.key) for step, e in events] == [(3, "start", "walk")]


def test_vote_tie_goes_to_the_earlier_candidate() -> None:
    # Two keys with one clip each at the same score: equal votes (1 and 1) and equal scores.
    matcher = Matcher(replace(PARAMS, min_hold_s=0.0, vote_width=0.25))
    assert [e.key for e in matcher.update(0.0, ranked(("run", 0.7), ("dash", 0.7)))] == ["run"]
    matcher = Matcher(replace(PARAMS, min_hold_s=0.0, vote_width=0.25))
    assert [e.key for e in matcher.update(0.0, ranked(("dash", 0.7), ("run", 0.7)))] == ["dash"]


def test_flush_ends_an_active_match_and_idle_flush_is_empty() -> None:
    matcher = Matcher(PARAMS)
    run(matcher, [[walk(0.8)]] * 4)  # start at step 3 = 0.375 s
    assert matcher.active_key == "walk"
    (end,) = matcher.flush(1.0)
    assert (end.kind, end.event_id, end.t_s, end.duration_s) == ("end", 1, 1.0, 0.625)
    assert matcher.active_key is None
    assert matcher.flush(1.5) == []
    # Timers were cleared: a new occurrence needs its full hold again.
    assert matcher.update(1.5, [walk(0.8)]) == []


def test_event_ids_are_monotone_and_survive_reset() -> None:
    matcher = Matcher(PARAMS)
    occurrence = [[walk(0.8)]] * 4 + [[walk(0.1)]] * 4
    ids = [e.event_id for _, e in run(matcher, occurrence * 3)]
    assert ids == [1, 1, 2, 2, 3, 3]
    matcher.reset()
    assert [e.event_id for _, e in run(matcher, occurrence)] == [4, 4]


def test_zero_hold_acts_on_the_first_update() -> None:
    matcher = Matcher(MatchParams(enter=0.5, exit=0.5, min_hold_s=0.0))
    assert [e.kind for e in matcher.update(0.0, [walk(0.5)])] == ["start"]
    assert [e.kind for e in matcher.update(0.1, [walk(0.49)])] == ["end"]


def test_numpy_scalars_are_accepted_and_events_hold_python_numbers() -> None:
    matcher = Matcher(MatchParams(enter=np.float64(0.5), exit=0.25, min_hold_s=0))
    (start,) = matcher.update(np.float32(0.5), [("walk", np.int64(3), "walk", np.float32(0.75))])
    assert (start.clip, start.score) == (3, 0.75)
    assert type(start.clip) is int and type(start.score) is float


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"enter": 0.4, "exit": 0.45}, "match.exit"),
        ({"enter": 1.5}, "match.enter"),
        ({"enter": 0.0, "exit": 0.0}, "match.enter"),
        ({"exit": -0.1}, "match.exit"),
        ({"min_hold_s": -1.0}, "match.min_hold_s"),
        ({"min_hold_s": float("nan")}, "match.min_hold_s"),
        ({"switch_margin": 2.0}, "match.switch_margin"),
        ({"vote_width": -0.1}, "match.vote_width"),
        ({"vote_width": float("inf")}, "match.vote_width"),
        ({"enter": "0.5"}, "match.enter"),
    ],
)
def test_params_validation(kwargs: dict, key: str) -> None:
    # The engine names its parameter; the config layer reports the same rule under the TOML key.
    with pytest.raises(ParameterError) as info:
        MatchParams(**kwargs)
    assert info.value.parameter == key.removeprefix("match.")
    with pytest.raises(ConfigError) as config_info:
        load_config(overrides={key: value for key, value in
                               ((f"match.{k}", v) for k, v in kwargs.items())})
    assert config_info.value.key == key
    if all(isinstance(v, float) and math.isfinite(v) for v in kwargs.values()):
        # (A string, NaN or inf is refused first by the config's own type rule for floats.)
        assert str(config_info.value) == f"config key '{key}': " + str(info.value).removeprefix(f"{key[6:]} ")


def test_update_validation_keeps_state() -> None:
    matcher = Matcher(PARAMS)
    matcher.update(1.0, [walk(0.8)])
    with pytest.raises(ValueError, match="backwards"):
        matcher.update(0.5, [walk(0.8)])
    with pytest.raises(ValueError, match="best first"):
        matcher.update(1.1, [walk(0.3), ("kick", 9, "kick", 0.8)])
    with pytest.raises(ValueError, match="finite"):
        matcher.update(1.1, [walk(float("nan"))])
    with pytest.raises(ValueError, match=r"\(key, clip, label, score\)"):
        matcher.update(1.1, [("walk", 0.8)])
    # The rejected calls did not move time or the lead: 1.375 - 1.0 is the hold.
    assert [e.kind for e in matcher.update(1.375, [walk(0.8)])] == ["start"]


def test_candidates_from_top_uses_label_else_name() -> None:
    names, labels = ["a.bvh", "b.bvh", "c.bvh"], ["walk", None, ""]
    assert candidates_from_top([1, 0, 2], [0.9, 0.5, 0.25], names, labels) == [
        ("b.bvh", 1, None, 0.9), ("walk", 0, "walk", 0.5), ("c.bvh", 2, "", 0.25)]
