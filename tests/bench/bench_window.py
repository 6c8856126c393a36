"""Speed of live scoring: per-word update cost and top-k cost for 1 and 16 streams.

Builds a realistic random index (200 words, 3000 documents, 180 clips, 30 distinct
words per document, the 10 most frequent words stopped), then streams seeded random
words through :class:`WindowScorer` the way the daemon does (one word per frame,
window of 120 frames) and prints microseconds per word and per ranking, and per frame
of three soft words (``build.soft_words = 3``). It also times
the alternatives the module chose between (np.maximum.at versus reduceat for the
per-clip maximum, the per-word loop versus one bincount for large updates, and a
cross-stream batch update against the per-scorer loop). Prints figures only; run with
``.venv/bin/python tests/bench/bench_window.py``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from motionwords.daemon.engine import scoring, scoring_tables
from motionwords.daemon.engine.scoring import IncrementalScorer
from motionwords.daemon.engine.scoring_tables import ScoringTables
from motionwords.daemon.engine.window import WindowScorer


def make_tables(n_words: int = 200, n_docs: int = 3000, n_clips: int = 180, words_per_doc: int = 30,
                n_stop: int = 10, seed: int = 0) -> ScoringTables:
    """Random tf-idf tables with Zipf-like word popularity.

    Documents are laid out like ``documents.make_documents``: one whole document per clip
    first, then the segments clip by clip, so the per-clip maximum needs its gather.
    """
    rng = np.random.default_rng(seed)
    popularity = 1.0 / np.arange(1, n_words + 1) ** 0.7
    popularity /= popularity.sum()
    tf = np.zeros((n_docs, n_words))
    for d in range(n_docs):
        chosen = rng.choice(n_words, size=words_per_doc, replace=False, p=popularity)
        tf[d, chosen] = rng.integers(1, 8, size=words_per_doc)
    df = (tf > 0).sum(axis=0)
    idf = np.log((1 + n_docs) / (1 + df)) + 1.0
    stop = np.zeros(n_words, dtype=bool)
    stop[np.argsort(-df, kind="stable")[:n_stop]] = True
    w = tf * np.where(stop, 0.0, idf)
    w /= np.maximum(np.linalg.norm(w, axis=1, keepdims=True), 1e-300)
    wt = w.T
    indptr = np.concatenate(([0], np.cumsum((wt > 0).sum(axis=1))))
    docs = np.concatenate([np.flatnonzero(row) for row in wt])
    weights = wt[wt > 0]
    doc_clip = np.concatenate((np.arange(n_clips), np.sort(rng.integers(0, n_clips, size=n_docs - n_clips))))
    return ScoringTables(idf=idf, stop=stop, indptr=indptr, docs=docs, weights=weights,
                         doc_clip=doc_clip, n_clips=n_clips)


def _best_of(fn, repeat: int = 3) -> float:
    """Smallest wall time of ``repeat`` runs, seconds (the machine is shared)."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def _per_word_us(tables: ScoringTables, n_streams: int, n_frames: int, window_frames: int) -> float:
    rng = np.random.default_rng(1)
    scorers = [WindowScorer(tables, window_frames, hop_frames=10) for _ in range(n_streams)]
    for s in scorers:
        s.push(rng.integers(0, tables.n_words, size=window_frames))
    stream = rng.integers(0, tables.n_words, size=(n_frames, n_streams))
    frames = [row.reshape(-1, 1) for row in stream]

    def run() -> None:
        for row in frames:
            for s, w in zip(scorers, row):
                s.push(w)

    return _best_of(run) / (n_frames * n_streams) * 1e6


