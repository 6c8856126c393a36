"""House rule read from the source: no module reaches into another module's private names.

The rule and its counting live in tests/bench/house_counts.py (which also prints the long
modules and functions a reviewer asks about); this test fails on the first private use.
"""

from __future__ import annotations

import ast
import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _house_counts():
    spec = importlib.util.spec_from_file_location("house_counts", ROOT / "tests" / "bench" / "house_counts.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_no_module_uses_another_modules_private_names():
    counts = _house_counts()
    uses = []
    for package in counts.PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            found, _, _ = counts.module_report(path)
            uses += [f"{path.relative_to(ROOT).as_posix()}: {use}" for use in found]
    assert uses == [], "private names used across modules (make them public or move them):\n" + "\n".join(uses)


def test_the_rule_sees_both_kinds_of_private_use(tmp_path):
    source = (
        "from motionwords.daemon.engine.index import _hidden\n"
        "class A:\n"
        "    def __init__(self):\n"
        "        self._mine = 1\n"
        "    def own(self, other):\n"
        "        return self._mine, other._mine\n"
        "def f(table):\n"
        "    return table._advance()\n"
    )
    path = tmp_path / "sample.py"
    path.write_text(source)
    ast.parse(source)
    uses, _, _ = _house_counts().module_report(path)
    # the import and table._advance count; self._mine and other._mine (A defines _mine) do not
    assert len(uses) == 2
    assert any("import _hidden" in u for u in uses) and any("._advance" in u for u in uses)
