"""What an index directory must satisfy before anything in it is trusted: sizes, arrays, records.

An index may come from a stranger, so :func:`~motionwords.daemon.engine.store.load_index`
runs these checks, cheapest first, and refuses with :class:`IndexFormatError` naming the file:

1. **Files** (``protocol.safe_files``): ``manifest.json`` and ``arrays.npz`` must be regular
   files (symbolic links are followed to one); a FIFO, a device such as ``/dev/zero``, a
   socket or a directory is refused without blocking. ``manifest.json`` is at most
   :data:`MAX_MANIFEST_BYTES`.
2. **Declared sizes** (:func:`declared_nbytes`): the manifest's ``arrays`` records give each
   array's shape and dtype; their total in bytes is at most :data:`MAX_ARRAYS_BYTES`, and
   ``arrays.npz`` may be no larger than that total plus :data:`NPZ_OVERHEAD_BYTES` per
   array. Both are checked before a byte of ``arrays.npz`` is read.
3. **The archive** (:func:`read_npz`): member names must be exactly ``<array>.npy`` (no
   paths: nothing is ever extracted to disk, and a name such as ``../x.npy`` is simply an
   unexpected member); each member's uncompressed size from the zip directory is at most
   its declared array size plus :data:`NPY_HEADER_BYTES`, so a zip bomb is refused before
   it is inflated; and each member's ``.npy`` header (shape, dtype, read with a bounded
   header size) must equal the manifest's record before ``numpy`` allocates anything.
   ``allow_pickle=False`` throughout.
4. **Contents**: posting and span invariants (:func:`check_scoring`, :func:`check_spans`)
   and the clip records (:func:`check_clips`) with the wire's own rules, so that nothing an
   index carries can later be refused at publish time: clip ids non-empty, printable,
   unique, at most :data:`MAX_CLIP_NAME_LEN` characters (``Limits.max_name_len``); labels
   ``null`` or such a string; durations ``null`` or finite and > 0.

The build settings an index records are checked by ``Engine.load`` against
``BuildConfig``'s rules (they belong to the daemon's configuration, not to this format).
"""

from __future__ import annotations

import io
import math
import zipfile
from collections.abc import Callable
from typing import Any

import numpy as np

from motionwords.protocol.errors import IndexFormatError
from motionwords.protocol.fields import is_printable
from motionwords.protocol.limits import DEFAULT_LIMITS

__all__ = [
    "MAX_MANIFEST_BYTES",
    "MAX_ARRAYS_BYTES",
    "NPZ_OVERHEAD_BYTES",
    "NPY_HEADER_BYTES",
    "MAX_CLIP_NAME_LEN",
    "RATE_HZ_RANGE",
    "declared_nbytes",
    "read_npz",
    "check_scoring",
    "check_spans",
    "check_clips",
    "check_rate",
]

Fail = Callable[..., IndexFormatError]

#: Largest ``manifest.json`` read, bytes. The manifest holds one record of a few hundred
#: bytes per clip: 128 MiB is several hundred thousand clips.
MAX_MANIFEST_BYTES = 128 << 20
#: Largest total of the arrays an index may declare, bytes (4 GiB). A 100,000-clip library
#: with three vocabularies is well under 1 GiB.
MAX_ARRAYS_BYTES = 4 << 30
#: Zip and ``.npy`` framing allowed per array on top of its data, bytes (zip local header,
#: central directory entry, ``.npy`` header and padding are under 1 KiB for our names).
NPZ_OVERHEAD_BYTES = 16 << 10
#: Largest ``.npy`` header read from a member, bytes (numpy's own default bound).
NPY_HEADER_BYTES = 10_000
#: Longest clip id or label, characters: the wire's limit on names (``Limits.max_name_len``).
MAX_CLIP_NAME_LEN = DEFAULT_LIMITS.max_name_len
#: Analysis rates an index may declare, Hz: the range ``build.rate_hz`` accepts.
RATE_HZ_RANGE = (1.0, 1000.0)
#: Most dimensions of an array (centroids are 2-D, the rest 1-D; the view's poses 3-D).
_MAX_NDIM = 3


