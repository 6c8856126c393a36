"""Counts a reviewer asks for: private names reached across modules, long modules, long functions.

A *private cross-module use* is ``from m import _name`` or ``obj._name`` where ``obj`` is not
``self``/``cls`` and no class or function of the using module defines ``_name`` itself (so a
class touching another instance of itself is not counted). Usage::

    python tests/bench/house_counts.py [--list]
"""

from __future__ import annotations

import argparse
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("protocol", "daemon", "clients")


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def module_report(path: Path) -> tuple[list[str], list[tuple[str, int]], int]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    own: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            own.add(node.name)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
            own.add(node.attr)
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            own.add(node.target.id)
        elif isinstance(node, ast.Assign):
            own.update(t.id for t in node.targets if isinstance(t, ast.Name))
    uses: list[str] = []
    long_fns: list[tuple[str, int]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("motionwords"):
            uses += [f"{path.name}:{node.lineno} from {node.module} import {a.name}"
                     for a in node.names if _private(a.name)]
        elif isinstance(node, ast.Attribute) and _private(node.attr) and node.attr not in own:
            base = node.value
            if not (isinstance(base, ast.Name) and base.id in ("self", "cls")):
                uses.append(f"{path.name}:{node.lineno} .{node.attr}")
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            n = (node.end_lineno or node.lineno) - node.lineno + 1
            if n > 60:
                long_fns.append((node.name, n))
    return uses, long_fns, len(path.read_text(encoding="utf-8").splitlines())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--list", action="store_true", help="list every hit")
    args = parser.parse_args(argv)
    uses_all, fns_all, long_mods = [], [], []
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            uses, fns, n_lines = module_report(path)
            rel = path.relative_to(ROOT).as_posix()
            uses_all += [f"{rel}: {u}" for u in uses]
            fns_all += [f"{rel}: {name} {n}" for name, n in fns]
            if n_lines > 400:
                long_mods.append(f"{rel} {n_lines}")
    print(f"private cross-module uses: {len(uses_all)}")
    print(f"modules over 400 lines:    {len(long_mods)}")
    print(f"functions over 60 lines:   {len(fns_all)}")
    if args.list:
        for title, rows in (("uses", uses_all), ("modules", long_mods), ("functions", fns_all)):
            print(f"\n[{title}]")
            print("\n".join(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
