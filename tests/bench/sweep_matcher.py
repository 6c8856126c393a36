"""Matcher settings replayed offline over recorded live rankings of bandai1 (a measurement script).

The live hold-out of ``live_holdout.py`` (same split: each style held out in turn, indexed from
the other styles) is streamed once in process; every call the stream pipelines make on their
:class:`Matcher` (``update`` with its exact candidate list, ``flush``, ``reset``) is recorded, with
each clip's label, duration and top-1 labels. The recordings are then replayed through Matchers of
other settings, which takes a fraction of a second per setting instead of a full stream run, and
event precision, event recall and time share are printed per setting (window accuracy does not
depend on the matcher and is printed once). The first row replays the recording's own settings
and must equal the live figures; then come single-field neighbours of the defaults, tables over
``vote_width`` x ``min_hold_s`` per ``enter``, and a leave-one-style-out check of the tuning (the
best grid setting on 14 styles scored on the 15th). Recordings can be kept as JSON (``--cache``;
the candidate lists do not depend on the matcher settings, so one recording serves every setting).
Note: BVH frame times have 7 digits (0.0333333 s), so hops last 0.0999999 s and a hold of
``min_hold_s`` = 0.6 is reached on the 7th hop (0.7 s), not the 6th.

Usage::

    python tests/bench/sweep_matcher.py [--cache FILE] [--styles a,b] [--set key=value ...] [--no-loso]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
from dataclasses import replace
from pathlib import Path

from motionwords.clients import tagger
from motionwords.clients.schedule import load_sources
from motionwords.daemon import streams
from motionwords.daemon.build import load_clips, read_labels
from motionwords.daemon.config import load_config, parse_overrides
from motionwords.daemon.engine.matching import Matcher, MatchParams
from motionwords.daemon.loaded_index import Engine
from motionwords.protocol.messages import Event

HERE = Path(__file__).resolve().parent
DATA = HERE.parents[2] / "shared" / "data" / "bandai1"

#: Recording format: bump when the JSON layout changes.
FORMAT = "motionwords-matcher-recording/1"


class _RecordingMatcher(Matcher):
    """A Matcher that logs every call it gets, in order, into ``calls``."""

    def __init__(self, params: MatchParams | None = None) -> None:
        self.calls: list[list] = []  # before super().__init__, which calls reset()
        _RecordingMatcher.created.append(self)
        super().__init__(params)

    created: list[_RecordingMatcher] = []

    def update(self, t_s, candidates):
        self.calls.append(["u", float(t_s), [[k, int(c), lab, float(s)] for k, c, lab, s in candidates]])
        return super().update(t_s, candidates)

    def flush(self, t_s):
        self.calls.append(["f", float(t_s)])
        return super().flush(t_s)

    def reset(self):
        self.calls.append(["r"])
        super().reset()


def record(data: Path, overrides: dict, styles: list[str] | None) -> dict:
    """Stream every held-out clip once; return the recording (JSON-ready dict)."""
    import live_holdout  # the split and index builder of the live figures, beside this script

    config = load_config(None, overrides)
    clips, _ = load_clips(sorted(data.glob("*.bvh")), config.build, labels=read_labels(data / "labels.csv"),
                          progress=None)
    styles = styles or sorted({c.meta["style"] for c in clips})
    out = {"format": FORMAT, "overrides": overrides, "match": dataclasses.asdict(config.match),
           "window_s": config.window.window_s, "clips": []}
    original = streams.Matcher
    streams.Matcher = _RecordingMatcher  # StreamPipeline builds its matcher from this name
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for style in styles:
                held = live_holdout.build_holdout_index(clips, style, config, Path(tmp) / style / "index")
                engine = Engine.load(Path(tmp) / style / "index")
                for source, clip in zip(load_sources([c.file for c in held]), held):
                    _RecordingMatcher.created.clear()
                    ranks, events = tagger.stream_in_process(source, engine, config)
                    tops = [r.results[0].label for r in ranks if r.results]
                    calls = [c for m in _RecordingMatcher.created for c in m.calls]
                    n_matchers = len(_RecordingMatcher.created)
                    out["clips"].append({
                        "style": style, "stream": source.stream, "label": clip.label,
                        "duration_s": source.duration_s, "n_ranks": len(tops),
                        "n_ranks_right": sum(t == clip.label for t in tops), "n_matchers": n_matchers,
                        "calls": calls,
                        "live_starts": [e.label for e in events if e.kind == "start"]})
                print(f"recorded {style}: {len(held)} clips", flush=True)
    finally:
        streams.Matcher = original
    return out


def replay_clip(clip: dict, make_matcher) -> list:
    """Replay one clip's matcher calls through ``make_matcher()``; return its MatchEvents."""
    if clip["n_matchers"] != 1:
        raise SystemExit(f"clip {clip['stream']} used {clip['n_matchers']} matchers; replay assumes one")
    matcher = make_matcher()
    events = []
    for call in clip["calls"]:
        if call[0] == "u":
            events += matcher.update(call[1], [tuple(c) for c in call[2]])
        elif call[0] == "f":
            events += matcher.flush(call[1])
        else:
            matcher.reset()
    return events