def declared_nbytes(records: Any, specs: dict[str, tuple[str, str]], fail: Fail) -> int:
    """Total bytes of the arrays the manifest's ``arrays`` records declare (after checking them).

    Parameters
    ----------
    records : the manifest's ``arrays`` value
        Must map exactly the names of ``specs`` to ``{"shape": [int, ...], "dtype": str}``
        with the format's dtype and 1 to 3 non-negative dimensions.
    specs : dict
        Array name -> (dtype, attribute), as ``store`` defines the format.

    Raises
    ------
    IndexFormatError
        A malformed record, or a total over :data:`MAX_ARRAYS_BYTES`.
    """
    if not isinstance(records, dict) or set(records) != set(specs):
        raise fail(f"'arrays' must list exactly {sorted(specs)}")
    total = 0
    for key, (dtype, _) in specs.items():
        record = records[key]
        if not isinstance(record, dict):
            raise fail(f"'arrays.{key}' must be an object")
        shape = record.get("shape")
        if not (isinstance(shape, list) and 1 <= len(shape) <= _MAX_NDIM
                and all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape)):
            raise fail(f"'arrays.{key}.shape' must be a list of 1 to {_MAX_NDIM} integers >= 0; "
                       f"got {shape!r:.80}")
        if record.get("dtype") != dtype:
            raise fail(f"array {key} has dtype {record.get('dtype')!s:.40} in the manifest; "
                       f"the format requires {dtype}")
        total += math.prod(shape) * np.dtype(dtype).itemsize  # Python ints: no overflow
        if total > MAX_ARRAYS_BYTES:
            raise fail(f"the manifest declares more than {MAX_ARRAYS_BYTES} bytes of arrays "
                       f"(at {key}, shape {shape}); refused before reading")
    return total


def read_npz(npz_bytes: bytes, records: dict[str, Any], specs: dict[str, tuple[str, str]],
             fail: Fail, where: str) -> dict[str, np.ndarray]:
    """Every array of ``specs`` from the npz bytes, checked against ``records`` before it is read.

    ``records`` must have passed :func:`declared_nbytes`. ``where`` is the arrays file's
    path for messages. Raises :class:`IndexFormatError` naming it.
    """
    # zipfile and numpy raise many unrelated types on a damaged archive (BadZipFile,
    # ValueError for pickled objects, OSError/EOFError on truncation, NotImplementedError
    # for an unknown compression): translated here, once.
    try:
        with zipfile.ZipFile(io.BytesIO(npz_bytes)) as zf:
            members = {info.filename: info for info in zf.infolist()}
            expected = {f"{key}.npy" for key in specs}
            if set(members) != expected or len(zf.infolist()) != len(expected):
                missing = sorted(k.removesuffix(".npy") for k in expected - set(members))
                unexpected = sorted(k.removesuffix(".npy") for k in set(members) - expected)[:5]
                duplicated = len(zf.infolist()) != len(members)
                raise fail(f"arrays missing {missing}, unexpected {unexpected}"
                           + (", duplicated members" if duplicated else ""), where)
            for key, (dtype, _) in specs.items():
                info, shape = members[f"{key}.npy"], records[key]["shape"]
                nbytes = math.prod(shape) * np.dtype(dtype).itemsize
                if info.file_size > nbytes + NPY_HEADER_BYTES:
                    raise fail(f"member {key}.npy inflates to {info.file_size} bytes; its declared shape "
                               f"{shape} ({dtype}) needs {nbytes}: refused before inflating", where)
                with zf.open(info) as member:
                    _check_npy_header(member, key, shape, dtype, fail, where)
        arrays: dict[str, np.ndarray] = {}
        with np.load(io.BytesIO(npz_bytes), allow_pickle=False) as npz:
            for key in specs:
                arrays[key] = npz[key]
    except IndexFormatError:
        raise
    except (OSError, EOFError, ValueError, KeyError, NotImplementedError, RuntimeError, zipfile.BadZipFile,
            zipfile.LargeZipFile) as exc:
        raise fail(f"cannot read the arrays: {exc}", where) from exc
    for key, (dtype, _) in specs.items():
        a = arrays[key]
        if str(a.dtype) != dtype or list(a.shape) != records[key]["shape"]:
            raise fail(f"array {key} has dtype {a.dtype} and shape {list(a.shape)}; the manifest records "
                       f"{records[key]['dtype']} {records[key]['shape']}", where)
    return arrays


