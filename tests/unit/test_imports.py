"""Import rules: each module is imported alone in a fresh interpreter and must not pull in
what its layer forbids (protocol never loads the daemon; the engine never loads sockets or
threads; protocol-only clients never load the daemon)."""

from __future__ import annotations

import importlib.util
import json
import pkgutil
import subprocess
import sys

import pytest

ENGINE = [
    "features",
    "stream_features",
    "resample",
    "vocabulary",
    "vocabularies",
    "vocabulary_fit",
    "index",
    "documents",
    "scoring",
    "scoring_tables",
    "window",
    "matching",
    "store",
    "dtw",
    "rerank",
    "poses",
    "index_checks",
    "assign",
    "assign_runs",
    "kmeans",
    "index_postings",
    "index_manifest",
    "index_ranking",
    "index_scoring",
    "index_topk",
    "order",
    "order_dtw",
    "order_live",
    "order_store",
    "root_smoothing",
    "live_top",
]
PROTOCOL = ["errors", "messages", "wire", "osc", "bvh", "kinematics", "rigs", "limits", "vmc", "safe_files", "fields",
            "endpoints", "names", "bvh_hierarchy", "control_messages", "wire_maps", "osc_codec", "vmc_humanoid",
            "bvh_frames", "frame_message", "osc_layout", "wire_results"]

# `threading` itself is not listed: the stdlib's logging imports it.
NO_SOCKETS = ["zmq", "socket", "multiprocessing", "concurrent.futures", "sklearn", "motionwords.daemon.service"]
NO_DAEMON = ["motionwords.daemon", "motionwords.clients"]


def _submodules(package: str) -> set[str]:
    spec = importlib.util.find_spec(package)
    assert spec is not None and spec.submodule_search_locations is not None, package
    return {info.name for info in pkgutil.iter_modules(spec.submodule_search_locations)}


def test_the_lists_name_every_engine_and_protocol_module():
    # A new module is guarded from its first commit: add it to ENGINE or PROTOCOL.
    assert _submodules("motionwords.daemon.engine") == set(ENGINE)
    assert _submodules("motionwords.protocol") == set(PROTOCOL)


def _loaded_after_import(module: str) -> set[str]:
    code = f"import sys, json; import {module}; print(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return set(json.loads(out.stdout))


@pytest.mark.parametrize("name", ENGINE)
def test_engine_modules_open_no_sockets(name):
    loaded = _loaded_after_import(f"motionwords.daemon.engine.{name}")
    assert not loaded & set(NO_SOCKETS), sorted(loaded & set(NO_SOCKETS))


@pytest.mark.parametrize("name", PROTOCOL)
def test_protocol_never_imports_daemon_or_clients(name):
    loaded = _loaded_after_import(f"motionwords.protocol.{name}")
    assert not loaded & set(NO_DAEMON), sorted(loaded & set(NO_DAEMON))


@pytest.mark.parametrize("name", ["replay", "schedule", "monitor", "control", "curve"])
def test_wire_clients_use_protocol_only(name):
    loaded = _loaded_after_import(f"motionwords.clients.{name}")
    assert "motionwords.daemon" not in loaded


def test_view_bridge_uses_protocol_only_and_the_view_never_imports_the_service():
    for name in ("view_bridge", "tag_report"):
        assert "motionwords.daemon" not in _loaded_after_import(f"motionwords.clients.{name}")
    loaded = _loaded_after_import("motionwords.clients.view")
    assert "motionwords.daemon.service" not in loaded and "motionwords.daemon.engine.store" not in loaded


def test_tagger_never_imports_the_service():
    loaded = _loaded_after_import("motionwords.clients.tagger")
    assert "motionwords.daemon.service" not in loaded


@pytest.mark.parametrize("name", ["streams", "stream_table", "live_rules", "loaded_index", "live_batch",
                                  "live_ranking", "live_skeletons"])
def test_streams_open_no_sockets(name):
    loaded = _loaded_after_import(f"motionwords.daemon.{name}")
    assert not loaded & set(NO_SOCKETS), sorted(loaded & set(NO_SOCKETS))