def _soft_frames(rng: np.random.Generator, n_frames: int, n_words: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Frames of m distinct words, weights decaying like transform_soft's and summing to 1."""
    words = np.argsort(rng.random((n_frames, n_words)), axis=1)[:, :m]
    weights = np.exp(-np.arange(m) - rng.random((n_frames, m)))
    return words, (weights / weights.sum(axis=1, keepdims=True)).astype(np.float32)


def _per_frame_soft_us(tables: ScoringTables, n_streams: int, n_frames: int, window_frames: int,
                       m: int) -> float:
    """WindowScorer.push of one frame of m soft words (m in + m out), microseconds per frame."""
    rng = np.random.default_rng(1)
    scorers = [WindowScorer(tables, window_frames, hop_frames=10, n_words_per_frame=m) for _ in range(n_streams)]
    for s in scorers:
        s.push(*_soft_frames(rng, window_frames, tables.n_words, m))
    frames = [_soft_frames(rng, n_streams, tables.n_words, m) for _ in range(n_frames)]

    def run() -> None:
        for words, weights in frames:
            for i, s in enumerate(scorers):
                s.push(words[i:i + 1], weights[i:i + 1])

    return _best_of(run) / (n_frames * n_streams) * 1e6


def _top_us(tables: ScoringTables, n_streams: int, n_calls: int, k: int = 10) -> dict[str, float]:
    rng = np.random.default_rng(2)
    scorers = [WindowScorer(tables, 120, 10) for _ in range(n_streams)]
    for s in scorers:
        s.push(rng.integers(0, tables.n_words, size=120))
    out = {}
    for name, fn in (("scores", lambda s: s.scores()), ("clip_scores", lambda s: s.clip_scores()),
                     ("top", lambda s: s.top(k))):
        def run(fn=fn) -> None:
            for _ in range(n_calls):
                for s in scorers:
                    fn(s)
        out[name] = _best_of(run) / (n_calls * n_streams) * 1e6
    return out


def _clip_max_variants(tables: ScoringTables, n_calls: int) -> dict[str, float]:
    scores = np.random.default_rng(3).random(tables.n_docs)

    order = tables.clip_order if tables.clip_order is not None else np.arange(tables.n_docs)

    def at() -> None:
        for _ in range(n_calls):
            np.maximum.at(np.zeros(tables.n_clips), tables.doc_clip, scores)

    def reduceat() -> None:
        for _ in range(n_calls):
            np.maximum.reduceat(scores[order], tables.clip_starts)

    def full() -> None:
        for _ in range(n_calls):
            scoring_tables.clip_best(tables, scores)

    return {name: _best_of(fn) / n_calls * 1e6 for name, fn in
            (("maximum.at (max only)", at), ("gather + reduceat (max only)", reduceat),
             ("clip_best (max + argmax)", full))}


def _gather(tables: ScoringTables, words: np.ndarray, deltas: np.ndarray, dot: np.ndarray, use_add_at: bool) -> None:
    """The rejected bulk path: all changed words' postings in one gather, one scatter."""
    starts = tables.indptr[words]
    lengths = tables.indptr[words + 1] - starts
    run_start = np.cumsum(lengths) - lengths
    idx = np.arange(int(lengths.sum())) + np.repeat(starts - run_start, lengths)
    vals = tables.values[idx] * np.repeat(deltas, lengths)
    if use_add_at:
        np.add.at(dot, tables.docs[idx], vals)
    else:
        dot += np.bincount(tables.docs[idx], weights=vals, minlength=tables.n_docs)


def _large_update_variants(tables: ScoringTables, n_calls: int) -> None:
    rng = np.random.default_rng(4)
    non_stop = np.flatnonzero(~tables.stop)
    for n_changed in (4, 16, 64, 180):
        words = rng.choice(non_stop, size=n_changed, replace=False).astype(np.intp)
        deltas = np.ones(n_changed, dtype=np.int64)
        sc = IncrementalScorer(tables, resync_every=None)
        dot = np.zeros(tables.n_docs)

        def loop() -> None:
            for _ in range(n_calls):
                sc._apply_many(words, deltas)
                sc._apply_many(words, -deltas)

        def bulk(use_add_at: bool) -> None:
            for _ in range(n_calls):
                _gather(tables, words, deltas, dot, use_add_at)
                _gather(tables, words, -deltas, dot, use_add_at)

        row = [_best_of(fn) / (2 * n_calls) * 1e6 for fn in (loop, lambda: bulk(False), lambda: bulk(True))]
        print(f"  {n_changed:4d} changed words: per-word loop {row[0]:7.1f} us   "
              f"gather+bincount {row[1]:7.1f} us   gather+add.at {row[2]:7.1f} us")


def _batch_vs_loop(tables: ScoringTables, n_streams: int, n_frames: int) -> tuple[float, float]:
    """One frame of every stream (one word in, one out): per scorer, or one scatter for all.

    The batch side only updates a (n_streams, n_docs) dot matrix; counts, sq_norm and
    the ring buffers would come on top, so it is a lower bound of a real BatchScorer.
    """
    rng = np.random.default_rng(5)
    enter = rng.integers(0, tables.n_words, size=(n_frames, n_streams))
    leave = rng.integers(0, tables.n_words, size=(n_frames, n_streams))
    scorers = [IncrementalScorer(tables, resync_every=None) for _ in range(n_streams)]
    enter_l, leave_l = enter.tolist(), leave.tolist()

    def loop() -> None:
        for e_row, l_row in zip(enter_l, leave_l):
            for s, e, l in zip(scorers, e_row, l_row):
                s.shift([e], [l])

    dots = np.zeros((n_streams, tables.n_docs))
    flat = dots.reshape(-1)
    lengths_all = np.diff(tables.indptr)
    row_off = np.arange(n_streams) * tables.n_docs

    def batch() -> None:
        # Flat ids are unique within one direction (one word per stream), so a
        # fancy-index += is an exact scatter.
        for e_row, l_row in zip(enter, leave):
            for words, sign in ((e_row, 1.0), (l_row, -1.0)):
                starts = tables.indptr[words]
                lengths = lengths_all[words]
                run_start = np.cumsum(lengths) - lengths
                idx = np.arange(int(lengths.sum())) + np.repeat(starts - run_start, lengths)
                target = tables.docs[idx] + np.repeat(row_off, lengths)
                if sign > 0:
                    flat[target] += tables.values[idx]
                else:
                    flat[target] -= tables.values[idx]

    per = n_frames * n_streams
    return _best_of(loop) / per * 1e6, _best_of(batch) / per * 1e6


def _resync_us(tables: ScoringTables) -> float:
    scorer = IncrementalScorer(tables)
    scorer.update(np.arange(120) % tables.n_words, [])
    return _best_of(lambda: [scorer.resync() for _ in range(50)]) / 50 * 1e6


def _drift(tables: ScoringTables, n_words: int) -> tuple[float, float]:
    """Largest |incremental - recomputed| dot after n_words updates, without and with resync."""
    rng = np.random.default_rng(6)
    words = rng.integers(0, tables.n_words, size=n_words)
    out = []
    for resync_every in (None, scoring.RESYNC_EVERY):
        ws = WindowScorer(tables, 120, 10, resync_every=resync_every)
        for w in words.reshape(-1, 1):
            ws.push(w)
        before = ws.scorer.dot.copy()
        ws.scorer.resync()
        out.append(float(np.max(np.abs(before - ws.scorer.dot))))
    return out[0], out[1]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=2000, help="frames per stream to time")
    parser.add_argument("--drift-words", type=int, default=100_000, help="words for the drift figure (0: skip)")
    args = parser.parse_args(argv)
    tables = make_tables()
    print(f"index: {tables.n_words} words ({int(tables.stop.sum())} stop), {tables.n_docs} docs, "
          f"{tables.n_clips} clips, {tables.docs.size} postings "
          f"({tables.docs.size / max(1, int((~tables.stop).sum())):.0f} per non-stop word); best of 3 runs")
    hop = 10
    for n_streams in (1, 16):
        us = _per_word_us(tables, n_streams, args.frames, window_frames=120)
        print(f"{n_streams:2d} stream(s): WindowScorer.push of one frame (1 word in + 1 out) {us:6.2f} us/word")
        tops = _top_us(tables, n_streams, n_calls=200)
        for name, value in tops.items():
            print(f"{n_streams:2d} stream(s): {name:12s} {value:7.1f} us/call")
        per_frame = us + tops["top"] / hop
        print(f"{n_streams:2d} stream(s): push + top every {hop} frames = {per_frame:.2f} us/frame "
              f"-> {1e6 / per_frame:,.0f} frames/s on one core")
        soft_us = _per_frame_soft_us(tables, n_streams, args.frames, window_frames=120, m=3)
        print(f"{n_streams:2d} stream(s): WindowScorer.push of one soft frame (3 words in + 3 out) "
              f"{soft_us:6.2f} us/frame ({soft_us / us:.1f}x hard)")
    print("per-clip maximum over 3000 docs:")
    for name, value in _clip_max_variants(tables, n_calls=1000).items():
        print(f"  {name:28s} {value:7.1f} us")
    print("large updates (one call, each changed word +1 then -1):")
    _large_update_variants(tables, n_calls=100)
    print("cross-stream batching, one word in + one out per stream and frame:")
    for n_streams in (16, 64):
        loop_us, batch_us = _batch_vs_loop(tables, n_streams, args.frames * 8 // n_streams)
        print(f"  {n_streams:2d} streams: per-scorer loop {loop_us:6.2f} us/stream-frame   "
              f"batch scatter (dot only) {batch_us:6.2f} us/stream-frame")
    print(f"resync from counts: {_resync_us(tables):.0f} us "
          f"(every {scoring.RESYNC_EVERY:,} words: {_resync_us(tables) / scoring.RESYNC_EVERY:.3f} us/word)")
    if args.drift_words:
        no_resync, resync = _drift(tables, args.drift_words)
        print(f"drift of dot after {args.drift_words:,} words: no resync {no_resync:.2e}, "
              f"resync every {scoring.RESYNC_EVERY:,} {resync:.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