def tally(recording: dict, params: MatchParams) -> dict[str, list[float]]:
    """Per style: [starts, right starts, clips, clips found, duration_s, right_s] of a Matcher."""
    window_s = recording["window_s"]
    per: dict[str, list[float]] = {}
    for clip in recording["clips"]:
        events = replay_clip(clip, lambda: Matcher(params))
        label = clip["label"]
        starts = [e for e in events if e.kind == "start"]
        wire = [Event(stream=clip["stream"], kind=e.kind, event_id=e.event_id, clip=e.clip, name=str(e.clip),
                      label=e.label, score=e.score, t=e.t_s, duration_s=e.duration_s) for e in events]
        tags = tagger.timeline_from_events(clip["stream"], wire, window_s=window_s, duration_s=clip["duration_s"])
        row = per.setdefault(clip["style"], [0.0] * 6)
        row[0] += len(starts)
        row[1] += sum(e.label == label for e in starts)
        row[2] += 1
        row[3] += any(e.label == label for e in starts)
        row[4] += clip["duration_s"]
        row[5] += sum(t.end_s - t.start_s for t in tags if t.label == label)
    return per


def figures(per: dict[str, list[float]], styles=None) -> dict:
    """Event precision, recall and time share summed over ``styles`` (default: all)."""
    r = [sum(v[i] for s, v in per.items() if styles is None or s in styles) for i in range(6)]
    return {"precision": r[1] / r[0] if r[0] else float("nan"), "recall": r[3] / r[2] if r[2] else float("nan"),
            "time_share": r[5] / r[4] if r[4] else float("nan"), "n_starts": int(r[0]),
            "n_right": int(r[1]), "n_found": int(r[3]), "n_clips": int(r[2])}


def window_accuracy(recording: dict) -> float:
    clips = recording["clips"]
    return sum(c["n_ranks_right"] for c in clips) / sum(c["n_ranks"] for c in clips)


def describe(p: MatchParams, base: MatchParams) -> str:
    changed = [f"{f.name}={getattr(p, f.name):g}" for f in dataclasses.fields(p)
               if getattr(p, f.name) != getattr(base, f.name)]
    return " ".join(changed) or "(defaults)"


def print_row(name: str, per: dict, spread: bool = True) -> None:
    a = figures(per)
    line = (f"{name:<44} {a['precision']:6.3f} {a['recall']:6.3f} {a['time_share']:6.3f} {a['n_starts']:6d} "
            f"{a['n_found']:6d}")
    if spread:
        by_style = [figures(per, [s]) for s in per]
        line += (f"   {min(f['precision'] for f in by_style):.2f}-{max(f['precision'] for f in by_style):.2f}"
                 f"  {min(f['recall'] for f in by_style):.2f}-{max(f['recall'] for f in by_style):.2f}")
    print(line, flush=True)


#: The grid of the main table and of the leave-one-style-out check.
VOTE_WIDTHS = (0.0, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5)
HOLDS_S = (0.4, 0.5, 0.6, 0.7)
ENTERS = (0.55, 0.6, 0.65, 0.7)


