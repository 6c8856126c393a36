"""The ``motionwords`` command: one entry point, one subcommand per job.

``build`` and ``query`` (offline engine), ``serve`` (the daemon) live here; ``eval``, ``replay``,
``monitor``, ``tag`` and ``demo`` are mounted from ``motionwords.clients``, each of which exposes
``add_arguments(parser)`` and ``main(args) -> int``. Errors the user can fix (bad file, bad config,
no daemon) print one clear line and exit 2; a write the disk refuses (full, read-only) prints one
line and exits 1; nothing here prints a traceback for them.
"""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

from motionwords.protocol.errors import MotionwordsError

__all__ = ["main", "build_parser"]

#: subcommand -> (module, one-line help); modules expose add_arguments(parser) and main(args).
CLIENT_COMMANDS = {
    "eval": ("motionwords.clients.evaluate", "leave-one-out retrieval evaluation (VSM, optional DTW baseline)"),
    "replay": ("motionwords.clients.replay", "stream BVH files to a daemon as live sources"),
    "monitor": ("motionwords.clients.monitor", "show a daemon's live rankings and match events"),
    "tag": ("motionwords.clients.tagger", "write a tag timeline of recordings (offline or via a daemon)"),
    "demo": ("motionwords.clients.demo", "the out-of-the-box demo: build, serve, replay, show matches"),
    "ctl": ("motionwords.clients.control", "send one control command to a running daemon"),
    "proxy": ("motionwords.clients.proxy", "merge several daemons' results into one endpoint (zmq XSUB/XPUB)"),
    "view": ("motionwords.clients.view", "the stage view: a browser page of performers and the clips they match"),
    "keys": ("motionwords.daemon.security", "make and list CURVE key pairs (server, clients)"),
}


def _version() -> str:
    from motionwords.daemon.engine.store import tool_version

    return tool_version()


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    """``--config FILE`` and repeated ``--set section.key=value`` overrides."""
    parser.add_argument("--config", metavar="FILE", help="TOML configuration (see config/default.toml)")
    parser.add_argument("--set", dest="overrides", metavar="KEY=VALUE", action="append", default=[],
                        help="override one setting, e.g. --set window.window_s=1.5 (repeatable)")


def load_cli_config(args: argparse.Namespace):
    """The configuration named by ``--config`` with ``--set`` overrides applied."""
    from motionwords.daemon.config import load_config, parse_overrides

    return load_config(args.config, parse_overrides(args.overrides))


# --------------------------------------------------------------------------- build

