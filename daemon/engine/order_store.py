"""The order re-ranker's file beside an index: ``order.npz`` (no pickle), tied to the index it was made for.

The live daemon has no clip features, only the index; ``motionwords build`` with
``[rerank] method = "order"`` writes the reduced library sequences of
:class:`~motionwords.daemon.engine.order.OrderReranker` here, and ``Engine.load`` reads them.
"""

from __future__ import annotations

import io
import json
import os
import tempfile
import zipfile
from dataclasses import asdict
from pathlib import Path

import numpy as np

from motionwords.daemon.engine.index_manifest import MANIFEST_FILE
from motionwords.daemon.engine.order import COLUMN_SETS, OrderReranker, RerankParams
from motionwords.protocol.errors import IndexFormatError
from motionwords.protocol.safe_files import read_regular

__all__ = ["ORDER_FILE", "save_order", "load_order"]

#: The re-ranker's file in an index directory, and its largest size read.
ORDER_FILE = "order.npz"
_MAX_ORDER_BYTES = 1 << 30


def save_order(directory: str | os.PathLike[str], reranker: OrderReranker) -> Path:
    """Write a fitted re-ranker as ``directory/order.npz`` (atomically; no pickle).

    The live daemon has no clip features, only the index: this file carries the reduced
    library sequences beside it (``build``'s job when ``rerank.method = "order"``). Write the
    index first: the file records the index's ``arrays_sha256`` and is refused with any other.
    """
    d = reranker.axes_.shape[1]
    arrays = {"index_sha256": np.frombuffer(_index_sha256(Path(directory)).encode(), dtype=np.uint8),
              "params": np.frombuffer(json.dumps(asdict(reranker.params)).encode(), dtype=np.uint8),
              "step": np.array([reranker.step]), "shift": reranker.shift_, "scale": reranker.scale_,
              "axes": reranker.axes_, "lengths": reranker.lengths_.astype(np.int64),
              "frames": np.concatenate([s.reshape(-1, d) for s in reranker.clip_sequences])}
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    target = Path(directory) / ORDER_FILE
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=".order-", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(buffer.getvalue())
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return target


def load_order(directory: str | os.PathLike[str], n_clips: int, rate_hz: float) -> OrderReranker | None:
    """The re-ranker :func:`save_order` wrote for an index of ``n_clips`` clips (None: no file).

    Raises
    ------
    IndexFormatError
        A file that is not such an npz, or whose arrays disagree (shapes, clip count, finite).
    """
    path = Path(directory) / ORDER_FILE
    if not path.exists():
        return None

    def fail(message: str) -> IndexFormatError:
        return IndexFormatError(f"{ORDER_FILE}: {message}", path=str(path))

    try:
        data = read_regular(path, _MAX_ORDER_BYTES)
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            # Inflated sizes are declared before anything is inflated (zipfile reads no more
            # than the declared size): a small deflated member cannot expand past the cap.
            inflated = sum(info.file_size for info in zf.infolist())
        if inflated > _MAX_ORDER_BYTES:
            raise ValueError(f"its arrays inflate to {inflated} bytes; the limit is {_MAX_ORDER_BYTES}")
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in ("index_sha256", "params", "step", "shift", "scale", "axes", "lengths",
                                          "frames")}
        params = RerankParams(**json.loads(arrays["params"].tobytes().decode()))
        written_for = arrays["index_sha256"].tobytes().decode()
        if arrays["step"].size != 1:
            raise ValueError(f"step must hold one value, got {arrays['step'].size}")
    except (OSError, ValueError, KeyError, TypeError, UnicodeDecodeError, zipfile.BadZipFile) as exc:
        raise fail(f"unreadable ({exc})") from exc
    try:
        index_sha = _index_sha256(Path(directory))
    except ValueError as exc:
        raise fail(str(exc)) from exc
    if written_for != index_sha:
        raise fail("was written for another index (arrays_sha256 differs): rebuild with rerank.method = \"order\"")
    shift, scale, axes = (arrays[k].astype(np.float64) for k in ("shift", "scale", "axes"))
    lengths, frames = arrays["lengths"], arrays["frames"].astype(np.float64)
    width = COLUMN_SETS[params.columns]
    n_cols = 41 if width is None else len(width)
    if shift.shape != (n_cols,) or scale.shape != (n_cols,) or axes.ndim != 2 or axes.shape[0] != n_cols:
        raise fail(f"scaling and axes must be ({n_cols},) and ({n_cols}, d)")
    if lengths.shape != (n_clips,) or lengths.dtype.kind not in "iu" or (lengths < 1).any() \
            or frames.shape != (int(lengths.sum()), axes.shape[1]):
        raise fail(f"must hold {n_clips} clips of at least one frame, {axes.shape[1]} values each")
    if not all(np.isfinite(a).all() for a in (shift, scale, axes, frames)) or (scale <= 0).any():
        raise fail("holds non-finite values or a scale <= 0")
    reranker = OrderReranker(params, rate_hz)
    if reranker.step != int(arrays["step"].reshape(-1)[0]):
        raise fail(f"was written for another rate (step {int(arrays['step'].reshape(-1)[0])}, here {reranker.step})")
    reranker.shift_, reranker.scale_, reranker.axes_ = shift, scale, axes
    reranker.set_sequences(np.split(frames, np.cumsum(lengths)[:-1]))
    return reranker


def _index_sha256(directory: Path) -> str:
    """The ``arrays_sha256`` the index manifest in ``directory`` records."""
    try:
        manifest = json.loads(read_regular(directory / MANIFEST_FILE, _MAX_ORDER_BYTES))
        return str(manifest["arrays_sha256"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"no readable index manifest in {directory} ({exc})") from exc
