"""Import rules read from the source: every ``import`` statement anywhere in a module.

tests/unit/test_imports.py imports each module in a fresh interpreter and looks at
``sys.modules``; that cannot see an import inside a function until the function runs
(a ``def f(): import zmq`` in the engine passes it). Here each module's source is
parsed with :mod:`ast` and every Import/ImportFrom node, at any depth, is checked, as
are ``importlib.import_module("...")`` / ``__import__("...")`` calls with a literal name.
"""

from __future__ import annotations

import ast
import importlib.util
import pkgutil
from pathlib import Path

import pytest

# What a layer may never import, at module level or inside a function.
SOCKETS_AND_THREADS = ("zmq", "socket", "threading", "multiprocessing", "concurrent.futures", "asyncio",
                       "selectors", "motionwords.daemon.service", "motionwords.clients")
DAEMON_AND_CLIENTS = ("motionwords.daemon", "motionwords.clients")
DAEMON = ("motionwords.daemon",)
# The clients that talk to the daemon over the wire only (protocol, never the daemon's code).
WIRE_CLIENTS = ("replay", "schedule", "monitor", "control", "curve", "view_bridge", "tag_report")


def imported_names(source: str, module: str, is_package: bool = False) -> set[str]:
    """Every module name ``source`` imports anywhere, absolute (relative imports resolved).

    ``from a.b import c`` yields ``a.b`` and ``a.b.c`` (``c`` may be a submodule).
    """
    package = module if is_package else module.rpartition(".")[0]
    names: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)] if node.level > 1 else base
                parent = ".".join(base + ([node.module] if node.module else []))
            else:
                parent = node.module or ""
            names.add(parent)
            names.update(f"{parent}.{alias.name}" for alias in node.names if alias.name != "*")
        elif (isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant)
              and isinstance(node.args[0].value, str)
              and (isinstance(node.func, ast.Attribute) and node.func.attr == "import_module"
                   or isinstance(node.func, ast.Name) and node.func.id in ("__import__", "import_module"))):
            names.add(node.args[0].value)
    return names


def forbidden(names: set[str], rules: tuple[str, ...]) -> list[str]:
    """The names that are one of ``rules`` or inside one (``zmq.asyncio`` is inside ``zmq``)."""
    return sorted(n for n in names if any(n == r or n.startswith(r + ".") for r in rules))


def _modules(package: str) -> list[str]:
    spec = importlib.util.find_spec(package)
    assert spec is not None and spec.submodule_search_locations is not None, package
    return [package] + [info.name for info in pkgutil.walk_packages(spec.submodule_search_locations, package + ".")]


def _violations(module: str, rules: tuple[str, ...]) -> list[str]:
    spec = importlib.util.find_spec(module)
    assert spec is not None and spec.origin is not None, module
    source = Path(spec.origin).read_text(encoding="utf-8")
    return forbidden(imported_names(source, module, spec.submodule_search_locations is not None), rules)


PROTOCOL = _modules("motionwords.protocol")
ENGINE = _modules("motionwords.daemon.engine")


# -- the checker itself ----------------------------------------------------------------

def test_a_function_level_import_is_seen():
    source = "import numpy as np\n\ndef f():\n    if True:\n        import zmq.asyncio\n    return np\n"
    assert forbidden(imported_names(source, "motionwords.daemon.engine.x"), SOCKETS_AND_THREADS) == ["zmq.asyncio"]


def test_from_imports_relative_imports_and_import_module_calls_are_seen():
    names = imported_names(
        "class A:\n    def m(self):\n        from motionwords.daemon import service\n"
        "def g():\n    from ..daemon.engine import index\n"
        "def h():\n    import importlib\n    return importlib.import_module('socket')\n"
        "def k():\n    from threading import Event\n",
        "motionwords.protocol.wire")
    assert {"motionwords.daemon", "motionwords.daemon.service", "motionwords.daemon.engine.index",
            "socket", "threading", "threading.Event"} <= names
    assert forbidden(names, DAEMON_AND_CLIENTS) == ["motionwords.daemon", "motionwords.daemon.engine",
                                                    "motionwords.daemon.engine.index", "motionwords.daemon.service"]
    assert forbidden(names, SOCKETS_AND_THREADS) == ["motionwords.daemon.service", "socket", "threading",
                                                     "threading.Event"]


def test_allowed_imports_pass_and_prefixes_are_whole_names():
    names = imported_names("import socketserver_like\nfrom motionwords.protocol import wire\n"
                           "def f():\n    from sklearn.cluster import KMeans\n", "motionwords.daemon.engine.x")
    assert forbidden(names, SOCKETS_AND_THREADS) == []  # 'socketserver_like' is not 'socket'


def test_every_module_of_each_layer_is_scanned():
    assert "motionwords.protocol.wire" in PROTOCOL and "motionwords.daemon.engine.store" in ENGINE
    assert len(ENGINE) >= 10


# -- the tree --------------------------------------------------------------------------

@pytest.mark.parametrize("module", PROTOCOL)
def test_protocol_never_imports_daemon_or_clients_anywhere(module):
    assert _violations(module, DAEMON_AND_CLIENTS) == []


@pytest.mark.parametrize("module", [*ENGINE, "motionwords.daemon.streams", "motionwords.daemon.stream_table",
                                    "motionwords.daemon.live_rules"])
def test_engine_never_imports_sockets_or_threads_anywhere(module):
    assert _violations(module, SOCKETS_AND_THREADS) == []


@pytest.mark.parametrize("name", WIRE_CLIENTS)
def test_wire_clients_use_protocol_only_anywhere(name):
    assert _violations(f"motionwords.clients.{name}", DAEMON) == []


@pytest.mark.parametrize("name", ["tagger", "view"])
def test_tagger_and_view_never_import_the_service_anywhere(name):
    assert _violations(f"motionwords.clients.{name}", ("motionwords.daemon.service",)) == []