def _add_build(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("build", help="build an index directory from BVH files or folders",
                       description="Parse BVH files (in parallel, cached), compute relational features, "
                       "fit the motion-word vocabulary and the TF-IDF index, and save it.")
    p.add_argument("library", nargs="+", metavar="LIBRARY_DIR_OR_FILES")
    p.add_argument("-o", "--output", required=True, metavar="INDEX", help="index directory to write")
    p.add_argument("--labels", metavar="CSV", help="labels CSV (file,label,...): metadata only, never ranking")
    p.add_argument("--no-cache", action="store_true", help="parse every file again")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    from motionwords.daemon.cluster import add_scheduler_argument

    add_scheduler_argument(p)
    add_config_arguments(p)
    p.set_defaults(func=_cmd_build)


def _cmd_build(args: argparse.Namespace) -> int:
    from motionwords.daemon.build import build_index

    config = load_cli_config(args)
    labels = args.labels
    if labels is None and len(args.library) == 1 and (Path(args.library[0]) / "labels.csv").is_file():
        labels = str(Path(args.library[0]) / "labels.csv")
    summary = build_index(args.library, args.output, config.build, labels_csv=labels,
                          progress=None if args.quiet else sys.stderr, use_cache=not args.no_cache,
                          scheduler=args.scheduler)
    print(summary.report(), file=sys.stderr)
    print(f"index written to {args.output}", file=sys.stderr)
    return 0


# --------------------------------------------------------------------------- query

def _add_query(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("query", help="rank library clips against query BVH files",
                       description="Print one JSON line per query file: its ranked library matches.")
    p.add_argument("index", metavar="INDEX")
    p.add_argument("files", nargs="+", metavar="FILE")
    p.add_argument("--top", type=int, default=10, metavar="K", help="results per query (default 10)")
    p.add_argument("--exclude-self", action="store_true",
                   help="leave out library clips with the query file's content (leave-one-out)")
    p.set_defaults(func=_cmd_query)


def _cmd_query(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from motionwords.daemon.build import load_clips, word_counts
    from motionwords.daemon.streams import Engine

    if args.top < 1:
        raise MotionwordsError(f"--top must be >= 1, got {args.top}")
    engine = Engine.load(args.index)
    build = _build_config_from_manifest(engine.build_config)
    clips, failures = load_clips(args.files, replace(build, strict=False), progress=None)
    for failure in failures:
        print(json.dumps({"query": failure.file, "error": failure.error}))
    by_sha: dict[str, list[int]] = {}
    for i, c in enumerate(engine.clips):
        by_sha.setdefault(c.get("sha256", ""), []).append(i)
    for clip in clips:
        exclude = by_sha.get(clip.sha256) if args.exclude_self else None
        counts = word_counts(engine.vocabulary, clip.features, build)
        hits = engine.index.hits_from_scores(engine.index.score_counts(counts), args.top, exclude)
        results = [{
            "clip": engine.clip_names[h.clip], "label": engine.clip_labels[h.clip],
            "score": round(float(h.score), 6), "start_s": round(float(h.start_s), 3),
            "end_s": round(float(h.end_s), 3),
        } for h in hits]
        print(json.dumps({"query": clip.file, "results": results}))
    return 1 if failures and not clips else 0


def _build_config_from_manifest(section: dict):
    """The build settings an index was made with (so queries get the same features)."""
    from motionwords.daemon.config import build_config_from_index

    try:
        return build_config_from_index(section)
    except MotionwordsError as exc:
        raise MotionwordsError(f"the index's build settings are not valid here: {exc}") from exc


# --------------------------------------------------------------------------- serve

def _add_serve(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("serve", help="run the live recognition daemon",
                       description="Hold an index, take skeleton frames over ZeroMQ and OSC, publish "
                       "rankings and match events. Stops cleanly on SIGTERM/SIGINT; SIGHUP reloads the index.")
    p.add_argument("--index", metavar="INDEX", help="index directory (required unless --print-config)")
    p.add_argument("--print-config", action="store_true", help="print the effective configuration and exit")
    add_config_arguments(p)
    p.set_defaults(func=_cmd_serve)


def _cmd_serve(args: argparse.Namespace) -> int:
    from motionwords.daemon.config import config_to_toml

    config = load_cli_config(args)
    if args.print_config:
        sys.stdout.write(config_to_toml(config))
        return 0
    if not args.index:
        raise MotionwordsError("serve needs --index INDEX (build one with `motionwords build`)")
    from motionwords.daemon.service import run_forever

    return run_forever(config, args.index)


# --------------------------------------------------------------------------- main

def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="motionwords", description="Live motion recognition with motion words.")
    parser.add_argument("--version", action="version", version=f"motionwords {_version()}")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    _add_build(sub)
    _add_query(sub)
    _add_serve(sub)
    for name, (module_name, help_text) in CLIENT_COMMANDS.items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=help_text, description=(module.__doc__ or help_text).strip().split("\n\n")[0])
        module.add_arguments(p)
        p.set_defaults(func=module.main)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except MotionwordsError as exc:
        print(f"motionwords {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except FileNotFoundError as exc:
        print(f"motionwords {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # the disk refused a write (full, read-only): a runtime failure
        where = f" ({exc.filename})" if exc.filename else ""
        print(f"motionwords {args.command}: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
