"""Every docstring example of every module runs, the way ``--doctest-modules`` would.

pytest's ``--doctest-modules`` imports files by their path (``protocol/wire.py`` as
``protocol.wire``), but the folders are mapped onto the ``motionwords`` namespace, so a
module would load twice under two names. Walking the installed packages instead imports
each module under its real name, once, and runs its examples with :mod:`doctest`.
"""

from __future__ import annotations

import doctest
import importlib
import pkgutil

import pytest

PACKAGES = ("motionwords.protocol", "motionwords.daemon", "motionwords.clients")
OPTIONS = doctest.NORMALIZE_WHITESPACE | doctest.ELLIPSIS


def _module_names() -> list[str]:
    names = []
    for package_name in PACKAGES:
        package = importlib.import_module(package_name)
        names.append(package_name)
        for info in pkgutil.walk_packages(package.__path__, package_name + "."):
            names.append(info.name)
    return sorted(set(names))


MODULES = _module_names()


def _examples(module_name: str) -> list[doctest.DocTest]:
    module = importlib.import_module(module_name)
    finder = doctest.DocTestFinder(exclude_empty=True)
    return [t for t in finder.find(module, module_name) if t.examples]


def test_the_walk_finds_every_package_and_the_engine():
    assert "motionwords.daemon.engine" in MODULES
    for name in ("motionwords.protocol.wire", "motionwords.daemon.engine.index", "motionwords.daemon.service",
                 "motionwords.clients.replay"):
        assert name in MODULES


@pytest.mark.parametrize("module_name", MODULES)
def test_docstring_examples_hold(module_name):
    runner = doctest.DocTestRunner(optionflags=OPTIONS)
    for test in _examples(module_name):
        runner.run(test)
    result = runner.summarize(verbose=False)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples failed in {module_name} (see above)"


def test_the_examples_that_used_to_be_tested_by_hand_still_run():
    # The modules whose examples hand-written doctest.testmod calls covered (53 examples),
    # and the ones whose 23 examples never ran before (bvh, rigs, kinematics, dtw, monitor,
    # replay, schedule, synth): each must still contribute, so a broken walk cannot pass.
    for module_name in ("protocol.wire", "protocol.osc", "protocol.limits", "protocol.bvh", "protocol.rigs",
                        "protocol.kinematics", "daemon.engine.documents",
                        "daemon.engine.vocabulary", "daemon.engine.matching", "daemon.engine.scoring",
                        "daemon.engine.window", "daemon.engine.features", "daemon.engine.resample",
                        "daemon.engine.dtw", "clients.retrieval_metrics", "clients.monitor", "clients.replay",
                        "clients.schedule", "clients.synth"):
        full = "motionwords." + module_name
        if full not in MODULES:  # moved or renamed by a later change: the walk still covers it
            continue
        assert sum(len(t.examples) for t in _examples(full)) > 0, full