def leave_one_style_out(tallies: dict[MatchParams, dict], styles: list[str]) -> dict:
    """Pick the best setting (F1 of precision and recall) on all styles but one, score it on that one."""
    total: dict[str, list[float]] = {}
    picks = []
    for held in styles:
        rest = [s for s in styles if s != held]

        def f1(p):
            f = figures(tallies[p], rest)
            return 2 * f["precision"] * f["recall"] / (f["precision"] + f["recall"])

        best = max(tallies, key=f1)
        picks.append(best)
        total[held] = tallies[best][held]
    return {"figures": figures(total), "picks": picks}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", default=str(DATA))
    parser.add_argument("--cache", help="JSON recording: read if it exists, else written after recording")
    parser.add_argument("--styles", help="comma-separated held-out styles to record (default: every style)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--no-loso", action="store_true", help="skip the leave-one-style-out check")
    args = parser.parse_args()
    styles = args.styles.split(",") if args.styles else None
    cache = Path(args.cache) if args.cache else None
    if cache is not None and cache.exists():
        recording = json.loads(cache.read_text())
        if recording.get("format") != FORMAT:
            raise SystemExit(f"{cache} is not a {FORMAT} recording; delete it to record again")
    else:
        if not Path(args.data).is_dir():
            raise SystemExit(f"no data at {args.data}")
        recording = record(Path(args.data), parse_overrides(args.overrides), styles)
        if cache is not None:
            cache.write_text(json.dumps(recording))
    clips = recording["clips"]
    live_starts = sum(len(c["live_starts"]) for c in clips)
    live_right = sum(s == c["label"] for c in clips for s in c["live_starts"])
    live_found = sum(c["label"] in c["live_starts"] for c in clips)
    print(f"{len(clips)} clips; window acc {window_accuracy(recording):.3f}; live events: precision "
          f"{live_right / live_starts:.3f}, recall {live_found / len(clips):.3f} ({live_starts} starts)")
    base = MatchParams()
    print(f"{'setting':<44} {'prec':>6} {'rec':>6} {'time':>6} {'starts':>6} {'found':>6}   per-style prec, rec")
    recorded = MatchParams(**recording["match"])
    print_row(f"recorded: {describe(recorded, base)}", tally(recording, recorded))
    print_row("previous rule (vote_width=0)", tally(recording, replace(base, vote_width=0.0)))
    print_row("defaults", tally(recording, base))
    for p in [*(replace(base, vote_width=v) for v in (0.1, 0.15, 0.2, 0.3, 0.4, 0.5)),
              *(replace(base, min_hold_s=v) for v in (0.4, 0.5, 0.7)),
              *(replace(base, enter=v) for v in (0.55, 0.65, 0.7)),
              *(replace(base, exit=v) for v in (0.25, 0.45)),
              *(replace(base, switch_margin=v) for v in (0.0, 0.02, 0.1))]:
        print_row(describe(p, base), tally(recording, p))
    tallies: dict[MatchParams, dict] = {}
    for enter in ENTERS:
        print(f"\nprecision/recall, enter={enter:g}: rows vote_width, columns min_hold_s "
              + " ".join(f"{h:>11g}" for h in HOLDS_S))
        for width in VOTE_WIDTHS:
            cells = []
            for hold in HOLDS_S:
                p = replace(base, enter=enter, vote_width=width, min_hold_s=hold)
                tallies[p] = tally(recording, p)
                f = figures(tallies[p])
                cells.append(f"{f['precision']:.3f}/{f['recall']:.3f}")
            print(f"  vote_width={width:<5g}" + "".join(f"{c:>12}" for c in cells), flush=True)
    if not args.no_loso:
        styles_all = sorted({c["style"] for c in clips})
        for name, keep in (
                ("vote_width alone, other fields at defaults",
                 lambda p: (p.enter, p.min_hold_s) == (base.enter, base.min_hold_s)),
                ("enter x min_hold_s with vote_width=0", lambda p: p.vote_width == 0.0),
                ("enter x min_hold_s x vote_width", lambda p: True)):
            loso = leave_one_style_out({p: t for p, t in tallies.items() if keep(p)}, styles_all)
            f = loso["figures"]
            common = max(set(loso["picks"]), key=loso["picks"].count)
            print(f"leave-one-style-out tuning of {name}: precision {f['precision']:.3f} recall "
                  f"{f['recall']:.3f} ({f['n_starts']} starts); most picked: {describe(common, base)} "
                  f"({loso['picks'].count(common)} of {len(styles_all)})")


if __name__ == "__main__":
    main()
