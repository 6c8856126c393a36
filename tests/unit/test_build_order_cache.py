"""The build's order re-ranker cache (``daemon/build_order_cache.py``): a hit writes the bytes of a fit.

A rebuild of the same clips with the same ``[rerank]`` copies ``order.npz`` from the build
cache without fitting; another setting fits again; a damaged entry is refused, deleted and
fitted again; without the cache (``--no-cache``) it is always fitted.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path
from typing import Any

import pytest

from motionwords.clients import synth
from motionwords.daemon import build, vocabulary_cache
from motionwords.daemon.config import BuildConfig, load_config
from motionwords.daemon.engine.order import OrderReranker, RerankParams
from motionwords.daemon.engine.order_store import ORDER_FILE, load_order

SMALL = {"build.n_words": 8, "build.limb_words": 8, "build.root_words": 4, "build.n_jobs": 1}
ORDER = RerankParams(method="order")


@pytest.fixture(scope="module")
def lib(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("lib")
    synth.write_library(out, [synth.ClipSpec(a, duration_s=2.0, seed=i) for i, a in enumerate(("walk", "wave"))])
    return out


def _config(cache: Path, **more: Any) -> BuildConfig:
    return load_config(None, {**SMALL, "build.cache_dir": str(cache), **more}).build


def _order(lib: Path, out: Path, config: BuildConfig, rerank: RerankParams = ORDER, **kw: Any) -> bytes:
    build.build_index([lib], out, config, progress=None, rerank=rerank, **kw)
    return (out / ORDER_FILE).read_bytes()


def _no_fit(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(self: OrderReranker, clips: Any) -> OrderReranker:
        raise AssertionError("fitted although the cache holds it")

    monkeypatch.setattr(OrderReranker, "fit", refuse)


def test_a_hit_copies_the_bytes_of_a_fit_and_loads(lib: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    config = _config(tmp_path / "cache")
    fitted = _order(lib, tmp_path / "a", config)
    uncached = _order(lib, tmp_path / "u", config, use_cache=False)
    assert uncached == fitted
    with monkeypatch.context() as m:
        _no_fit(m)
        assert _order(lib, tmp_path / "b", config) == fitted
        with pytest.raises(AssertionError, match="fitted although"):
            _order(lib, tmp_path / "c", config, use_cache=False)
    loaded = load_order(tmp_path / "b", 2, config.rate_hz)
    assert loaded is not None and loaded.params == ORDER


def test_another_setting_fits_again(lib: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    config = _config(tmp_path / "cache")
    _order(lib, tmp_path / "a", config)
    other = dataclasses.replace(ORDER, dims=4)
    fitted = _order(lib, tmp_path / "b", config, rerank=other)
    with monkeypatch.context() as m:
        _no_fit(m)
        assert _order(lib, tmp_path / "c", config, rerank=other) == fitted
        with pytest.raises(AssertionError, match="fitted although"):  # other index, other key
            _order(lib, tmp_path / "d", _config(tmp_path / "cache", **{"build.n_words": 9}), rerank=other)


def test_a_damaged_entry_is_refused_and_fitted_again(lib: Path, tmp_path: Path,
                                                    caplog: pytest.LogCaptureFixture) -> None:
    cache = tmp_path / "cache"
    fitted = _order(lib, tmp_path / "a", _config(cache))
    (entry,) = (cache / vocabulary_cache.FOLDER).glob("*.order.npz")
    data = bytearray(entry.read_bytes())
    data[len(data) // 2] ^= 1
    entry.write_bytes(bytes(data))
    with caplog.at_level(logging.WARNING):
        assert _order(lib, tmp_path / "b", _config(cache)) == fitted
    assert "order cache: entry" in caplog.text
    (again,) = (cache / vocabulary_cache.FOLDER).glob("*.order.npz")  # stored afresh
    assert again.read_bytes() == fitted
