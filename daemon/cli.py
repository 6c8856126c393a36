"""The ``motionwords`` command: one entry point, one subcommand per job.

``build`` and ``query`` (offline engine), ``serve`` (the daemon) live here; ``eval``, ``replay``,
``monitor``, ``tag``, ``demo``, ``ctl``, ``proxy``, ``view`` and ``keys`` are mounted from their
modules, each of which exposes ``add_arguments(parser)``, ``run(args) -> int`` and
``main(argv) -> int``. Exit codes and the one-line errors are ``motionwords.clients.command``'s,
the same for every subcommand: 0 done, 1 the job failed, 2 a usage or configuration error.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from motionwords.clients.command import (
    EXIT_STATUS_HELP,
    command_description,
    configure_logging,
    parse_or_code,
    positive_int,
    run_job,
    set_log_level,
)
from motionwords.protocol.errors import IndexFormatError, MotionwordsError, UsageError

__all__ = ["main", "build_parser", "add_config_arguments", "load_cli_config", "require_index_dir"]

#: subcommand -> (module, one-line help); modules expose add_arguments(parser) and run(args).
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


AddParser = Callable[..., argparse.ArgumentParser]  # what ``add_subparsers()`` returns has this method


def add_config_arguments(parser: argparse.ArgumentParser, *, config_help: str | None = None,
                         set_help: str | None = None) -> None:
    """``--config FILE`` and repeated ``--set section.key=value`` overrides (``args.config``, ``args.overrides``)."""
    parser.add_argument("--config", metavar="FILE", help=config_help or "TOML configuration (see config/default.toml)")
    parser.add_argument("--set", dest="overrides", metavar="KEY=VALUE", action="append", default=[],
                        help=set_help or "override one setting, e.g. --set window.window_s=1.5 (repeatable)")


def require_index_dir(index: str) -> str:
    """``index`` if it is a folder; the one-line error of a mistyped index path otherwise (exit 1).

    What is inside is ``Engine.load``'s to check; this only turns the commonest mistake into a
    message that says what to do rather than which file inside could not be read.
    """
    if not Path(index).is_dir():
        what = "is not a folder" if Path(index).exists() else "does not exist"
        raise IndexFormatError(f"no index there: the path {what} (build one with `motionwords build "
                               f"LIBRARY -o {index}`)", path=index)
    return index


def load_cli_config(args: argparse.Namespace):
    """The configuration named by ``--config`` with ``--set`` overrides applied."""
    from motionwords.daemon.config import load_config, parse_overrides

    return load_config(args.config, parse_overrides(args.overrides))


# --------------------------------------------------------------------------- build

def _add_build(add_parser: AddParser) -> None:
    p = add_parser("build", help="build an index directory from BVH files or folders",
                       description="Parse BVH files (in parallel, cached), compute relational features, "
                       "fit the motion-word vocabulary and the TF-IDF index, and save it.")
    p.add_argument("library", nargs="+", metavar="LIBRARY_DIR_OR_FILES")
    p.add_argument("-o", "--output", required=True, metavar="INDEX", help="index directory to write")
    p.add_argument("--labels", metavar="CSV", help="labels CSV (file,label,...): metadata only, never ranking")
    p.add_argument("--no-cache", action="store_true",
                   help="parse every file and fit the vocabularies, index and order re-ranker again (no build cache)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    from motionwords.daemon.cluster import add_scheduler_argument

    add_scheduler_argument(p)
    add_config_arguments(p, set_help="override one setting, e.g. --set build.n_words=128 (repeatable)")
    p.set_defaults(func=_cmd_build)


def _cmd_build(args: argparse.Namespace) -> int:
    from motionwords.daemon.build import build_index

    config = load_cli_config(args)
    labels = args.labels
    if labels is None and len(args.library) == 1 and (Path(args.library[0]) / "labels.csv").is_file():
        labels = str(Path(args.library[0]) / "labels.csv")
    summary = build_index(args.library, args.output, config.build, labels_csv=labels,
                          progress=None if args.quiet else sys.stderr, use_cache=not args.no_cache,
                          scheduler=args.scheduler, rerank=config.rerank)
    print(summary.report(), file=sys.stderr)
    print(f"index written to {args.output}", file=sys.stderr)
    return 0


# --------------------------------------------------------------------------- query

def _add_query(add_parser: AddParser) -> None:
    p = add_parser("query", help="rank library clips against query BVH files",
                       description="Print one JSON line per query file: its ranked library matches.")
    p.add_argument("index", metavar="INDEX", help="index directory (from `motionwords build`)")
    p.add_argument("files", nargs="+", metavar="FILE", help="query BVH files")
    p.add_argument("--top", type=positive_int, default=10, metavar="K", help="results per query (default 10)")
    p.add_argument("--exclude-self", action="store_true",
                   help="leave out library clips with the query file's content (leave-one-out)")
    p.set_defaults(func=_cmd_query)


def _cmd_query(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from motionwords.daemon.build import load_clips, word_counts
    from motionwords.daemon.loaded_index import Engine

    engine = Engine.load(require_index_dir(args.index))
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
        order = engine.order  # the index's order re-ranker (order.npz), if the build wrote one
        n_hits = args.top if order is None else max(args.top, order.n_candidates)
        hits = engine.index.hits_from_counts(counts, n_hits, exclude)
        if order is not None:
            perm = order.order(clip.features, [h.clip for h in hits], [h.score for h in hits])
            hits = [hits[i] for i in perm.tolist()][: args.top]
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

def _add_serve(add_parser: AddParser) -> None:
    p = add_parser("serve", help="run the live recognition daemon",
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
        raise UsageError("serve needs --index INDEX (build one with `motionwords build`)")
    from motionwords.daemon.service import run_forever

    set_log_level(args.verbose, config.service.log_level)
    return run_forever(config, require_index_dir(args.index))


# --------------------------------------------------------------------------- main

def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="motionwords", description="Live motion recognition with motion words.",
                                     epilog=EXIT_STATUS_HELP)
    parser.add_argument("--version", action="version", version=f"motionwords {_version()}")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    add_parser = functools.partial(sub.add_parser, epilog=EXIT_STATUS_HELP)  # the rule on every `-h`
    _add_build(add_parser)
    _add_query(add_parser)
    _add_serve(add_parser)
    for name, (module_name, help_text) in CLIENT_COMMANDS.items():
        module = importlib.import_module(module_name)
        p = add_parser(name, help=help_text, description=command_description(name, module.__doc__ or help_text))
        module.add_arguments(p)
        p.set_defaults(func=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run one ``motionwords`` subcommand; the exit code (see ``motionwords.clients.command``)."""
    args = parse_or_code(build_parser(), None if argv is None else list(argv))
    if isinstance(args, int):
        return args
    configure_logging(args.verbose)
    return run_job(f"motionwords {args.command}", args.func, args)


if __name__ == "__main__":
    sys.exit(main())