def _check_npy_header(member, key: str, shape: list[int], dtype: str, fail: Fail, where: str) -> None:
    fmt = np.lib.format
    version = fmt.read_magic(member)
    if version == (1, 0):
        header_shape, fortran, header_dtype = fmt.read_array_header_1_0(member, max_header_size=NPY_HEADER_BYTES)
    elif version == (2, 0):
        header_shape, fortran, header_dtype = fmt.read_array_header_2_0(member, max_header_size=NPY_HEADER_BYTES)
    else:
        raise fail(f"member {key}.npy has .npy format version {version}; 1.0 or 2.0 expected", where)
    if list(header_shape) != shape or header_dtype != np.dtype(dtype) or header_dtype.hasobject:
        raise fail(f"array {key} has shape {list(header_shape)!r:.80} and dtype {header_dtype} in its .npy "
                   f"header; the manifest records shape {shape} and dtype {dtype}", where)


def check_scoring(idf: np.ndarray, stop: np.ndarray, indptr: np.ndarray, fail: Fail) -> None:
    """idf finite and >= 0; stop words have no postings (the live scorer relies on both)."""
    if not np.all(np.isfinite(idf)) or np.any(idf < 0):
        n_bad = int(np.count_nonzero(~np.isfinite(idf) | (idf < 0)))
        raise fail(f"index_idf must be finite and >= 0; {n_bad} of {idf.size} values are not")
    if np.any(np.diff(indptr)[stop] > 0):
        raise fail(f"{int(np.count_nonzero(np.diff(indptr)[stop] > 0))} stop word(s) have postings; "
                   "stop words must have none (they are left out of the query norm)")


def check_spans(doc_start_s: np.ndarray, doc_end_s: np.ndarray, fail: Fail) -> None:
    """Every document span finite with ``0 <= start_s <= end_s`` (what ``RankEntry`` requires)."""
    if not (np.all(np.isfinite(doc_start_s)) and np.all(np.isfinite(doc_end_s))):
        raise fail("document spans (index_doc_start_s, index_doc_end_s) must be finite")
    bad = np.flatnonzero((doc_start_s < 0) | (doc_start_s > doc_end_s))
    if bad.size:
        d = int(bad[0])
        raise fail(f"{bad.size} document span(s) break 0 <= start_s <= end_s; document {d} spans "
                   f"{float(doc_start_s[d])!r}..{float(doc_end_s[d])!r} s")


def _name_problem(value: Any) -> str | None:
    if not isinstance(value, str):
        return f"must be a string; got {type(value).__name__}"
    if not value:
        return "must not be empty"
    if len(value) > MAX_CLIP_NAME_LEN:
        return f"is {len(value)} characters; the limit is {MAX_CLIP_NAME_LEN} (the wire's names)"
    if not is_printable(value):  # the wire's rule (protocol.fields)
        return f"must be printable (no control characters); got {value!r:.60}"
    return None


def check_clips(clips: list[dict[str, Any]], fail: Fail) -> None:
    """The clip records as the wire will carry them: ids, labels and durations.

    ``id``: a non-empty printable string of at most :data:`MAX_CLIP_NAME_LEN` characters,
    unique across clips. ``label``: ``null``, ``""`` (no label) or such a string.
    ``duration_s``: absent, ``null`` or a finite number > 0. ``sha256``: absent or a string.
    """
    seen: set[str] = set()
    for i, clip in enumerate(clips):
        problem = _name_problem(clip.get("id"))
        if problem:
            raise fail(f"clips[{i}].id {problem}")
        if clip["id"] in seen:
            raise fail(f"clips[{i}].id {clip['id']!r} appears twice; clip ids must be unique")
        seen.add(clip["id"])
        label = clip.get("label")
        if label is not None and label != "":
            problem = _name_problem(label)
            if problem:
                raise fail(f"clips[{i}].label {problem}")
        duration = clip.get("duration_s")
        if duration is not None and (isinstance(duration, bool) or not isinstance(duration, (int, float))
                                     or not math.isfinite(duration) or duration <= 0):
            raise fail(f"clips[{i}].duration_s must be null or a finite number > 0; got {duration!r:.40}")
        if not isinstance(clip.get("sha256", ""), str):
            raise fail(f"clips[{i}].sha256 must be a string")


def check_rate(rate_hz: Any, fail: Fail) -> float:
    """The index's analysis rate: a finite number in :data:`RATE_HZ_RANGE` (build.rate_hz's range)."""
    low, high = RATE_HZ_RANGE
    if isinstance(rate_hz, bool) or not isinstance(rate_hz, (int, float)) or not (
            math.isfinite(rate_hz) and low <= rate_hz <= high):
        raise fail(f"index.rate_hz must be a number in [{low:g}, {high:g}] Hz; got {rate_hz!r:.40}")
    return float(rate_hz)
